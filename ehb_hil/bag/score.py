"""Score a recorded run: the run metrics, timing figures and pass/fail (``ehb-hil score``).

:func:`score_run` applies :func:`ehb_hil.core.metrics.compute_metrics` to the true x1 (``/ehb/truth``)
and to the x1 the rig measures (push rod, x1 = 2π·y/lead), adds timing figures (control rate from
the truth stamps, dropped samples = gaps in them, samples missing per topic, overruns and latency
from the controller's ``/diagnostics``) and checks the true metrics against :class:`Thresholds`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ehb_hil.bag import TRUTH_TOPIC, BagError, format_value, refuse_to_overwrite
from ehb_hil.bag.plots import run_figures
from ehb_hil.bag.reader import RunData, read_run
from ehb_hil.bag.report import write_report
from ehb_hil.bag.settings import profile_end, run_settings, scored_samples
from ehb_hil.cliargs import OneLineParser, parse_or_exit
from ehb_hil.core.checks import is_finite_number
from ehb_hil.core.metrics import METRIC_NAMES, compute_metrics
from ehb_hil.core.sensors import push_rod_to_angle
from ehb_hil.errors import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from ehb_hil.params import show_value

__all__ = ["Thresholds", "check_metrics", "failed_checks_text", "load_thresholds", "main",
           "score_run", "timing_figures"]

_CONTROLLER_STATUS = "ehb_hil/controller"


@dataclass(frozen=True, kw_only=True)
class Thresholds:
    """Pass/fail limits of a run (applied to the metrics of the true x1).

    Attributes
    ----------
    e_ideal_small : float
        Limit on ``max_abs_e_ideal`` when the amplitude (max r) is ≤ `amplitude_split` (rad).
    e_ideal_large : float
        The same above `amplitude_split` (rad).
    amplitude_split : float
        Amplitude separating the two limits (rad).
    limits : Mapping[str, float]
        Further upper limits on metrics of the true x1, by name (e.g. ``{"max_abs_z1": 0.05}``).
    measured_limits : Mapping[str, float]
        Upper limits on metrics of the measured x1 (push rod), by name; checked as
        ``measured.<name>``.
    max_dropped_samples : int or None
        Upper limit on the truth samples dropped; None: not checked.
    """

    e_ideal_small: float = 0.1
    e_ideal_large: float = 0.2
    amplitude_split: float = 2.0
    limits: Mapping[str, float] = field(default_factory=dict)
    measured_limits: Mapping[str, float] = field(default_factory=dict)
    max_dropped_samples: int | None = None

    def __post_init__(self) -> None:
        # show_value: a bounded repr (huge ints, deep or aliased YAML trees).
        for name in ("e_ideal_small", "e_ideal_large", "amplitude_split"):
            value = getattr(self, name)
            if not is_finite_number(value) or value < 0:
                raise BagError(f"thresholds: {name} must be a finite number >= 0, got {show_value(value)}")
        for group in ("limits", "measured_limits"):
            values = getattr(self, group)
            if not isinstance(values, Mapping):
                raise BagError(f"thresholds: {group} must be a mapping of metric names to limits, "
                               f"got {show_value(values)}")
            for key, value in dict(values).items():
                if key not in METRIC_NAMES or key == "diverged":
                    raise BagError(f"thresholds: unknown metric {show_value(key)} in {group}; valid: "
                                   + ", ".join(n for n in METRIC_NAMES if n != "diverged"))
                if not is_finite_number(value):
                    raise BagError(f"thresholds: {group}.{key} must be a finite number, got {show_value(value)}")
        # At most int64 (as a ROS integer): the limit is written to summary.json, which cannot hold an
        # int of more than 4300 digits.
        if self.max_dropped_samples is not None and (
                isinstance(self.max_dropped_samples, bool) or not isinstance(self.max_dropped_samples, int)
                or not 0 <= self.max_dropped_samples <= 2**63 - 1):
            raise BagError(f"thresholds: max_dropped_samples must be a 64-bit int >= 0 or null, "
                           f"got {show_value(self.max_dropped_samples)}")

    def e_ideal_limit(self, amplitude: float) -> float:
        """The ``max_abs_e_ideal`` limit for a profile of this amplitude (rad)."""
        return self.e_ideal_small if amplitude <= self.amplitude_split else self.e_ideal_large

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], *, source: str = "thresholds") -> Thresholds:
        """Thresholds from a mapping of the attribute names (missing ones keep their default)."""
        if not isinstance(values, Mapping):
            raise BagError(f"{source}: expected a mapping of threshold names, got {type(values).__name__}")
        known = {f.name for f in fields(cls)}
        # Names first, alphabetically; keys of other types (YAML ints, nulls) cannot be sorted with them.
        unknown = sorted(set(values) - known, key=lambda key: (not isinstance(key, str), key if isinstance(key, str) else ""))
        if unknown:
            raise BagError(f"{source}: unknown threshold {show_value(unknown[0])}; valid: {', '.join(sorted(known))}")
        try:
            return cls(**dict(values))
        except BagError as exc:
            raise BagError(str(exc).replace("thresholds:", f"{source}:", 1)) from None


def load_thresholds(path: str | Path) -> Thresholds:
    """Thresholds from a YAML file of :class:`Thresholds` attribute names.

    Example::

        e_ideal_small: 0.1    # rad, amplitude <= amplitude_split
        e_ideal_large: 0.2    # rad
        amplitude_split: 2.0  # rad
        limits: {max_abs_z1: 0.05}
        max_dropped_samples: 0
    """
    path = Path(path)
    try:
        values = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise BagError(f"{path}: not UTF-8 text (invalid byte at offset {exc.start})") from None
    except OSError as exc:
        raise BagError(f"{path}: cannot read thresholds: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise BagError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from None
    except (ValueError, OverflowError, RecursionError, AttributeError, IndexError, KeyError, TypeError) as exc:
        # PyYAML's constructors let these through (a 5000-digit int, !!timestamp x, !!bool maybe, ...).
        raise BagError(f"{path}: not valid YAML: {type(exc).__name__}: {' '.join(str(exc).split())}") from None
    return Thresholds.from_mapping(values or {}, source=str(path))


def timing_figures(data: RunData) -> dict[str, Any]:
    """Control-rate statistics, drops and the controller's timing figures of a run.

    Returns
    -------
    dict
        ``samples``; ``period_ms_median``/``_min``/``_max``/``_std`` and ``rate_hz`` from the truth
        stamps; ``dropped_samples`` (missing instants in the truth stamps, gaps counted in median
        periods); ``duplicate_stamps``; ``missing_by_topic`` (truth instants without a sample of the
        topic); from the last ``ehb_hil/controller`` diagnostics: ``overruns``, ``latency_ms_median``,
        ``latency_ms_max``, ``compute_us_median``, ``compute_us_max`` (None without diagnostics).
    """
    stamps = data.stamp_ns
    raw_truth = data.topic_stamps_ns.get(TRUTH_TOPIC, stamps)
    if stamps.size:  # a realtime run starts at its first reference sample: count within the run only
        raw_truth = raw_truth[(raw_truth >= stamps[0]) & (raw_truth <= stamps[-1])]
    result: dict[str, Any] = {"samples": int(stamps.size), "duplicate_stamps": int(raw_truth.size - stamps.size)}
    if stamps.size >= 2:
        periods = np.diff(stamps) / 1e9
        median = float(np.median(periods))
        gaps = np.rint(periods / median).astype(np.int64) - 1 if median > 0 else np.zeros(periods.size, int)
        result.update({
            "period_ms_median": median * 1e3, "period_ms_min": float(periods.min()) * 1e3,
            "period_ms_max": float(periods.max()) * 1e3, "period_ms_std": float(periods.std()) * 1e3,
            "rate_hz": 1.0 / median if median > 0 else None,
            "dropped_samples": int(np.clip(gaps, 0, None).sum()),
        })
    else:
        result.update({"period_ms_median": None, "period_ms_min": None, "period_ms_max": None,
                       "period_ms_std": None, "rate_hz": None, "dropped_samples": 0})
    missing = {}
    for topic, topic_stamps in data.topic_stamps_ns.items():
        if topic != TRUTH_TOPIC:
            missing[topic] = int(np.count_nonzero(~np.isin(stamps, topic_stamps)))
    result["missing_by_topic"] = missing
    records = data.diagnostics.get(_CONTROLLER_STATUS, [])

    def gather(key: str, how) -> float | None:
        values = [v for v in (r.number(key) for r in records) if v is not None and math.isfinite(v)]
        return float(how(values)) if values else None

    result.update({
        "overruns": gather("overruns", max),
        "latency_ms_median": gather("latency_ms_median", np.median),
        "latency_ms_max": gather("latency_ms_max", max),
        "compute_us_median": gather("compute_us_median", np.median),
        "compute_us_max": gather("compute_us_max", max),
        "diagnostics_levels": {name: max(r.level for r in recs) for name, recs in data.diagnostics.items()},
    })
    return result


def check_metrics(metrics: Mapping[str, Mapping[str, Any]], amplitude: float, thresholds: Thresholds, *,
                  dropped_samples: int | None = None) -> list[dict[str, Any]]:
    """The pass/fail checks of a run's metrics against its thresholds: the one place they are decided.

    :func:`score_run` checks a bag with it, ``ehb-hil sweep`` an offline run.

    Parameters
    ----------
    metrics : Mapping
        ``{"true": {...}, "measured": {...}}``, :data:`~ehb_hil.core.metrics.METRIC_NAMES` each.
    amplitude : float
        max |r| of the run (rad): it selects the ``max_abs_e_ideal`` limit.
    thresholds : Thresholds
        The limits.
    dropped_samples : int or None, optional, keyword-only
        Truth samples the run lost; None: the run has no transport (offline), nothing is checked.

    Returns
    -------
    list of dict
        ``name``, ``value``, ``limit``, ``passed``; first ``diverged``, then ``max_abs_e_ideal`` and
        the further limits of the true x1, the ``measured.<name>`` limits, ``dropped_samples``.
    """
    true = metrics["true"]
    checks = [{"name": "diverged", "value": bool(true["diverged"]), "limit": False,
               "passed": not true["diverged"]}]
    e_limit = thresholds.e_ideal_limit(amplitude)
    wanted = {"max_abs_e_ideal": e_limit, **dict(thresholds.limits)}
    for name, limit in wanted.items():
        value = true[name]
        checks.append({"name": name, "value": value, "limit": float(limit),
                       "passed": value is not None and value <= limit})
    for name, limit in dict(thresholds.measured_limits).items():
        value = metrics["measured"][name]
        checks.append({"name": f"measured.{name}", "value": value, "limit": float(limit),
                       "passed": value is not None and value <= limit})
    if thresholds.max_dropped_samples is not None and dropped_samples is not None:
        checks.append({"name": "dropped_samples", "value": dropped_samples, "limit": thresholds.max_dropped_samples,
                       "passed": dropped_samples <= thresholds.max_dropped_samples})
    return checks


def failed_checks_text(checks: Sequence[Mapping[str, Any]]) -> str:
    """The failed checks as one line: ``max_abs_e_ideal = 0.25 > 0.2; diverged`` (empty if none failed)."""
    return "; ".join(f"{c['name']} = {c['value']} > {c['limit']}" if c["name"] != "diverged" else "diverged"
                     for c in checks if not c["passed"])


def score_run(data: RunData, *, thresholds: Thresholds | Mapping[str, Any] | None = None,
              push_rod_lead: float | None = None, profile_start: float | None = None) -> dict[str, Any]:
    """The score of one recorded run.

    Parameters
    ----------
    data : RunData
        The run, from :func:`~ehb_hil.bag.reader.read_run`.
    thresholds : Thresholds or Mapping, optional, keyword-only
        Pass/fail limits (a mapping of :class:`Thresholds` attribute names); defaults if None.
    push_rod_lead : float, optional, keyword-only
        Ball-screw lead turning the push rod into x1 (m); default from ``run.yaml`` or 5 mm.
    profile_start : float, optional, keyword-only
        Run time at which the profile starts (s); default from ``run.yaml`` or the reference default.

    Returns
    -------
    dict
        ``bag``, ``test_name``, ``amplitude`` (max |r|, rad), ``push_rod_lead`` (m),
        ``profile_start`` (s), ``profile_end`` (s: a realtime run is scored up to it, None for
        lockstep; :func:`~ehb_hil.bag.settings.scored_samples`), ``metrics`` (``true`` and
        ``measured``, :data:`METRIC_NAMES` each, over the scored samples),
        ``timing`` (:func:`timing_figures`), ``checks`` (name, value, limit, passed), ``passed``.
    """
    if thresholds is None:
        limits = Thresholds()
    elif isinstance(thresholds, Thresholds):
        limits = thresholds
    else:
        limits = Thresholds.from_mapping(thresholds)
    lead, start = run_settings(data)
    lead = lead if push_rod_lead is None else float(push_rod_lead)
    start = start if profile_start is None else float(profile_start)
    x1_measured = push_rod_to_angle(data.push_rod, lead)
    # The command is the torque the controller computed (what the offline runner scores); fall back
    # to the applied torque where no command was recorded for an instant.
    u = np.where(np.isfinite(data.u_command), data.u_command, data.u_applied)
    metrics = {}
    window = scored_samples(data)
    try:
        for key, x1 in (("true", data.x1), ("measured", x1_measured)):
            metrics[key] = compute_metrics(data.t[window], x1[window], data.x_d[window], data.r[window], u[window],
                                           profile_start=start)
    except ValueError as exc:
        raise BagError(f"{data.path}: cannot score: {exc}") from None
    if data.meta.get("stopped_early"):
        for m in metrics.values():
            m["diverged"] = True
    finite_r = data.r[np.isfinite(data.r)]
    amplitude = float(np.max(np.abs(finite_r))) if finite_r.size else 0.0
    timing = timing_figures(data)
    checks = check_metrics(metrics, amplitude, limits, dropped_samples=timing["dropped_samples"])
    return {
        "bag": str(data.path), "test_name": data.meta.get("test_name", data.path.name),
        "amplitude": amplitude, "push_rod_lead": lead, "profile_start": start, "profile_end": profile_end(data),
        "metrics": metrics, "timing": timing, "checks": checks,
        "passed": all(c["passed"] for c in checks),
    }


# ------------------------------------------------------------------------------------ command line
def _fmt(value: Any) -> str:
    return format_value(value, 6)


def format_score(score: Mapping[str, Any]) -> str:
    """The score as plain text lines (metrics true/measured, timing, checks)."""
    lines = [f"{score['test_name']}: amplitude {score['amplitude']:.4g} rad, "
             f"{'PASS' if score['passed'] else 'FAIL'}",
             f"  {'metric':<20}{'true':>14}{'measured':>14}"]
    for name in METRIC_NAMES:
        lines.append(f"  {name:<20}{_fmt(score['metrics']['true'][name]):>14}"
                     f"{_fmt(score['metrics']['measured'][name]):>14}")
    timing = score["timing"]
    lines.append(f"  timing: {timing['samples']} samples, rate {_fmt(timing['rate_hz'])} Hz, "
                 f"dropped {timing['dropped_samples']}, overruns {_fmt(timing['overruns'])}, "
                 f"latency max {_fmt(timing['latency_ms_max'])} ms")
    for check in score["checks"]:
        lines.append(f"  check {check['name']}: {_fmt(check['value'])} (limit {_fmt(check['limit'])}) "
                     f"{'ok' if check['passed'] else 'FAILED'}")
    return "\n".join(lines)


def _parser(prog: str) -> argparse.ArgumentParser:
    p = OneLineParser(prog=prog, description="Score a recorded run: metrics of the true and measured x1, "
                      "timing, pass/fail. Exit status 0 pass, 1 fail, 2 bad input.")
    p.add_argument("bag", help="bag directory (metadata.yaml + .mcap)")
    p.add_argument("--json", action="store_true", help="print the score as one JSON object")
    p.add_argument("--plots", metavar="DIR", help="write the figures (PNG) into DIR")
    p.add_argument("--report", metavar="FILE", help="write a Markdown report to FILE")
    p.add_argument("--thresholds", metavar="FILE", help="YAML file of pass/fail thresholds")
    p.add_argument("--force", action="store_true", help="overwrite an existing --report file or the figures "
                   "in a non-empty --plots directory")
    return p


def main(argv: Sequence[str] | None = None, *, prog: str = "ehb-hil score") -> int:
    """``ehb-hil score BAG [--json] [--plots DIR] [--report FILE] [--thresholds FILE]``.

    Returns
    -------
    int
        0 if the run passes, 1 if it fails, 2 for bad input (one line on stderr).
    """
    args = parse_or_exit(_parser(prog), argv)
    if isinstance(args, int):
        return args
    try:
        thresholds = load_thresholds(args.thresholds) if args.thresholds else None
        data = read_run(args.bag)
        score = score_run(data, thresholds=thresholds)
        figures: dict[str, str] = {}
        if args.plots or args.report:
            plot_dir = Path(args.plots) if args.plots else Path(args.report).resolve().parent / (
                Path(args.report).stem + "_figures")
            refuse_to_overwrite(plot_dir, force=args.force, what="the figure directory")
            if args.report:
                refuse_to_overwrite(Path(args.report), force=args.force, what="the report")
            figures = {k: str(v) for k, v in run_figures(data, plot_dir, score=score).items()}
            score["figures"] = figures
        if args.report:
            write_report(score, args.report, figures=figures)
    except BagError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.json:
        print(json.dumps(score, allow_nan=False, default=_json_default))
    else:
        print(format_score(score))
    return EXIT_OK if score["passed"] else EXIT_FAILED


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")

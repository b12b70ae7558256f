"""A Markdown report of one scored run: verdict, checks, metrics table, timing, faults, figure links.

The faults table lists each injected fault's interval (kind, start, end, values): the ones given,
else the score's ``faults`` entry, else those of the bag (:func:`~ehb_hil.bag.reader.read_faults`:
``/ehb/faults``, or the plant's fault parameters for a bag without it). No faults, no section.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ehb_hil.bag import BagError, format_value
from ehb_hil.core.metrics import METRIC_NAMES

__all__ = ["fault_rows", "render_fault_table", "render_report", "write_report"]

_UNITS: dict[str, str] = {
    "max_abs_z1": "rad", "max_abs_z1_settled": "rad", "rms_z1": "rad", "max_abs_e_ideal": "rad",
    "overshoot": "rad", "time_in_band_0p1": "s", "peak_abs_u": "N·m", "rms_u": "N·m", "diverged": "",
}
_TIMING_ROWS: tuple[tuple[str, str], ...] = (
    ("samples", ""), ("rate_hz", "Hz"), ("period_ms_median", "ms"), ("period_ms_min", "ms"),
    ("period_ms_max", "ms"), ("period_ms_std", "ms"), ("dropped_samples", ""), ("duplicate_stamps", ""),
    ("overruns", ""), ("latency_ms_median", "ms"), ("latency_ms_max", "ms"), ("compute_us_median", "µs"),
    ("compute_us_max", "µs"),
)


def _cell(value: Any) -> str:
    return format_value(value, 6)


_FAULT_KEYS = frozenset({"kind", "start", "end", "active"})


def _seconds(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


def fault_rows(faults: Sequence[Any]) -> list[dict[str, Any]]:
    """Table rows of fault intervals: ``kind``, ``start_s``, ``end_s`` (None: active to the end),
    ``duration_s`` (None without an end) and ``values`` (the value parameters, strings).

    Parameters
    ----------
    faults : sequence
        :class:`~ehb_hil.bag.reader.FaultInterval` tuples (or ``(kind, start_s, end_s, values)``),
        or mappings with those keys; an entry that is neither is skipped.
    """
    rows = []
    for fault in faults:
        try:
            if isinstance(fault, Mapping):
                kind, start, end, values = (fault.get("kind"), fault.get("start_s"), fault.get("end_s"),
                                            fault.get("values"))
            else:
                kind, start, end, values = tuple(fault)[:4]
        except (TypeError, ValueError):
            continue
        start, end = _seconds(start), _seconds(end)
        if not isinstance(kind, str) or start is None:
            continue
        values = {str(k): str(v) for k, v in values.items() if k not in _FAULT_KEYS} \
            if isinstance(values, Mapping) else {}
        rows.append({"kind": kind, "start_s": start, "end_s": end,
                     "duration_s": None if end is None else end - start, "values": values})
    return rows


def render_fault_table(faults: Sequence[Any], *, source: str | None = None) -> list[str]:
    """The report's ``## Faults`` section as Markdown lines (empty when there is no fault)."""
    rows = fault_rows(faults)
    if not rows:
        return []
    origin = {"topic": "Recorded by the plant on `/ehb/faults`.",
              "parameters": "From the plant's fault parameters in `run.yaml` (the bag has no `/ehb/faults`)."}
    lines = ["## Faults", ""]
    if source in origin:
        lines += [origin[source], ""]
    lines += ["Sample times (s, the time axis of the figures); a fault holds on start ≤ t < end; end `-`: "
              "still active at the end of the run.", "",
              "| kind | start (s) | end (s) | duration (ms) | values |", "|---|---|---|---|---|"]
    for row in rows:
        values = ", ".join(f"{k} = {v}" for k, v in row["values"].items()) or "-"
        duration = None if row["duration_s"] is None else row["duration_s"] * 1e3
        cells = [row["kind"], f"{row['start_s']:.3f}", "-" if row["end_s"] is None else f"{row['end_s']:.3f}",
                 "-" if duration is None else f"{duration:.4g}", values]
        lines.append("| " + " | ".join(c.replace("|", "\\|").replace("\n", " ") for c in cells) + " |")
    return lines


def _score_faults(score: Mapping[str, Any]) -> tuple[Sequence[Any], str | None]:
    """The faults of a scored run: its ``faults`` entry, else read from its bag (best effort)."""
    if score.get("faults") is not None:
        return score["faults"], score.get("faults_source")
    bag = score.get("bag")
    if not isinstance(bag, str) or not Path(bag).is_dir():
        return [], None
    from ehb_hil.bag.reader import read_faults

    try:
        return read_faults(bag)
    except BagError:
        return [], None


def render_report(score: Mapping[str, Any], *, figures: Mapping[str, str | Path] | None = None,
                  relative_to: str | Path | None = None, faults: Sequence[Any] | None = None) -> str:
    """The Markdown text of a run's report.

    Parameters
    ----------
    score : Mapping
        A :func:`~ehb_hil.bag.score.score_run` result.
    figures : Mapping, optional, keyword-only
        Figure name -> PNG path, linked from the report.
    relative_to : str or Path, optional, keyword-only
        Directory the links are made relative to (the report's directory).
    faults : sequence, optional, keyword-only
        The run's fault intervals (:class:`~ehb_hil.bag.reader.FaultInterval`); None: the score's
        ``faults`` entry, else those of its bag (:func:`~ehb_hil.bag.reader.read_faults`).

    Returns
    -------
    str
    """
    verdict = "PASS" if score["passed"] else "FAIL"
    lines = [f"# {score['test_name']}: {verdict}", "",
             f"- bag: `{score['bag']}`",
             f"- amplitude (max |r|): {_cell(score['amplitude'])} rad",
             f"- profile start: {_cell(score['profile_start'])} s; push-rod lead: "
             f"{_cell(score['push_rod_lead'] * 1e3)} mm", "",
             "## Checks", "", "| check | value | limit | result |", "|---|---|---|---|"]
    for check in score["checks"]:
        unit = _UNITS.get(check["name"].removeprefix("measured."), "")
        suffix = f" {unit}" if unit and not isinstance(check["value"], bool) else ""
        lines.append(f"| {check['name']} | {_cell(check['value'])}{suffix} | {_cell(check['limit'])}{suffix} "
                     f"| {'pass' if check['passed'] else '**FAIL**'} |")
    limits = {c["name"]: c for c in score["checks"]}
    lines += ["", "## Metrics", "", "x1 true (`/ehb/truth`) and measured (push rod).", "",
              "| metric | unit | true | measured | limit | result |", "|---|---|---|---|---|---|"]
    for name in METRIC_NAMES:
        check = limits.get(name)
        limit = _cell(check["limit"]) if check else ""
        result = ("pass" if check["passed"] else "**FAIL**") if check else ""
        lines.append(f"| {name} | {_UNITS[name]} | {_cell(score['metrics']['true'][name])} "
                     f"| {_cell(score['metrics']['measured'][name])} | {limit} | {result} |")
    timing = score["timing"]
    lines += ["", "## Timing", "", "| figure | unit | value |", "|---|---|---|"]
    for key, unit in _TIMING_ROWS:
        lines.append(f"| {key} | {unit} | {_cell(timing.get(key))} |")
    missing = timing.get("missing_by_topic") or {}
    if missing:
        lines += ["", "Truth instants without a sample: "
                  + ", ".join(f"`{topic}` {count}" for topic, count in sorted(missing.items()))]
    source = None
    if faults is None:
        faults, source = _score_faults(score)
    table = render_fault_table(faults, source=source)
    if table:
        lines += ["", *table]
    if figures:
        base = Path(relative_to) if relative_to is not None else None
        lines += ["", "## Figures", ""]
        for name, path in figures.items():
            link = os.path.relpath(path, base) if base is not None else str(path)
            lines += [f"![{name}]({Path(link).as_posix()})", ""]
    return "\n".join(lines).rstrip() + "\n"


def write_report(score: Mapping[str, Any], path: str | Path, *,
                 figures: Mapping[str, str | Path] | None = None, faults: Sequence[Any] | None = None) -> Path:
    """Write the Markdown report of a run to `path` (figure links relative to its directory).

    `faults` as :func:`render_report`.

    Raises
    ------
    BagError
        The file cannot be written.
    """
    path = Path(path)
    text = render_report(score, figures=figures, relative_to=path.resolve().parent, faults=faults)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    except OSError as exc:
        raise BagError(f"{path}: cannot write the report: {exc.strerror or exc}") from None
    return path

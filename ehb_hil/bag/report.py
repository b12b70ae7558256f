"""A Markdown report of one scored run: verdict, checks, metrics table, timing, figure links."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ehb_hil.bag import BagError, format_value
from ehb_hil.core.metrics import METRIC_NAMES

__all__ = ["render_report", "write_report"]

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


def render_report(score: Mapping[str, Any], *, figures: Mapping[str, str | Path] | None = None,
                  relative_to: str | Path | None = None) -> str:
    """The Markdown text of a run's report.

    Parameters
    ----------
    score : Mapping
        A :func:`~ehb_hil.bag.score.score_run` result.
    figures : Mapping, optional, keyword-only
        Figure name -> PNG path, linked from the report.
    relative_to : str or Path, optional, keyword-only
        Directory the links are made relative to (the report's directory).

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
    if figures:
        base = Path(relative_to) if relative_to is not None else None
        lines += ["", "## Figures", ""]
        for name, path in figures.items():
            link = os.path.relpath(path, base) if base is not None else str(path)
            lines += [f"![{name}]({Path(link).as_posix()})", ""]
    return "\n".join(lines).rstrip() + "\n"


def write_report(score: Mapping[str, Any], path: str | Path, *,
                 figures: Mapping[str, str | Path] | None = None) -> Path:
    """Write the Markdown report of a run to `path` (figure links relative to its directory).

    Raises
    ------
    BagError
        The file cannot be written.
    """
    path = Path(path)
    text = render_report(score, figures=figures, relative_to=path.resolve().parent)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    except OSError as exc:
        raise BagError(f"{path}: cannot write the report: {exc.strerror or exc}") from None
    return path

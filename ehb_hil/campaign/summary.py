"""A campaign's ``summary.json`` and ``report.md`` (no ROS).

The report holds the summary table (one row per test: verdict, the scored errors against their
limits, torque, timing), the paper's claims next to what was measured, the comparison figures, and
per test its figures and a link to its own report.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ehb_hil.bag import format_value

__all__ = ["json_safe", "write_summary", "render_report", "write_report"]


def json_safe(value: Any) -> Any:
    """Strict JSON values: NaN/inf as None, numpy scalars as Python ones, paths as text, mappings and
    sequences recursively (summary.json is read by tools that refuse NaN)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def write_summary(summary: Mapping[str, Any], path: Path) -> Path:
    """Write ``summary.json`` atomically (a reader never sees half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)
    return path


def _cell(value: Any, digits: int = 4) -> str:
    return format_value(value, digits)


def _check(score: Mapping[str, Any] | None, name: str) -> Mapping[str, Any] | None:
    if score is None:
        return None
    return next((c for c in score["checks"] if c["name"] == name), None)


def _rel(path: str | None, base: Path) -> str:
    return Path(os.path.relpath(path, base)).as_posix() if path else ""


def render_report(summary: Mapping[str, Any], base: Path) -> str:
    """The Markdown text of a campaign report (links relative to ``base``)."""
    tests = summary["tests"]
    passed = sum(1 for t in tests if t["status"] == "passed")
    lines = [f"# Campaign {summary['scenario']}: {'PASS' if summary['passed'] else 'FAIL'}", "",
             summary.get("description") or "", "",
             f"- {passed}/{len(summary['tests_selected'])} tests passed; clock mode {summary['mode']}; "
             f"rig {summary.get('rig_requested', 'processes')}, {summary.get('jobs', 1)} test(s) at once; "
             f"started {summary['started']}",
             f"- wall time {_cell(summary['wall_s'])} s for {_cell(summary['simulated_s'])} s simulated "
             f"(real-time factor {_cell(summary.get('real_time_factor'))}, start-up included)",
             *([f"- controller under test: {', '.join(f'`{c}`' for c in summary['controller_command'])} "
                "(not ehb_hil's; docs/controller.md)"] if summary.get("controller_command") else []),
             f"- scenario file `{summary['scenario_file']}`"
             + (f"; configuration {', '.join(f'`{c}`' for c in summary['config_files'])}"
                if summary.get("config_files") else ""), "",
             "## Tests", "",
             "| test | result | max \\|x1 − r\\| (rad) | limit | max \\|z1\\| measured (rad) | limit "
             "| max \\|z1\\| true (rad) | peak \\|u\\| (N·m) | wall (s) | real-time factor | why |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for test in tests:
        score = test.get("score")
        true = score["metrics"]["true"] if score else {}
        measured = score["metrics"]["measured"] if score else {}
        e_check = _check(score, "max_abs_e_ideal")
        z_check = _check(score, "measured.max_abs_z1")
        timing = test.get("timing", {})
        why = (test.get("reason") or "").replace("|", "\\|")
        lines.append(
            f"| [{test['name']}]({_rel(test.get('report'), base) or test['name']}) | "
            f"{'pass' if test['status'] == 'passed' else '**FAIL**'} | {_cell(true.get('max_abs_e_ideal'))} | "
            f"{_cell(e_check['limit']) if e_check else ''} | {_cell(measured.get('max_abs_z1'))} | "
            f"{_cell(z_check['limit']) if z_check else ''} | {_cell(true.get('max_abs_z1'))} | "
            f"{_cell(true.get('peak_abs_u'), 0)} | {_cell(timing.get('wall_s'), 3)} | "
            f"{_cell(timing.get('real_time_factor'), 3)} | {why} |")
    claims = summary.get("claims") or []
    if claims:
        lines += ["", "## The paper's claims", "",
                  "What the paper claims next to what this campaign measured; a claim that does not hold is "
                  "reported as measured.", "",
                  "| claim | source | paper | measured | holds |", "|---|---|---|---|---|"]
        for claim in claims:
            verdict = {True: "yes", False: "**no**", None: "not checked"}[claim["holds"]]
            paper = "" if claim.get("paper") is None else _cell(claim["paper"])
            lines.append(f"| {claim['text']} | {claim.get('source', '')} | {paper} | "
                         f"{claim['measured_text'].replace('|', '/')} | {verdict} |")
    timing_rows = [t for t in tests if t.get("timing")]
    if timing_rows:
        lines += ["", "## Timing", "",
                  "| test | rig | start-up (s) | run (s wall) | simulated (s) | plant steps/s min / median / max "
                  "| CPU per process (s) | domain |",
                  "|---|---|---|---|---|---|---|---|"]
        for test in timing_rows:
            timing = test["timing"]
            rates = timing.get("plant_steps_per_s") or {}
            cpu = timing.get("cpu_s") or {}
            lines.append(
                f"| {test['name']} | {test.get('rig', 'processes')} | {_cell(timing.get('startup_s'), 3)} | "
                f"{_cell(timing.get('run_wall_s'), 3)} | {_cell(timing.get('simulated_s'), 4)} | "
                f"{' / '.join(_cell(rates.get(k), 4) for k in ('min', 'median', 'max')) if rates else ''} | "
                f"{', '.join(f'{n} {_cell(c, 3)}' for n, c in cpu.items())} | "
                f"{test.get('domain_id', '')} |")
    comparisons = summary.get("comparisons") or []
    if comparisons:
        lines += ["", "## Comparisons"]
        for comparison in comparisons:
            lines += ["", f"### {comparison['title'] or comparison['name']}", ""]
            if comparison.get("error"):
                lines.append(f"not drawn: {comparison['error']}")
                continue
            files = comparison["files"]
            lines += [f"![{comparison['name']} z1]({_rel(files['z1'], base)})", "",
                      f"![{comparison['name']} x1]({_rel(files['x1'], base)})", "",
                      f"Table: [{_rel(files['markdown'], base)}]({_rel(files['markdown'], base)})"]
    lines += ["", "## Figures"]
    for test in tests:
        plots = test.get("plots") or {}
        lines += ["", f"### {test['name']}: {test['title']}", ""]
        if test.get("reason"):
            lines += [f"Failed: {test['reason']}", ""]
        if test.get("log_tail"):
            lines += ["```", test["log_tail"], "```", ""]
        for name, path in plots.items():
            lines += [f"![{name}]({_rel(path, base)})", ""]
    return "\n".join(lines).rstrip() + "\n"


def write_report(summary: Mapping[str, Any], path: Path) -> Path:
    """Write the campaign's ``report.md``."""
    path.write_text(render_report(summary, path.resolve().parent))
    return path

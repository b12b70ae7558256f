"""``report.md`` of a sweep: pass rate, the quantiles of each metric, the worst runs, the confirmation, figures."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ehb_hil.bag import format_value

__all__ = ["render_report", "write_report"]


def _cell(value: Any, digits: int = 4) -> str:
    return format_value(value, digits)


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _distribution(axis: Mapping[str, Any]) -> str:
    args = ", ".join(_cell(a) for a in axis["args"])
    text = f"{axis['kind']} [{args}]"
    return text + (" × base" if axis["relative"] else "")


def _worst(title: str, entries: Sequence[Mapping[str, Any]], keys: Sequence[str], column: str) -> list[str]:
    header = ["run", "seed", *keys, column] + [c for c in ("true.max_abs_e_ideal", "measured.max_abs_z1",
                                                            "true.peak_abs_u", "margin") if c != column] + ["verdict"]
    rows = []
    for e in entries:
        figures = [e.get(c) for c in header[2 + len(keys):-1]]
        verdict = "pass" if e["passed"] else f"**FAIL** {e['failed_checks']}"
        rows.append([e["run"], e["seed"], *(_cell(e["values"][k], 5) for k in keys), *map(_cell, figures), verdict])
    return [f"## {title}", "", *_table(header, rows), ""]


def render_report(summary: Mapping[str, Any], base: Path) -> str:
    """The Markdown text of ``report.md`` from the summary; figure links relative to ``base``."""
    timing, main = summary["timing"], summary["main_metric"]
    keys = [a["key"] for a in summary["axes"]]
    rate = summary["pass_rate"]
    lines = [f"# Sweep {Path(summary['spec']).stem}: {summary['scenario']} / {summary['test']}", ""]
    if summary.get("description"):
        lines += [summary["description"], ""]
    lines += [f"{summary['runs']} runs ({summary['draws']} draws × {summary['grid_points']} grid points, seed "
              f"{summary['seed']}), offline, engine {timing['engine']} on {timing['workers']} workers: "
              f"{timing['wall_s']:.1f} s wall, {timing['runs_per_s']:.2f} runs/s.", "",
              f"**Pass rate: {summary['passed']}/{summary['runs']} ({rate:.1%})** against the thresholds of "
              f"{summary['test']}; main tracking metric `{main['name']}` (limit {_cell(main['limit'])} rad).", ""]
    nominal = summary["nominal"]
    lines += [f"Nominal ({summary['test']} unchanged): max |x1 − r| {_cell(nominal.get('true.max_abs_e_ideal'))} rad, "
              f"measured max |z1| {_cell(nominal.get('measured.max_abs_z1'))} rad, peak |u| "
              f"{_cell(nominal.get('true.peak_abs_u'))} N·m, {'pass' if nominal.get('passed') else 'FAIL'}.", ""]
    lines += ["## Varied parameters", "", *_table(["parameter", "distribution", "base value", "unit"], [
        [a["key"], _distribution(a), _cell(a["base"], 5), a["unit"] or "-"] for a in summary["axes"]]), ""]
    lines += ["## Metrics", "", "Quantiles over the runs (rad; torques N·m; margin: relative to the tightest "
              "limit, < 0 failed).", ""]
    quantile_rows = [[name, q["count"], *(_cell(q[k]) for k in ("min", "p5", "p50", "p95", "p99", "max"))]
                     for name, q in summary["quantiles"].items()]
    lines += [*_table(["metric", "runs", "min", "p5", "p50", "p95", "p99", "max"], quantile_rows), ""]
    identification = summary.get("identification")
    if identification:
        lines += ["## Identification", "", f"Runs whose final estimate is within {identification['within']:.0%} "
                  "of the true plant's value (identifying adaptation; `identified.<name>_error` in the runs).", "",
                  *_table(["quantity", "runs", "within", "share"], [
                      [name, v["runs"], v["within"], f"{v['share']:.1%}"]
                      for name, v in identification["parameters"].items()]), ""]
    lines += _worst(f"Worst runs by {main['name']}", summary["worst"]["by_metric"], keys, main["name"])
    lines += _worst("Worst runs by limit margin", summary["worst"]["by_margin"], keys, "margin")
    if summary.get("grid"):
        grid_keys = list(summary["grid"][0]["values"])
        lines += ["## Grid", "", *_table([*grid_keys, "runs", "passed", "pass rate", f"median {main['name']}"], [
            [*(_cell(v, 5) for v in g["values"].values()), g["runs"], g["passed"], f"{g['pass_rate']:.0%}",
             _cell(g["median"])] for g in summary["grid"]]), ""]
    confirm = summary.get("confirm")
    if confirm:
        lines += _confirm_lines(confirm, base)
    figures = summary.get("figures") or {}
    if figures:
        lines += ["## Figures", ""]
        for name, path in figures.items():
            lines += [f"![{name}]({Path(os.path.relpath(path, base)).as_posix()})", ""]
    return "\n".join(lines).rstrip() + "\n"


def _confirm_lines(confirm: Mapping[str, Any], base: Path) -> list[str]:
    lines = ["## Confirmed on the rig", "",
             f"The {len(confirm['runs'])} worst runs again as a campaign on the ROS 2 nodes in lockstep "
             f"([report]({Path(os.path.relpath(confirm['report'], base)).as_posix()})): the batch metric next to "
             f"the rig's. Largest difference: {_cell(confirm['max_abs_difference'], 3)}"
             f" ({'agree' if confirm['agree'] else '**DO NOT AGREE**'} within {confirm['tolerance']:g}).", ""]
    rows = []
    for run in confirm["runs"]:
        for metric, values in run["metrics"].items():
            rows.append([run["run"], run["test"], run["status"], metric, _cell(values["batch"], 12),
                         _cell(values["rig"], 12), _cell(values["difference"], 3)])
    lines += _table(["run", "rig test", "rig status", "metric", "batch", "rig", "difference"], rows)
    return lines + [""]


def write_report(summary: Mapping[str, Any], path: Path) -> Path:
    """Write ``report.md`` next to the figures it links."""
    path.write_text(render_report(summary, path.parent))
    return path

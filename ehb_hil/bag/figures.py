"""Figures of a recorded run, like the paper's Fig. 15-17, and the comparison of several runs.

:func:`run_figures` writes PNGs (matplotlib's Agg canvas, no display): ``tracking.png`` (a) push-rod
displacement (mm), (b) drive-side gear angle (rad), (c) expected value and driven-gear angle (rad);
``errors.png`` z1 = x1 − x_d (true and measured) and x1 − r; ``estimates.png`` the controller's
parameter estimates against their true values; ``torque.png`` the control torque. Every injected
fault (:func:`~ehb_hil.bag.reader.fault_windows`) is a shaded span on each time axis, one colour and
one legend entry per kind, its kind written at the top of each figure's first axis. :func:`compare`
overlays runs (z1 and x1 against time) and writes their metrics as a Markdown and a JSON table
(``ehb-hil compare``). Bags hold SI units; only the push-rod axis is drawn in mm.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehb_hil.bag import BagError, format_value
from ehb_hil.bag.reader import FaultInterval, RunData, fault_windows, read_run
from ehb_hil.bag.score import EXIT_OK, EXIT_USAGE, OneLineParser, parse_or_exit, run_settings, score_run
from ehb_hil.core.controllers.ftac import nominal_prior
from ehb_hil.core.plant import PlantParams
from ehb_hil.core.sensors import push_rod_to_angle

__all__ = ["COMPARE_COLUMNS", "compare", "main", "run_figures", "true_estimate_values"]

#: Metrics of the true x1 shown in the comparison table, in order.
COMPARE_COLUMNS: tuple[str, ...] = ("max_abs_e_ideal", "max_abs_z1", "max_abs_z1_settled", "rms_z1",
                                    "overshoot", "peak_abs_u", "rms_u", "diverged")
_DPI = 100
#: Span colours of the fault kinds, in order of first appearance (away from the C0-C4 of the lines).
_FAULT_COLOURS: tuple[str, ...] = ("tab:orange", "tab:purple", "tab:olive", "tab:cyan", "tab:pink",
                                   "tab:brown", "tab:gray", "gold", "tab:red", "tab:green", "navy")


def _figure(rows: int, cols: int = 1, *, size: tuple[float, float] = (9.0, 7.0)):
    from matplotlib.figure import Figure

    # Fixed margins instead of a layout engine: constrained layout measured about half of the drawing
    # time (it re-measures every tick label), which the campaign pays on every test.
    fig = Figure(figsize=size, dpi=_DPI)
    height = size[1]
    fig.subplots_adjust(left=0.09 if cols == 1 else 0.06, right=0.98, bottom=0.5 / height + 0.02,
                        top=1.0 - 0.55 / height, hspace=0.45 if cols == 1 else 0.6, wspace=0.3)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    return fig, axes


def _save(fig, path: Path) -> Path:
    try:
        fig.savefig(path, dpi=_DPI)
    except OSError as exc:
        raise BagError(f"{path}: cannot write the figure: {exc.strerror or exc}") from None
    return path


class _FaultMarks:
    """Draws a run's fault intervals as shaded spans on time axes (one legend entry per kind)."""

    def __init__(self, faults: Sequence[FaultInterval], t: np.ndarray) -> None:
        finite = t[np.isfinite(t)] if t.size else t
        self.t_end = float(finite.max()) if finite.size else None
        self.t_start = float(finite.min()) if finite.size else None
        kinds = list(dict.fromkeys(f.kind for f in faults))
        self.colours = {kind: _FAULT_COLOURS[i % len(_FAULT_COLOURS)] for i, kind in enumerate(kinds)}
        self.spans: list[tuple[str, float, float]] = []
        for fault in faults:
            start, end = fault.start_s, fault.end_s
            if self.t_end is None or not math.isfinite(start):
                continue
            end = self.t_end if end is None or not math.isfinite(end) else min(end, self.t_end)
            start = max(start, self.t_start)
            if end < start:
                continue
            self.spans.append((fault.kind, start, end))

    def draw(self, ax, *, text: bool = False, legend: bool = True) -> None:
        """Shade every interval on `ax`; label the first of each kind (legend) and write the kinds."""
        from matplotlib.transforms import blended_transform_factory

        labelled: set[str] = set()
        for kind, start, end in self.spans:
            label = f"fault: {kind}" if legend and kind not in labelled else "_nolegend_"
            labelled.add(kind)
            colour = self.colours[kind]
            if end > start:
                ax.axvspan(start, end, color=colour, alpha=0.18, lw=0, label=label, zorder=0)
            else:  # a one-sample interval at the plot's end: a line
                ax.axvline(start, color=colour, alpha=0.5, lw=1.0, label=label, zorder=0)
            if text:
                ax.text(start, 0.98, f" {kind}", transform=blended_transform_factory(ax.transData, ax.transAxes),
                        rotation=90, va="top", ha="left", fontsize=7, color=colour, clip_on=True)


def true_estimate_values(params: PlantParams | None = None) -> dict[str, float]:
    """True value of each ``est_*`` column of the FTAC controller state (SI units).

    Parameters
    ----------
    params : PlantParams, optional
        The plant; Table 1 defaults if None.
    """
    prior = nominal_prior((params or PlantParams()).state_form_coefficients())
    return {f"est_{name}": value for name, value in prior.items()}


def run_figures(data: RunData, out_dir: str | Path, *, score: Mapping[str, Any] | None = None,
                params: PlantParams | None = None) -> dict[str, Path]:
    """Write the figures of one run.

    Parameters
    ----------
    data : RunData
        The run.
    out_dir : str or Path
        Directory for the PNGs (created).
    score : Mapping, optional, keyword-only
        Its :func:`~ehb_hil.bag.score.score_run` result, for titles.
    params : PlantParams, optional, keyword-only
        The true plant for the estimates' reference lines (Table 1 if None).

    Returns
    -------
    dict[str, Path]
        ``tracking``, ``errors``, ``torque`` and, if the controller state has ``est_*`` columns,
        ``estimates``.

    Every fault interval of :func:`~ehb_hil.bag.reader.fault_windows` is shaded on each time axis
    (an interval without an end runs to the end of the plot).
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BagError(f"{out}: cannot create the figure directory: {exc.strerror or exc}") from None
    lead, _ = run_settings(data)
    t = data.t
    title = str(score["test_name"]) if score else data.path.name
    written: dict[str, Path] = {}
    marks = _FaultMarks(fault_windows(data), t)

    fig, axes = _figure(3)
    (a,), (b,), (c,) = axes
    a.plot(t, data.push_rod * 1e3, lw=1.0, color="C0", label="push rod (decoded)")
    a.set_ylabel("push-rod displacement (mm)")
    a.set_title(f"{title}: (a) push-rod displacement")
    b.plot(t, data.x3, lw=1.0, color="C1", label="drive gear x3 (true)")
    if np.isfinite(data.hall).any():
        b.plot(t, data.hall, lw=0.8, color="C2", drawstyle="steps-post", label="Hall angle")
    b.set_ylabel("drive-side gear angle (rad)")
    b.set_title("(b) drive-side gear angle")
    c.plot(t, data.x_d, lw=1.2, color="k", label="expected x_d")
    c.plot(t, data.r, lw=0.8, ls="--", color="0.5", label="ideal r")
    c.plot(t, data.x1, lw=1.0, color="C3", label="driven gear x1 (true)")
    c.set_ylabel("angle (rad)")
    c.set_xlabel("time (s)")
    c.set_title("(c) expected value and driven-gear angle")
    for ax in (a, b, c):
        marks.draw(ax, text=ax is a)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    written["tracking"] = _save(fig, out / "tracking.png")

    fig, axes = _figure(2)
    (a,), (b,) = axes
    x1_measured = push_rod_to_angle(data.push_rod, lead)
    a.plot(t, data.x1 - data.x_d, lw=1.0, color="C3", label="z1 = x1 − x_d (true)")
    a.plot(t, x1_measured - data.x_d, lw=0.8, color="C0", alpha=0.8, label="z1 (measured x1)")
    a.set_ylabel("tracking error z1 (rad)")
    a.set_title(f"{title}: tracking error")
    b.plot(t, data.x1 - data.r, lw=1.0, color="C4", label="x1 − r (true)")
    b.set_ylabel("error to ideal profile (rad)")
    b.set_xlabel("time (s)")
    for ax in (a, b):
        marks.draw(ax, text=ax is a)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    written["errors"] = _save(fig, out / "errors.png")

    estimates = [name for name in data.state if name.startswith("est_")]
    if estimates:
        truth = true_estimate_values(params)
        cols = 4
        rows = math.ceil(len(estimates) / cols)
        fig, axes = _figure(rows, cols, size=(12.0, 2.0 * rows + 0.6))
        for ax, name in zip(axes.flat, estimates):
            ax.plot(t, data.state[name], lw=1.0, color="C0", label="estimate")
            if name in truth:
                ax.axhline(truth[name], color="C3", ls="--", lw=1.0, label="true")
            marks.draw(ax, legend=ax is axes.flat[0])
            ax.set_title(name, fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
        for ax in axes.flat[len(estimates):]:
            ax.set_visible(False)
        for col in range(cols):  # x labels under the lowest plotted axes of each column
            visible = [axes[row][col] for row in range(rows) if row * cols + col < len(estimates)]
            if visible:
                visible[-1].tick_params(labelbottom=True)
                visible[-1].set_xlabel("time (s)")
        axes.flat[0].legend(fontsize=7)
        fig.suptitle(f"{title}: parameter estimates (SI units of each coefficient) and true values")
        written["estimates"] = _save(fig, out / "estimates.png")

    fig, axes = _figure(1, size=(9.0, 3.5))
    ax = axes[0][0]
    ax.plot(t, data.u_command, lw=1.0, color="C0", label="command")
    if not np.array_equal(data.u_applied, data.u_command, equal_nan=True):
        ax.plot(t, data.u_applied, lw=0.8, ls="--", color="C1", label="applied")
    ax.set_ylabel("control torque u (N·m)")
    ax.set_xlabel("time (s)")
    ax.set_title(f"{title}: control torque")
    marks.draw(ax, text=True)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    written["torque"] = _save(fig, out / "torque.png")
    return written


def _labels(runs: Sequence[tuple[RunData, Mapping[str, Any]]]) -> list[str]:
    names = [str(score["test_name"]) for _, score in runs]
    if len(set(names)) < len(names):
        names = [f"{name} ({data.path.name})" for name, (data, _) in zip(names, runs)]
    if len(set(names)) < len(names):
        names = [str(data.path) for data, _ in runs]
    if len(set(names)) < len(names):  # one bag given twice
        names = [f"{name} #{i + 1}" for i, name in enumerate(names)]
    return names


def _cell(value: Any) -> str:
    return format_value(value, 4)


def compare(bag_dirs: Sequence[str | Path], out_dir: str | Path, *,
            thresholds: Any = None) -> dict[str, Any]:
    """Overlay several runs and tabulate their scores.

    Parameters
    ----------
    bag_dirs : sequence of str or Path
        The bags, at least one.
    out_dir : str or Path
        Output directory (created): ``compare_z1.png``, ``compare_x1.png``, ``compare.md``,
        ``compare.json``.
    thresholds : Thresholds or Mapping, optional, keyword-only
        Passed to :func:`~ehb_hil.bag.score.score_run`.

    Returns
    -------
    dict
        ``runs``: one row per bag (``label``, ``bag``, ``passed``, ``amplitude``, the true-x1
        metrics of :data:`COMPARE_COLUMNS`, ``max_abs_z1_measured``, ``dropped_samples``), and
        ``files``: the written paths.
    """
    if not bag_dirs:
        raise BagError("compare: give at least one bag")
    out = Path(out_dir)
    runs = []
    for bag in bag_dirs:
        data = read_run(bag)
        runs.append((data, score_run(data, thresholds=thresholds)))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BagError(f"{out}: cannot create the output directory: {exc.strerror or exc}") from None
    labels = _labels(runs)

    fig, axes = _figure(1, size=(9.0, 4.0))
    ax = axes[0][0]
    for i, (label, (data, _)) in enumerate(zip(labels, runs)):
        ax.plot(data.t, data.x1 - data.x_d, lw=1.0, color=f"C{i % 10}", label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tracking error z1 = x1 − x_d (rad)")
    ax.set_title("tracking error z1 (true x1)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    z1_png = _save(fig, out / "compare_z1.png")

    fig, axes = _figure(1, size=(9.0, 4.0))
    ax = axes[0][0]
    for i, (label, (data, _)) in enumerate(zip(labels, runs)):
        ax.plot(data.t, data.x1, lw=1.0, color=f"C{i % 10}", label=f"x1 {label}")
        ax.plot(data.t, data.r, lw=0.8, ls="--", color=f"C{i % 10}", alpha=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("driven-gear angle x1 (rad)")
    ax.set_title("driven-gear angle (solid) and ideal profile r (dashed)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    x1_png = _save(fig, out / "compare_x1.png")

    rows = []
    for label, (data, score) in zip(labels, runs):
        true = score["metrics"]["true"]
        row: dict[str, Any] = {"label": label, "bag": str(data.path), "passed": score["passed"],
                               "amplitude": score["amplitude"]}
        row.update({name: true[name] for name in COMPARE_COLUMNS})
        row["max_abs_z1_measured"] = score["metrics"]["measured"]["max_abs_z1"]
        row["dropped_samples"] = score["timing"]["dropped_samples"]
        rows.append(row)
    header = ["run", "pass", "amplitude (rad)", *[f"{n} ({_unit(n)})" if _unit(n) else n
                                                   for n in COMPARE_COLUMNS],
              "max_abs_z1 measured (rad)", "dropped samples"]
    lines = ["# Comparison", "", "Metrics of the true x1 (SI units).", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [row["label"], "PASS" if row["passed"] else "FAIL", row["amplitude"],
                 *[row[n] for n in COMPARE_COLUMNS], row["max_abs_z1_measured"], row["dropped_samples"]]
        lines.append("| " + " | ".join(_cell(c).replace("|", "\\|") for c in cells) + " |")
    lines += ["", f"![z1]({z1_png.name})", "", f"![x1]({x1_png.name})", ""]
    md = out / "compare.md"
    js = out / "compare.json"
    files = {"z1": str(z1_png), "x1": str(x1_png), "markdown": str(md), "json": str(js)}
    result = {"runs": rows, "files": files}
    try:
        md.write_text("\n".join(lines))
        js.write_text(json.dumps(result, indent=2, allow_nan=False))
    except OSError as exc:
        raise BagError(f"{out}: cannot write the table: {exc.strerror or exc}") from None
    return result


def _unit(metric: str) -> str:
    if metric in ("peak_abs_u", "rms_u"):
        return "N·m"
    if metric == "time_in_band_0p1":
        return "s"
    if metric == "diverged":
        return ""
    return "rad"


def main(argv: Sequence[str] | None = None, *, prog: str = "ehb-hil compare") -> int:
    """``ehb-hil compare BAG [BAG ...] [--out DIR]``: overlay runs and write their table.

    Returns
    -------
    int
        0 on success, 2 for bad input (one line on stderr).
    """
    parser = OneLineParser(prog=prog, description="Overlay recorded runs (z1 and x1 against time) and "
                           "write their metrics as Markdown and JSON tables.")
    parser.add_argument("bags", nargs="+", metavar="BAG", help="bag directories")
    parser.add_argument("--out", default="compare", metavar="DIR", help="output directory (default: compare)")
    args = parse_or_exit(parser, argv)
    if isinstance(args, int):
        return args
    try:
        result = compare(args.bags, args.out)
    except BagError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(Path(result["files"]["markdown"]).read_text())
    return EXIT_OK


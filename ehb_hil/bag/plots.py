"""Figures of one recorded run, like the paper's Fig. 15-17 (``ehb-hil score --plots``).

:func:`run_figures` writes PNGs (matplotlib's Agg canvas, no display): ``tracking.png`` (a) push-rod
displacement (mm), (b) drive-side gear angle (rad), (c) expected value and driven-gear angle (rad);
``errors.png`` z1 = x1 − x_d (true and measured) and x1 − r; ``estimates.png`` the controller's
parameter estimates against their true values; ``torque.png`` the control torque. Every injected
fault (:func:`~ehb_hil.bag.reader.fault_windows`) is a shaded span on each time axis, one colour and
one legend entry per kind, its kind written at the top of each figure's first axis. Bags hold SI
units; only the push-rod axis is drawn in mm. :func:`figure_grid` and :func:`save_figure` are the
canvas of every figure of the bag tools (:mod:`ehb_hil.bag.compare` overlays runs with them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehb_hil.bag import BagError
from ehb_hil.bag.reader import FaultInterval, RunData, fault_windows, plant_parameters
from ehb_hil.bag.settings import run_settings
from ehb_hil.core.controllers.ftac import nominal_prior
from ehb_hil.core.plant import PlantParams
from ehb_hil.core.sensors import push_rod_to_angle

__all__ = ["figure_grid", "run_figures", "save_figure", "true_estimate_values"]

_DPI = 100
#: Span colours of the fault kinds, in order of first appearance (away from the C0-C4 of the lines).
_FAULT_COLOURS: tuple[str, ...] = ("tab:orange", "tab:purple", "tab:olive", "tab:cyan", "tab:pink",
                                   "tab:brown", "tab:gray", "gold", "tab:red", "tab:green", "navy")


def figure_grid(rows: int, cols: int = 1, *, size: tuple[float, float] = (9.0, 7.0)):
    from matplotlib.figure import Figure

    # Fixed margins instead of a layout engine: constrained layout measured about half of the drawing
    # time (it re-measures every tick label), which the campaign pays on every test.
    fig = Figure(figsize=size, dpi=_DPI)
    height = size[1]
    fig.subplots_adjust(left=0.09 if cols == 1 else 0.06, right=0.98, bottom=0.5 / height + 0.02,
                        top=1.0 - 0.55 / height, hspace=0.45 if cols == 1 else 0.6, wspace=0.3)
    # Titles at a fixed height (the axes' top; auto-positioning measures every axis's tick labels at
    # each draw to dodge labels these figures never put on top): the same pixels, a quarter less time.
    from matplotlib import rc_context

    with rc_context({"axes.titley": 1.0}):
        axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    return fig, axes


def save_figure(fig, path: Path) -> Path:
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


def recorded_plant(data: RunData) -> PlantParams | None:
    """The true plant of a run, from the plant parameters its ``run.yaml`` recorded (None without)."""
    parameters = plant_parameters(data.meta) if isinstance(data.meta, Mapping) else None
    if not parameters:
        return None
    try:
        return PlantParams(**{f: float(parameters[f]) for f in PlantParams.__dataclass_fields__ if f in parameters})
    except (TypeError, ValueError):
        return None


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
        The true plant for the estimates' reference lines (if None, the plant the run's ``run.yaml``
        recorded, else Table 1).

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

    fig, axes = figure_grid(3)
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
    written["tracking"] = save_figure(fig, out / "tracking.png")

    fig, axes = figure_grid(2)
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
    written["errors"] = save_figure(fig, out / "errors.png")

    estimates = [name for name in data.state if name.startswith("est_")]
    if estimates:
        truth = true_estimate_values(params or recorded_plant(data))
        cols = 4
        rows = math.ceil(len(estimates) / cols)
        fig, axes = figure_grid(rows, cols, size=(12.0, 2.0 * rows + 0.6))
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
        written["estimates"] = save_figure(fig, out / "estimates.png")

    fig, axes = figure_grid(1, size=(9.0, 3.5))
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
    written["torque"] = save_figure(fig, out / "torque.png")
    return written

"""The reference node's sampling without ROS: which sample answers a time, and the node's health."""

from __future__ import annotations

from typing import Any

from ehb_hil.core.reference import Reference
from ehb_hil.nodes.logic.stats import RejectionCounts
from ehb_hil.topics import TOPIC_CLOCK, TOPIC_REFERENCE
from ehb_hil.wire import CLOCK_REJECT_REASONS

__all__ = ["ReferenceLogic", "Sample", "taylor_sample", "GRID_TOLERANCE"]

NAN = float("nan")
#: A /clock time within this of a grid point (s) uses the precomputed row (the plant's t_k = k/rate
#: rounded to whole ns is always within 1 ns of it).
GRID_TOLERANCE = 1e-6
#: x_d, x_d', x_d'', x_d''', x_d'''' (rad, rad/s, …, rad/s⁴) and the ideal profile r (rad).
Sample = tuple[float, float, float, float, float, float]


def taylor_sample(row: Sample, delta: float, r: float) -> Sample:
    """x_d … x_d'''' at t_k + delta from the table row at t_k, by Taylor expansion in its derivatives.

    Parameters
    ----------
    row : tuple of 6 float
        (x_d, x_d', x_d'', x_d''', x_d'''', r) at t_k (rad, rad/s, …, rad/s⁴, rad).
    delta : float
        Offset from t_k (s); at most half a grid period when the nearest row is used.
    r : float
        The ideal profile at t_k + delta (rad), evaluated exactly by the caller.

    Returns
    -------
    tuple of 6 float
        The expanded sample. Derivative j keeps the 4 − j terms the table holds, so its error is
        about x_d^(5)·delta^(5−j)/(5−j)!: negligible for x_d … x_d''', and at most ~2 % of x_d''''
        next to a half-sine cusp for half a 1 ms period (σ = 30 ms). Realtime timing jitter is larger.
    """
    x0, x1, x2, x3, x4, _ = row
    d = delta
    d2 = d * d * 0.5
    d3 = d2 * d / 3.0
    d4 = d3 * d * 0.25
    return (x0 + x1 * d + x2 * d2 + x3 * d3 + x4 * d4,
            x1 + x2 * d + x3 * d2 + x4 * d3,
            x2 + x3 * d + x4 * d2,
            x3 + x4 * d,
            x4,
            r)


class ReferenceLogic:
    """The reference node's table, sample choice and counters: a mixin of its node class.

    For :class:`~ehb_hil.nodes.reference_node.ReferenceNode`. Any valid /clock time has its sample
    (0 before the lead-in, the last one held past the end), and the node keeps no state between
    samples, so a time older than the previous one is answered too, with its own sample and stamp
    (counted as ``clock_backwards``): the controller, which does keep state, rejects a reference
    older than its latest.
    """

    def _init_logic(self, reference: Reference, rate: float, mode: str) -> None:
        """The state of a fresh reference node publishing ``reference`` on a grid of ``rate`` (Hz)."""
        self._mode: str = mode
        self._reference = reference
        self._rate: float = rate
        self._table = reference.table(1.0 / rate)
        self._n = len(self._table)
        self._end = reference.run_duration
        # The table's last row (at or just past lead_in + duration) is held after the end.
        self._t_last = (self._n - 1) / rate
        self._last = self._table.sample(self._n - 1)
        self._published = 0
        self._off_grid = 0       # lockstep: samples evaluated off the table grid
        self._held = 0           # samples past the end (the last one held)
        self._run_time = NAN     # run time of the latest sample (s)
        self._first_tick_ns: int | None = None
        # Matched subscriptions the first sample waits for (set by the node from wait_for_recorder).
        self._subscribers_needed = 0
        # Lockstep input: the latest accepted /clock (ns), and the rejected ones by reason.
        self._clock_ns = -1
        self._clock_backwards = 0
        self._rejections = RejectionCounts(("clock",), CLOCK_REJECT_REASONS)
        self._stamp_ns = 0       # header stamp of the latest sample (integer ns)

    def _on_grid_sample(self, t: float) -> Sample:
        """The sample at run time t (s): a table row on the grid, else evaluated exactly."""
        if t >= self._t_last - GRID_TOLERANCE:
            if t > self._t_last + GRID_TOLERANCE:
                self._held += 1
            return self._last
        k = round(t * self._rate)
        if k >= 0 and abs(t - k / self._rate) <= GRID_TOLERANCE:
            return self._table.sample(k)
        self._off_grid += 1
        xd, r = self._reference.evaluate(t)
        return (*xd.tolist(), r)  # type: ignore[return-value]

    def _status(self, mark: bool) -> tuple[str, str, dict[str, Any]]:
        """(level, message, values) of the /diagnostics status; ``mark``: a periodic report."""
        level = "OK"
        if self._published == 0:
            if self._mode == "lockstep":
                message = f"waiting for {TOPIC_CLOCK}"
            else:
                message = (f"waiting for {self._subscribers_needed} subscribers on {TOPIC_REFERENCE} "
                           "(the controller, and the recorder with wait_for_recorder) to start the profile")
        elif self._run_time > self._t_last:
            message = "past the end of the profile: holding the last sample"
        else:
            message = "publishing"
        rejections = self._rejections
        rejected = rejections.since_mark
        if rejected:
            level = "WARN"
            message = (f"{rejected} {TOPIC_CLOCK} messages rejected since the last report "
                       f"(last {rejections.last}); {message}")
        if mark:
            rejections.set_mark()
        values = {"mode": self._mode, "samples_published": self._published, "run_time": self._run_time,
                  "profile_duration": self._end, "publish_rate": self._rate,
                  "off_grid_evaluations": self._off_grid, "held_samples": self._held,
                  "profile": self._reference.spec.profile,
                  "rejected_messages": rejections.total, "last_rejected": rejections.last,
                  **rejections.by_key, "clock_backwards": self._clock_backwards}
        return level, message, values

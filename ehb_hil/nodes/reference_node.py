"""The ``reference`` node: the desired driven-gear angle and its derivatives on ``/ehb/reference``.

The profile comes from :func:`ehb_hil.core.build.build_reference` (lag-free Gaussian smoothing of
the ideal profile, docs/model.md#the-reference) and is precomputed on the grid t_k = k / publish_rate. Each message is
a ``trajectory_msgs/JointTrajectory`` for the joint ``driven_gear`` with one point: positions [x_d],
velocities [x_d'], accelerations [x_d''], effort [x_d''', x_d'''', r] (r: the ideal, unsmoothed
profile) and time_from_start = the sample's run time.

Lockstep (``clock_mode = lockstep``)
    Each ``/clock`` message (the plant's sample time t) gets the sample for t with the clock's exact
    stamp: the table row k = round(t·publish_rate) when t is on that grid within 1 µs, else
    :meth:`Reference.evaluate` (t). A repeated ``/clock`` is answered again (the plant's resend).
    A malformed ``/clock`` or an invalid time is not answered and is counted on ``/diagnostics``
    (``rejected_clock_<reason>``, level WARN in the period it happened; see
    :data:`ehb_hil.wire.CLOCK_REJECT_REASONS`).
Realtime (``clock_mode = realtime``)
    A node-clock timer at publish_rate publishes the sample of run time t = now − first tick,
    stamped now; the first tick is the first at which the controller subscribes (and a recorder,
    with ``wait_for_recorder``), so the profile never starts before its listeners hear it. Each
    sample comes from the nearest table row by a Taylor expansion in the table's own derivatives
    (see :func:`ehb_hil.nodes.logic.reference.taylor_sample`).

Past the end of the profile (after the table's last row, the grid point nearest lead_in + duration)
the last sample is held. The sample choice and the counters are
:class:`ehb_hil.nodes.logic.reference.ReferenceLogic`'s, which this node class inherits. The message is
serialised once (:func:`~ehb_hil.nodes.common.cdr_template`) and each sample patches its stamps and
values; ``/clock`` is read from its wire bytes (:func:`ehb_hil.wire.clock_from_cdr`).
"""

from __future__ import annotations

from typing import Any, Sequence

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ehb_hil.core.build import build_reference
from ehb_hil.params import ParamError, check_consistency
from ehb_hil.nodes.common import (
    RIG_QOS, TOPIC_CLOCK, TOPIC_DIAGNOSTICS, TOPIC_REFERENCE, RawPublisher, StartupError, cdr_template,
    declare_schema_parameters, diagnostic_status, node_clock_reader, run_node, stamp_from_ns,
)
from ehb_hil.nodes.logic.reference import ReferenceLogic, Sample, taylor_sample
from ehb_hil.wire import NS_PER_S, Rejected, clock_from_cdr

__all__ = ["ReferenceNode", "main", "JOINT_NAME"]

NODE_NAME = "reference"
STATUS_NAME = "ehb_hil/reference"
JOINT_NAME = "driven_gear"

_DIAGNOSTICS_PERIOD = 1.0  # s of wall time


class ReferenceNode(ReferenceLogic, Node):
    """Publishes the reference samples (node name ``reference``).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``parameter_overrides`` for tests).

    Raises
    ------
    StartupError
        A parameter or the parameter set is invalid.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        p = declare_schema_parameters(self, NODE_NAME)
        mode, rate = p["clock_mode"], p["publish_rate"]
        try:
            # The rules that involve the reference alone (lead-in vs σ, σ = 0 only for raised_cosine);
            # the other nodes are given values that agree with it.
            check_consistency({"reference": p, "plant": {"sample_rate": rate, "clock_mode": mode},
                               "controller": {"control_rate": rate, "clock_mode": mode}})
            reference = build_reference(p)
        except (ParamError, ValueError) as exc:
            raise StartupError(str(exc)) from None
        self._init_logic(reference, rate, mode)

        # One message, serialised once; each sample patches stamp, time_from_start and the values.
        point = JointTrajectoryPoint(positions=[0.0], velocities=[0.0], accelerations=[0.0],
                                     effort=[0.0, 0.0, 0.0], time_from_start=Duration())
        msg = JointTrajectory(joint_names=[JOINT_NAME], points=[point])
        msg.header.stamp = Time()
        self._cdr = cdr_template(msg, stamps=[msg.header.stamp, point.time_from_start],
                                 slots=[(point.positions, 0), (point.velocities, 0), (point.accelerations, 0),
                                        (point.effort, 0), (point.effort, 1), (point.effort, 2)])
        self._publisher = RawPublisher(self.create_publisher(JointTrajectory, TOPIC_REFERENCE, RIG_QOS))
        self._diag_pub = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, RIG_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(_DIAGNOSTICS_PERIOD, self._on_diagnostics, clock=self._steady)

        # Lockstep with a recorder: samples are answered only once the recorder hears them too (the
        # plant resends an unanswered /clock sample, so nothing is lost by ignoring early ones).
        # Realtime: the profile is the test's clock, so it starts only once the controller (and the
        # recorder) hear it; on a loaded machine discovery took 0.9 s, a profile the controller
        # never saw the start of.
        recorder = 1 if p["wait_for_recorder"] else 0
        if self._mode == "lockstep":
            self._subscribers_needed = 1 + recorder if recorder else 0
        else:
            self._subscribers_needed = 1 + recorder
        if self._mode == "lockstep":
            # raw: the stamp is read from the wire bytes (no Python message per sample).
            self._clock_sub = self.create_subscription(ClockMsg, TOPIC_CLOCK, self._on_clock, RIG_QOS, raw=True)
            self.get_logger().info(f"lockstep: answering {TOPIC_CLOCK}, {self._n} samples on a "
                                   f"{self._rate:g} Hz grid, {self._end:.4f} s")
        else:
            self._now_ns = node_clock_reader(self)
            self._timer = self.create_timer(1.0 / self._rate, self._on_tick)
            self.get_logger().info(f"realtime at {self._rate:g} Hz, {self._end:.4f} s")

    # ------------------------------------------------------------------------------ samples
    def _publish(self, stamp_ns: int, run_ns: int, sample: Sample) -> None:
        cdr = self._cdr
        buffer, pack = cdr.buffer, cdr.pack_double
        stamps, offsets = cdr.stamp_offsets, cdr.slot_offsets
        cdr.pack_stamp(buffer, stamps[0], *divmod(stamp_ns, NS_PER_S))
        cdr.pack_stamp(buffer, stamps[1], *divmod(run_ns, NS_PER_S))
        for offset, value in zip(offsets, sample):
            pack(buffer, offset, value)
        self._publisher.publish(cdr.payload())
        self._stamp_ns = stamp_ns
        self._published += 1

    def _on_clock(self, data: bytes) -> None:
        if self._subscribers_needed:
            if self._publisher.get_subscription_count() < self._subscribers_needed:
                return
            self._subscribers_needed = 0
            self.get_logger().info("the controller and a recorder subscribe: answering /clock")
        try:
            sec, nanosec = clock_from_cdr(data)
        except Rejected as exc:
            self._reject(exc.reason)
            return
        ns = sec * NS_PER_S + nanosec
        if ns < self._clock_ns:
            self._clock_backwards += 1
        self._clock_ns = ns
        t = ns * 1e-9
        self._run_time = t
        # The clock's exact stamp (no float round trip), so equal samples carry equal stamps.
        self._publish(ns, ns, self._on_grid_sample(t))

    def _on_tick(self) -> None:
        now_ns = self._now_ns()
        if self._first_tick_ns is None:
            if self._publisher.get_subscription_count() < self._subscribers_needed:
                return
            self._first_tick_ns = now_ns
            self.get_logger().info(f"{self._subscribers_needed} subscribers on {TOPIC_REFERENCE}: "
                                   "the profile starts")
        run_ns = now_ns - self._first_tick_ns
        t = run_ns * 1e-9
        self._run_time = t
        if t >= self._t_last:
            self._held += 1
            sample = self._last
            if self._held == 1:
                self._on_diagnostics(mark=False)  # the profile's end, at once: a campaign stops the test on it
        else:
            # Nearest row, expanded to t: exact evaluation costs 75-210 µs per call, too much at 1 kHz.
            k = round(t * self._rate)
            r = float(self._reference.ideal(t))
            sample = taylor_sample(self._table.sample(k), t - k / self._rate, r)
        self._publish(now_ns, run_ns, sample)

    def _reject(self, reason: str) -> None:
        """Count a rejected /clock message (not answered); the first since a report publishes one."""
        if self._rejections.count("clock", reason):
            self.get_logger().warning(f"rejected a {TOPIC_CLOCK} message ({reason}): not answered",
                                      throttle_duration_sec=1.0)
            self._on_diagnostics(mark=False)

    # ------------------------------------------------------------------------------ diagnostics
    def _on_diagnostics(self, mark: bool = True) -> None:
        level, message, values = self._status(mark)
        array = DiagnosticArray()
        if self._mode == "lockstep":
            # The latest sample time (0 before the first): the rig's time base, never the wall clock.
            array.header.stamp = stamp_from_ns(self._stamp_ns)
        else:
            array.header.stamp = self.get_clock().now().to_msg()
        array.status = [diagnostic_status(STATUS_NAME, level, message, values)]
        self._diag_pub.publish(array)

    def close(self) -> None:
        """Log a one-line summary (called by :func:`run_node` after the spin ends)."""
        self.get_logger().info(f"{self._published} samples published, run time {self._run_time:.4f} s, "
                               f"{self._off_grid} off-grid, {self._held} held past the end, "
                               f"{self._rejections.total} {TOPIC_CLOCK} messages rejected")


def main(args: Sequence[str] | None = None) -> int:
    """Run the reference node until SIGINT/SIGTERM; returns the exit status (2: bad parameter)."""
    return run_node(lambda: ReferenceNode(), args, prog=NODE_NAME)


if __name__ == "__main__":
    raise SystemExit(main())

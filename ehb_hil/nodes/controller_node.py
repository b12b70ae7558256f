"""The controller node: state observer and control law between the rig's sensors and the motor.

It subscribes to the Hall sensor, the push rod and the reference (raw bytes, decoded by
:mod:`ehb_hil.wire`), runs the observer and the law built by :mod:`ehb_hil.core.build` from its
``controller`` parameters through :class:`~ehb_hil.core.guard.ControlGuard` (the same objects and the
same order of calls as :func:`ehb_hil.core.offline.run_closed_loop`), and publishes the motor torque
on ``/ehb/command`` and its internals on ``/ehb/controller/state``.

When it computes (lockstep: sample by sample as the plant publishes them; realtime: on a timer at
``control_rate``), what a stale or malformed input does, and the figures on /diagnostics are
:class:`ehb_hil.nodes.logic.controller.ControllerLogic`'s, which this node class inherits; the node adds the
ROS wiring. Each rejected input message is counted by input and reason (``rejected_<input>_<reason>``
on /diagnostics, level WARN in a period with rejections); nothing a message holds can make a
callback raise.
"""

from __future__ import annotations

from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from ehb_hil.core.build import build_law, build_observer
from ehb_hil.core.guard import ControlGuard
from ehb_hil.topics import RECORDER_NODE, TOPIC_FAULTS
from ehb_hil.nodes.common import (
    NAN, RIG_QOS, TOPIC_COMMAND, TOPIC_CONTROLLER_STATE, TOPIC_DIAGNOSTICS, TOPIC_HALL, TOPIC_PUSH_ROD,
    TOPIC_REFERENCE, RawPublisher, StartupError, cdr_template, declare_schema_parameters, diagnostic_status,
    joint_state, joint_state_template, node_clock_reader, run_node, stamp_from_ns,
)
from ehb_hil.nodes.logic.controller import ControllerLogic

__all__ = ["ControllerNode", "main"]

_NODE_NAME = "controller"
_STATUS_NAME = "ehb_hil/controller"
_STATE_NAMES = ("x1_hat", "x2_hat", "x3_hat", "x4_hat")


class ControllerNode(ControllerLogic, Node):
    """ROS 2 node ``controller``: observer + control law, in lockstep or realtime.

    Parameters are the schema's ``controller`` node (:data:`ehb_hil.params.SCHEMA`), declared
    through :func:`declare_schema_parameters`; a bad value raises :class:`StartupError`. ``kwargs``
    go to :class:`rclpy.node.Node` (e.g. ``context`` and ``parameter_overrides`` for tests).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(_NODE_NAME, **kwargs)
        try:
            params = declare_schema_parameters(self, _NODE_NAME)
            try:
                self._observer = build_observer(params)
                law = build_law(params)
            except ValueError as exc:
                raise StartupError(f"{_NODE_NAME}: {exc}") from None
        except StartupError:
            self.destroy_node()  # run_node never got the node, so it cannot destroy it
            raise
        self._init_logic(params, ControlGuard(self._observer, law, 1.0 / params["control_rate"]))

        # Messages serialised once (CdrTemplate): each cycle patches the stamp and the values in
        # place and publishes the bytes. rclpy's conversion of a Python JointState (the state
        # message has ~25 names) cost more per cycle than the observer and the law together.
        self._command_cdr = joint_state_template(("motor",), effort=1)
        self._command_cdr.set(0, 0.0)  # the command before the first cycle: 0 N·m, stamp 0
        self._command_bytes = self._command_cdr.payload()
        labels = tuple(self._law.telemetry_labels)
        n_state = len(_STATE_NAMES) + len(labels)
        state = joint_state(Time(), _STATE_NAMES + labels, (NAN,) * n_state)
        self._state_cdr = cdr_template(state, stamps=[state.header.stamp],
                                       slots=[(state.position, i) for i in range(n_state)])
        self._state_values = self._state_cdr.contiguous_doubles()

        self._command_pub = RawPublisher(self.create_publisher(JointState, TOPIC_COMMAND, RIG_QOS))
        self._state_pub = RawPublisher(self.create_publisher(JointState, TOPIC_CONTROLLER_STATE, RIG_QOS))
        self._diag_pub = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, RIG_QOS)
        if self._mode == "lockstep":
            hall_cb, rod_cb, ref_cb = self._on_hall_lockstep, self._on_rod_lockstep, self._on_ref_lockstep
        else:
            hall_cb, rod_cb, ref_cb = self._on_hall_realtime, self._on_rod_realtime, self._on_ref_realtime
        self.create_subscription(JointState, TOPIC_HALL, hall_cb, RIG_QOS, raw=True)
        self.create_subscription(JointState, TOPIC_PUSH_ROD, rod_cb, RIG_QOS, raw=True)
        self.create_subscription(JointTrajectory, TOPIC_REFERENCE, ref_cb, RIG_QOS, raw=True)
        if self._mode == "lockstep":
            # The plant declares its sensor dropouts (a sample it did not publish) here.
            self.create_subscription(DiagnosticArray, TOPIC_FAULTS, self._on_faults_lockstep, RIG_QOS)
        # Diagnostics on the steady wall clock in both modes: lockstep simulated time runs at its
        # own pace, and a ROS-time timer would stop if someone set use_sim_time.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(params["diagnostics_period"], self._publish_diagnostics, clock=self._steady)
        self._clock = self.get_clock()
        self._now_ns = node_clock_reader(self)  # realtime: the future bound on input stamps
        if self._mode == "realtime":
            self.create_timer(self._dt, self._on_tick)
        self.get_logger().info(
            f"{self._mode} {self._controller_type} controller at {self._rate:g} Hz, "
            f"sensor_timeout {self._timeout_s * 1e3:g} ms")

    def _reject(self, source: str, reason: str) -> None:
        """Count one rejected message of ``source`` (an input of :data:`~ehb_hil.nodes.logic.controller.INPUTS`).

        The first rejection since the last periodic report publishes /diagnostics at once (level
        WARN, unless a fault makes it ERROR) and logs one line (throttled); the others only count.
        """
        if self._rejections.count(source, reason):
            self.get_logger().warning(f"rejected a {source} message ({reason}): not used",
                                      throttle_duration_sec=1.0)
            if not self._fault_active:
                self._publish_diagnostics(mark=False)

    def _recorder_listening(self) -> bool:
        """Whether the recorder (by its node name, :data:`RECORDER_NODE`) hears the command and the state."""
        return all(any(info.node_name == RECORDER_NODE for info in self.get_subscriptions_info_by_topic(pub.topic_name))
                   for pub in (self._command_pub, self._state_pub))

    def _fault_changed(self) -> None:
        """Log and publish at once on entering or leaving the zero-torque state (rare)."""
        if self._fault_active:
            text = self._note_fault_entry()
            if self._waiting_first:
                self.get_logger().info(f"waiting for {text}: commanding 0 N·m", throttle_duration_sec=1.0)
            else:
                self.get_logger().error(f"{text}: commanding 0 N·m", throttle_duration_sec=1.0)
        else:
            self.get_logger().info("inputs fresh again: controlling", throttle_duration_sec=1.0)
        self._publish_diagnostics(mark=False)

    def _publish_diagnostics(self, mark: bool = True) -> None:
        """/diagnostics 'ehb_hil/controller': the figures since the previous periodic report."""
        level, message, values = self._window_figures(mark)
        array = DiagnosticArray()
        # The node's time base: in lockstep the sample time it has reached (the rig's clock, which
        # every other message carries), in realtime its node clock.
        array.header.stamp = (stamp_from_ns(max(self._answered_ns, 0)) if self._mode == "lockstep"
                              else self._clock.now().to_msg())
        array.status = [diagnostic_status(_STATUS_NAME, level, message, values)]
        self._publish(self._diag_pub, array)

    def close(self) -> None:
        """Log the run's summary (same figures as /diagnostics over all cycles kept)."""
        self.get_logger().info(self._summary())


def main(args: list[str] | None = None) -> int:
    """Run the controller node until SIGINT/SIGTERM; exit status 2 on a bad parameter."""
    return run_node(lambda: ControllerNode(), args, prog="controller")


if __name__ == "__main__":
    raise SystemExit(main())

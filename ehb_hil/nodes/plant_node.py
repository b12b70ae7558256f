"""The ``plant`` node: the emulated gear drive and its sensors on the rig's topics.

It owns the mechanics (:class:`~ehb_hil.core.plant.Plant`) and the two position sensors (Hall on the
motor, PWM push rod on the driven gear), all built by :mod:`ehb_hil.core.build` from the ``plant``
parameters. It publishes ``/ehb/sensors/hall``, ``/ehb/sensors/push_rod`` and ``/ehb/truth``, applies
``/ehb/command`` and, in lockstep, owns ``/clock``.

Lockstep (``clock_mode = lockstep``)
    Once the graph is up (the command subscription has a publisher and the Hall publisher a
    subscriber), sample by sample: /clock t_k, the sensors of k, and the command stamped t_k steps
    the plant by one period. An unanswered sample is published again every
    ``lockstep_resend_period`` of wall time. With ``wait_for_recorder`` the plant also paces itself
    on the recorder's ``/recorder/written`` progress (a starved recorder slows the rig down instead
    of falling behind it, and a SIGKILLed recorder loses no more than ``recorder_max_lead``); once no
    recorder publishes progress any more, the plant goes on unpaced. Two runs with one
    configuration publish identical ``/ehb/truth``.
Realtime (``clock_mode = realtime``)
    A node-clock timer at sample_rate steps the plant by the elapsed time and publishes the
    sensors and the truth stamped now; a command older than ``command_timeout`` holds 0 N·m.

The sampling, the commands, the pacing and the counters are
:class:`ehb_hil.nodes.logic.plant.PlantLogic`'s, which this node class inherits; the node adds the ROS
wiring. Faults (:mod:`ehb_hil.core.faults`): each kind is active while run time ∈
[fault.<kind>_start, fault.<kind>_end); the sensors and the plant go through the offline runner's
:class:`~ehb_hil.core.faults.FaultInjector`. During a dropout the sensor still measures but no
message is published; a lost command answers its sample with 0 N·m in lockstep and is ignored in
realtime. Every fault parameter is settable at run time and takes effect from the next sample. The
state of every configured kind is published on ``/ehb/faults`` (one status ``ehb_hil/fault/<kind>``
each, WARN while active) at start-up, at each activation and deactivation (stamped with the sample
time of the change) and at each change of a fault parameter.

Hot path: the per-sample messages are serialised once by rclpy (:func:`~ehb_hil.nodes.common.cdr_template`)
and only their stamp and values are patched and published as bytes; the command is read from its
wire bytes (:func:`ehb_hil.wire.parse_command`, rejections counted as ``commands_rejected_<reason>``).
"""

from __future__ import annotations

import time
from typing import Any, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from ehb_hil.core.build import build_faults, build_hall, build_plant, build_push_rod
from ehb_hil.core.faults import FAULT_KINDS
from ehb_hil.core.faults import FAULT_PARAMETERS as _CORE_FAULT_PARAMETERS
from ehb_hil.params import ParamError
from ehb_hil.nodes.common import (
    RIG_QOS, TOPIC_CLOCK, TOPIC_COMMAND, TOPIC_DIAGNOSTICS, TOPIC_HALL, TOPIC_PUSH_ROD, TOPIC_RECORDER_WRITTEN,
    TOPIC_TRUTH, RawPublisher, StartupError, cdr_template, declare_schema_parameters, diagnostic_status,
    joint_state_template, node_clock_reader, ns_from_seconds, run_node, stamp_from_ns,
)
from ehb_hil.nodes.logic.plant import (COMPLETE, DIVERGED, REJECT_REASONS, RUNNING, WAITING, PlantLogic,
                              check_plant_consistency)
from ehb_hil.topics import FAULT_STATUS_PREFIX, TOPIC_CONTROLLER_STATE, TOPIC_FAULTS

__all__ = ["PlantNode", "main", "FAULT_PARAMETERS", "REJECT_REASONS"]

NODE_NAME = "plant"
STATUS_NAME = "ehb_hil/plant"
#: Parameters that may change while the node runs (fault injection): every fault window and value.
FAULT_PARAMETERS: tuple[str, ...] = _CORE_FAULT_PARAMETERS
_DIAGNOSTICS_PERIOD = 1.0  # s of wall time
# Lockstep housekeeping (graph check, resends) polls at most this often (s of wall time).
_MAX_POLL_PERIOD = 0.01
# Realtime: at most one timeout/resume log line per this many seconds (a jittery link flaps).
_LOG_THROTTLE = 1.0


class PlantNode(PlantLogic, Node):
    """The plant and sensor emulation of the rig (node name ``plant``).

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
        self._params = declare_schema_parameters(self, NODE_NAME, settable=FAULT_PARAMETERS,
                                                 on_change=self._on_parameter_change)
        p = self._params
        try:
            check_plant_consistency(p)
            self._plant = build_plant(p)
            self._hall = build_hall(p)
            self._push_rod = build_push_rod(p)
            self._faults = build_faults(p, self._plant, self._hall, self._push_rod)
        except (ParamError, ValueError) as exc:
            raise StartupError(str(exc)) from None
        self._schedule = self._faults.schedule
        self._init_logic(p)

        # The per-sample messages, serialised once (every array filled, NaN where not measured);
        # each sample patches the stamp and the values and publishes the bytes.
        self._hall_cdr = joint_state_template(("drive_gear",), position=1)
        self._push_rod_cdr = joint_state_template(("push_rod", "pwm_duty"), position=2)
        self._truth_cdr = joint_state_template(("driven_gear", "drive_gear"), position=2, velocity=2, effort=2)
        clock_msg = ClockMsg()
        self._clock_cdr = cdr_template(clock_msg, stamps=[clock_msg.clock])
        self._hall_pub = RawPublisher(self.create_publisher(JointState, TOPIC_HALL, RIG_QOS))
        self._push_rod_pub = RawPublisher(self.create_publisher(JointState, TOPIC_PUSH_ROD, RIG_QOS))
        self._truth_pub = RawPublisher(self.create_publisher(JointState, TOPIC_TRUTH, RIG_QOS))
        self._diag_pub = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, RIG_QOS)
        self._faults_pub = self.create_publisher(DiagnosticArray, TOPIC_FAULTS, RIG_QOS)
        self._faults.at_time(0.0)  # the torque limit of t = 0 before any step
        for kind in self._schedule.empty_windows():
            self.get_logger().warning(f"fault {kind}: its window [{self._schedule.window(kind)[0]:g}, "
                                      f"{self._schedule.window(kind)[1]:g}) s holds no sample")

        # Wall-clock housekeeping runs on the steady clock: it works with or without use_sim_time
        # and is immune to system clock jumps.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(_DIAGNOSTICS_PERIOD, self._on_diagnostics, clock=self._steady)
        if self._mode == "lockstep":
            self._wire_lockstep()
        else:
            self._wire_realtime(p["command_timeout"])

    def _wire_lockstep(self) -> None:
        """/clock, the recorder's progress and the command; the resend poll (sample 0 waits for the graph)."""
        self._clock_pub = RawPublisher(self.create_publisher(ClockMsg, TOPIC_CLOCK, RIG_QOS))
        if self._max_lead_ns is not None:
            self._written_sub = self.create_subscription(JointState, TOPIC_RECORDER_WRITTEN,
                                                         self._on_written, RIG_QOS)
        # raw: the wire bytes, read by parse_command (no Python message per sample).
        self._command_sub = self.create_subscription(JointState, TOPIC_COMMAND, self._on_command_lockstep,
                                                     RIG_QOS, raw=True)
        poll = min(_MAX_POLL_PERIOD, self._resend_period / 4.0)
        self._poll_timer = self.create_timer(poll, self._on_poll_lockstep, clock=self._steady)
        self.get_logger().info(
            f"lockstep at {self._rate:g} Hz: waiting for a {TOPIC_COMMAND} publisher and a {TOPIC_HALL} "
            f"subscriber" + (f"; run_duration {self._run_duration:g} s" if self._k_stop is not None else ""))

    def _wire_realtime(self, command_timeout: float) -> None:
        """The command and the sample timer on the node clock; running from now on."""
        self._command_sub = self.create_subscription(JointState, TOPIC_COMMAND, self._on_command_realtime,
                                                     RIG_QOS, raw=True)
        self._now_ns = node_clock_reader(self)
        # The node clock (ROS time): the rig runs on wall time in this mode.
        self._tick_timer = self.create_timer(self._dt, self._on_tick)
        self._wall_start = time.monotonic()
        self._cpu_start = time.process_time()
        self._state = RUNNING
        self.get_logger().info(f"realtime at {self._rate:g} Hz, command_timeout {command_timeout * 1e3:g} ms")

    def _on_parameter_change(self, name: str, value: Any) -> None:
        kinds = self._schedule.set(name, value)
        self.get_logger().info(f"{name} = {value:g}")
        if not kinds:
            return
        # From the next sample on (the current one is measured and published already).
        self._faults.parameter_changed()
        for kind in kinds:
            if kind in self._schedule.empty_windows():
                self.get_logger().warning(f"fault {kind}: its window holds no sample")
        self._publish_faults(kinds)

    def _publish_faults(self, kinds: Sequence[str]) -> None:
        """/ehb/faults: the status of every configured kind and of ``kinds`` (when there is any)."""
        schedule, t = self._schedule, self._faults.t
        shown = [kind for kind in FAULT_KINDS if schedule.configured(kind) or kind in kinds]
        if not shown:
            return
        array = DiagnosticArray()
        array.header.stamp = (stamp_from_ns(ns_from_seconds(t)) if self._mode == "lockstep"
                              else self.get_clock().now().to_msg())
        for kind in shown:
            active = self._faults.active(kind)
            status = DiagnosticStatus()
            status.level = DiagnosticStatus.WARN if active else DiagnosticStatus.OK
            status.name = FAULT_STATUS_PREFIX + kind
            status.message = "active" if active else "inactive"
            status.hardware_id = "ehb_hil"
            values = schedule.status(kind, t)
            values["active"] = "true" if active else "false"  # the state applied, not the schedule's
            status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
            array.status.append(status)
        self._faults_pub.publish(array)

    def _log(self, level: str, text: str) -> None:
        # rclpy throttles per call site and refuses two severities at one: a line per level.
        if level == "info":
            self.get_logger().info(text, throttle_duration_sec=_LOG_THROTTLE)
        else:
            self.get_logger().warning(text, throttle_duration_sec=_LOG_THROTTLE)

    def _stop_timers(self) -> None:
        """No more steps: stop the sample timer (realtime) or the resend poll (lockstep)."""
        timer = self._tick_timer if self._mode == "realtime" else self._poll_timer
        timer.cancel()

    def _diverge(self) -> None:
        self._finish(DIVERGED)
        self._stop_timers()
        self.get_logger().error(f"plant state not finite at t = {self._plant.t:.6f} s: stepping stopped")
        self._publish_diagnostics()

    def _complete(self) -> None:
        self._finish(COMPLETE)
        self._stop_timers()
        steps, wall, rate = self._throughput()
        self.get_logger().info(f"run complete: {steps} steps, {wall:.3f} s wall, {rate:.0f} steps/s"
                               + self._startup_note() + self._recorder_note())
        self._publish_diagnostics()  # a state change: report it now

    def _on_poll_lockstep(self) -> None:
        if not self._pace_state and self._max_lead_ns is not None:
            # A controller state publisher, discovered at the gate or a moment after it: from then on its
            # samples are paced like the others (a controller without one must not stall the run).
            self._pace_state = self.count_publishers(TOPIC_CONTROLLER_STATE) > 0
        if self._state == WAITING:
            # Never a fixed sleep: start once a controller can hear us and we can hear it.
            # Every sample channel must be matched, or the first samples are lost and the
            # controller would have to give up on a sensor that is merely still being discovered.
            # With a recorder, each sample topic needs one subscriber more (truth: the recorder).
            extra = 1 if self._wait_for_recorder else 0
            # A recorder must also hear the start-up /ehb/faults message of a configured fault.
            faults = extra if self._schedule.configured_kinds else 0
            if (self._command_sub.get_publisher_count() > 0 and self._hall_pub.get_subscription_count() > extra
                    and self._push_rod_pub.get_subscription_count() > extra
                    and self._clock_pub.get_subscription_count() > extra + self._clock_observers
                    and self._truth_pub.get_subscription_count() >= extra
                    and self._faults_pub.get_subscription_count() >= faults
                    and (self._max_lead_ns is None or self._written_sub.get_publisher_count() > 0)):
                self.get_logger().info("graph up: lockstep started")
                self._start_lockstep()
            return
        if self._recorder_wait_since is not None:
            # Nothing is out to resend: sample k waits for the recorder, or for its departure.
            if self._written_sub.get_publisher_count() == 0:
                self._recorder_gone = True
                self.get_logger().warning(f"no {TOPIC_RECORDER_WRITTEN} publisher any more: going on without "
                                          "waiting for a recorder")
                self._resume_after_recorder()
            return
        if self._state == RUNNING and time.monotonic() - self._last_publish >= self._resend_period:
            # Something was lost or a node is late: publish the same sample again (cached values,
            # no new measurement, so the noise sequence is untouched).
            self._resends += 1
            self._publish_sample()
            self._update_level()

    def _publish_diagnostics(self) -> None:
        level, message, values = self._status()
        array = DiagnosticArray()
        # Lockstep: the sample time, the time base of every other rig message; realtime: now.
        array.header.stamp = (stamp_from_ns(ns_from_seconds(self._plant.t)) if self._mode == "lockstep"
                              else self.get_clock().now().to_msg())
        array.status = [diagnostic_status(STATUS_NAME, level, message, values)]
        self._diag_pub.publish(array)

    def close(self) -> None:
        """Log the final one-line summary (called by :func:`run_node` after the spin ends)."""
        self.get_logger().info(self._summary())


def main(args: Sequence[str] | None = None) -> int:
    """Run the plant node until SIGINT/SIGTERM; returns the exit status (2: bad parameter)."""
    return run_node(lambda: PlantNode(), args, prog=NODE_NAME)


if __name__ == "__main__":
    raise SystemExit(main())

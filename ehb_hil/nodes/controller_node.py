"""The controller node: state observer and control law between the rig's sensors and the motor.

It subscribes to the Hall sensor, the push rod and the reference, runs the observer and the law
built by :mod:`ehb_hil.core.build` from its ``controller`` parameters (the same objects and the same
order of calls as :func:`ehb_hil.core.offline.run_closed_loop`), and publishes the motor torque on
``/ehb/command`` and its internals on ``/ehb/controller/state``.

Lockstep (``clock_mode = lockstep``): the plant owns time. The controller computes sample S once the
reference of S is there and each sensor is at S or stale (S − its latest stamp before S >
``sensor_timeout``), all in simulated time, so a run is deterministic; a sensor within the timeout
that the plant did not publish for S (a dropout's first samples) is given up on after two resends
of S (see :meth:`ControllerNode._lockstep_try`). A repeated stamp that was already answered is
answered again with the cached command, never recomputed. The law's time is the offline runner's
k·dt, so the torques equal the offline ones bit for bit.

Realtime (``clock_mode = realtime``): a timer at ``control_rate`` on the node clock computes from the
latest samples; an input older than ``sensor_timeout`` (wall time) makes it command 0 N·m.

What the observer does while an input is missing or stale, and why (both modes):

* The torque is 0 N·m and the law is **not** stepped: its adaptation would otherwise integrate
  tracking errors of a plant it does not drive, and its estimates would be wrong when data returns.
  (The law integrates its estimates over the time since its last call, capped at its ``max_step``,
  so the gap itself cannot make them jump.)
* The observer keeps running every cycle with the torque actually commanded (0 N·m), and a missing
  channel is replaced by the observer's own prediction of that measurement, i.e. a zero innovation:
  the channel that still arrives (normally the Hall sensor during a push-rod dropout) keeps
  correcting, the missing one adds nothing. The estimate therefore follows the coasting plant, its
  velocities and its push-rod delay chain stay consistent, and when the data returns the steady-state
  gain corrects the accumulated drift in a few samples instead of restarting from rest (a reset would
  zero the velocities of a moving load) or from a state frozen at the start of the gap.
* A non-finite estimate resets the observer; a non-finite torque resets the law (estimates back to
  the prior): without that a single NaN would hold the loop at zero torque for good.
"""

from __future__ import annotations

import math
import struct
import time
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from ehb_hil.core.build import build_law, build_observer
from ehb_hil.core.sensors import push_rod_to_angle
from ehb_hil.nodes.common import (
    NAN, RIG_QOS, TOPIC_COMMAND, TOPIC_CONTROLLER_STATE, TOPIC_DIAGNOSTICS, TOPIC_HALL, TOPIC_PUSH_ROD,
    TOPIC_REFERENCE, RawPublisher, StartupError, declare_schema_parameters, diagnostic_status, joint_state, run_node,
    stamp_to_ns,
)
from ehb_hil.nodes.plant_node import CdrTemplate

__all__ = ["ControllerNode", "main"]

_NODE_NAME = "controller"
_STATUS_NAME = "ehb_hil/controller"
_STATE_NAMES = ("x1_hat", "x2_hat", "x3_hat", "x4_hat")
_NS_PER_S = 1_000_000_000
#: Cycles kept for the timing figures: 65 s at 1 kHz, enough for one diagnostics period at any rate.
_RING_SIZE = 1 << 16
#: Lockstep: resends of a sample seen before a sensor that is neither at S nor stale is given up on
#: for S. The plant resends every lockstep_resend_period (50 ms): after the second resend every
#: message of the first one has had a whole period to arrive, so a sensor still missing was not
#: published (a dropout) rather than delayed or lost to discovery at start-up.
_GIVE_UP_RESENDS = 2
_OVERRUN_FACTOR = 1.5
_NEVER = -1  # stamp of an input not received yet (stamps are >= 0)


# ---------------------------------------------------------------------- wire decoding
# The inputs arrive as raw CDR bytes (``raw=True``) and only the few numbers the controller needs
# are read: rclpy's deserialisation builds a full Python message (header, names, three arrays)
# at 26 µs per JointState and 35 µs per JointTrajectory, i.e. 90 µs per lockstep step against a law
# of 50 µs. Layout (XCDR1, little endian, ROS 2 default): 4-byte encapsulation header, then the
# fields with each primitive aligned to its size relative to the end of that header.
_HEADER = struct.Struct("<iII").unpack_from  # header.stamp.sec, .nanosec, length of header.frame_id
_U32 = struct.Struct("<I").unpack_from
_F64 = struct.Struct("<d").unpack_from
_CDR_LE = 1  # second byte of the encapsulation header: CDR little endian


def _skip_strings(buf: bytes, off: int) -> int:
    """Offset after a sequence<string> starting at ``off`` (4-aligned count, then each string)."""
    off = (off + 3) & ~3
    (count,) = _U32(buf, off)
    off += 4
    for _ in range(count):
        off = (off + 3) & ~3
        (n,) = _U32(buf, off)
        off += 4 + n
    return off


def _doubles(buf: bytes, off: int) -> tuple[int, int, int]:
    """(count, offset of the first value, offset after) of a non-empty sequence<double> at ``off``.

    An empty one is refused: its padding differs between writers (DESIGN §1), and every
    sequence read here must hold a value anyway.
    """
    off = (off + 3) & ~3
    (count,) = _U32(buf, off)
    if count == 0:
        raise ValueError("empty sequence")
    off += 4
    if off % 8 != 4:  # doubles are 8-aligned relative to the data start at byte 4
        off += 4
    if off + 8 * count > len(buf):
        raise ValueError("sequence longer than the message")
    return count, off, off + 8 * count


def decode_first_position(buf: bytes) -> tuple[int, float]:
    """Stamp (ns) and ``position[0]`` of a serialised sensor_msgs/JointState.

    Parameters
    ----------
    buf : bytes
        The message as delivered by a ``raw=True`` subscription.

    Returns
    -------
    tuple
        (header.stamp in ns, position[0]).

    Raises
    ------
    ValueError, struct.error, IndexError
        Malformed message or no position.
    """
    if buf[1] != _CDR_LE:
        msg = deserialize_message(buf, JointState)
        return stamp_to_ns(msg.header.stamp), msg.position[0]
    sec, nanosec, n = _HEADER(buf, 4)
    off = _skip_strings(buf, 16 + n)  # name
    _, first, _ = _doubles(buf, off)  # position
    return sec * _NS_PER_S + nanosec, _F64(buf, first)[0]


def decode_reference(buf: bytes) -> tuple[int, tuple[float, float, float, float, float]]:
    """Stamp (ns) and x_d with its first four derivatives from a serialised /ehb/reference sample.

    Parameters
    ----------
    buf : bytes
        The trajectory_msgs/JointTrajectory as delivered by a ``raw=True`` subscription.

    Returns
    -------
    tuple
        (header.stamp in ns, (positions[0], velocities[0], accelerations[0], effort[0], effort[1]))
        of the first point.

    Raises
    ------
    ValueError, struct.error, IndexError
        Malformed message, no point, or fewer values than the protocol's.
    """
    if buf[1] != _CDR_LE:
        msg = deserialize_message(buf, JointTrajectory)
        point = msg.points[0]
        return stamp_to_ns(msg.header.stamp), (point.positions[0], point.velocities[0],
                                                point.accelerations[0], point.effort[0], point.effort[1])
    sec, nanosec, n = _HEADER(buf, 4)
    off = _skip_strings(buf, 16 + n)  # joint_names
    off = (off + 3) & ~3
    if _U32(buf, off)[0] == 0:
        raise ValueError("no trajectory point")
    _, p, off = _doubles(buf, off + 4)  # points[0].positions
    _, v, off = _doubles(buf, off)  # velocities
    _, a, off = _doubles(buf, off)  # accelerations
    count, e, _ = _doubles(buf, off)  # effort: third and fourth derivatives, then r
    if count < 2:
        raise ValueError("effort holds fewer than 2 values")
    return sec * _NS_PER_S + nanosec, (_F64(buf, p)[0], _F64(buf, v)[0], _F64(buf, a)[0],
                                        _F64(buf, e)[0], _F64(buf, e + 8)[0])


_DECODE_ERRORS = (ValueError, struct.error, IndexError)


def _contiguous_doubles(template: CdrTemplate) -> Any:
    """``pack_into(buffer, offset, *values)`` for all the float64 slots of ``template`` at once.

    The slots must be consecutive elements of one sequence (8 bytes apart), as the state message's
    positions are; the values are packed in the template's byte order.
    """
    offsets = template.slot_offsets
    if any(b - a != 8 for a, b in zip(offsets, offsets[1:])):
        raise RuntimeError("template slots are not consecutive float64 values")
    return struct.Struct(f"{template.byte_order}{len(offsets)}d").pack_into


class _Ring:
    """Preallocated ring of the last ``size`` values of one per-cycle figure, plus its run maximum.

    Parameters
    ----------
    size : int
        Number of values kept.
    """

    __slots__ = ("data", "size", "count", "maximum")

    def __init__(self, size: int) -> None:
        self.data = np.full(size, NAN)
        self.size = size
        self.count = 0
        self.maximum = NAN

    def add(self, value: float) -> None:
        """Store one value (one array write, no allocation)."""
        self.data[self.count % self.size] = value
        self.count += 1
        if not value <= self.maximum:  # also true while the maximum is still NaN
            self.maximum = value

    def stats(self, last: int | None = None) -> tuple[float, float, float]:
        """Median, 99th percentile and maximum of the last ``last`` values (all kept if None).

        Returns
        -------
        tuple of float
            NaN each when there is no value.
        """
        n = min(self.count if last is None else last, self.count, self.size)
        if n <= 0:
            return NAN, NAN, NAN
        end = self.count % self.size
        values = self.data[np.arange(end - n, end) % self.size]
        median, p99 = np.percentile(values, (50.0, 99.0))
        return float(median), float(p99), float(values.max())


class ControllerNode(Node):
    """ROS 2 node ``controller``: observer + control law, in lockstep or realtime.

    Parameters are the schema's ``controller`` node (:data:`ehb_hil.core.params.SCHEMA`), declared
    through :func:`declare_schema_parameters`; a bad value raises :class:`StartupError`. ``kwargs``
    go to :class:`rclpy.node.Node` (e.g. ``context`` and ``parameter_overrides`` for tests).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(_NODE_NAME, **kwargs)
        try:
            params = declare_schema_parameters(self, _NODE_NAME)
            try:
                self._observer = build_observer(params)
                self._law = build_law(params)
            except ValueError as exc:
                raise StartupError(f"{_NODE_NAME}: {exc}") from None
        except StartupError:
            self.destroy_node()  # run_node never got the node, so it cannot destroy it
            raise
        self._mode: str = params["clock_mode"]
        self._controller_type: str = params["controller_type"]
        self._rate: float = params["control_rate"]
        # The offline runner's grid step and times (t = k·dt): the law integrates its estimates
        # over t − t_last, so the same float t is what makes lockstep match offline bit for bit.
        self._dt: float = 1.0 / self._rate
        self._lead: float = params["observer.push_rod_lead"]
        self._timeout_ns: int = int(round(params["sensor_timeout"] * _NS_PER_S))
        self._timeout_s: float = params["sensor_timeout"]
        self._delay_steps: int = self._observer.push_rod_delay_steps

        # ---- latest inputs (stamp ns, value, repeats of that stamp, receive perf_counter)
        self._hall_ns = _NEVER
        self._hall_prev_ns = _NEVER  # lockstep: the stamp before the latest
        self._hall_value = NAN
        self._hall_repeats = 0
        self._rod_ns = _NEVER
        self._rod_prev_ns = _NEVER  # lockstep: the stamp before the latest
        self._rod_value = NAN
        self._rod_repeats = 0
        self._ref_ns = _NEVER
        self._ref_xd: tuple[float, float, float, float, float] = (NAN,) * 5
        self._ref_repeats = 0
        self._base_ns = _NEVER  # first stamp seen: the "age" origin of an input never received
        self._answered_ns = _NEVER
        self._complete_seen = False  # lockstep: a cycle with every sensor current has happened
        self._recorder_ready = not params["wait_for_recorder"]

        # ---- loop state
        self._u_prev = 0.0
        self._observer_started = False
        self._faults: list[tuple[str, float, str]] = []  # (input, age s or NaN, what) of the last cycle
        self._fault_active = False
        # Realtime: no complete set of inputs yet, faults are WARN "waiting". Lockstep never waits
        # in a cycle (it computes only once the set is complete or a sensor is stale).
        self._waiting_first = self._mode == "realtime"
        self._t0_ns: int | None = None
        self._last_cycle_perf: float | None = None

        # ---- counters and timing rings
        self._cycles = 0
        self._overruns = 0
        self._stale_events = 0
        self._zero_torque_cycles = 0
        self._missing_samples = 0
        self._republished = 0
        self._ignored = 0
        self._observer_resets = 0
        self._law_resets = 0
        self._last_stale = "-"  # input and age of the latest entry into the zero-torque state
        self._last_stale_name = ""
        self._compute = _Ring(_RING_SIZE)
        self._period_error = _Ring(_RING_SIZE)
        self._latency = _Ring(_RING_SIZE)
        self._diag_cycles_mark = 0
        self._diag_perf_mark = time.perf_counter()
        self._start_perf = self._diag_perf_mark

        # ---- messages, serialised once (CdrTemplate): each cycle patches the stamp and the values
        # in place and publishes the bytes. rclpy's conversion of a Python JointState (the state
        # message has ~25 names) cost more per cycle than the observer and the law together.
        command = joint_state(Time(), ("motor",), (NAN,), effort=(0.0,))
        self._command_cdr = CdrTemplate(command, stamps=[command.header.stamp], slots=[(command.effort, 0)])
        self._command_cdr.set(0, 0.0)  # the command before the first cycle: 0 N·m, stamp 0
        self._command_bytes = self._command_cdr.payload()
        labels = tuple(self._law.telemetry_labels)
        n_state = len(_STATE_NAMES) + len(labels)
        state = joint_state(Time(), _STATE_NAMES + labels, (NAN,) * n_state)
        self._state_cdr = CdrTemplate(state, stamps=[state.header.stamp],
                                      slots=[(state.position, i) for i in range(n_state)])
        self._state_values = _contiguous_doubles(self._state_cdr)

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
        # Diagnostics on the steady wall clock in both modes: lockstep simulated time runs at its
        # own pace, and a ROS-time timer would stop if someone set use_sim_time.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(params["diagnostics_period"], self._publish_diagnostics, clock=self._steady)
        self._clock = self.get_clock()
        if self._mode == "realtime":
            self.create_timer(self._dt, self._on_tick)
        self.get_logger().info(
            f"{self._mode} {self._controller_type} controller at {self._rate:g} Hz, "
            f"sensor_timeout {self._timeout_s * 1e3:g} ms")

    # ================================================================== lockstep
    def _on_hall_lockstep(self, raw: bytes) -> None:
        rx = time.perf_counter()
        try:
            ns, value = decode_first_position(raw)
        except _DECODE_ERRORS:
            self._ignored += 1
            return
        if ns == self._hall_ns:
            # The plant's resend of a sample already held (its values are cached: same values).
            if ns == self._answered_ns:
                # S was answered but the plant did not take the command: send the same one again.
                self._republish()
                return
            self._hall_repeats += 1
        elif ns > self._hall_ns:
            self._hall_value = value
            self._hall_prev_ns = self._hall_ns
            self._hall_ns = ns
            self._hall_repeats = 0
            if self._base_ns == _NEVER:
                self._base_ns = ns
        else:
            self._ignored += 1  # an old sample delivered late
            return
        self._lockstep_try(rx)

    def _on_rod_lockstep(self, raw: bytes) -> None:
        rx = time.perf_counter()
        try:
            ns, value = decode_first_position(raw)
        except _DECODE_ERRORS:
            self._ignored += 1
            return
        if ns == self._rod_ns:
            if ns == self._answered_ns:
                return  # the Hall resend of the same sample republishes the command
            self._rod_repeats += 1
        elif ns > self._rod_ns:
            self._rod_value = value
            self._rod_prev_ns = self._rod_ns
            self._rod_ns = ns
            self._rod_repeats = 0
            if self._base_ns == _NEVER:
                self._base_ns = ns
        else:
            self._ignored += 1
            return
        self._lockstep_try(rx)

    def _on_ref_lockstep(self, raw: bytes) -> None:
        rx = time.perf_counter()
        try:
            ns, xd = decode_reference(raw)
        except _DECODE_ERRORS:
            self._ignored += 1
            return
        if ns == self._ref_ns:
            if ns == self._answered_ns:
                if self._hall_ns != ns:
                    self._republish()  # answered without a Hall sample of S: no Hall resend to do it
                return
            self._ref_repeats += 1
        elif ns > self._ref_ns:
            self._ref_xd = xd
            self._ref_ns = ns
            self._ref_repeats = 0
            if self._base_ns == _NEVER:
                self._base_ns = ns
        else:
            self._ignored += 1
            return
        self._lockstep_try(rx)

    def _lockstep_try(self, rx: float) -> None:
        """Compute sample S = the reference's stamp if the protocol allows it now.

        Each sensor is judged by its age going into S, a = S − its latest stamp before S (the
        first stamp seen stands in for a sensor never received):

        * a ≤ sensor_timeout: wait for its sample of S (normally it follows within microseconds);
          if the plant resends S twice without it, it was not published: compute without it
          (``missing``, its last value is recent enough to keep controlling);
        * a > sensor_timeout: stale, compute at once with zero torque. Its sample of S is not used
          even if it is there: at the end of a dropout it may arrive before or after the
          reference of S, and using it would make the run depend on that race. From S + 1 on it
          is judged by a = 1 period again and counts as fresh.

        Parameters
        ----------
        rx : float
            ``time.perf_counter()`` at the receipt of the input that may complete the set.
        """
        s = self._ref_ns
        if s <= self._answered_ns:
            return
        if not self._recorder_ready:
            # A recorder must hear the first command: the plant resends sample 0 until then.
            if self._command_pub.get_subscription_count() < 2 or self._state_pub.get_subscription_count() < 1:
                return
            self._recorder_ready = True
        h, r = self._hall_ns, self._rod_ns
        if h > s or r > s:
            return  # a sensor ahead of the reference: that reference is still to come
        faults = self._faults
        if faults:
            faults.clear()
        timeout = self._timeout_ns
        hall_ok = h == s
        before = self._hall_prev_ns if hall_ok else h
        age = s - (before if before != _NEVER else self._base_ns)
        if age > timeout:
            hall_ok = False
            faults.append(("hall", age * 1e-9, "stale"))
            hall_wait = False
        else:
            hall_wait = not hall_ok
        rod_ok = r == s
        before = self._rod_prev_ns if rod_ok else r
        age = s - (before if before != _NEVER else self._base_ns)
        if age > timeout:
            rod_ok = False
            faults.append(("push_rod", age * 1e-9, "stale"))
            rod_wait = False
        else:
            rod_wait = not rod_ok
        if hall_wait or rod_wait:
            # Resends of S seen twice: every message of the first resend has had a whole resend
            # period to arrive, so the sensor's sample of S was not published.
            if not self._complete_seen:
                return  # before the first complete set a missing sensor is still being discovered
            if not (self._ref_repeats >= _GIVE_UP_RESENDS
                    or (h == s and self._hall_repeats >= _GIVE_UP_RESENDS)
                    or (r == s and self._rod_repeats >= _GIVE_UP_RESENDS)):
                return
            if not faults:
                self._missing_samples += 1
        # The offline grid time t = k·dt (k from the integer-ns stamp, exact for any realistic k).
        k = round(s * self._rate / _NS_PER_S)
        self._answered_ns = s
        if hall_ok and rod_ok:
            self._complete_seen = True
        self._control(k * self._dt, s, hall_ok, rod_ok, rx)

    def _republish(self) -> None:
        if self._publish(self._command_pub, self._command_bytes):
            self._republished += 1

    def _publish(self, publisher: Any, msg: Any) -> bool:
        """Publish; False (and nothing raised) if SIGINT/SIGTERM shut the context down meanwhile.

        The default context's signal handler shuts the context down from another thread, also
        while a callback runs; its next publish then raises RCLError ("publisher's context is
        invalid"), which would end the node with a traceback and exit status 1 instead of 0.
        """
        try:
            publisher.publish(msg)
        except Exception:
            if self.context.ok():
                raise
            return False
        return True

    # ================================================================== realtime
    def _on_hall_realtime(self, raw: bytes) -> None:
        try:
            ns, value = decode_first_position(raw)
        except _DECODE_ERRORS:
            self._ignored += 1
            return
        if ns >= self._hall_ns:
            self._hall_value = value
            self._hall_ns = ns
        else:
            self._ignored += 1

    def _on_rod_realtime(self, raw: bytes) -> None:
        try:
            ns, value = decode_first_position(raw)
        except _DECODE_ERRORS:
            self._ignored += 1
            return
        if ns >= self._rod_ns:
            self._rod_value = value
            self._rod_ns = ns
        else:
            self._ignored += 1

    def _on_ref_realtime(self, raw: bytes) -> None:
        try:
            ns, xd = decode_reference(raw)
        except _DECODE_ERRORS:
            self._ignored += 1
            return
        if ns >= self._ref_ns:
            self._ref_xd = xd
            self._ref_ns = ns
        else:
            self._ignored += 1

    def _on_tick(self) -> None:
        """One realtime control cycle on the latest samples."""
        tick = time.perf_counter()
        now_ns = self._clock.now().nanoseconds
        if self._t0_ns is None:
            self._t0_ns = now_ns
        faults = self._faults
        if faults:
            faults.clear()
        timeout = self._timeout_ns
        h, r, ref = self._hall_ns, self._rod_ns, self._ref_ns
        hall_ok = h != _NEVER and now_ns - h <= timeout
        rod_ok = r != _NEVER and now_ns - r <= timeout
        if not hall_ok:
            faults.append(("hall", (now_ns - h) * 1e-9 if h != _NEVER else NAN, "stale"))
        if not rod_ok:
            faults.append(("push_rod", (now_ns - r) * 1e-9 if r != _NEVER else NAN, "stale"))
        if ref == _NEVER or now_ns - ref > timeout:
            # The reference is an input like the sensors: tracking a frozen one is no better.
            faults.append(("reference", (now_ns - ref) * 1e-9 if ref != _NEVER else NAN, "stale"))
        if self._waiting_first and not faults:
            self._waiting_first = False
        stamp = h if h != _NEVER else now_ns  # the command carries the Hall sample it used
        self._control((now_ns - self._t0_ns) * 1e-9, stamp, hall_ok, rod_ok, tick, now_ns)

    # ================================================================== both modes
    def _control(self, t: float, stamp_ns: int, hall_ok: bool, rod_ok: bool, ref_perf: float,
                 now_ns: int | None = None) -> None:
        """Observer, law (unless an input is faulty), command and state messages for one cycle.

        Parameters
        ----------
        t : float
            Law time (s): the sample's grid time in lockstep, time since the first tick in realtime.
        stamp_ns : int
            Stamp of the command and state messages (ns).
        hall_ok, rod_ok : bool
            Whether the Hall / push-rod value is a current sample (else it is skipped).
        ref_perf : float
            ``perf_counter()`` reference of the latency: the receipt of the input that completed the
            set (lockstep) or the tick start (realtime, with ``now_ns`` its ROS time).
        now_ns : int or None
            Realtime only: ROS time (ns) at the tick start.
        """
        faults = self._faults
        hall = self._hall_value
        x1m = push_rod_to_angle(self._rod_value, self._lead) if rod_ok else NAN
        xd = self._ref_xd
        # v − v is 0.0 only for finite v; a non-finite input is a faulty input, never a number.
        if hall_ok and hall - hall != 0.0:
            hall_ok = False
            faults.append(("hall", NAN, "non-finite"))
        if rod_ok and x1m - x1m != 0.0:
            rod_ok = False
            faults.append(("push_rod", NAN, "non-finite"))
        if (xd[0] - xd[0]) + (xd[1] - xd[1]) + (xd[2] - xd[2]) + (xd[3] - xd[3]) + (xd[4] - xd[4]) != 0.0 \
                and not any(f[0] == "reference" for f in faults):
            faults.append(("reference", NAN, "non-finite"))

        start = time.perf_counter()
        # Cycle interval: tick to tick (realtime), compute start to compute start (lockstep, where
        # an overrun is a step more than 1.5 periods slower than real time).
        cycle_start = start if now_ns is None else ref_perf
        last = self._last_cycle_perf
        self._last_cycle_perf = cycle_start
        if last is not None:
            interval = cycle_start - last
            if now_ns is not None:
                self._period_error.add(interval - self._dt)
            if interval > _OVERRUN_FACTOR * self._dt:
                self._overruns += 1
        observer = self._observer
        if hall_ok or rod_ok or self._observer_started:
            if not (hall_ok and rod_ok):
                hall, x1m = self._predicted_measurements(hall, hall_ok, x1m, rod_ok)
            x_hat = observer.update(self._u_prev, hall, x1m)
            self._observer_started = True
        else:
            x_hat = observer.estimate  # nothing measured yet: the reset state (at rest)
        if (x_hat[0] - x_hat[0]) + (x_hat[1] - x_hat[1]) + (x_hat[2] - x_hat[2]) + (x_hat[3] - x_hat[3]) != 0.0:
            observer.reset()
            self._observer_started = False
            self._observer_resets += 1
            faults.append(("observer", NAN, "non-finite estimate, reset"))
            x_hat = observer.estimate
        if faults:
            u = 0.0
        else:
            u = self._law.step(t, x_hat, xd)
            if u - u != 0.0:
                self._law.reset()
                self._law_resets += 1
                faults.append(("law", NAN, "non-finite torque, reset"))
                u = 0.0
        done = time.perf_counter()
        self._compute.add(done - start)

        sec, nsec = divmod(stamp_ns, _NS_PER_S)
        command = self._command_cdr
        buffer = command.buffer
        command.pack_stamp(buffer, command.stamp_offsets[0], sec, nsec)
        command.pack_double(buffer, command.slot_offsets[0], u)
        payload = self._command_bytes = bytes(buffer)
        if not self._publish(self._command_pub, payload):
            return
        published = time.perf_counter()
        if now_ns is None:
            self._latency.add(published - ref_perf)
        elif not faults:  # a zero torque from stale data is no sensor-to-actuation path
            self._latency.add((now_ns - max(self._hall_ns, self._rod_ns)) * 1e-9 + (published - ref_perf))
        self._u_prev = u

        state = self._state_cdr
        buffer = state.buffer
        state.pack_stamp(buffer, state.stamp_offsets[0], sec, nsec)
        self._state_values(buffer, state.slot_offsets[0], *x_hat, *self._law.telemetry())
        self._publish(self._state_pub, bytes(buffer))

        self._cycles += 1
        if faults:
            self._zero_torque_cycles += 1
            if not self._fault_active:
                self._fault_active = True
                if not self._waiting_first:
                    self._stale_events += 1
                self._fault_changed()
            elif faults[0][0] != self._last_stale_name:
                self._last_stale = self._describe_fault(faults[0])
                self._last_stale_name = faults[0][0]
        elif self._fault_active:
            self._fault_active = False
            self._fault_changed()

    def _predicted_measurements(self, hall: float, hall_ok: bool, x1m: float, rod_ok: bool) -> tuple[float, float]:
        """Stand-ins for the missing channels: the observer's own prediction (zero innovation).

        After the prediction over one period the observer compares the push rod with the oldest
        entry of its delay chain, which is the chain's second-to-last entry now (its x1 now with one
        step of delay; with no delay, x1 one step ahead, here by Euler), and the Hall sensor with x3
        one step ahead (Euler: the O(dt²) error is far below a Hall sector).
        """
        observer = self._observer
        x1, x2, x3, x4 = observer.estimate
        started = self._observer_started
        if not hall_ok:
            hall = x3 + self._dt * x4 if started else x3
        if not rod_ok:
            n = self._delay_steps
            if n == 0:
                x1m = x1 + self._dt * x2 if started else x1
            elif not started:
                x1m = observer.delayed_load_angles[-1]  # the first update corrects without predicting
            elif n == 1:
                x1m = x1
            else:
                x1m = observer.delayed_load_angles[-2]
        return hall, x1m

    # ================================================================== health and diagnostics
    def _describe_fault(self, fault: tuple[str, float, str]) -> str:
        name, age, what = fault
        if what == "stale":
            if math.isnan(age):
                return f"{name} (no sample yet)"
            return f"{name} (age {age * 1e3:.3g} ms > {self._timeout_s * 1e3:.3g} ms)"
        return f"{name} ({what})"

    def _fault_changed(self) -> None:
        """Log and publish at once on entering or leaving the zero-torque state (rare)."""
        if self._fault_active:
            text = ", ".join(self._describe_fault(f) for f in self._faults)
            self._last_stale = self._describe_fault(self._faults[0])
            self._last_stale_name = self._faults[0][0]
            if self._waiting_first:
                self.get_logger().info(f"waiting for {text}: commanding 0 N·m", throttle_duration_sec=1.0)
            else:
                self.get_logger().error(f"{text}: commanding 0 N·m", throttle_duration_sec=1.0)
        else:
            self.get_logger().info("inputs fresh again: controlling", throttle_duration_sec=1.0)
        self._publish_diagnostics(mark=False)

    def _health(self) -> tuple[str, str]:
        if self._fault_active:
            text = ", ".join(self._describe_fault(f) for f in self._faults) or self._last_stale
            if self._waiting_first:
                return "WARN", f"waiting for {text}; commanding 0 N·m"
            return "ERROR", f"{text}; commanding 0 N·m"
        if self._cycles == 0:
            return "OK", "waiting for the first sample"
        return "OK", f"controlling ({self._cycles} cycles)"

    def figures(self, since_cycle: int = 0) -> dict[str, Any]:
        """The timing and health figures over the cycles from ``since_cycle`` on (ring permitting).

        Parameters
        ----------
        since_cycle : int, optional
            First cycle of the window; 0 gives the whole run (medians and p99 over the last 65,536
            cycles, maxima over all).

        Returns
        -------
        dict
            The /diagnostics values (µs, ms, counts).
        """
        n = self._cycles - since_cycle
        c_med, c_p99, c_max = self._compute.stats(n)
        l_med, l_p99, l_max = self._latency.stats(n)
        if since_cycle == 0:  # the whole run: its maxima, also beyond the cycles the rings keep
            c_max, l_max = self._compute.maximum, self._latency.maximum
        values: dict[str, Any] = {
            "cycles": self._cycles, "mode": self._mode, "controller_type": self._controller_type,
            "compute_us_median": c_med * 1e6, "compute_us_p99": c_p99 * 1e6, "compute_us_max": c_max * 1e6,
        }
        if self._mode == "realtime":
            e_med, e_p99, _ = self._period_error.stats(n)
            values["period_error_us_median"] = e_med * 1e6
            values["period_error_us_p99"] = e_p99 * 1e6
        values.update({
            "overruns": self._overruns,
            "latency_ms_median": l_med * 1e3, "latency_ms_p99": l_p99 * 1e3, "latency_ms_max": l_max * 1e3,
            "stale_events": self._stale_events, "zero_torque_cycles": self._zero_torque_cycles,
            "last_stale_sensor": self._last_stale,
            "missing_samples": self._missing_samples, "republished_commands": self._republished,
            "ignored_messages": self._ignored, "observer_resets": self._observer_resets,
            "law_resets": self._law_resets,
        })
        return values

    def _publish_diagnostics(self, mark: bool = True) -> None:
        """/diagnostics 'ehb_hil/controller': the figures since the previous periodic report."""
        level, message = self._health()
        values = self.figures(self._diag_cycles_mark)
        now = time.perf_counter()
        if self._mode == "lockstep":
            elapsed = now - self._diag_perf_mark
            values["steps_per_s"] = (self._cycles - self._diag_cycles_mark) / elapsed if elapsed > 0 else NAN
        if mark:
            self._diag_cycles_mark = self._cycles
            self._diag_perf_mark = now
        array = DiagnosticArray()
        array.header.stamp = self._clock.now().to_msg()
        array.status = [diagnostic_status(_STATUS_NAME, level, message, values)]
        self._publish(self._diag_pub, array)

    def close(self) -> None:
        """Log the run's summary (same figures as /diagnostics over all cycles kept)."""
        f = self.figures()
        elapsed = time.perf_counter() - self._start_perf
        period = ""
        if self._mode == "realtime":
            period = (f", period error µs median/p99 {f['period_error_us_median']:.1f}/"
                      f"{f['period_error_us_p99']:.1f}")
        self.get_logger().info(
            f"summary: {f['cycles']} cycles in {elapsed:.1f} s wall ({f['mode']}, {f['controller_type']}); "
            f"compute µs median/p99/max {f['compute_us_median']:.1f}/{f['compute_us_p99']:.1f}/"
            f"{f['compute_us_max']:.1f}{period}, overruns {f['overruns']}; latency ms median/p99/max "
            f"{f['latency_ms_median']:.3f}/{f['latency_ms_p99']:.3f}/{f['latency_ms_max']:.3f}; "
            f"stale_events {f['stale_events']}, zero_torque_cycles {f['zero_torque_cycles']}, "
            f"last stale {f['last_stale_sensor']}; missing {f['missing_samples']}, republished "
            f"{f['republished_commands']}, ignored {f['ignored_messages']}, resets observer/law "
            f"{f['observer_resets']}/{f['law_resets']}")


def main(args: list[str] | None = None) -> int:
    """Run the controller node until SIGINT/SIGTERM; exit status 2 on a bad parameter."""
    return run_node(lambda: ControllerNode(), args, prog="controller")


if __name__ == "__main__":
    raise SystemExit(main())

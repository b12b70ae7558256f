"""The controller's behaviour without ROS: when to compute a sample, the control cycle, its health.

Lockstep (``clock_mode = lockstep``): the plant owns time. The controller computes sample S once the
reference of S is there and each sensor is at S or stale (S − its latest stamp before S >
``sensor_timeout``), all in simulated time, so a run is deterministic; a sensor within the timeout
that the plant did not publish for S (a dropout's first samples) is given up on after two resends
of S (see :meth:`ControllerLogic._lockstep_try`). A repeated stamp that was already answered is
answered again with the cached command, never recomputed. The law's time is the offline runner's
k·dt, so the torques equal the offline ones bit for bit.

Realtime (``clock_mode = realtime``): a timer at ``control_rate`` on the node clock computes from the
latest samples; an input older than ``sensor_timeout`` (wall time) makes it command 0 N·m.

Each cycle goes through :class:`~ehb_hil.core.guard.ControlGuard`, the offline runner's (what a
missing, stale or non-finite input does to the observer and the law).

Malformed input messages: every Hall, push-rod and reference message is validated while its raw
bytes are read (:mod:`ehb_hil.wire`: :data:`~ehb_hil.wire.INPUT_REJECT_REASONS`, and the stamps older
than the input's latest accepted one or implausibly far ahead). A rejected message is never used: it
is as if it had not arrived, so a sensor sending only bad messages goes stale after
``sensor_timeout`` and the torque is zero from then on, ERROR on /diagnostics, until its next good
sample. In lockstep a sensor message rejected for its values (NaN/inf, out of bounds) with a valid
stamp S is not waited for at S, and a reference rejected that way answers S at once with zero torque.
"""

from __future__ import annotations

import math
import time
from typing import Any

from ehb_hil.core.guard import ControlGuard, Fault
from ehb_hil.core.sensors import push_rod_to_angle
from ehb_hil.nodes.logic.stats import RejectionCounts, Ring, missed_periods
from ehb_hil.topics import FAULT_STATUS_PREFIX
from ehb_hil.wire import INPUT_REJECT_REASONS, NS_PER_S, Rejected, decode_hall, decode_push_rod, decode_reference

__all__ = ["ControllerLogic", "INPUTS"]

NAN = float("nan")
#: The inputs, in the order of the diagnostics keys rejected_<input>_<reason>.
INPUTS = ("hall", "push_rod", "reference")
#: Cycles kept for the timing figures: 65 s at 1 kHz, enough for one diagnostics period at any rate.
_RING_SIZE = 1 << 16
#: Lockstep: resends of a sample seen before a sensor that is neither at S nor stale is given up on
#: for S, unless the plant declared it dropped at S on /ehb/faults (then at once). The plant resends
#: every lockstep_resend_period (50 ms); a published sample can still be late by more than a few
#: resends on a loaded machine (the rig's own plant declares every drop, so this is for a plant
#: that does not: 2 s).
_GIVE_UP_RESENDS = 40
_OVERRUN_FACTOR = 1.5
#: Realtime: missed periods the observer is coasted over before a late cycle (the law's estimates
#: integrate at most 10 ms per call as well; a longer stall is not predicted further).
_MAX_COAST_PERIODS = 10
_NEVER = -1  # stamp of an input not received yet (stamps are >= 0)
_HALL_DROPOUT, _ROD_DROPOUT = FAULT_STATUS_PREFIX + "hall_dropout", FAULT_STATUS_PREFIX + "push_rod_dropout"
_NO_REFERENCE = (NAN,) * 5  # x_d of a rejected (lockstep) or not yet received reference: a fault


class ControllerLogic:
    """The controller node's inputs, control cycle and figures: a mixin of its node class.

    :class:`~ehb_hil.nodes.controller_node.ControllerNode` provides: ``_command_pub`` and
    ``_state_pub`` (``publish(bytes)``), ``_command_cdr`` and ``_state_cdr``
    (:class:`~ehb_hil.wire.CdrTemplate`) with ``_state_values`` (the state's contiguous packer),
    ``_clock`` (``now().nanoseconds``: ROS time), ``_now_ns`` (ROS time, ns), ``context`` (``ok()``:
    False once shut down), and the methods ``_reject(source, reason)`` (count and report a rejected
    message), ``_fault_changed()`` (report entering or leaving zero torque) and
    ``_recorder_listening()`` (whether a recorder hears the command).
    """

    _command_pub: Any
    _state_pub: Any
    _command_cdr: Any
    _state_cdr: Any
    _state_values: Any
    _clock: Any
    context: Any

    def _init_logic(self, params: dict[str, Any], guard: ControlGuard) -> None:
        """The state of a fresh controller from its ``controller`` parameters and its guard."""
        self._guard = guard
        self._law = guard.law
        self._mode: str = params["clock_mode"]
        self._controller_type: str = params["controller_type"]
        self._rate: float = params["control_rate"]
        # The offline runner's grid step and times (t = k·dt): the law integrates its estimates
        # over t − t_last, so the same float t is what makes lockstep match offline bit for bit.
        self._dt: float = 1.0 / self._rate
        self._lead: float = params["observer.push_rod_lead"]
        self._timeout_ns: int = int(round(params["sensor_timeout"] * NS_PER_S))
        self._timeout_s: float = params["sensor_timeout"]

        # ---- latest inputs (stamp ns, value, repeats of that stamp)
        self._hall_ns = _NEVER
        self._hall_prev_ns = _NEVER  # lockstep: the stamp before the latest
        self._hall_value = NAN
        self._hall_repeats = 0
        self._rod_ns = _NEVER
        self._rod_prev_ns = _NEVER  # lockstep: the stamp before the latest
        self._rod_value = NAN
        self._rod_repeats = 0
        self._ref_ns = _NEVER
        self._ref_xd: tuple[float, float, float, float, float] = _NO_REFERENCE
        self._ref_what = "non-finite"  # why a non-finite x_d is a fault (lockstep: or 'rejected: ...')
        self._ref_repeats = 0
        # Lockstep: stamp of the latest rejected sample of a sensor that was newer than its latest
        # accepted one (that sample was published and is unusable: not waited for).
        self._hall_bad_ns = _NEVER
        self._rod_bad_ns = _NEVER
        # Lockstep: a stamp more than this past the last answered sample is implausible (ns).
        self._ahead_ns = self._timeout_ns + 2 * int(round(self._dt * NS_PER_S))
        self._base_ns = _NEVER  # first stamp seen: the "age" origin of an input never received
        self._answered_ns = _NEVER
        self._complete_seen = False  # lockstep: a cycle with every sensor current has happened
        # Lockstep: the latest stamp at which the plant declared each sensor's sample dropped.
        self._hall_dropped_ns = _NEVER
        self._rod_dropped_ns = _NEVER
        self._recorder_ready = not params["wait_for_recorder"]

        # ---- loop state
        self._faults: list[Fault] = []  # (input, age s or NaN, what) of the last cycle
        self._fault_active = False
        # Realtime: no complete set of inputs yet, faults are WARN "waiting". Lockstep never waits
        # in a cycle (it computes only once the set is complete or a sensor is stale).
        self._waiting_first = self._mode == "realtime"
        self._t0_ns: int | None = None
        self._last_cycle_perf: float | None = None
        self._first_tick_perf: float | None = None  # realtime: the grid the missed ticks are counted on
        self._command_bytes = b""

        # ---- counters and timing rings
        self._cycles = 0
        self._overruns = 0
        self._stale_events = 0
        self._zero_torque_cycles = 0
        self._missing_samples = 0
        self._republished = 0
        self._rejections = RejectionCounts(INPUTS, INPUT_REJECT_REASONS)
        self._last_stale = "-"  # input and age of the latest entry into the zero-torque state
        self._last_stale_name = ""
        self._compute = Ring(_RING_SIZE)
        self._period_error = Ring(_RING_SIZE)
        self._latency = Ring(_RING_SIZE)
        self._diag_cycles_mark = 0
        self._diag_perf_mark = time.perf_counter()
        self._start_perf = self._diag_perf_mark

    # ================================================================== rejected messages
    def _lockstep_bad_sample(self, source: str, exc: Rejected, latest: int, marked: int) -> int | None:
        """Count a rejected lockstep sensor or reference message; the stamp it stands for, if any.

        A message rejected for its values (non_finite, range: the decoder then gives its valid
        stamp) that is newer than the input's latest accepted (and latest rejected) sample and not
        implausibly far ahead tells that the plant published its sample of that stamp and that it
        is unusable: the controller need not wait for it (see :meth:`_lockstep_try`). Otherwise
        None: a message of the wrong shape (names, length) or undecodable tells nothing.
        """
        self._reject(source, exc.reason)
        ns = exc.stamp_ns
        if ns is None or ns <= latest or ns <= marked:
            return None
        answered = self._answered_ns
        if answered != _NEVER and ns > answered + self._ahead_ns:
            return None
        return ns

    # ================================================================== lockstep
    # A stamp older than the input's latest accepted sample, or more than sensor_timeout + 2 periods
    # past the last answered sample (the plant publishes S + 1 only once it has the command of S),
    # is rejected as 'stamp': a single far-future stamp would otherwise hold every later sample back.
    def _on_hall_lockstep(self, raw: bytes) -> None:
        rx = time.perf_counter()
        try:
            ns, (value,) = decode_hall(raw)
        except Rejected as exc:
            bad = self._lockstep_bad_sample("hall", exc, self._hall_ns, self._hall_bad_ns)
            if bad is not None:
                self._hall_bad_ns = bad
                self._lockstep_try(rx)
            return
        if ns == self._hall_ns:
            # The plant's resend of a sample already held (its values are cached: same values).
            if ns == self._answered_ns:
                # S was answered but the plant did not take the command: send the same one again.
                self._republish()
                return
            self._hall_repeats += 1
        elif ns > self._hall_ns:
            if self._answered_ns != _NEVER and ns > self._answered_ns + self._ahead_ns:
                self._reject("hall", "stamp")
                return
            self._hall_value = value
            self._hall_prev_ns = self._hall_ns
            self._hall_ns = ns
            self._hall_repeats = 0
            if self._base_ns == _NEVER:
                self._base_ns = ns
        else:
            self._reject("hall", "stamp")  # older than the latest accepted
            return
        self._lockstep_try(rx)

    def _on_rod_lockstep(self, raw: bytes) -> None:
        rx = time.perf_counter()
        try:
            ns, (value, _duty) = decode_push_rod(raw)
        except Rejected as exc:
            bad = self._lockstep_bad_sample("push_rod", exc, self._rod_ns, self._rod_bad_ns)
            if bad is not None:
                self._rod_bad_ns = bad
                self._lockstep_try(rx)
            return
        if ns == self._rod_ns:
            if ns == self._answered_ns:
                return  # the Hall resend of the same sample republishes the command
            self._rod_repeats += 1
        elif ns > self._rod_ns:
            if self._answered_ns != _NEVER and ns > self._answered_ns + self._ahead_ns:
                self._reject("push_rod", "stamp")
                return
            self._rod_value = value
            self._rod_prev_ns = self._rod_ns
            self._rod_ns = ns
            self._rod_repeats = 0
            if self._base_ns == _NEVER:
                self._base_ns = ns
        else:
            self._reject("push_rod", "stamp")
            return
        self._lockstep_try(rx)

    def _on_ref_lockstep(self, raw: bytes) -> None:
        rx = time.perf_counter()
        what = "non-finite"
        try:
            ns, xd = decode_reference(raw)
        except Rejected as exc:
            # A rejected reference of a new sample S still defines S: it is answered at once with
            # zero torque (a 'reference' fault, ERROR) instead of holding the plant, which would
            # resend S for ever.
            ns = self._lockstep_bad_sample("reference", exc, self._ref_ns - 1, _NEVER)
            if ns is None:
                return
            xd, what = _NO_REFERENCE, f"rejected: {exc.reason}"
        if ns == self._ref_ns:
            if ns == self._answered_ns:
                if self._hall_ns != ns:
                    self._republish()  # answered without a Hall sample of S: no Hall resend to do it
                return
            self._ref_repeats += 1
        elif ns > self._ref_ns:
            if self._answered_ns != _NEVER and ns > self._answered_ns + self._ahead_ns:
                self._reject("reference", "stamp")
                return
            self._ref_xd = xd
            self._ref_what = what
            self._ref_ns = ns
            self._ref_repeats = 0
            if self._base_ns == _NEVER:
                self._base_ns = ns
        else:
            self._reject("reference", "stamp")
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

        A sensor whose sample of S was rejected (its stamp readable, its content not) is not waited
        for: S is computed without it as for a missing one while a ≤ sensor_timeout (the age runs
        from its latest accepted sample), with zero torque once stale. So a sensor sending only bad
        messages zeroes the torque from the first sample more than sensor_timeout after its last
        good one, exactly as a dropout does, and is used again from its next good sample on.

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
            if not self._recorder_listening():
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
            hall_wait = not hall_ok and self._hall_bad_ns != s  # a rejected sample of S is not waited for
        rod_ok = r == s
        before = self._rod_prev_ns if rod_ok else r
        age = s - (before if before != _NEVER else self._base_ns)
        if age > timeout:
            rod_ok = False
            faults.append(("push_rod", age * 1e-9, "stale"))
            rod_wait = False
        else:
            rod_wait = not rod_ok and self._rod_bad_ns != s
        if hall_wait or rod_wait:
            # Resends of S seen twice: every message of the first resend has had a whole resend
            # period to arrive, so the sensor's sample of S was not published.
            if not self._complete_seen:
                return  # before the first complete set a missing sensor is still being discovered
            declared = ((not hall_wait or self._hall_dropped_ns == s) and (not rod_wait or self._rod_dropped_ns == s))
            if not declared and not (self._ref_repeats >= _GIVE_UP_RESENDS
                    or (h == s and self._hall_repeats >= _GIVE_UP_RESENDS)
                    or (r == s and self._rod_repeats >= _GIVE_UP_RESENDS)):
                return
            if not faults:
                self._missing_samples += 1
        # The offline grid time t = k·dt (k from the integer-ns stamp, exact for any realistic k).
        k = round(s * self._rate / NS_PER_S)
        self._answered_ns = s
        if hall_ok and rod_ok:
            self._complete_seen = True
        self._control(k * self._dt, s, hall_ok, rod_ok, rx)

    def _on_faults_lockstep(self, msg: Any) -> None:
        """/ehb/faults: the plant's fault states at a sample; a sensor dropout there is not waited for."""
        ns = msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec
        for status in msg.status:
            if status.message != "active":
                continue
            if status.name == _HALL_DROPOUT:
                self._hall_dropped_ns = max(self._hall_dropped_ns, ns)
            elif status.name == _ROD_DROPOUT:
                self._rod_dropped_ns = max(self._rod_dropped_ns, ns)
        self._lockstep_try(time.perf_counter())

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
    # A stamp older than the input's latest accepted sample, or ahead of this node's clock by more
    # than sensor_timeout, is rejected as 'stamp': a future stamp would otherwise pass the staleness
    # test for as long as it lies ahead, with its value frozen (and hold every later sample back).
    def _on_hall_realtime(self, raw: bytes) -> None:
        try:
            ns, (value,) = decode_hall(raw)
        except Rejected as exc:
            self._reject("hall", exc.reason)
            return
        if ns < self._hall_ns or ns > self._now_ns() + self._timeout_ns:
            self._reject("hall", "stamp")
            return
        self._hall_value = value
        self._hall_ns = ns

    def _on_rod_realtime(self, raw: bytes) -> None:
        try:
            ns, (value, _duty) = decode_push_rod(raw)
        except Rejected as exc:
            self._reject("push_rod", exc.reason)
            return
        if ns < self._rod_ns or ns > self._now_ns() + self._timeout_ns:
            self._reject("push_rod", "stamp")
            return
        self._rod_value = value
        self._rod_ns = ns

    def _on_ref_realtime(self, raw: bytes) -> None:
        try:
            ns, xd = decode_reference(raw)
        except Rejected as exc:
            self._reject("reference", exc.reason)
            return
        if ns < self._ref_ns or ns > self._now_ns() + self._timeout_ns:
            self._reject("reference", "stamp")
            return
        self._ref_xd = xd
        self._ref_ns = ns

    def _on_tick(self) -> None:
        """One realtime control cycle on the latest samples."""
        tick = time.perf_counter()
        now_ns = self._clock.now().nanoseconds
        if self._t0_ns is None:
            self._t0_ns = now_ns
            self._first_tick_perf = tick
        elif self._last_cycle_perf is not None:
            # Periods the timer skipped (a loaded machine): the plant held the last torque over them.
            skipped = round((tick - self._last_cycle_perf) / self._dt) - 1
            for _ in range(min(skipped, _MAX_COAST_PERIODS)):
                self._guard.coast()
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
        x1m = push_rod_to_angle(self._rod_value, self._lead) if rod_ok else NAN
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
        u, x_hat = self._guard.step(t, self._hall_value, hall_ok, x1m, rod_ok, self._ref_xd, faults,
                                    self._ref_what)
        done = time.perf_counter()
        self._compute.add(done - start)

        sec, nsec = divmod(stamp_ns, NS_PER_S)
        command = self._command_cdr
        buffer = command.buffer
        command.pack_stamp(buffer, command.stamp_offsets[0], sec, nsec)
        command.pack_double(buffer, command.slot_offsets[0], u)
        payload = self._command_bytes = bytes(buffer)
        # Published inline, not through _publish: one call less per cycle.
        try:
            self._command_pub.publish(payload)
        except Exception:
            if self.context.ok():
                raise
            return
        published = time.perf_counter()
        if now_ns is None:
            self._latency.add(published - ref_perf)
        elif not faults:  # a zero torque from stale data is no sensor-to-actuation path
            self._latency.add((now_ns - max(self._hall_ns, self._rod_ns)) * 1e-9 + (published - ref_perf))

        state = self._state_cdr
        buffer = state.buffer
        state.pack_stamp(buffer, state.stamp_offsets[0], sec, nsec)
        self._state_values(buffer, state.slot_offsets[0], *x_hat, *self._law.telemetry())
        try:
            self._state_pub.publish(bytes(buffer))
        except Exception:
            if self.context.ok():
                raise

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

    # ================================================================== health and figures
    def _describe_fault(self, fault: Fault) -> str:
        name, age, what = fault
        if what == "stale":
            if math.isnan(age):
                return f"{name} (no sample yet)"
            text = f"{name} (age {age * 1e3:.3g} ms > {self._timeout_s * 1e3:.3g} ms"
            last = self._rejections.last
            if last.startswith(f"{name}: "):  # stale because its messages are rejected
                text += f"; last message rejected: {last[len(name) + 2:]}"
            return text + ")"
        return f"{name} ({what})"

    def _note_fault_entry(self) -> str:
        """On entering zero torque: the faults' description (the first is kept for the figures)."""
        self._last_stale = self._describe_fault(self._faults[0])
        self._last_stale_name = self._faults[0][0]
        return ", ".join(self._describe_fault(f) for f in self._faults)

    def _health(self) -> tuple[str, str]:
        """(level, message) of the /diagnostics status."""
        if self._fault_active:
            text = ", ".join(self._describe_fault(f) for f in self._faults) or self._last_stale
            if self._waiting_first:
                return "WARN", f"waiting for {text}; commanding 0 N·m"
            return "ERROR", f"{text}; commanding 0 N·m"
        rejected = self._rejections.since_mark
        if rejected:
            doing = "waiting for the first sample" if self._cycles == 0 else f"controlling ({self._cycles} cycles)"
            return "WARN", (f"{rejected} input messages rejected since the last report "
                            f"(last {self._rejections.last}); {doing}")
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
            # A loaded machine skips ticks (the timer never catches up): shown here, not caught up.
            values["missed_ticks"] = missed_periods(self._first_tick_perf, self._last_cycle_perf, self._dt,
                                                    self._cycles)
        rejections = self._rejections
        values.update({
            "overruns": self._overruns,
            "latency_ms_median": l_med * 1e3, "latency_ms_p99": l_p99 * 1e3, "latency_ms_max": l_max * 1e3,
            "stale_events": self._stale_events, "zero_torque_cycles": self._zero_torque_cycles,
            "last_stale_sensor": self._last_stale,
            "missing_samples": self._missing_samples, "republished_commands": self._republished,
            "observer_resets": self._guard.observer_resets, "law_resets": self._guard.law_resets,
            "rejected_messages": rejections.total, "last_rejected": rejections.last,
        })
        values.update(rejections.by_key)
        return values

    def _window_figures(self, mark: bool) -> tuple[str, str, dict[str, Any]]:
        """(level, message, values) of a /diagnostics report since the previous periodic one.

        ``mark``: this is a periodic report, the next window starts now.
        """
        level, message = self._health()
        values = self.figures(self._diag_cycles_mark)
        now = time.perf_counter()
        if self._mode == "lockstep":
            elapsed = now - self._diag_perf_mark
            values["steps_per_s"] = (self._cycles - self._diag_cycles_mark) / elapsed if elapsed > 0 else NAN
        if mark:
            self._diag_cycles_mark = self._cycles
            self._diag_perf_mark = now
            self._rejections.set_mark()
        return level, message, values

    def _summary(self) -> str:
        """The run's one-line summary (the same figures as /diagnostics, over all cycles kept)."""
        f = self.figures()
        elapsed = time.perf_counter() - self._start_perf
        period = ""
        if self._mode == "realtime":
            period = (f", period error µs median/p99 {f['period_error_us_median']:.1f}/"
                      f"{f['period_error_us_p99']:.1f}")
        return (f"summary: {f['cycles']} cycles in {elapsed:.1f} s wall ({f['mode']}, {f['controller_type']}); "
                f"compute µs median/p99/max {f['compute_us_median']:.1f}/{f['compute_us_p99']:.1f}/"
                f"{f['compute_us_max']:.1f}{period}, overruns {f['overruns']}; latency ms median/p99/max "
                f"{f['latency_ms_median']:.3f}/{f['latency_ms_p99']:.3f}/{f['latency_ms_max']:.3f}; "
                f"stale_events {f['stale_events']}, zero_torque_cycles {f['zero_torque_cycles']}, "
                f"last stale {f['last_stale_sensor']}; missing {f['missing_samples']}, republished "
                f"{f['republished_commands']}, rejected {f['rejected_messages']} (last {f['last_rejected']}), "
                f"resets observer/law "
                f"{f['observer_resets']}/{f['law_resets']}")

    # ================================================================== provided by the node
    def _reject(self, source: str, reason: str) -> None:
        raise NotImplementedError

    def _fault_changed(self) -> None:
        raise NotImplementedError

    def _recorder_listening(self) -> bool:
        raise NotImplementedError

    def _now_ns(self) -> int:
        raise NotImplementedError

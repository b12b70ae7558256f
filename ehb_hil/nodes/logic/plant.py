"""The plant's behaviour without ROS: samples, commands, lockstep pacing, realtime hold, its health.

Lockstep: for each sample k at t_k = k / sample_rate, ``/clock`` t_k, then hall(k) and push_rod(k),
measured once and cached (a resend publishes the same bytes). The command stamped t_k steps the plant
by one period (after ``/ehb/truth`` (k) is published with the torque applied); any other stamp is
ignored and counted. With a recorder that reports its progress (``recorder_max_lead`` > 0), sample k
is published only once every per-sample topic stamped up to t_k − ``recorder_max_lead`` is on disk.
At t_k ≥ run_duration > 0 stepping stops.

Realtime: each tick steps the plant by the elapsed time since the previous one (≤ 10 periods),
holding the torque chosen at that tick, samples, and publishes the sensors and the truth stamped
now. The torque held next is the latest command if it is younger than ``command_timeout``, else 0.

Malformed commands never raise (:func:`ehb_hil.wire.parse_command`): they are counted by reason
(``commands_rejected_<reason>``); a correctly stamped lockstep command with a huge or non-finite
torque still answers its sample, with 0 N·m.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any, Sequence

from ehb_hil.nodes.logic.stats import missed_periods
from ehb_hil.params import check_consistency
from ehb_hil.topics import (TOPIC_CLOCK, TOPIC_COMMAND, TOPIC_CONTROLLER_STATE, TOPIC_HALL, TOPIC_PUSH_ROD,
                            TOPIC_REFERENCE, TOPIC_TRUTH)
from ehb_hil.wire import COMMAND_REJECT_REASONS, NS_PER_S, Rejected, header_stamp, ns_from_seconds, parse_command

__all__ = ["PlantLogic", "REJECT_REASONS", "WAITING", "RUNNING", "COMPLETE", "DIVERGED", "check_plant_consistency"]

NAN = float("nan")
#: Why a command was rejected (``commands_rejected_<reason>`` on /diagnostics): the wire's, and a
#: stamp older than the sample awaited (``stamp_old``) or another one (``stamp_mismatch``).
REJECT_REASONS: tuple[str, ...] = COMMAND_REJECT_REASONS + ("stamp_old", "stamp_mismatch")
# Run states, shown on /diagnostics.
WAITING, RUNNING, COMPLETE, DIVERGED = "waiting", "running", "complete", "diverged"
#: A sample time past any run's (ns): every stamp published so far is due on disk.
_EVERYTHING = 1 << 62
_SEVERITY = {"OK": 0, "WARN": 1, "ERROR": 2}
# Realtime: a tick after a stall steps at most this many periods (a stall must not become one huge,
# inaccurate RK4 step of the soft mesh).
_MAX_PERIODS_PER_TICK = 10


class PlantLogic:
    """The plant node's samples, commands and counters: a mixin of its node class.

    :class:`~ehb_hil.nodes.plant_node.PlantNode` provides: ``_plant``, ``_faults`` and
    ``_schedule`` (the core's plant, fault injector and its schedule), the templates ``_hall_cdr``,
    ``_push_rod_cdr``, ``_truth_cdr`` and ``_clock_cdr``, the publishers ``_clock_pub``,
    ``_hall_pub``, ``_push_rod_pub`` and ``_truth_pub`` (``publish(bytes)``), ``_now_ns`` (realtime:
    node-clock time in ns), and the methods ``_publish_faults(kinds)``, ``_publish_diagnostics()``,
    ``_complete()``, ``_diverge()`` and ``_log(level, text)`` (a throttled ``info`` or ``warning``
    line; one throttle per level).
    """

    _plant: Any
    _faults: Any
    _schedule: Any
    _hall_cdr: Any
    _push_rod_cdr: Any
    _truth_cdr: Any
    _clock_cdr: Any
    _clock_pub: Any
    _hall_pub: Any
    _push_rod_pub: Any
    _truth_pub: Any

    def _init_logic(self, p: dict[str, Any]) -> None:
        """The state of a fresh plant node from its ``plant`` parameters (``_plant`` is built)."""
        self._mode: str = p["clock_mode"]
        self._rate: float = p["sample_rate"]
        self._dt: float = 1.0 / self._rate
        self._run_duration: float = p["run_duration"]
        # Index of the first sample not run: t_k ≥ run_duration, with a tolerance so that e.g.
        # 0.3 s at 1 kHz is 300 steps whatever the float rounding of 0.3·1000.
        self._k_stop: int | None = (math.ceil(self._run_duration * self._rate - 1e-9)
                                    if self._run_duration > 0.0 else None)
        # Whether the current sample's Hall / push-rod message is suppressed (a dropout).
        self._hall_dropped = self._rod_dropped = False
        self._faults_started = False  # the start-up /ehb/faults message is out

        # Counters (all shown on /diagnostics).
        self._k = 0                      # current sample (lockstep) / ticks done (realtime)
        self._applied = 0                # commands applied (lockstep) / received (realtime)
        self._rejected = 0               # commands rejected, all reasons
        self._rejected_by = dict.fromkeys(REJECT_REASONS, 0)
        self._nonfinite = 0              # non-finite torques replaced by 0
        self._resends = 0                # lockstep: samples published again
        self._timeout_ticks = 0          # realtime: ticks holding 0 because the command was stale
        self._timeout_episodes = 0
        self._dropped = 0                # push-rod messages not published (fault)
        self._hall_dropped_count = 0     # Hall messages not published (fault)
        self._state = WAITING
        self._wall_start: float | None = None   # time.monotonic() of the first sample
        self._wall_end: float | None = None     # ... of completion (or divergence)
        self._cpu_start = self._cpu_end = 0.0   # time.process_time() at the same instants
        self._wall_first_command: float | None = None  # lockstep: when sample 0 was answered
        self._hall_bytes = self._push_rod_bytes = self._clock_bytes = b""
        self._window = self._counters()      # counters at the previous diagnostics tick
        self._window_wall = time.monotonic()
        self._window_k = 0
        self._steps_per_second = NAN
        self._last_level = "OK"
        self._max_lead_ns: int | None = None  # lockstep with a recorder: see _init_lockstep
        if self._mode == "lockstep":
            self._init_lockstep(p)
        else:
            self._init_realtime(p)

    def _init_lockstep(self, p: dict[str, Any]) -> None:
        self._resend_period: float = p["lockstep_resend_period"]
        self._wait_for_recorder: bool = p["wait_for_recorder"]
        self._clock_observers: int = p["clock_observers"]
        # Back-pressure: sample k waits while t_k leads the recorder's written progress by more
        # than this (integer ns; None: never waits).
        lead = p["recorder_max_lead"]
        self._max_lead_ns = ns_from_seconds(lead) if self._wait_for_recorder and lead > 0.0 else None
        self._written_ns = -1                 # the recorder's /ehb/truth on disk (ns of sample time)
        # topic -> stamp (ns) of its latest message on disk, per the recorder; None before its first report
        self._written: dict[str, int] | None = None
        # topic -> stamps (ns) of messages known to be published and not yet required on disk,
        # and the latest stamp that is required (≤ t_k − lead).
        self._pending: dict[str, deque[int]] = {t: deque() for t in (
            TOPIC_TRUTH, TOPIC_CLOCK, TOPIC_HALL, TOPIC_PUSH_ROD, TOPIC_REFERENCE, TOPIC_COMMAND,
            TOPIC_CONTROLLER_STATE)}
        self._required: dict[str, int] = {}
        self._truth_ns = 0                    # stamp of the truth being built (ns)
        self._recorder_wait_since: float | None = None  # monotonic time the current wait began
        self._recorder_waits = 0              # samples that waited for the recorder
        self._recorder_wait_s = 0.0           # wall time spent waiting for it
        self._recorder_gone = False           # progress publisher lost: unpaced from then on
        # Whether the controller publishes its state (ours does, a foreign one need not): only then is
        # the state of each sample due on disk. Set by the node from the graph.
        self._pace_state = False
        self._t = 0.0
        self._sec = self._nanosec = -1       # stamp of the sample awaiting its command
        self._x = self._plant.x
        self._transmitted = NAN
        self._last_publish = 0.0

    def _init_realtime(self, p: dict[str, Any]) -> None:
        self._timeout_ns = int(round(p["command_timeout"] * NS_PER_S))
        self._period_ns = int(round(self._dt * NS_PER_S))
        self._max_step_ns = _MAX_PERIODS_PER_TICK * self._period_ns
        self._u_held = 0.0                   # torque held from the previous tick to this one
        self._command_u = 0.0                # latest command (non-finite already replaced by 0)
        self._command_ns: int | None = None  # node-clock time of its receipt
        self._command_stamp = (-(2**31), 0)  # header stamp of the latest accepted command
        self._timed_out = False
        self._prev_tick_ns: int | None = None
        self._first_tick_ns: int | None = None  # the grid the missed ticks are counted on

    # ------------------------------------------------------------------------------ helpers
    def _stamp_all(self, ns: int) -> None:
        """Stamp the sample's messages (sensors, truth, /clock) with ``ns`` (integer ns)."""
        sec, nanosec = divmod(ns, NS_PER_S)
        # The struct packer itself, not CdrTemplate.set_stamp: one Python call less per template.
        for template in (self._hall_cdr, self._push_rod_cdr, self._truth_cdr, self._clock_cdr):
            template.pack_stamp(template.buffer, template.stamp_offsets[0], sec, nanosec)

    def _dropout(self, t: float) -> bool:
        """Whether push-rod messages are suppressed at run time t (s) by the current schedule."""
        return self._schedule.active("push_rod_dropout", t)

    def _clip(self, u: float) -> float:
        """The torque the plant really holds (its optional limit applied)."""
        limit = self._plant.torque_limit
        if limit is None:
            return u
        return limit if u > limit else (-limit if u < -limit else u)

    def _fault_time(self, t: float) -> None:
        """Set the faults' run time (s) and publish /ehb/faults if a kind switched (or at start-up).

        Lockstep: also at every sample a sensor drops, before the sample goes out, so the controller
        knows a missing sample of that stamp was not published (and need not wait to give it up:
        how long a published one takes on a loaded machine is not bounded).
        """
        changed = self._faults.at_time(t)
        faults = self._faults
        self._hall_dropped = faults.active("hall_dropout")
        self._rod_dropped = faults.active("push_rod_dropout")
        if not self._faults_started:
            self._faults_started = True
            self._publish_faults(())
        elif changed:
            self._publish_faults(changed)
        elif self._mode == "lockstep" and (self._hall_dropped or self._rod_dropped):
            self._publish_faults(())

    def _reject(self, reason: str) -> None:
        self._rejected += 1
        self._rejected_by[reason] += 1
        self._update_level()

    def _measure(self, t: float) -> bool:
        """Sample both sensors into the cached messages at run time t; False if the state diverged."""
        x = self._plant.x
        x1, x2, x3, x4 = x
        if not math.isfinite(x1 + x2 + x3 + x4):
            # Hall and push-rod decoding cannot quantise inf/NaN; stop instead of raising per sample.
            self._diverge()
            return False
        self._x = x
        hall = self._hall_cdr
        faults = self._faults
        hall.pack_double(hall.buffer, hall.slot_offsets[0], faults.measure_hall(x3))
        self._hall_bytes = hall.payload()
        reading = faults.measure_push_rod(t, x1)
        push_rod = self._push_rod_cdr
        buffer, offsets, pack = push_rod.buffer, push_rod.slot_offsets, push_rod.pack_double
        pack(buffer, offsets[0], reading.displacement)
        pack(buffer, offsets[1], reading.duty)
        self._push_rod_bytes = push_rod.payload()
        return True

    def _truth_payload(self, x: tuple[float, float, float, float], transmitted: float, u: float) -> bytes:
        """/ehb/truth: position [x1, x3], velocity [x2, x4], effort [D, u held]."""
        truth = self._truth_cdr
        buffer, offsets, pack = truth.buffer, truth.slot_offsets, truth.pack_double
        pack(buffer, offsets[0], x[0])
        pack(buffer, offsets[1], x[2])
        pack(buffer, offsets[2], x[1])
        pack(buffer, offsets[3], x[3])
        pack(buffer, offsets[4], transmitted)
        pack(buffer, offsets[5], u)
        return truth.payload()

    # ------------------------------------------------------------------------------ lockstep
    def _start_lockstep(self) -> None:
        """Publish sample 0 (the graph is up)."""
        self._state = RUNNING
        self._wall_start = self._window_wall = time.monotonic()
        self._cpu_start = time.process_time()
        self._next_sample()

    def _next_sample(self, truth: bytes | None = None) -> None:
        """Measure sample k and publish it, or finish the run.

        ``truth`` (the /ehb/truth of sample k − 1, only a recorder's) is published after sample k:
        the other nodes wait for sample k, not for it, so its publish is off the lockstep's path. At
        the end of the run it is published before the run is reported complete.
        """
        k = self._k
        if self._k_stop is not None and k >= self._k_stop:
            if truth is not None:
                self._publish_truth(truth)
            if self._max_lead_ns is not None and not self._recorder_gone and self._recorder_behind(_EVERYTHING):
                # 'complete' means the bag holds the whole run: the campaign stops the nodes on it, and
                # on a loaded machine the last samples were still in flight to the recorder (lost
                # with the plant's process).
                self._recorder_wait_since = time.monotonic()
                return
            self._complete()
            return
        t = k / self._rate
        ns = ns_from_seconds(t)
        if self._max_lead_ns is not None and not self._recorder_gone and self._recorder_behind(ns):
            # The truth of k − 1 goes out now (the recorder's progress needs it), sample k once
            # _on_written lets it.
            if truth is not None:
                self._publish_truth(truth)
            self._recorder_wait_since = time.monotonic()
            self._recorder_waits += 1
            return
        self._sec, self._nanosec = divmod(ns, NS_PER_S)
        self._stamp_all(ns)
        self._fault_time(t)
        if not self._measure(t):  # diverged (reported): no sample k, but the truth of k − 1
            if truth is not None:
                self._publish_truth(truth)
            return
        self._clock_bytes = self._clock_cdr.payload()
        self._transmitted = self._plant.transmitted_torque
        self._t = t
        if self._rod_dropped:
            self._dropped += 1
        if self._hall_dropped:
            self._hall_dropped_count += 1
        self._publish_sample()
        if self._max_lead_ns is not None:
            pending = self._pending
            pending[TOPIC_CLOCK].append(ns)
            if not self._hall_dropped:
                pending[TOPIC_HALL].append(ns)
            if not self._rod_dropped:
                pending[TOPIC_PUSH_ROD].append(ns)
        if truth is not None:
            self._publish_truth(truth)

    def _publish_truth(self, truth: bytes) -> None:
        self._truth_pub.publish(truth)
        if self._max_lead_ns is not None:
            self._pending[TOPIC_TRUTH].append(self._truth_ns)

    def _recorder_behind(self, ns: int) -> bool:
        """Whether some topic is not yet on disk up to ``ns`` − the lead (sample ``ns`` must wait)."""
        limit = ns - self._max_lead_ns  # type: ignore[operator]
        required = self._required
        for topic, stamps in self._pending.items():
            while stamps and stamps[0] <= limit:
                required[topic] = stamps.popleft()
        written = self._written
        if written is None:
            return bool(required)
        return any(written.get(topic, need) < need for topic, need in required.items())

    def _on_written(self, msg: Any) -> None:
        """The recorder's progress (a JointState: topics, seconds on disk): resume a sample waiting for it."""
        if len(msg.name) != len(msg.position):
            return  # not our recorder's message: it paces nothing
        self._written = {name: ns_from_seconds(t) if t >= 0.0 else -1 for name, t in zip(msg.name, msg.position)}
        self._written_ns = self._written.get(TOPIC_TRUTH, -1)
        if self._recorder_wait_since is not None and not self._recorder_behind(self._recorder_gate_ns()):
            self._resume_after_recorder()

    def _recorder_gate_ns(self) -> int:
        """The sample time (ns) the waiting sample needs on disk up to, less the lead: every stamp
        published once the run is over."""
        if self._k_stop is not None and self._k >= self._k_stop:
            return _EVERYTHING
        return ns_from_seconds(self._k / self._rate)

    def _resume_after_recorder(self) -> None:
        since, self._recorder_wait_since = self._recorder_wait_since, None
        if since is not None:
            self._recorder_wait_s += time.monotonic() - since
        if self._state == RUNNING:
            self._next_sample()

    def _publish_sample(self) -> None:
        """/clock then the cached sensor messages of the current sample."""
        self._clock_pub.publish(self._clock_bytes)
        if not self._hall_dropped:
            self._hall_pub.publish(self._hall_bytes)
        if not self._rod_dropped:
            self._push_rod_pub.publish(self._push_rod_bytes)
        self._last_publish = time.monotonic()

    def _on_command_lockstep(self, data: bytes) -> None:
        huge = False
        try:
            sec, nanosec, u = parse_command(data)
        except Rejected as exc:
            if exc.reason != "huge":
                self._reject(exc.reason)  # not a well-formed command: it answers no sample
                return
            # Its stamp as sent, not exc.stamp_ns: an invalid nanosec must stay no sample's.
            (sec, nanosec), u, huge = header_stamp(data), 0.0, True
        if (self._state != RUNNING or nanosec != self._nanosec or sec != self._sec
                or self._recorder_wait_since is not None):
            # A late duplicate (after a resend, or of the sample just stepped while the next one
            # waits for the recorder) or a command for another sample: never applied.
            self._reject("stamp_old" if (sec, nanosec) < (self._sec, self._nanosec)
                         or self._recorder_wait_since is not None else "stamp_mismatch")
            return
        if huge:
            # Its sample's answer, but the torque is not credible: 0 N·m, so the run goes on.
            self._reject("huge")
        elif not math.isfinite(u):
            self._nonfinite += 1
            u = 0.0
            self._update_level()
        plant = self._plant
        # A lost command (fault): the sample is answered with 0 N·m.
        self._faults.step(self._faults.command(u), self._dt)
        # Truth of sample k: the state the sensors saw and the torque held from t_k to t_{k+1}
        # (published by _next_sample right after sample k + 1).
        truth = self._truth_payload(self._x, self._transmitted, plant.applied_torque)
        if self._max_lead_ns is not None:
            # Sample k's stamp on the truth and on what answered it (reference, command, state).
            ns = self._truth_ns = sec * NS_PER_S + nanosec
            pending = self._pending
            pending[TOPIC_REFERENCE].append(ns)
            pending[TOPIC_COMMAND].append(ns)
            if self._pace_state:
                pending[TOPIC_CONTROLLER_STATE].append(ns)
        if self._applied == 0:
            self._wall_first_command = time.monotonic()
        self._applied += 1
        self._k += 1
        self._next_sample(truth)

    # ------------------------------------------------------------------------------ realtime
    def _on_command_realtime(self, data: bytes) -> None:
        try:
            sec, nanosec, u = parse_command(data)
        except Rejected as exc:
            self._reject(exc.reason)
            return
        stamp = (sec, nanosec)
        if stamp < self._command_stamp:
            self._reject("stamp_old")  # computed from older samples than the command held
            return
        if self._faults.active("command_loss"):
            self._faults.command(u)  # counted as lost; the held command ages into the timeout
            return
        self._command_stamp = stamp
        if not math.isfinite(u):
            self._nonfinite += 1
            u = 0.0
        self._command_u = u
        self._command_ns = self._now_ns()
        self._applied += 1

    def _on_tick(self) -> None:
        now_ns = self._now_ns()
        plant = self._plant
        prev = self._prev_tick_ns
        self._prev_tick_ns = now_ns
        if prev is None:
            self._first_tick_ns = now_ns
        else:
            elapsed = now_ns - prev
            if elapsed > self._max_step_ns:
                elapsed = self._max_step_ns
            if elapsed > 0:  # a clock that stood still (or jumped back) holds the state
                self._faults.step(self._u_held, elapsed * 1e-9)
        self._k += 1
        t = plant.t
        if self._k_stop is not None and t >= self._run_duration - 1e-9:
            self._complete()
            return
        self._stamp_all(now_ns)
        self._fault_time(t)
        if not self._measure(t):
            return
        if self._hall_dropped:
            self._hall_dropped_count += 1
        else:
            self._hall_pub.publish(self._hall_bytes)
        if self._rod_dropped:
            self._dropped += 1
        else:
            self._push_rod_pub.publish(self._push_rod_bytes)

        # The torque held until the next tick: the latest command, unless it is too old.
        received = self._command_ns
        if received is not None and now_ns - received <= self._timeout_ns:
            u = self._command_u
            if self._timed_out:
                self._timed_out = False
                self._log("info", "commands resumed")
        else:
            u = 0.0
            if received is not None:
                self._timeout_ticks += 1
                if not self._timed_out:
                    self._timed_out = True
                    self._timeout_episodes += 1
                    self._log("warning", f"command timeout at t = {t:.3f} s: last command "
                                         f"{(now_ns - received) * 1e-6:.1f} ms old, holding 0 N·m")
                    self._update_level()
        u = self._clip(u)
        self._u_held = u
        self._truth_pub.publish(self._truth_payload(self._x, plant.transmitted_torque, u))

    # ------------------------------------------------------------------------------ health and figures
    def _counters(self) -> tuple[int, int, int, int, int]:
        return (self._rejected, self._nonfinite, self._resends, self._timeout_ticks, self._dropped)

    def _level(self) -> tuple[str, str]:
        """(level, message) from the run state and the counters since the previous diagnostics tick."""
        rejected, nonfinite, resends, timeouts, _ = (now - before for now, before in
                                                     zip(self._counters(), self._window))
        if self._state == DIVERGED:
            return "ERROR", "plant state not finite: stepping stopped"
        if self._mode == "realtime":
            if self._timed_out:
                return "ERROR", "command timeout: holding 0 N·m"
            if self._command_ns is None and self._state == RUNNING:
                return "WARN", "no command received yet: holding 0 N·m"
        problems = []
        if timeouts:
            problems.append(f"{timeouts} command timeouts")
        if resends:
            problems.append(f"{resends} resends")
        if rejected:
            problems.append(f"{rejected} rejected commands")
        if nonfinite:
            problems.append(f"{nonfinite} non-finite commands")
        if problems:
            return "WARN", ", ".join(problems) + " in the last second"
        if self._state == WAITING:
            return "OK", f"waiting for a {TOPIC_COMMAND} publisher and a {TOPIC_HALL} subscriber"
        if self._mode == "lockstep" and self._recorder_wait_since is not None:
            return "OK", "running, waiting for the recorder to write"
        if self._state == COMPLETE:
            return "OK", "run complete"
        return "OK", "running"

    def _update_level(self) -> None:
        """Publish the status at once when its level rises (an improvement waits for the next tick).

        Reporting only escalations immediately keeps a flapping condition (e.g. single late
        commands in realtime) from turning /diagnostics into a per-sample stream.
        """
        level, _ = self._level()
        if _SEVERITY[level] > _SEVERITY[self._last_level]:
            self._publish_diagnostics()

    def _status(self) -> tuple[str, str, dict[str, Any]]:
        """(level, message, values) of the plant's /diagnostics status; the level is remembered."""
        level, message = self._level()
        self._last_level = level
        steps, wall, rate = self._throughput()
        values: dict[str, Any] = {
            "mode": self._mode,
            "state": self._state,
            "sample": self._k,
            "sim_time": self._plant.t,
            "steps_per_second": self._steps_per_second,
            "wall_time": wall,
            "mean_steps_per_second": rate,
            "cpu_us_per_step": self._cpu_per_step() * 1e6,
            "commands_applied" if self._mode == "lockstep" else "commands_received": self._applied,
            "commands_nonfinite": self._nonfinite,
            "push_rod_dropped": self._dropped,
            "push_rod_dropout": self._rod_dropped,
            "hall_dropped": self._hall_dropped_count,
            "hall_dropout": self._hall_dropped,
            "commands_lost": self._faults.commands_lost,
            "faults_active": ",".join(self._faults.active_kinds) or "-",
            "commands_rejected": self._rejected,
            **{f"commands_rejected_{reason}": count for reason, count in self._rejected_by.items()},
        }
        if self._mode == "lockstep":
            values["resends"] = self._resends
            if self._max_lead_ns is not None:
                values["recorder_written_time"] = self._written_ns * 1e-9 if self._written_ns >= 0 else NAN
                values["recorder_waits"] = self._recorder_waits
                values["recorder_wait_s"] = self._recorder_wait_s
        else:
            values["missed_ticks"] = missed_periods(self._first_tick_ns, self._prev_tick_ns, self._period_ns, self._k)
            values["command_timeouts"] = self._timeout_ticks
            values["command_timeout_episodes"] = self._timeout_episodes
            values["timed_out"] = self._timed_out
        return level, message, values

    def _on_diagnostics(self) -> None:
        now = time.monotonic()
        elapsed = now - self._window_wall
        self._steps_per_second = (self._k - self._window_k) / elapsed if elapsed > 0.0 else NAN
        self._publish_diagnostics()
        self._window = self._counters()
        self._window_wall = now
        self._window_k = self._k

    def _finish(self, state: str) -> None:
        """No more steps: the run is ``state`` (complete or diverged) from now on."""
        self._state = state
        self._wall_end = time.monotonic()
        self._cpu_end = time.process_time()

    def _startup_note(self) -> str:
        """How long sample 0 waited for its command, and the step rate after it (lockstep).

        The plant starts when the controller's endpoints exist, which can be seconds before the
        controller answers (start-up, discovery); that wait is not the loop's speed.
        """
        first, end = self._wall_first_command, self._wall_end
        if first is None or self._wall_start is None or end is None or self._k < 2 or end <= first:
            return ""
        return (f"; {first - self._wall_start:.3f} s waiting for the first command, "
                f"{(self._k - 1) / (end - first):.0f} steps/s after it")

    def _recorder_note(self) -> str:
        """How often and how long the lockstep waited for the recorder to write (back-pressure)."""
        if self._mode != "lockstep" or self._max_lead_ns is None:
            return ""
        return f"; {self._recorder_waits} waits for the recorder ({self._recorder_wait_s:.3f} s)"

    def _cpu_per_step(self) -> float:
        """Process CPU time per step since the first sample (s), all threads (DDS included)."""
        if self._wall_start is None or self._k == 0:
            return NAN
        end = self._cpu_end if self._wall_end is not None else time.process_time()
        return (end - self._cpu_start) / self._k

    def _throughput(self) -> tuple[int, float, float]:
        """(steps, wall s, steps per wall s) since the first sample."""
        if self._wall_start is None:
            return self._k, 0.0, 0.0
        end = self._wall_end if self._wall_end is not None else time.monotonic()
        wall = end - self._wall_start
        return self._k, wall, (self._k / wall if wall > 0.0 else 0.0)

    def _summary(self) -> str:
        """The final one-line summary."""
        steps, wall, rate = self._throughput()
        extra = (f"{self._applied} commands applied, {self._rejected} rejected, {self._resends} resends"
                 + self._recorder_note().replace(";", ",")
                 if self._mode == "lockstep" else
                 f"{self._applied} commands received, {self._rejected} rejected, {self._timeout_ticks} timeout ticks")
        return (f"{self._state}: {steps} steps, {wall:.3f} s wall, {rate:.0f} steps/s, "
                f"{self._cpu_per_step() * 1e6:.0f} µs CPU per step, sim time {self._plant.t:.4f} s; "
                f"{extra}, {self._nonfinite} non-finite, {self._dropped} push-rod and {self._hall_dropped_count} Hall "
                f"messages dropped, {self._faults.commands_lost} commands lost")

    # ------------------------------------------------------------------------------ provided by the node
    def _publish_faults(self, kinds: Sequence[str]) -> None:
        raise NotImplementedError

    def _publish_diagnostics(self) -> None:
        raise NotImplementedError

    def _complete(self) -> None:
        raise NotImplementedError

    def _diverge(self) -> None:
        raise NotImplementedError

    def _log(self, level: str, text: str) -> None:
        raise NotImplementedError

    def _now_ns(self) -> int:
        raise NotImplementedError


def check_plant_consistency(values: dict[str, Any]) -> None:
    """The cross-parameter rules that concern the plant alone (integration and PWM ratios).

    :func:`~ehb_hil.params.check_consistency` also compares the plant with the other nodes;
    those parameters are not visible to the plant node, so the other nodes are given values that
    agree with the plant.

    Raises
    ------
    ParamError
        A rule is broken (one line naming the parameters).
    """
    mode, rate = values["clock_mode"], values["sample_rate"]
    check_consistency({"plant": values,
                       "controller": {"control_rate": rate, "clock_mode": mode},
                       "reference": {"publish_rate": rate, "clock_mode": mode}})

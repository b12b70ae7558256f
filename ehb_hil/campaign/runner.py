"""``ehb-hil campaign``: run a scenario's tests on the emulated rig, record, score and report them.

Plain Python orchestration, no launch files. For each test:

1. the test's parameters (:func:`~ehb_hil.campaign.scenario.configure_tests`) go into
   ``<test>/params.yaml``, a ROS 2 params file for plant, controller and reference;
2. a ROS domain id is reserved for the test (:func:`~ehb_hil.campaign.processes.reserve_domain_id`: an
   ``flock`` per id, so concurrent campaigns never share one), with localhost discovery and
   ``ROS_LOG_DIR`` in ``<test>/logs``;
3. ``reference``, ``controller``, ``plant`` and ``recorder`` start through the installed ``ehb-hil``
   executable, composed in one ``rig`` process or one process each (:mod:`ehb_hil.campaign.layout`,
   ``--rig``). A probe node in this process (:mod:`ehb_hil.campaign.probe`)
   listens to ``/diagnostics`` (and ``/clock`` for faults timed in simulated time):
   the plant reports ``running`` once every node has discovered every other (the plant's start
   gate, with ``wait_for_recorder``), then its simulated time, then ``complete``. No fixed sleeps;
4. the nodes are stopped in order (reference, controller, plant, then the recorder with SIGINT,
   waiting for it to close the bag; a composed rig closes its nodes in that order on one SIGINT); a
   bag left by a killed recorder is repaired;
5. the bag is scored (:func:`~ehb_hil.bag.score.score_run`), its figures and report written.

A node that exits or stops making progress fails its test with the node's name and its last log
lines; the others are stopped, the bag kept, and the campaign goes on. ``summary.json`` is rewritten
after each test, so an interrupted campaign keeps what it finished. Planning a campaign (this module's
import, scenarios, configurations) loads no rclpy: the probe is imported when a test starts.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shutil
import signal as signal_module
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import yaml

from ehb_hil.campaign import CampaignError
from ehb_hil.campaign.claims import SETTLING_TIME, evaluate_claims, settling_key
from ehb_hil.campaign.foreign import CONTROLLER_NODE, contract_violations, stall_reason
from ehb_hil.campaign.layout import (COMPOSED, REALTIME_PRIORITY, RIG_CHOICES, RIG_NODES, Layout, layout_for,
                                     node_environment, realtime_priority_available)
from ehb_hil.campaign.processes import NodeSpec, Rig, probe_context, process_cpu_seconds, reserve_domain_id
from ehb_hil.campaign.scenario import (Scenario, ScenarioTest, configure_tests, load_scenario, resolve_tests,
                                       run_duration, with_controller_command)
from ehb_hil.cliargs import OneLineParser, parse_or_exit
from ehb_hil.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from ehb_hil.params import params_file_text
from ehb_hil.topics import TOPIC_CLOCK, TOPIC_COMMAND, TOPIC_DIAGNOSTICS, TOPIC_HALL, TOPIC_PUSH_ROD
from ehb_hil.wire import Rejected, clock_from_cdr

__all__ = ["CampaignOptions", "run_campaign", "node_executable", "main", "campaign_main"]

_STATUS_PREFIX = "ehb_hil/"
_LOG_TAIL = 12


@dataclass
class CampaignOptions:
    """How a campaign runs (the command-line options, with their defaults).

    Attributes
    ----------
    startup_timeout : float
        Wall time allowed from starting the processes to the plant's first step (s).
    stall_timeout : float
        Wall time without simulated-time progress after which the test fails as hung (s).
    stop_timeout : float
        Wall time each node has to exit after SIGINT before it is killed (s); the recorder gets
        twice as long (it closes the bag).
    jobs : int
        Tests run at once (lockstep only; each on its own domain), 0 for one per usable core
        (:func:`campaign_jobs`). Realtime runs one at a time.
    live : bool or None
        Live progress line: None = only on a terminal.
    rig : str
        ``auto``, ``composed`` or ``processes``: where the nodes run (:mod:`ehb_hil.campaign.layout`).
    """

    startup_timeout: float = 60.0
    stall_timeout: float = 15.0
    stop_timeout: float = 5.0
    jobs: int = 1
    live: bool | None = None
    rig: str = "auto"


# ------------------------------------------------------------------------------------------ output
class Progress:
    """Start and end lines per test, and one live line (simulated time, real-time factor)."""

    def __init__(self, stream: Any = None, live: bool | None = None) -> None:
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.live = self.tty if live is None else live
        self._lock = threading.Lock()
        self._states: dict[str, str] = {}
        self._last_plain = 0.0
        self._shown = False

    def _clear(self) -> None:
        if self._shown and self.tty:
            self.stream.write("\r\033[K")
        self._shown = False

    def line(self, text: str) -> None:
        with self._lock:
            self._clear()
            self.stream.write(text + "\n")
            self.stream.flush()

    def update(self, test: str, text: str | None) -> None:
        with self._lock:
            if text is None:
                self._states.pop(test, None)
            else:
                self._states[test] = text
            if not self.live or not self._states:
                return
            summary = " | ".join(f"{name} {state}" for name, state in self._states.items())
            if self.tty:
                self.stream.write("\r\033[K  " + summary)
                self._shown = True
            elif time.monotonic() - self._last_plain >= 5.0:
                self.stream.write("  " + summary + "\n")
                self._last_plain = time.monotonic()
            self.stream.flush()


def default_out_dir(scenario: str) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    base = Path("bags") / f"{scenario}-{stamp}"
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def prepare_out_dir(out: Path, *, force: bool) -> Path:
    """Create the campaign's output directory; refuse a non-empty one unless ``force``; prove it writable."""
    if out.exists() and not out.is_dir():
        raise CampaignError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise CampaignError(f"--out {out}: exists and is not empty (use --force to replace it)")
        shutil.rmtree(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise CampaignError(f"--out {out}: cannot write there: {exc.strerror or exc}") from None
    return out


def _nested(values: Mapping[str, Any]) -> dict[str, Any]:
    """Dotted names as nested maps: the params-file layout rcl flattens back."""
    tree: dict[str, Any] = {}
    for name, value in values.items():
        *groups, leaf = name.split(".")
        node = tree
        for group in groups:
            node = node.setdefault(group, {})
        node[leaf] = value
    return tree


def write_params_file(config: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    """The full parameter set of plant, controller and reference as one ROS 2 params file."""
    document = {node: {"ros__parameters": _nested(config[node])} for node in RIG_NODES}
    path.write_text(params_file_text(document, "Written by ehb-hil campaign: the complete parameters of this test."))
    return path


def node_executable() -> list[str]:
    """The installed ``ehb-hil`` next to this interpreter (``python -m ehb_hil.cli`` if there is none)."""
    script = Path(sys.executable).parent / "ehb-hil"
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", "ehb_hil.cli"]


def _float_value(values: Mapping[str, str], key: str) -> float | None:
    try:
        value = float(values[key])
    except (KeyError, TypeError, ValueError):
        return None
    return value if math.isfinite(value) and value > 0 else None


def _signal_name(code: int | None) -> str:
    if code is None:
        return "running"
    if code < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal_module.Signals(-code).name}"
    return f"exit status {code}"


# ------------------------------------------------------------------------------------------ one test
@dataclass
class _Watch:
    """What the probe has heard on /diagnostics (and /clock): the state of the run."""

    state: str | None = None
    sim_time: float = 0.0
    steps_per_s: list[float] = field(default_factory=list)
    mean_steps_per_s: float | None = None
    last_seen: dict[str, float] = field(default_factory=dict)
    last_values: dict[str, dict[str, str]] = field(default_factory=dict)
    profile_done: bool = False  # realtime: the reference has reached the end of its profile

    def on_diagnostics(self, received: float, message: Any) -> None:
        """A diagnostic_msgs/DiagnosticArray: the rig nodes' ``ehb_hil/<node>`` statuses."""
        for status in message.status:
            if not status.name.startswith(_STATUS_PREFIX):
                continue
            name = status.name[len(_STATUS_PREFIX):]
            values = {kv.key: kv.value for kv in status.values}
            self.last_seen[name] = received
            self.last_values[name] = values
            if name == "reference":
                with contextlib.suppress(KeyError, ValueError, TypeError):
                    if float(values["run_time"]) >= float(values["profile_duration"]) - 1e-9:
                        self.profile_done = True
            if name == "plant":
                self.state = values.get("state", self.state)
                with contextlib.suppress(ValueError, TypeError):
                    self.sim_time = max(self.sim_time, float(values.get("sim_time", self.sim_time)))
                with contextlib.suppress(ValueError, TypeError):
                    rate = float(values.get("steps_per_second", "nan"))
                    if math.isfinite(rate) and self.state == "running":
                        self.steps_per_s.append(rate)
                with contextlib.suppress(ValueError, TypeError):
                    self.mean_steps_per_s = float(values.get("mean_steps_per_second", "nan"))

    def on_clock(self, received: float, data: bytes) -> None:
        """A raw rosgraph_msgs/Clock: the simulated time (faults are timed on it)."""
        try:
            sec, nanosec = clock_from_cdr(data)
        except Rejected:
            return  # not a valid time: it times nothing
        t = sec + nanosec * 1e-9
        if t > self.sim_time:
            self.sim_time = t


def _open_probe(context: Any, test: str, watch: _Watch, *, clock: bool = False) -> Any:
    """The test's :class:`~ehb_hil.campaign.probe.Probe`: /diagnostics (and /clock) into ``watch``.

    /clock comes once per sample in lockstep: it is subscribed only when a test has timed faults,
    raw, so that hearing it costs a few µs per message, with a depth of 1 (only the latest time
    matters: the probe never works through a backlog).
    """
    from diagnostic_msgs.msg import DiagnosticArray

    from ehb_hil.campaign.probe import Probe, ProbeTopic  # here, not at import: planning needs no rclpy

    topics = {TOPIC_DIAGNOSTICS: ProbeTopic(DiagnosticArray, raw=False, callback=watch.on_diagnostics)}
    if clock:
        from rosgraph_msgs.msg import Clock

        topics[TOPIC_CLOCK] = ProbeTopic(Clock, depth=1, callback=watch.on_clock)
    return Probe(context, f"campaign_probe_{test}", topics, rosout=True)


def _settling_figures(data: Any, score: Mapping[str, Any], bands: Sequence[float]) -> dict[str, float | None]:
    import numpy as np

    from ehb_hil.bag.settings import scored_samples
    from ehb_hil.core.metrics import compute_metrics

    figures: dict[str, float | None] = {}
    u = np.where(np.isfinite(data.u_command), data.u_command, data.u_applied)
    w = scored_samples(data)
    for band in bands:
        metrics = compute_metrics(data.t[w], data.x1[w], data.x_d[w], data.r[w], u[w],
                                  profile_start=score["profile_start"], band=band)
        figures[settling_key(band)] = metrics["time_in_band_0p1"]
    return figures


def _thresholds(test: ScenarioTest, mode: str) -> Any:
    """The test's thresholds; in realtime without the dropped-sample limit (missed ticks are reported, not
    failed: on a shared machine they measure the machine, and the timing figures say how many)."""
    import dataclasses

    if mode == "realtime" and test.thresholds.max_dropped_samples is not None:
        return dataclasses.replace(test.thresholds, max_dropped_samples=None)
    return test.thresholds


def _score_test(test: ScenarioTest, bag: Path, bands: Sequence[float], mode: str) -> tuple[dict[str, Any], Any]:
    """Score a test's bag here (a fraction of a second); its figures are drawn by :class:`FigureWorker`.

    Returns the entry's score fields and the bag's :class:`~ehb_hil.bag.reader.RunData` (None if
    it cannot be read), which the figure worker then draws without reading the bag again.
    """
    from ehb_hil.bag import BagError
    from ehb_hil.bag.reader import read_run
    from ehb_hil.bag.score import score_run

    try:
        data = read_run(bag)
        score = score_run(data, thresholds=_thresholds(test, mode))
    except BagError as exc:
        return {"score": None, "score_error": str(exc)}, None
    return {"score": score, "figures": _settling_figures(data, score, bands)}, data


def draw_test_figures(bag: Any, test_dir: str, score: Mapping[str, Any]) -> dict[str, str]:
    """A test's figures and its report.md from its score (run in the figure worker process).

    ``bag`` is the bag directory or the :class:`~ehb_hil.bag.reader.RunData` already read from it.

    Returns
    -------
    dict
        Figure name -> PNG path.
    """
    from ehb_hil.bag.plots import run_figures
    from ehb_hil.bag.reader import read_run
    from ehb_hil.bag.report import write_report

    data = read_run(bag) if isinstance(bag, (str, Path)) else bag
    figures = {k: str(v) for k, v in run_figures(data, Path(test_dir) / "figures", score=score).items()}
    write_report(score, Path(test_dir) / "report.md", figures=figures)
    return figures


def draw_comparison(bags: Sequence[str], out_dir: str) -> dict[str, str]:
    """Overlay figures and table of several bags (figure worker process); the written files."""
    from ehb_hil.bag.compare import compare

    return compare(list(bags), out_dir)["files"]


class FigureWorker:
    """Draws figures in a process of its own while the next test runs.

    matplotlib costs seconds per test, on the CPU the lockstep loop leaves idle. A spawned process
    (not forked: this process runs rclpy's threads) imports matplotlib once for the whole campaign.
    """

    def __init__(self) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        self._pool.submit(_warm_up)

    def submit(self, function: Any, *args: Any) -> Any:
        return self._pool.submit(function, *args)

    def close(self, *, cancel: bool = False) -> None:
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)


def _warm_up() -> None:
    import ehb_hil.bag.compare  # noqa: F401 - the figure modules
    import matplotlib.figure  # noqa: F401


class _TestRun:
    """Run one test on the rig and score it, in steps: start, wait for the start gate, monitor, stop, score.

    :meth:`run` returns the summary entry of the test: ``name``, ``title``, ``status`` (``passed``,
    ``failed``), ``reason`` (why it failed, naming the process and its nodes), ``log_tail`` (the
    failing process's last lines), ``bag``, ``report``, ``score``, ``figures`` (extra figures, e.g.
    settling times), ``timing`` (wall, start-up, run time, real-time factor, plant steps per wall
    second, CPU per process, stop times), ``domain_id``, ``rig`` and ``rig_reason``. ``data`` then
    holds the bag as the score read it (RunData), for the figures.
    """

    def __init__(self, test: ScenarioTest, config: Mapping[str, Mapping[str, Any]], test_dir: Path, *, mode: str,
                 options: CampaignOptions, progress: Progress, abort: threading.Event | None,
                 settling_bands: Sequence[float]) -> None:
        self.test, self.config, self.mode, self.options, self.progress = test, config, mode, options, progress
        self.abort = abort or threading.Event()
        self.bands = settling_bands
        self.test_dir = test_dir
        test_dir.mkdir(parents=True, exist_ok=True)
        self.bag = test_dir / "bag"
        params = write_params_file(config, test_dir / "params.yaml")
        self.simulated = run_duration(config)
        self.layout: Layout = layout_for(test, config, params, self.bag, mode=mode, rig=options.rig,
                                         executable=node_executable())
        self.entry: dict[str, Any] = {
            "name": test.name, "title": test.title, "status": "failed", "reason": None, "log_tail": None,
            "bag": str(self.bag), "params": str(params), "report": None, "score": None, "figures": {}, "mode": mode,
            "rig": self.layout.rig, "rig_reason": self.layout.reason,
            "controller": ({"foreign": True, "command": test.controller_command} if test.controller_command else
                           {"foreign": False, "type": config["controller"]["controller_type"]}),
            "realtime_priority": REALTIME_PRIORITY if mode == "realtime" and realtime_priority_available() else None}
        self.watch = _Watch()
        self.wall0 = time.monotonic()
        self.timing: dict[str, Any] = {"simulated_s": self.simulated}
        self.failure: tuple[str, str] | None = None  # (reason, node whose log tail goes with it)
        self.pending_faults = sorted(test.faults, key=lambda f: f.at)
        self.fired: list[dict[str, Any]] = []
        self.specs = list(self.layout.specs)
        self.run_start: float | None = None
        self.codes: dict[str, int] = {}
        self.rig: Rig | None = None
        self.probe: Any = None
        self.data: Any = None  # the bag as read for the score (RunData), for the figures

    def run(self) -> dict[str, Any]:
        """The steps in order; the nodes are stopped whatever happens once they are started."""
        with contextlib.ExitStack() as stack:
            self._start(stack)
            try:
                self._start_nodes()
                if self._wait_for_start():
                    self._monitor()
                self._finish_run()
            finally:
                self._stop()
        self._judge_exits()
        self._repair_bag()
        self._score()
        self._verdict()
        return self.entry

    # ---------------------------------------------------------------------------------- start
    def _start(self, stack: contextlib.ExitStack) -> None:
        """A domain of the test's own, the probe on it, an empty rig (its nodes start next)."""
        domain = stack.enter_context(reserve_domain_id(timeout=60.0))
        self.entry["domain_id"] = domain
        context = stack.enter_context(probe_context(domain))
        self.probe = _open_probe(context, self.test.name, self.watch, clock=bool(self.test.faults))
        stack.callback(self.probe.close)
        self.rig = Rig([], run_dir=self.test_dir / "logs", domain_id=domain, stop_timeout=self.options.stop_timeout,
                       raise_on_hang=False, env=node_environment(self.mode))
        self.rig.start()

    def _start_nodes(self) -> None:
        if self.mode == "lockstep":
            for spec in self.specs:
                self.rig.start_node(spec)
        else:
            self.failure = _start_realtime(self.rig, self.specs, self.probe, self.watch, self.options, self.abort,
                                           reporting=self._reporting_nodes())

    def _ended(self) -> bool:
        """Whether the run is over: interrupted or a node exited (both a failure), or complete."""
        rig, watch = self.rig, self.watch
        if self.abort.is_set():
            self.failure = ("interrupted", "")
            return True
        dead = [name for name in self.layout.names if name in rig.processes and not rig[name].alive]
        if dead:
            name = dead[0]
            fault = next((f for f in self.fired if f["node"] == name), None)
            cause = f" (the scenario's fault: {fault['signal']} at t = {fault['at_sim_time']:.3f} s)" if fault else ""
            self.failure = (f"{self._process_label(name)} {_signal_name(rig[name].returncode)} during the test at "
                            f"t = {watch.sim_time:.3f} s{cause}", name)
            return True
        return watch.state in ("complete", "diverged") or (self.mode == "realtime" and watch.profile_done)

    def _process_label(self, process: str) -> str:
        """A process as the reasons name it: the node, a foreign controller with its command line, or the
        composed rig with the nodes it holds."""
        if process == CONTROLLER_NODE and self.layout.foreign_controller:
            return f"controller ({self.layout.controller_command})"
        held = [node for node, owner in self.layout.process_of.items() if owner == process]
        return process if held == [process] else f"{process} ({', '.join(held)})"

    def _reporting_nodes(self) -> tuple[str, ...]:
        """The nodes that report on /diagnostics: ours (a foreign controller need not)."""
        return tuple(n for n in RIG_NODES if not (n == CONTROLLER_NODE and self.layout.foreign_controller))

    # ---------------------------------------------------------------------------------- wait for the graph
    def _wait_for_start(self) -> bool:
        """Spin until the plant's first step (every node has discovered every other: its start gate).

        True once the run has started; False on a failure (the start-up timeout, a node that exited)
        or when the run ended before it was seen to start.
        """
        started_at = time.monotonic()
        while self.failure is None:
            # Every callback that is ready, for up to 0.1 s (/clock comes at the lockstep rate when
            # faults are timed).
            self.probe.spin(0.1)
            now = time.monotonic()
            if self._ended():
                return False
            if self.watch.state == "running" or self.watch.sim_time > 0.0:
                self.run_start = now
                self.timing["startup_s"] = now - self.wall0
                return True
            if now - started_at > self.options.startup_timeout:
                if self.layout.foreign_controller and not _controller_on_graph(self.probe):
                    self.failure = (f"{self._process_label(CONTROLLER_NODE)} did not appear on the graph within "
                                    f"{self.options.startup_timeout:g} s: no node {CONTROLLER_NODE!r} publishing "
                                    f"{TOPIC_COMMAND}", CONTROLLER_NODE)
                    return False
                silent = [n for n in self._reporting_nodes() if n not in self.watch.last_seen]
                self.failure = (f"the rig did not start within {self.options.startup_timeout:g} s (plant state "
                                f"{self.watch.state or 'unknown'}; no diagnostics from "
                                f"{', '.join(silent) or 'none missing'})",
                                self.layout.process_of[silent[0] if silent else "plant"])
                return False
            self.progress.update(self.test.name, "starting")
        return False

    # ---------------------------------------------------------------------------------- run, monitor
    def _monitor(self) -> None:
        """Follow the run to its end: progress line, stall detection, the scenario's timed faults."""
        watch = self.watch
        last_progress = (time.monotonic(), -1.0)
        while True:
            now = time.monotonic()
            if watch.sim_time > last_progress[1]:
                last_progress = (now, watch.sim_time)
            elif now - last_progress[0] > self.options.stall_timeout:
                if self.layout.foreign_controller and self.mode == "lockstep":
                    # The plant waits for a command: its counters say what the controller sent instead.
                    self.failure = (stall_reason(watch.last_values.get("plant", {}), seconds=self.options.stall_timeout,
                                                 sim_time=watch.sim_time), CONTROLLER_NODE)
                    return
                stale = sorted(self._reporting_nodes(), key=lambda n: watch.last_seen.get(n, 0.0))
                culprit = stale[0] if now - watch.last_seen.get(stale[0], 0.0) > 3.0 else "plant"
                self.failure = (f"no progress for {self.options.stall_timeout:g} s at t = {watch.sim_time:.3f} s: "
                                f"{culprit} hung (last diagnostics {now - watch.last_seen.get(culprit, now):.1f} s "
                                "ago)", self.layout.process_of[culprit])
                return
            self._fire_faults()
            rtf = watch.sim_time / (now - self.run_start) if now > self.run_start else 0.0
            self.progress.update(self.test.name, f"t = {watch.sim_time:5.2f} / {self.simulated:.2f} s  ×{rtf:.2f}")
            self.probe.spin(0.1)
            if self._ended():
                return

    def _fire_faults(self) -> None:
        """Send the scenario's kill faults whose simulated time has come."""
        while self.pending_faults and self.watch.sim_time >= self.pending_faults[0].at:
            fault = self.pending_faults.pop(0)
            if fault.node in self.rig.processes and self.rig[fault.node].alive:
                self.rig[fault.node].send_signal(getattr(signal_module, fault.signal))
                self.fired.append({"node": fault.node, "signal": fault.signal, "at": fault.at,
                                   "at_sim_time": self.watch.sim_time})

    def _finish_run(self) -> None:
        """After the run: let what is in flight be recorded, and take the run's timing."""
        end = time.monotonic()
        timing, watch = self.timing, self.watch
        if self.failure is None and self.mode == "lockstep" and self.layout.rig != COMPOSED:
            # (Realtime nodes keep ticking on their timers, so they never go idle.) The last samples may
            # still be in flight (async writers, a recorder behind on a loaded machine): stopping a
            # writer now would lose them, so wait until every process is idle. A composed rig has
            # nothing in flight: a sample reaches the recorder within its publish, and the plant
            # reports 'complete' only once the recorder has the whole run on disk.
            timing["drain_s"] = _wait_until_idle(self.rig, timeout=self.options.stop_timeout * 2)
        if self.failure is None:
            # The recorder asks the nodes for their parameters (run.yaml): give it the time to hear
            # the answers while the nodes still live.
            timing["parameters_s"] = _wait_for_parameters(self.bag, timeout=self.options.stop_timeout)
        plant_wall = _float_value(watch.last_values.get("plant", {}), "wall_time")
        if watch.state in ("complete", "diverged") and plant_wall:
            # The plant's own wall time from its first sample: the diagnostics arrive up to a
            # period late, so the probe's receive times would misplace the start.
            timing["run_wall_s"] = plant_wall
            timing["startup_s"] = max(0.0, end - self.wall0 - plant_wall)
        elif self.run_start is not None:
            timing["run_wall_s"] = end - self.run_start
        timing["cpu_s"] = {name: p.cpu_seconds() for name, p in self.rig.processes.items()}

    # ---------------------------------------------------------------------------------- stop
    def _stop(self) -> None:
        """Stop the nodes in order; the recorder last, so that it has everything they published."""
        self.progress.update(self.test.name, None)
        rig, stop_timeout = self.rig, self.options.stop_timeout
        stop_start = time.monotonic()
        # SIGINT to reference, controller and plant in that order, then wait for them together (each
        # takes 0.2-0.4 s to shut rclpy down; one after the other cost a second per test); the
        # recorder only once they are gone. A composed rig closes its nodes in that order itself.
        layout = self.layout
        rig_nodes = [n for n in layout.names if not layout.holds_recorder(n) and n in rig.processes]
        for name in rig_nodes:
            rig[name].send_signal(signal_module.SIGINT)
        for name in rig_nodes:
            rig[name].wait(stop_timeout)
        for name in layout.names:
            if name in rig.processes:  # no-op for an exited node; a hung one is signalled again, then killed
                timeout = stop_timeout * (2 if layout.holds_recorder(name) else 1)
                self.codes[name] = rig[name].stop(signal_module.SIGINT, timeout)
        rig.stop()
        self.timing["stop_s"] = time.monotonic() - stop_start

    def _judge_exits(self) -> None:
        """Exit codes, hung nodes and fired faults into the entry; a failure if the run did not end well."""
        entry, rig, codes = self.entry, self.rig, self.codes
        entry["exit_codes"] = codes
        entry["hung"] = [n for n in self.layout.names if n in rig.processes and rig[n].hung]
        entry["faults_fired"] = self.fired
        judged = dict(codes)
        if self.layout.foreign_controller and self.failure is None and CONTROLLER_NODE in judged:
            # How a foreign node ends once the run is over says nothing of the control: noted, not failed
            # (rclpy's executor, stopped by SIGINT mid-take, can raise; a user's node may not handle it).
            code, hung = judged.pop(CONTROLLER_NODE), CONTROLLER_NODE in entry["hung"]
            if hung or code not in (0, None):
                entry["stop_note"] = (f"{self._process_label(CONTROLLER_NODE)} "
                                      + ("did not exit within its stop timeout and was killed" if hung else
                                         f"ended with {_signal_name(code)} after the stop signal"))
        hung = [n for n in entry["hung"] if n in judged]
        if self.failure is None and self.watch.state == "diverged":
            self.failure = ("the plant diverged (state not finite): stepping stopped", "plant")
        if self.failure is None and hung:
            self.failure = (f"{hung[0]} did not exit within its stop timeout and was killed", hung[0])
        if self.failure is None and any(code not in (0, None) for code in judged.values()):
            name = next(n for n, c in judged.items() if c not in (0, None))
            self.failure = (f"{self._process_label(name)} ended with {_signal_name(codes[name])}", name)

    def _repair_bag(self) -> None:
        """A bag left without its metadata (recorder killed): repair it so that what was recorded is kept."""
        if self.bag.is_dir() and not (self.bag / "metadata.yaml").is_file():
            from ehb_hil.bag import BagError
            from ehb_hil.bag.repair import repair

            try:
                self.entry["repaired"] = repair(self.bag).summary()
            except BagError as exc:
                self.entry["repaired"] = f"repair failed: {exc}"

    # ---------------------------------------------------------------------------------- score
    def _score(self) -> None:
        """Score the bag; the test's timing figures into the entry."""
        entry, timing, watch = self.entry, self.timing, self.watch
        score_start = time.monotonic()
        if self.bag.is_dir():
            fields, self.data = _score_test(self.test, self.bag, self.bands, self.mode)
            entry.update(fields)
        else:
            entry["score_error"] = "no bag was written"
        timing["score_s"] = time.monotonic() - score_start
        timing["wall_s"] = time.monotonic() - self.wall0
        if timing.get("run_wall_s"):
            timing["real_time_factor"] = self.simulated / timing["run_wall_s"] if self.failure is None else None
        if watch.steps_per_s:
            rates = sorted(watch.steps_per_s)
            timing["plant_steps_per_s"] = {"min": rates[0], "median": rates[len(rates) // 2], "max": rates[-1],
                                           "mean": watch.mean_steps_per_s}
        entry["timing"] = timing

    def _verdict(self) -> None:
        """The test's status and, when it failed, the reason (and the failing node's log tail)."""
        entry, score, config, simulated = self.entry, self.entry.get("score"), self.config, self.simulated
        lockstep = self.mode == "lockstep"
        if self.failure is not None:
            entry["reason"] = self.failure[0]
            if self.failure[1] in self.rig.processes:
                entry["log_tail"] = self.rig[self.failure[1]].tail(_LOG_TAIL)
        elif (self.layout.foreign_controller
              and (broken := contract_violations(self.watch.last_values.get("plant", {})))):
            entry["reason"] = broken
        elif score is None:
            entry["reason"] = f"the bag cannot be scored: {entry.get('score_error')}"
        elif lockstep and score["timing"]["samples"] < round(simulated * float(config["plant"]["sample_rate"])) - 1:
            entry["reason"] = (f"the bag holds {score['timing']['samples']} truth samples, fewer than the "
                               f"{simulated:g} s run's")
        elif lockstep and _unexpected_missing(score, config):
            missing = _unexpected_missing(score, config)
            entry["reason"] = ("the bag misses samples of " + ", ".join(f"{t} ({n})" for t, n in missing.items())
                               + ": lockstep must record every sample")
        elif not score["passed"]:
            from ehb_hil.bag.score import failed_checks_text

            entry["reason"] = failed_checks_text(score["checks"])
        else:
            entry["status"] = "passed"


def parameters_captured(bag: Path) -> bool:
    """Whether the recorder's run.yaml in ``bag`` already holds the parameters of plant, controller, reference."""
    try:
        run = yaml.safe_load((bag / "run.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(run, dict) and set(RIG_NODES) <= set(run.get("parameters") or {})


def _wait_for_parameters(bag: Path, *, timeout: float) -> float:
    """Wait until :func:`parameters_captured` (at most ``timeout`` s); the wait (s)."""
    start = time.monotonic()
    while time.monotonic() - start < timeout and not parameters_captured(bag):
        time.sleep(0.05)
    return time.monotonic() - start


def _wait_until_idle(rig: Rig, *, timeout: float, window: float = 0.25) -> float:
    """Wait until no node process uses more than one clock tick of CPU in ``window`` s; the wait (s).

    After the plant's last sample the rig has nothing left to do but deliver and record what is in
    flight; a flat CPU time of every process says that is done (no fixed sleep, no node cooperation).
    """
    tick = 1.0 / os.sysconf("SC_CLK_TCK")
    start = time.monotonic()
    before = {name: process_cpu_seconds(p.pid) for name, p in rig.processes.items() if p.alive}
    while time.monotonic() - start < timeout:
        time.sleep(window)
        after = {name: process_cpu_seconds(rig[name].pid) for name in before}
        busy = [n for n in before if after[n] is not None and before[n] is not None
                and after[n] - before[n] > tick * 1.5]
        if not busy:
            break
        before = after
    return time.monotonic() - start


#: Plant faults that withhold a sensor's messages on purpose, and the topic they withhold.
_DROPOUT_TOPICS = {"hall_dropout": TOPIC_HALL, "push_rod_dropout": TOPIC_PUSH_ROD}


def _unexpected_missing(score: Mapping[str, Any], config: Mapping[str, Mapping[str, Any]]) -> dict[str, int]:
    """Topics with samples missing from a lockstep bag, except those a scheduled dropout fault withholds."""
    plant = config["plant"]
    excused = {topic for kind, topic in _DROPOUT_TOPICS.items()
               if float(plant.get(f"fault.{kind}_start", -1.0)) >= 0.0}
    return {t: n for t, n in score["timing"]["missing_by_topic"].items() if n and t not in excused}


def _controller_on_graph(probe: Any) -> bool:
    """Whether a node named ``controller`` publishes the command (a foreign controller is up)."""
    try:
        return any(info.node_name == CONTROLLER_NODE for info in probe.node.get_publishers_info_by_topic(TOPIC_COMMAND))
    except Exception:  # a graph query on a context being shut down: not up
        return False


def _start_realtime(rig: Rig, specs: Sequence[NodeSpec], probe: Any, watch: _Watch,
                    options: CampaignOptions, abort: threading.Event, *,
                    reporting: Sequence[str] = ("plant", "controller")) -> tuple[str, str] | None:
    """Realtime: the recorder, then plant and controller, and the reference last, once they are up.

    On the wall clock every node runs from its own start; the reference's first tick is the profile's
    run time 0, so it starts when the loop is ready to follow it (the plant waits at rest meanwhile,
    the controller commanding 0 N·m without a reference). A node is up once it reports on
    /diagnostics; a controller not in ``reporting`` (a foreign one) once it publishes the command.
    """
    by_name = {spec.name: spec for spec in specs}
    deadline = time.monotonic() + options.startup_timeout
    rig.start_node(by_name["recorder"])
    while "recording" not in rig["recorder"].tail(40):
        if not rig["recorder"].alive:
            return (f"recorder {_signal_name(rig['recorder'].returncode)} at start-up", "recorder")
        if time.monotonic() > deadline or abort.is_set():
            return ("the recorder did not start", "recorder")
        time.sleep(0.05)
    for name in ("plant", "controller"):
        rig.start_node(by_name[name])

    def missing() -> list[str]:
        up = set(watch.last_seen)
        if "controller" not in reporting and _controller_on_graph(probe):
            up.add("controller")
        return sorted({"plant", "controller"} - up)

    while missing():
        probe.spin(0.1)
        for name in ("plant", "controller"):
            if not rig[name].alive:
                return (f"{name} {_signal_name(rig[name].returncode)} at start-up", name)
        if time.monotonic() > deadline or abort.is_set():
            return (f"{', '.join(missing())} did not start within {options.startup_timeout:g} s", missing()[0])
    rig.start_node(by_name["reference"])
    return None


# ------------------------------------------------------------------------------------------ campaign
def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity, which a container or ``taskset`` narrows)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def parse_jobs(value: str | int) -> int:
    """``--jobs``: an integer >= 1, or ``auto`` (0 here: one test per usable core, :func:`campaign_jobs`)."""
    if value == "auto":
        return 0
    try:
        jobs = int(value)
    except (TypeError, ValueError):
        jobs = 0
    if jobs < 1 or str(value).strip() != str(jobs):
        raise CampaignError(f"--jobs: expected an integer >= 1 or auto, got {value}")
    return jobs


def campaign_jobs(options: CampaignOptions, mode: str, tests: int) -> int:
    """Tests run at once: 1 in realtime (each node needs its core), else ``options.jobs`` (0: one per usable
    core), never more than there are tests."""
    if mode == "realtime":
        return 1
    wanted = options.jobs if options.jobs > 0 else usable_cores()
    return max(1, min(wanted, tests))


def run_campaign(scenario: Scenario, tests: Sequence[ScenarioTest], configs: Mapping[str, Mapping[str, Any]],
                 out: Path, *, mode: str, options: CampaignOptions | None = None,
                 progress: Progress | None = None, config_files: Sequence[str] = ()) -> dict[str, Any]:
    """Run the tests (validated beforehand), write ``summary.json`` and ``report.md`` into ``out``.

    Returns
    -------
    dict
        The summary (what ``summary.json`` holds).
    """
    from ehb_hil.campaign.summary import json_safe, write_report, write_summary

    options = options or CampaignOptions()
    progress = progress or Progress(live=options.live)
    bands = sorted({c.band for c in scenario.claims if c.metric == SETTLING_TIME and c.band is not None})
    jobs = campaign_jobs(options, mode, len(tests))
    abort = threading.Event()
    results: dict[str, dict[str, Any]] = {}
    lock = threading.Lock()
    wall0 = time.monotonic()
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    summary: dict[str, Any] = {}
    figures: dict[str, Any] = {}  # test name -> future of its figures
    worker = FigureWorker()

    def snapshot(status: str) -> dict[str, Any]:
        ordered = [results[t.name] for t in tests if t.name in results]
        summary.clear()
        summary.update({
            "scenario": scenario.name, "description": scenario.description, "scenario_file": str(scenario.path),
            "mode": mode, "jobs": jobs, "rig_requested": options.rig,
            "controller_command": _controller_commands(tests),
            "rig": {r["name"]: r.get("rig") for r in ordered}, "config_files": list(config_files), "status": status,
            "started": started, "wall_s": time.monotonic() - wall0,
            "simulated_s": sum(r["timing"]["simulated_s"] for r in ordered),
            "tests_selected": [t.name for t in tests],
            "passed": bool(ordered) and len(ordered) == len(tests) and all(r["status"] == "passed" for r in ordered),
            "tests": ordered,
            "claims": evaluate_claims([c for c in scenario.claims], results),
        })
        summary["real_time_factor"] = summary["simulated_s"] / summary["wall_s"] if summary["wall_s"] > 0 else None
        write_summary(json_safe(summary), out / "summary.json")
        return summary

    def one(index: int, test: ScenarioTest) -> None:
        progress.line(f"[{index}/{len(tests)}] {test.name}: start — {test.title}")
        run = _TestRun(test, configs[test.name], out / test.name, mode=mode, options=options,
                       progress=progress, abort=abort, settling_bands=bands)
        entry = run.run()
        with lock:
            results[test.name] = entry
            if entry.get("score") is not None:
                # The bag as the score read it: the worker draws without reading it a second time.
                figures[test.name] = worker.submit(draw_test_figures, run.data, str(out / test.name),
                                                   entry["score"])
            snapshot("running")
        progress.line(_end_line(index, len(tests), entry))
        if entry["status"] != "passed" and entry.get("log_tail"):
            progress.line("\n".join("      | " + line for line in entry["log_tail"].splitlines()))

    try:
        _run_all(tests, one, jobs, abort)
    except KeyboardInterrupt:
        abort.set()
        worker.close(cancel=True)
        snapshot("interrupted")
        raise
    comparisons = _submit_comparisons(scenario, results, worker, out)
    _collect_test_figures(figures, results, out)
    drawn = _collect_comparisons(comparisons)
    worker.close()
    snapshot("complete")
    summary["comparisons"] = drawn
    write_summary(json_safe(summary), out / "summary.json")
    write_report(json_safe(summary), out / "report.md")
    return summary


def _controller_commands(tests: Sequence[ScenarioTest]) -> list[str]:
    """The foreign controllers' command lines among ``tests`` (summary, first lines), sorted."""
    return sorted({t.controller_command for t in tests if t.controller_command})


def _run_all(tests: Sequence[ScenarioTest], one: Any, jobs: int, abort: threading.Event) -> None:
    """``one(index, test)`` for each test: in turn, or ``jobs`` at once (``abort`` set if one raises)."""
    if jobs == 1:
        for index, test in enumerate(tests, start=1):
            one(index, test)
        return
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(one, index, test) for index, test in enumerate(tests, start=1)]
        try:
            for future in futures:
                while not future.done():
                    time.sleep(0.1)  # interruptible: a Ctrl-C reaches this thread
                future.result()
        except BaseException:
            abort.set()
            raise


def _submit_comparisons(scenario: Scenario, results: Mapping[str, dict[str, Any]], worker: FigureWorker,
                        out: Path) -> list[tuple[Any, Any]]:
    """The scenario's comparisons of tests that were run and scored, submitted to the figure worker."""
    comparisons = []
    for comparison in scenario.comparisons:
        members = [results.get(name) for name in comparison.tests]
        if any(m is None or m.get("score") is None for m in members):
            continue  # not run, or not scored
        comparisons.append((comparison, worker.submit(
            draw_comparison, [m["bag"] for m in members], str(out / "comparisons" / comparison.name))))
    return comparisons


def _collect_test_figures(figures: Mapping[str, Any], results: Mapping[str, dict[str, Any]], out: Path) -> None:
    """Each test's drawn figures (or why they could not be drawn) into its result."""
    for name, future in figures.items():
        try:
            results[name]["plots"] = future.result()
            results[name]["report"] = str(out / name / "report.md")
        except Exception as exc:  # a figure that cannot be drawn must not lose the campaign's results
            results[name]["plots"] = {}
            results[name]["figure_error"] = f"{type(exc).__name__}: {exc}"


def _collect_comparisons(comparisons: Sequence[tuple[Any, Any]]) -> list[dict[str, Any]]:
    """The summary's ``comparisons``: name, title, tests and the files drawn (or the error)."""
    drawn = []
    for comparison, future in comparisons:
        item = {"name": comparison.name, "title": comparison.title, "tests": list(comparison.tests)}
        try:
            item["files"] = future.result()
        except Exception as exc:
            item["error"] = f"{type(exc).__name__}: {exc}"
        drawn.append(item)
    return drawn


def _end_line(index: int, total: int, entry: Mapping[str, Any]) -> str:
    timing = entry.get("timing", {})
    score = entry.get("score")
    parts = [f"[{index}/{total}] {entry['name']}: {entry['status'].upper()}"]
    if score is not None:
        true, measured = score["metrics"]["true"], score["metrics"]["measured"]
        parts.append(f"max|x1−r| {_num(true['max_abs_e_ideal'])} rad, max|z1| measured "
                     f"{_num(measured['max_abs_z1'])} rad, peak u {_num(true['peak_abs_u'], 0)} N·m")
    rtf = timing.get("real_time_factor")
    parts.append(f"{timing.get('wall_s', 0):.1f} s wall" + (f", ×{rtf:.2f} real time" if rtf else "")
                 + f", {entry.get('rig', 'processes')} rig")
    line = ", ".join(parts)
    if entry.get("stop_note"):
        line += f"\n      note: {entry['stop_note']}"
    if entry.get("reason"):
        line += f"\n      reason: {entry['reason']}"
    return line


def _num(value: Any, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


# ------------------------------------------------------------------------------------------ command line
def _parser(prog: str) -> argparse.ArgumentParser:
    p = OneLineParser(prog=prog, description="Run a scenario's tests on the emulated rig (plant, controller, "
                      "reference, recorder as separate ROS 2 processes), score the bags and write summary.json "
                      "and report.md. Exit status 0 when every test passes, 1 when one fails, 2 for bad input.")
    p.add_argument("scenario", nargs="?", default="hil", help="scenario name (hil, paper_sim, beta_sweep) or a "
                   "scenario .yaml file (default: hil)")
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="ROS 2 params file applied to every test under the scenario's parameters (repeatable)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: bags/<scenario>-<UTC time>)")
    p.add_argument("--tests", action="append", metavar="NAMES", help="run only these tests (comma-separated, "
                   "repeatable)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="clock mode (default: the scenario's)")
    p.add_argument("--jobs", default="auto", metavar="N|auto",
                   help="lockstep tests run at once, each on its own ROS domain; auto: one per core this process "
                   "may use (default auto; realtime runs one at a time)")
    p.add_argument("--rig", choices=RIG_CHOICES, default="auto",
                   help="where the nodes run: composed (the four in one process, lockstep only), processes (one "
                   "process per node), auto (composed unless realtime or a fault signals a node; default)")
    p.add_argument("--controller-command", metavar="CMD",
                   help="test this controller instead of ehb_hil's: a command line starting a ROS 2 node that keeps "
                   "the contract of docs/controller.md; the campaign appends --ros-args with the test's params file, "
                   "use_sim_time, wait_for_recorder and the node name controller (default: the scenario's, else ours)")
    p.add_argument("--force", action="store_true", help="replace a non-empty --out directory")
    p.add_argument("--startup-timeout", type=float, default=CampaignOptions.startup_timeout, metavar="S",
                   help="wall time allowed for the rig to come up (s, default %(default)g)")
    p.add_argument("--stall-timeout", type=float, default=CampaignOptions.stall_timeout, metavar="S",
                   help="wall time without progress after which a test fails as hung (s, default %(default)g)")
    p.add_argument("--list", action="store_true", help="list the scenario's tests and exit")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    return p


def main(argv: Sequence[str] | None = None, *, prog: str = "ehb-hil campaign") -> int:
    """``ehb-hil campaign [SCENARIO] [--config FILE] [--out DIR] [--tests NAMES] [--mode MODE]``."""
    args = parse_or_exit(_parser(prog), argv)
    if isinstance(args, int):
        return args
    try:
        for name in ("startup_timeout", "stall_timeout"):
            value = getattr(args, name)
            if not (math.isfinite(value) and value > 0):
                raise CampaignError(f"--{name.replace('_', '-')}: expected a number of seconds > 0, got {value:g}")
        jobs = parse_jobs(args.jobs)
        scenario = load_scenario(args.scenario)
        tests = with_controller_command(resolve_tests(scenario, args.tests), args.controller_command)
        if args.list:
            for test in tests:
                print(f"{test.name:<24}{test.title}")
            return EXIT_OK
        mode = args.mode or scenario.mode
        if args.rig == COMPOSED and mode == "realtime":
            raise CampaignError("--rig composed: lockstep only (realtime keeps one process per node); "
                                "use --rig processes or auto")
        configs = configure_tests(scenario, tests, args.config, mode)
        out = prepare_out_dir(Path(args.out) if args.out else default_out_dir(scenario.name), force=args.force)
    except CampaignError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    options = CampaignOptions(startup_timeout=args.startup_timeout, stall_timeout=args.stall_timeout,
                              jobs=jobs, live=False if args.quiet else None, rig=args.rig)
    progress = Progress(live=options.live)
    progress.line(f"campaign {scenario.name}: {len(tests)} test(s), {mode}, rig {args.rig}, "
                  f"{campaign_jobs(options, mode, len(tests))} at once, output {out}")
    for command in _controller_commands(tests):
        progress.line(f"  controller under test: {command} (not ehb_hil's)")
    try:
        summary = run_campaign(scenario, tests, configs, out, mode=mode, options=options, progress=progress,
                               config_files=args.config)
    except KeyboardInterrupt:
        progress.line(f"campaign {scenario.name}: interrupted; what finished is in {out / 'summary.json'}")
        return EXIT_INTERRUPTED
    passed = sum(1 for t in summary["tests"] if t["status"] == "passed")
    rtf = summary.get("real_time_factor")
    progress.line(f"campaign {scenario.name}: {passed}/{len(tests)} passed in {summary['wall_s']:.1f} s wall "
                  f"({summary['simulated_s']:.1f} s simulated, ×{rtf:.2f} real time incl. start-up); "
                  f"{out / 'report.md'}")
    for claim in summary["claims"]:
        verdict = {True: "holds", False: "does NOT hold", None: "not checked"}[claim["holds"]]
        progress.line(f"  claim: {claim['text']}: {verdict} ({claim['measured_text']})")
    return EXIT_OK if summary["passed"] else EXIT_FAILED


def campaign_main() -> int:
    """``ros2 run ehb_hil campaign``."""
    return main(prog="campaign")


if __name__ == "__main__":
    raise SystemExit(main())

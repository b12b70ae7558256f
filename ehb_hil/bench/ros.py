"""Speed figures of the ROS rig, printed, never asserted (``ehb-hil bench --lockstep --realtime``).

* :func:`pingpong_benchmark`: the round trip of one stamped message between two processes, the
  transport's own limit.
* :func:`lockstep_benchmark`: plant, controller and reference in lockstep, in three processes and
  composed in one (``ehb-hil rig``), in alternating rounds; steps per wall second and CPU per step,
  against the bound 1 / median round trip measured in the same call.
* :func:`recorder_benchmark`: one whole lockstep test with the recorder on each rig: CPU per step of
  every process.
* :func:`realtime_benchmark`: the three nodes at 1 kHz on the wall clock; late controller cycles,
  sensor-to-actuation latency, CPU per node.

Each starts its own processes on a domain of its own (:mod:`ehb_hil.campaign.processes`) and observes
them from a probe node in this process (:class:`ehb_hil.campaign.probe.Probe`).
"""

from __future__ import annotations

import math
import re
import statistics
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any, Callable

from ehb_hil.campaign.layout import STOP_ORDER, composed_spec
from ehb_hil.campaign.processes import (
    NodeSpec, Rig, module_command, node_command, probe_context, process_cpu_seconds, reserve_domain_id,
)
from ehb_hil.params import SCHEMA

__all__ = ["pingpong_benchmark", "lockstep_benchmark", "realtime_benchmark",
           "LOCKSTEP_TARGET_BOUND_FRACTION", "LOCKSTEP_TARGET_COMPOSED_RATIO", "RIGS", "REALTIME_TARGET_LATE_FRACTION",
           "REALTIME_TARGET_MEDIAN_LATENCY_S"]

# The targets the figures are printed against (docs/benchmarks.md#measured-while-the-rig-was-designed measured what the transport allows).
LOCKSTEP_TARGET_BOUND_FRACTION = 0.60
#: The composed rig against the three processes, steps/s measured in the same run.
LOCKSTEP_TARGET_COMPOSED_RATIO = 2.5
REALTIME_TARGET_LATE_FRACTION = 0.01
REALTIME_TARGET_MEDIAN_LATENCY_S = 1.5e-3

_GRAPH_TIMEOUT = 20.0  # process start-up (imports, bootstrap re-exec) and discovery on 2 busy cores


def _percentile(values: list[float], q: float) -> float:
    """The q-quantile (0..1) by linear interpolation; NaN for no values."""
    if not values:
        return math.nan
    ordered = sorted(values)
    pos = q * (len(ordered) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def _run_dir(run_dir: Path | str | None, stack: ExitStack, prefix: str) -> Path:
    if run_dir is not None:
        path = Path(run_dir)
        path.mkdir(parents=True, exist_ok=True)
        return path
    return Path(stack.enter_context(tempfile.TemporaryDirectory(prefix=prefix)))


# --------------------------------------------------------------------------- ping-pong
def pingpong_benchmark(n: int = 2000, *, warmup: int = 100, run_dir: Path | str | None = None,
                       quiet: bool = False) -> dict[str, float]:
    """Round trip of a stamped JointState between this process and an echo peer process.

    Both sides run an EventsExecutor (the rig nodes' executor) and the rig's QoS.

    Parameters
    ----------
    n : int
        Round trips timed (after ``warmup`` untimed ones).
    warmup : int
        Round trips not timed.
    run_dir : path, optional
        Where the peer's output goes (a temporary directory if omitted).
    quiet : bool
        Do not print the table.

    Returns
    -------
    dict
        ``n`` (round trips timed), ``median_s``, ``p99_s``, ``max_s`` (round trip, s), ``bound_steps_per_s``
        (= 1 / median), ``resent`` (pings sent again after a loss at start-up).
    """
    from rclpy.experimental import EventsExecutor

    from ehb_hil.nodes.pingpong import PingPongDriver

    with ExitStack() as stack:
        directory = _run_dir(run_dir, stack, "ehb_hil_pingpong_")
        rig = stack.enter_context(Rig([NodeSpec("pingpong", command=module_command("ehb_hil.nodes.pingpong"))],
                                      run_dir=directory))
        context = stack.enter_context(probe_context(rig.domain_id))
        driver = PingPongDriver(n, warmup=warmup, context=context)
        stack.callback(driver.destroy_node)
        executor = EventsExecutor(context=context)
        stack.callback(executor.shutdown)
        executor.add_node(driver)
        if not driver.run(executor, timeout=_GRAPH_TIMEOUT + n * 0.01):
            raise RuntimeError(f"ping-pong: {len(driver.round_trips_ns)} of {n} round trips completed\n"
                               + rig.describe())
        trips = [ns * 1e-9 for ns in driver.round_trips_ns]
    median = statistics.median(trips)
    result = {"n": float(len(trips)), "median_s": median, "p99_s": _percentile(trips, 0.99),
              "max_s": max(trips), "bound_steps_per_s": 1.0 / median, "resent": float(driver.resent)}
    if not quiet:
        print(f"ping-pong, 2 processes, EventsExecutor, JointState, {len(trips)} round trips")
        print(f"  {'median':>10}{'p99':>10}{'max':>10}   (ms)   bound 1/median = "
              f"{result['bound_steps_per_s']:,.0f} steps/s")
        print(f"  {median * 1e3:>10.3f}{result['p99_s'] * 1e3:>10.3f}{result['max_s'] * 1e3:>10.3f}")
    return result


# --------------------------------------------------------------------------- helpers of the rig runs
def _reports(messages: list[tuple[float, Any]], name: str) -> list[tuple[float, int, dict[str, str], int]]:
    """(receipt time, header stamp ns, values, level) of every status ``name`` in /diagnostics messages."""
    from ehb_hil.nodes.common import stamp_to_ns

    out = []
    for received, array in messages:
        for status in array.status:
            if status.name == name:
                level = status.level[0] if isinstance(status.level, bytes) else int(status.level)
                out.append((received, stamp_to_ns(array.header.stamp), {kv.key: kv.value for kv in status.values},
                            level))
    return out


def _float(values: dict[str, str], key: str) -> float:
    try:
        return float(values[key])
    except (KeyError, ValueError):
        return math.nan


def _probe(context: Any, topics: dict[str, Any]) -> Any:
    """The benchmark's probe: ``topics`` kept with their receipt times, on an EventsExecutor.

    /diagnostics last: Fast DDS announces a participant's endpoints in creation order, so a node whose
    report has arrived knows the earlier subscriptions too.
    """
    from ehb_hil.campaign.probe import Probe

    return Probe(context, "bench_probe", topics, executor="events")


def _wait(probe: Any, condition: Callable[[], bool], timeout: float, what: str, rig: Rig) -> None:
    """Spin the probe until ``condition()``; RuntimeError (with the nodes' logs) on a timeout or a node exit."""
    def check() -> None:
        dead = [p.name for p in rig.processes.values() if not p.alive]
        if dead:
            raise RuntimeError(f"{dead[0]} exited while waiting for {what}\n{rig.describe()}")

    # Conditions scan what was received: checked every 20 ms, not after each message.
    if not probe.spin_until(condition, timeout, every=0.02, check=check):
        raise RuntimeError(f"timed out after {timeout:g} s waiting for {what}\n{rig.describe()}")


# --------------------------------------------------------------------------- lockstep
#: The rigs ``--rig`` measures: each node in a process of its own, or the nodes composed in one process.
RIGS = ("processes", "composed")
_RIG_NODE_ORDER = tuple(name for name in STOP_ORDER if name != "recorder")


def _rig_specs(rig: str, parameters: dict[str, dict[str, Any]], directory: Path) -> list[NodeSpec]:
    """The processes of ``rig`` with each node's ``parameters`` (a composed rig reads them from a params file)."""
    if rig == "processes":
        return [NodeSpec(name, parameters=parameters.get(name, {})) for name in parameters]
    return [composed_spec(parameters, directory / "rig.yaml", command=node_command("rig"))]


def _rig_label(rig: str, processes: int) -> str:
    return f"{processes} processes" if rig == "processes" else "composed (1 process)"


def _cpu_text(run: dict[str, Any]) -> str:
    """A run's CPU per step of each process, and the total (µs)."""
    cpu = ", ".join(f"{name} {us:.0f}" for name, us in run["us_per_step"].items())
    return f"{cpu} (total {run['us_per_step_total']:.0f})"


def _cpu_per_step(rig: Rig, cpu0: dict[str, float | None], steps: float) -> dict[str, float]:
    """µs of CPU (all threads) per step of each process since ``cpu0``."""
    out = {}
    for name, process in rig.processes.items():
        c0, c1 = cpu0.get(name), process.cpu_seconds()
        out[name] = (c1 - c0) / steps * 1e6 if c0 is not None and c1 is not None and steps > 0 else math.nan
    return out


def _lockstep_run(rig_kind: str, seconds: float, directory: Path) -> dict[str, Any]:
    """One lockstep rig of ``rig_kind`` measured over ``seconds`` of its plant's reports.

    The probe hears /diagnostics only: a probe on /ehb/truth would take every sample out of a composed
    rig's process, a cost the campaign's rig does not pay.
    """
    from diagnostic_msgs.msg import DiagnosticArray

    from ehb_hil.campaign.probe import ProbeTopic
    from ehb_hil.nodes.common import TOPIC_DIAGNOSTICS

    sample_rate = SCHEMA["plant"]["sample_rate"].default  # the nodes run their defaults
    nodes = {name: {} for name in _RIG_NODE_ORDER}
    with ExitStack() as stack:
        directory.mkdir(parents=True, exist_ok=True)
        rig = stack.enter_context(Rig(_rig_specs(rig_kind, nodes, directory), run_dir=directory))
        context = stack.enter_context(probe_context(rig.domain_id))
        probe = _probe(context, {TOPIC_DIAGNOSTICS: ProbeTopic(DiagnosticArray, raw=False)})
        stack.callback(probe.close)
        diagnostics = probe.messages[TOPIC_DIAGNOSTICS]

        def running() -> list[tuple[float, float]]:
            """(receipt time, steps) of the plant's reports while it runs."""
            return [(received, _float(v, "sim_time") * sample_rate)
                    for received, _, v, _ in _reports(diagnostics, "ehb_hil/plant") if v.get("state") == "running"]

        # The first report while running is a second into the run: start-up and discovery are behind.
        _wait(probe, lambda: bool(running()), _GRAPH_TIMEOUT + 2.0, "the plant running", rig)
        first = running()[-1]
        cpu0 = {name: p.cpu_seconds() for name, p in rig.processes.items()}
        _wait(probe, lambda: running()[-1][0] - first[0] >= seconds - 0.2, seconds + 5.0,
              "a plant report after the window", rig)
        last = running()[-1]
        steps = last[1] - first[1]
        cpu = _cpu_per_step(rig, cpu0, steps)
    wall = last[0] - first[0]
    in_window = [_float(v, "steps_per_second") for received, _, v, _ in _reports(diagnostics, "ehb_hil/plant")
                 if first[0] < received <= last[0]]  # each covers the second before it
    in_window = [v for v in in_window if math.isfinite(v)]
    return {"steps_per_s": steps / wall if wall > 0 else math.nan,
            "plant_steps_per_s": statistics.median(in_window) if in_window else math.nan,
            "steps": steps, "wall_s": wall, "us_per_step": cpu, "us_per_step_total": sum(cpu.values())}


def lockstep_benchmark(seconds: float = 2.0, *, pingpong_n: int = 2000, rigs: tuple[str, ...] = RIGS,
                       rounds: int = 3, run_dir: Path | str | None = None, quiet: bool = False) -> dict[str, Any]:
    """Steps per wall second of plant, controller and reference in lockstep, against the transport bound.

    The ping-pong round trip is measured first, in the same call, so that the ratios compare figures
    taken under the same load. Then each rig of ``rigs`` runs the default configuration (FTAC, 2 rad
    half-sine) in lockstep with no run_duration: ``processes`` (three processes) and ``composed``
    (the three nodes in one process, ``ehb-hil rig``). From the plant's first report while running
    (start-up and discovery excluded) to its first report ``seconds`` later, the steps are the
    reports' sim-time progress and the wall time their receipt times' difference; each process's CPU
    per step is read from /proc over the same window. The rigs take turns for ``rounds`` rounds and
    each figure is the median over the rounds, the ratio the median of each round's ratio: on a shared
    machine the speed of the cores drifts (by 2× within minutes on the 2-core machine these figures
    were taken on), and a ratio of two runs seconds apart is the figure that drift cancels from.

    Parameters
    ----------
    seconds : float
        Wall time measured per rig and round (s).
    pingpong_n : int
        Round trips of the ping-pong bound.
    rigs : tuple of str
        Which rigs, from :data:`RIGS`.
    rounds : int
        Turns of each rig.
    run_dir : path, optional
        The nodes' output (a temporary directory if omitted).
    quiet : bool
        Do not print the table.

    Returns
    -------
    dict
        ``pingpong_median_s``, ``pingpong_p99_s``, ``bound_steps_per_s``, and per rig (``processes``,
        ``composed``) a dict of ``steps_per_s`` (steps / wall), ``plant_steps_per_s`` (median of
        the plant's reports in the window, NaN if none), ``steps``, ``wall_s``, ``us_per_step`` (process
        -> µs of CPU per step), ``us_per_step_total``, ``fraction_of_bound``; with both rigs
        ``composed_ratio`` (composed / processes steps/s); the targets and ``meets_targets`` (1.0 or
        0.0). The top-level ``steps_per_s`` and ``fraction_of_bound`` are the three processes'.
    """
    unknown = [r for r in rigs if r not in RIGS]
    if unknown or not rigs:
        raise ValueError(f"rigs: expected some of {', '.join(RIGS)}, got {list(rigs)}")
    if rounds < 1:
        raise ValueError(f"rounds: expected an integer >= 1, got {rounds}")
    with ExitStack() as stack:
        directory = _run_dir(run_dir, stack, "ehb_hil_bench_lockstep_")
        ping = pingpong_benchmark(pingpong_n, run_dir=directory / "pingpong", quiet=True)
        turns = [{rig: _lockstep_run(rig, seconds, directory / f"{rig}-{i}") for rig in rigs} for i in range(rounds)]
    runs = {rig: _median_run([turn[rig] for turn in turns]) for rig in rigs}
    bound = ping["bound_steps_per_s"]
    result: dict[str, Any] = {"pingpong_median_s": ping["median_s"], "pingpong_p99_s": ping["p99_s"],
                              "bound_steps_per_s": bound, "target_fraction": LOCKSTEP_TARGET_BOUND_FRACTION,
                              "target_composed_ratio": LOCKSTEP_TARGET_COMPOSED_RATIO}
    for rig, run in runs.items():
        run["fraction_of_bound"] = run["steps_per_s"] / bound
        result[rig] = run
    meets = True
    if "processes" in runs:
        result["steps_per_s"] = runs["processes"]["steps_per_s"]
        result["fraction_of_bound"] = runs["processes"]["fraction_of_bound"]
        meets = result["fraction_of_bound"] >= LOCKSTEP_TARGET_BOUND_FRACTION
    if len(runs) == 2:
        result["composed_ratios"] = [t["composed"]["steps_per_s"] / t["processes"]["steps_per_s"] for t in turns]
        result["composed_ratio"] = statistics.median(result["composed_ratios"])
        meets = meets and result["composed_ratio"] >= LOCKSTEP_TARGET_COMPOSED_RATIO
    result["meets_targets"] = float(meets)
    if not quiet:
        _print_lockstep(result, runs, ping)
    return result


def _median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The median over rounds of each figure of :func:`_lockstep_run` (and of each process's CPU)."""
    out: dict[str, Any] = {key: statistics.median(r[key] for r in runs) for key in runs[0] if key != "us_per_step"}
    out["us_per_step"] = {name: statistics.median(r["us_per_step"][name] for r in runs)
                          for name in runs[0]["us_per_step"]}
    out["rounds"] = [r["steps_per_s"] for r in runs]
    return out


def _print_lockstep(result: dict[str, Any], runs: dict[str, dict[str, Any]], ping: dict[str, float]) -> None:
    print(f"lockstep, plant + controller (ftac) + reference; ping-pong round trip median "
          f"{ping['median_s'] * 1e3:.3f} ms (p99 {ping['p99_s'] * 1e3:.3f} ms), bound 1/median "
          f"{result['bound_steps_per_s']:,.0f} steps/s")
    print(f"  {'rig (median of the rounds)':<28}{'steps/s':>10}{'(plant)':>10}{'of bound':>10}   CPU per step, µs")
    for rig, run in runs.items():
        print(f"  {_rig_label(rig, 3):<28}{run['steps_per_s']:>10,.0f}{run['plant_steps_per_s']:>10,.0f}"
              f"{run['fraction_of_bound']:>10.0%}   {_cpu_text(run)}")
    if "processes" in runs:
        print(f"  3 processes: {result['fraction_of_bound']:.0%} of the bound (target "
              f"≥ {LOCKSTEP_TARGET_BOUND_FRACTION:.0%})")
    if "composed_ratio" in result:
        rounds = ", ".join(f"×{r:.2f}" for r in result["composed_ratios"])
        print(f"  composed / 3 processes: ×{result['composed_ratio']:.2f} (median of the rounds {rounds}; target "
              f"≥ ×{LOCKSTEP_TARGET_COMPOSED_RATIO:g})")
    print(f"  targets {'met' if result['meets_targets'] else 'NOT met'}")


# --------------------------------------------------------------------------- realtime
def realtime_benchmark(seconds: float = 5.0, *, rate: float = 1000.0, run_dir: Path | str | None = None,
                       quiet: bool = False) -> dict[str, Any]:
    """The three nodes on the wall clock at ``rate``: late controller cycles, latency, CPU per node.

    The nodes run in three processes at SCHED_FIFO priority where that is allowed, as a realtime
    campaign test runs them (:func:`~ehb_hil.campaign.layout.realtime_prefix`).

    After the controller reports 'controlling' (start-up excluded), ``seconds`` of wall time are
    measured between two of its reports: the cycles and the cycles later than 1.5 periods
    (``overruns``) from the difference of its counters, the median sensor-to-actuation latency (the
    age of the newest sensor sample at the tick plus the compute time up to the publish) as the
    median of its per-report medians, and each node's CPU from /proc/<pid>/stat (utime + stime).

    Parameters
    ----------
    seconds : float
        Wall time measured (s).
    rate : float
        plant.sample_rate = controller.control_rate = reference.publish_rate (Hz).
    run_dir : path, optional
        The nodes' output (a temporary directory if omitted).
    quiet : bool
        Do not print the table.

    Returns
    -------
    dict
        ``cycles``, ``expected_cycles``, ``late_fraction``, ``latency_median_s``, ``latency_p99_s`` (max of
        the per-report p99), ``period_error_p99_s``, ``cpu`` (node -> cores used), ``wall_s``,
        ``target_late_fraction``, ``target_latency_s``, ``meets_targets`` (1.0 or 0.0), ``priority`` (the
        SCHED_FIFO priority, None at normal priority).
    """
    from diagnostic_msgs.msg import DiagnosticArray

    from ehb_hil.campaign.probe import ProbeTopic
    from ehb_hil.nodes.common import TOPIC_DIAGNOSTICS

    from ehb_hil.campaign.layout import REALTIME_PRIORITY, node_environment, realtime_prefix

    params = {"clock_mode": "realtime"}
    # At SCHED_FIFO priority where allowed, as the campaign starts realtime nodes: the figure is the rig's.
    prefix = realtime_prefix()
    specs = [NodeSpec(name, command=prefix + node_command(name), parameters={**params, **extra}) for name, extra in (
        ("plant", {"sample_rate": rate}), ("reference", {"publish_rate": rate}),
        ("controller", {"control_rate": rate, "diagnostics_period": 1.0}))]
    with ExitStack() as stack:
        directory = _run_dir(run_dir, stack, "ehb_hil_bench_realtime_")
        # The probe first: it must hear the controller's reports from the start.
        domain_id = stack.enter_context(reserve_domain_id())
        context = stack.enter_context(probe_context(domain_id))
        probe = _probe(context, {TOPIC_DIAGNOSTICS: ProbeTopic(DiagnosticArray, raw=False)})
        stack.callback(probe.close)
        rig = stack.enter_context(Rig(specs, run_dir=directory, domain_id=domain_id, env=node_environment("realtime")))
        diagnostics = probe.messages[TOPIC_DIAGNOSTICS]

        def controller() -> list[tuple[float, int, dict[str, str], int]]:
            return _reports(diagnostics, "ehb_hil/controller")

        _wait(probe, lambda: any(level == 0 and _float(v, "cycles") > 0 for _, _, v, level in controller()),
              _GRAPH_TIMEOUT, "the controller controlling", rig)
        first = len(controller())
        _wait(probe, lambda: len(controller()) > first, 5.0, "a controller report", rig)
        cpu0 = {name: (process_cpu_seconds(p.pid), time.monotonic()) for name, p in rig.processes.items()}
        start = len(controller()) - 1
        probe.spin(seconds)
        # The first report ending a window of about ``seconds`` (they come once per second).
        _wait(probe, lambda: len(controller()) > start + 1 and controller()[-1][0] - controller()[start][0]
              >= seconds - 0.2, 5.0, "a controller report after the window", rig)
        cpu1 = {name: (process_cpu_seconds(p.pid), time.monotonic()) for name, p in rig.processes.items()}
        reports = controller()[start:]
    (_, s0, v0, _), (_, s1, v1, _) = reports[0], reports[-1]
    cycles = _float(v1, "cycles") - _float(v0, "cycles")
    late = _float(v1, "overruns") - _float(v0, "overruns")
    wall = (s1 - s0) * 1e-9
    # Each periodic report covers the cycles since the previous one: the window is reports[1:].
    medians = [_float(v, "latency_ms_median") * 1e-3 for _, _, v, _ in reports[1:]]
    p99s = [_float(v, "latency_ms_p99") * 1e-3 for _, _, v, _ in reports[1:]]
    period_p99 = [_float(v, "period_error_us_p99") * 1e-6 for _, _, v, _ in reports[1:]]
    cpu = {}
    for name in cpu0:
        (c0, w0), (c1, w1) = cpu0[name], cpu1[name]
        cpu[name] = (c1 - c0) / (w1 - w0) if c0 is not None and c1 is not None else math.nan
    late_fraction = late / cycles if cycles > 0 else math.nan
    latency = statistics.median(medians) if medians else math.nan
    meets = late_fraction <= REALTIME_TARGET_LATE_FRACTION and latency <= REALTIME_TARGET_MEDIAN_LATENCY_S
    result = {"cycles": cycles, "expected_cycles": wall * rate, "late_fraction": late_fraction,
              "latency_median_s": latency, "latency_p99_s": max(p99s) if p99s else math.nan,
              "period_error_p99_s": max(period_p99) if period_p99 else math.nan, "cpu": cpu, "wall_s": wall,
              "target_late_fraction": REALTIME_TARGET_LATE_FRACTION,
              "target_latency_s": REALTIME_TARGET_MEDIAN_LATENCY_S, "meets_targets": float(meets),
              "priority": REALTIME_PRIORITY if prefix else None}
    if not quiet:
        where = f"SCHED_FIFO priority {REALTIME_PRIORITY}" if prefix else "normal priority (SCHED_FIFO not allowed here)"
        print(f"realtime at {rate:g} Hz, plant + controller (ftac) + reference, 3 processes at {where}, "
              f"{wall:.2f} s wall")
        print(f"  {'figure':<40}{'value':>10}{'target':>10}")
        print(f"  {'controller cycles (of expected)':<40}{cycles:>10.0f}{wall * rate:>10.0f}")
        print(f"  {'cycles later than 1.5 periods':<40}{late_fraction:>10.2%}{REALTIME_TARGET_LATE_FRACTION:>10.0%}")
        print(f"  {'sensor-to-actuation latency median, ms':<40}{latency * 1e3:>10.3f}"
              f"{REALTIME_TARGET_MEDIAN_LATENCY_S * 1e3:>10.1f}")
        print(f"  {'sensor-to-actuation latency p99 (max), ms':<40}{result['latency_p99_s'] * 1e3:>10.3f}")
        print(f"  {'period error p99 (max), ms':<40}{result['period_error_p99_s'] * 1e3:>10.3f}")
        for name, cores in cpu.items():
            print(f"  {'CPU ' + name + ', cores':<40}{cores:>10.2f}")
        print(f"  targets {'met' if meets else 'NOT met'}")
    return result



# --------------------------------------------------------------------------- recorder
def _recorder_run(rig_kind: str, duration: float, directory: Path) -> dict[str, Any]:
    """One whole lockstep test of ``duration`` with the recorder, on ``rig_kind``; figures of the run."""
    import yaml

    bag = directory / "bag"
    directory.mkdir(parents=True, exist_ok=True)
    recorder = {"output": str(bag), "test_name": "bench"}
    nodes = {"reference": {"wait_for_recorder": True}, "controller": {"wait_for_recorder": True},
             "plant": {"wait_for_recorder": True, "run_duration": duration}}
    with ExitStack() as stack:
        if rig_kind == "processes":
            # The recorder first; plant, controller and reference wait for it (wait_for_recorder).
            rig = stack.enter_context(Rig([NodeSpec("recorder", parameters=recorder)], run_dir=directory / "rec"))
            deadline = time.monotonic() + _GRAPH_TIMEOUT
            while "recording" not in rig["recorder"].tail(20):
                if time.monotonic() > deadline:
                    raise RuntimeError("the recorder did not start\n" + rig.describe())
                time.sleep(0.05)
            for spec in _rig_specs("processes", nodes, directory):
                rig.start_node(spec)
            plant, recorder_process = "plant", "recorder"
        else:
            specs = _rig_specs("composed", {**nodes, "recorder": recorder}, directory)
            rig = stack.enter_context(Rig(specs, run_dir=directory / "rec"))
            plant = recorder_process = "rig"
        cpu0 = wall0 = None
        deadline = time.monotonic() + _GRAPH_TIMEOUT + 10.0 * duration
        while True:
            log = rig[plant].tail(60)
            if cpu0 is None and "lockstep started" in log:
                cpu0 = {name: p.cpu_seconds() for name, p in rig.processes.items()}
                wall0 = time.monotonic()
            if "run complete" in log:
                break
            if time.monotonic() > deadline:
                raise RuntimeError("the run did not complete\n" + rig.describe())
            time.sleep(0.02)
        wall1 = time.monotonic()
        steps = round(duration * _sample_rate())
        if cpu0 is None:
            cpu0, wall0 = {name: p.cpu_seconds() for name, p in rig.processes.items()}, wall1
        # CPU per lockstep step of each process over the run (all threads, DDS included).
        per_step = _cpu_per_step(rig, cpu0, steps)
        waited = re.search(r"(\d+) waits for the recorder \(([\d.]+) s\)", log)
        rig[recorder_process].stop()
        counts = yaml.safe_load((bag / "run.yaml").read_text())["message_counts"]
    wall = wall1 - wall0
    return {"wall_s": wall, "messages": sum(counts.values()),
            "steps_per_s": duration * _sample_rate() / wall if wall > 0 else math.nan,
            "us_per_step": per_step, "us_per_step_total": sum(per_step.values()),
            "recorder_waits": int(waited.group(1)) if waited else 0,
            "recorder_wait_s": float(waited.group(2)) if waited else 0.0}


def recorder_benchmark(duration: float = 3.0 * math.pi + 0.25, *, rigs: tuple[str, ...] = RIGS,
                       run_dir: Path | str | None = None, quiet: bool = False) -> dict[str, dict[str, Any]]:
    """CPU per step of every process while the recorder records a whole lockstep test, on each rig.

    The recorder starts first (separate processes) or with the others (composed); plant, controller
    and reference wait for it (``wait_for_recorder``), so it sees every message. Each process's CPU
    time is read from /proc from the plant's first step to its "run complete", next to the wall time
    and the number of messages written. The ``processes`` rig is what a campaign test ran on before
    composition; ``composed`` is what it runs on now (:mod:`ehb_hil.campaign.layout`).

    Parameters
    ----------
    duration : float
        Simulated time of the run (s); the default is one HIL test (0.25 s lead-in + 3π s).
    rigs : tuple of str
        Which rigs, from :data:`RIGS`.
    run_dir : path, optional
        Output directory (temporary if omitted).
    quiet : bool
        Do not print the table.

    Returns
    -------
    dict
        Rig -> ``wall_s``, ``messages``, ``steps_per_s``, ``us_per_step`` (process name -> µs of CPU per
        step, all threads), ``us_per_step_total``, ``recorder_waits``, ``recorder_wait_s``.
    """
    unknown = [r for r in rigs if r not in RIGS]
    if unknown or not rigs:
        raise ValueError(f"rigs: expected some of {', '.join(RIGS)}, got {list(rigs)}")
    with ExitStack() as stack:
        directory = _run_dir(run_dir, stack, "ehb_hil_bench_recorder_")
        result = {rig: _recorder_run(rig, duration, directory / rig) for rig in rigs}
    if not quiet:
        print(f"one lockstep test with the recorder ({duration:.3f} s simulated, "
              f"{round(duration * _sample_rate())} steps)")
        print(f"  {'rig':<28}{'steps/s':>10}{'messages':>10}   CPU per step, µs (all threads)")
        for rig, run in result.items():
            print(f"  {_rig_label(rig, 4):<28}{run['steps_per_s']:>10,.0f}{run['messages']:>10}   {_cpu_text(run)}")
        if len(result) == 2:
            print(f"  composed / processes: ×{result['composed']['steps_per_s'] / result['processes']['steps_per_s']:.2f}"
                  f" steps/s, ×{result['composed']['us_per_step_total'] / result['processes']['us_per_step_total']:.2f}"
                  " CPU per step")
        for rig, run in result.items():
            print(f"  {rig}: the plant waited for the recorder to write {run['recorder_waits']} times, "
                  f"{run['recorder_wait_s']:.3f} s in all (back-pressure, recorder_max_lead)")
    return result


def _sample_rate() -> float:
    return SCHEMA["plant"]["sample_rate"].default

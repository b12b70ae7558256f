"""The rig's nodes as real processes over Fast DDS: lockstep, realtime, watchdog, bad parameters, signals.

Every test runs the nodes (``python -m ehb_hil.cli plant|controller|reference``) in separate processes
through :class:`ehb_hil.campaign.processes.Rig`, on a ROS domain of its own with localhost discovery, and
watches them from a probe node in this process with its own rclpy Context. Nothing waits on a fixed
sleep for the graph: every wait is a condition with a timeout (the timeouts are generous because two
shared cores also start three Python processes per test). The only fixed durations are how long a
realtime run is observed.
"""

from __future__ import annotations

import math
import re
import signal
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from ehb_hil.nodes.common import (
    TOPIC_COMMAND, TOPIC_DIAGNOSTICS, TOPIC_PUSH_ROD, TOPIC_REFERENCE, TOPIC_TRUTH, ns_from_seconds, stamp_to_ns,
)
from ehb_hil.campaign.layout import realtime_prefix
from ehb_hil.wire import header_stamp_ns
from ehb_hil.campaign.processes import (
    DomainUnavailable, NodeProcess, NodeSpec, Rig, node_command, probe_context, reserve_domain_id, ros_arguments,
    ros_environment,
)

from support.load import realtime_priority
from support.probe import Probe, reported, status_of, values_of

# Start-up of three Python processes and their discovery on two busy cores (seconds).
GRAPH_TIMEOUT = 30.0
SIGNAL_BOUND = 2.0  # the spec: every node exits within 2 s of SIGINT or SIGTERM
CONTROLLER_STATUS = "ehb_hil/controller"

# The 2 rad half-sine (the defaults) shortened to 2 s after the 0.25 s lead-in.
LOCKSTEP_RUN = 2.25
LOCKSTEP_CONFIG: dict[str, dict[str, Any]] = {
    "plant": {"run_duration": LOCKSTEP_RUN},
    "reference": {"duration": LOCKSTEP_RUN - 0.25},
}
LOCKSTEP_STEPS = 2250  # t_k = k/1000 s < 2.25 s


# --------------------------------------------------------------------------- helpers
def controller_reports(probe: Probe) -> list[tuple[int, DiagnosticStatus]]:
    """(stamp ns, status) of every 'ehb_hil/controller' status received, in order."""
    out = []
    for array in probe[TOPIC_DIAGNOSTICS]:
        status = status_of(array, CONTROLLER_STATUS)
        if status is not None:
            out.append((stamp_to_ns(array.header.stamp), status))
    return out


def realtime_params(**plant: Any) -> dict[str, dict[str, Any]]:
    return {"plant": {"clock_mode": "realtime", **plant},
            "controller": {"clock_mode": "realtime", "diagnostics_period": 0.5},
            "reference": {"clock_mode": "realtime"}}


def rig_specs(params: Mapping[str, Mapping[str, Any]], names: tuple[str, ...] = ("plant", "reference",
                                                                              "controller")) -> list[NodeSpec]:
    """The nodes; realtime ones at SCHED_FIFO priority where allowed, as the campaign starts them."""
    def command(name: str) -> list[str] | None:
        if params.get(name, {}).get("clock_mode") != "realtime":
            return None
        return realtime_prefix() + node_command(name)

    return [NodeSpec(name, command=command(name), parameters=dict(params.get(name, {}))) for name in names]


# --------------------------------------------------------------------------- the orchestration itself
def test_reserve_domain_id_is_exclusive_until_released(tmp_path: Path) -> None:
    with reserve_domain_id([3, 4], lock_dir=tmp_path) as first:
        with reserve_domain_id([3, 4], lock_dir=tmp_path) as second:
            assert {first, second} == {3, 4}
            with pytest.raises(DomainUnavailable):
                with reserve_domain_id([3, 4], lock_dir=tmp_path, timeout=0.1):
                    pass
    with reserve_domain_id([first], lock_dir=tmp_path) as again:
        assert again == first
    with pytest.raises(ValueError):
        with reserve_domain_id([0, 102], lock_dir=tmp_path):
            pass


def test_ros_environment_lets_the_child_bootstrap_itself(tmp_path: Path) -> None:
    base = {"_ROS_WHEELS_BOOTSTRAP_COMPLETE": "1", "ROS_LOCALHOST_ONLY": "1", "PATH": "/usr/bin",
            "LD_LIBRARY_PATH": ":".join(["/opt/ros/jazzy/lib", "/other/venv/lib/python3.11/site-packages/ros_rcl.libs",
                                         "/usr/local/lib"])}
    env = ros_environment(42, tmp_path, base)
    assert "_ROS_WHEELS_BOOTSTRAP_COMPLETE" not in env and "ROS_LOCALHOST_ONLY" not in env
    assert env["LD_LIBRARY_PATH"] == "/usr/local/lib"
    assert env["ROS_DOMAIN_ID"] == "42" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["ROS_LOG_DIR"] == str(tmp_path) and env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    # This interpreter's bin directory first: a foreign controller's `python3` or `ros2` is the venv's.
    assert env["PATH"] == f"{Path(sys.executable).parent}:/usr/bin"


def test_ros_arguments_keep_types() -> None:
    args = ros_arguments({"beta": 0.6, "lead": 1e-05, "bits": 12, "on": True, "profile": "ramp", "tag": "12"},
                         ["a.yaml"])
    assert args == ["--ros-args", "--params-file", "a.yaml", "-p", "beta:=0.6", "-p", "lead:=1e-05",
                    "-p", "bits:=12", "-p", "on:=true", "-p", "profile:=ramp", "-p", 'tag:="12"']


# --------------------------------------------------------------------------- (a) lockstep
def run_lockstep(run_dir: Path, domain_id: int) -> tuple[list[bytes], dict[int, float]]:
    """One lockstep run of the shortened half-sine: the raw /ehb/truth records and x_d by stamp."""
    with probe_context(domain_id) as context:
        probe = Probe(context, {TOPIC_TRUTH: (JointState, True), TOPIC_REFERENCE: (JointTrajectory, False),
                                TOPIC_DIAGNOSTICS: (DiagnosticArray, False)})
        try:
            # The controller comes last: the plant starts stepping as soon as a controller is
            # matched, and the probe must hear /ehb/truth from sample 0 (volatile QoS: no replay).
            with Rig(rig_specs(LOCKSTEP_CONFIG, ("plant", "reference")), run_dir=run_dir,
                     domain_id=domain_id) as rig:
                probe.spin_until(lambda: reported(probe, "plant", "reference"), GRAPH_TIMEOUT,
                                 "a report of the plant and of the reference", rig)
                rig.start_node(NodeSpec("controller"))
                probe.spin_until(lambda: len(probe.messages[TOPIC_TRUTH]) >= LOCKSTEP_STEPS, GRAPH_TIMEOUT + 60,
                                 f"{LOCKSTEP_STEPS} truth samples", rig)
                probe.spin_until(lambda: "run complete" in rig["plant"].tail(5), 10.0, "the plant's "
                                 "'run complete' line", rig)
                complete = [line for line in rig["plant"].tail(5).splitlines() if "run complete" in line]
                print(f"\nlockstep: {complete[-1].split(']: ')[-1]}")
            truth = probe[TOPIC_TRUTH]
            xd = {stamp_to_ns(msg.header.stamp): msg.points[0].positions[0] for msg in probe[TOPIC_REFERENCE]}
        finally:
            probe.close()
    assert rig.exit_codes == {"plant": 0, "reference": 0, "controller": 0}, rig.describe()
    return truth, xd


def test_lockstep_matches_the_offline_runner_and_repeats_bit_for_bit(tmp_path: Path, domain: int) -> None:
    from ehb_hil.params import load_rig_config
    from ehb_hil.core.build import build_rig
    from ehb_hil.core.offline import run_closed_loop

    truth_bytes, xd = run_lockstep(tmp_path / "run1", domain)
    assert len(truth_bytes) == LOCKSTEP_STEPS, "the plant must stop at run_duration"
    truth = [deserialize_message(b, JointState) for b in truth_bytes]
    stamps = [stamp_to_ns(m.header.stamp) for m in truth]
    expected_stamps = [ns_from_seconds(k / 1000.0) for k in range(LOCKSTEP_STEPS)]
    assert stamps == expected_stamps, "truth k must be stamped t_k = k/sample_rate, each sample once, in order"
    assert all(list(m.name) == ["driven_gear", "drive_gear"] for m in truth[:1])

    x = np.array([[m.position[0], m.velocity[0], m.position[1], m.velocity[1]] for m in truth])
    u = np.array([m.effort[1] for m in truth])
    transmitted = np.array([m.effort[0] for m in truth])
    missing = [s for s in stamps if s not in xd]
    assert not missing, f"{len(missing)} truth samples without a reference of the same stamp, e.g. {missing[:3]}"
    x_d = np.array([xd[s] for s in stamps])
    tracking = float(np.max(np.abs(x[:, 0] - x_d)))
    print(f"lockstep: max |x1 - x_d| = {tracking:.4f} rad, peak |u| = {np.max(np.abs(u)):.0f} N·m")
    assert tracking <= 0.06

    # The strongest check: the same floats as the offline runner (same objects, same call order).
    record = run_closed_loop(build_rig(load_rig_config(extra=LOCKSTEP_CONFIG)))
    assert len(record.t) >= LOCKSTEP_STEPS
    n = LOCKSTEP_STEPS
    for name, ours, offline in (("x", x, record.x[:n]), ("u applied", u, record.u[:n]),
                                ("transmitted torque D", transmitted, record.transmitted[:n])):
        if not np.array_equal(ours, offline):
            diff = np.abs(ours - offline)
            first = int(np.argmax(diff.reshape(n, -1).max(axis=1) > 0))
            pytest.fail(f"{name} differs from the offline runner: max |diff| {diff.max():.3g}, first at "
                        f"sample {first}")

    # A second run of the same configuration: bit-identical /ehb/truth.
    second, _ = run_lockstep(tmp_path / "run2", domain)
    assert len(second) == len(truth_bytes)
    differing = [k for k, (a, b) in enumerate(zip(truth_bytes, second)) if a != b]
    assert not differing, f"{len(differing)} truth records differ between two runs, first at sample {differing[0]}"


# --------------------------------------------------------------------------- (b) realtime
REALTIME_OBSERVED = 3.0  # s of wall time
REPORT_LAG = 40  # periods a report may lag the last cycle it counts, on a starved machine


def test_realtime_loop_runs_at_rate_and_reports_timing(tmp_path: Path, domain: int) -> None:
    with realtime_priority(), probe_context(domain) as context:
        # The 1 kHz stream raw (decoded at the end): a probe starved of CPU must keep up with it.
        probe = Probe(context, {TOPIC_TRUTH: (JointState, True), TOPIC_DIAGNOSTICS: (DiagnosticArray, False)})
        try:
            with Rig(rig_specs(realtime_params()), run_dir=tmp_path, domain_id=domain) as rig:
                def controlling() -> bool:
                    return any(s.level == DiagnosticStatus.OK and int(values_of(s).get("cycles", 0)) > 0
                               for _, s in controller_reports(probe))
                probe.spin_until(lambda: controlling() and reported(probe, "plant"), GRAPH_TIMEOUT,
                                 "a controller report 'OK, controlling' and a plant report", rig)
                first = len(controller_reports(probe))
                truth_before = len(probe.messages[TOPIC_TRUTH])
                start = controller_reports(probe)[-1][0]
                end = start + int(REALTIME_OBSERVED * 1e9)

                def observed() -> bool:
                    """Reports of both nodes stamped after the window (a starved probe hears them late)."""
                    return (controller_reports(probe)[-1][0] >= end and any(
                        stamp_to_ns(a.header.stamp) >= end and status_of(a, PLANT_STATUS) is not None
                        for a in probe[TOPIC_DIAGNOSTICS][-20:]))
                probe.spin_until(observed, REALTIME_OBSERVED + GRAPH_TIMEOUT,
                                 "controller and plant reports after the observed window", rig)
        finally:
            probe.close()
    assert not rig.hung, rig.describe()
    reports = controller_reports(probe)
    (t0, s0), (t1, s1) = reports[first - 1], reports[-1]
    v0, v1 = values_of(s0), values_of(s1)
    cycles = int(v1["cycles"]) - int(v0["cycles"])
    expected = (t1 - t0) * 1e-9 * 1000.0
    keys = ("period_error_us_median", "period_error_us_p99", "latency_ms_median", "latency_ms_p99",
            "latency_ms_max", "compute_us_median", "compute_us_p99", "overruns")
    print(f"\nrealtime: {cycles} cycles in {(t1 - t0) * 1e-9:.2f} s ({cycles / expected:.1%} of 1 kHz); "
          + ", ".join(f"{k} {v1.get(k)}" for k in keys))
    missing = [k for k in keys + ("missed_ticks",) if k not in v1]
    assert not missing, f"controller diagnostics lack {missing}: {v1}"
    assert all(math.isfinite(float(v1[k])) for k in keys), v1
    # How many periods get a cycle is the machine's to give (a shared 2-core box under load gave
    # 29 %); what the loop owes is an honest account: every period of the window is either a cycle
    # or a missed tick, on the timer's 1 kHz grid (a wrong period or an uncounted miss fails this).
    # The counts run to the last cycle before each report, which a stalled executor delivers up to
    # some tens of ms later: REPORT_LAG periods of slack.
    missed = int(v1["missed_ticks"]) - int(v0["missed_ticks"])
    assert cycles > 0, "the controller did not cycle in the observed window"
    assert abs(cycles + missed - expected) <= 0.02 * expected + REPORT_LAG, (
        f"{cycles} cycles + {missed} missed ticks in {expected:.0f} periods of 1 ms")
    # The plant the same way, from its own reports over the same window.
    plant = [(t, values_of(s)) for a in probe[TOPIC_DIAGNOSTICS] if (s := status_of(a, PLANT_STATUS))
             for t in (stamp_to_ns(a.header.stamp),) if t0 <= t]
    assert len(plant) >= 2, f"{len(plant)} plant reports in the observed window"
    (ta, pa), (tb, pb) = plant[0], plant[-1]
    ticks = int(pb["sample"]) - int(pa["sample"])
    plant_missed = int(pb["missed_ticks"]) - int(pa["missed_ticks"])
    periods = (tb - ta) * 1e-9 * 1000.0
    print(f"plant: {ticks} ticks + {plant_missed} missed in {periods:.0f} periods")
    assert ticks > 0 and abs(ticks + plant_missed - periods) <= 0.02 * periods + REPORT_LAG, (
        f"plant: {ticks} ticks + {plant_missed} missed ticks in {periods:.0f} periods of 1 ms")
    x1 = np.array([m.position[0] for m in probe.decoded(TOPIC_TRUTH)])
    assert len(x1) > truth_before, "no truth from the plant in the observed window"
    assert np.all(np.isfinite(x1)) and np.max(np.abs(x1)) < 10.0, "the realtime loop diverged"


def test_realtime_reference_starts_its_profile_only_once_its_listeners_hear_it(tmp_path: Path,
                                                                               domain: int) -> None:
    """The realtime profile is the test's clock: a sample before the controller and the recorder
    subscribe would start the test without them (on a loaded machine discovery took 0.9 s)."""
    from ehb_hil.nodes.common import RIG_QOS

    waiting = "waiting for 2 subscribers"
    with probe_context(domain) as context:
        probe = Probe(context, {TOPIC_REFERENCE: (JointTrajectory, False), TOPIC_DIAGNOSTICS: (DiagnosticArray, False)})
        try:
            specs = rig_specs({"reference": {"clock_mode": "realtime", "wait_for_recorder": True}}, ("reference",))
            with Rig(specs, run_dir=tmp_path, domain_id=domain) as rig:
                def reports() -> list[DiagnosticStatus]:
                    return [s for a in probe[TOPIC_DIAGNOSTICS] if (s := status_of(a, "ehb_hil/reference"))]
                probe.spin_until(lambda: any(waiting in s.message for s in reports()), GRAPH_TIMEOUT,
                                 "a reference report 'waiting for 2 subscribers'", rig)
                probe.spin_for(1.0)  # one subscriber (the probe) for a second: still no sample
                assert probe[TOPIC_REFERENCE] == [], "the profile started with one of two subscribers"
                second = probe.node.create_subscription(JointTrajectory, TOPIC_REFERENCE, lambda _: None,
                                                        RIG_QOS)
                probe.spin_until(lambda: len(probe[TOPIC_REFERENCE]) >= 10, GRAPH_TIMEOUT,
                                 "reference samples once a second subscriber (the recorder) matched", rig)
                probe.node.destroy_subscription(second)
        finally:
            probe.close()
    first = probe.decoded(TOPIC_REFERENCE)[0].points[0].time_from_start
    # The node had been up for over a second; its profile's clock starts at the gate, not at start-up.
    assert first.sec + first.nanosec * 1e-9 < 0.5, first
    assert all(s.level == DiagnosticStatus.OK for s in reports()), [s.message for s in reports()]


# --------------------------------------------------------------------------- (c) watchdog
DROPOUT = (1.0, 2.0)  # plant run time (s)
PLANT_STATUS = "ehb_hil/plant"


def set_plant_parameters(probe: Probe, values: Mapping[str, float], rig: Rig) -> None:
    """Set plant parameters at run time through its parameter service (what ``ros2 param set`` does)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    client = probe.node.create_client(SetParameters, "/plant/set_parameters")
    try:
        probe.spin_until(client.service_is_ready, GRAPH_TIMEOUT, "the plant's parameter service", rig)
        request = SetParameters.Request(parameters=[
            Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
            for name, value in values.items()])
        future = client.call_async(request)
        probe.spin_until(future.done, GRAPH_TIMEOUT, "the plant's answer to set_parameters", rig)
        results = future.result().results
        assert all(r.successful for r in results), [r.reason for r in results]
    finally:
        probe.node.destroy_client(client)


def plant_run_time(probe: Probe) -> float:
    """The plant's run time now (s), from its latest report: sim_time then, plus the wall time since."""
    stamp, status = next((stamp_to_ns(a.header.stamp), s) for a in reversed(probe[TOPIC_DIAGNOSTICS])
                         if (s := status_of(a, PLANT_STATUS)) is not None)
    now = probe.node.get_clock().now().nanoseconds
    return float(values_of(status)["sim_time"]) + (now - stamp) * 1e-9


def test_push_rod_dropout_zeroes_the_command_and_reports_error(tmp_path: Path, domain: int) -> None:
    params = realtime_params(**{"fault.push_rod_dropout_start": DROPOUT[0],
                                "fault.push_rod_dropout_end": DROPOUT[1]})
    with realtime_priority(), probe_context(domain) as context:
        # Subscribed before the plant exists: the push-rod stream must be seen from before the gap.
        # The 1 kHz streams raw (stamps read from the bytes): a starved probe must keep up with them.
        probe = Probe(context, {TOPIC_PUSH_ROD: (JointState, True), TOPIC_COMMAND: (JointState, True),
                                TOPIC_DIAGNOSTICS: (DiagnosticArray, False)})
        try:
            with Rig(rig_specs(params), run_dir=tmp_path, domain_id=domain) as rig:
                rods = probe.messages[TOPIC_PUSH_ROD]

                def gap() -> tuple[int, int] | None:
                    """(last stamp before, first stamp after) the longest push-rod gap > 0.5 s."""
                    stamps = [header_stamp_ns(m) for _, m in rods]
                    if len(stamps) < 2:
                        return None
                    steps = np.diff(stamps)
                    i = int(np.argmax(steps))
                    return (stamps[i], stamps[i + 1]) if steps[i] > 500_000_000 else None

                def controlled_before_gap() -> bool:
                    found = gap()
                    return found is not None and any(
                        t < found[0] and s.level == DiagnosticStatus.OK and int(values_of(s).get("cycles", 0)) > 0
                        for t, s in controller_reports(probe))

                def plant_sim_time() -> float:
                    reports = [s for a in probe[TOPIC_DIAGNOSTICS] if (s := status_of(a, PLANT_STATUS))]
                    return float(values_of(reports[-1])["sim_time"]) if reports else 0.0

                probe.spin_until(lambda: gap() is not None or plant_sim_time() > DROPOUT[1] + 0.5, GRAPH_TIMEOUT,
                                 "the dropout of the -p window", rig)
                if not controlled_before_gap():
                    # Discovery took more than the second before the dropout (Fast DDS sometimes needs
                    # its 3 s announcement period to see a late participant): the -p window is
                    # spent, so run the same fault again through the run-time parameters.
                    probe.spin_until(lambda: plant_sim_time() > DROPOUT[1], GRAPH_TIMEOUT, "the end of the -p window", rig)
                    # The plant itself did drop the -p window: 1 s of samples at 1 kHz.
                    last = [s for a in probe[TOPIC_DIAGNOSTICS] if (s := status_of(a, PLANT_STATUS))][-1]
                    dropped = int(values_of(last)["push_rod_dropped"])
                    missed = int(values_of(last)["missed_ticks"])
                    # 1 s of run time is 1000 periods, each a tick (its push rod dropped) or a tick
                    # the loaded machine missed (never caught up; counted since the start, so more
                    # than the window's). The watchdog checks follow.
                    assert 990 - missed <= dropped <= 1010, (
                        f"the plant dropped {dropped} push-rod messages in the -p window ({missed} missed ticks)")
                    probe.spin_until(lambda: any(s.level == DiagnosticStatus.OK and int(values_of(s)["cycles"]) > 0
                                                 for _, s in controller_reports(probe)),
                                     GRAPH_TIMEOUT, "a controller report 'OK, controlling'", rig)
                    # 2 s ahead: a starved probe may take a while to get the request out.
                    start = plant_run_time(probe) + 2.0
                    rods.clear()
                    set_plant_parameters(probe, {"fault.push_rod_dropout_start": start,
                                                 "fault.push_rod_dropout_end": start + DROPOUT[1] - DROPOUT[0]},
                                         rig)
                    print(f"\nwatchdog: start-up too slow for the -p window, dropout set at run time to "
                          f"{start:.2f} s")
                probe.spin_until(lambda: gap() is not None, GRAPH_TIMEOUT, "the push-rod dropout and its end", rig)
                end = gap()[1]

                def recovered() -> bool:
                    return (any(t > end and s.level == DiagnosticStatus.OK for t, s in controller_reports(probe))
                            and any(stamp_to_ns(m.header.stamp) > end and m.effort[0] != 0.0
                                    for m in probe.decoded(TOPIC_COMMAND)[-100:]))
                probe.spin_until(recovered, GRAPH_TIMEOUT, "a non-zero command and a controller report OK after the dropout",
                                 rig)
        finally:
            probe.close()
    assert not rig.hung, rig.describe()
    before, after = gap()
    # 1 s of plant run time; wall time (the stamps) may be longer: after a stall the plant steps at
    # most 10 periods per tick.
    assert 0.95e9 < after - before < 1.5e9, f"push-rod gap of {(after - before) * 1e-9:.3f} s, expected 1 s"
    period, timeout = 1_000_000, 5_000_000
    reports = controller_reports(probe)
    assert any(t < before and s.level == DiagnosticStatus.OK and int(values_of(s)["cycles"]) > 0
               for t, s in reports), "the loop was not controlling before the dropout"
    # Measured on the stamps: the last push rod came at `before`, so the dropout started one period
    # later; the command carries the stamp of the Hall sample it was computed from.
    window = (before + period + timeout + 2 * period, after)
    commands = [(stamp_to_ns(m.header.stamp), m.effort[0]) for m in probe.decoded(TOPIC_COMMAND)]
    inside = [u for s, u in commands if window[0] <= s < window[1]]
    # Every period of the window that had a controller cycle: its missed ticks over the reports
    # that enclose the window (a superset of it) are taken off.
    enclosing_missed = (int(values_of(next(s for t, s in reversed(reports) if t <= window[0]))["missed_ticks"]),
                        int(values_of(next((s for t, s in reports if t >= window[1]), reports[-1][1]))["missed_ticks"]))
    cycled = (window[1] - window[0]) / period - (enclosing_missed[1] - enclosing_missed[0])
    assert len(inside) > 0.8 * cycled, (
        f"only {len(inside)} commands in the dropout, {cycled:.0f} periods of it had a controller cycle")
    nonzero = [u for u in inside if u != 0.0]
    assert not nonzero, f"{len(nonzero)} non-zero commands during the dropout, e.g. {nonzero[:3]}"
    errors = [s.message for t, s in reports if before <= t <= after and s.level == DiagnosticStatus.ERROR]
    assert errors, f"no controller ERROR during the dropout: {[(t, s.message) for t, s in reports]}"
    print(f"\nwatchdog: {(after - before) * 1e-9:.3f} s push-rod gap, {len(inside)} commands of 0 N·m in it; "
          f"ERROR: {errors[0]!r}")
    resumed = [u for s, u in commands if s > after and u != 0.0]
    assert resumed, "no non-zero command after the push rod returned"
    assert any(t > after and s.level == DiagnosticStatus.OK for t, s in reports)


# --------------------------------------------------------------------------- (d) bad parameters
# Fast DDS logs transport problems of the machine (e.g. a stale shared-memory lock another user's
# SIGKILLed process left) to stderr in its own format; they are not the node's output.
FAST_DDS_LOG = re.compile(r"^\S*\s*\d{4}-\d{2}-\d{2} [\d:.]+ \S*\[\S*(RTPS|DDS)_")


def test_bad_parameters_exit_with_one_line(tmp_path: Path, domain: int) -> None:
    bad_file = tmp_path / "bad.yaml"
    bad_file.write_text("controller:\n  ros__parameters:\n    ftac:\n      s1: -3.0\n")
    cases = {  # name -> (ROS arguments, the parameter the line must name)
        "beta": (ros_arguments({"beta": 1.5}), "beta"),
        "type": (ros_arguments({"controller_type": "lqr"}), "controller_type"),
        "file": (ros_arguments(params_files=[bad_file]), "ftac.s1"),
    }
    env = ros_environment(domain, tmp_path / "ros_log")
    # All three at once: each start costs a Python + rclpy start-up.
    processes = {name: NodeProcess(name, node_command("controller") + args, env, tmp_path).start()
                 for name, (args, _) in cases.items()}
    start = time.monotonic()
    try:
        for name, process in processes.items():
            code = process.wait(timeout=20.0)
            assert code is not None, f"controller with a bad {name} parameter still runs after 20 s"
    finally:
        for process in processes.values():
            process.stop(signal.SIGKILL, 1.0)
    elapsed = time.monotonic() - start
    # Each exited within the 20 s wait (a hang fails above); how fast is a benchmark's question.
    print(f"\nbad parameters: all exited within {elapsed:.2f} s")
    for name, process in processes.items():
        stderr = process.stderr_path.read_text()
        lines = [line for line in stderr.splitlines() if line.strip() and not FAST_DDS_LOG.match(line)]
        parameter = cases[name][1]
        assert process.returncode == 2, f"{name}: exit {process.returncode}\n{stderr}"
        assert "Traceback" not in stderr, stderr
        assert len(lines) == 1, f"{name}: expected one line on stderr, got:\n{stderr}"
        assert parameter in lines[0], lines[0]
        print(f"  {name}: {lines[0]}")


# --------------------------------------------------------------------------- (e) SIGINT, SIGTERM
@pytest.mark.parametrize("mode, sig", [("lockstep", signal.SIGINT), ("realtime", signal.SIGTERM)],
                         ids=["lockstep-SIGINT", "realtime-SIGTERM"])
def test_every_node_exits_within_2_s_of_the_signal(tmp_path: Path, domain: int, mode: str,
                                                    sig: signal.Signals) -> None:
    params = realtime_params() if mode == "realtime" else {}
    with probe_context(domain) as context:
        probe = Probe(context, {TOPIC_TRUTH: (JointState, True), TOPIC_COMMAND: (JointState, True),
                                TOPIC_REFERENCE: (JointTrajectory, True)})
        try:
            # Stopped one by one in the rig's order (plant first), each with a 5 s deadline so that
            # a slow exit is measured rather than cut at the bound.
            rig = Rig(rig_specs(params), run_dir=tmp_path, domain_id=domain, stop_signal=sig,
                      stop_timeout=5.0, raise_on_hang=False)
            with rig:
                probe.spin_until(lambda: all(len(probe.messages[t]) > 10 for t in probe.messages),
                                 GRAPH_TIMEOUT, "truth, command and reference messages (all nodes running)", rig)
        finally:
            probe.close()
    times = {name: p.stop_seconds for name, p in rig.processes.items()}
    print(f"\n{mode}, {signal.Signals(sig).name}: " + ", ".join(f"{n} {t:.3f} s" for n, t in times.items()))
    assert rig.exit_codes == {"plant": 0, "reference": 0, "controller": 0}, rig.describe()
    slow = {n: t for n, t in times.items() if t > SIGNAL_BOUND}
    assert not slow, f"nodes slower than {SIGNAL_BOUND} s to exit: {slow}\n{rig.describe()}"


def test_a_composed_rig_at_full_speed_exits_within_2_s_of_sigint(tmp_path: Path, domain: int) -> None:
    # The three nodes in one process answer each other without a pause: the executor is never idle,
    # and a signal must still end its spin (and close the nodes) within the bound.
    with probe_context(domain) as context:
        probe = Probe(context, {TOPIC_TRUTH: (JointState, True)})
        try:
            rig = Rig([NodeSpec("rig", command=node_command("rig") + ["reference", "controller", "plant"])],
                      run_dir=tmp_path, domain_id=domain, stop_timeout=5.0, raise_on_hang=False)
            with rig:
                probe.spin_until(lambda: len(probe.messages[TOPIC_TRUTH]) > 500, GRAPH_TIMEOUT,
                                 "500 truth samples of the composed rig", rig)
        finally:
            probe.close()
    log = rig["rig"].tail(20)
    assert rig.exit_codes == {"rig": 0}, rig.describe()
    assert rig["rig"].stop_seconds <= SIGNAL_BOUND, f"{rig['rig'].stop_seconds:.2f} s\n{log}"
    # Each node closed in the stop order, with its own summary line.
    closing = [name for line in log.splitlines() for name in ("reference", "controller", "plant")
               if f"[{name}]" in line and ("summary" in line or "samples published" in line or "running:" in line)]
    assert closing == ["reference", "controller", "plant"], log


def test_a_composed_rig_with_a_bad_parameter_exits_2_with_one_line(tmp_path: Path, domain: int) -> None:
    params = tmp_path / "rig.yaml"
    params.write_text("plant:\n  ros__parameters:\n    J_l: -1.0\n")
    env = ros_environment(domain, tmp_path / "ros_log")
    process = NodeProcess("rig", node_command("rig") + ["reference", "controller", "plant"]
                          + ros_arguments(params_files=[params]), env, tmp_path).start()
    try:
        assert process.wait(timeout=30.0) == 2, process.tail(20)
    finally:
        process.stop(signal.SIGKILL, 1.0)
    lines = [line for line in process.stderr_path.read_text().splitlines()
             if line.strip() and not FAST_DDS_LOG.match(line) and not line.startswith("[INFO]")]
    assert len(lines) == 1 and "plant.J_l" in lines[0], lines

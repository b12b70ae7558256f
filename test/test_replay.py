"""``ehb-hil replay``: a bag republished byte for byte, scored live, selected, clocked, looped, stopped.

The bag comes from a short offline run (:func:`ehb_hil.bag.synth.write_run_bag`). The replay and
the scoring listener run as processes over Fast DDS on a reserved domain; the probe tests subscribe
from this process (:func:`probe_context`). Every wait is a condition with a timeout; the replay
rate achieved is printed, never asserted.
"""

from __future__ import annotations

import json
import re
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from ehb_hil.bag.reader import read_run
from ehb_hil.bag.playback import load_bag, select_topics
from ehb_hil.nodes.replay_node import main as replay_main
from ehb_hil.wire import header_stamp_ns
from ehb_hil.bag.score import _json_default, score_run
from ehb_hil.bag.synth import write_run_bag
from ehb_hil.nodes.score_listener import SCORED_TOPICS, run_data_from_raw
from ehb_hil.campaign.processes import NodeProcess, NodeSpec, Rig, module_command, probe_context, ros_environment

from support.probe import Probe

SAMPLES = 1251  # 0.25 s lead-in + 1.0 s profile at 1 kHz, both ends included
RATE = 4.0
TIMEOUT = 30.0
TOPIC_CLASSES = {"/ehb/truth": JointState, "/ehb/sensors/hall": JointState, "/ehb/sensors/push_rod": JointState,
                 "/ehb/command": JointState, "/ehb/controller/state": JointState,
                 "/ehb/reference": JointTrajectory, "/clock": Clock}


# --------------------------------------------------------------------------- fixtures and helpers
@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from ehb_hil.params import load_rig_config
    from ehb_hil.core.build import build_rig
    from ehb_hil.core.offline import run_closed_loop

    config = load_rig_config(extra={"reference": {"duration": 1.0}})
    record = run_closed_loop(build_rig(config))
    return write_run_bag(record, tmp_path_factory.mktemp("replay") / "run", test_name="replay", config=config)


@pytest.fixture(scope="module")
def bag_raw(bag: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, _, raw in reader.messages():
            out.setdefault(connection.topic, []).append(bytes(raw))
    return out


def as_json(value: Any) -> Any:
    """Through JSON and back, as the listener reports it (floats survive exactly)."""
    return json.loads(json.dumps(value, default=_json_default))


def replay_process(bag: Path, domain: int, run_dir: Path, *args: str, name: str = "replay") -> NodeProcess:
    env = ros_environment(domain, run_dir / "ros_log")
    return NodeProcess(name, module_command("ehb_hil.nodes.replay_node") + [str(bag), *args], env, run_dir).start()


def summary_line(process: NodeProcess) -> str:
    lines = [line for line in process.stdout_path.read_text().splitlines() if line.startswith("replayed ")]
    assert lines, f"no summary line\n{process.tail(20)}"
    return lines[-1]


def achieved_rate(line: str) -> float:
    match = re.search(r"rate ([0-9.e+-]+) \(requested", line)
    assert match, line
    return float(match.group(1))


def replay_probe(context: Any, topics: list[str]) -> Probe:
    """Raw subscriptions to ``topics`` in this process; the condition checked after each ``spin_once``."""
    return Probe(context, {t: TOPIC_CLASSES[t] for t in topics}, raw=True, name="replay_probe", batch=0.0)


# --------------------------------------------------------------------------- offline parts
def test_listener_arrays_equal_read_run(bag: Path, bag_raw: dict[str, list[bytes]]) -> None:
    """The listener's RunData from the raw messages is read_run's, array for array (NaN = NaN)."""
    meta = {"push_rod_lead": 0.005, "profile_start": 0.25}
    live = run_data_from_raw({t: bag_raw[t] for t in SCORED_TOPICS}, meta=meta)
    ref = read_run(bag)
    for name in ("stamp_ns", "t", "x1", "x2", "x3", "x4", "D", "u_applied", "push_rod", "duty", "x_d", "x_d1",
                 "x_d2", "x_d3", "x_d4", "r", "u_command"):
        np.testing.assert_array_equal(getattr(live, name), getattr(ref, name), err_msg=name)
    assert np.isfinite(live.u_command).all() and live.stamp_ns.size == SAMPLES
    assert as_json(score_run(live)["metrics"]) == as_json(score_run(ref)["metrics"])


def test_load_bag_orders_by_log_time_and_selects_topics(bag: Path) -> None:
    messages = load_bag(bag)
    assert messages.log_ns == sorted(messages.log_ns)
    assert messages.counts["/ehb/truth"] == SAMPLES and len(messages.data) == 6 * SAMPLES
    assert messages.span_s == pytest.approx(1.25)
    assert select_topics(messages, ["/ehb/truth", "/ehb/truth"], clock=True) == ["/ehb/truth"]
    assert "/ehb/command" in select_topics(messages, None, clock=False)
    assert header_stamp_ns(messages.data[-1]) == 1_250_000_000


def _truncated(bag: Path, tmp_path: Path) -> Path:
    import shutil

    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    (mcap,) = cut.glob("*.mcap")
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    return cut


@pytest.mark.parametrize("case", ["missing", "file", "no_metadata", "truncated", "unknown_topic", "bad_rate",
                                  "bad_clock_rate"])
def test_bad_input_is_one_line_and_exit_2(case: str, bag: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "plain.txt").write_text("not a bag")
    (tmp_path / "empty").mkdir()
    argv = {
        "missing": [str(tmp_path / "nope")],
        "file": [str(tmp_path / "plain.txt")],
        "no_metadata": [str(tmp_path / "empty")],
        "truncated": [str(_truncated(bag, tmp_path)) if case == "truncated" else ""],
        "unknown_topic": [str(bag), "--topics", "/ehb/truth", "/ehb/nope"],
        "bad_rate": [str(bag), "--rate", "-1"],
        "bad_clock_rate": [str(bag), "--clock-rate", "zero"],
    }[case]
    assert replay_main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("ehb-hil replay: error: ") and "Traceback" not in err
    expected = {"missing": "no such bag", "file": "not a bag directory", "no_metadata": "not a rosbag2 bag",
                "truncated": "repair", "unknown_topic": "no topic /ehb/nope", "bad_rate": "--rate must be > 0",
                "bad_clock_rate": "--clock-rate must be a number"}[case]
    assert expected in err


# --------------------------------------------------------------------------- over ROS
def test_replay_into_the_listener_scores_exactly_like_the_bag(bag: Path, tmp_path: Path, domain: int) -> None:
    out = tmp_path / "score.json"
    listener = NodeSpec("score_listener", command=module_command("ehb_hil.nodes.score_listener"),
                        parameters={"output": str(out), "push_rod_lead": 0.005, "profile_start": 0.25,
                                    "test_name": "replay"})
    with Rig([listener], tmp_path, domain_id=domain) as rig:
        replay = replay_process(bag, domain, tmp_path, "--rate", str(RATE), "--wait-subscribers", "1",
                                "--wait-timeout", str(TIMEOUT), "--topics", *SCORED_TOPICS)
        try:
            assert replay.wait(TIMEOUT + 20) == 0, replay.tail(20)
            assert rig["score_listener"].wait(20) == 0, rig.describe()
        finally:
            if replay.alive:
                replay.stop()
    line = summary_line(replay)
    print(f"\n{line}\nrequested {RATE:g}, achieved {achieved_rate(line):.3g}")
    result = json.loads(out.read_text())
    assert result["counts"] == {t: SAMPLES for t in SCORED_TOPICS}
    expected = as_json(score_run(read_run(bag)))
    live = result["score"]
    assert live["metrics"] == expected["metrics"]  # exactly: the bytes were replayed unchanged
    assert live["checks"] == expected["checks"] and live["passed"] == expected["passed"]
    assert live["amplitude"] == expected["amplitude"] and live["profile_start"] == 0.25
    assert live["timing"]["dropped_samples"] == 0 and live["timing"]["samples"] == SAMPLES
    assert all(n == 0 for n in live["timing"]["missing_by_topic"].values())


def test_topics_selection_and_clock_replay_byte_for_byte(bag: Path, bag_raw: dict[str, list[bytes]],
                                                         tmp_path: Path, domain: int) -> None:
    selected = ["/ehb/truth", "/ehb/reference"]
    with probe_context(domain) as context:
        probe = replay_probe(context, list(TOPIC_CLASSES))
        try:
            replay = replay_process(bag, domain, tmp_path, "--rate", "8", "--clock", "--wait-subscribers", "1",
                                    "--wait-timeout", str(TIMEOUT), "--topics", *selected)
            try:
                probe.spin_until(lambda: replay.returncode is not None, TIMEOUT + 20, "the replay to end", replay,
                                 fail_on_exit=False)
                probe.spin_until(lambda: all(len(probe.messages[t]) >= SAMPLES for t in selected + ["/clock"]),
                                 5.0, "the last messages", replay, fail_on_exit=False)
                probe.spin_for(0.3, poll=0.01)  # anything else still on its way
            finally:
                if replay.alive:
                    replay.stop()
        finally:
            probe.close()
    assert replay.returncode == 0, replay.tail(20)
    print(f"\n{summary_line(replay)}")
    for topic in selected:
        assert probe[topic] == bag_raw[topic], topic  # same bytes, same order
    for topic in set(TOPIC_CLASSES) - set(selected) - {"/clock"}:
        assert probe[topic] == [], topic
    clock_ns = [header_stamp_ns(m) for m in probe["/clock"]]
    assert clock_ns == [header_stamp_ns(m) for m in bag_raw["/ehb/truth"]]  # one per control instant


def test_clock_rate_and_clock_without_the_truth_topic(bag: Path, bag_raw: dict[str, list[bytes]], tmp_path: Path,
                                                      domain: int) -> None:
    """At 250 Hz every 4th truth stamp is a clock tick, even with /ehb/truth itself not replayed."""
    with probe_context(domain) as context:
        probe = replay_probe(context, ["/clock", "/ehb/truth", "/ehb/command"])
        try:
            replay = replay_process(bag, domain, tmp_path, "--rate", "8", "--clock", "--clock-rate", "250",
                                    "--wait-subscribers", "1", "--wait-timeout", str(TIMEOUT),
                                    "--topics", "/ehb/command")
            try:
                probe.spin_until(lambda: replay.returncode is not None, TIMEOUT + 20, "the replay to end", replay,
                                 fail_on_exit=False)
                probe.spin_until(lambda: len(probe.messages["/ehb/command"]) >= SAMPLES, TIMEOUT, "the commands",
                                 replay, fail_on_exit=False)
                probe.spin_for(0.3, poll=0.01)
            finally:
                if replay.alive:
                    replay.stop()
        finally:
            probe.close()
    assert replay.returncode == 0, replay.tail(20)
    truth_ns = [header_stamp_ns(m) for m in bag_raw["/ehb/truth"]]
    assert [header_stamp_ns(m) for m in probe["/clock"]] == truth_ns[::4]
    assert probe["/ehb/truth"] == []
    assert probe["/ehb/command"] == bag_raw["/ehb/command"]


def test_loop_repeats_and_sigint_ends_it(bag: Path, bag_raw: dict[str, list[bytes]], tmp_path: Path,
                                         domain: int) -> None:
    with probe_context(domain) as context:
        probe = replay_probe(context, ["/ehb/truth"])
        try:
            replay = replay_process(bag, domain, tmp_path, "--rate", "4", "--loop", "--wait-subscribers", "1",
                                    "--wait-timeout", str(TIMEOUT), "--topics", "/ehb/truth")
            try:
                probe.spin_until(lambda: len(probe.messages["/ehb/truth"]) > SAMPLES + 100, TIMEOUT + 20,
                                 "the second pass", replay, fail_on_exit=False)
                assert replay.alive
            finally:
                code = replay.stop(signal.SIGINT, timeout=2.0)
        finally:
            probe.close()
    assert code == 0 and not replay.hung, replay.tail(20)
    received = probe["/ehb/truth"]
    assert received[:SAMPLES] == bag_raw["/ehb/truth"]
    assert received[SAMPLES:SAMPLES + 100] == bag_raw["/ehb/truth"][:100]  # the second pass starts over
    line = summary_line(replay)
    assert "interrupted" in line and not re.search(r"in 1 pass\(es\)", line), line


def test_no_subscriber_in_time_is_one_line_and_exit_1(bag: Path, tmp_path: Path, domain: int) -> None:
    replay = replay_process(bag, domain, tmp_path, "--wait-subscribers", "1", "--wait-timeout", "0.5",
                            "--topics", "/ehb/truth")
    try:
        assert replay.wait(TIMEOUT) == 1
    finally:
        if replay.alive:
            replay.stop()
    err = replay.stderr_path.read_text().strip().splitlines()
    assert len(err) == 1 and "timed out after 0.5 s waiting for 1 subscriber(s): /ehb/truth has 0" in err[0], err

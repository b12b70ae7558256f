"""The recorder and bag repair: real bags written into tmp_path and read back by rosbags and mcap.

The ROS tests run the real nodes (plant, reference, controller in lockstep, and the recorder) as
processes over Fast DDS through :class:`ehb_hil.campaign.processes.Rig`, on a reserved domain, and compare
the bag with what a probe in this process received. Every wait is a condition with a timeout.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from ehb_hil.bag import DEFAULT_TOPICS, BagError
from ehb_hil.bag.repair import main as repair_main
from ehb_hil.bag.repair import repair
from ehb_hil.bag.writer import BagWriter
from ehb_hil.nodes.common import RIG_QOS, TOPIC_DIAGNOSTICS, TOPIC_TRUTH, joint_state, stamp_from_ns
from ehb_hil.nodes.logic.recorder import BACKLOG_WARN
from ehb_hil.bag.run_info import truth_drops
from ehb_hil.wire import header_stamp_ns
from ehb_hil.campaign.processes import NodeSpec, Rig, module_command, probe_context

from support.load import cpu_hogs
from support.probe import Probe, QuietFor

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
GRAPH_TIMEOUT = 30.0
LOCKSTEP_RUN = 2.25  # s: the 2 rad half-sine shortened to 2 s after the 0.25 s lead-in
LOCKSTEP_STEPS = 2250
LOCKSTEP_CONFIG = {"plant": {"run_duration": LOCKSTEP_RUN}, "reference": {"duration": LOCKSTEP_RUN - 0.25}}
EPOCH_2023 = 1_700_000_000_000_000_000  # ns


# --------------------------------------------------------------------------- helpers
def read_rosbags(bag: Path) -> dict[str, list[tuple[int, bytes, Any]]]:
    """topic -> [(log time, raw bytes, rosbags message)] read with rosbags' AnyReader."""
    out: dict[str, list[tuple[int, bytes, Any]]] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        for connection, timestamp, raw in reader.messages():
            out.setdefault(connection.topic, []).append(
                (timestamp, bytes(raw), reader.deserialize(raw, connection.msgtype)))
    return out


def read_mcap(bag: Path) -> dict[str, list[tuple[int, bytes, Any]]]:
    """topic -> [(log time, raw bytes, decoded message)] read with mcap + mcap_ros2's decoder.

    In log-time order, as rosbags reads: a topic with several publishers (/diagnostics) can be
    received by different middleware threads, so its receive times are not always in file order.
    """
    (path,) = bag.glob("*.mcap")
    out: dict[str, list[tuple[int, bytes, Any]]] = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, message.data, decoded))
    return out


def same_floats(a: Any, b: Any) -> bool:
    a, b = list(a), list(b)
    return len(a) == len(b) and all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


def same_joint_state(a: Any, b: Any) -> bool:
    return ((a.header.stamp.sec, a.header.stamp.nanosec) == (b.header.stamp.sec, b.header.stamp.nanosec)
            and list(a.name) == list(b.name) and same_floats(a.position, b.position)
            and same_floats(a.velocity, b.velocity) and same_floats(a.effort, b.effort))


def bag_metadata(bag: Path) -> dict[str, Any]:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def metadata_counts(bag: Path) -> dict[str, int]:
    return {t["topic_metadata"]["name"]: t["message_count"] for t in bag_metadata(bag)["topics_with_message_count"]}


@lru_cache(maxsize=None)
def truth_message(k: int) -> bytes:
    """Raw CDR of a /ehb/truth-like JointState stamped k ms (cached: rclpy leaves junk in CDR padding)."""
    return serialize_message(joint_state(stamp_from_ns(k * 1_000_000), ["driven_gear", "drive_gear"],
                                         [k * 1e-3, -k * 1e-3], [1.0, 2.0], [0.5, float(k)]))


def diagnostics_content(raw: bytes) -> tuple:
    """A serialised DiagnosticArray as comparable values (stamp, and per status its fields)."""
    msg = TYPESTORE.deserialize_cdr(raw, "diagnostic_msgs/msg/DiagnosticArray")
    return ((msg.header.stamp.sec, msg.header.stamp.nanosec),
            tuple((s.name, int(s.level), s.message, tuple((kv.key, kv.value) for kv in s.values))
                  for s in msg.status))


def status_name(raw: bytes) -> str:
    """The first status name of a serialised DiagnosticArray ('' for other messages)."""
    start = raw.find(b"ehb_hil/")
    return raw[start:raw.find(b"\x00", start)].decode() if start >= 0 else ""


def wait_for(condition: Callable[[], bool], timeout: float, what: str, *rigs: Rig) -> None:
    """Poll ``condition`` until it holds (fail after ``timeout`` s, with the rigs' logs)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}\n" + "\n".join(r.describe() for r in rigs))
        time.sleep(0.05)


def recorder_spec(bag: Path, **parameters: Any) -> NodeSpec:
    return NodeSpec("recorder", command=module_command("ehb_hil.nodes.recorder_node"),
                    parameters={"output": str(bag), **parameters})


def matched(rig: Rig, *topics: str, publishers: int = 1) -> Callable[[], bool]:
    """Whether the recorder logged ``publishers`` matched publishers on each topic."""
    def check() -> bool:
        text = rig["recorder"].tail(200)
        return all(f"{t}: {publishers} publisher(s) matched" in text for t in topics)
    return check


def wait_file_quiet(path: Path, quiet: float = 0.6, timeout: float = 10.0) -> None:
    """Until the file stopped growing for ``quiet`` s (the recorder drained its queue and flushed)."""
    deadline = time.monotonic() + timeout
    size, since = -1, time.monotonic()
    while time.monotonic() < deadline:
        now_size = path.stat().st_size
        if now_size != size:
            size, since = now_size, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return
        time.sleep(0.05)


# --------------------------------------------------------------------------- without ROS
def test_writer_bag_reads_back_identically_with_rosbags_and_mcap(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    clock = serialize_message(Clock(clock=stamp_from_ns(1_234_000_000)))
    with BagWriter(bag, flush_period=0.05) as writer:
        truth = writer.add_topic(TOPIC_TRUTH, "sensor_msgs/msg/JointState")
        clk = writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        writer.add_topic(TOPIC_DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray")  # none written
        for k in range(500):
            writer.write(truth, EPOCH_2023 + k * 1000, truth_message(k))
        writer.write(clk, EPOCH_2023 + 10**6, clock)
    meta = bag_metadata(bag)
    assert meta["version"] == 8 and meta["storage_identifier"] == "mcap" and meta["message_count"] == 501
    assert metadata_counts(bag) == {TOPIC_TRUTH: 500, "/clock": 1, TOPIC_DIAGNOSTICS: 0}
    assert meta["starting_time"]["nanoseconds_since_epoch"] == EPOCH_2023
    assert meta["duration"]["nanoseconds"] == 10**6

    ours, theirs = read_rosbags(bag), read_mcap(bag)
    assert [r for _, r, _ in ours[TOPIC_TRUTH]] == [truth_message(k) for k in range(500)]
    assert [r for _, r, _ in theirs[TOPIC_TRUTH]] == [r for _, r, _ in ours[TOPIC_TRUTH]]
    assert all(same_joint_state(a, b) for (_, _, a), (_, _, b) in zip(ours[TOPIC_TRUTH], theirs[TOPIC_TRUTH]))
    assert ours[TOPIC_TRUTH][7][2].effort[1] == 7.0 and theirs["/clock"][0][2].clock.sec == 1
    with open(next(bag.glob("*.mcap")), "rb") as stream:
        reader = make_reader(stream)
        schemas = {s.name: s for s in reader.get_summary().schemas.values()}
        assert schemas["sensor_msgs/msg/JointState"].encoding == "ros2msg"
        assert b"MSG: std_msgs/Header" in schemas["sensor_msgs/msg/JointState"].data
        assert {m.name for m in reader.iter_metadata()} == {"rosbag2"}


@pytest.mark.parametrize("path", ["write", "message_writer"])
def test_writer_mcap_is_byte_for_byte_what_mcaps_own_writer_makes(tmp_path: Path, path: str) -> None:
    """The lean chunk builder writes the records mcap's Writer would, in the same order, for the same input."""
    from mcap.writer import CompressionType, Writer

    from ehb_hil.bag.writer import DEFAULT_CHUNK_SIZE, message_definition

    topics = {TOPIC_TRUTH: "sensor_msgs/msg/JointState", "/clock": "rosgraph_msgs/msg/Clock",
              TOPIC_DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray"}
    # Interleaved topics, one log time out of order, a flush in the middle, a topic without messages.
    messages = [("/clock" if k % 3 == 0 else TOPIC_TRUTH, EPOCH_2023 + k * 1000 - (5000 if k == 77 else 0),
                 truth_message(k) if k % 3 else serialize_message(Clock(clock=stamp_from_ns(k * 10**6))))
                for k in range(3000)]
    bag = tmp_path / "bag"
    writer = BagWriter(bag, flush_period=1e6)
    records = {name: writer.add_topic(name, msgtype) for name, msgtype in topics.items()}
    fast: dict[str, Any] = {}
    for k, (topic, log_time, data) in enumerate(messages):
        if path == "write":
            writer.write(records[topic], log_time, data)
        else:
            if topic not in fast:
                fast[topic] = writer.message_writer(records[topic])
            fast[topic](data, log_time)
        if k == 1700:
            writer.flush()
    writer.close(metadata={"extra": {"a": "1"}})
    ours = next(bag.glob("*.mcap")).read_bytes()

    reference = tmp_path / "reference.mcap"
    with open(reference, "wb") as stream:
        mcap = Writer(stream, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.NONE)
        mcap.start(profile="ros2", library="ehb_hil")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        counts = dict.fromkeys(topics, 0)

        def channel(topic: str) -> int:
            if topic not in channels:
                msgtype = topics[topic]
                if msgtype not in schemas:
                    schemas[msgtype] = mcap.register_schema(msgtype, "ros2msg", message_definition(msgtype)[0].encode())
                channels[topic] = mcap.register_channel(
                    topic, "cdr", schemas[msgtype],
                    {"offered_qos_profiles": "", "topic_type_hash": message_definition(msgtype)[1]})
            return channels[topic]

        for k, (topic, log_time, data) in enumerate(messages):
            mcap.add_message(channel(topic), log_time, data, log_time, counts[topic])
            counts[topic] += 1
            if k == 1700:
                mcap.flush()
        channel(TOPIC_DIAGNOSTICS)
        with open(next(bag.glob("*.mcap")), "rb") as ours_stream:
            rosbag2 = next(m for m in make_reader(ours_stream).iter_metadata() if m.name == "rosbag2")
        mcap.add_metadata("rosbag2", rosbag2.metadata)
        mcap.add_metadata("extra", {"a": "1"})
        mcap.finish()
    assert ours == reference.read_bytes()
    assert metadata_counts(bag) == {TOPIC_TRUTH: 2000, "/clock": 1000, TOPIC_DIAGNOSTICS: 0}
    assert bag_metadata(bag)["starting_time"]["nanoseconds_since_epoch"] == EPOCH_2023


def test_writer_refuses_an_existing_bag_unless_forced(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    with BagWriter(bag) as writer:
        writer.write(writer.add_topic(TOPIC_TRUTH, "sensor_msgs/msg/JointState"), EPOCH_2023, truth_message(0))
    with pytest.raises(BagError, match="already exists"):
        BagWriter(bag)
    assert metadata_counts(bag) == {TOPIC_TRUTH: 1}, "a refused writer must not touch the bag"
    with BagWriter(bag, force=True) as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    assert metadata_counts(bag) == {"/clock": 0}
    with pytest.raises(BagError, match="no message definition"):
        with BagWriter(tmp_path / "other") as writer:
            writer.add_topic("/x", "nonexistent_msgs/msg/Nothing")


def test_repair_recovers_every_flushed_message_of_a_cut_file(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    writer = BagWriter(bag, flush_period=1e3)
    truth = writer.add_topic(TOPIC_TRUTH, "sensor_msgs/msg/JointState")
    for k in range(3000):
        writer.write(truth, EPOCH_2023 + k * 10**6, truth_message(k))
        if k == 1999:
            writer.flush()
    # What a SIGKILL right now leaves: the file as the OS has it (the open chunk is in memory), cut
    # a few bytes further into the middle of a record for good measure.
    path = next(bag.glob("*.mcap"))
    cut = path.read_bytes()
    path.write_bytes(cut[:-3] if len(cut) % 2 else cut[:-5])
    writer._stream.close()  # abandon it

    report = repair(bag)
    assert report.repaired and report.truncated_path == path.with_name(path.name + ".truncated")
    assert report.truncated_path.exists() and report.cut_reason
    recovered = read_rosbags(bag)[TOPIC_TRUTH]
    stamps = [header_stamp_ns(raw) for _, raw, _ in recovered]
    # Everything of complete chunks: at least up to the explicit flush, all in order, none twice.
    assert len(recovered) >= 2000 and stamps == [k * 10**6 for k in range(len(recovered))]
    assert [raw for _, raw, _ in recovered] == [truth_message(k) for k in range(len(recovered))]
    assert report.counts == {TOPIC_TRUTH: len(recovered)} == metadata_counts(bag)
    assert len(read_mcap(bag)[TOPIC_TRUTH]) == len(recovered)

    # Again: the bag is now complete; a repair without --force changes nothing.
    again = repair(bag)
    assert not again.repaired and again.counts == report.counts
    forced = repair(bag, force=True)  # rebuilds from the kept original
    assert forced.repaired and forced.counts == report.counts and report.truncated_path.exists()


def test_repair_command_line_errors_are_one_line_with_status_2(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert repair_main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a bag directory" in err and "Traceback" not in err
    (tmp_path / "empty").mkdir()
    assert repair_main([str(tmp_path / "empty")]) == 2
    assert "expected one .mcap file" in capsys.readouterr().err


def test_truth_drops_finds_gaps() -> None:
    ms = 1_000_000
    assert truth_drops([k * ms for k in range(100)])["gaps"] == 0
    drops = truth_drops([0, ms, 2 * ms, 6 * ms, 7 * ms, 9 * ms])
    assert (drops["gaps"], drops["missing"]) == (2, 4) and drops["period_s"] == pytest.approx(1e-3)
    assert drops["first_gaps"][0] == pytest.approx([0.002, 0.006])


# --------------------------------------------------------------------------- the node's user errors
def test_recorder_refuses_an_existing_output_and_a_missing_one(tmp_path: Path, domain: int) -> None:
    existing = tmp_path / "bag"
    existing.mkdir()
    (existing / "keep").write_text("x")
    with Rig([recorder_spec(existing)], run_dir=tmp_path / "run1", domain_id=domain) as rig:
        code = rig["recorder"].wait(20)
    err = rig["recorder"].tail(5)
    assert code == 2, rig.describe()
    assert "already exists" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert (existing / "keep").exists()
    with Rig([NodeSpec("recorder", command=module_command("ehb_hil.nodes.recorder_node"))],
             run_dir=tmp_path / "run2", domain_id=domain) as rig:
        assert rig["recorder"].wait(20) == 2
    assert "output: required" in rig["recorder"].tail(5)
    with Rig([recorder_spec(tmp_path / "new", force="yes")], run_dir=tmp_path / "run3", domain_id=domain) as rig:
        assert rig["recorder"].wait(20) == 2
    err = rig["recorder"].tail(5)
    assert "force" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------- live rig
def test_lockstep_bag_holds_exactly_what_was_published(tmp_path: Path, domain: int) -> None:
    """Recorder + plant + reference + controller in lockstep, stopped with SIGINT: a complete bag."""
    bag = tmp_path / "bag"
    with probe_context(domain) as context:
        probe = Probe(context, {TOPIC_TRUTH: JointState, TOPIC_DIAGNOSTICS: DiagnosticArray}, raw=True)
        try:
            with Rig([recorder_spec(bag, test_name="lockstep_bag")], run_dir=tmp_path / "rec",
                     domain_id=domain, stop_timeout=5.0) as recording:
                probe.spin_until(lambda: "recording" in recording["recorder"].tail(20), GRAPH_TIMEOUT,
                                 "the recorder's subscriptions", recording)
                with Rig([NodeSpec(n, parameters={**LOCKSTEP_CONFIG.get(n, {}),
                                                  **({"wait_for_recorder": True} if n == "plant" else {})})
                          for n in ("plant", "reference")],
                         run_dir=tmp_path / "rig", domain_id=domain) as rig:
                    probe.spin_until(lambda: len(probe.messages[TOPIC_DIAGNOSTICS]) >= 2
                                     and matched(recording, TOPIC_TRUTH, "/ehb/reference", "/ehb/sensors/hall",
                                                 "/ehb/sensors/push_rod", "/clock")(),
                                     GRAPH_TIMEOUT, "the plant and reference matched by the recorder", rig, recording)
                    rig.start_node(NodeSpec("controller", parameters={"wait_for_recorder": True}))
                    probe.spin_until(lambda: len(probe.messages[TOPIC_TRUTH]) >= LOCKSTEP_STEPS, GRAPH_TIMEOUT + 30,
                                     f"{LOCKSTEP_STEPS} truth samples", rig, recording)
                    cpu = recording["recorder"].cpu_seconds()
                    from ehb_hil.campaign.runner import _wait_until_idle, parameters_captured

                    # Asked from the nodes' parameter services while they live.
                    probe.spin_until(lambda: parameters_captured(bag), GRAPH_TIMEOUT,
                                     "the nodes' parameters in run.yaml", rig, recording)
                    # As the campaign does: the writers live until every process is idle, so a sample the
                    # recorder missed on a loaded machine is repaired (heartbeat) before they exit.

                    _wait_until_idle(recording, timeout=10.0)
                # At SIGINT the recorder writes what the middleware still queues.
                recorder_code = recording["recorder"].stop(signal.SIGINT, 5.0)
        finally:
            probe.close()
    assert recorder_code == 0, recording.describe()
    print(f"\nrecorder CPU {cpu:.2f} s for the whole run; "
          + recording["recorder"].tail(3).splitlines()[-1].split("]: ")[-1])

    ours, theirs = read_rosbags(bag), read_mcap(bag)
    published = [raw for _, raw in probe.messages[TOPIC_TRUTH]]
    recorded = [raw for _, raw, _ in ours[TOPIC_TRUTH]]
    assert recorded == published, "the bag's /ehb/truth must be the exact bytes published"
    stamps = [header_stamp_ns(raw) for raw in recorded]
    assert stamps == [k * 1_000_000 for k in range(LOCKSTEP_STEPS)], "gap-free from 0 to the plant's last step"

    counts = metadata_counts(bag)
    assert set(DEFAULT_TOPICS) <= set(counts)
    assert counts == {t: len(ours.get(t, [])) for t in counts} == {t: len(theirs.get(t, [])) for t in counts}
    assert counts["/ehb/reference"] >= LOCKSTEP_STEPS and counts["/ehb/sensors/hall"] >= LOCKSTEP_STEPS
    # wait_for_recorder: the controller answers sample 0 only once the recorder hears its command and
    # state, so nothing it publishes is lost to discovery.
    assert counts["/ehb/command"] >= LOCKSTEP_STEPS and counts["/ehb/controller/state"] >= LOCKSTEP_STEPS, (
        f"recorder missed controller messages: {counts}")
    assert counts["/clock"] >= LOCKSTEP_STEPS and counts[TOPIC_DIAGNOSTICS] >= 3
    for topic in counts:  # the two readers agree, message by message
        assert [(t, r) for t, r, _ in ours.get(topic, [])] == [(t, r) for t, r, _ in theirs.get(topic, [])], topic
    for topic in ("/ehb/truth", "/ehb/command", "/ehb/sensors/hall", "/ehb/controller/state"):
        assert all(same_joint_state(a, b) for (_, _, a), (_, _, b) in zip(ours[topic], theirs[topic])), topic
    log_times = [t for t, _, _ in ours[TOPIC_TRUTH]]
    assert log_times == sorted(log_times) and abs(log_times[0] * 1e-9 - time.time()) < 300, "receive time"
    # One clock in a lockstep bag: every node stamps /diagnostics with sample time, as every other topic.
    diagnostics = {}
    for _, _, msg in ours[TOPIC_DIAGNOSTICS]:
        for status in msg.status:
            diagnostics.setdefault(status.name, []).append(msg.header.stamp.sec * 1_000_000_000
                                                           + msg.header.stamp.nanosec)
    assert set(diagnostics) == {"ehb_hil/plant", "ehb_hil/reference", "ehb_hil/controller", "ehb_hil/recorder"}
    last_sample = (LOCKSTEP_STEPS - 1) * 1_000_000
    assert all(0 <= ns <= last_sample + 1_000_000 for stamps in diagnostics.values() for ns in stamps), diagnostics

    qos = yaml.safe_load(next(t for t in bag_metadata(bag)["topics_with_message_count"]
                              if t["topic_metadata"]["name"] == TOPIC_TRUTH)["topic_metadata"]["offered_qos_profiles"])
    assert qos[0]["reliability"] == 1 and qos[0]["durability"] == 2, qos  # reliable, volatile (rmw enums)
    with open(next(bag.glob("*.mcap")), "rb") as stream:
        records = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
    assert records["ehb_hil_run"]["test_name"] == "lockstep_bag" and "rosbag2" in records
    assert json.loads(records["ehb_hil_run"]["message_counts"]) == counts
    run = yaml.safe_load((bag / "run.yaml").read_text())
    assert run["status"] == "complete" and run["test_name"] == "lockstep_bag" and run["clock_mode"] == "lockstep"
    assert run["message_counts"] == counts and run["truth_drops"]["gaps"] == 0
    # Everything was written: the progress reached the last truth sample, the backlog stayed small.
    assert run["written_sim_time"] == pytest.approx((LOCKSTEP_STEPS - 1) * 1e-3)
    assert run["backlog"]["max_messages"] > 0 and run["backlog"]["warn_s"] == 0.5
    # The full parameter set each node ran with, read from its parameter services.
    params = run["parameters"]
    assert params["plant"]["J_l"] == 0.52 and params["plant"]["wait_for_recorder"] is True
    assert params["controller"]["controller_type"] == "ftac" and params["controller"]["beta"] == 0.67
    assert params["reference"]["profile"] == "half_sine"
    assert set(params["controller"]) >= {"ftac.gamma.tau2", "nominal.J_m", "observer.load_accel_noise"}
    assert run["truth_drops"]["samples"] == LOCKSTEP_STEPS


def test_sigterm_closes_the_bag_and_discovered_topics_are_recorded(tmp_path: Path, domain: int) -> None:
    bag = tmp_path / "bag"
    with probe_context(domain) as context:
        probe = Probe(context)
        truth = probe.node.create_publisher(JointState, TOPIC_TRUTH, RIG_QOS)
        extra = probe.node.create_publisher(String, "/ehb/extra/note", RIG_QOS)
        try:
            with Rig([recorder_spec(bag)], run_dir=tmp_path / "rec", domain_id=domain,
                     stop_signal=signal.SIGTERM, stop_timeout=5.0) as recording:
                probe.spin_until(lambda: matched(recording, TOPIC_TRUTH, "/ehb/extra/note")(), GRAPH_TIMEOUT,
                                 "the recorder matching /ehb/truth and the discovered /ehb/extra/note", recording)
                for k in range(300):
                    truth.publish(truth_message(k))
                    if k % 100 == 0:
                        extra.publish(String(data=f"note {k}"))
                    probe.executor.spin_once(timeout_sec=0)
                wait_file_quiet(next(bag.glob("*.mcap")))
        finally:
            probe.close()
    assert recording.exit_codes == {"recorder": 0}, recording.describe()
    counts = metadata_counts(bag)
    assert counts[TOPIC_TRUTH] == 300 and counts["/ehb/extra/note"] == 3
    ours = read_rosbags(bag)
    assert [raw for _, raw, _ in ours[TOPIC_TRUTH]] == [truth_message(k) for k in range(300)]
    assert [m.data for _, _, m in read_mcap(bag)["/ehb/extra/note"]] == ["note 0", "note 100", "note 200"]
    assert "300" in recording["recorder"].tail(3, "stdout"), "the counts are printed at the end"


#: Every topic the lockstep rig publishes, with its type: the loss bound holds for each. The plant's
#: and the reference's first, the controller's (and everyone's /diagnostics) after.
PLANT_REFERENCE_TYPES = {TOPIC_TRUTH: JointState, "/ehb/sensors/hall": JointState,
                         "/ehb/sensors/push_rod": JointState, "/ehb/reference": JointTrajectory, "/clock": Clock}
CONTROLLER_TYPES = {"/ehb/command": JointState, "/ehb/controller/state": JointState,
                    TOPIC_DIAGNOSTICS: DiagnosticArray}
#: The recorder's promise in lockstep: a SIGKILL loses at most this much simulated time of any topic.
LOSS_BOUND_NS = 500_000_000


def test_sigkill_at_any_moment_under_load_loses_at_most_the_last_half_second_of_sample_time(
        tmp_path: Path, domain: int) -> None:
    """A busy loop on every core, the recorder killed at a random sample: nothing older than 0.5 s is lost.

    The kill lands at a random point of the run (the seed is printed). Right after it the plant is
    frozen (SIGSTOP), so the newest sample the probe then holds is at or past the plant's position at
    the kill: requiring every message stamped up to 0.5 s before it is stricter than the promise.
    The probe hears a topic only once the recorder has matched its publishers: the start gates count
    subscribers, and a probe heard first would let a node start before the recorder hears it (a
    message never received is not one a SIGKILL lost).
    """
    rng = random.Random()
    seed = rng.randrange(1 << 30)
    kill_after = random.Random(seed).randrange(200, LOCKSTEP_STEPS - 300)
    bag = tmp_path / "bag"
    with probe_context(domain) as context:
        probe = Probe(context, raw=True)
        try:
            with Rig([recorder_spec(bag)], run_dir=tmp_path / "rec", domain_id=domain) as recording:
                probe.spin_until(lambda: "recording" in recording["recorder"].tail(20), GRAPH_TIMEOUT,
                                 "the recorder's subscriptions", recording)
                with Rig([NodeSpec(n, parameters={**LOCKSTEP_CONFIG.get(n, {}),
                                                  **({"wait_for_recorder": True} if n == "plant" else {})})
                          for n in ("plant", "reference")],
                         run_dir=tmp_path / "rig", domain_id=domain) as rig, cpu_hogs() as hogs:
                    probe.spin_until(matched(recording, *PLANT_REFERENCE_TYPES), GRAPH_TIMEOUT,
                                     "the plant and reference matched by the recorder", rig, recording)
                    probe.subscribe(PLANT_REFERENCE_TYPES)
                    rig.start_node(NodeSpec("controller", parameters={"wait_for_recorder": True}))
                    # Four /diagnostics publishers: plant, reference, controller and the recorder itself.
                    probe.spin_until(lambda: matched(recording, "/ehb/command", "/ehb/controller/state")()
                                     and matched(recording, TOPIC_DIAGNOSTICS, publishers=4)(),
                                     GRAPH_TIMEOUT, "the controller matched by the recorder", rig, recording)
                    probe.subscribe(CONTROLLER_TYPES)
                    probe.spin_until(lambda: len(probe.messages[TOPIC_TRUTH]) >= kill_after, GRAPH_TIMEOUT + 60,
                                     f"{kill_after} truth samples", rig, recording)
                    recording["recorder"].send_signal(signal.SIGKILL)
                    rig["plant"].send_signal(signal.SIGSTOP)
                    assert recording["recorder"].wait(10.0) == -signal.SIGKILL
                    for hog in hogs:
                        hog.kill()
                    # Frozen: what is in flight arrives, nothing new is sampled.
                    quiet = QuietFor(probe, 1.0)
                    probe.spin_until(quiet, GRAPH_TIMEOUT, "the probe to hear everything in flight", rig)
                    rig["plant"].send_signal(signal.SIGCONT)
        finally:
            probe.close()
    assert not (bag / "metadata.yaml").exists(), "a killed recorder cannot have written metadata.yaml"
    report = repair(bag)
    assert report.repaired
    recovered = read_rosbags(bag)
    newest = max(header_stamp_ns(raw) for _, raw in probe.messages[TOPIC_TRUTH])
    lost_by_topic = {}
    for topic, heard in probe.messages.items():
        # A DiagnosticArray's CDR padding bytes are not initialised by rclpy: compare its content.
        same = diagnostics_content if topic == TOPIC_DIAGNOSTICS else bytes
        required = [raw for _, raw in heard if header_stamp_ns(raw) <= newest - LOSS_BOUND_NS]
        kept = {same(raw) for _, raw, _ in recovered.get(topic, [])}
        lost_by_topic[topic] = [(header_stamp_ns(raw), status_name(raw)) for raw in required if same(raw) not in kept]
    truth_kept = [header_stamp_ns(raw) for _, raw, _ in recovered[TOPIC_TRUTH]]
    print(f"\nSIGKILL (seed {seed}) after {kill_after} samples, plant frozen at {newest * 1e-9:.3f} s: "
          f"truth recovered to {max(truth_kept) * 1e-9:.3f} s, {(newest - max(truth_kept)) * 1e-9:.3f} s lost")
    assert newest >= (kill_after - 1) * 1_000_000
    assert not any(lost_by_topic.values()), {t: (len(v), v[:3]) for t, v in lost_by_topic.items() if v}
    assert truth_kept == sorted(truth_kept) and len(truth_kept) >= (newest - LOSS_BOUND_NS) // 1_000_000
    assert report.counts == metadata_counts(bag) and report.counts[TOPIC_TRUTH] < LOCKSTEP_STEPS
    assert yaml.safe_load((bag / "run.yaml").read_text())["status"] == "repaired"


def test_realtime_backlog_is_reported_on_diagnostics(tmp_path: Path, domain: int) -> None:
    """A recorder starved of CPU while a realtime plant publishes: it warns, and says how far behind it was.

    ``run.yaml``'s ``backlog`` is checked in the lockstep bag test.
    """
    bag = tmp_path / "bag"
    with probe_context(domain) as context, Probe(context, {TOPIC_DIAGNOSTICS: DiagnosticArray}) as probe:
        with Rig([recorder_spec(bag, clock_mode="realtime")], run_dir=tmp_path / "rec", domain_id=domain) as recording:
            wait_for(lambda: "recording" in recording["recorder"].tail(20), GRAPH_TIMEOUT, "the recorder", recording)
            with Rig([NodeSpec("plant", parameters={"clock_mode": "realtime"})], run_dir=tmp_path / "rig",
                     domain_id=domain) as rig:
                wait_for(matched(recording, TOPIC_TRUTH), GRAPH_TIMEOUT, "the plant matched by the recorder", rig,
                         recording)
                probe.spin_for(0.5)
                # Stalled for 2 s (SIGSTOP: what a recorder preempted, swapped out or starved of CPU
                # sees), then let go: its backlog counts from the messages' stamps, their publish time.
                # (Starving it at nice 19 beside a busy loop left it 0.5-0.9 s behind, sometimes under
                # the 0.5 s the WARN needs: how much it still got depended on the machine.)
                os.kill(recording["recorder"].pid, signal.SIGSTOP)
                try:
                    probe.spin_for(2.0)
                finally:
                    os.kill(recording["recorder"].pid, signal.SIGCONT)

                def warned() -> list[dict[str, str]]:
                    return [{kv.key: kv.value for kv in s.values} for s in probe.reports("ehb_hil/recorder")
                            if s.level == DiagnosticStatus.WARN]

                # The next report (1 s) holds the window's largest backlog.
                probe.spin_until(lambda: bool(warned()), GRAPH_TIMEOUT, "a WARN report of the recorder's backlog",
                                 rig, recording)
                log = recording["recorder"].tail(50)
            recording["recorder"].stop(signal.SIGKILL, 5.0)
    first = warned()[0]
    # How far behind 2 s of starvation puts the recorder depends on the machine;
    # what the report owes is the numbers behind its WARN.
    assert float(first["backlog_s"]) > BACKLOG_WARN and int(first["backlog_messages"]) > 0, first
    assert float(first["max_backlog_s"]) >= float(first["backlog_s"]) - 1e-4 and int(first["backlog_warnings"]) >= 1, first
    stamp = next(a.header.stamp.sec for a in probe.decoded(TOPIC_DIAGNOSTICS)
                 if any(s.name == "ehb_hil/recorder" and s.level == DiagnosticStatus.WARN for s in a.status))
    assert abs(stamp - time.time()) < 300, "realtime: stamped with the node clock (wall time)"
    assert "backlog" in log and "a SIGKILL now would lose them" in log, log

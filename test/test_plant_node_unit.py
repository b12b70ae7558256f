"""In-process checks of the plant and reference nodes: serialised-message templates, the lockstep
data flow against the offline runner, the push-rod dropout and the reference samples.

The nodes are never spun: their callbacks are called directly and their publishers replaced by
recorders, in a private context with discovery off (nothing reaches another run on this machine).
"""

from __future__ import annotations

import math
import random

import pytest

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Duration, Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from ehb_hil.core.build import build_reference, build_rig  # noqa: E402
from ehb_hil.core.offline import run_closed_loop  # noqa: E402
from ehb_hil.params import defaults, merge  # noqa: E402
from ehb_hil.core.sensors import push_rod_to_angle  # noqa: E402
from ehb_hil.nodes.common import RIG_QOS, RawPublisher, StartupError, joint_state, stamp_from_ns  # noqa: E402
from ehb_hil.nodes.controller_node import ControllerNode  # noqa: E402
from ehb_hil.nodes.common import cdr_template as CdrTemplate  # noqa: E402
from ehb_hil.nodes.logic.reference import taylor_sample  # noqa: E402
from ehb_hil.nodes.plant_node import PlantNode  # noqa: E402
from ehb_hil.nodes.reference_node import ReferenceNode  # noqa: E402
from ehb_hil.wire import Rejected as CommandRejected  # noqa: E402
from ehb_hil.wire import clock_from_cdr, command_from_cdr, parse_command  # noqa: E402


class Recorder:
    """Stands in for a publisher: keeps what is published."""

    def __init__(self) -> None:
        self.sent: list = []

    def publish(self, msg) -> None:
        self.sent.append(msg)


@pytest.fixture
def context(monkeypatch):
    # No discovery: these nodes must not be seen by (or see) rig processes of other runs.
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _overrides(**values) -> list[Parameter]:
    return [Parameter(name.replace("__", "."), value=value) for name, value in values.items()]


def _plant(context, **values) -> PlantNode:
    node = PlantNode(context=context, parameter_overrides=_overrides(**values))
    for name in ("_hall_pub", "_push_rod_pub", "_truth_pub", "_diag_pub", "_faults_pub"):
        setattr(node, name, Recorder())
    if hasattr(node, "_clock_pub"):
        node._clock_pub = Recorder()
    return node


def _command(ns: int, u: float) -> bytes:
    return serialize_message(joint_state(stamp_from_ns(ns), ["motor"], [math.nan], effort=[u]))


# --------------------------------------------------------------------------- templates and parsing
def test_joint_state_template_patches_to_the_message_rclpy_would_send():
    msg = joint_state(Time(), ["driven_gear", "drive_gear"], [math.nan] * 2, [math.nan] * 2, [math.nan] * 2)
    slots = [(msg.position, 0), (msg.position, 1), (msg.velocity, 0), (msg.velocity, 1), (msg.effort, 0),
             (msg.effort, 1)]
    template = CdrTemplate(msg, stamps=[msg.header.stamp], slots=slots)
    blank = deserialize_message(template.payload(), JointState)
    assert (blank.header.stamp.sec, blank.header.stamp.nanosec) == (0, 0)
    assert all(math.isnan(v) for v in [*blank.position, *blank.velocity, *blank.effort])
    rng = random.Random(1)
    for _ in range(20):
        values = [rng.uniform(-1e3, 1e3) for _ in slots]
        sec, nanosec = rng.randrange(0, 2**31), rng.randrange(0, 10**9)
        template.set_stamp(sec, nanosec)
        for i, v in enumerate(values):
            template.set(i, v)
        data = template.payload()
        expected = joint_state(Time(sec=sec, nanosec=nanosec), ["driven_gear", "drive_gear"], values[0:2],
                               values[2:4], values[4:6])
        assert len(data) == len(serialize_message(expected))
        got = deserialize_message(data, JointState)
        assert got == expected


def test_template_padding_is_zero_so_equal_values_give_equal_bytes():
    def make() -> CdrTemplate:
        msg = joint_state(Time(), ["push_rod", "pwm_duty"], [math.nan] * 2)
        return CdrTemplate(msg, stamps=[msg.header.stamp], slots=[(msg.position, 0), (msg.position, 1)])

    first, second = make(), make()
    for template in (first, second):
        template.set_stamp(1, 2)
        template.set(0, 1e-3)
        template.set(1, 0.25)
    assert first.payload() == second.payload()
    # header.frame_id "" is length 1 + NUL, then 3 padding bytes before the name count.
    assert first.payload()[4 + 13:4 + 16] == bytes(3)


def test_trajectory_and_clock_templates():
    point = JointTrajectoryPoint(positions=[0.0], velocities=[0.0], accelerations=[0.0], effort=[0.0, 0.0, 0.0],
                                 time_from_start=Duration())
    msg = JointTrajectory(joint_names=["driven_gear"], points=[point])
    template = CdrTemplate(msg, stamps=[msg.header.stamp, point.time_from_start],
                           slots=[(point.positions, 0), (point.velocities, 0), (point.accelerations, 0),
                                  (point.effort, 0), (point.effort, 1), (point.effort, 2)])
    template.set_stamp(12, 345, 0)
    template.set_stamp(6, 789, 1)
    for i in range(6):
        template.set(i, 0.5 + i)
    got = deserialize_message(template.payload(), JointTrajectory)
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (12, 345)
    p = got.points[0]
    assert (p.time_from_start.sec, p.time_from_start.nanosec) == (6, 789)
    assert (list(p.positions), list(p.velocities), list(p.accelerations), list(p.effort)) == \
        ([0.5], [1.5], [2.5], [3.5, 4.5, 5.5])
    assert list(got.joint_names) == ["driven_gear"]

    clock = Clock()
    ctemplate = CdrTemplate(clock, stamps=[clock.clock])
    ctemplate.set_stamp(3, 999_999_999)
    assert deserialize_message(ctemplate.payload(), Clock).clock == Time(sec=3, nanosec=999_999_999)
    assert clock_from_cdr(ctemplate.payload()) == (3, 999_999_999)


@pytest.mark.parametrize("frame_id", ["", "a", "abc", "base_link", "0123456"])
def test_command_from_cdr_reads_stamp_and_first_effort_of_any_layout(frame_id):
    rng = random.Random(len(frame_id))
    for names in ([], ["motor"], ["m", "motor_2", "x"]):
        for n_pos in (0, 1, 3):
            for n_eff in (0, 1, 2):
                msg = JointState(name=names, position=[rng.random() for _ in range(n_pos)],
                                 velocity=[rng.random() for _ in range((n_pos + 1) % 3)],
                                 effort=[rng.uniform(-5, 5) for _ in range(n_eff)])
                msg.header.frame_id = frame_id
                msg.header.stamp = Time(sec=rng.randrange(2**31), nanosec=rng.randrange(10**9))
                sec, nanosec, u = command_from_cdr(serialize_message(msg))
                assert (sec, nanosec) == (msg.header.stamp.sec, msg.header.stamp.nanosec)
                if n_eff:
                    assert u == msg.effort[0]
                else:
                    assert math.isnan(u)


def test_taylor_sample_is_exact_for_a_quartic():
    # x(t) = t^4 at t_k = 1: (1, 4, 12, 24, 24); at 1 + d the expansion is exact.
    d = 3e-4
    got = taylor_sample((1.0, 4.0, 12.0, 24.0, 24.0, 0.0), d, 0.7)
    t = 1.0 + d
    assert got == pytest.approx((t**4, 4 * t**3, 12 * t**2, 24 * t, 24.0, 0.7), rel=1e-13)


# --------------------------------------------------------------------------- plant node
def test_bad_parameter_is_a_startup_error(context):
    with pytest.raises(StartupError, match="integration_rate"):
        PlantNode(context=context, parameter_overrides=_overrides(integration_rate=1500.0))


def test_lockstep_plant_reproduces_the_offline_loop(context):
    config = merge({"reference": {"duration": 0.1}})
    record = run_closed_loop(build_rig(config))
    rig = build_rig(config)  # fresh observer, law and table for the stand-in controller
    rig.observer.reset()
    rig.law.reset()
    steps = len(record.t) - 1
    node = _plant(context, run_duration=steps / 1000.0)
    try:
        node._start_lockstep()
        u_prev = 0.0
        for k in range(steps):
            hall = deserialize_message(node._hall_pub.sent[-1], JointState)
            push_rod = deserialize_message(node._push_rod_pub.sent[-1], JointState)
            ns = hall.header.stamp.sec * 10**9 + hall.header.stamp.nanosec
            assert ns == round(k / 1000 * 1e9)
            assert push_rod.header.stamp == hall.header.stamp
            assert deserialize_message(node._clock_pub.sent[-1], Clock).clock == hall.header.stamp
            assert hall.position[0] == record.hall[k] and push_rod.position[0] == record.push_rod[k]
            x1 = push_rod_to_angle(push_rod.position[0], rig.push_rod_lead)
            x_hat = rig.observer.update(u_prev, hall.position[0], x1)
            u = rig.law.step(k * rig.reference.dt, x_hat, rig.reference.sample(k)[:5])
            node._on_command_lockstep(_command(ns + 1, 0.0))  # another stamp: ignored
            node._on_command_lockstep(_command(ns, u))
            u_prev = u
        assert node._state == "complete" and node._rejected == steps
        truths = [deserialize_message(b, JointState) for b in node._truth_pub.sent]
        assert len(truths) == steps
        for k, truth in enumerate(truths):
            assert list(truth.name) == ["driven_gear", "drive_gear"]
            assert (truth.position[0], truth.velocity[0], truth.position[1], truth.velocity[1]) == \
                tuple(record.x[k])
            assert truth.effort[0] == record.transmitted[k] and truth.effort[1] == record.u[k]
    finally:
        node.destroy_node()


def test_plant_reference_and_controller_nodes_reproduce_the_offline_loop_bit_for_bit(context):
    """The three lockstep nodes wired by hand (no middleware): every message equals the offline run's values."""
    config = merge({"reference": {"duration": 0.1}})
    record = run_closed_loop(build_rig(config))
    steps = len(record.t) - 1
    plant = _plant(context, run_duration=steps / 1000.0)
    reference = ReferenceNode(context=context, parameter_overrides=_overrides(duration=0.1))
    reference._publisher, reference._diag_pub = Recorder(), Recorder()
    controller = ControllerNode(context=context)
    controller._command_pub, controller._state_pub, controller._diag_pub = Recorder(), Recorder(), Recorder()
    try:
        plant._start_lockstep()
        for k in range(steps):
            reference._on_clock(plant._clock_pub.sent[-1])
            controller._on_hall_lockstep(plant._hall_pub.sent[-1])
            controller._on_rod_lockstep(plant._push_rod_pub.sent[-1])
            controller._on_ref_lockstep(reference._publisher.sent[-1])
            assert len(controller._command_pub.sent) == k + 1
            plant._on_command_lockstep(controller._command_pub.sent[-1])
        assert plant._state == "complete" and plant._rejected == 0
        labels = list(controller._law.telemetry_labels)
        for k, (command, state) in enumerate(zip(controller._command_pub.sent, controller._state_pub.sent)):
            command, state = deserialize_message(command, JointState), deserialize_message(state, JointState)
            assert command.header.stamp == state.header.stamp == stamp_from_ns(round(k * 1e6))
            assert list(command.name) == ["motor"] and command.effort[0] == record.u[k]
            assert math.isnan(command.position[0]) and math.isnan(command.velocity[0])
            assert list(state.name) == ["x1_hat", "x2_hat", "x3_hat", "x4_hat"] + labels
            assert list(state.position) == list(record.x_hat[k]) + list(record.telemetry[k])
            assert len(state.velocity) == len(state.effort) == len(labels) + 4
        for k, truth in enumerate(plant._truth_pub.sent):
            truth = deserialize_message(truth, JointState)
            assert (truth.position[0], truth.velocity[0], truth.position[1], truth.velocity[1]) == \
                tuple(record.x[k])
            assert truth.effort[1] == record.u[k]
        # A resend of an answered sample gets the same command bytes again.
        controller._on_hall_lockstep(plant._hall_pub.sent[-1])
        assert controller._command_pub.sent[-1] == controller._command_pub.sent[-2]
    finally:
        for node in (plant, reference, controller):
            node.destroy_node()


def test_raw_publisher_publishes_the_bytes_and_forwards_the_rest(context):
    node = rclpy.create_node("raw_publisher_test", context=context)
    try:
        got = []
        node.create_subscription(Clock, "/raw_publisher_test", got.append, RIG_QOS, raw=True)
        publisher = RawPublisher(node.create_publisher(Clock, "/raw_publisher_test", RIG_QOS))
        assert publisher.get_subscription_count() == 1 and publisher.topic_name == "/raw_publisher_test"
        data = serialize_message(Clock(clock=Time(sec=4, nanosec=5)))
        publisher.publish(data)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        for _ in range(50):
            if got:
                break
            executor.spin_once(timeout_sec=0.1)
        assert got == [data]
    finally:
        node.destroy_node()


def test_resend_republishes_the_cached_sample_and_nonfinite_torque_is_zero(context):
    node = _plant(context, lockstep_resend_period=0.001)
    try:
        node._start_lockstep()
        first = (node._clock_pub.sent[-1], node._hall_pub.sent[-1], node._push_rod_pub.sent[-1])
        node._last_publish -= 1.0
        node._on_poll_lockstep()
        assert node._resends == 1
        assert (node._clock_pub.sent[-1], node._hall_pub.sent[-1], node._push_rod_pub.sent[-1]) == first
        node._on_command_lockstep(_command(0, math.nan))
        truth = deserialize_message(node._truth_pub.sent[-1], JointState)
        assert truth.effort[1] == 0.0 and node._nonfinite == 1 and node._k == 1
    finally:
        node.destroy_node()


def test_push_rod_dropout_skips_messages_but_keeps_the_noise_sequence(context):
    plain = _plant(context)
    faulty = _plant(context, fault__push_rod_dropout_start=0.005, fault__push_rod_dropout_end=0.008)
    try:
        for node in (plain, faulty):
            node._start_lockstep()
            for k in range(12):
                node._on_command_lockstep(_command(k * 1_000_000, 1.0))
        stamps = [deserialize_message(b, JointState).header.stamp.nanosec // 1_000_000
                  for b in faulty._push_rod_pub.sent]
        assert stamps == [0, 1, 2, 3, 4, 8, 9, 10, 11, 12]
        assert faulty._dropped == 3
        assert faulty._truth_pub.sent == plain._truth_pub.sent
        kept = [b for b in plain._push_rod_pub.sent
                if not 5 <= deserialize_message(b, JointState).header.stamp.nanosec // 1_000_000 < 8]
        assert kept == faulty._push_rod_pub.sent
        # Settable while running: end the dropout at once.
        faulty.set_parameters(_overrides(fault__push_rod_dropout_start=-1.0))
        assert not faulty._dropout(0.006)
        assert not faulty.set_parameters(_overrides(run_duration=1.0))[0].successful
    finally:
        plain.destroy_node()
        faulty.destroy_node()


def malformed_commands(ns: int) -> dict[str, tuple[bytes, str]]:
    """name -> (wire bytes, the reason the plant must give) of commands a broken publisher could send."""
    good = _command(ns, 1.0)
    def state(**fields) -> bytes:
        msg = joint_state(stamp_from_ns(ns), ["motor"], [math.nan], effort=[1.0])
        for key, value in fields.items():
            setattr(msg, key, value)
        return serialize_message(msg)
    return {
        "empty": (b"", "decode"),
        "header only": (good[:4], "decode"),
        "truncated": (good[: len(good) - 5], "decode"),
        "garbage": (bytes(random.Random(7).randrange(256) for _ in range(64)), "decode"),
        "not classic CDR": (b"\x00\x07" + good[2:], "decode"),
        "garbage after a CDR header": (good[:4] + bytes(random.Random(8).randrange(256) for _ in range(64)), "decode"),
        "huge length": (good[:12] + b"\xff\xff\xff\x7f" + good[16:], "decode"),
        "no effort": (state(effort=[]), "length"),
        "two efforts": (state(effort=[1.0, 2.0]), "length"),
        "three positions": (state(position=[0.0, 0.0, 0.0]), "length"),
        "wrong joint": (state(name=["drive_gear"]), "joint_name"),
        "two joints": (state(name=["motor", "motor"], effort=[1.0, 1.0]), "joint_name"),
        "no joint": (state(name=[]), "joint_name"),
        "huge": (_command(ns, 2e6), "huge"),
    }


def test_parse_command_rejects_malformed_commands_by_reason():
    assert parse_command(_command(5, -3.0)) == (0, 5, -3.0)
    assert math.isnan(parse_command(_command(5, math.nan))[2])  # non-finite: the caller's 0 N·m
    for name, (data, reason) in malformed_commands(1_000_000).items():
        with pytest.raises(CommandRejected) as info:
            parse_command(data)
        assert info.value.reason == reason, name
    rng = random.Random(3)
    good = _command(1_000_000, 1.0)
    for _ in range(2000):  # random corruption of a good command: rejected or parsed, never another error
        data = bytearray(good)
        for _ in range(rng.randrange(1, 4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        try:
            parse_command(bytes(data[: rng.randrange(len(data) + 1)]))
        except CommandRejected:
            pass


def test_malformed_commands_are_counted_and_never_applied(context):
    node = _plant(context)
    try:
        node._start_lockstep()
        for name, (data, reason) in malformed_commands(0).items():
            before = node._rejected_by[reason]
            node._on_command_lockstep(data)
            assert node._rejected_by[reason] == before + 1, name
        # The huge one answered sample 0 with 0 N·m; the rest answered nothing.
        assert node._k == 1 and deserialize_message(node._truth_pub.sent[-1], JointState).effort[1] == 0.0
        node._on_command_lockstep(_command(0, 1.0))            # sample 0 again: backwards
        node._on_command_lockstep(_command(5_000_000, 1.0))    # a future sample
        assert node._rejected_by["stamp_old"] == 1 and node._rejected_by["stamp_mismatch"] == 1
        node._on_command_lockstep(_command(1_000_000, 1.0))
        assert node._k == 2 and node._rejected == len(malformed_commands(0)) + 2
        node._publish_diagnostics()
        values = {kv.key: kv.value for kv in node._diag_pub.sent[-1].status[0].values}
        assert values["commands_rejected_decode"] == "7" and values["commands_rejected_huge"] == "1"
        assert values["commands_rejected_joint_name"] == "3" and values["commands_rejected_length"] == "3"
    finally:
        node.destroy_node()


def fault_messages(node) -> list[tuple[int, dict[str, tuple[int, str, dict[str, str]]]]]:
    """(stamp ns, kind -> (level, message, values)) of each /ehb/faults message."""
    out = []
    for array in node._faults_pub.sent:
        out.append((array.header.stamp.sec * 10**9 + array.header.stamp.nanosec,
                    {s.name.removeprefix("ehb_hil/fault/"): (s.level[0], s.message, {kv.key: kv.value for kv in s.values})
                     for s in array.status}))
    return out


def test_lockstep_faults_are_published_at_their_edges_and_applied(context):
    node = _plant(context, fault__hall_dropout_start=0.003, fault__hall_dropout_end=0.005,
                  fault__command_loss_start=0.006, fault__command_loss_end=0.007,
                  fault__hall_freeze_start=0.008)
    try:
        node._start_lockstep()
        for k in range(10):
            node._on_command_lockstep(_command(k * 1_000_000, 1.0))
        messages = fault_messages(node)
        # At start-up and each edge, and at each sample the Hall dropout holds back (4): the
        # controller knows that sample will not come.
        assert [stamp // 1_000_000 for stamp, _ in messages] == [0, 3, 4, 5, 6, 7, 8]
        assert messages[2][1]["hall_dropout"][1] == "active"
        del messages[2]
        assert all(set(kinds) == {"hall_dropout", "command_loss", "hall_freeze"} for _, kinds in messages)
        level, text, values = messages[1][1]["hall_dropout"]
        assert (level, text, values["active"], values["start"], values["end"]) == (1, "active", "true", "0.003", "0.005")
        assert messages[2][1]["hall_dropout"][:2] == (0, "inactive") and messages[0][1]["hall_freeze"][0] == 0
        hall_stamps = [deserialize_message(b, JointState).header.stamp.nanosec // 1_000_000
                       for b in node._hall_pub.sent]
        assert hall_stamps == [0, 1, 2, 5, 6, 7, 8, 9, 10]
        truths = [deserialize_message(b, JointState) for b in node._truth_pub.sent]
        assert [t.effort[1] for t in truths] == [1.0] * 6 + [0.0] + [1.0] * 3
        assert node._faults.commands_lost == 1
        frozen = [deserialize_message(b, JointState).position[0] for b in node._hall_pub.sent[-3:]]
        assert frozen == [frozen[0]] * 3
        # A run-time change: published at once (stamp of the current sample), effective from the next.
        assert node.set_parameters(_overrides(fault__pwm_stuck_start=0.0, fault__pwm_stuck_duty=0.25))[0].successful
        stamp, kinds = fault_messages(node)[-1]
        assert stamp == 10_000_000 and kinds["pwm_stuck"][2]["fault.pwm_stuck_duty"] == "0.25"
        assert kinds["pwm_stuck"][1] == "inactive"
        node._on_command_lockstep(_command(10_000_000, 1.0))
        assert fault_messages(node)[-1][1]["pwm_stuck"][1] == "active"
        assert deserialize_message(node._push_rod_pub.sent[-1], JointState).position[1] == round(0.25 * 4095) / 4095
        bad = node.set_parameters(_overrides(fault__pwm_stuck_duty=2.0))[0]
        assert not bad.successful and "fault.pwm_stuck_duty" in bad.reason
    finally:
        node.destroy_node()


def test_controller_computes_a_declared_dropout_at_once_and_waits_for_a_late_sample(context):
    """Lockstep: a sample the plant declared dropped is computed without it, with no resend; one that
    is only late (no declaration) is waited for, whatever the resends, so the load cannot change the run."""
    plant = _plant(context, run_duration=0.008, fault__hall_dropout_start=0.003, fault__hall_dropout_end=0.005)
    reference = ReferenceNode(context=context)
    reference._publisher, reference._diag_pub = Recorder(), Recorder()
    controller = ControllerNode(context=context)
    controller._command_pub, controller._state_pub, controller._diag_pub = Recorder(), Recorder(), Recorder()
    try:
        plant._start_lockstep()
        for k in range(8):
            faults = [m for m in plant._faults_pub.sent if m.header.stamp.nanosec == k * 1_000_000]
            hall = [b for b in plant._hall_pub.sent if deserialize_message(b, JointState).header.stamp.nanosec
                    == k * 1_000_000]
            reference._on_clock(plant._clock_pub.sent[-1])
            controller._on_rod_lockstep(plant._push_rod_pub.sent[-1])
            controller._on_ref_lockstep(reference._publisher.sent[-1])
            if k in (3, 4):
                assert not hall and faults, k  # dropped, and declared
                assert len(controller._command_pub.sent) == k, "answered before the declaration arrived"
                for _ in range(5):  # resends of the reference alone do not make it give the sample up
                    controller._on_ref_lockstep(reference._publisher.sent[-1])
                assert len(controller._command_pub.sent) == k
                controller._on_faults_lockstep(faults[-1])
            else:
                assert hall
                controller._on_hall_lockstep(hall[0])
            assert len(controller._command_pub.sent) == k + 1, k
            plant._on_command_lockstep(controller._command_pub.sent[-1])
        assert plant._state == "complete" and plant._resends == 0
        assert controller._missing_samples == 2
    finally:
        for node in (plant, reference, controller):
            node.destroy_node()


# --------------------------------------------------------------------------- reference node
def test_reference_answers_clock_with_table_rows_evaluations_and_held_end(context):
    node = ReferenceNode(context=context)
    node._publisher = Recorder()
    node._diag_pub = Recorder()
    try:
        ref = build_reference(defaults("reference"))
        table = ref.table(1e-3)

        def answer(ns: int) -> JointTrajectory:
            node._on_clock(serialize_message(Clock(clock=stamp_from_ns(ns))))
            return deserialize_message(node._publisher.sent[-1], JointTrajectory)

        def values(msg: JointTrajectory) -> tuple:
            p = msg.points[0]
            return (p.positions[0], p.velocities[0], p.accelerations[0], *p.effort)

        for k in (0, 1, 250, 1234):
            msg = answer(round(k / 1000 * 1e9))
            assert values(msg) == table.sample(k)
            assert msg.header.stamp == stamp_from_ns(round(k / 1000 * 1e9))
            assert msg.points[0].time_from_start == Duration(sec=msg.header.stamp.sec,
                                                             nanosec=msg.header.stamp.nanosec)
        xd, r = ref.evaluate(0.3004)
        assert values(answer(300_400_000)) == pytest.approx((*xd, r), rel=1e-12, abs=1e-12)
        assert node._off_grid == 1
        assert values(answer(100 * 10**9)) == table.sample(len(table) - 1)
        assert node._held == 1
    finally:
        node.destroy_node()


def test_realtime_tick_steps_by_elapsed_time_and_zeroes_a_stale_command(context):
    node = _plant(context, clock_mode="realtime", command_timeout=0.005)
    node._tick_timer.cancel()
    now = {"ns": 0}
    node._now_ns = lambda: now["ns"]
    try:
        def tick(ms: float) -> JointState:
            now["ns"] = round(ms * 1e6)
            node._on_tick()
            return deserialize_message(node._truth_pub.sent[-1], JointState)

        def command(ms: float, u: float) -> None:
            now["ns"] = round(ms * 1e6)
            node._on_command_realtime(_command(0, u))

        assert tick(0.0).effort[1] == 0.0 and node._timeout_ticks == 0  # no command yet: not a timeout
        command(0.5, 5.0)
        truth = tick(1.0)
        assert truth.effort[1] == 5.0 and truth.header.stamp == stamp_from_ns(1_000_000)
        assert node._plant.t == pytest.approx(0.001)
        assert tick(2.0).effort[1] == 5.0
        assert node._plant.applied_torque == 5.0  # held from 1 ms to 2 ms
        assert tick(30.0).effort[1] == 0.0  # a stall: at most 10 periods stepped, the command is stale
        assert node._plant.t == pytest.approx(0.012)
        assert node._timeout_ticks == 1 and node._timed_out
        assert node._diag_pub.sent[-1].status[0].level == DiagnosticStatus.ERROR  # published at once
        command(31.0, math.inf)
        assert tick(32.0).effort[1] == 0.0 and node._nonfinite == 1 and not node._timed_out
        assert len(node._hall_pub.sent) == 5 == len(node._push_rod_pub.sent)
    finally:
        node.destroy_node()


def test_missed_periods_count_on_the_first_ticks_grid() -> None:
    import numpy as np

    from ehb_hil.nodes.logic.stats import missed_periods

    rng = np.random.default_rng(3)
    period = 1_000_000  # ns
    grid = np.arange(5000)
    kept = grid[rng.random(grid.size) >= 0.3]  # 30 % of the ticks skipped
    # Each tick late by up to 0.4 periods: interval-by-interval rounding would drift, the grid does not.
    ticks = kept * period + rng.uniform(0.0, 0.4 * period, kept.size).astype(np.int64)
    assert missed_periods(None, None, period, 0) == 0
    assert missed_periods(int(ticks[0]), int(ticks[0]), period, 1) == 0
    missed = missed_periods(int(ticks[0]), int(ticks[-1]), period, kept.size)
    assert missed == (kept[-1] - kept[0] + 1) - kept.size

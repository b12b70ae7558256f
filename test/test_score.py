"""Reading, scoring, figures, report and compare of rig bags (ehb_hil.bag.reader/score/figures/report).

Every test writes real rosbag2 (MCAP) bags into tmp_path with ehb_hil.bag.synth from short offline
runs and reads them back.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from ehb_hil.bag import BagError
from ehb_hil.bag.compare import compare
from ehb_hil.bag.compare import main as compare_main
from ehb_hil.bag.plots import recorded_plant, run_figures, true_estimate_values
from ehb_hil.bag.reader import decode_joint_states, decode_trajectories, read_benchmark, read_run
from ehb_hil.bag.report import render_report
from ehb_hil.bag.score import Thresholds, load_thresholds, score_run
from ehb_hil.bag.score import main as score_main
from ehb_hil.bag.synth import TOPIC_TYPES, write_run_bag
from ehb_hil.params import load_rig_config
from ehb_hil.core.build import build_rig
from ehb_hil.core.metrics import METRIC_NAMES
from ehb_hil.core.offline import RunRecord, run_closed_loop

DURATION = 0.5  # s of profile after the 0.25 s lead-in: 751 samples, ~0.1 s of closed loop


def _run(amplitude: float = 2.0, duration: float = DURATION) -> tuple[RunRecord, dict]:
    config = load_rig_config(extra={"reference": {"amplitude": amplitude, "duration": duration}})
    return run_closed_loop(build_rig(config)), config


@pytest.fixture(scope="module")
def run2() -> tuple[RunRecord, dict]:
    return _run(2.0)


@pytest.fixture(scope="module")
def bag2(run2, tmp_path_factory) -> Path:
    record, config = run2
    path = tmp_path_factory.mktemp("bags") / "half_sine_2"
    write_run_bag(record, path, test_name="half_sine_2", config=config,
                  diagnostics={"ehb_hil/controller": {"overruns": 3, "latency_ms_median": 0.25,
                                                      "latency_ms_max": 1.5, "compute_us_max": 420.0},
                               "ehb_hil/plant": {"rejected_commands": 0}})
    return path


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _raw(path: Path, topic: str | None = None) -> list[tuple[str, str, int, bytes]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([path], default_typestore=_typestore()) as reader:
        return [(c.topic, c.msgtype, ts, bytes(d)) for c, ts, d in reader.messages()
                if topic is None or c.topic == topic]


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


# ------------------------------------------------------------------------------------ the bag
def test_synthetic_bag_follows_the_topics_table(bag2, run2):
    record, _ = run2
    meta = yaml.safe_load((bag2 / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 8 and meta["storage_identifier"] == "mcap"
    topics = {t["topic_metadata"]["name"]: (t["topic_metadata"]["type"], t["message_count"])
              for t in meta["topics_with_message_count"]}
    n = record.t.size
    for topic, msgtype in TOPIC_TYPES.items():
        assert topics[topic][0] == msgtype
        assert topics[topic][1] == (1 if topic == "/diagnostics" else n)
    store = _typestore()
    messages = _raw(bag2)
    for topic, msgtype, log_ns, data in messages:
        msg = store.deserialize_cdr(data, msgtype)
        assert _stamp_ns(msg) == log_ns  # log time = header stamp = sample time
        if msgtype == "sensor_msgs/msg/JointState":
            assert len(msg.position) == len(msg.velocity) == len(msg.effort) == len(msg.name) > 0
    by_topic = {}
    for topic, msgtype, _, data in messages:
        by_topic.setdefault(topic, []).append(store.deserialize_cdr(data, msgtype))
    k = 300
    truth = by_topic["/ehb/truth"][k]
    assert list(truth.name) == ["driven_gear", "drive_gear"]
    assert list(truth.position) == [record.x[k, 0], record.x[k, 2]]
    assert list(truth.velocity) == [record.x[k, 1], record.x[k, 3]]
    assert list(truth.effort) == [record.transmitted[k], record.u[k]]
    push = by_topic["/ehb/sensors/push_rod"][k]
    assert list(push.name) == ["push_rod", "pwm_duty"] and push.position[0] == record.push_rod[k]
    assert math.isnan(push.velocity[0])  # not measured: NaN, never empty
    command = by_topic["/ehb/command"][k]
    assert command.effort[0] == record.u[k] and math.isnan(command.position[0])
    point = by_topic["/ehb/reference"][k].points[0]
    assert list(point.effort) == [record.xd[k, 3], record.xd[k, 4], record.r[k]]
    assert point.positions[0] == record.xd[k, 0]
    state = by_topic["/ehb/controller/state"][k]
    assert list(state.name[:5]) == ["x1_hat", "x2_hat", "x3_hat", "x4_hat", "z1"]
    assert len(state.name) == 4 + len(record.telemetry_labels)
    run_meta = yaml.safe_load((bag2 / "run.yaml").read_text())
    assert run_meta["test_name"] == "half_sine_2" and run_meta["profile_start"] == record.profile_start


# ------------------------------------------------------------------------------------ decoding
def test_decoding_matches_rosbags_deserialize(bag2):
    store = _typestore()
    for topic, msgtype in TOPIC_TYPES.items():
        if topic == "/diagnostics":
            continue
        raw = _raw(bag2, topic)
        messages = [store.deserialize_cdr(d, msgtype) for _, _, _, d in raw]
        if msgtype == "sensor_msgs/msg/JointState":
            stamps, arrays, names = decode_joint_states([d for *_, d in raw])
            expected = [np.array([getattr(m, f) for m in messages]) for f in ("position", "velocity", "effort")]
            assert names == tuple(messages[0].name)
        else:
            stamps, arrays, names = decode_trajectories([d for *_, d in raw])
            expected = [np.array([getattr(m.points[0], f) for m in messages])
                        for f in ("positions", "velocities", "accelerations", "effort")]
        assert np.array_equal(stamps, [_stamp_ns(m) for m in messages])
        for got, want in zip(arrays, expected):
            assert got.shape == want.shape
            assert np.array_equal(got, want, equal_nan=True)


def test_decoding_of_mixed_layouts_matches_rosbags():
    """Messages of one topic with other names, lengths and frame ids: grouped or decoded one by one."""
    store = _typestore()
    types = store.types
    JointState, Header, Time = (types[n] for n in ("sensor_msgs/msg/JointState", "std_msgs/msg/Header",
                                                   "builtin_interfaces/msg/Time"))
    rng = np.random.default_rng(1)
    raw = []
    for i in range(40):
        k = 1 + i % 3
        msg = JointState(header=Header(stamp=Time(sec=i, nanosec=7 * i), frame_id="f" * (i % 5)),
                         name=[f"j{j}" * (1 + i % 2) for j in range(k)],
                         position=rng.normal(size=k), velocity=rng.normal(size=k), effort=rng.normal(size=k))
        raw.append(bytes(store.serialize_cdr(msg, JointState.__msgtype__)))
    stamps, arrays, names = decode_joint_states(raw)
    assert np.array_equal(stamps, [i * 1_000_000_000 + 7 * i for i in range(40)])
    for i, data in enumerate(raw):
        msg = store.deserialize_cdr(data, JointState.__msgtype__)
        for got, field in zip(arrays, ("position", "velocity", "effort")):
            want = getattr(msg, field)
            assert got.shape == (40, 3)  # NaN-padded to the longest
            assert np.array_equal(got[i, :want.size], want)
            assert np.all(np.isnan(got[i, want.size:]))
    assert names == ("j0",)  # the first message's


def test_read_run_returns_the_record_signals(bag2, run2):
    record, _ = run2
    data = read_run(bag2)
    assert np.allclose(data.t, record.t, rtol=0, atol=1e-12)
    for got, want in ((data.x1, record.x[:, 0]), (data.x2, record.x[:, 1]), (data.x3, record.x[:, 2]),
                      (data.x4, record.x[:, 3]), (data.D, record.transmitted), (data.u_applied, record.u),
                      (data.u_command, record.u), (data.hall, record.hall), (data.push_rod, record.push_rod),
                      (data.x_d, record.xd[:, 0]), (data.x_d4, record.xd[:, 4]), (data.r, record.r),
                      (data.state["x3_hat"], record.x_hat[:, 2]),
                      (data.state["est_D12"], record.telemetry[:, record.telemetry_labels.index("est_D12")])):
        assert np.array_equal(got, want)
    assert np.all(np.isnan(data.duty))
    assert data.diagnostics["ehb_hil/controller"][0].number("overruns") == 3.0
    assert data.message_counts["/ehb/truth"] == record.t.size


# ------------------------------------------------------------------------------------ scoring
def test_score_equals_compute_metrics_on_the_offline_record(bag2, run2):
    record, _ = run2
    score = score_run(read_run(bag2))
    expected = record.metrics()
    for key in ("true", "measured"):
        assert list(score["metrics"][key]) == list(METRIC_NAMES)
        for name in METRIC_NAMES:
            got, want = score["metrics"][key][name], expected[key][name]
            if isinstance(want, float):
                assert got == pytest.approx(want, abs=1e-12, rel=0)
            else:
                assert got == want
    assert score["passed"] and score["amplitude"] == pytest.approx(float(np.max(record.r)))
    timing = score["timing"]
    assert timing["rate_hz"] == pytest.approx(1000.0) and timing["dropped_samples"] == 0
    assert timing["overruns"] == 3.0 and timing["latency_ms_max"] == 1.5
    assert all(count == 0 for count in timing["missing_by_topic"].values())


def test_dropped_samples_and_missing_topics_are_counted(run2, tmp_path):
    record, _ = run2
    keep = np.ones(record.t.size, dtype=bool)
    keep[[100, 101, 102, 400]] = False
    fields = {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}
    cut = RunRecord(**{name: value[keep] if isinstance(value, np.ndarray) else value
                       for name, value in fields.items()})
    write_run_bag(cut, tmp_path / "gappy")
    score = score_run(read_run(tmp_path / "gappy"), thresholds={"max_dropped_samples": 2})
    assert score["timing"]["dropped_samples"] == 4
    assert score["timing"]["period_ms_max"] == pytest.approx(4.0)
    assert not score["passed"]
    assert [c["name"] for c in score["checks"] if not c["passed"]] == ["dropped_samples"]


def test_thresholds_by_amplitude_keyword_and_file(bag2, tmp_path, capsys):
    data = read_run(bag2)
    e = score_run(data)["metrics"]["true"]["max_abs_e_ideal"]
    assert Thresholds().e_ideal_limit(2.0) == 0.1 and Thresholds().e_ideal_limit(2.5) == 0.2
    tight = score_run(data, thresholds={"e_ideal_small": e / 2})
    assert not tight["passed"]
    file = tmp_path / "t.yaml"
    file.write_text(yaml.safe_dump({"e_ideal_small": e * 2, "limits": {"max_abs_z1": 1e-9}}))
    assert load_thresholds(file).limits == {"max_abs_z1": 1e-9}
    assert score_main([str(bag2), "--thresholds", str(file)]) == 1  # max_abs_z1 fails
    out = capsys.readouterr().out
    assert "check max_abs_z1" in out and "FAILED" in out
    file.write_text("e_ideal_smal: 0.1\n")
    assert score_main([str(bag2), "--thresholds", str(file)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "unknown threshold 'e_ideal_smal'" in err


def test_score_main_json_report_and_plots(bag2, tmp_path, capsys):
    report = tmp_path / "out" / "report.md"
    assert score_main([str(bag2), "--json", "--plots", str(tmp_path / "plots"), "--report", str(report)]) == 0
    score = json.loads(capsys.readouterr().out)
    assert score["passed"] and set(score["metrics"]) == {"true", "measured"}
    text = report.read_text()
    assert "# half_sine_2: PASS" in text and "| max_abs_e_ideal | rad |" in text
    for name in ("tracking", "errors", "estimates", "torque"):
        link = f"../plots/{name}.png"
        assert link in text and (report.parent / link).is_file()


# ------------------------------------------------------------------------------------ figures
def _assert_real_png(path: Path) -> None:
    from matplotlib.image import imread

    assert path.stat().st_size > 5_000
    pixels = imread(path)
    assert pixels.ndim == 3 and float(np.var(pixels[..., :3])) > 1e-3  # not a blank canvas


def test_run_figures_are_non_empty(bag2, tmp_path):
    data = read_run(bag2)
    written = run_figures(data, tmp_path / "figs", score=score_run(data))
    assert set(written) == {"tracking", "errors", "estimates", "torque"}
    for path in written.values():
        _assert_real_png(path)


def test_true_estimate_values_cover_the_estimate_columns(bag2):
    data = read_run(bag2)
    truth = true_estimate_values()
    estimates = {name for name in data.state if name.startswith("est_")}
    assert len(estimates) == 17 and estimates == set(truth)
    assert truth["est_a21"] == truth["est_a2"]


def test_the_estimates_figure_draws_the_recorded_plant_not_table_1(tmp_path):
    plant = {"J_m": 0.252, "k_d": 0.396, "J_l": 0.416}
    config = load_rig_config(extra={"reference": {"duration": DURATION}, "plant": plant})
    path = tmp_path / "off_nominal"
    write_run_bag(run_closed_loop(build_rig(config)), path, test_name="off_nominal", config=config)
    recorded = recorded_plant(read_run(path))
    assert recorded is not None and (recorded.J_m, recorded.k_d, recorded.J_l) == (0.252, 0.396, 0.416)
    truth = true_estimate_values(recorded)
    assert truth["est_tau2"] == 0.252 and truth["est_a1"] == pytest.approx(20 * 0.396 / 0.416)
    assert truth != true_estimate_values()


def test_render_report_marks_a_failure(bag2):
    score = score_run(read_run(bag2), thresholds={"limits": {"rms_u": 1.0}})
    text = render_report(score)
    assert text.startswith("# half_sine_2: FAIL") and "| rms_u | " in text and "**FAIL**" in text


def test_compare_writes_its_table(bag2, tmp_path, capsys):
    record, config = _run(4.0, duration=0.3)
    other = write_run_bag(record, tmp_path / "half_sine_4", test_name="half_sine_4", config=config)
    out = tmp_path / "cmp"
    assert compare_main([str(bag2), str(other), "--out", str(out)]) == 0
    assert "| half_sine_2 | PASS |" in capsys.readouterr().out
    table = json.loads((out / "compare.json").read_text())
    assert [row["label"] for row in table["runs"]] == ["half_sine_2", "half_sine_4"]
    assert table["runs"][1]["max_abs_e_ideal"] == pytest.approx(record.metrics()["true"]["max_abs_e_ideal"])
    assert table["runs"][1]["amplitude"] > table["runs"][0]["amplitude"]
    md = (out / "compare.md").read_text()
    assert md.count("\n| half_sine_") == 2
    for name in ("compare_z1.png", "compare_x1.png"):
        _assert_real_png(out / name)
    result = compare([bag2, bag2], tmp_path / "same")  # two runs with one name: labels kept apart
    assert len({row["label"] for row in result["runs"]}) == 2


# ------------------------------------------------------------------------------------ bad input
def _bag_without_truth(path: Path) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _typestore()
    Header, Time, Trajectory = (store.types[n] for n in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time",
                                                         "trajectory_msgs/msg/JointTrajectory"))
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/ehb/reference", Trajectory.__msgtype__, typestore=store)
        msg = Trajectory(header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""), joint_names=[], points=[])
        writer.write(conn, 0, bytes(store.serialize_cdr(msg, Trajectory.__msgtype__)))
    return path


@pytest.mark.parametrize("case, phrase", [
    ("missing", "no such bag"),
    ("empty_dir", "not a rosbag2 bag"),
    ("file", "not a bag directory"),
    ("no_truth", "no /ehb/truth messages"),
    ("truncated", "ehb-hil bag repair"),
    ("unfinished", "ehb-hil bag repair"),
])
def test_bad_bags_give_one_line_and_exit_2(case, phrase, bag2, tmp_path, capsys):
    path = tmp_path / case
    if case == "empty_dir":
        path.mkdir()
    elif case == "file":
        path.write_text("not a bag\n")
    elif case == "no_truth":
        _bag_without_truth(path)
    elif case in ("truncated", "unfinished"):
        shutil.copytree(bag2, path)
        mcap = next(path.glob("*.mcap"))
        with open(mcap, "r+b") as handle:
            handle.truncate(mcap.stat().st_size // 2)
        if case == "unfinished":
            (path / "metadata.yaml").unlink()
    with pytest.raises(BagError, match=phrase):
        read_run(path)
    for main in (score_main, compare_main):
        assert main([str(path)]) == 2
        captured = capsys.readouterr()
        assert len(captured.err.strip().splitlines()) == 1 and phrase in captured.err
        assert "Traceback" not in captured.err and captured.out == ""


def test_usage_errors_are_one_line(capsys):
    assert score_main([]) == 2
    assert compare_main(["--out"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all(": error: " in line for line in lines)


def test_read_benchmark_reports_both_rates(bag2, capsys):
    result = read_benchmark(bag2, repeat=1)
    assert result["messages"] == 6 * 751 + 1
    assert result["read_run_msg_per_s"] > 0 and result["raw_iteration_msg_per_s"] > 0
    assert "msg/s" in capsys.readouterr().out


def test_a_realtime_run_is_scored_up_to_the_end_of_its_profile_and_a_lockstep_run_whole(bag2) -> None:
    """What a realtime bag holds after the profile's end (the held last sample, the stop) is not scored."""
    data = read_run(bag2)
    end = 0.5  # s of run time: the profile ends here, the bag goes on to 0.75 s
    after = data.t > end + 1e-9
    assert after.sum() > 100
    x1 = data.x1.copy()
    x1[after] += 5.0  # what a controller does after the end is nobody's business
    drifted = dataclasses.replace(data, x1=x1)
    meta = {**data.meta, "clock_mode": "realtime",
            "parameters": {**(data.meta.get("parameters") or {}), "reference": {"lead_in": 0.25, "duration": 0.25}}}
    realtime = score_run(dataclasses.replace(drifted, meta=meta))
    untouched = score_run(dataclasses.replace(data, meta=meta))
    assert realtime["profile_end"] == pytest.approx(end)
    assert realtime["metrics"]["true"]["max_abs_e_ideal"] == untouched["metrics"]["true"]["max_abs_e_ideal"] < 0.1
    lockstep = score_run(drifted)
    assert lockstep["profile_end"] is None and lockstep["metrics"]["true"]["max_abs_e_ideal"] > 4.0

"""``ehb-hil campaign``: scenarios, claims, bad input, and the hil campaign end to end (real processes).

The end-to-end tests start the real node executables over Fast DDS through the campaign command,
exactly as a user does; they read the summary and the bags the campaign wrote.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ehb_hil.campaign import CampaignError
from ehb_hil.campaign.claims import evaluate_claims, parse_claims
from ehb_hil.campaign.layout import choose_rig
from ehb_hil.campaign.runner import CampaignOptions, campaign_jobs, parse_jobs, prepare_out_dir, write_params_file
from ehb_hil.campaign.scenario import load_scenario, resolve_tests, run_duration, configure_tests
from ehb_hil.campaign.summary import render_report

HIL_E_LIMITS = {"hil_2rad": 0.10, "hil_4rad": 0.20, "hil_6rad": 0.20}
HIL_Z1_LIMITS = {"hil_2rad": 0.06, "hil_4rad": 0.12, "hil_6rad": 0.18}


def campaign(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ehb_hil.cli", "campaign", *args], capture_output=True,
                          text=True, timeout=timeout)


def write_scenario(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


# ------------------------------------------------------------------------------------------ scenarios
@pytest.mark.parametrize("name, count", [("hil", 3), ("paper_sim", 4), ("beta_sweep", 6)])
def test_shipped_scenarios_load_and_every_test_configuration_is_valid(name: str, count: int) -> None:
    scenario = load_scenario(name)
    assert len(scenario.tests) == count
    configs = configure_tests(scenario, scenario.tests)
    for test in scenario.tests:
        config = configs[test.name]
        assert config["plant"]["clock_mode"] == config["controller"]["clock_mode"] == "lockstep"
        assert run_duration(config) > 1.0
    for claim in scenario.claims:
        assert set(claim.tests) <= set(scenario.test_names)


def test_hil_scenario_is_the_papers_three_tests() -> None:
    scenario = load_scenario("hil")
    configs = configure_tests(scenario, scenario.tests)
    amplitudes = {name: configs[name]["reference"]["amplitude"] for name in scenario.test_names}
    assert amplitudes == {"hil_2rad": 2.0, "hil_4rad": 4.0, "hil_6rad": 6.0}
    for name, config in configs.items():
        assert config["reference"]["profile"] == "half_sine"
        assert config["controller"]["controller_type"] == "ftac" and config["controller"]["beta"] == 0.67
        assert run_duration(config) == pytest.approx(0.25 + 3.0 * 3.141592653589793)
        thresholds = scenario.test(name).thresholds
        assert thresholds.e_ideal_limit(config["reference"]["amplitude"]) == HIL_E_LIMITS[name]
        assert thresholds.measured_limits == {"max_abs_z1": HIL_Z1_LIMITS[name]}


def test_layers_config_under_scenario_under_test_under_mode(tmp_path: Path) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text("plant:\n  ros__parameters:\n    torque_limit: 5000.0\n"
                   "reference:\n  ros__parameters:\n    amplitude: 9.0\n")
    scenario = load_scenario("hil")
    configs = configure_tests(scenario, scenario.tests, [rig], mode="realtime")
    assert configs["hil_4rad"]["plant"]["torque_limit"] == 5000.0   # the rig file
    assert configs["hil_4rad"]["reference"]["amplitude"] == 4.0     # the test wins over the rig file
    assert {configs["hil_2rad"][n]["clock_mode"] for n in ("plant", "controller", "reference")} == {"realtime"}


def test_selection_keeps_scenario_order_and_rejects_unknown_names() -> None:
    scenario = load_scenario("hil")
    assert [t.name for t in resolve_tests(scenario, ["hil_6rad,hil_2rad"])] == ["hil_2rad", "hil_6rad"]
    with pytest.raises(CampaignError, match="unknown test 'nosuch'.*hil_2rad"):
        resolve_tests(scenario, ["nosuch"])


@pytest.mark.parametrize("body, needle", [
    ("tests: []\n", "non-empty list"),
    ("tests:\n  - {name: a}\n  - {name: a}\n", "given twice"),
    ("tests:\n  - {name: 2rad}\n", "name"),
    ("tests:\n  - {name: a, parameters: {plant: {J_x: 1.0}}}\n", "J_x"),
    ("tests:\n  - {name: a, parameters: {reference: {amplitude: fast}}}\n", "reference.amplitude"),
    ("tests:\n  - {name: a, thresholds: {limits: {max_abs_zz: 1}}}\n", "max_abs_zz"),
    ("tests:\n  - {name: a, faults: [{kind: kill_node, node: nobody, at: 1}]}\n", "node"),
    ("tests:\n  - {name: a}\nclaims:\n  - {text: t, kind: below, test: b, metric: rms_z1, bound: 1}\n",
     "unknown test 'b'"),
    ("tests:\n  - {name: a}\nclaims:\n  - {text: t, kind: best, test: a, among: [a], metric: rms_z1}\n", "among"),
    ("mode: fast\ntests:\n  - {name: a}\n", "mode"),
    ("tests:\n  - {name: a}\nextra: 1\n", "unknown key 'extra'"),
    ("tests: [\n", "YAML"),
    ("!!python/object/apply:os.system [echo hacked]\n", "unsupported YAML tag"),
])
def test_bad_scenario_files_give_one_line_errors(tmp_path: Path, body: str, needle: str) -> None:
    path = write_scenario(tmp_path / "bad.yaml", body)
    with pytest.raises(CampaignError) as info:
        scenario = load_scenario(str(path))
        configure_tests(scenario, scenario.tests)
    message = str(info.value)
    assert needle in message and "\n" not in message


def test_inconsistent_test_configuration_names_the_test(tmp_path: Path) -> None:
    path = write_scenario(tmp_path / "s.yaml", """\
        tests:
          - name: bad_rates
            parameters: {plant: {sample_rate: 500.0}}
        """)
    with pytest.raises(CampaignError, match="test bad_rates: invalid configuration: plant.sample_rate"):
        configure_tests(load_scenario(str(path)), load_scenario(str(path)).tests)


def test_params_file_round_trips_through_the_params_loader(tmp_path: Path) -> None:
    from ehb_hil.params import load_yaml

    scenario = load_scenario("paper_sim")
    config = configure_tests(scenario, scenario.tests)["exp2_ftac"]
    path = write_params_file(config, tmp_path / "params.yaml")
    loaded = load_yaml(path)
    for node in ("plant", "controller", "reference"):
        assert loaded[node] == dict(config[node])
    assert loaded["plant"]["disturbance.kind"] == "proportional"


def test_output_directory_is_never_overwritten_without_force(tmp_path: Path) -> None:
    out = tmp_path / "out"
    (out / "old").mkdir(parents=True)
    with pytest.raises(CampaignError, match="not empty.*--force"):
        prepare_out_dir(out, force=False)
    assert (out / "old").is_dir()
    prepare_out_dir(out, force=True)
    assert out.is_dir() and not any(out.iterdir())
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(CampaignError, match="cannot write there|not a directory"):
        prepare_out_dir(blocker / "sub", force=False)


# ------------------------------------------------------------------------------------------ claims
def _result(metrics: dict, figures: dict | None = None) -> dict:
    return {"score": {"metrics": {"true": metrics, "measured": metrics}}, "figures": figures or {}}


def test_claims_hold_fail_and_are_not_checked_without_their_tests() -> None:
    claims = parse_claims([
        {"text": "small", "kind": "below", "test": "a", "metric": "max_abs_e_ideal", "bound": 0.1},
        {"text": "lower", "kind": "reduction", "test": "a", "baseline": "b", "metric": "overshoot",
         "at_least": 0.2, "paper": 0.3},
        {"text": "fastest", "kind": "best", "test": "b", "among": ["a", "b", "c"], "metric": "settling_time",
         "band": 0.005},
    ], ["a", "b", "c"], "s.yaml")
    results = {"a": _result({"max_abs_e_ideal": 0.12, "overshoot": 0.007}, {"settling_time@0.005": 1.5}),
               "b": _result({"max_abs_e_ideal": 0.05, "overshoot": 0.010}, {"settling_time@0.005": 1.0})}
    below, lower, fastest = evaluate_claims(claims, results)
    assert below["holds"] is False and below["measured"] == 0.12
    assert lower["holds"] is True and lower["measured"] == pytest.approx(0.3)
    assert fastest["holds"] is None and "not run: c" in fastest["why"]
    results["c"] = _result({"max_abs_e_ideal": 0.05, "overshoot": 0.0}, {"settling_time@0.005": 0.5})
    assert evaluate_claims(claims, results)[2]["holds"] is False
    results["c"]["figures"]["settling_time@0.005"] = None  # c never settles: b is the fastest
    assert evaluate_claims(claims, results)[2]["holds"] is True
    results["b"]["figures"]["settling_time@0.005"] = None  # neither b nor c settles: no strict best
    fastest = evaluate_claims(claims, results)[2]
    assert fastest["holds"] is False and "never" in fastest["measured_text"]
    results["b"]["figures"] = {}  # not computed at all: cannot be checked
    assert evaluate_claims(claims, results)[2]["holds"] is None


def test_an_above_claim_holds_only_at_or_over_its_bound() -> None:
    (claim,) = parse_claims([{"text": "breaks", "kind": "above", "test": "a", "metric": "max_abs_e_ideal",
                              "bound": 0.2}], ["a"], "s.yaml")
    for value, holds in ((0.29, True), (0.2, True), (0.19, False)):
        (entry,) = evaluate_claims([claim], {"a": _result({"max_abs_e_ideal": value})})
        assert entry["holds"] is holds and entry["measured"] == value
    assert evaluate_claims([claim], {})[0]["holds"] is None
    with pytest.raises(CampaignError, match="bound"):
        parse_claims([{"text": "x", "kind": "above", "test": "a", "metric": "max_abs_e_ideal"}], ["a"], "s.yaml")


def test_the_adaptation_scenario_compares_both_laws_on_one_off_nominal_plant() -> None:
    scenario = load_scenario("adaptation")
    configs = configure_tests(scenario, scenario.tests)
    plants = {repr(sorted(c["plant"].items())) for c in configs.values()}
    table_1 = configure_tests(load_scenario("hil"), load_scenario("hil").tests[:1])["hil_2rad"]["plant"]
    assert len(plants) == 1 and next(iter(configs.values()))["plant"]["J_m"] != table_1["J_m"]
    laws = sorted(c["controller"]["adaptation"] for c in configs.values())
    assert laws == ["identifying"] * 3 + ["paper"] * 3
    kinds = {c.kind for c in scenario.claims}
    assert {"below", "above", "reduction"} <= kinds


# ------------------------------------------------------------------------------------------ rig and jobs
def test_a_test_runs_composed_unless_realtime_a_fault_or_the_user_says_otherwise(tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path / "s.yaml", """\
        scenario: s
        tests:
          - name: plain
          - name: killed
            faults: [{kind: kill_node, node: plant, at: 1.0}]
        """)
    plain, killed = load_scenario(str(scenario)).tests
    assert choose_rig("auto", "lockstep", plain)[0] == "composed"
    assert choose_rig("composed", "lockstep", plain)[0] == "composed"
    assert choose_rig("processes", "lockstep", plain)[0] == "processes"
    rig, reason = choose_rig("auto", "realtime", plain)
    assert rig == "processes" and "realtime" in reason
    # A kill fault signals one node's process: a composed rig would take the others down with it.
    rig, reason = choose_rig("composed", "lockstep", killed)
    assert rig == "processes" and "plant" in reason
    with pytest.raises(ValueError):
        choose_rig("threads", "lockstep", plain)


def test_jobs_auto_is_one_test_per_usable_core_and_realtime_runs_alone() -> None:
    cores = len(os.sched_getaffinity(0))
    assert parse_jobs("auto") == 0 and parse_jobs("3") == 3
    for bad in ("0", "-1", "2.5", "x"):
        with pytest.raises(CampaignError, match="--jobs"):
            parse_jobs(bad)
    auto = CampaignOptions(jobs=0)
    assert campaign_jobs(auto, "lockstep", 10) == min(10, cores)
    assert campaign_jobs(auto, "lockstep", 1) == 1
    assert campaign_jobs(CampaignOptions(jobs=4), "lockstep", 3) == 3
    assert campaign_jobs(CampaignOptions(jobs=4), "realtime", 3) == 1


# ------------------------------------------------------------------------------------------ command line
@pytest.mark.parametrize("args, needle", [
    (["nosuch"], "unknown scenario 'nosuch'"),
    (["hil", "--tests", "nosuch"], "unknown test 'nosuch'"),
    (["hil", "--config", "/nonexistent/rig.yaml"], "/nonexistent/rig.yaml"),
    (["hil", "--jobs", "0"], "--jobs"),
    (["hil", "--jobs", "two"], "--jobs"),
    (["hil", "--mode", "fast"], "--mode"),
    (["hil", "--rig", "one"], "--rig"),
    (["hil", "--rig", "composed", "--mode", "realtime"], "--rig composed"),
])
def test_bad_input_exits_2_with_one_line_before_anything_starts(tmp_path: Path, args: list[str],
                                                                 needle: str) -> None:
    out = tmp_path / "out"
    result = campaign(*args, "--out", str(out), timeout=60)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], result.stderr
    assert not out.exists(), "nothing may be created before the input is valid"
    assert "start" not in result.stdout


def test_invalid_config_value_and_unwritable_output_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "rig.yaml"
    bad.write_text("controller:\n  ros__parameters:\n    beta: 1.5\n")
    result = campaign("hil", "--config", str(bad), "--out", str(tmp_path / "out"), timeout=60)
    assert result.returncode == 2 and "controller.beta" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = campaign("hil", "--out", str(blocker / "out"), timeout=60)
    assert result.returncode == 2 and str(blocker) in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_report_renders_failed_and_unscored_tests() -> None:
    summary = {"scenario": "s", "description": "", "passed": False, "mode": "lockstep", "started": "now",
               "wall_s": 1.0, "simulated_s": 1.0, "real_time_factor": 1.0, "scenario_file": "s.yaml",
               "config_files": [], "tests_selected": ["a"], "claims": [], "comparisons": [],
               "tests": [{"name": "a", "title": "A", "status": "failed", "reason": "controller killed by SIGKILL",
                          "log_tail": "last line", "score": None, "timing": {"wall_s": 1.0}}]}
    text = render_report(summary, Path("."))
    assert "**FAIL**" in text and "controller killed by SIGKILL" in text and "last line" in text


# ------------------------------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def hil_campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path_factory.mktemp("campaign") / "hil"
    return campaign("hil", "--out", str(out), "--quiet"), out


def test_hil_campaign_passes_within_the_cores_bounds(hil_campaign) -> None:
    result, out = hil_campaign
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["passed"] is True and summary["mode"] == "lockstep"
    assert [t["name"] for t in summary["tests"]] == ["hil_2rad", "hil_4rad", "hil_6rad"]
    for test in summary["tests"]:
        name = test["name"]
        assert test["status"] == "passed", test["reason"]
        true, measured = test["score"]["metrics"]["true"], test["score"]["metrics"]["measured"]
        assert true["max_abs_e_ideal"] <= HIL_E_LIMITS[name]
        assert measured["max_abs_z1"] <= HIL_Z1_LIMITS[name]
        assert not true["diverged"]
        timing = test["timing"]
        assert test["score"]["timing"]["samples"] == 9675        # 0.25 s + 3π s at 1 kHz
        assert test["score"]["timing"]["dropped_samples"] == 0
        assert timing["real_time_factor"] > 0 and timing["wall_s"] > timing["run_wall_s"] > 0
        # The default: the four nodes composed in one process, two tests at once on two cores.
        assert test["rig"] == "composed" and test["exit_codes"] == {"rig": 0}, test["exit_codes"]
    assert summary["rig"] == {name: "composed" for name in HIL_E_LIMITS}
    assert summary["jobs"] == min(3, len(os.sched_getaffinity(0)))
    assert all(claim["holds"] is True for claim in summary["claims"]), summary["claims"]


def test_hil_campaign_writes_bags_figures_and_reports(hil_campaign) -> None:
    from ehb_hil.bag.reader import read_run

    result, out = hil_campaign
    report = (out / "report.md").read_text()
    assert "The paper's claims" in report and "HIL test 2 (4 rad)" in report
    for name in HIL_E_LIMITS:
        run = read_run(out / name / "bag")
        assert run.meta["test_name"] == name
        assert run.meta["parameters"]["reference"]["amplitude"] == float(name[4])
        figures = sorted(p.name for p in (out / name / "figures").glob("*.png"))
        assert figures and all((out / name / "figures" / f).stat().st_size > 10_000 for f in figures)
        assert f"({name}/figures/" in report
        assert (out / name / "report.md").is_file()
        assert (out / name / "logs" / "ros_log").is_dir()  # ROS_LOG_DIR inside the output
    assert "campaign hil: 3/3 passed" in result.stdout
    assert result.stdout.count(": start") == 3


def test_three_campaigns_at_once_all_pass_and_record_only_their_own_run(tmp_path: Path) -> None:
    from ehb_hil.bag.reader import read_run

    outs = [tmp_path / "a", tmp_path / "b", tmp_path / "c"]
    procs = [subprocess.Popen([sys.executable, "-m", "ehb_hil.cli", "campaign", "hil", "--tests", "hil_2rad",
                               "--out", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for out in outs]
    results = [p.communicate(timeout=600) for p in procs]
    for proc, (stdout, stderr) in zip(procs, results):
        assert proc.returncode == 0, stdout + stderr
    domains = []
    for out in outs:
        summary = json.loads((out / "summary.json").read_text())
        test = summary["tests"][0]
        domains.append(test["domain_id"])
        run = read_run(out / "hil_2rad" / "bag")
        counts = run.meta["message_counts"]
        # One run's messages exactly: the other campaign's plant would add a second truth message
        # per instant (the truth is never resent; a sample unanswered for 50 ms under load is).
        assert counts["/ehb/truth"] == 9675, counts
        assert test["score"]["timing"]["duplicate_stamps"] == 0
        assert run.meta["truth_drops"]["out_of_order"] == 0
        for topic in ("/ehb/command", "/ehb/reference", "/ehb/sensors/push_rod", "/ehb/sensors/hall"):
            stamps = run.topic_stamps_ns[topic]
            assert np.array_equal(np.unique(stamps), run.stamp_ns), topic  # every instant, nothing else
        assert run.meta["parameters"]["plant"]["run_duration"] == pytest.approx(run_duration(
            configure_tests(load_scenario("hil"), load_scenario("hil").tests)["hil_2rad"]))
    assert len(set(domains)) == 3


def _truth_payloads(bag: Path) -> list[bytes]:
    """The CDR bytes of every /ehb/truth message of a bag, in log order."""
    from mcap.reader import make_reader

    (path,) = bag.glob("*.mcap")
    with path.open("rb") as stream:
        return [message.data for _, channel, message in make_reader(stream).iter_messages(topics=["/ehb/truth"])]


def test_a_composed_rig_records_the_same_truth_bit_for_bit_as_separate_processes(tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path / "short.yaml", """\
        scenario: short
        parameters:
          reference: {profile: half_sine, amplitude: 4.0, duration: 1.5}
        thresholds: {max_dropped_samples: 0}
        tests:
          - name: short
        """)
    summaries, truths = {}, {}
    for rig in ("processes", "composed"):
        out = tmp_path / rig
        result = campaign(str(scenario), "--out", str(out), "--rig", rig, "--quiet")
        assert result.returncode == 0, result.stdout + result.stderr
        assert f"rig {rig}" in result.stdout and f"{rig} rig" in result.stdout  # printed: which rig ran
        summaries[rig] = json.loads((out / "summary.json").read_text())
        truths[rig] = _truth_payloads(out / "short" / "bag")
    separate, composed = summaries["processes"]["tests"][0], summaries["composed"]["tests"][0]
    assert separate["rig"] == "processes" and set(separate["exit_codes"]) == {"reference", "controller", "plant",
                                                                              "recorder"}
    assert composed["rig"] == "composed" and composed["exit_codes"] == {"rig": 0}
    assert len(truths["composed"]) == len(truths["processes"]) == 1750  # t_k = k/1000 s < 0.25 s + 1.5 s
    differing = [k for k, (a, b) in enumerate(zip(truths["processes"], truths["composed"])) if a != b]
    assert not differing, f"{len(differing)} truth records differ, first at sample {differing[0]}"
    # The same bag, so the same score; and the parameters the recorder captured from the nodes.
    assert composed["score"]["metrics"] == separate["score"]["metrics"]
    from ehb_hil.bag.reader import read_run

    runs = {rig: read_run(tmp_path / rig / "short" / "bag") for rig in truths}
    assert runs["composed"].meta["parameters"] == runs["processes"].meta["parameters"]
    # Every per-sample topic holds every instant in both (a sample resent under load is one message
    # more of the same stamp; /diagnostics comes once per wall second).
    for topic in ("/ehb/command", "/ehb/reference", "/ehb/sensors/push_rod", "/ehb/sensors/hall",
                  "/ehb/controller/state"):
        for run in runs.values():
            assert np.array_equal(np.unique(run.topic_stamps_ns[topic]), run.stamp_ns), topic


def test_killed_controller_fails_its_test_and_the_next_test_passes(tmp_path: Path) -> None:
    from ehb_hil.bag.reader import read_run

    scenario = write_scenario(tmp_path / "kill.yaml", """\
        scenario: kill
        parameters:
          reference: {profile: half_sine, amplitude: 2.0, duration: 3.0}
        thresholds: {max_dropped_samples: 0}
        tests:
          - name: killed
            faults: [{kind: kill_node, node: controller, at: 1.0}]
          - name: after
        """)
    out = tmp_path / "out"
    result = campaign(str(scenario), "--out", str(out), "--quiet")
    assert result.returncode == 1, result.stdout + result.stderr
    summary = json.loads((out / "summary.json").read_text())
    killed, after = summary["tests"]
    assert killed["status"] == "failed" and "controller" in killed["reason"] and "SIGKILL" in killed["reason"]
    assert killed["log_tail"] and "[controller]" in killed["log_tail"]
    assert after["status"] == "passed", after["reason"]
    assert after["score"]["timing"]["samples"] == 3250
    run = read_run(out / "killed" / "bag")  # kept and readable
    assert 0.99 <= run.t[-1] < 3.249  # recorded up to the kill at t = 1.0 s, the end never reached
    fired = killed["faults_fired"][0]
    assert fired["node"] == "controller" and 1.0 <= fired["at_sim_time"] < 1.5
    assert "controller" in result.stdout and "FAILED" in result.stdout

"""A controller that is not ehb_hil's, run by the campaign (``--controller-command``, a scenario's ``controller_command``).

The unit tests check the command's validation, the layout of its process and the reasons read from the
plant's counters. The end-to-end tests run real campaigns: foreign controllers that break the contract
one way each (test/support/broken_controller.py: never answers, wrong stamp, NaN, dies) must each fail
with the reason that says which, the rig stay safe, and the campaign go on to the next test.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from ehb_hil.bag.reader import read_run
from ehb_hil.campaign import CampaignError
from ehb_hil.campaign.foreign import contract_violations, parse_controller_command, stall_reason
from ehb_hil.campaign.layout import RIG_PROCESS, layout_for
from ehb_hil.campaign.processes import ros_arguments
from ehb_hil.campaign.scenario import configure_tests, load_scenario, with_controller_command
from ehb_hil.params import params_file_text

BROKEN = Path(__file__).parent / "support" / "broken_controller.py"


def campaign(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ehb_hil.cli", "campaign", *args], capture_output=True,
                          text=True, timeout=timeout)


def broken(mode: str) -> str:
    # `python3`, not sys.executable: the campaign puts its interpreter's bin directory first on PATH.
    return f"python3 {BROKEN} {mode}"


# ------------------------------------------------------------------------------------------ unit
def test_a_controller_command_is_split_like_a_shell_and_checked_before_anything_starts(tmp_path: Path) -> None:
    assert parse_controller_command("python3 -c 'print(1)'", "x") == ("python3", "-c", "print(1)")
    script = tmp_path / "ctl.sh"
    script.write_text("#!/bin/sh\n")
    for text, words in [("", "empty"), ("python3 'unclosed", "cannot split"), ("no-such-program-xyz", "not found"),
                        (str(script), "not an executable"), ("python3 x.py --ros-args -r a:=b", "--ros-args"),
                        (3, "expected a command line")]:
        with pytest.raises(CampaignError, match=words):
            parse_controller_command(text, "--controller-command")


def test_the_command_line_option_and_the_scenario_key_both_replace_our_controller(tmp_path: Path) -> None:
    scenario = load_scenario("hil")
    tests = with_controller_command(scenario.tests, broken("never"))
    assert {t.controller_command for t in tests} == {broken("never")}
    assert with_controller_command(scenario.tests, None) == list(scenario.tests)
    path = tmp_path / "s.yaml"
    path.write_text(textwrap.dedent(f"""\
        scenario: s
        controller_command: {broken("nan")}
        tests:
          - {{name: a}}
          - {{name: b, controller_command: {broken("never")}}}
        """))
    loaded = load_scenario(str(path))
    assert [t.controller_command for t in loaded.tests] == [broken("nan"), broken("never")]
    path.write_text("scenario: s\ntests:\n  - {name: a, controller_command: no-such-program-xyz}\n")
    with pytest.raises(CampaignError, match=r"test a: controller_command: 'no-such-program-xyz' not found"):
        load_scenario(str(path))


def test_bad_controller_command_is_one_line_and_exit_status_2(tmp_path: Path) -> None:
    result = campaign("hil", "--out", str(tmp_path / "o"), "--controller-command", "no-such-program-xyz")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "ehb-hil campaign: error: --controller-command: 'no-such-program-xyz' not found on PATH"]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("mode, rig", [("lockstep", "auto"), ("lockstep", "processes"), ("realtime", "auto")])
def test_a_foreign_controller_runs_in_its_own_process_with_the_params_file_and_the_node_name(
        tmp_path: Path, mode: str, rig: str) -> None:
    scenario = load_scenario("hil")
    test = with_controller_command([scenario.test("hil_2rad")], broken("never"))[0]
    config = configure_tests(scenario, [test], mode=mode)[test.name]
    params = tmp_path / "params.yaml"
    layout = layout_for(test, config, params, tmp_path / "bag", mode=mode, rig=rig, executable=["ehb-hil"])
    assert layout.foreign_controller and layout.process_of["controller"] == "controller"
    spec = next(s for s in layout.specs if s.name == "controller")
    line = spec.command_line()
    start = line.index("python3")
    assert line[start:start + 3] == ["python3", str(BROKEN), "never"]
    lockstep = mode == "lockstep"
    assert line[start + 3:] == ros_arguments({"use_sim_time": lockstep, "wait_for_recorder": lockstep}, [params],
                                             ["-r", "__node:=controller"])
    if layout.rig == "composed":
        assert mode == "lockstep" and layout.names == ("controller", RIG_PROCESS)
        rig_spec = layout.specs[1]
        assert rig_spec.command_line()[:4] == ["ehb-hil", "rig", "reference", "plant"]
        assert "controller" not in yaml.safe_load(params.with_name("rig.yaml").read_text())
    else:
        assert layout.names == ("reference", "controller", "plant", "recorder")


def test_the_reasons_say_which_way_the_contract_was_broken() -> None:
    assert contract_violations({"mode": "lockstep", "commands_nonfinite": "0", "commands_rejected_stamp_old": "3"}) is None
    nan = contract_violations({"mode": "lockstep", "commands_nonfinite": "12"})
    assert "12 non-finite torques" in nan and "0 N·m" in nan
    shape = contract_violations({"mode": "realtime", "commands_received": "5", "commands_rejected_length": "2",
                                 "commands_rejected_joint_name": "1"})
    assert "2 commands with an effort that is not exactly one value" in shape and "names other than [motor]" in shape
    assert "no command at all" in contract_violations({"mode": "realtime", "commands_received": "0"})
    assert "never answered" in stall_reason({"commands_applied": "0", "commands_rejected": "0", "resends": "9"},
                                            seconds=3, sim_time=0.0)
    wrong = stall_reason({"commands_applied": "0", "commands_rejected": "9", "commands_rejected_stamp_mismatch": "9"},
                         seconds=3, sim_time=0.0)
    assert "wrong stamp" in wrong and "9 stamp_mismatch" in wrong
    assert "stopped answering" in stall_reason({"commands_applied": "250", "commands_rejected": "0"},
                                               seconds=3, sim_time=0.25)


def test_string_parameters_stay_strings_in_the_params_files_the_campaign_writes(tmp_path: Path) -> None:
    """rcl reads a plain nan, 1e3 or inf as a double: a test named `nan` once stopped its recorder."""
    text = params_file_text({"recorder": {"ros__parameters": {"test_name": "nan", "n": 1.5, "on": True}}})
    assert '"nan"' in text
    assert yaml.safe_load(text) == {"recorder": {"ros__parameters": {"test_name": "nan", "n": 1.5, "on": True}}}
    for value in ("nan", "1e3", "inf", "true", "2"):
        assert ros_arguments({"test_name": value})[-1] == f'test_name:="{value}"'
    assert ros_arguments({"test_name": "hil_2rad"})[-1] == "test_name:=hil_2rad"


# ------------------------------------------------------------------------------------------ end to end
def _summary(out: Path) -> dict:
    return {t["name"]: t for t in json.loads((out / "summary.json").read_text())["tests"]}


@pytest.fixture(scope="module")
def broken_lockstep(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess, Path]:
    """One lockstep campaign: four foreign controllers each broken one way, then ours (the campaign goes on)."""
    tmp = tmp_path_factory.mktemp("broken")
    scenario = tmp / "broken.yaml"
    tests = "\n".join(f"  - {{name: {mode}, controller_command: {broken(mode)}}}"
                      for mode in ("never", "wrong_stamp", "nan", "die"))
    scenario.write_text(textwrap.dedent("""\
        scenario: broken
        mode: lockstep
        parameters:
          plant: {run_duration: 1.0}
          reference: {amplitude: 2.0}
        thresholds: {max_dropped_samples: 0}
        tests:
        """) + tests + "\n  - {name: ours}\n")
    out = tmp / "out"
    result = campaign(str(scenario), "--out", str(out), "--stall-timeout", "3", "--quiet")
    return result, out


def test_broken_foreign_controllers_fail_with_the_reason_and_the_campaign_goes_on(broken_lockstep) -> None:
    result, out = broken_lockstep
    assert result.returncode == 1, result.stderr
    tests = _summary(out)
    assert [name for name, t in tests.items() if t["status"] == "passed"] == ["ours"]
    assert tests["ours"]["controller"] == {"foreign": False, "type": "ftac"}
    assert "the controller never answered" in tests["never"]["reason"]
    assert "no command reached the plant at all" in tests["never"]["reason"]
    assert "the controller answers with the wrong stamp" in tests["wrong_stamp"]["reason"]
    assert "stamp_mismatch" in tests["wrong_stamp"]["reason"]
    assert "1000 non-finite torques" in tests["nan"]["reason"]
    die = tests["die"]
    assert die["reason"].startswith(f"controller ({broken('die')}) exit status 1 during the test at t = ")
    assert "controller crashed on purpose" in die["log_tail"]
    for mode in ("never", "wrong_stamp", "nan", "die"):
        assert tests[mode]["controller"] == {"foreign": True, "command": broken(mode)}
        assert tests[mode]["rig"] == "composed"
        assert tests[mode]["exit_codes"][RIG_PROCESS] == 0, mode  # the rig itself stopped cleanly
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["controller_command"]) == sorted(broken(m) for m in ("never", "wrong_stamp", "nan", "die"))
    assert "controller under test" in (out / "report.md").read_text()


def test_the_rig_stays_safe_under_a_broken_controller(broken_lockstep) -> None:
    """NaN torques are applied as 0 N·m; a dead controller's run is in the bag up to its death."""
    _, out = broken_lockstep
    nan = read_run(out / "nan" / "bag")
    assert nan.t.size == 1000
    assert np.all(nan.u_applied == 0.0) and np.all(np.isnan(nan.u_command))
    assert np.all(np.isfinite([nan.x1, nan.x2, nan.x3, nan.x4]))
    die = read_run(out / "die" / "bag")
    assert 0.29 <= die.t[-1] < 0.31
    assert np.all(die.u_applied == 0.0) and np.all(np.isfinite(die.x1))


def test_broken_foreign_controllers_in_realtime_leave_the_plant_at_zero_torque(tmp_path: Path) -> None:
    scenario = tmp_path / "broken_rt.yaml"
    scenario.write_text(textwrap.dedent(f"""\
        scenario: broken_rt
        mode: realtime
        parameters:
          reference: {{amplitude: 2.0, duration: 1.0}}
        tests:
          - {{name: never, controller_command: {broken("never")}}}
          - {{name: nan, controller_command: {broken("nan")}}}
        """))
    out = tmp_path / "out"
    result = campaign(str(scenario), "--out", str(out), "--quiet")
    assert result.returncode == 1, result.stderr
    tests = _summary(out)
    assert "it sent no command at all (the plant held 0 N·m throughout)" in tests["never"]["reason"]
    assert "non-finite torques" in tests["nan"]["reason"]
    for name in ("never", "nan"):
        assert tests[name]["rig"] == "processes"
        data = read_run(out / name / "bag")
        assert data.t[-1] > 0.9
        assert np.all(data.u_applied == 0.0) and np.all(np.isfinite(data.x1))


def test_a_foreign_controller_that_never_joins_the_graph_fails_the_start_up_naming_it(tmp_path: Path) -> None:
    command = f"{sys.executable} -c 'import time; time.sleep(60)'"
    out = tmp_path / "out"
    result = campaign("hil", "--tests", "hil_2rad", "--out", str(out), "--quiet", "--startup-timeout", "4",
                      "--controller-command", command)
    assert result.returncode == 1, result.stderr
    entry = _summary(out)["hil_2rad"]
    assert entry["reason"] == (f"controller ({command}) did not appear on the graph within 4 s: no node "
                               "'controller' publishing /ehb/command")
    assert entry["exit_codes"]["rig"] == 0


# ------------------------------------------------------------------------------------------ the example
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "ehb_hil_example_controller" / \
    "ehb_hil_example_controller" / "state_feedback.py"


#: A realtime run whose truth has a gap longer than this (s of wall time) was stalled by the machine: the
#: plant held 0 N·m for most of it (command_timeout 5 ms), which no controller can track through.
STALL = 0.010


def test_the_example_controller_passes_the_2rad_hil_test_in_lockstep_through_the_campaign(tmp_path: Path) -> None:
    """The example package's node, run by --controller-command, meets the paper's 0.1 rad at 2 rad."""
    command = f"python3 {EXAMPLE}"
    out = tmp_path / "out"
    result = campaign("hil", "--tests", "hil_2rad", "--out", str(out), "--quiet", "--controller-command", command)
    entry = _summary(out)["hil_2rad"]
    assert result.returncode == 0 and entry["status"] == "passed", (entry["reason"], result.stdout[-2000:])
    assert entry["score"]["metrics"]["true"]["max_abs_e_ideal"] <= 0.1
    assert entry["controller"] == {"foreign": True, "command": command}
    assert entry["rig"] == "composed"
    assert entry["score"]["timing"]["samples"] == 9675 and entry["score"]["timing"]["dropped_samples"] == 0
    # Its own estimates are recorded too, under the names the layouts and figures read.
    assert {"x1_hat", "x2_hat", "x3_hat", "x4_hat", "z1"} <= set(read_run(out / "hil_2rad" / "bag").state)


def test_the_example_controller_runs_the_2rad_hil_test_in_realtime_through_the_campaign(tmp_path: Path) -> None:
    """Realtime on the wall clock: within 0.1 rad when the machine kept the loop's deadlines, bounded when it did not.

    Which of the two the run was is read from the bag (its largest gap between truth samples) and
    printed, so a stalled run is never taken for a met limit.
    """
    command = f"python3 {EXAMPLE}"
    out = tmp_path / "out"
    result = campaign("hil", "--tests", "hil_2rad", "--mode", "realtime", "--out", str(out), "--quiet",
                      "--controller-command", command)
    entry = _summary(out)["hil_2rad"]
    assert entry["rig"] == "processes" and entry["controller"]["foreign"]
    assert entry["score"] is not None, entry["reason"]
    assert not (entry["reason"] or "").startswith(("the controller", "controller ("))  # kept the contract
    true = entry["score"]["metrics"]["true"]
    data = read_run(out / "hil_2rad" / "bag")
    window = data.t <= entry["score"]["profile_end"]
    gap = float(np.max(np.diff(data.stamp_ns[window]))) * 1e-9
    print(f"realtime: max |x1 - r| {true['max_abs_e_ideal']:.3f} rad, largest gap {gap * 1e3:.1f} ms")
    if gap <= STALL:
        # The paper's limit (the scenario's stricter measured-z1 limit is tuned to ehb_hil's own law).
        assert true["max_abs_e_ideal"] <= 0.1, (entry["reason"], gap, result.stdout[-1000:])
        assert not true["diverged"]
    else:
        assert not true["diverged"] and true["max_abs_e_ideal"] < 1.0, (true, gap)

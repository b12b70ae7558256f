"""The ``ehb-hil`` command: output formats and one-line errors for bad input (real subprocesses)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def ehb_hil(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ehb_hil.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_simulate_json_has_both_metric_sets():
    from ehb_hil.core.metrics import METRIC_NAMES

    result = ehb_hil("simulate", "--profile", "half_sine", "--amplitude", "2", "--controller", "ftac", "--json")
    assert result.returncode == 0, result.stderr
    doc = json.loads(result.stdout)
    assert set(doc["metrics"]) == {"true", "measured"}
    for key in ("true", "measured"):
        assert tuple(doc["metrics"][key]) == METRIC_NAMES
    assert doc["metrics"]["true"]["max_abs_e_ideal"] <= 0.1
    assert doc["timing"]["steps"] > 9000


def test_simulate_table_and_config_override(tmp_path):
    override = tmp_path / "override.yaml"
    override.write_text("reference:\n  ros__parameters:\n    duration: 1.0\n")
    result = ehb_hil("simulate", "--config", str(override), "--set", "controller.beta=0.6")
    assert result.returncode == 0, result.stderr
    assert "max_abs_e_ideal" in result.stdout and "β=0.6" in result.stdout
    assert " 1251 steps" in result.stdout  # t = 0 .. 1.25 s (0.25 s lead-in + 1.0 s) at 1 kHz


@pytest.mark.parametrize("args, needle", [
    (["simulate", "--set", "controller.beta=1.5"], "controller.beta"),
    (["simulate", "--set", "plant.J_l=-1"], "plant.J_l"),
    (["simulate", "--set", "plant.J_x=1"], "J_x"),
    (["simulate", "--set", "controller.controller_type=lqr"], "controller_type"),
    (["simulate", "--set", "reference.smoothing_sigma=0.1"], "lead_in"),
    (["simulate", "--set", "nonsense"], "NODE.PARAMETER=VALUE"),
    (["simulate", "--config", "/nonexistent/rig.yaml"], "/nonexistent/rig.yaml"),
    (["bench", "--repeat", "0"], "--repeat"),
    (["bench", "--lockstep", "--rounds", "0"], "--rounds"),
    (["rig", "plant", "nosuch"], "unknown node 'nosuch'"),
    (["rig", "--ros-args"], "no node named"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle):
    result = ehb_hil(*args)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert needle in lines[0]
    assert "Traceback" not in result.stderr


def test_bad_yaml_file_names_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant:\n  ros__parameters:\n    J_l: [1, 2\n")
    result = ehb_hil("simulate", "--config", str(bad))
    assert result.returncode == 2
    assert str(bad) in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_unknown_command_and_no_command():
    assert ehb_hil("nosuch").returncode == 2
    assert ehb_hil().returncode == 2
    help_ = ehb_hil("--help")
    assert help_.returncode == 0 and "simulate" in help_.stdout


def test_config_prints_the_node_defaults():
    result = ehb_hil("config", "controller")
    assert result.returncode == 0
    assert "ros__parameters" in result.stdout and "beta" in result.stdout

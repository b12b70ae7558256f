"""The numerical core stays free of ROS: nothing under ehb_hil/core imports rclpy or a message package."""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

CORE = pathlib.Path(__file__).resolve().parents[1] / "ehb_hil" / "core"
ROS_MODULES = ("rclpy", "rosidl", "std_msgs", "sensor_msgs", "trajectory_msgs", "diagnostic_msgs",
               "rosgraph_msgs", "builtin_interfaces", "rosbags", "mcap")


def test_no_core_module_imports_ros_by_source():
    offenders = []
    for path in CORE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in ROS_MODULES]
    assert not offenders, offenders


def test_importing_the_whole_core_loads_no_ros_module():
    modules = sorted("ehb_hil.core." + ".".join(p.relative_to(CORE).with_suffix("").parts)
                     for p in CORE.rglob("*.py") if p.name != "__init__.py")
    code = ("import sys\n" + "".join(f"import {m}\n" for m in modules)
            + f"print(sorted(m for m in sys.modules if m.split('.')[0] in {ROS_MODULES!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert len(modules) >= 12


def test_campaign_planning_and_reporting_load_no_rclpy():
    """Scenarios, claims and the report are plain Python: a campaign is validated before any ROS import."""
    code = ("import sys\nimport ehb_hil.campaign.scenario, ehb_hil.campaign.claims, ehb_hil.campaign.summary\n"
            "import ehb_hil.campaign.runner\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl', 'diagnostic_msgs')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"

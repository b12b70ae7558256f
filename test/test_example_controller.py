"""The example controller of examples/ehb_hil_example_controller: a foreign node that keeps the contract.

It is the template a user copies, so it must need nothing of ehb_hil: its imports are checked with
``ast`` (standard library, rclpy and message packages only). Its packaging must agree with itself
(package.xml, setup.py, setup.cfg, the ament marker, the console script). And it must meet the 2 rad
HIL test in lockstep: a real rig of separate processes (plant, reference, recorder from ehb_hil, the
example as a plain script with this interpreter, handed ehb_hil's controller params file as the
campaign hands it the test's) records a bag that ehb_hil's scorer accepts with max |x1 − r| ≤ 0.1 rad.
The colcon build of the package is in test_packaging.py; realtime and the campaign with
``--controller-command`` are tested elsewhere.
"""

from __future__ import annotations

import ast
import configparser
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "ehb_hil_example_controller"
ROOT = REPO / "examples" / PACKAGE
SCRIPT = ROOT / PACKAGE / "state_feedback.py"
EXECUTABLE = "state_feedback"

# Message packages the node may import besides rclpy (``*_msgs`` and the interface packages ROS
# keeps its message types in).
MESSAGE_PACKAGES = ("builtin_interfaces",)

# The 2 rad half-sine of the hil scenario (hil_2rad): lead-in 0.25 s + three arches of π s.
RUN_DURATION = 9.67
AMPLITUDE = 2.0
E_IDEAL_LIMIT = 0.1
# Start-up and discovery of four Python processes, then about 10 k lockstep steps on two shared cores.
RUN_TIMEOUT = 300.0


def python_files() -> list[Path]:
    files = sorted(ROOT.rglob("*.py"))
    assert SCRIPT in files, f"{SCRIPT} missing"
    return files


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, top-level module) of every import in the file; a relative import is reported as '.'."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            out.append((node.lineno, "." if node.level else node.module.split(".")[0]))
        elif isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", None)) in (
                "__import__", "import_module"):
            out.append((node.lineno, "<dynamic import>"))
    return out


def is_message_package(name: str) -> bool:
    return name.endswith("_msgs") or name in MESSAGE_PACKAGES


def allowed_in(path: Path, name: str) -> bool:
    """Whether ``path`` may import the top-level module ``name``: the node's files the standard library,
    rclpy and message packages; setup.py (run by the build, not by the node) also setuptools."""
    if name.startswith("ehb_hil"):
        return False
    if path == ROOT / "setup.py" and name == "setuptools":
        return True
    return name in sys.stdlib_module_names or name == "rclpy" or is_message_package(name)


def third_party_imports() -> set[str]:
    """The non-standard-library top-level modules the node's own files import."""
    return {name for path in python_files() if path.is_relative_to(ROOT / PACKAGE)
            for _, name in imported_modules(path) if name not in sys.stdlib_module_names}


# --------------------------------------------------------------------------- (1) imports
def test_the_example_imports_only_the_standard_library_rclpy_and_message_packages() -> None:
    bad = [f"{path.relative_to(REPO)}:{line}: {name}" for path in python_files()
           for line, name in imported_modules(path) if not allowed_in(path, name)]
    assert not bad, "the example may import only the standard library, rclpy and message packages:\n" + "\n".join(bad)


def test_the_example_runs_as_a_plain_script() -> None:
    """No relative import (checked above), and a ``__main__`` guard calling main()."""
    tree = ast.parse(SCRIPT.read_text(encoding="utf-8"))
    guards = [node for node in tree.body if isinstance(node, ast.If) and ast.unparse(node.test) == "__name__ == '__main__'"]
    assert guards and "main()" in ast.unparse(guards[0]), "state_feedback.py needs `if __name__ == '__main__': ... main()`"
    assert any(isinstance(node, ast.FunctionDef) and node.name == "main" for node in tree.body)


# --------------------------------------------------------------------------- (2) packaging
def setup_keywords() -> dict[str, object]:
    """The literal keywords of the setup() call in setup.py (names resolved from top-level constants)."""
    tree = ast.parse((ROOT / "setup.py").read_text(encoding="utf-8"))
    constants = {t.id: ast.literal_eval(node.value) for node in tree.body if isinstance(node, ast.Assign)
                 for t in node.targets if isinstance(t, ast.Name)}
    [call] = [node for node in ast.walk(tree) if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "setup"]
    # Each keyword's expression, evaluated with the top-level constants and nothing else (no builtins).
    return {kw.arg: eval(compile(ast.Expression(kw.value), "setup.py", "eval"), {"__builtins__": {}}, constants)
            for kw in call.keywords}


def test_package_xml_setup_py_setup_cfg_and_marker_agree() -> None:
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == PACKAGE
    assert root.findtext("export/build_type") == "ament_python"
    keywords = setup_keywords()
    assert keywords["name"] == PACKAGE
    assert keywords["version"] == root.findtext("version")
    assert keywords["packages"] == [PACKAGE] and (ROOT / PACKAGE / "__init__.py").is_file()
    # The console script `ros2 run ehb_hil_example_controller state_feedback` starts: the module's main().
    scripts = keywords["entry_points"]["console_scripts"]
    assert scripts == [f"{EXECUTABLE} = {PACKAGE}.state_feedback:main"], scripts
    # The ament index marker and the manifest are installed, from files that exist.
    data_files = dict(keywords["data_files"])
    assert data_files["share/ament_index/resource_index/packages"] == [f"resource/{PACKAGE}"]
    assert (ROOT / "resource" / PACKAGE).is_file()
    assert "package.xml" in data_files[f"share/{PACKAGE}"]
    assert all((ROOT / f).is_file() for files in data_files.values() for f in files)
    # setup.cfg puts the scripts where `ros2 run` looks for them, as ehb_hil's does.
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    assert cfg["develop"]["script_dir"] == f"$base/lib/{PACKAGE}"
    assert cfg["install"]["install_scripts"] == f"$base/lib/{PACKAGE}"


def test_package_xml_declares_every_ros_package_the_node_imports() -> None:
    root = ET.parse(ROOT / "package.xml").getroot()
    exec_depends = {e.text.strip() for e in root.findall("exec_depend")}
    assert third_party_imports() <= exec_depends, f"imported but not an exec_depend: {third_party_imports() - exec_depends}"


# --------------------------------------------------------------------------- (3) the lockstep rig
@pytest.fixture
def rig_modules():
    from ehb_hil.bag.reader import read_run
    from ehb_hil.bag.score import score_run
    from ehb_hil.campaign.processes import NodeSpec, Rig, module_command

    return NodeSpec, Rig, module_command, read_run, score_run


def test_the_example_meets_the_2_rad_hil_test_in_lockstep(tmp_path: Path, domain: int, rig_modules) -> None:
    """plant + reference + recorder of ehb_hil and the example as a script: max |x1 − r| ≤ 0.1 rad."""
    NodeSpec, Rig, module_command, read_run, score_run = rig_modules
    bag = tmp_path / "bag"
    specs = [  # the campaign's stop order: reference, controller, plant, then the recorder
        NodeSpec("reference", parameters={"amplitude": AMPLITUDE, "profile": "half_sine", "wait_for_recorder": True}),
        # As the campaign starts a foreign controller: a params file with a `controller:` section
        # (ehb_hil's own, whose parameters it mostly does not declare), sim time, the node name.
        NodeSpec("controller", command=[sys.executable, str(SCRIPT)],
                 params_files=[REPO / "config" / "controller.yaml"],
                 parameters={"wait_for_recorder": True, "use_sim_time": True},
                 extra_args=["-r", "__node:=controller"]),
        NodeSpec("plant", parameters={"run_duration": RUN_DURATION, "wait_for_recorder": True}),
        NodeSpec("recorder", command=module_command("ehb_hil.nodes.recorder_node"),
                 parameters={"output": str(bag), "test_name": "hil_2rad"}),
    ]
    start = time.monotonic()
    with Rig(specs, run_dir=tmp_path / "rig", domain_id=domain, stop_timeout=5.0) as rig:
        # With wait_for_recorder the plant logs 'run complete' once the recorder has the whole run on disk.
        while "run complete" not in rig["plant"].tail(5):
            dead = [name for name, process in rig.processes.items() if not process.alive]
            assert not dead, f"{dead} exited during the run\n{rig.describe()}"
            assert time.monotonic() - start < RUN_TIMEOUT, f"no complete run in {RUN_TIMEOUT:g} s\n{rig.describe()}"
            time.sleep(0.1)
        complete = [line for line in rig["plant"].tail(5).splitlines() if "run complete" in line][-1]
    assert rig.exit_codes == {"reference": 0, "controller": 0, "plant": 0, "recorder": 0}, rig.describe()

    score = score_run(read_run(bag))
    true = score["metrics"]["true"]
    print(f"\nexample controller, lockstep 2 rad: max |x1 - r| {true['max_abs_e_ideal']:.4f} rad, "
          f"max |z1| {true['max_abs_z1']:.4f} rad, peak |u| {true['peak_abs_u']:.0f} N·m; "
          f"{complete.split(']: ')[-1]}")
    assert score["timing"]["samples"] == round(RUN_DURATION * 1000) and score["timing"]["dropped_samples"] == 0, (
        score["timing"])
    assert not true["diverged"]
    assert true["max_abs_e_ideal"] <= E_IDEAL_LIMIT, true
    # The scorer's own checks (the limit for a 2 rad profile is the same 0.1 rad).
    assert score["passed"], score["checks"]

"""Packaging: the ament_python layout for `ros2 run`, and the pip wheel.

These are real builds (colcon, pip), written under pytest's tmp_path and never into the checkout.
colcon and pip run from the interpreter's own venv (the one `make test` makes): a missing colcon is a
failure, not a skip, since CI must prove the colcon build.
"""

from __future__ import annotations

import ast
import configparser
import importlib.util
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "ehb_hil"
# The example controller of examples/ (a package of its own), built by the same colcon build.
EXAMPLE = "ehb_hil_example_controller"
EXAMPLE_EXECUTABLE = "state_feedback"
VENV_BIN = Path(sys.executable).parent
AMENT_MARKER = Path("share/ament_index/resource_index/packages") / PACKAGE
MANIFEST = Path("share") / PACKAGE / "package.xml"
# What a `pip wheel` must not see of the checkout: at the top, build output, venvs, recordings and VCS
# data; anywhere, byte code and egg-info.
TOP_LEVEL_IGNORE = {".git", ".venv", "build", "install", "log", "bags", ".pytest_cache", ".hypothesis"}
ANYWHERE_IGNORE = shutil.ignore_patterns("__pycache__", "*.egg-info")


def copy_ignore(directory: str, names: list[str]) -> set[str]:
    ignored = set(ANYWHERE_IGNORE(directory, names))
    if Path(directory) == REPO:
        ignored |= TOP_LEVEL_IGNORE & set(names)
    return ignored


def ros_executables() -> dict[str, str]:
    """Read the ROS_EXECUTABLES dict literal from setup.py without running setup.py."""
    tree = ast.parse((REPO / "setup.py").read_text(encoding="utf-8"))
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) else [])
        if any(isinstance(t, ast.Name) and t.id == "ROS_EXECUTABLES" for t in targets):
            value = ast.literal_eval(node.value)
            assert isinstance(value, dict) and value, "ROS_EXECUTABLES must be a non-empty dict"
            return value
    raise AssertionError("setup.py has no top-level ROS_EXECUTABLES = {...}")


def run(cmd: list[str], *, cwd: Path, env: dict[str, str] | None = None,
        timeout: float = 300) -> subprocess.CompletedProcess:
    """Run a command, failing the test with its output when it exits non-zero."""
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, (
        f"{cmd} exited {proc.returncode}\n--- stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}")
    return proc


# ---- (a) package.xml ------------------------------------------------------------------------------

def test_package_xml_is_format_3_ament_python_with_ros_exec_depends():
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.tag == "package"
    assert root.get("format") == "3"
    assert root.findtext("name") == PACKAGE
    assert root.findtext("export/build_type") == "ament_python"
    exec_depends = {e.text.strip() for e in root.findall("exec_depend")}
    assert {"rclpy", "std_msgs", "sensor_msgs", "python3-numpy", "python3-yaml"} <= exec_depends
    maintainer = root.find("maintainer")
    assert maintainer is not None and maintainer.get("email") and maintainer.text.strip()
    assert root.findtext("license")


def test_setup_py_version_matches_package_xml():
    root = ET.parse(REPO / "package.xml").getroot()
    tree = ast.parse((REPO / "setup.py").read_text(encoding="utf-8"))
    versions = [kw.value.value for node in ast.walk(tree) if isinstance(node, ast.Call)
                for kw in node.keywords
                if kw.arg == "version" and isinstance(kw.value, ast.Constant)]
    assert versions == [root.findtext("version")]


# ---- (b) colcon build: the `ros2 run ehb_hil EXE` layout ------------------------------------------

@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """`colcon build` of the checkout into a temporary build/install/log base; returns install/.

    ehb_hil and the example controller in one build. colcon does not look for packages inside a
    package, and the checkout is one, so examples/ is a base path of its own.
    """
    assert importlib.util.find_spec("colcon_core") is not None, (
        f"colcon is not installed in {sys.prefix}: run the tests through `make test`")
    colcon = VENV_BIN / "colcon"
    assert colcon.is_file(), f"no colcon next to {sys.executable}"
    tmp = tmp_path_factory.mktemp("colcon")
    env = dict(os.environ, COLCON_HOME=str(tmp / "colcon_home"))  # no user defaults.yaml
    # --packages-select as a ROS 2 user types it (colcon-package-selection, from colcon-common-extensions).
    proc = run([str(colcon), "--log-base", str(tmp / "log"), "build", "--packages-select", PACKAGE, EXAMPLE,
                "--base-paths", str(REPO), str(REPO / "examples"),
                "--build-base", str(tmp / "build"), "--install-base", str(tmp / "install")],
               cwd=tmp, env=env)  # cwd=tmp: whatever colcon writes to cwd stays out of the checkout
    return tmp / "install", proc


def test_colcon_test_runs_the_package_tests_with_pytest_and_reports_them(colcon_install, tmp_path):
    """`colcon test` then `colcon test-result`, as a ROS 2 user runs them (one quick test file selected)."""
    install, _ = colcon_install
    tmp = install.parent
    env = dict(os.environ, COLCON_HOME=str(tmp / "colcon_home"))
    test = run([str(VENV_BIN / "colcon"), "--log-base", str(tmp / "log"), "test", "--packages-select", "ehb_hil",
                "--base-paths", str(REPO), "--build-base", str(tmp / "build"),
                "--install-base", str(tmp / "install"), "--test-result-base", str(tmp / "test_results"),
                "--pytest-args", "test/test_metrics.py", "-q", "-p", "no:cacheprovider"],
               cwd=tmp, env=env)
    assert test.returncode == 0, test.stdout + test.stderr
    result = run([str(VENV_BIN / "colcon"), "test-result", "--test-result-base", str(tmp / "test_results"),
                  "--all"], cwd=tmp, env=env)
    summary = result.stdout.strip().splitlines()[-1]
    # pytest's junit XML, found by test-result: a real count of tests, none failed.
    assert result.returncode == 0 and summary.startswith("Summary: ") and " 0 errors, 0 failures" in summary, (
        result.stdout + result.stderr)
    assert int(summary.split()[1]) > 10, summary


def test_colcon_build_installs_every_ros_executable(colcon_install):
    install, _ = colcon_install
    lib = install / PACKAGE / "lib" / PACKAGE
    for name in ros_executables():
        exe = lib / name
        assert exe.is_file(), f"{exe} missing"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"
    # The umbrella command is there too, under the same prefix.
    assert (lib / "ehb-hil").is_file()


def test_colcon_build_installs_marker_manifest_and_config(colcon_install):
    install, proc = colcon_install
    prefix = install / PACKAGE
    assert (prefix / AMENT_MARKER).is_file()
    assert (prefix / MANIFEST).read_bytes() == (REPO / "package.xml").read_bytes()
    for config in sorted((REPO / "config").glob("*.yaml")):
        installed = prefix / "share" / PACKAGE / "config" / config.name
        assert installed.read_bytes() == config.read_bytes()
    layouts = sorted(p for p in (REPO / PACKAGE / "layouts").iterdir() if p.suffix in (".json", ".xml"))
    assert {p.suffix for p in layouts} == {".json", ".xml"}  # the Foxglove and PlotJuggler layouts
    for layout in layouts:
        assert (prefix / "share" / PACKAGE / "layouts" / layout.name).read_bytes() == layout.read_bytes()
    # colcon-ros papers over a package that does not install marker and manifest itself (with a
    # warning); the package must not rely on that fallback.
    output = proc.stdout + proc.stderr
    assert "doesn't explicitly install" not in output
    # setup.cfg keys spelt with dashes still work but are on their way out of setuptools.
    assert "dash-separated" not in output


def test_colcon_build_installs_the_example_controller(colcon_install):
    """`ros2 run ehb_hil_example_controller state_feedback` finds lib/<package>/state_feedback."""
    install, proc = colcon_install
    prefix = install / EXAMPLE
    exe = prefix / "lib" / EXAMPLE / EXAMPLE_EXECUTABLE
    assert exe.is_file(), f"{exe} missing\n{proc.stdout}"
    assert os.access(exe, os.X_OK), f"{exe} is not executable"
    assert (prefix / "share/ament_index/resource_index/packages" / EXAMPLE).is_file()
    manifest = REPO / "examples" / EXAMPLE / "package.xml"
    assert (prefix / "share" / EXAMPLE / "package.xml").read_bytes() == manifest.read_bytes()


def test_colcon_installed_example_controller_runs_from_the_install(colcon_install, tmp_path):
    """The installed console script imports the node from the install: a bad clock_mode exits 2 with one line."""
    from ehb_hil.campaign.processes import reserve_domain_id, ros_environment

    install, _ = colcon_install
    exe = install / EXAMPLE / "lib" / EXAMPLE / EXAMPLE_EXECUTABLE
    with reserve_domain_id() as domain:
        env = ros_environment(domain, tmp_path / "ros_log")
        proc = subprocess.run(["bash", "-c", 'source "$1/setup.bash"; shift; exec "$@"', "bash", str(install),
                               str(exe), "--ros-args", "-p", "clock_mode:=bogus"],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    assert len(errors) == 1 and "clock_mode" in errors[0] and "Traceback" not in proc.stderr, proc.stderr


def test_colcon_installed_simulate_runs_from_the_install(colcon_install):
    """Run lib/ehb_hil/simulate --help in the environment `source install/setup.bash` gives."""
    install, _ = colcon_install
    exe = install / PACKAGE / "lib" / PACKAGE / "simulate"
    probe = ("import ehb_hil; from ament_index_python.packages import get_package_prefix; "
             "print(ehb_hil.__file__); print(get_package_prefix('ehb_hil'))")
    script = ('set -e; source "$1/setup.bash"; "$2" --help; '
              'echo "--- probe"; "$3" -c "$4"')
    proc = run(["bash", "-c", script, "bash", str(install), str(exe), sys.executable, probe],
               cwd=install.parent, env=dict(os.environ, AMENT_PREFIX_PATH=sys.prefix))
    help_text, _, probe_out = proc.stdout.partition("--- probe\n")
    assert "usage" in help_text.lower()
    module_file, package_prefix = probe_out.split()
    # The module comes from the install (not the editable checkout), and the ament index resolves
    # the package to the install prefix, where `ros2 run` looks for lib/ehb_hil/<exe>.
    assert Path(module_file).is_relative_to(install), module_file
    assert Path(package_prefix) == install / PACKAGE


# ---- (c) pip wheel: only `ehb-hil` on PATH --------------------------------------------------------

@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """Build the wheel from a copy of the checkout (an in-tree build would write build/ there)."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"
    shutil.copytree(REPO, source, ignore=copy_ignore)
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
         "--disable-pip-version-check", ".", "-w", str(tmp / "dist")], cwd=source)
    wheels = list((tmp / "dist").glob(f"{PACKAGE}-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def test_wheel_has_only_the_umbrella_console_script(wheel):
    with zipfile.ZipFile(wheel) as archive:
        [entry_points_name] = [n for n in archive.namelist()
                               if n.endswith(".dist-info/entry_points.txt")]
        entry_points = configparser.ConfigParser()
        entry_points.read_string(archive.read(entry_points_name).decode())
    assert dict(entry_points["console_scripts"]) == {"ehb-hil": "ehb_hil.cli:main"}
    # None of the generic ROS executable names may reach venv/bin.
    for section in entry_points.sections():
        assert not set(entry_points[section]) & set(ros_executables()), section


def test_wheel_data_files_and_contents(wheel):
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        data = f"{wheel.name.split('-')[0]}-{wheel.name.split('-')[1]}.data/data/"
        assert data + AMENT_MARKER.as_posix() in names
        assert data + MANIFEST.as_posix() in names
        assert archive.read(data + MANIFEST.as_posix()) == (REPO / "package.xml").read_bytes()
    assert f"{PACKAGE}/__init__.py" in names
    assert {f"{PACKAGE}/layouts/foxglove_hil.json", f"{PACKAGE}/layouts/plotjuggler_hil.xml"} <= names
    assert not any(n.startswith("test/") for n in names), "tests must not be packaged"
    assert not any(n.startswith("examples/") or "example_controller" in n for n in names), \
        "the example controller is a package of its own"


# ---- (d) the colcon-installed node executable runs the node code ---------------------------------

def test_colcon_installed_controller_rejects_a_bad_parameter_and_stops_on_sigint(colcon_install, tmp_path):
    """install/ehb_hil/lib/ehb_hil/controller imports and runs the node: exit 2 on beta = 1.5, exit 0 on SIGINT.

    Run as `ros2 run` would, after `source install/setup.bash`; `exec` keeps the node's pid, so the
    signal reaches the node and not a shell.
    """
    import re
    import signal
    import time

    from ehb_hil.campaign.processes import NodeProcess, reserve_domain_id, ros_environment

    install, _ = colcon_install
    exe = install / PACKAGE / "lib" / PACKAGE / "controller"
    assert exe.is_file(), f"{exe} missing"
    assert os.access(exe, os.X_OK), f"{exe} is not executable"
    script = 'source "$1/setup.bash"; shift; exec "$@"'
    # Fast DDS may log machine-level transport problems (a stale shared-memory lock) in its own
    # format; they are not the node's output.
    fast_dds_log = re.compile(r"^\S*\s*\d{4}-\d{2}-\d{2} [\d:.]+ \S*\[\S*(RTPS|DDS)_")
    with reserve_domain_id() as domain:
        env = ros_environment(domain, tmp_path / "ros_log")

        def start(name: str, *ros_args: str) -> NodeProcess:
            command = ["bash", "-c", script, "bash", str(install), str(exe), "--ros-args", *ros_args]
            return NodeProcess(name, command, env, tmp_path).start()

        bad = start("bad", "-p", "beta:=1.5")
        try:
            code = bad.wait(timeout=20.0)
        finally:
            bad.stop(signal.SIGKILL, 1.0)
        stderr = bad.stderr_path.read_text()
        lines = [line for line in stderr.splitlines() if line.strip() and not fast_dds_log.match(line)]
        assert code == 2, f"exit {code}\n{stderr}"
        assert len(lines) == 1 and "beta" in lines[0] and "Traceback" not in stderr, stderr

        good = start("good")
        try:
            deadline = time.monotonic() + 20.0
            # Up once it has logged as the node (its start-up line), i.e. the node object exists.
            while "[controller]" not in good.stderr_path.read_text():
                assert good.alive, f"controller exited {good.returncode}\n{good.tail()}"
                assert time.monotonic() < deadline, f"no log line from the controller in 20 s\n{good.tail()}"
                time.sleep(0.05)
            code = good.stop(signal.SIGINT, timeout=5.0)
        finally:
            good.stop(signal.SIGKILL, 1.0)
        # Exited 0 within stop()'s 5 s: SIGINT reached the node through the ros2 run layout.
        assert code == 0, f"exit {code} after SIGINT ({good.stop_seconds:.2f} s)\n{good.tail()}"

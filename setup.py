"""Packaging for ehb_hil: an ament_python package that also installs with plain pip.

Two ways in, two sets of executables:

* ``colcon build`` (a ROS 2 workspace, or this checkout) runs ``setup.py develop`` / ``setup.py
  install``; setup.cfg sends the console scripts to ``PREFIX/lib/ehb_hil`` where ``ros2 run ehb_hil
  EXE`` finds them. Every name in ``ROS_EXECUTABLES`` is installed there, plus ``ehb-hil``.
* ``pip install .`` / ``pip install -e .`` build a wheel; its console scripts land on PATH
  (``venv/bin``). Only the umbrella command ``ehb-hil`` belongs there: generic names such as
  ``simulate`` or ``controller`` would shadow other tools, and ``ehb-hil SUBCOMMAND`` covers them.
"""

import sys
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE_NAME = "ehb_hil"
HERE = Path(__file__).resolve().parent

# The `ros2 run ehb_hil <name>` executables, name -> "module:function". This dict is the single list
# (test/test_packaging.py reads it from here with ast).
ROS_EXECUTABLES = {
    "campaign": "ehb_hil.campaign.runner:campaign_main",
    "sweep": "ehb_hil.sweep.command:sweep_main",
    "simulate": "ehb_hil.cli:simulate_main",
    "bench": "ehb_hil.bench:bench_main",
    "plant": "ehb_hil.nodes.plant_node:main",
    "controller": "ehb_hil.nodes.controller_node:main",
    "reference": "ehb_hil.nodes.reference_node:main",
    "recorder": "ehb_hil.nodes.recorder_node:main",
    "rig": "ehb_hil.nodes.rig:main",
    "replay": "ehb_hil.nodes.replay_node:main",
    "score_listener": "ehb_hil.nodes.score_listener:main",
}

# setuptools.build_meta (pip install ., pip install -e ., pip wheel) runs setup.py with the setuptools
# command in sys.argv: bdist_wheel for a wheel, editable_wheel for a PEP 660 editable install. colcon
# runs `setup.py ... install` or `setup.py ... develop`, where the ROS executables are wanted.
WHEEL_COMMANDS = frozenset({"bdist_wheel", "editable_wheel"})


def is_wheel_build(argv: list[str]) -> bool:
    """Tell whether this setup.py run builds a wheel (pip) rather than a colcon install."""
    return not WHEEL_COMMANDS.isdisjoint(argv)


# data_files paths are relative to the project directory; glob there, whatever the caller's cwd.
CONFIG_FILES = sorted("config/" + name for name in glob("*.yaml", root_dir=HERE / "config"))
SCENARIO_FILES = sorted("config/scenarios/" + name for name in glob("*.yaml", root_dir=HERE / "config" / "scenarios"))
SWEEP_FILES = sorted("config/sweeps/" + name for name in glob("*.yaml", root_dir=HERE / "config" / "sweeps"))
# The viewer layouts (docs/viewing.md): package data for pip, share/ehb_hil/layouts for colcon.
LAYOUT_PATTERNS = ("*.json", "*.xml")
LAYOUT_FILES = sorted("ehb_hil/layouts/" + name for pattern in LAYOUT_PATTERNS
                      for name in glob(pattern, root_dir=HERE / "ehb_hil" / "layouts"))

console_scripts = ["ehb-hil = ehb_hil.cli:main"]
if not is_wheel_build(sys.argv):
    console_scripts += [f"{name} = {target}" for name, target in ROS_EXECUTABLES.items()]

setup(
    name=PACKAGE_NAME,
    version="0.1.0",
    description="ROS 2 rig emulator for the hardware-in-the-loop test of an EHB gear-drive servo",
    license="Apache-2.0",
    maintainer="ehb_hil maintainers",
    maintainer_email="ehb-hil@example.com",
    # One floor everywhere: the Makefile refuses an older interpreter, and docs/development.md says so.
    python_requires=">=3.11",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={PACKAGE_NAME: ["fastdds_profiles.xml", *("layouts/" + p for p in LAYOUT_PATTERNS)]},
    # What the package imports at run time and pip can install (exact pins for the dev venv are in
    # requirements.txt): numpy (core), PyYAML (params files, scenarios, run.yaml), rosbags and mcap
    # (bag write, read, repair), matplotlib (figures); numba (the compiled batch engine), pyarrow
    # (runs.parquet), tqdm (progress bar), dask and distributed (the Dask engine) for ehb-hil sweep.
    # rclpy and the message packages come from the ROS install (colcon) or from requirements.txt
    # (the ros-jazzy-* wheels); they are not pip requirements of the package itself.
    install_requires=["numpy", "PyYAML", "rosbags", "mcap", "matplotlib", "numba", "pyarrow", "tqdm", "dask",
                      "distributed"],
    # Only the tests and tools/gen_ftac.py need these: scipy and sympy are independent references and
    # the code generator, mcap-ros2-support decodes recorded bags independently of ehb_hil's reader.
    extras_require={"test": ["pytest", "hypothesis", "scipy", "sympy", "mcap-ros2-support"]},
    data_files=[
        # The ament index marker: `ros2 run` / ament_index find the package through it.
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE_NAME]),
        ("share/" + PACKAGE_NAME, ["package.xml"]),
        ("share/" + PACKAGE_NAME + "/config", CONFIG_FILES),
        ("share/" + PACKAGE_NAME + "/config/scenarios", SCENARIO_FILES),
        ("share/" + PACKAGE_NAME + "/config/sweeps", SWEEP_FILES),
        ("share/" + PACKAGE_NAME + "/layouts", LAYOUT_FILES),
    ],
    entry_points={"console_scripts": console_scripts},
)

"""Packaging of the example controller: an ament_python package, ``ros2 run ehb_hil_example_controller state_feedback``."""

from setuptools import setup

PACKAGE_NAME = "ehb_hil_example_controller"

setup(
    name=PACKAGE_NAME,
    version="0.1.0",
    description="Example controller for the ehb_hil rig: state feedback, Kalman observer, flat feedforward",
    license="Apache-2.0",
    maintainer="ehb_hil maintainers",
    maintainer_email="ehb-hil@example.com",
    python_requires=">=3.10",
    packages=[PACKAGE_NAME],
    data_files=[
        # The ament index marker: `ros2 run` finds the package through it.
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE_NAME]),
        ("share/" + PACKAGE_NAME, ["package.xml", "README.md"]),
    ],
    # rclpy and the message packages come from the ROS install, not from pip.
    install_requires=["setuptools"],
    entry_points={"console_scripts": [f"state_feedback = {PACKAGE_NAME}.state_feedback:main"]},
)

"""A foreign controller that breaks the rig's contract on purpose, one way per mode (test_foreign_controller.py).

    python broken_controller.py MODE [--ros-args ...]

``never``        subscribes and advertises ``/ehb/command``, never publishes;
``wrong_stamp``  answers every Hall sample with 0 N·m stamped 1 ms after it;
``nan``          answers every Hall sample, stamped right, with a NaN torque;
``die``          answers with 0 N·m, stamped right, until t = 0.3 s, then raises (exit status 1).

A plain rclpy node, as a user's would be: nothing from ehb_hil.
"""

from __future__ import annotations

import math
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

MODES = ("never", "wrong_stamp", "nan", "die")
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE)


class BrokenController(Node):
    def __init__(self, mode: str) -> None:
        super().__init__("controller")
        self.mode = mode
        self.command = self.create_publisher(JointState, "/ehb/command", QOS)
        self.create_subscription(JointState, "/ehb/sensors/hall", self.on_hall, QOS)
        self.create_subscription(JointState, "/ehb/sensors/push_rod", lambda _msg: None, QOS)
        self.create_subscription(JointTrajectory, "/ehb/reference", lambda _msg: None, QOS)
        self.get_logger().info(f"broken on purpose: {mode}")

    def on_hall(self, hall: JointState) -> None:
        if self.mode == "never":
            return
        stamp = hall.header.stamp
        t = stamp.sec + stamp.nanosec * 1e-9
        if self.mode == "die" and t >= 0.3:
            raise RuntimeError(f"controller crashed on purpose at t = {t:.3f} s")
        msg = JointState(name=["motor"], position=[math.nan], velocity=[math.nan],
                         effort=[math.nan if self.mode == "nan" else 0.0])
        msg.header.stamp = stamp
        if self.mode == "wrong_stamp":
            total = stamp.sec * 1_000_000_000 + stamp.nanosec + 1_000_000
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(total, 1_000_000_000)
        self.command.publish(msg)


def main() -> None:
    mode = sys.argv[1] if len(sys.argv) > 1 else ""
    if mode not in MODES:
        sys.exit(f"broken_controller.py: expected a mode of {', '.join(MODES)}, got {mode!r}")
    rclpy.init(args=sys.argv)
    node = BrokenController(mode)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

"""ROS 2 nodes of the rig: thin adapters between the numerical core and rclpy."""

"""The numerical core: plant, sensors, reference, observer, controllers, metrics.

Plain Python/numpy. Nothing under this package imports rclpy.
"""

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehb_hil_example_controller</name>
  <version>0.1.0</version>
  <description>
    Example controller for the ehb_hil rig, written against its topic contract only: linear state
    feedback with a Kalman observer of the two-mass gear drive and a flatness feedforward.
  </description>
  <maintainer email="ehb-hil@example.com">ehb_hil maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehb_hil</name>
  <version>0.1.0</version>
  <description>
    Rig emulator for the hardware-in-the-loop test of an electro-hydraulic brake (EHB) gear-drive
    servo: two-inertia dead-zone plant, Hall and PWM push-rod sensors, reference generator,
    finite-time adaptive controller and baselines, bag recording and scoring.
  </description>
  <maintainer email="ehb-hil@example.com">ehb_hil maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Also needed at run time, from pip: mcap and rosbags (bags; no standard rosdep key), and numba,
       pyarrow, tqdm, dask and distributed (ehb-hil sweep; installed with the rest of requirements.txt). -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-scipy</test_depend>
  <!-- Also needed by the tests, from pip: hypothesis, sympy, mcap-ros2-support. -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

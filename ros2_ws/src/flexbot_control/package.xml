<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexbot_control</name>
  <version>0.1.0</version>
  <description>The FlexBot servo: per-joint P-PI cascade (eq. 2.12) with recursive Newton-Euler
    feedforward, task iterations with their cost (eq. 3.27), DOB framework mode (eq. 4.3),
    identification mode (Fig. 2.7); the composed sim+servo+recorder stack; the MCAP recorder
    and replay.</description>
  <maintainer email="flexbot@example.com">FlexBot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>flexbot_msgs</exec_depend>
  <exec_depend>flexbot_description</exec_depend>
  <exec_depend>flexbot_runtime</exec_depend>
  <!-- flexbot_sim is NOT a dependency: the stack loads it by name (flexbot_runtime.components)
       when installed; the servo runs without it -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python-control-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- pip: mcap (no rosdep key; pinned in requirements/python.txt) -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>flexbot_sim</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

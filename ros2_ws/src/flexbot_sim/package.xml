<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexbot_sim</name>
  <version>0.1.0</version>
  <description>Simulated FANUC M-16iB/20-like robot with flexible joints: pinocchio rigid-body
    dynamics plus a two-mass model per joint (eqs. 2.9-2.10), motor encoders, tool IMU and
    load-side ground truth at the servo rate, lockstep and real-time modes.</description>
  <maintainer email="flexbot@example.com">FlexBot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>flexbot_msgs</exec_depend>
  <exec_depend>flexbot_description</exec_depend>
  <exec_depend>flexbot_runtime</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>pinocchio</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python-control-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexbot_tuning</name>
  <version>0.1.0</version>
  <description>FlexBot supervision nodes that drive the servo between task iterations:
    extremum-seeking gain tuning with barrier functions (ch. 3), frequency-response
    identification (sec. 2.5) and input shaping with ILC (ch. 5).</description>
  <maintainer email="flexbot@example.com">FlexBot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>flexbot_msgs</exec_depend>
  <exec_depend>flexbot_control</exec_depend>
  <exec_depend>flexbot_description</exec_depend>
  <exec_depend>flexbot_runtime</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python-control-pip</exec_depend>
  <!-- pip: optuna, cmaes (no rosdep key; the tuner baselines of flexbot_tuning.baselines) -->
  <!-- pip: optuna, cmaes (no rosdep keys; the tuner's comparison baselines) -->

  <test_depend>python3-pytest</test_depend>
  <!-- tests judge estimates against the simulated truth (DESIGN.md sec 7) -->
  <test_depend>flexbot_sim</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

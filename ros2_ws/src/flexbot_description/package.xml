<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexbot_description</name>
  <version>0.1.0</version>
  <description>URDF and nominal model of the FANUC M-16iB/20-like arm: kinematics, catalogue-like
    link inertias, gear ratios, rotor inertias, catalogue reducer stiffness, rough damping and
    friction (what a user of the real robot knows); the two-mass joint model of eq. 2.7 and the
    closed-loop linearisation the servo's checks and the tuners use. No ROS runtime code.</description>
  <maintainer email="flexbot@example.com">FlexBot developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python-control-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-scipy</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

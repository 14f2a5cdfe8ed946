<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>usv_runtime</name>
  <version>0.1.0</version>
  <description>The one rclpy node runtime of usv-formation (base node, parameters, QoS, lockstep inbox, spin, main)</description>
  <maintainer email="dev@usv-formation.invalid">usv-formation developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>usv_core</exec_depend>
  <exec_depend>usv_formation_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yaml</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>usv_core</name>
  <version>0.1.0</version>
  <description>Pure core of usv-formation: protocol names, QoS as data, exit codes, scenario schema and validation, parameter codec</description>
  <maintainer email="dev@usv-formation.invalid">usv-formation developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>rclpy</test_depend>
  <test_depend>usv_formation_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

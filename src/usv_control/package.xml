<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>usv_control</name>
  <version>0.1.0</version>
  <description>Adaptive RBF-NN sliding-mode controller with uniform input quantizer (Li et al. 2025)</description>
  <maintainer email="dev@usv-formation.invalid">usv-formation developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>usv_core</exec_depend>
  <exec_depend>usv_formation_msgs</exec_depend>
  <exec_depend>usv_runtime</exec_depend>

  <test_depend>python3-hypothesis</test_depend>
  <test_depend>usv_guidance</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

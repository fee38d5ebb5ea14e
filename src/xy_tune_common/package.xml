<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xy_tune_common</name>
  <version>0.1.0</version>
  <description>Shared by the packages of the xy-servo-tune graph: names, parameter specs, the
    params-file reader with rcl's rules, gain bounds (no ROS import), and the ROS helpers:
    QoS profiles, the node runner, parameter declaration and diagnostics.</description>
  <maintainer email="dev@xy-servo-tune.invalid">xy-servo-tune developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>unique_identifier_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ipso_tuner</name>
  <version>0.1.0</version>
  <description>Improved particle swarm optimizer (IPSO) and standard PSO, the one tuning driver, the margin screen and the tuner node that tunes the X-Y servo gains through any axis nodes that implement the interfaces (it imports no simulator and no command-line code).</description>
  <maintainer email="dev@xy-servo-tune.invalid">xy-servo-tune developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>interfaces_msgs</exec_depend>
  <exec_depend>servo_model</exec_depend>
  <exec_depend>xy_tune_common</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>unique_identifier_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

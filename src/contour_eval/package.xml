<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>contour_eval</name>
  <version>0.1.0</version>
  <description>Evaluator of tracking error (the paper's fitness) and contour error for every circle period.</description>
  <maintainer email="dev@xy-servo-tune.invalid">xy-servo-tune developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>interfaces_msgs</exec_depend>
  <exec_depend>xy_tune_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>interfaces_msgs</name>
  <version>0.1.0</version>
  <description>Messages, services and actions of the xy-servo-tune graph: path setpoints, axis
    feedback, contour results, evaluation records, the evaluator's window request and the Tune
    action.</description>
  <maintainer email="dev@xy-servo-tune.invalid">xy-servo-tune developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>
  <!-- the Tune action: goal ids and status -->
  <depend>action_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>

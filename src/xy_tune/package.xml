<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xy_tune</name>
  <version>0.1.0</version>
  <description>The xy_tune command over the graph's packages: a tuning on the digital twin
    (offline) or through the node graph (online, in one process or as processes), run
    directories and their refusals, the bag recorder, the report figures and page, apply of
    a run's gains and frf of an axis; and the launch file of the whole graph.</description>
  <maintainer email="dev@xy-servo-tune.invalid">xy-servo-tune developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>interfaces_msgs</exec_depend>
  <exec_depend>ipso_tuner</exec_depend>
  <exec_depend>servo_axis_sim</exec_depend>
  <exec_depend>servo_model</exec_depend>
  <exec_depend>contour_eval</exec_depend>
  <exec_depend>xy_tune_common</exec_depend>
  <exec_depend>unique_identifier_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rosdep has only a pip key for rosbags (the bag writer and reader) -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <!-- launch/xy_tune.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>servo_model</name>
  <version>0.1.0</version>
  <description>What a tuner needs to know of a servo axis, whatever runs it (simulated or not):
    the drive's P/PI cascade closed on a plant frequency response and its stability margins,
    and the protocol of the drive's frequency-response measurement (test signal, records,
    estimator). Plain numpy and scipy, no ROS import.</description>
  <maintainer email="dev@xy-servo-tune.invalid">xy-servo-tune developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

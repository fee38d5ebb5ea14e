cmake_minimum_required(VERSION 3.8)
project(interfaces_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AxisGains.msg"
  "msg/PathSetpoint.msg"
  "msg/AxisFeedback.msg"
  "msg/ContourResult.msg"
  "msg/EvaluationRecord.msg"
  "msg/SampleDemand.msg"
  "action/Tune.action"
  "action/EvaluateWindow.action"
  "action/MeasureFrequencyResponse.action"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

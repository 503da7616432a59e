cmake_minimum_required(VERSION 3.8)
project(flexbot_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/JointGains.msg"
  "msg/MotorCommand.msg"
  "msg/Excitation.msg"
  "msg/IterationResult.msg"
  "msg/IterationSignals.msg"
  "msg/SimStatus.msg"
  "msg/ServoStatus.msg"
  "srv/SetGains.srv"
  "srv/GetGains.srv"
  "srv/SetTrajectory.srv"
  "srv/SetMode.srv"
  "srv/RunIteration.srv"
  "srv/Reset.srv"
  "srv/SetPayload.srv"
  "srv/StartRecording.srv"
  "srv/StopRecording.srv"
  "srv/InitialGains.srv"
  "srv/CheckDob.srv"
  "action/Identify.action"
  "action/Tune.action"
  "action/Shape.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs trajectory_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

cmake_minimum_required(VERSION 3.16)
project(tocsd_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(std_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Surface.msg"
  "msg/Environment.msg"
  "msg/TaskGoal.msg"
  "msg/ContactPhase.msg"
  "msg/PlannerOptions.msg"
  "msg/PlanProgress.msg"
  "msg/ContactSequence.msg"
  "msg/PlanRequest.msg"
  "msg/PlanResult.msg"
  "srv/PlanMotion.srv"
  "action/PlanMotion.action"
  DEPENDENCIES builtin_interfaces geometry_msgs std_msgs trajectory_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

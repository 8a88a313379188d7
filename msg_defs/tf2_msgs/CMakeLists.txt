# The standard tf2_msgs/msg/TFMessage interface, built here because the registries carry no
# tf2_msgs wheel. Same fields as the public ROS 2 definition, so the type hash matches and tf2
# listeners (RViz, tf2_ros) on a full ROS 2 install accept what the replay publishes.
cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

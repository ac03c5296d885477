# ROS 2 package of uwrecon's own messages, so that `colcon build` makes them available to
# `ros2 topic echo /keyframes` and to C++/Python nodes. The Rust crate in this folder does not
# need it (it carries the same definitions in src/types.rs, from these .msg files).
cmake_minimum_required(VERSION 3.8)
project(uw_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Keyframe.msg"
  "msg/TrainingStatus.msg"
  DEPENDENCIES std_msgs sensor_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

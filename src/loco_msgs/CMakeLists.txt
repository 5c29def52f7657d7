cmake_minimum_required(VERSION 3.16)
project(loco_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

# The .msg files are the single source of the interface: the rosbags type
# registration in loco_bag.typestore reads the same files.
set(msg_files
  "msg/NotchCommand.msg"
  "msg/AdhesionEstimate.msg"
  "msg/TorqueCommand.msg"
  "msg/SimGroundTruth.msg"
  "msg/SimStatus.msg"
)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${msg_files}
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

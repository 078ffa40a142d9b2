cmake_minimum_required(VERSION 3.16)
project(dels3d_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ClassInfo.msg"
  "msg/TileInfo.msg"
  "msg/MapInfo.msg"
  "msg/MapTile.msg"
  "msg/LabelMap.msg"
  "srv/GetTiles.srv"
  "srv/SetPose.srv"
  DEPENDENCIES std_msgs geometry_msgs sensor_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

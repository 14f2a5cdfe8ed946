cmake_minimum_required(VERSION 3.8)
project(usv_formation_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/VesselState.msg"
  "msg/NeighborBroadcast.msg"
  "msg/GuidanceCommand.msg"
  "msg/QuantizedInput.msg"
  "msg/ControllerDiagnostics.msg"
  "msg/FormationReference.msg"
  "msg/Obstacles.msg"
  "msg/Contacts.msg"
  "msg/RunEvent.msg"
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

cmake_minimum_required(VERSION 3.8)
project(coto_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(nav_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/CarCommand.msg"
  "msg/CarState.msg"
  "msg/Observation.msg"
  "msg/StepFeedback.msg"
  "msg/SimulatedOutcome.msg"
  "msg/Decision.msg"
  "msg/Transition.msg"
  "msg/LearnerStatus.msg"
  "msg/EpisodeSummary.msg"
  "srv/Reset.srv"
  "srv/Step.srv"
  "srv/Simulate.srv"
  "srv/Plan.srv"
  "srv/Act.srv"
  "srv/SavePolicy.srv"
  "srv/RecordingReady.srv"
  "srv/PlanValues.srv"
  "srv/Continue.srv"
  DEPENDENCIES std_msgs geometry_msgs nav_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

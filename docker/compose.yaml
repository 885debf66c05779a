# The coto graph, one service per node, on one host (network_mode: host + ipc: host so Fast DDS discovery and
# shared memory work between the containers; discovery stays on localhost).
#   docker compose -f docker/compose.yaml up
x-coto: &coto
  image: coto:jazzy
  build:
    context: ..
    dockerfile: docker/Dockerfile
  network_mode: host
  ipc: host
  environment:
    ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
    ROS_DOMAIN_ID: "42"
  volumes:
    - ../ros_ws/src/coto_bringup/config/docker.yaml:/config/graph.yaml:ro
    - ../runs:/coto/runs

services:
  recorder:
    <<: *coto
    command: ["ros2", "run", "coto_bag", "recorder", "--ros-args", "--params-file", "/config/graph.yaml",
              "-p", "output:=/coto/runs/docker/graph.mcap"]
  learner:
    <<: *coto
    command: ["ros2", "run", "coto_learner", "learner", "--ros-args", "--params-file", "/config/graph.yaml"]
  sim:
    <<: *coto
    command: ["ros2", "run", "coto_sim", "sim", "--ros-args", "--params-file", "/config/graph.yaml"]
  planner:
    <<: *coto
    command: ["ros2", "run", "coto_planner", "planner", "--ros-args", "--params-file", "/config/graph.yaml"]
  arbiter:
    <<: *coto
    depends_on: [sim, planner, learner]
    command: ["ros2", "run", "coto_arbiter", "arbiter", "--ros-args", "--params-file", "/config/graph.yaml",
              "-r", "act:=/act", "-r", "transition:=/transition"]

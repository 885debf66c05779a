#!/bin/bash
# Source ROS 2 and the coto workspace, keep DDS on the container's host unless told otherwise, then run CMD.
set -e
source /opt/ros/jazzy/setup.bash
source /coto/ros_ws/install/setup.bash
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
exec "$@"

# Activate coto: the venv, the colcon workspace, and safe ROS 2 defaults.   Usage: source setup.bash
# Run `make setup` (or scripts/setup.sh) once first.
COTO_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
export COTO_ROOT
if [ ! -x "$COTO_ROOT/.venv/bin/python" ] || [ ! -f "$COTO_ROOT/ros_ws/install/setup.bash" ]; then
  echo "coto is not set up yet: run 'make setup' in $COTO_ROOT first." >&2
  return 1 2>/dev/null || exit 1
fi

# The venv's and colcon's scripts read unset variables: never let a caller's `set -u` break them.
case $- in *u*) _coto_nounset=1; set +u ;; *) _coto_nounset=0 ;; esac
# shellcheck disable=SC1091
source "$COTO_ROOT/.venv/bin/activate"

# DDS stays on this machine unless you ask otherwise (COTO_DISCOVERY_RANGE=SUBNET for a multi-host graph).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${COTO_DISCOVERY_RANGE:-LOCALHOST}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# rclpy refuses to start without a writable log directory.
export ROS_LOG_DIR="${ROS_LOG_DIR:-$COTO_ROOT/logs/ros}"
mkdir -p "$ROS_LOG_DIR"

# The interfaces and the ROS wheels live in the venv prefix; the Python packages in ros_ws/install.
case ":${AMENT_PREFIX_PATH:-}:" in *":$COTO_ROOT/.venv:"*) ;; *)
  export AMENT_PREFIX_PATH="$COTO_ROOT/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;; esac
case ":${LD_LIBRARY_PATH:-}:" in *":$COTO_ROOT/.venv/lib:"*) ;; *)
  export LD_LIBRARY_PATH="$COTO_ROOT/.venv/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;; esac
# shellcheck disable=SC1091
source "$COTO_ROOT/ros_ws/install/setup.bash"
[ "$_coto_nounset" = 1 ] && set -u
unset _coto_nounset

# ros2cli has no wheel: provide the few verbs coto needs, only where a real `ros2` is absent.
if ! command -v ros2 >/dev/null 2>&1 || [ "$(command -v ros2)" = "$COTO_ROOT/scripts/ros2-shim/ros2" ]; then
  case ":$PATH:" in *":$COTO_ROOT/scripts/ros2-shim:"*) ;; *) export PATH="$COTO_ROOT/scripts/ros2-shim:$PATH" ;; esac
fi

#!/usr/bin/env bash
# Run a command inside coto's environment (venv + workspace + safe ROS defaults).   scripts/in-env.sh CMD...
set -eo pipefail
# shellcheck disable=SC1091
source "$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/setup.bash"
exec "$@"

#!/usr/bin/env bash
# One idempotent set-up step for coto: venv + pinned dependencies + the ROS 2 wheels' CMake fix + colcon build.
# Run by `make setup` (and so by `make test` and `make demo`). A second run with nothing changed does no work.
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv="$repo/.venv"
cd "$repo"

log() { printf '[coto setup] %s\n' "$*"; }
hash_of() { cat "$@" 2>/dev/null | sha256sum | cut -d' ' -f1; }

# --- 1. Python 3.11 venv (the ROS 2 Jazzy wheels carry CPython 3.11 extension modules) -------------------
python_bin=""
for candidate in python3.11 python3; do
  if command -v "$candidate" >/dev/null 2>&1 &&
     "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
    python_bin=$(command -v "$candidate"); break
  fi
done
if [ -z "$python_bin" ]; then
  echo "coto needs Python 3.11 (the ros-jazzy-* wheels are built for it); none found on PATH." >&2
  exit 1
fi
if [ ! -x "$venv/bin/python" ]; then
  log "creating $venv with $python_bin"
  "$python_bin" -m venv "$venv"
fi

# --- 2. Pinned dependencies --------------------------------------------------------------------------------
req_stamp="$venv/.coto-requirements.sha256"
req_hash=$(hash_of requirements.lock)
if [ "$(cat "$req_stamp" 2>/dev/null)" != "$req_hash" ]; then
  log "installing requirements.lock (first run takes about a minute)"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade 'pip>=24'
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r requirements.lock
  echo "$req_hash" > "$req_stamp"
fi

# --- 3. The wheels' CMake exports point at the build host's Python (/opt/python/cp311-cp311/...) ----------
py_include=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
np_include=$("$venv/bin/python" -c 'import numpy; print(numpy.get_include())')
mapfile -t broken < <(grep -rlF '/opt/python/cp311-cp311/' --include='*.cmake' "$venv/share" "$venv/lib" 2>/dev/null || true)
if [ "${#broken[@]}" -gt 0 ]; then
  log "rewriting ${#broken[@]} CMake files to use $py_include"
  sed -i \
    -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$np_include#g" \
    -e "s#/opt/python/cp311-cp311/include/python3.11#$py_include#g" \
    "${broken[@]}"
fi

# --- 4. Workspace: interfaces into the venv prefix (no run-time variables needed), the rest into ros_ws/install
mapfile -t ws_inputs < <(find ros_ws/src ros_ws/vendor -type f \( -name package.xml -o -name setup.py -o -name setup.cfg \
  -o -name CMakeLists.txt -o -name '*.msg' -o -name '*.srv' -o -path '*/config/*' -o -path '*/resource/*' \) | sort)
ws_stamp="$venv/.coto-workspace.sha256"
ws_hash=$( { printf '%s\n' "${ws_inputs[@]}"; hash_of "${ws_inputs[@]}"; echo "$req_hash"; } | sha256sum | cut -d' ' -f1)
if [ "$(cat "$ws_stamp" 2>/dev/null)" != "$ws_hash" ] || [ ! -d ros_ws/install ]; then
  # shellcheck disable=SC1091
  source "$venv/bin/activate"
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
  export LD_LIBRARY_PATH="$venv/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
  export AMENT_PREFIX_PATH="$venv"
  export CMAKE_PREFIX_PATH="$venv"
  export PYTHONWARNINGS="ignore:setup.py install is deprecated,ignore:easy_install command is deprecated"
  mkdir -p ros_ws/log
  quiet=(--event-handlers console_cohesion- summary- status- terminal_title-)
  log "colcon: building coto_interfaces into the venv"
  colcon --log-base ros_ws/log build "${quiet[@]}" --base-paths ros_ws/src --packages-select coto_interfaces \
    --build-base ros_ws/build --install-base "$venv" --merge-install \
    --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$venv/bin/python" > ros_ws/log/interfaces.log 2>&1 ||
    { cat ros_ws/log/interfaces.log >&2; exit 1; }
  # Standard interfaces the ros-jazzy-* wheels lack (ros_ws/vendor: tf2_msgs for /tf), only where they are missing.
  vendored=()
  "$venv/bin/python" -c 'import tf2_msgs.msg' 2>/dev/null || vendored+=(tf2_msgs)
  if [ "${#vendored[@]}" -gt 0 ]; then
    log "colcon: building ${vendored[*]} (not in the ROS 2 wheels) into the venv"
    colcon --log-base ros_ws/log build "${quiet[@]}" --base-paths ros_ws/vendor --packages-select "${vendored[@]}" \
      --build-base ros_ws/build --install-base "$venv" --merge-install \
      --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$venv/bin/python" > ros_ws/log/vendor.log 2>&1 ||
      { cat ros_ws/log/vendor.log >&2; exit 1; }
  fi
  # A symlinked build keeps links to the sources it saw: a file moved or removed since leaves a dangling one, which
  # colcon then fails to copy. Drop those (a fresh clone has none).
  for tree in ros_ws/build ros_ws/install; do
    if [ -d "$tree" ]; then find "$tree" -xtype l -delete; fi
  done
  log "colcon: building the Python packages into ros_ws/install (symlinked: source edits are live)"
  colcon --log-base ros_ws/log build "${quiet[@]}" --base-paths ros_ws/src --packages-skip coto_interfaces \
    --build-base ros_ws/build --install-base ros_ws/install --symlink-install > ros_ws/log/packages.log 2>&1 ||
    { cat ros_ws/log/packages.log >&2; exit 1; }
  echo "$ws_hash" > "$ws_stamp"
fi

# --- 5. Cores importable from the venv's Python without sourcing, and the `coto` command in the venv --------
pth="$venv/lib/python3.11/site-packages/coto-workspace.pth"
find "$repo/ros_ws/src" -mindepth 2 -maxdepth 2 -name setup.py -printf '%h\n' | sort > "$pth.new"
if ! cmp -s "$pth.new" "$pth"; then mv "$pth.new" "$pth"; else rm -f "$pth.new"; fi
# The guard matters: worker processes that re-import the main script (multiprocessing's spawn and forkserver,
# `coto train --num-envs 2`) must not run the command again. An older wrapper without it is rewritten.
if [ -d ros_ws/src/coto_cli ]; then
  cat > "$venv/bin/coto.new" <<WRAP
#!$venv/bin/python
import sys

from coto_cli.main import main

if __name__ == '__main__':
    sys.exit(main())
WRAP
  if cmp -s "$venv/bin/coto.new" "$venv/bin/coto"; then rm -f "$venv/bin/coto.new"
  else chmod +x "$venv/bin/coto.new" && mv "$venv/bin/coto.new" "$venv/bin/coto"; fi
fi
log "ready: source setup.bash"

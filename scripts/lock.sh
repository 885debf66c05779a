#!/usr/bin/env bash
# Regenerate requirements.lock from requirements.in in a throw-away venv.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3.11 -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install -q --upgrade pip
"$tmp/venv/bin/pip" install -q -r "$repo/requirements.in"
"$tmp/venv/bin/python" - "$repo/requirements.lock" <<'PY'
import importlib.metadata as metadata
import sys

# Only what pip installed: the ROS wheels also unpack egg-info directories of their sub-packages
# (action_msgs, rosidl_*, ...), which are not distributions on any index.
pins = sorted(
    (d.metadata['Name'].lower(), f"{d.metadata['Name']}=={d.version}")
    for d in metadata.distributions()
    if d.read_text('INSTALLER') is not None and d.metadata['Name'].lower() != 'pip')
lines = ['# Generated from requirements.in by scripts/lock.sh; pins every package pip installs into .venv.']
lines += ['torch==2.13.0' if name == 'torch' else pin for name, pin in pins]  # the CPU build's +cpu tag dropped
open(sys.argv[1], 'w').write('\n'.join(lines) + '\n')
PY
echo "wrote $repo/requirements.lock"

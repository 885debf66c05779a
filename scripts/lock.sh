#!/usr/bin/env bash
# Regenerate requirements.lock from requirements.in in a throw-away venv.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3.11 -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install -q --upgrade pip
"$tmp/venv/bin/pip" install -q -r "$repo/requirements.in"
{
  echo "# Generated from requirements.in by scripts/lock.sh; pins every package installed into .venv."
  "$tmp/venv/bin/pip" freeze --all | grep -v -E '^(pip|wheel)==' | sed -E 's/^torch==([0-9.]+)\+cpu$/torch==\1/'
} > "$repo/requirements.lock"
echo "wrote $repo/requirements.lock"

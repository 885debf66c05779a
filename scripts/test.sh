#!/usr/bin/env bash
# The test suite in its two tiers (pytest.ini, conftest.py):
#   scripts/test.sh            every test: the unit tier in parallel (pytest-xdist), then the graph tier one at a time
#   scripts/test.sh --check    the unit tier alone, without the slow tests: the cores, in about a minute or two
#   scripts/test.sh -- ARGS    extra pytest arguments for both runs (e.g. -x, -k name)
# Each run writes JUnit XML to runs/test/; at the end the 25 slowest tests of the whole run are printed and
# written to runs/test/slowest.md (tests/slowest.md is the committed copy of an idle machine's full run).
# Graph tests run one at a time: they start node processes with deadlines, and share the machine with nothing.
set -eo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
check=0
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --check) check=1; shift ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "scripts/test.sh: unknown argument '$1' (--check, or -- PYTEST ARGS)" >&2; exit 2 ;;
  esac
done
# shellcheck disable=SC1091
source "$repo/setup.bash"
out=runs/test
mkdir -p "$out"
rm -f "$out"/*.xml
# Workers for the unit tier: the cores, at most 4 (each worker imports torch, PyBullet and CasADi).
cores=$(nproc 2>/dev/null || echo 2)
workers=$(( cores < 2 ? 2 : (cores > 4 ? 4 : cores) ))
status=0
if [ "$check" = 1 ]; then
  python -m pytest -m 'unit and not slow' -n "$workers" --dist loadscope --junitxml="$out/unit.xml" "${extra[@]}" ||
    status=$?
else
  python -m pytest -m unit -n "$workers" --dist loadscope --junitxml="$out/unit.xml" "${extra[@]}" || status=$?
  python -m pytest -m graph --junitxml="$out/graph.xml" "${extra[@]}" || status=$?
fi
python scripts/test_durations.py "$out"/*.xml --out "$out/slowest.md" || true
exit "$status"

#!/usr/bin/env bash
# The test suite in its two tiers (pytest.ini, conftest.py):
#   scripts/test.sh            every test, in one pytest run on pytest-xdist workers: the graph tests all on one
#                              worker, one at a time (--dist loadgroup), the unit tests on the others
#   scripts/test.sh --check    the unit tier alone, without the slow tests: the cores, in about a minute or two
#   scripts/test.sh -- ARGS    extra pytest arguments (e.g. -x, -k name)
# Each run writes JUnit XML to runs/test/; at the end the 25 slowest tests of the whole run are printed and
# written to runs/test/slowest.md (tests/slowest.md is the committed copy of an idle machine's full run).
# No two graph tests ever run at once (each starts node processes with deadlines); a graph test shares the
# machine only with the unit tests of the other workers, as it would with any other work on the machine.
set -eo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
check=0
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --check) check=1; shift ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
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
  python -m pytest -m 'unit and not slow' -n "$workers" --dist loadgroup --junitxml="$out/unit.xml" "${extra[@]}" ||
    status=$?
else
  python -m pytest -n "$workers" --dist loadgroup --junitxml="$out/all.xml" "${extra[@]}" || status=$?
fi
python scripts/test_durations.py "$out"/*.xml --out "$out/slowest.md" || true
exit "$status"

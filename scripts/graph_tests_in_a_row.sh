#!/bin/bash
# Run the graph tier (every test that starts nodes: pytest -m graph) N times in a row, no reruns, and stop at the first
# failure: the evidence that they hold on a loaded machine with few cores. Load is the caller's business,
# e.g. two busy loops (`nice python -c 'while True: pass' &` twice) or a training run.
#   scripts/graph_tests_in_a_row.sh 5 [LOG_DIR]
set -u
runs=${1:-5}
logs=${2:-runs/graph-tests-in-a-row}
cd "$(dirname "$0")/.."
source setup.bash >/dev/null
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST   # setup.bash sets it too; every test picks its own ROS_DOMAIN_ID
mkdir -p "$logs"
for i in $(seq 1 "$runs"); do
  started=$(date +%s)
  load=$(cut -d' ' -f1 /proc/loadavg)
  python -m pytest -q -p no:cacheprovider -m graph > "$logs/run-$i.log" 2>&1
  status=$?
  echo "run $i: exit $status, $(tail -1 "$logs/run-$i.log"), $(( $(date +%s) - started )) s, load at start $load"
  [ $status -eq 0 ] || exit $status
done

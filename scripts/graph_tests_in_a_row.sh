#!/bin/bash
# Run the ROS-graph tests (every test that starts nodes) N times in a row, no reruns, and stop at the first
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
tests=(tests/test_graph_*.py tests/test_arbiter_*.py tests/test_sim_node.py tests/test_sim_parameters.py
       tests/test_planner_node.py tests/test_learner_node.py tests/test_bag_recorder.py tests/test_bag_replay.py
       tests/test_faults_graph.py tests/test_crash_*.py tests/test_hostile_planner_node.py
       tests/test_hostile_learner.py)
for i in $(seq 1 "$runs"); do
  started=$(date +%s)
  load=$(cut -d' ' -f1 /proc/loadavg)
  python -m pytest -q -p no:cacheprovider "${tests[@]}" > "$logs/run-$i.log" 2>&1
  status=$?
  echo "run $i: exit $status, $(tail -1 "$logs/run-$i.log"), $(( $(date +%s) - started )) s, load at start $load"
  [ $status -eq 0 ] || exit $status
done

#!/usr/bin/env bash
# The equivalence runs: CoTO-PPO trained in the graph (K lock-step groups, one learner) and in process, the
# same settings and seeds, 100k steps each. Resumable: a graph run whose learner checkpoint exists continues from
# it (the arbiters then run their episodes again from the first: give --episodes the ones still to do).
#   results/graph-training/run.sh graph SEED [K]      -> runs/graph-training/graph-k{K}-s{SEED}/
#   results/graph-training/run.sh inproc SEED         -> runs/graph-training/inproc-s{SEED}/
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
cd "$repo"
source setup.bash
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-101}     # the test suite draws 1-100 (conftest): never its domain
what=$1 seed=$2 groups=${3:-2}
case "$what" in
  graph)
    run=runs/graph-training/graph-k$groups-s$seed
    mkdir -p "$run"
    # 100,352 transitions (49 updates of 2048) need 502 episodes of 200 steps, shared by the groups.
    episodes=$(( (502 + groups - 1) / groups ))
    python - "$run" "$seed" "$groups" "$episodes" <<'PY'
import sys, yaml
run, seed, groups, episodes = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
config = yaml.safe_load(open('ros_ws/src/coto_bringup/config/graph-train.yaml'))
config['graph'].update(groups=groups, episodes=episodes, record_dir=f'{run}/recording',
                       first_seed=10_000_000 * seed)      # training seeds of their own for each run seed
config['learner']['ros__parameters'].update(out_dir=f'{run}/learner', seed=seed)
yaml.safe_dump(config, open(f'{run}/graph.yaml', 'w'), sort_keys=False)
PY
    bash scripts/launch_graph.sh "$run/graph.yaml" > "$run/launch.log" 2>&1
    ;;
  inproc)
    coto train --algo coto-ppo --steps 100000 --seed "$seed" --num-envs 2 --snapshot-every 50000 --no-progress \
      --out runs/graph-training/inproc-s$seed
    ;;
  *) echo "run.sh: graph SEED [K] | inproc SEED" >&2; exit 2 ;;
esac

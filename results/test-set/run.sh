#!/usr/bin/env bash
# The test-set evaluations of results/test-set/README.md: the shipped configurations and the references on the
# 100 test episodes (seeds 1_500_000_000 + i, `--episode-set test`), one directory each. Resumable: an evaluation
# whose summary.json exists is skipped. Then: python results/test-set/tabulate.py
set -eo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
cd "$repo"
# shellcheck disable=SC1091
source setup.bash
out=results/test-set
common=(--trials 100 --episode-set test --no-progress)
run() {
  local name=$1; shift
  if [ -f "$out/$name/summary.json" ]; then echo "skip $name"; return; fi
  echo "== $name"
  coto evaluate "$@" "${common[@]}" --out "$out/$name" | tail -1
}
# The references: the TO alone (each planner preset), pure PPO's 1M policy alone.
run to-paper --mode to
run to-progress --mode to --planner-preset progress
run to-progress-pinned --mode to --planner-preset progress-pinned
run ppo1m-alone-det --mode policy --policy results/ppo/policy.pt --deterministic
run ppo1m-alone-sto --mode policy --policy results/ppo/policy.pt
# The paper's configuration: the shipped CoTO-PPO policy (1M steps), the paper's TO, the one-step rule.
run cotoppo-alone-det --mode policy --policy results/coto-ppo/policy.pt --deterministic
run cotoppo-alone-sto --mode policy --policy results/coto-ppo/policy.pt
run cotoppo-paper-onestep-det --mode coto --policy results/coto-ppo/policy.pt --deterministic
run cotoppo-paper-onestep-sto --mode coto --policy results/coto-ppo/policy.pt
run ppo1m-paper-onestep-det --mode coto --policy results/ppo/policy.pt --deterministic
run ppo1m-paper-onestep-sto --mode coto --policy results/ppo/policy.pt
# The main job: pure PPO's 1M policy, the progress TO, the horizon comparison (graph.yaml).
run ppo1m-progress-horizon-det --mode coto --policy results/ppo/policy.pt --deterministic --planner-preset progress \
  --arbitration horizon
run ppo1m-progress-onestep-det --mode coto --policy results/ppo/policy.pt --deterministic --planner-preset progress
# The beyond-the-paper CoTO-PPO policy (results/coto-horizon: 300k steps with the look-ahead comparison).
run horizon300k-alone-det --mode policy --policy results/coto-horizon/policy.pt --deterministic
run horizon300k-progress-horizon-det --mode coto --policy results/coto-horizon/policy.pt --deterministic \
  --planner-preset progress --arbitration horizon
run horizon300k-progress-onestep-det --mode coto --policy results/coto-horizon/policy.pt --deterministic \
  --planner-preset progress
python results/test-set/tabulate.py

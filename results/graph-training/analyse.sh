#!/usr/bin/env bash
# Graph against in-process training: audit the graph runs' recordings, evaluate every final policy on the same
# 50 held-out episodes (CoTO-PPO deterministic, the paper's TO, one-step), compare them paired, draw the curves.
# Needs the runs of run.sh in runs/graph-training/. Writes into results/graph-training/.
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
cd "$repo"
source setup.bash
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-74}
out=results/graph-training
runs=runs/graph-training
mkdir -p "$out/eval" "$out/audit"
for s in 0 1; do
  coto training-audit "$runs/graph-k2-s$s/recording/graph.mcap" --learner-dir "$runs/graph-k2-s$s/learner" \
    > "$out/audit/graph-k2-s$s.txt" || true          # the summary says which check failed, if one did
  for name in inproc-s$s graph-k2-s$s; do
    policy=$runs/$name/policy.pt
    [ -f "$policy" ] || policy=$runs/$name/learner/policy.pt
    [ -f "$out/eval/$name/episodes.csv" ] || \
      coto evaluate --mode coto --policy "$policy" --deterministic --trials 50 --no-progress --out "$out/eval/$name"
  done
  for name in inproc-s$s graph-k2-s$s/learner; do
    mkdir -p "$out/runs/$name"
    cp "$runs/$name/progress.csv" "$out/runs/$name/"
  done
done
python scripts/paired.py "$out"/eval/graph-k2-s0/episodes.csv "$out"/eval/graph-k2-s1/episodes.csv \
  --against "$out"/eval/inproc-s0/episodes.csv "$out"/eval/inproc-s1/episodes.csv > "$out/paired.txt"
python scripts/training_curves.py --title 'CoTO-PPO trained in the graph (2 lock-step groups) and in process (2 envs), 100k steps' \
  --group "in process, 2 envs=$out/runs/inproc-s0,$out/runs/inproc-s1" \
  --group "graph, K = 2 groups=$out/runs/graph-k2-s0/learner,$out/runs/graph-k2-s1/learner" \
  --out "$out/curves.png" > "$out/curves.json"

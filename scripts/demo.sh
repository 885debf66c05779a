#!/usr/bin/env bash
# The main job (`make demo`): the node graph (sim, planner, learner, arbiter, recorder) drives CarFlagRun in
# lock-step for a few episodes with the shipped CoTO-PPO policy, records every topic to MCAP, then prints
# the report of that log (per-episode reward, share of policy actions, solve times, latencies; PNG plots).
# Then the beyond-the-paper configuration (results/coto-horizon/README.md) drives the same episodes in
# process: its policy and the `progress` TO under the horizon comparison, which the graph does not offer.
# While the graph runs, every topic is served live to Foxglove (coto_bag live_view): the address to open is printed
# first; if its port is taken the demo says so and runs without it (--no-live-view: never start it).
#   scripts/demo.sh [--episodes N] [--groups K] [--policy-file F] [--out DIR] [--live-view-port P] [--no-live-view]
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# shellcheck disable=SC1091
source "$repo/setup.bash"
# The demo runs on this machine: it does not take the multi-host opt-in (the launcher would, from this variable).
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST COTO_DISCOVERY_RANGE=LOCALHOST
# A domain of its own unless you chose one: a free one here (coto_ros.domain), never another graph's.
ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(python -m coto_ros.domain)}
export ROS_DOMAIN_ID

episodes=3; groups=1; policy="results/coto-ppo/policy.pt"; out="$repo/runs/demo"; live_view=1
LIVE_VIEW_HOST=127.0.0.1; LIVE_VIEW_PORT=8765           # coto_bag live_view's defaults
while [ $# -gt 0 ]; do
  case "$1" in
    --episodes) episodes=$2; shift 2 ;;
    --groups) groups=$2; shift 2 ;;
    --policy-file) policy=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --no-live-view) live_view=0; shift ;;
    --live-view-port) LIVE_VIEW_PORT=$2; shift 2 ;;
    *) echo "demo: unknown argument $1" >&2; exit 2 ;;
  esac
done
rm -rf "$out"; mkdir -p "$out"
echo "== coto demo: $groups group(s) x $episodes episode(s), policy $policy, output $out, ROS_DOMAIN_ID=$ROS_DOMAIN_ID"
live_args=()
if [ "$live_view" = 1 ]; then
  # Free if a server could bind it now (SO_REUSEADDR, as servers bind: a closed connection's TIME_WAIT is no owner).
  if python - "$LIVE_VIEW_HOST" "$LIVE_VIEW_PORT" <<'PY'
import socket, sys
with socket.socket() as probe:
    probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        probe.bind((sys.argv[1], int(sys.argv[2])))
    except OSError:
        sys.exit(1)
PY
  then
    live_args=(--live-view-port "$LIVE_VIEW_PORT")
    echo "== live view: in Foxglove, Open connection -> Foxglove WebSocket -> ws://$LIVE_VIEW_HOST:$LIVE_VIEW_PORT" \
         "(layout: docs/foxglove/coto-layout.json)"
  else
    echo "== live view: $LIVE_VIEW_HOST:$LIVE_VIEW_PORT is taken (another live view?); the demo runs without it"
  fi
fi
"$repo/scripts/launch_graph.sh" --episodes "$episodes" --groups "$groups" --policy-file "$policy" \
  --record-dir "$out/mcap" "${live_args[@]}"
log="$out/mcap/graph.mcap"
if [ ! -s "$log" ]; then echo "demo: no MCAP file was written under $out/mcap" >&2; exit 1; fi
echo "== report of $log"
coto report "$log" --out "$out/report"
echo "== beyond the paper, in process: results/coto-horizon/policy.pt with the progress TO, arbitration horizon"
coto evaluate --mode coto --policy "$repo/results/coto-horizon/policy.pt" --deterministic --planner-preset progress \
  --arbitration horizon --trials "$episodes" --out "$out/horizon" --no-progress
python - "$out/horizon/episodes.csv" <<'PY'
import csv, sys
for row in csv.DictReader(open(sys.argv[1])):
    print(f"episode {int(row['episode']) + 1} (seed {row['seed']}): {float(row['episode_return']):.3f} m, "
          f"{row['goals_reached']} flags, policy share {float(row['policy_share']):.3f}")
PY

#!/usr/bin/env bash
# The main job (`make demo`): the node graph (sim, planner, continuation, learner, arbiter, recorder) drives CarFlagRun in
# lock-step for a few episodes with the controller that is best on the test set (ros_ws/src/coto_bringup/config/graph.yaml:
# pure PPO's 1M policy and the `progress` TO under the horizon comparison), records every topic to MCAP, prints the
# report of that log (per-episode reward, share of policy actions, solve times, latencies; PNG plots), and then the
# in-process evaluation of the same seeds with the same configuration beside the graph's returns (equal on an idle
# machine; where a degraded step made them differ, which step and why: coto_bringup.check).
# While the graph runs, every topic is served live to Foxglove (coto_bag live_view): the address to open is printed
# first; if its port is taken the demo says so and runs without it (--no-live-view: never start it).
#   scripts/demo.sh [--config FILE | --paper] [--episodes N] [--groups K] [--policy-file F] [--out DIR]
#                   [--live-view-port P] [--no-live-view]
# --paper: the paper's configuration (graph-paper.yaml: the shipped CoTO-PPO policy, the paper's TO, one-step rule).
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# shellcheck disable=SC1091
source "$repo/setup.bash"
# The demo runs on this machine: it does not take the multi-host opt-in (the launcher would, from this variable).
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST COTO_DISCOVERY_RANGE=LOCALHOST
# A domain of its own unless you chose one: a free one here (coto_ros.domain), never another graph's.
ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(python -m coto_ros.domain)}
export ROS_DOMAIN_ID

config="$repo/ros_ws/src/coto_bringup/config/graph.yaml"
episodes=3; groups=1; policy=""; out="$repo/runs/demo"; live_view=1
LIVE_VIEW_HOST=127.0.0.1; LIVE_VIEW_PORT=8765           # coto_bag live_view's defaults
while [ $# -gt 0 ]; do
  case "$1" in
    --config) config=$2; shift 2 ;;
    --paper) config="$repo/ros_ws/src/coto_bringup/config/graph-paper.yaml"; shift ;;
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
policy_args=()
[ -n "$policy" ] && policy_args=(--policy-file "$policy")
echo "== coto demo: ${config#"$repo"/}, $groups group(s) x $episodes episode(s)${policy:+, policy $policy}," \
     "output $out, ROS_DOMAIN_ID=$ROS_DOMAIN_ID"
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
"$repo/scripts/launch_graph.sh" "$config" --episodes "$episodes" --groups "$groups" "${policy_args[@]}" \
  --record-dir "$out/mcap" "${live_args[@]}"
log="$out/mcap/graph.mcap"
if [ ! -s "$log" ]; then echo "demo: no MCAP file was written under $out/mcap" >&2; exit 1; fi
echo "== report of $log"
coto report "$log" --out "$out/report"
echo "== the graph beside the in-process evaluation of the same seeds and configuration (coto_bringup.check)"
check_args=()
[ -n "$policy" ] && check_args=(--policy-file "$policy")
python -m coto_bringup.check "$config" "$log" --repo-root "$repo" --episodes "$episodes" "${check_args[@]}" | \
  head -n -1

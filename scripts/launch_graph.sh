#!/usr/bin/env bash
# Start the whole coto graph (recorder, learner, K x {sim, planner, arbiter}) from a YAML config; stop it
# cleanly on Ctrl-C / SIGTERM, or when every arbiter has finished its episodes (lock-step).
#
#   scripts/launch_graph.sh [CONFIG.yaml] [--groups K] [--episodes N] [--policy-file F] [--real-time]
#                           [--train] [--no-record] [--live-view] [--live-view-port PORT] [--record-dir DIR]
#                           [--duration SECONDS] [--control-nice N]
#                           [--control-rt PRIORITY]
#
# --control-nice N starts the control loop (sim, planner, learner, arbiters) at niceness N (-20..19; below 0
# needs root or CAP_SYS_NICE, else the processes run at the default and their logs say why): on a busy
# machine the scheduler then serves them before the recorder and everything else, fewer missed periods.
# --control-rt PRIORITY runs the control loop under SCHED_FIFO at PRIORITY (1..98; needs root or
# CAP_SYS_NICE, checked before anything starts): it preempts every ordinary process the moment it is ready.
# The sims, the graph's clocks, run one above, so no planner or learner of equal priority holds them back.
# The kernel's RT throttling (sched_rt_runtime_us) still leaves the rest of the machine 5% of each second.
# --live-view serves every topic to Foxglove on ws://127.0.0.1:8765 (coto_bag live_view; --live-view-port: another
# port); if it cannot start (the port is taken) the launcher says so in one line and the graph runs without it.
# Default config: ros_ws/src/coto_bringup/config/graph.yaml. Each process logs to RUN_DIR/logs/<name>.log.
# Nothing is left behind: processes get SIGINT (arbiters first, recorder last), then SIGKILL after a grace
# period, and Fast DDS shared-memory files that no live process holds are removed.
# DDS discovery stays on this machine (LOCALHOST) unless COTO_DISCOVERY_RANGE=SUBNET (a graph across hosts).
set -uo pipefail

# A shell started with SIGINT ignored (a background job of a non-interactive shell, nohup, a daemon) can
# neither trap it nor give it back to the nodes (POSIX: a signal ignored on entry stays ignored): Ctrl-C or
# `kill -INT` would do nothing at all. Start again with the default dispositions, once.
sigint_ignored() {
  local mask
  mask=$(awk '/^SigIgn:/ {print $2}' /proc/$$/status 2>/dev/null) || return 1
  [ -n "$mask" ] && (( 0x$mask & 0x2 ))
}
if [ -z "${COTO_LAUNCH_SIGNALS_RESET:-}" ] && sigint_ignored; then
  if env --default-signal=INT true 2>/dev/null; then     # coreutils >= 8.31
    exec env --default-signal=INT,QUIT COTO_LAUNCH_SIGNALS_RESET=1 bash "${BASH_SOURCE[0]}" "$@"
  fi
  echo "[launch] warning: started with SIGINT ignored and this env cannot reset it: stop the graph with" \
       "SIGTERM (kill -TERM $$), Ctrl-C will not reach it" >&2
fi
unset COTO_LAUNCH_SIGNALS_RESET

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# shellcheck disable=SC1091
source "$repo/setup.bash" || exit 1
# Every process gets LOCALHOST, whatever ROS_AUTOMATIC_DISCOVERY_RANGE the caller had. The one documented opt-in
# (README, Networking and security) widens it, out loud: COTO_DISCOVERY_RANGE=SUBNET. Nothing else is taken.
case "${COTO_DISCOVERY_RANGE:-LOCALHOST}" in
  LOCALHOST) export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ;;
  SUBNET)
    export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
    echo "[launch] warning: COTO_DISCOVERY_RANGE=SUBNET: every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET;" \
         "DDS discovery multicasts to your network (ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}). Unset COTO_DISCOVERY_RANGE" \
         "to keep the graph on this machine." >&2 ;;
  *) echo "launch_graph: COTO_DISCOVERY_RANGE must be LOCALHOST or SUBNET, not '$COTO_DISCOVERY_RANGE'" >&2; exit 2 ;;
esac

config="$repo/ros_ws/src/coto_bringup/config/graph.yaml"
if [ $# -gt 0 ] && [ "${1#--}" = "$1" ]; then config=$1; shift; fi
plan_args=()
duration=0
record_dir=""
control_nice=""
control_rt=""
while [ $# -gt 0 ]; do
  case "$1" in
    --duration) duration=$2; shift 2 ;;
    --record-dir) record_dir=$2; plan_args+=("$1" "$2"); shift 2 ;;
    --groups|--episodes|--policy-file|--live-view-port) plan_args+=("$1" "$2"); shift 2 ;;
    --real-time|--lock-step|--train|--no-record|--live-view) plan_args+=("$1"); shift ;;
    --control-nice)
      case "${2:-}" in -[0-9]|-1[0-9]|-20|[0-9]|1[0-9]) control_nice=$2 ;;
        *) echo "launch_graph: --control-nice takes an integer from -20 to 19, not '${2:-}'" >&2; exit 2 ;; esac
      shift 2 ;;
    --control-rt)
      case "${2:-}" in [1-9]|[1-8][0-9]|9[0-8]) control_rt=$2 ;;
        *) echo "launch_graph: --control-rt takes a priority from 1 to 98, not '${2:-}'" >&2; exit 2 ;; esac
      shift 2 ;;
    -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
    *) echo "launch_graph: unknown argument $1" >&2; exit 2 ;;
  esac
done

# The sims' priority is the highest asked for: if that one is allowed, all are.
if [ -n "$control_rt" ] && ! chrt -f $((control_rt + 1)) true 2>/dev/null; then
  echo "launch_graph: --control-rt $control_rt: this user may not use SCHED_FIFO at $((control_rt + 1)) (needs" \
       "root or CAP_SYS_NICE, or RLIMIT_RTPRIO >= $((control_rt + 1))); try --control-nice" >&2
  exit 2
fi

run_dir=$(mktemp -d "${TMPDIR:-/tmp}/coto-graph.XXXXXX")
mkdir -p "$run_dir/logs"
shm_before="$run_dir/shm-before"
ls -1 /dev/shm 2>/dev/null | sort > "$shm_before"

if ! plan=$(python -m coto_bringup.graph "$config" --params-dir "$run_dir/params" --repo-root "$repo" \
              "${plan_args[@]}"); then
  exit 2
fi

set -m  # each process in its own process group: Ctrl-C reaches this script only, which stops them in order
names=(); pids=()
while IFS=$'\t' read -r name command; do
  [ -n "$name" ] || continue
  log="$run_dir/logs/${name//\//_}.log"
  prefix=""
  if [ "$name" != recorder ]; then
    [ -n "$control_nice" ] && prefix="nice -n $control_nice "
    if [ -n "$control_rt" ]; then
      if [[ $name == */sim ]]; then prefix="${prefix}chrt -f $((control_rt + 1)) "
      else prefix="${prefix}chrt -f $control_rt "; fi
    fi
  fi
  bash -c "exec $prefix$command" > "$log" 2>&1 &
  names+=("$name"); pids+=($!)
  echo "[launch] $name (pid $!): $command"
done <<< "$plan"

alive() { [ "$1" != 0 ] && kill -0 "$1" 2>/dev/null; }

stop_all() {
  trap '' INT TERM
  echo "[launch] stopping the graph"
  # Arbiters first (no new commands), then the rest, the recorder last so it records everything.
  local order=() i
  for i in "${!names[@]}"; do [[ ${names[$i]} == */arbiter ]] && order+=("$i"); done
  for i in "${!names[@]}"; do [[ ${names[$i]} != */arbiter && ${names[$i]} != recorder ]] && order+=("$i"); done
  for i in "${!names[@]}"; do [[ ${names[$i]} == recorder ]] && order+=("$i"); done
  for i in "${order[@]}"; do
    alive "${pids[$i]}" || continue
    kill -INT "${pids[$i]}" 2>/dev/null
    for _ in $(seq 100); do alive "${pids[$i]}" || break; sleep 0.1; done
    if alive "${pids[$i]}"; then
      echo "[launch] ${names[$i]} ignored SIGINT for 10 s: SIGKILL" >&2
      kill -KILL "${pids[$i]}" 2>/dev/null
    fi
    wait "${pids[$i]}" 2>/dev/null
  done
  # Fast DDS leaves shared-memory segments behind when a participant is killed; remove the new ones no live
  # process holds. Held = mapped or open: Fast DDS keeps its *_el lock files open, not mapped, and deleting a
  # live participant's lock file (e.g. of another graph started meanwhile) breaks its zombie detection. The
  # files are listed before the holders are read, so a file being created right now is already open.
  local new held f
  new=$(comm -13 "$shm_before" <(ls -1 /dev/shm 2>/dev/null | sort))
  held=$( { cat /proc/[0-9]*/maps 2>/dev/null | grep -o '/dev/shm/[^ ]*'
            find /proc/[0-9]*/fd -maxdepth 1 -lname '/dev/shm/*' -printf '%l\n' 2>/dev/null; } | sort -u)
  while read -r f; do
    case "$f" in fastrtps_*|fast_datasharing*|sem.fastrtps_*)
      grep -qxF "/dev/shm/$f" <<< "$held" || rm -f "/dev/shm/$f" ;;
    esac
  done <<< "$new"
  echo "[launch] logs: $run_dir/logs"
}
trap 'stop_all; exit 130' INT
trap 'stop_all; exit 143' TERM

status=0
started=$SECONDS
while true; do
  arbiters_left=0
  for i in "${!names[@]}"; do
    # pid 0: already reaped (an arbiter done with its episodes, or a process that died). `wait 0` would answer
    # 127 and fail a graph whose first arbiter finished before the others.
    if [ "${pids[$i]}" != 0 ] && ! alive "${pids[$i]}"; then
      if [[ ${names[$i]} == */arbiter ]]; then
        wait "${pids[$i]}"; rc=$?
        [ "$rc" -ne 0 ] && { echo "[launch] ${names[$i]} exited with $rc" >&2; status=1; }
        pids[$i]=0
      elif [ "${names[$i]}" = live_view ]; then
        # Only for people to watch: the graph carries on without it (e.g. its port was taken meanwhile).
        echo "[launch] live_view stopped, the graph carries on without the live view:" \
             "$(grep -v '^\s*$' "$run_dir/logs/live_view.log" | tail -n 1)" >&2
        wait "${pids[$i]}" 2>/dev/null; pids[$i]=0
      else
        echo "[launch] ${names[$i]} died; last lines of its log:" >&2
        tail -n 20 "$run_dir/logs/${names[$i]//\//_}.log" >&2
        pids[$i]=0; status=1
      fi
    fi
    [[ ${names[$i]} == */arbiter ]] && [ "${pids[$i]}" != 0 ] && arbiters_left=$((arbiters_left + 1))
  done
  [ "$arbiters_left" -eq 0 ] && break
  [ "$status" -ne 0 ] && break
  if [ "$duration" != 0 ] && [ $((SECONDS - started)) -ge "${duration%.*}" ]; then break; fi
  sleep 0.2
done
stop_all
exit $status

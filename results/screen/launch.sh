#!/bin/bash
# usage: launch_screen.sh NAME SEED PRESET [--set ...]
cd /work/main; source setup.bash >/dev/null
name=$1; seed=$2; preset=$3; shift 3
dir=runs/screen/$name-s$seed
if [ -f $dir/checkpoint.pt ]; then
  exec nice -n 10 coto train --resume $dir --stop-at 150000 --snapshot-every 50000 --no-progress >> $dir.log 2>&1
else
  exec nice -n 10 coto train --algo coto-ppo --steps 300000 --stop-at 150000 --snapshot-every 50000 --seed $seed --out $dir --planner-preset $preset "$@" --no-progress > $dir.log 2>&1
fi

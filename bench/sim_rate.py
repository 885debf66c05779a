#!/usr/bin/env python3
"""The real-time sim's control rate: how close to 20 Hz its timer steps and publishes, as a subscriber sees it.

Usage: ``.venv/bin/python bench/sim_rate.py [--seconds 10] [--warmup 2]``

The sim node runs as its own process (``python -m coto_sim.sim_node``, what ``ros2 run coto_sim sim`` starts)
with ``real_time:=true`` and no commander (its watchdog brakes throughout, which costs the same physics as
driving). A probe in this process subscribes ``odom`` and, after a warm-up, records for ``--seconds``:

* ``rate_hz``             odometry messages per second of arrival time;
* ``stamp_period_ms``     percentiles of the differences of consecutive header stamps (the sim's wall clock at
                          each step: what its timer achieved, whatever the delivery);
* ``arrival_period_ms``   the same for arrival times here (adds delivery and this process's scheduling);
* ``missed_periods``      control periods without a step: stamp gaps rounded to periods, minus one each.

The tests check what the sim does (it steps on its own, never faster than its period, refuses lock-step
calls); how fast a loaded machine lets it do so is measured here. The last line is one JSON object.
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a ROS_DOMAIN_ID of its own and a temporary ROS_LOG_DIR.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SIM_PACKAGE = REPO / 'ros_ws' / 'src' / 'coto_sim'
sys.path.insert(0, str(SIM_PACKAGE))

PERIOD_S = 0.05
PERCENTILES = (50, 90, 99)
NAMESPACE = '/bench_sim_rate'


def percentiles_ms(values_s) -> dict[str, float]:
    values = np.asarray(values_s, dtype=float) * 1e3
    if values.size == 0:
        return {'count': 0}
    out = {f'p{p}': round(float(np.percentile(values, p)), 3) for p in PERCENTILES}
    out.update(min=round(float(values.min()), 3), max=round(float(values.max()), 3), count=int(values.size))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=10.0, help='measured window [s] (default 10)')
    parser.add_argument('--warmup', type=float, default=2.0, help='ignored start of the stream [s] (default 2)')
    parser.add_argument('--start-timeout', type=float, default=60.0,
                        help='longest wait for the first odometry message [s] (default 60)')
    args = parser.parse_args()
    if not (args.seconds > 0 and args.warmup >= 0):
        print('sim_rate: --seconds must be > 0 and --warmup >= 0', file=sys.stderr)
        return 2

    workdir = Path(tempfile.mkdtemp(prefix='coto-bench-sim-rate-'))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 100)
    os.environ['ROS_LOG_DIR'] = str(workdir / 'roslog')
    env = dict(os.environ, PYTHONUNBUFFERED='1',
               PYTHONPATH=os.pathsep.join([str(SIM_PACKAGE)] + [p for p in sys.path if p]))

    from nav_msgs.msg import Odometry
    from coto_ros.background_node import BackgroundNode

    probe = BackgroundNode('sim_rate_probe', NAMESPACE, executor='single')
    received: list[tuple[float, float]] = []         # (arrival, stamp) in seconds
    lock = threading.Lock()

    def on_odometry(message) -> None:
        arrival = time.monotonic()
        with lock:
            received.append((arrival, message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec))
    probe.node.create_subscription(Odometry, 'odom', on_odometry, 1000)

    log_path = workdir / 'sim.log'
    with open(log_path, 'w') as log:
        sim = subprocess.Popen([sys.executable, '-m', 'coto_sim.sim_node', '--ros-args', '-r',
                                f'__ns:={NAMESPACE}', '-p', 'real_time:=true'], env=env, stdout=log,
                               stderr=subprocess.STDOUT, cwd=REPO)
    try:
        deadline = time.monotonic() + args.start_timeout
        while not received and time.monotonic() < deadline and sim.poll() is None:
            time.sleep(0.05)
        if not received:
            print(f'sim_rate: no odometry within {args.start_timeout:.0f} s:\n{log_path.read_text()[-2000:]}',
                  file=sys.stderr)
            return 1
        first = received[0][0]
        end = first + args.warmup + args.seconds
        while time.monotonic() < end and sim.poll() is None:
            time.sleep(0.05)
        if sim.poll() is not None:
            print(f'sim_rate: the sim exited with {sim.returncode}:\n{log_path.read_text()[-2000:]}',
                  file=sys.stderr)
            return 1
    finally:
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
            try:
                sim.wait(timeout=20.0)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()
        probe.close()

    with lock:
        window = [(a, s) for a, s in received if first + args.warmup <= a <= end]
    arrivals = np.array([a for a, _ in window])
    stamps = np.array([s for _, s in window])
    stamp_periods = np.diff(stamps)
    missed = int(sum(max(round(gap / PERIOD_S) - 1, 0) for gap in stamp_periods))
    duration = float(arrivals[-1] - arrivals[0]) if len(arrivals) > 1 else math.nan
    result = {
        'bench': 'sim_rate', 'seconds': args.seconds, 'warmup_s': args.warmup, 'messages': len(window),
        'rate_hz': round((len(window) - 1) / duration, 3) if duration and duration > 0 else None,
        'target_hz': 1.0 / PERIOD_S,
        'stamp_period_ms': percentiles_ms(stamp_periods),
        'arrival_period_ms': percentiles_ms(np.diff(arrivals)),
        'missed_periods': missed,
        'load_average_1min': round(os.getloadavg()[0], 2),
        'cpus': os.cpu_count(),
    }
    print(f"odometry at {result['rate_hz']} Hz (target 20), stamp period p50/p99 "
          f"{result['stamp_period_ms'].get('p50')}/{result['stamp_period_ms'].get('p99')} ms, "
          f"{missed} periods missed")
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == '__main__':
    sys.exit(main())

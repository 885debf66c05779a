#!/usr/bin/env python3
"""What K arbiter groups buy: CoTO-PPO training throughput in the graph against the in-process trainer, side
by side in one run.

Usage: ``.venv/bin/python bench/graph_training.py [--groups 1 2 3] [--updates 3] [--no-recording-variants]
[--netns] [--out FILE.json]``

Per configuration, one short training run of ``--updates`` + 1 updates of 2048 transitions, with the settings
of ``ros_ws/src/coto_bringup/config/graph-train.yaml`` (the paper's TO, one-step arbitration, PPOConfig's
defaults, a fresh policy of seed 0), in this order so that the machine's state drifts over all of them alike:

* **in process**: ``coto train --algo coto-ppo --num-envs E`` for E = 1 and 2 (2: one worker process per
  environment, both cores);
* **graph**: ``scripts/launch_graph.sh`` with K lock-step groups (sim + planner + arbiter each), the learner
  in training mode and the recorder as graph-train.yaml sets it (every topic but those made for watching:
  markers, /tf, planned paths), for each K of ``--groups``; then, for K = ``--variants-groups`` (2), the same
  graph recording every topic (what graph-train.yaml did before) and not recording at all: what the recording
  costs. And for the first K, the same graph with its sim, planners and learner on the SingleThreadedExecutor
  (the nodes' default; the launcher gives a lock-step graph the EventsExecutor): what that executor buys.

Throughput = transitions learned per second of wall time, from each run's own ``progress.csv`` (one row per
update): the median of the rows after the first (the first holds the start-up). With ``--netns`` (root), two more: K = 1 with the learner
in a network namespace of its own, joined to the robot's by a veth pair (two hosts, as tests/test_graph_netns.py
makes them), and the same nodes on one host, both UDP only and without recorder: what a network hop costs.

In process an update stops
the rollout; in the graph the arbiters keep driving while the learner updates. The ratios are to the
in-process E = 2 run of the same bench run. The recorded runs' decision records also give where the time of a
graph step goes (median plan, act and simulate round trips, solve time, decision latency per step).

Everything runs on this machine only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a ROS_DOMAIN_ID of its own); the
figures depend on the machine and its load (printed): only the ratios of one run mean anything. The last line
of the output is one JSON object.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
GRAPH_TRAIN_CONFIG = REPO / 'ros_ws' / 'src' / 'coto_bringup' / 'config' / 'graph-train.yaml'
UPDATE_TRANSITIONS = 2048
EPISODE_STEPS = 200
TARGET_RATIO = 0.6          # the goal: graph lock-step training at 0.6x in process or better


def environment() -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = env.get('COTO_BENCH_DOMAIN_ID', '101')   # tests draw 1-100 (conftest)
    env.setdefault('ROS_LOG_DIR', str(Path(tempfile.gettempdir()) / 'coto-bench-ros-log'))
    return env


def throughput(progress_csv: Path) -> dict[str, Any]:
    with progress_csv.open(newline='') as f:
        rows = list(csv.DictReader(f))
    rates = [float(r['fps']) for r in rows[1:]]
    return {'updates': len(rows), 'transitions_per_s': round(statistics.median(rates), 2) if rates else None,
            'policy_share': round(float(rows[-1]['policy_share']), 3) if rows else None}


def in_process(num_envs: int, updates: int, directory: Path) -> dict[str, Any]:
    out = directory / f'inproc-e{num_envs}'
    steps = UPDATE_TRANSITIONS * (updates + 1)
    started = time.perf_counter()
    subprocess.run([sys.executable, '-m', 'coto_cli.main', 'train', '--algo', 'coto-ppo', '--steps', str(steps),
                    '--num-envs', str(num_envs), '--seed', '0', '--snapshot-every', '0', '--no-progress',
                    '--no-tensorboard', '--out', str(out)], check=True, env=environment(), cwd=REPO,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return {'what': f'in process, {num_envs} env', 'wall_s': round(time.perf_counter() - started, 1),
            **throughput(out / 'progress.csv')}


def decision_timings(mcap: Path) -> dict[str, float]:
    """Median per-step timings [ms] of every group's decision records."""
    from coto_bag.rosbag2_mcap import Rosbag2McapReader

    reader = Rosbag2McapReader(mcap)
    topics = {c.topic for c in reader.channels().values() if c.schema_name == 'coto_interfaces/msg/Decision'}
    fields = ('planner_latency', 'learner_latency', 'simulate_latency', 'planner_solve_time', 'decision_latency')
    values: dict[str, list[float]] = {name: [] for name in fields}
    for _, msg in reader.decoded_messages(topic_filter=lambda topic: topic in topics):
        for name in fields:
            values[name].append(getattr(msg, name))
    return {f'{name}_ms_p50': round(1e3 * statistics.median(v), 3) for name, v in values.items() if v}


def graph(groups: int, updates: int, recording: str, directory: Path,
          server_executor: str | None = None) -> dict[str, Any]:
    """``recording``: 'training' (graph-train.yaml's recorder), 'everything' (no topic excluded) or 'none';
    ``server_executor``: the sim's, planners' and learner's executor (None: the launcher's, events)."""
    run = directory / f'graph-k{groups}-{recording}' if server_executor is None else \
        directory / f'graph-k{groups}-{recording}-{server_executor}'
    config = yaml.safe_load(GRAPH_TRAIN_CONFIG.read_text())
    if server_executor is not None:
        for node_type in ('sim', 'planner', 'learner'):
            section = config.setdefault(node_type, {}) or {}
            config[node_type] = section
            section.setdefault('ros__parameters', {})['executor'] = server_executor
    transitions = UPDATE_TRANSITIONS * (updates + 1)
    record = recording != 'none'
    config['graph'].update(groups=groups, episodes=-(-transitions // (EPISODE_STEPS * groups)), record=record,
                           record_dir=str(run / 'recording'))
    if recording == 'everything':
        config['recorder']['ros__parameters']['exclude_regex'] = ''
    config['learner']['ros__parameters'].update(out_dir=str(run / 'learner'), snapshot_every=0, tensorboard=False)
    run.mkdir(parents=True)
    (run / 'graph.yaml').write_text(yaml.safe_dump(config, sort_keys=False))
    started = time.perf_counter()
    with (run / 'launch.log').open('w') as log:
        subprocess.run(['bash', str(REPO / 'scripts' / 'launch_graph.sh'), str(run / 'graph.yaml')], check=True,
                       env=environment(), cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    what = f'graph, K = {groups}' + {'training': '', 'everything': ', every topic', 'none': ', no recorder'}[recording]
    if server_executor is not None:
        what += f', servers {server_executor}'
    result = {'what': what, 'recording': recording, 'wall_s': round(time.perf_counter() - started, 1),
              **throughput(run / 'learner' / 'progress.csv')}
    if record:
        result.update(decision_timings(run / 'recording' / 'graph.mcap'))
    return result


def graph_hosts(updates: int, two_hosts: bool, directory: Path) -> dict[str, Any]:
    """K = 1 started node by node (UDP only, no recorder): the learner on a host of its own (a network namespace
    joined by a veth pair, SUBNET discovery) or on the robot's."""
    sys.path.insert(0, str(REPO / 'tests'))
    import test_graph_netns as netns
    from graph_harness import NodeProcess, node_environment, wait_until

    run = directory / ('graph-k1-two-hosts' if two_hosts else 'graph-k1-one-host')
    episodes = -(-UPDATE_TRANSITIONS * (updates + 1) // EPISODE_STEPS)
    os.environ.update(environment())
    if two_hosts:
        netns.make_namespaces()
    try:
        robot_ns, learner_ns = (netns.ROBOT_NS, netns.LEARNER_NS) if two_hosts else (None, None)

        def node(name, executable, ns, args):
            env = node_environment(udp_only=True, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET' if two_hosts else 'LOCALHOST')
            process = NodeProcess(name, executable, args, run / 'logs', env=env)
            if ns is not None:
                process.argv = ['ip', 'netns', 'exec', ns, *process.argv]
            return process
        group = ['-r', '__ns:=/g0']
        nodes = [node('learner', 'learner', learner_ns, ['-p', 'training:=true', '-p', f'out_dir:={run / "learner"}',
                                                         '-p', 'tensorboard:=false', '-p', 'ppo.total_steps:=100000']),
                 node('sim', 'sim', robot_ns, group + ['-p', 'real_time:=false']),
                 node('planner', 'planner', robot_ns, group),
                 node('arbiter', 'arbiter', robot_ns, group + [
                     '-r', 'act:=/act', '-r', 'transition:=/transition', '-p', 'lock_step:=true',
                     '-p', f'episodes:={episodes}', '-p', 'first_seed:=0', '-p', 'deterministic:=false',
                     '-p', 'learner_timeout_s:=0.2', '-p', 'planner_timeout_s:=0.2', '-p', 'simulate_timeout_s:=0.2'])]
        started = time.perf_counter()
        for process in nodes:
            process.start()
        try:
            if not wait_until(lambda: not nodes[-1].alive, 3600.0, poll=0.5):
                raise RuntimeError('the arbiter did not finish its episodes within an hour')
        finally:
            for process in reversed(nodes):
                process.interrupt(timeout=60.0)
        what = 'graph, K = 1, learner on another host' if two_hosts else 'graph, K = 1, one host, UDP only'
        return {'what': what, 'wall_s': round(time.perf_counter() - started, 1),
                **throughput(run / 'learner' / 'progress.csv')}
    finally:
        if two_hosts:
            netns.remove_namespaces()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--groups', type=int, nargs='+', default=[1, 2, 3], help='K values to run (default 1 2 3)')
    parser.add_argument('--updates', type=int, default=3, help='updates measured per run, after the first')
    parser.add_argument('--no-recording-variants', action='store_true',
                        help='skip the graph recording every topic and recording none')
    parser.add_argument('--variants-groups', type=int, default=2,
                        help='K of the recording variants (default 2: the machine is busy, recording costs CPU)')
    parser.add_argument('--no-executor-variant', action='store_true',
                        help='skip the graph of the first K with the sim, planners and learner on the '
                             'SingleThreadedExecutor (the nodes\' default; the launcher runs them on events)')
    parser.add_argument('--netns', action='store_true',
                        help='also K = 1 with the learner on another host (network namespaces; needs root)')
    parser.add_argument('--out', default=None, help='also write the JSON here')
    args = parser.parse_args()
    if any(k < 1 for k in args.groups) or args.updates < 1:
        parser.error('--groups take K >= 1 and --updates >= 1')
    print(f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores', flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix='coto-bench-graph-training-') as tmp:
        directory = Path(tmp)
        rows.append(in_process(1, args.updates, directory))
        print(rows[-1], flush=True)
        for k in args.groups:
            rows.append(graph(k, args.updates, 'training', directory))
            print(rows[-1], flush=True)
            if k == args.groups[0]:
                rows.append(in_process(2, args.updates, directory))
                print(rows[-1], flush=True)
                if not args.no_executor_variant:
                    rows.append(graph(k, args.updates, 'training', directory, server_executor='single'))
                    print(rows[-1], flush=True)
        if not args.no_recording_variants:
            for recording in ('everything', 'none'):
                rows.append(graph(args.variants_groups, args.updates, recording, directory))
                print(rows[-1], flush=True)
        if args.netns:
            for two_hosts in (False, True):
                rows.append(graph_hosts(args.updates, two_hosts, directory))
                print(rows[-1], flush=True)
    reference = next(r for r in rows if r['what'] == 'in process, 2 env')['transitions_per_s']
    print(f"\n{'run':<36}{'transitions/s':>15}{'vs in process (2 env)':>24}")
    for row in rows:
        row['ratio'] = round(row['transitions_per_s'] / reference, 3) if row['transitions_per_s'] else None
        print(f"{row['what']:<36}{row['transitions_per_s']:>15.1f}{row['ratio']:>24.2f}")
    result = {'bench': 'graph_training', 'updates': args.updates, 'runs': rows,
              'target_ratio': TARGET_RATIO, 'load_average_end': round(os.getloadavg()[0], 2),
              'cores': os.cpu_count()}
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + '\n')
    print(json.dumps(result), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""CoTO-PPO step costs, side by side in one run: in process vs its floor, the ROS graph vs in process, real time.

Usage: ``.venv/bin/python bench/coto.py [--rounds 3] [--realtime-seconds 120] [--policy FILE] [--skip ...]``
(``--realtime-seconds 20`` for a smoke run; ``--graph-variants default`` runs only the shipped arbiter).

(a) **In process**: per round one evaluation episode of

    * ``coto``:  ``CoTOController.decide`` (TO controller act, policy act, ``env.simulate([a_TO, a_RL])``,
      arbitration) + ``env.step(winner)``, timed per executed step (resets excluded);
    * ``plain``: as many ``env.step`` of a TO-like action (one control step: 5 physics steps at 100 Hz);
    * ``floor``: 2 x ``plain`` + the TO controller's act + the policy's act, the last two timed inside the
      ``coto`` loop of the same round (design.md §6: two control-step simulations, one TO solve, one policy forward).

    The ``coto`` step is broken down into planner, policy, simulate, commit (``env.step``) and the rest, with
    the share of steps whose winner had to be simulated again at commit (CarFlagRun's world holds the last
    simulated candidate; the controller lists the previous winner last). Figures are medians over rounds.

(b) **ROS graph, lock-step**: ``sim``, ``planner`` and ``learner`` as ``ros2 run`` processes in a domain of
    their own (on the EventsExecutor, as ``scripts/launch_graph.sh`` runs a lock-step graph; with
    ``--graph-variants all`` once more on the SingleThreadedExecutor, with the shipped arbiter: the two side by
    side); per round and per arbiter variant, one ``ros2 run coto_arbiter arbiter`` process drives the
    round's episode (the seed of (a)'s round, same deterministic policy: identical work for every variant).
    Steps/s from the arrival times of its decision records; "vs in-proc" is the median over rounds of the
    ratio to (a)'s rate of the same round, which runs between the graph's rounds. Variants: the shipped
    arbiter (EventsExecutor, look-ahead), without look-ahead, and on the SingleThreadedExecutor. Median
    plan / act / simulate round trips, solve time and decision latency come from the decision records.
    ``--time-base sim`` runs the nodes on the sim's /clock (``use_sim_time``), as ``scripts/launch_graph.sh``
    runs a one-group lock-step graph, instead of the wall clock; ``both`` measures the shipped arbiter on each,
    the wall clock first (the row ``bench/compare_lockstep.py`` compares), in one run.

(d) **Service round trips**: two servers (SingleThreadedExecutor, EventsExecutor) answering a trivial
    ``Act`` and a ``Plan`` response of the planner's size at once, called by four client styles in this
    process (EventsExecutor or SingleThreadedExecutor spun in a thread with the caller waiting on the future,
    ``client.call()`` with a MultiThreadedExecutor, ``spin_until_future_complete``), interleaved.

(c) **ROS graph, real time**: the sim steps at 20 Hz on its timer, the arbiter reacts to its observations.
    Over ``--realtime-seconds``: obs -> command latency (sim's observation stamp to the arbiter's command
    stamp, both system clock; and to the command's arrival at a subscriber in this process), and missed
    periods: a control step the sim executed without the command decided for the step before (read from
    the sim's ``step_feedback``, which echoes the executed command with its stamp).

Every ROS process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, its own ``ROS_DOMAIN_ID`` and a temporary
``ROS_LOG_DIR``, and is stopped with SIGINT; this process records topics raw and decodes them afterwards. The
machine is shared: only figures measured side by side mean anything (the load average is printed). The last
line of the output is one JSON object.

The ROS process helpers (node processes in a private domain, the recording observer, one arbiter episode) live in
``bench/ros_harness.py``, shared with ``bench/comparisons.py``; this file holds what is measured. It stays one
file over 600 lines because its four parts are measured in one run, interleaved, and reported side by side.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for _package in ('coto_sim', 'coto_planner', 'coto_learner', 'coto_arbiter'):
    sys.path.insert(0, str(REPO / 'ros_ws' / 'src' / _package))

from coto_ros.background_node import BackgroundNode  # noqa: E402  (rclpy is imported when one is made)
from ros_harness import (PERCENTILES, Observer, RosProcesses, _domain_id, drive_one_episode,  # noqa: E402,F401
                         percentiles_ms, reason_counts)

TARGET_FLOOR_RATIO = 1.15       # CoTO step within 15% of its floor
TARGET_GRAPH_RATIO = 0.5        # ROS lock-step >= 0.5x in-process
TARGET_REALTIME_P99_MS = 10.0


# ====================================================================== (a) in process
def make_policy_file(path: Optional[str], directory: Path) -> tuple[Path, str]:
    """The policy to benchmark: ``path``, the shipped CoTO-PPO policy, or a freshly initialised one."""
    shipped = REPO / 'results' / 'coto-ppo' / 'policy.pt'
    if path:
        return Path(path).resolve(), f'{path}'
    if shipped.exists():
        return shipped, str(shipped.relative_to(REPO))
    import torch
    from coto_learner.checkpoint import save_policy_file
    from coto_learner.policy import BetaPolicy
    torch.manual_seed(0)
    policy_file = directory / 'fresh-policy.pt'
    save_policy_file(policy_file, BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7]))
    return policy_file, 'fresh (untrained, seed 0: no shipped results/coto-ppo/policy.pt)'


@dataclass
class InProcessRound:
    plain_s: float = 0.0
    plain_steps: int = 0
    coto_s: float = 0.0
    coto_steps: int = 0
    planner_s: list = field(default_factory=list)
    policy_s: list = field(default_factory=list)
    simulate_s: list = field(default_factory=list)
    commit_s: list = field(default_factory=list)
    solve_s: list = field(default_factory=list)
    resimulated: int = 0
    policy_wins: int = 0


class PlainLoop:
    """``env.step`` of a TO-like action (steer at the flag, 2 m/s): one control-step simulation, nothing else."""

    def __init__(self, seed: int) -> None:
        from coto_sim.car_flag_run import CarFlagRunEnv
        self.env = CarFlagRunEnv()
        self.seed = seed
        self.observation, _ = self.env.reset(seed=seed)

    def run(self, steps: int) -> float:
        elapsed = 0.0
        for _ in range(steps):
            action = np.array([2.0, float(np.clip(self.observation[1], -0.7, 0.7))])
            started = time.perf_counter()
            self.observation, _, terminated, truncated, _ = self.env.step(action)
            elapsed += time.perf_counter() - started
            if terminated or truncated:
                self.seed += 1
                self.observation, _ = self.env.reset(seed=self.seed)
        return elapsed


class CoTOLoop:
    """Full evaluation episodes of ``CoTOController`` + ``env.step``, timed per step (resets excluded)."""

    def __init__(self, policy_file: Path, deterministic: bool) -> None:
        from coto_arbiter.in_process import CoTOController
        from coto_learner.checkpoint import load_policy
        from coto_planner.to_controller import TOController
        from coto_sim.car_flag_run import CarFlagRunEnv
        self.env = CarFlagRunEnv()
        policy, _ = load_policy(policy_file)
        self.controller = CoTOController(TOController(), policy, deterministic=deterministic)

    def episode(self, seed: int, into: InProcessRound) -> None:
        env, controller = self.env, self.controller
        observation, _ = env.reset(seed=seed)
        controller.reset(env)
        done = False
        while not done:
            started = time.perf_counter()
            step = controller.decide(env, observation)
            action = step.verdict.action
            shadow = env._shadow  # the benchmark looks inside on purpose: did the commit need a re-simulation?
            resimulate = shadow is not None and shadow.world_holds != np.asarray(action, dtype=np.float64).tobytes()
            committing = time.perf_counter()
            observation, _, terminated, truncated, _ = env.step(action)
            ended = time.perf_counter()
            done = terminated or truncated
            into.coto_s += ended - started
            into.coto_steps += 1
            into.commit_s.append(ended - committing)
            into.planner_s.append(step.timings.planner_s)
            into.policy_s.append(step.timings.policy_s)
            into.simulate_s.append(step.timings.simulate_s)
            into.solve_s.append(float(step.planner_info.get('to_solve_time_s', math.nan)))
            into.resimulated += bool(resimulate)
            into.policy_wins += step.chose_policy


class InProcessBench:
    """(a): a plain loop and a CoTO loop, one episode (and as many plain steps) per round."""

    def __init__(self, policy_file: Path, deterministic: bool, first_seed: int) -> None:
        import torch
        torch.set_num_threads(1)
        self.plain = PlainLoop(seed=first_seed)
        self.coto = CoTOLoop(policy_file, deterministic)
        self.first_seed = first_seed
        self.coto.episode(first_seed, InProcessRound())   # warm-up: first contacts, solver caches, torch
        self.plain.run(50)
        self.rounds: list[dict[str, float]] = []

    def round(self, index: int) -> None:
        """Round ``index`` drives evaluation episode first_seed + 1 + index (the graph's rounds use it too)."""
        r = InProcessRound()
        self.coto.episode(self.first_seed + 1 + index, r)
        r.plain_s = self.plain.run(r.coto_steps)
        r.plain_steps = r.coto_steps

        def mean_ms(values) -> float:
            return 1e3 * float(np.nanmean(values))

        plain_ms = 1e3 * r.plain_s / r.plain_steps
        planner_ms, policy_ms = mean_ms(r.planner_s), mean_ms(r.policy_s)
        coto_ms = 1e3 * r.coto_s / r.coto_steps
        parts_ms = planner_ms + policy_ms + mean_ms(r.simulate_s) + mean_ms(r.commit_s)
        self.rounds.append({
            'other_ms': coto_ms - parts_ms,
            'plain_ms': plain_ms, 'coto_ms': coto_ms, 'planner_ms': planner_ms,
            'policy_ms': policy_ms, 'solve_ms': mean_ms(r.solve_s), 'simulate_ms': mean_ms(r.simulate_s),
            'commit_ms': mean_ms(r.commit_s), 'floor_ms': 2.0 * plain_ms + planner_ms + policy_ms,
            'resimulated_share': r.resimulated / r.coto_steps, 'policy_share': r.policy_wins / r.coto_steps,
            'steps': r.coto_steps,
        })

    def close(self) -> None:
        self.plain.env.close()
        self.coto.env.close()

    def summary(self) -> dict[str, Any]:
        rows = self.rounds
        # The median round of each figure (the machine is shared; a round is one 200-step episode of each).
        figures: dict[str, Any] = {key: statistics.median(row[key] for row in rows) for key in rows[0]}
        figures['coto_vs_floor'] = statistics.median(row['coto_ms'] / row['floor_ms'] for row in rows)
        figures['coto_vs_plain'] = statistics.median(row['coto_ms'] / row['plain_ms'] for row in rows)
        figures['coto_steps_per_s'] = 1e3 / figures['coto_ms']
        figures['coto_steps_per_s_by_round'] = [round(1e3 / row['coto_ms'], 2) for row in rows]
        figures['rounds'] = len(rows)
        return figures


# ====================================================================== (b) lock-step graph
#: Arbiter variants: (label, parameters). The first is the shipped configuration.
GRAPH_VARIANTS = [
    ('events executor, early requests', {'executor': 'auto', 'pipeline_requests': True}),
    ('events executor, no early requests', {'executor': 'auto', 'pipeline_requests': False}),
    ('single-threaded executor, early requests', {'executor': 'single', 'pipeline_requests': True}),
]
#: Executors of the sim, planner and learner (their ``executor`` parameter): the first is what
#: scripts/launch_graph.sh gives a lock-step graph; the second, the nodes' default, is measured with the shipped
#: arbiter only (``--graph-variants all``), side by side: what the EventsExecutor buys.
SERVER_EXECUTORS = ('events', 'single')


def bench_graph(policy_file: Path, deterministic: bool, rounds: int, first_seed: int, workdir: Path,
                variants: list, before_round=None, timeout: float = 300.0,
                server_executor: str = SERVER_EXECUTORS[0], sim_time: bool = False) -> list[dict[str, Any]]:
    """One sim, planner and learner (on ``server_executor``); per round, one arbiter process per variant runs
    the same episode. With ``sim_time`` every node runs on the sim's /clock, as the launcher's lock-step graph.

    The variants of a round drive identical episodes (same seed, same deterministic policy), one after the
    other on the same servers, so their rates compare pairwise; rounds use the seeds of (a)'s rounds, and
    ``before_round(r)`` (the in-process round r) runs between them, so (a) and (b) see the same machine.
    """
    time_base = 'sim' if sim_time else 'wall'
    namespace = f'/coto_bench_{server_executor}_{time_base}'   # one per graph of this run: no node of another answers
    processes = RosProcesses(workdir / f'graph-{server_executor}-{time_base}', _domain_id(), namespace)
    clock = {'use_sim_time': True} if sim_time else {}
    os.environ['ROS_DOMAIN_ID'] = processes.env['ROS_DOMAIN_ID']
    observer = Observer(namespace, ('episode_summary', 'decision'))
    per_variant: dict[str, list] = {label: [] for label, _ in variants}
    decisions_by_variant: dict[str, list] = {label: [] for label, _ in variants}

    def run_arbiter(parameters: dict[str, Any], seed: int) -> tuple[int, float, list]:
        intervals, seconds, decisions, _ = drive_one_episode(
            processes, observer, {'episodes': 1, 'first_seed': seed, 'deterministic': deterministic,
                                  'planner_timeout_s': 0.05, 'cold_plan_timeout_s': 0.6, 'learner_timeout_s': 0.05,
                                  'simulate_timeout_s': 0.1, **clock, **parameters}, timeout)
        return intervals, seconds, decisions

    try:
        servers = {'executor': server_executor, **clock}
        processes.start('sim', dict(servers))
        processes.start('planner', dict(servers))
        processes.start('learner', {'policy_file': str(policy_file), **servers})
        run_arbiter(variants[0][1], first_seed)                  # warm-up: servers up, first solves
        for r in range(rounds):
            if before_round is not None:
                before_round(r)
            for label, parameters in variants:
                intervals, seconds, decisions = run_arbiter(parameters, first_seed + 1 + r)
                per_variant[label].append((intervals, seconds))
                decisions_by_variant[label] += decisions
    finally:
        processes.close()
        observer.close()

    results = []
    for label, parameters in variants:
        runs = per_variant[label]
        decisions = decisions_by_variant[label]

        def median_ms(name: str, decisions=decisions) -> float:
            values = [getattr(d, name) for d in decisions if math.isfinite(getattr(d, name))]
            return 1e3 * statistics.median(values) if values else math.nan

        results.append({
            'variant': f'servers {server_executor}, arbiter {label}' + (', sim time' if sim_time else ''),
            'server_executor': server_executor, 'time_base': time_base,
            **parameters,
            'steps_per_s': sum(n for n, _ in runs) / sum(t for _, t in runs),
            'steps_per_s_by_round': [round(n / t, 2) for n, t in runs],
            'plan_rtt_ms': median_ms('planner_latency'), 'act_rtt_ms': median_ms('learner_latency'),
            'simulate_rtt_ms': median_ms('simulate_latency'), 'solve_ms': median_ms('planner_solve_time'),
            'decision_ms': median_ms('decision_latency'),
            'degraded_steps': sum(bool(d.degraded_reason) for d in decisions),
            'degraded_reasons': reason_counts(decisions),
            # Where they happened (the episode's step; the first plan of an episode is a cold solve).
            'degraded_at_steps': sorted(int(d.step) for d in decisions if d.degraded_reason),
            'policy_share': float(np.mean([d.winner == 1 for d in decisions])) if decisions else math.nan,
        })
    return results


# ====================================================================== (d) service round trips
RTT_SERVER = r'''
import sys, rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from coto_interfaces.msg import CarCommand
from coto_interfaces.srv import Act, Plan
kind = sys.argv[1]
rclpy.init(args=sys.argv)
node = rclpy.create_node('rtt_server_' + kind, namespace='/rtt_' + kind)
plan = Plan.Response(success=True, command=CarCommand(velocity=1.0, steering_angle=0.1))
plan.planned_velocities = [1.0] * 20          # what the planner's answer to the arbiter carries (N = 20; the
plan.planned_steering_angles = [0.1] * 20     # arbiter asks with omit_path, so no path)
def on_act(request, response):
    response.success = True
    response.action = [0.0, 0.0]
    return response
node.create_service(Act, 'act', on_act)
node.create_service(Plan, 'plan', lambda request, response: plan)
if kind == 'events':
    from rclpy.experimental import EventsExecutor
    executor = EventsExecutor()
else:
    executor = SingleThreadedExecutor()
executor.add_node(node)
try:
    while rclpy.ok():
        executor.spin_once(timeout_sec=0.1)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
'''
RTT_CLIENTS = ('events executor thread, worker waits on the future',
               'single-threaded executor thread, worker waits on the future',
               'multi-threaded executor thread, client.call()',
               'spin_until_future_complete (single-threaded)')


class RttClient(BackgroundNode):
    """One client way of waiting for an answer, in a context of its own."""

    def __init__(self, mode: str, servers: tuple[str, ...]) -> None:
        from coto_interfaces.srv import Act, Plan
        self.mode = mode
        executor = 'events' if mode.startswith('events') else 'multi' if mode.startswith('multi') else 'single'
        # spin_until_future_complete spins in the caller's thread; the others in the background.
        super().__init__(f'rtt_client_{RTT_CLIENTS.index(mode)}', executor=executor, num_threads=2,
                         spin=not mode.startswith('spin_until'), spin_period_s=0.1)
        self.clients = {(server, name): self.node.create_client(srv, f'/rtt_{server}/{name}')
                        for server in servers for name, srv in (('act', Act), ('plan', Plan))}
        self.requests = {'act': Act.Request(observation=[0.0] * 7), 'plan': Plan.Request()}

    def ready(self) -> bool:
        return all(client.service_is_ready() for client in self.clients.values())

    def call(self, server: str, name: str) -> float:
        client, request = self.clients[(server, name)], self.requests[name]
        started = time.perf_counter()
        if self.mode.startswith('spin_until'):
            future = client.call_async(request)
            self.executor.spin_until_future_complete(future, timeout_sec=5.0)
            ok = future.done()
        elif self.mode.startswith('multi'):
            ok = client.call(request, timeout_sec=5.0) is not None
        else:
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _f: done.set())
            ok = done.wait(5.0)
        if not ok:
            raise RuntimeError(f'{client.srv_name}: no answer within 5 s')
        return time.perf_counter() - started


def bench_rtt(workdir: Path, rounds: int, calls: int) -> list[dict[str, Any]]:
    """Round trips of a trivial Act and of a Plan-sized answer, per client waiting style and server executor,
    interleaved round after round (the servers answer at once: this is the middleware + executor cost)."""
    servers = ('single', 'events')
    processes = RosProcesses(workdir, _domain_id(), '/')
    os.environ['ROS_DOMAIN_ID'] = processes.env['ROS_DOMAIN_ID']
    samples: dict[tuple[str, str, str], list[float]] = {}
    clients: list[RttClient] = []
    try:
        for kind in servers:
            processes.add(f'rtt server {kind}', [sys.executable, '-c', RTT_SERVER, kind], log_stem=f'rtt-server-{kind}')
        clients = [RttClient(mode, servers) for mode in RTT_CLIENTS]
        deadline = time.monotonic() + 60.0
        while not all(client.ready() for client in clients):
            if time.monotonic() > deadline:
                raise RuntimeError('the round-trip servers did not appear within 60 s')
            processes.check_alive()
            time.sleep(0.05)            # discovery: a graph query, no event to wait on
        for client in clients:           # first calls: matching completes, caches warm
            for server in servers:
                for name in ('act', 'plan'):
                    for _ in range(20):
                        client.call(server, name)
        for _ in range(rounds):
            for client in clients:
                for server in servers:
                    for name in ('act', 'plan'):
                        samples.setdefault((client.mode, server, name), []).extend(
                            client.call(server, name) for _ in range(calls))
    finally:
        for client in clients:
            client.close()
        processes.close()
    return [{'client': mode, 'server_executor': server, 'service': name, **percentiles_ms(values)}
            for (mode, server, name), values in samples.items()]


# ====================================================================== (c) real time
def bench_realtime(policy_file: Path, deterministic: bool, seconds: float, workdir: Path,
                   warmup_s: float = 3.0) -> dict[str, Any]:
    namespace = '/coto_bench_rt'
    processes = RosProcesses(workdir, _domain_id(), namespace)
    os.environ['ROS_DOMAIN_ID'] = processes.env['ROS_DOMAIN_ID']
    observer = Observer(namespace, ('decision', 'observation', 'step_feedback', 'cmd'))
    try:
        processes.start('planner', {})
        processes.start('learner', {'policy_file': str(policy_file)})
        from coto_interfaces.srv import Act, Plan
        observer.wait_for_services({'plan': Plan, 'act': Act}, 120.0, processes)
        processes.start('arbiter', {'lock_step': False, 'deterministic': deterministic})
        # The sim last: its clock starts when planner and learner are serving (no start-up periods counted).
        processes.start('sim', {'real_time': True})
        started = time.monotonic()
        checked = 0
        while True:                                    # until the first decision with a TO or RL winner
            if not observer.wait_for(lambda checked=checked: len(observer.raw['decision']) > checked, 120.0, processes) or \
                    time.monotonic() - started > 120.0:
                raise RuntimeError('no decision with a TO or RL winner within 120 s of start')
            fresh = observer.messages('decision', checked)
            checked += len(fresh)
            if any(d.winner in (1, 2) for _, _, d in fresh):
                break
        start_index = observer.count('decision')
        observer.wait_for(lambda: False, warmup_s + seconds, processes)   # run for the duration
        decisions = [d for _, _, d in observer.messages('decision', start_index)]
        observations = {(m.episode, m.step): m for _, _, m in observer.messages('observation')}
        feedback = {(m.episode, m.step): m for _, _, m in observer.messages('step_feedback')}
        commands = [(ns, m) for _, ns, m in observer.messages('cmd')]
    finally:
        processes.close()
        observer.close()

    def ns(stamp) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    first_obs_ns = ns(decisions[0].executed.header.stamp) + int(warmup_s * 1e9) if decisions else 0
    decisions = [d for d in decisions if d.winner == 0 or ns(d.executed.header.stamp) >= first_obs_ns]
    decided = [d for d in decisions if d.winner != 0]
    by_step = {(d.episode, d.step): d for d in decided}
    arrival = {ns(m.header.stamp): t for t, m in commands}
    decide_latency, delivery_latency = [], []
    for key, d in by_step.items():
        observation = observations.get(key)
        if observation is None:
            continue
        obs_ns = ns(observation.header.stamp)
        decide_latency.append((ns(d.executed.header.stamp) - obs_ns) * 1e-9)
        if ns(d.executed.header.stamp) in arrival:
            delivery_latency.append((arrival[ns(d.executed.header.stamp)] - obs_ns) * 1e-9)
    # A period is missed when the sim's step (e, s+1) did not execute the command decided for (e, s).
    steps = sorted(k for k in observations if observations[k].header.stamp and ns(observations[k].header.stamp)
                   >= first_obs_ns and (k[0], k[1] + 1) in feedback)
    missed, fallback = 0, 0
    for episode, step in steps:
        executed = feedback[(episode, step + 1)].command
        decision = by_step.get((episode, step))
        if decision is None or ns(executed.header.stamp) != ns(decision.executed.header.stamp):
            missed += 1
        fallback += executed.source == 3
    periods = np.diff(sorted(ns(observations[k].header.stamp) for k in steps)) * 1e-9 if len(steps) > 1 else []
    return {
        'seconds': seconds, 'periods': len(steps), 'decisions': len(decided),
        'obs_to_cmd_decided_ms': percentiles_ms(decide_latency),
        'obs_to_cmd_delivered_ms': percentiles_ms(delivery_latency),
        'arbiter_decision_latency_ms': percentiles_ms(d.decision_latency for d in decided),
        'missed_periods': missed, 'watchdog_fallback_steps': fallback,
        'sim_absent_records': sum(d.winner == 0 for d in decisions),
        'degraded_steps': sum(bool(d.degraded_reason) for d in decided),
        'degraded_reasons': reason_counts(decided),
        'sim_period_ms': percentiles_ms(periods),
        'plan_rtt_ms': percentiles_ms(d.planner_latency for d in decided),
        'act_rtt_ms': percentiles_ms(d.learner_latency for d in decided),
        'simulate_rtt_ms': percentiles_ms(d.simulate_latency for d in decided),
        'policy_share': float(np.mean([d.winner == 1 for d in decided])) if decided else math.nan,
    }


# ====================================================================== main
def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rounds', type=int, default=3,
                        help='rounds of (a) and (b): one 200-step evaluation episode per variant each')
    parser.add_argument('--realtime-seconds', type=float, default=120.0, help='real-time run length [s]')
    parser.add_argument('--policy', help='policy file (default: results/coto-ppo/policy.pt, else a fresh one)')
    parser.add_argument('--stochastic', action='store_true', help='sample the policy instead of its mode')
    parser.add_argument('--graph-variants', choices=('default', 'all'), default='all',
                        help="'all' (default): also the arbiter without look-ahead and on the SingleThreadedExecutor, "
                             "and the sim, planner and learner on the SingleThreadedExecutor")
    parser.add_argument('--time-base', choices=('wall', 'sim', 'both'), default='wall',
                        help="(b)'s nodes on the wall clock (default), on the sim's /clock as scripts/launch_graph.sh "
                             "runs lock-step ('sim'), or the shipped arbiter on each ('both')")
    parser.add_argument('--skip', action='append', default=[], choices=('in-process', 'graph', 'rtt', 'realtime'))
    args = parser.parse_args()
    if args.rounds < 1 or args.realtime_seconds <= 0:
        parser.error('--rounds must be >= 1 and --realtime-seconds > 0')

    from coto_sim.rollout import EVALUATION_SEED_BASE
    deterministic = not args.stochastic
    workdir = Path(tempfile.mkdtemp(prefix='coto-bench-'))
    result: dict[str, Any] = {'benchmark': 'coto', 'deterministic': deterministic}
    try:
        policy_file, policy_label = make_policy_file(args.policy, workdir)
        result['policy'] = policy_label
        print(f'coto benchmark: policy {policy_label}, {"deterministic" if deterministic else "stochastic"}, '
              f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores')

        inproc_bench = None if 'in-process' in args.skip else InProcessBench(policy_file, deterministic,
                                                                            EVALUATION_SEED_BASE)
        graph = None
        if 'graph' not in args.skip:
            first_variants = GRAPH_VARIANTS if args.graph_variants == 'all' else GRAPH_VARIANTS[:1]
            runs = [(SERVER_EXECUTORS[0], first_variants, args.time_base == 'sim')]
            if args.graph_variants == 'all':
                runs += [(executor, GRAPH_VARIANTS[:1], args.time_base == 'sim') for executor in SERVER_EXECUTORS[1:]]
            if args.time_base == 'both':
                runs.append((SERVER_EXECUTORS[0], GRAPH_VARIANTS[:1], True))
            graph = []
            for server_executor, variants, sim_time in runs:
                first_round = len(inproc_bench.rounds) if inproc_bench is not None else 0
                rows = bench_graph(policy_file, deterministic, args.rounds, EVALUATION_SEED_BASE, workdir, variants,
                                   before_round=inproc_bench.round if inproc_bench is not None else None,
                                   server_executor=server_executor, sim_time=sim_time)
                for row in rows:      # the in-process rounds run between this graph's rounds: its pairs
                    row['in_process_rounds'] = [first_round, first_round + args.rounds]
                graph += rows
        elif inproc_bench is not None:
            for r in range(args.rounds):
                inproc_bench.round(r)

        inproc = None
        if inproc_bench is not None:
            inproc_bench.close()
            inproc = inproc_bench.summary()
            result['in_process'] = {k: round(v, 4) if isinstance(v, float) else v for k, v in inproc.items()}
            print(f'\n(a) in process, median of {args.rounds} rounds x one 200-step episode [ms per executed step]')
            rows = [('plain step (env.step)', inproc['plain_ms']),
                    ('floor: 2 x plain + TO act + policy act', inproc['floor_ms']),
                    ('CoTO step (decide + env.step)', inproc['coto_ms']),
                    ('  TO controller act (solve %.3f)' % inproc['solve_ms'], inproc['planner_ms']),
                    ('  policy act', inproc['policy_ms']),
                    ('  env.simulate([a_TO, a_RL])', inproc['simulate_ms']),
                    ('  env.step(winner): commit (re-simulated %.0f%% of steps)'
                     % (100 * inproc['resimulated_share']), inproc['commit_ms']),
                    ('  arbitration and the rest', inproc['other_ms'])]
            for label, value in rows:
                print(f'  {label:<58} {value:8.3f}')
            print(f'  CoTO / floor {inproc["coto_vs_floor"]:.3f} (target <= {TARGET_FLOOR_RATIO}), '
                  f'CoTO / plain {inproc["coto_vs_plain"]:.2f}, policy share {inproc["policy_share"]:.2f}')

        if graph is not None:
            print(f'\n(b) ROS graph lock-step (sim + planner + learner + arbiter processes), {args.rounds} rounds x '
                  f'one episode per variant, same seeds as (a), interleaved with it')
            print(f'  {"sim, planner, learner executor; arbiter; time base":<62} {"steps/s":>8} {"vs in-proc":>10} {"plan":>6} {"act":>6} {"sim":>6} '
                  f'{"solve":>6} {"decide":>7}  [median ms]')
            for row in graph:
                if inproc is not None:
                    first, last = row['in_process_rounds']
                    row['vs_in_process'] = statistics.median(
                        g / i for g, i in zip(row['steps_per_s_by_round'],
                                              inproc['coto_steps_per_s_by_round'][first:last]))
                print(f'  {row["variant"]:<62} {row["steps_per_s"]:8.1f} {row.get("vs_in_process", math.nan):10.2f} '
                      f'{row["plan_rtt_ms"]:6.2f} {row["act_rtt_ms"]:6.2f} {row["simulate_rtt_ms"]:6.2f} '
                      f'{row["solve_ms"]:6.2f} {row["decision_ms"]:7.2f}   degraded {row["degraded_steps"]}'
                      + (f' (at steps {", ".join(map(str, row["degraded_at_steps"]))})'
                         if row['degraded_at_steps'] else '')
                      + ''.join(f'\n      {count} x {reason}' for reason, count in row['degraded_reasons'].items()))
            if inproc is not None:
                print(f'  in process: {inproc["coto_steps_per_s"]:.1f} steps/s; "vs in-proc" is the median over rounds '
                      f'of the ratio (target >= {TARGET_GRAPH_RATIO})')
            result['graph'] = [{k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}
                               for row in graph]

        if 'rtt' not in args.skip:
            rtt = bench_rtt(workdir, args.rounds, 100)
            result['round_trip'] = rtt
            print(f'\n(d) service round trips (answer immediately), {args.rounds} x 100 calls per cell, interleaved '
                  f'[ms]')
            print(f'  {"client (waiting style)":<60} {"server":<7} {"service":<8} {"p50":>6} {"p90":>6} {"p99":>6}')
            for row in rtt:
                print(f'  {row["client"]:<60} {row["server_executor"]:<7} {row["service"]:<8} {row["p50"]:6.3f} '
                      f'{row["p90"]:6.3f} {row["p99"]:6.3f}')

        if 'realtime' not in args.skip:
            rt = bench_realtime(policy_file, deterministic, args.realtime_seconds, workdir)
            result['realtime'] = rt
            print(f'\n(c) ROS graph real time, 20 Hz, {args.realtime_seconds:.0f} s: {rt["periods"]} periods, '
                  f'{rt["decisions"]} decisions')
            for label, key in (('obs -> command decided', 'obs_to_cmd_decided_ms'),
                               ('obs -> command at a subscriber', 'obs_to_cmd_delivered_ms'),
                               ("arbiter's own decision latency", 'arbiter_decision_latency_ms'),
                               ('  plan round trip (sent ahead)', 'plan_rtt_ms'),
                               ('  act round trip (sent ahead)', 'act_rtt_ms'),
                               ('  simulate round trip', 'simulate_rtt_ms'),
                               ('sim control period', 'sim_period_ms')):
                figures = rt[key]
                print(f'  {label:<32} ' + '  '.join(f'{k} {v:.2f}' for k, v in figures.items() if k != 'count')
                      + ' ms')
            print(f'  missed periods {rt["missed_periods"]} (watchdog brakes {rt["watchdog_fallback_steps"]}), '
                  f'degraded decisions {rt["degraded_steps"]}, sim-absent records {rt["sim_absent_records"]} '
                  f'(target: p99 <= {TARGET_REALTIME_P99_MS} ms, no missed period)')
            for reason, count in rt['degraded_reasons'].items():
                print(f'    {count:5d} x {reason}')
    finally:
        if os.environ.get("COTO_BENCH_KEEP"):
            print(f"kept {workdir}", file=sys.stderr)
        else:
            shutil.rmtree(workdir, ignore_errors=True)
    result['load_average_end'] = round(os.getloadavg()[0], 2)
    targets = {}
    if 'in_process' in result:
        targets['coto_vs_floor'] = (result['in_process']['coto_vs_floor'], f'<= {TARGET_FLOOR_RATIO}',
                                    result['in_process']['coto_vs_floor'] <= TARGET_FLOOR_RATIO)
    if result.get('graph') and 'vs_in_process' in result['graph'][0]:
        ratio = result['graph'][0]['vs_in_process']
        targets['graph_vs_in_process'] = (ratio, f'>= {TARGET_GRAPH_RATIO}', ratio >= TARGET_GRAPH_RATIO)
    if 'realtime' in result:
        p99 = result['realtime']['obs_to_cmd_decided_ms'].get('p99', math.inf)
        targets['realtime_p99_ms'] = (p99, f'<= {TARGET_REALTIME_P99_MS}', p99 <= TARGET_REALTIME_P99_MS)
        missed = result['realtime']['missed_periods']
        targets['realtime_missed_periods'] = (missed, '== 0', missed == 0)
    result['targets'] = {name: {'value': value, 'target': target, 'met': met}
                         for name, (value, target, met) in targets.items()}
    print('\ndesign.md §6 targets: ' + '; '.join(f'{name} {value:.3g} ({target}: {"met" if met else "NOT met"})'
                                         for name, (value, target, met) in targets.items()))
    print(json.dumps(result, sort_keys=True, default=float))
    return 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""The lock-step graph against the in-process loop, for each comparison (one-step, look-ahead, horizon), side by
side in one run.

Usage: ``.venv/bin/python bench/comparisons.py [--rounds 6] [--comparisons one-step,lookahead,horizon]
[--policy results/ppo/policy.pt] [--planner-preset progress] [--out results/bench/comparisons.json]``

Per round and per comparison: one evaluation episode in process (``coto_arbiter.evaluation``'s controller:
``CoTOController`` with the comparison, the policy's mode, the preset's TO, ``env.step`` of the winner), then the
same episode (same seed) in the graph - ``sim``, ``planner`` (the preset), ``learner`` (the policy) and, for the
horizon comparison, ``continuation`` as ``ros2 run`` processes (started once per comparison), and one
``ros2 run coto_arbiter arbiter`` process per round with ``comparison:=...``. Steps/s in process: executed steps
over the episode's wall time; in the graph: from the arrival times of the arbiter's decision records. The ratio
of a round is graph / in process of that round (the two run back to back, so they see the same machine); a
comparison's figure is the median over rounds. The graph's step breakdown (plan, act, simulate and comparison
round trips, decision latency) and its degraded steps come from the decision records: an episode with degraded
steps is not the in-process one and says so. The last line of the output is one JSON object (``--out`` also
writes it, with the per-round figures).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from ros_harness import REPO, Observer, RosProcesses, _domain_id, drive_one_episode, reason_counts  # noqa: E402

COMPARISONS = ('one-step', 'lookahead', 'horizon')
#: Goals of the ratio graph / in process (median over rounds).
GOALS = {'one-step': 0.7, 'lookahead': 0.6, 'horizon': 0.6}
ARBITER_DEADLINES = {'planner_timeout_s': 0.05, 'cold_plan_timeout_s': 0.6, 'learner_timeout_s': 0.05,
                     'simulate_timeout_s': 0.1, 'comparison_timeout_s': 1.0}


def in_process_episode(comparison: str, policy: Path, preset: str, seed: int) -> dict[str, Any]:
    """One episode of ``coto evaluate --mode coto --comparison C --planner-preset P --deterministic`` timed."""
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.evaluation import EvaluationConfig, make_controller
    from coto_planner.config import PlannerConfig
    from coto_planner.evaluation import in_process_planner_config, load_preset
    from coto_sim.car_flag_run import CarFlagRunEnv
    from coto_sim.rollout import run_episodes

    config = EvaluationConfig(ArbitrationConfig(mode='coto', comparison=comparison), policy=str(policy),
                              deterministic=True,
                              planner=in_process_planner_config(PlannerConfig.from_dict(load_preset(preset))))
    controller = make_controller(config)
    env = CarFlagRunEnv(config.env)
    try:
        started = time.perf_counter()
        (result,) = run_episodes(env, controller, [seed], progress=False)
        seconds = time.perf_counter() - started
    finally:
        env.close()
    return {'steps': result.steps, 'seconds': seconds, 'steps_per_s': result.steps / seconds,
            'episode_return': result.episode_return}


def graph_rounds(comparison: str, policy: Path, preset: str, seeds: list[int], workdir: Path,
                 between, timeout: float = 600.0) -> list[dict[str, Any]]:
    """The graph for ``comparison``: servers started once, one arbiter process per seed; ``between(i)`` (the
    in-process episode of round i) runs before round i's graph episode."""
    from coto_bringup.graph import continuation_parameters, GraphConfig
    from coto_planner.evaluation import load_preset

    namespace = f'/coto_bench_cmp_{comparison.replace("-", "_")}'
    processes = RosProcesses(workdir / f'graph-{comparison}', _domain_id(), namespace)
    os.environ['ROS_DOMAIN_ID'] = processes.env['ROS_DOMAIN_ID']
    observer = Observer(namespace, ('episode_summary', 'decision'))
    planner = load_preset(preset)
    rows = []

    def run_arbiter(seed: int) -> tuple[int, float, list, float]:
        return drive_one_episode(processes, observer, {'episodes': 1, 'first_seed': seed, 'deterministic': True,
                                                       'mode': 'coto', 'comparison': comparison,
                                                       **ARBITER_DEADLINES}, timeout)

    try:
        processes.start('sim', {'executor': 'events'})
        processes.start('planner', {'executor': 'events', **planner})
        processes.start('learner', {'executor': 'events', 'policy_file': str(policy)})
        if comparison == 'horizon':
            parameters = {**continuation_parameters(GraphConfig(), {'planner': planner}), 'policy_file': str(policy)}
            processes.start('continuation', parameters)
        run_arbiter(seeds[0] - 1)                                   # warm-up: servers up, first solves
        for index, seed in enumerate(seeds):
            in_process = between(index)
            intervals, seconds, decisions, graph_return = run_arbiter(seed)

            def median_ms(name: str, decisions=decisions) -> float:
                values = [getattr(d, name) for d in decisions if math.isfinite(getattr(d, name))]
                return 1e3 * statistics.median(values) if values else math.nan

            graph_rate = intervals / seconds
            rows.append({
                'seed': seed, 'in_process_steps_per_s': in_process['steps_per_s'],
                'graph_steps_per_s': graph_rate, 'vs_in_process': graph_rate / in_process['steps_per_s'],
                'in_process_return': in_process['episode_return'],
                'graph_return': graph_return,
                'plan_rtt_ms': median_ms('planner_latency'), 'act_rtt_ms': median_ms('learner_latency'),
                'simulate_rtt_ms': median_ms('simulate_latency'), 'comparison_ms': median_ms('comparison_latency'),
                'decision_ms': median_ms('decision_latency'),
                'degraded_steps': sum(bool(d.degraded_reason) for d in decisions),
                'degraded_reasons': reason_counts(decisions)})
            print(f'  {comparison:<10} seed {seed}: in process {in_process["steps_per_s"]:6.1f} steps/s, graph '
                  f'{graph_rate:6.1f} ({rows[-1]["vs_in_process"]:.2f}x), degraded {rows[-1]["degraded_steps"]}',
                  flush=True)
    finally:
        processes.close()
        observer.close()
    return rows


def summarise(comparison: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    def median(key: str) -> float:
        values = [row[key] for row in rows if isinstance(row[key], float) and math.isfinite(row[key])]
        return statistics.median(values) if values else math.nan

    return {'comparison': comparison, 'rounds': len(rows), 'vs_in_process': median('vs_in_process'),
            'vs_in_process_by_round': [round(row['vs_in_process'], 3) for row in rows],
            'goal': GOALS[comparison], 'meets_goal': median('vs_in_process') >= GOALS[comparison],
            'in_process_steps_per_s': median('in_process_steps_per_s'), 'graph_steps_per_s': median('graph_steps_per_s'),
            'plan_rtt_ms': median('plan_rtt_ms'), 'act_rtt_ms': median('act_rtt_ms'),
            'simulate_rtt_ms': median('simulate_rtt_ms'), 'comparison_ms': median('comparison_ms'),
            'decision_ms': median('decision_ms'), 'degraded_steps': sum(row['degraded_steps'] for row in rows),
            'returns_equal': sum(abs(row['graph_return'] - row['in_process_return']) < 1e-9 for row in rows),
            'by_round': rows}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rounds', type=int, default=6, help='episodes per comparison (default 6)')
    parser.add_argument('--comparisons', default=','.join(COMPARISONS),
                        help=f'comma-separated, of {", ".join(COMPARISONS)} (default: all)')
    parser.add_argument('--policy', type=Path, default=REPO / 'results' / 'ppo' / 'policy.pt')
    parser.add_argument('--planner-preset', default='progress')
    parser.add_argument('--out', type=Path, help='also write the JSON summary here')
    args = parser.parse_args(argv)
    comparisons = [c.strip() for c in args.comparisons.split(',') if c.strip()]
    unknown = [c for c in comparisons if c not in COMPARISONS]
    if unknown or args.rounds < 1:
        parser.error(f'unknown comparisons {unknown}' if unknown else '--rounds must be >= 1')

    import torch
    torch.set_num_threads(1)
    from coto_sim.rollout import EVALUATION_SEED_BASE
    seeds = [EVALUATION_SEED_BASE + 1 + r for r in range(args.rounds)]
    print(f'bench/comparisons.py: policy {args.policy.name}, preset {args.planner_preset}, {args.rounds} rounds, '
          f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores', flush=True)
    workdir = Path(tempfile.mkdtemp(prefix='coto-bench-cmp-'))
    result: dict[str, Any] = {'benchmark': 'comparisons', 'policy': str(args.policy.relative_to(REPO))
                              if args.policy.is_relative_to(REPO) else str(args.policy),
                              'planner_preset': args.planner_preset, 'load_average_start': os.getloadavg()[0],
                              'comparisons': []}
    for comparison in comparisons:
        in_process_episode(comparison, args.policy, args.planner_preset, seeds[0] - 1)   # warm-up
        rows = graph_rounds(comparison, args.policy, args.planner_preset, seeds, workdir,
                            between=lambda i, c=comparison: in_process_episode(c, args.policy, args.planner_preset,
                                                                               seeds[i]))
        result['comparisons'].append(summarise(comparison, rows))
    result['load_average_end'] = os.getloadavg()[0]
    print(f'\n{"comparison":<10} {"in proc":>8} {"graph":>8} {"ratio":>6} {"goal":>5} {"plan":>6} {"act":>6} '
          f'{"sim":>6} {"cmp":>6} {"decide":>7} {"degraded":>9}  [steps/s; median ms]')
    for row in result['comparisons']:
        print(f'{row["comparison"]:<10} {row["in_process_steps_per_s"]:8.1f} {row["graph_steps_per_s"]:8.1f} '
              f'{row["vs_in_process"]:6.2f} {row["goal"]:5.2f} {row["plan_rtt_ms"]:6.2f} {row["act_rtt_ms"]:6.2f} '
              f'{row["simulate_rtt_ms"]:6.2f} {row["comparison_ms"]:6.2f} {row["decision_ms"]:7.2f} '
              f'{row["degraded_steps"]:9d}')
    text = json.dumps(result, default=lambda v: float(v) if isinstance(v, np.floating) else str(v))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(json.loads(text), indent=1) + '\n')
    print(json.dumps({k: v for k, v in json.loads(text).items() if k != 'comparisons'}
                     | {'ratios': {r['comparison']: round(r['vs_in_process'], 3) for r in result['comparisons']}}))
    return 0


if __name__ == '__main__':
    sys.exit(main())

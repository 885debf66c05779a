"""A lock-step graph's episodes beside the in-process evaluation of the same seeds and configuration.

    python -m coto_bringup.check ros_ws/src/coto_bringup/config/graph.yaml runs/demo/mcap/graph.mcap

The in-process side is ``coto evaluate``'s code (:func:`coto_arbiter.evaluation.evaluate`) with the graph's own
configuration, built once from its file (:func:`in_process_config`): the arbiter's ArbitrationConfig fields and
``deterministic``, the planner's settings (the graph's ``planner_preset``, then the planner block; in process
without a wall-clock deadline), the sim's environment (``env``), the graph's policy file, and the episodes the
group ran (its ``first_seed`` and ``episodes``). On an idle machine every return is equal to the last digit: the
graph makes the in-process decisions, bit for bit. Where one differs, the degraded steps of that episode in the
log say which step and why (a deadline the machine's load let pass, a node that was absent). ``make demo`` prints
this after the graph's report; the last line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Optional

EPISODE_SUMMARY = 'coto_interfaces/msg/EpisodeSummary'
DECISION = 'coto_interfaces/msg/Decision'


def in_process_config(config_path: Path, repo_root: Path, group: int = 0, overrides: Optional[dict] = None):
    """The EvaluationConfig of the in-process run that the graph's group ``group`` is (``coto_arbiter.evaluation``)."""
    from dataclasses import fields

    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.evaluation import EvaluationConfig
    from coto_config.loading import load_dataclass
    from coto_planner.config import PlannerConfig
    from coto_planner.evaluation import in_process_planner_config
    from coto_sim.car_flag_run import CarFlagRunConfig
    from coto_sim.rollout import EPISODE_SETS, EvaluationEpisodes, episode_set_of

    from coto_bringup.graph import SEEDS_PER_GROUP, load, planner_parameters

    graph, node_parameters = load(config_path, overrides)
    arbiter = node_parameters.get('arbiter') or {}
    arbitration = load_dataclass(ArbitrationConfig, {spec.name: arbiter[spec.name] for spec in fields(ArbitrationConfig)
                                                     if spec.name in arbiter})
    planner_fields = {spec.name for spec in fields(PlannerConfig)}
    planner = load_dataclass(PlannerConfig, {key: value for key, value in planner_parameters(graph, node_parameters)
                                             .items() if key in planner_fields and key != 'time_budget_s'})
    sim = node_parameters.get('sim') or {}
    env = load_dataclass(CarFlagRunConfig, {**(sim.get('env') or {}),
                                            **{key[4:]: value for key, value in sim.items() if key.startswith('env.')}})
    first = graph.first_seed + SEEDS_PER_GROUP * group
    episode_set = episode_set_of(first)
    if episode_set is None:
        raise ValueError(f'group {group} starts at seed {first}, no evaluation episode: nothing to compare with')
    policy = None
    if arbitration.arbiter_mode.needs_policy:
        policy = Path(graph.policy_file)
        policy = str(policy if policy.is_absolute() else repo_root / policy)
    return EvaluationConfig(arbitration, EvaluationEpisodes(episode_set, graph.episodes,
                                                            first - EPISODE_SETS[episode_set]),
                            policy, bool(arbiter.get('deterministic', False)), in_process_planner_config(planner), env)


def graph_episodes(log_path: Path, group: int = 0, groups: int = 1) -> dict[int, dict[str, Any]]:
    """seed -> the group's episode in the log: its return, and its degraded steps (step, flags, reason)."""
    from coto_bag.rosbag2_mcap import Rosbag2McapReader

    prefix = f'/g{group}/' if groups > 1 or group else ''
    reader = Rosbag2McapReader(log_path)
    summaries, degraded = {}, {}
    for message, msg in reader.decoded_messages(
            topic_filter=lambda topic: topic.startswith(prefix) and topic.rsplit('/', 1)[-1] in
            ('episode_summary', 'decision')):
        schema = message.channel.schema_name
        if schema == EPISODE_SUMMARY:
            summaries[int(msg.episode)] = msg
        elif schema == DECISION and int(msg.degraded_flags):
            degraded.setdefault(int(msg.episode), []).append((int(msg.step), int(msg.degraded_flags),
                                                              str(msg.degraded_reason)))
    return {int(s.seed): {'episode': episode, 'return': float(s.episode_return), 'degraded': degraded.get(episode, [])}
            for episode, s in summaries.items()}


def compare(config_path: Path, log_path: Path, repo_root: Path, group: int = 0, progress: bool = False,
            overrides: Optional[dict] = None) -> list[dict[str, Any]]:
    """One row per episode of the group: seed, the graph's return, the in-process one, equal or not, and the
    degraded steps of the graph's episode."""
    import tempfile

    from coto_arbiter.evaluation import evaluate

    from coto_bringup.graph import load

    graph, _ = load(config_path, overrides)
    config = in_process_config(config_path, repo_root, group, overrides)
    in_graph = graph_episodes(log_path, group, graph.groups)
    with tempfile.TemporaryDirectory() as scratch:
        evaluate(config, Path(scratch), progress=progress)
        import csv
        with (Path(scratch) / 'episodes.csv').open() as handle:
            in_process = {int(row['seed']): float(row['episode_return']) for row in csv.DictReader(handle)}
    rows = []
    for seed in config.episodes.seeds():
        ours = in_graph.get(seed)
        row = {'seed': seed, 'in_process': in_process[seed], 'graph': None if ours is None else ours['return'],
               'degraded': [] if ours is None else ours['degraded']}
        # The graph's summary sums float64 rewards in the same order as run_episodes: equal means bit for bit,
        # to the 1e-6 m the CSV keeps.
        row['equal'] = ours is not None and f"{ours['return']:.6f}" == f'{in_process[seed]:.6f}'
        rows.append(row)
    return rows


def report_lines(rows: list[dict[str, Any]], comparison: str) -> list[str]:
    lines = []
    for index, row in enumerate(rows):
        graph = 'not in the log' if row['graph'] is None else f"{row['graph']:.6f} m"
        line = f"episode {index} (seed {row['seed']}): graph {graph}, in process {row['in_process']:.6f} m: "
        if row['equal']:
            line += 'equal'
        else:
            steps = '; '.join(f'step {step}: {reason}' for step, _, reason in row['degraded'][:3])
            line += f"differ ({len(row['degraded'])} degraded steps{': ' + steps if steps else ''})"
        lines.append(line)
    equal = sum(row['equal'] for row in rows)
    lines.append(f'{equal} of {len(rows)} episodes equal the in-process ones ({comparison} comparison)')
    return lines


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m coto_bringup.check', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('config', type=Path, help='the graph configuration the log was made with')
    parser.add_argument('log', type=Path, help="the graph's MCAP log")
    parser.add_argument('--group', type=int, default=0, help='which group of the graph (default 0)')
    parser.add_argument('--repo-root', type=Path, default=Path.cwd(), help='where relative policy paths start')
    parser.add_argument('--episodes', type=int, help='the episodes the graph ran, if not its configuration\'s')
    parser.add_argument('--policy-file', help='the policy the graph ran, if not its configuration\'s')
    args = parser.parse_args(argv)
    overrides = {'episodes': args.episodes, 'policy_file': args.policy_file}
    try:
        config = in_process_config(args.config, args.repo_root, args.group, overrides)
        rows = compare(args.config, args.log, args.repo_root, args.group, overrides=overrides)
    except (ValueError, OSError) as error:
        print(f'check: {error}', file=sys.stderr)
        return 2
    print('\n'.join(report_lines(rows, config.arbitration.comparison)))
    print(json.dumps({'episodes': len(rows), 'equal': sum(row['equal'] for row in rows),
                      'seeds': config.episodes.describe(), 'rows': rows}))
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""``coto report LOG.mcap``: turn a recorded coto graph into numbers and PNG plots (no rclpy needed).

Topics are found by message type, never by name, so renamed and namespaced graphs work:

=====================================  ========================================================
``coto_interfaces/msg/StepFeedback``   per executed step: reward, episode return, goals (sim)
``coto_interfaces/msg/Decision``       per control step: both candidates' rewards, the winner,
                                       planner solve time, decision latency, degraded flags (arbiter)
``coto_interfaces/msg/EpisodeSummary`` per finished episode
``nav_msgs/msg/Odometry``              the car's path
``geometry_msgs/msg/PointStamped``     the goal (flag)
=====================================  ========================================================

Several sim + arbiter groups in one log (``/g1/...``, ``/g2/...``) are told apart by namespace: the shallowest
namespace depth at which no group has two topics of the same coto type. All times are the recorder's receive
times (one clock for every topic), in seconds since the log's first message.

:func:`report` returns the figures as a dict and writes ``path.png`` (the car's path with the flags),
``reward.png`` (reward over time) and ``choices.png`` (who chose each step). :func:`add_report_arguments` and
:func:`run_report` give the ``coto report`` subcommand; its last printed line is one JSON object.
"""
from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from coto_bag.rosbag2_mcap import RecordedChannel, Rosbag2McapReader

STEP_FEEDBACK = 'coto_interfaces/msg/StepFeedback'
DECISION = 'coto_interfaces/msg/Decision'
EPISODE_SUMMARY = 'coto_interfaces/msg/EpisodeSummary'
ODOMETRY = 'nav_msgs/msg/Odometry'
GOAL = 'geometry_msgs/msg/PointStamped'
ROLE_OF_TYPE = {STEP_FEEDBACK: 'step_feedback', DECISION: 'decision', EPISODE_SUMMARY: 'episode_summary',
                ODOMETRY: 'odometry', GOAL: 'goal'}
# Types only the coto graph publishes: they decide how topics are grouped. Odometry and points are common.
_PRIMARY_ROLES = ('step_feedback', 'decision', 'episode_summary')
# When a group has several topics of a common type, prefer the one whose name says what it is.
_NAME_HINTS = {'odometry': ('odom',), 'goal': ('goal', 'flag')}

# coto_interfaces/msg/CarCommand SOURCE_* and Decision MODE_* constants.
SOURCE_NAMES = {0: 'unknown', 1: 'rl', 2: 'to', 3: 'fallback', 4: 'external'}
SOURCE_RL, SOURCE_TO, SOURCE_FALLBACK = 1, 2, 3
MODE_COTO = 0
PERCENTILES = (50, 90, 99)
# A jump this large between two odometry samples is a reset, not driving (3 m/s * 0.05 s = 0.15 m per step).
PATH_BREAK_M = 1.0


@dataclass
class _Step:
    t: float
    episode: int
    step: int
    reward: float
    episode_return: float
    goals_reached: int
    done: bool
    source: int


@dataclass
class _Decision:
    t: float
    episode: int
    step: int
    mode: int
    winner: int
    to_reward: float
    rl_reward: float
    rl_margin: float
    to_available: bool
    rl_available: bool
    planner_degraded: bool
    degraded_reason: str
    timings: Dict[str, float]
    degraded_flags: int = 0


@dataclass
class _Group:
    name: str
    topics: Dict[str, str] = field(default_factory=dict)   # role -> topic
    steps: List[_Step] = field(default_factory=list)
    decisions: List[_Decision] = field(default_factory=list)
    summaries: Dict[int, dict] = field(default_factory=dict)
    odometry: List[Tuple[float, float, float]] = field(default_factory=list)   # (t, x, y)
    goals: List[Tuple[float, float, float]] = field(default_factory=list)


_TIMING_FIELDS = ('planner_solve_time', 'decision_latency', 'planner_latency', 'learner_latency',
                  'simulate_latency')


def _namespace_parts(topic: str) -> List[str]:
    return [part for part in topic.split('/') if part][:-1]


def _prefix(topic: str, depth: int) -> str:
    return '/' + '/'.join(_namespace_parts(topic)[:depth])


def group_topics(channels: Iterable[RecordedChannel]) -> Dict[str, Dict[str, str]]:
    """``{group namespace: {role: topic}}`` for the coto topics of a log (see the module docstring)."""
    by_role: Dict[str, List[str]] = defaultdict(list)
    for channel in channels:
        role = ROLE_OF_TYPE.get(channel.schema_name)
        if role is not None:
            by_role[role].append(channel.topic)
    defining = [(role, topic) for role in _PRIMARY_ROLES for topic in by_role.get(role, [])]
    if not defining:   # no coto-specific topic: fall back to whatever is there (a plain odometry log)
        defining = [(role, topic) for role in ('odometry', 'goal') for topic in by_role.get(role, [])]
    if not defining:
        return {}
    max_depth = max(len(_namespace_parts(topic)) for _, topic in defining)
    depth = max_depth
    for candidate in range(max_depth + 1):
        keys = Counter((role, _prefix(topic, candidate)) for role, topic in defining)
        if all(count == 1 for count in keys.values()):
            depth = candidate
            break
    groups: Dict[str, Dict[str, List[str]]] = defaultdict(lambda: defaultdict(list))
    for role, topic in defining:
        groups[_prefix(topic, depth)][role].append(topic)
    for role in ('odometry', 'goal'):
        for topic in by_role.get(role, []):
            key = _prefix(topic, depth)
            if key in groups and topic not in groups[key][role]:
                groups[key][role].append(topic)
    chosen: Dict[str, Dict[str, str]] = {}
    for roles in groups.values():
        picked = {}
        for role, topics in roles.items():
            hints = _NAME_HINTS.get(role, ())
            ranked = sorted(topics, key=lambda t: (not any(h in t.lower() for h in hints), t))
            picked[role] = ranked[0]
        # Name the group by its members' longest common namespace ('/g1' for /g1/sim/* + /g1/arbiter/*).
        namespaces = [_namespace_parts(topic) for topic in picked.values()]
        common: List[str] = []
        for parts in zip(*namespaces):
            if len(set(parts)) != 1:
                break
            common.append(parts[0])
        chosen['/' + '/'.join(common)] = dict(sorted(picked.items()))
    return dict(sorted(chosen.items()))


def _finite(values: Iterable[float]) -> np.ndarray:
    array = np.asarray([v for v in values if v is not None], dtype=float)
    return array[np.isfinite(array)]


def percentiles_ms(values_s: Iterable[float]) -> dict:
    """count, p50, p90, p99 and max of finite, non-negative durations, in milliseconds (None when empty)."""
    array = _finite(values_s)
    array = array[array >= 0] * 1e3
    if array.size == 0:
        return {'count': 0, 'p50': None, 'p90': None, 'p99': None, 'max': None}
    p50, p90, p99 = np.percentile(array, PERCENTILES)
    return {'count': int(array.size), 'p50': float(p50), 'p90': float(p90), 'p99': float(p99),
            'max': float(array.max())}


def _stamp(log_time_ns: int, origin_ns: int) -> float:
    return (log_time_ns - origin_ns) * 1e-9


def _load(reader: Rosbag2McapReader, groups: Mapping[str, Mapping[str, str]]) -> Dict[str, _Group]:
    data = {name: _Group(name=name, topics=dict(roles)) for name, roles in groups.items()}
    where = {topic: (name, role) for name, roles in groups.items() for role, topic in roles.items()}
    origin = reader.start_time_ns() or 0
    for message, msg in reader.decoded_messages(topic_filter=lambda topic: topic in where):
        name, role = where[message.channel.topic]
        try:
            _collect(data[name], role, _stamp(message.log_time_ns, origin), msg)
        except AttributeError as error:
            raise ValueError(f'{message.channel.topic} [{message.channel.schema_name}] lacks a field the report '
                             f'needs ({error}): the log was recorded with another coto_interfaces') from None
    return data


def _flag_counts(decisions: Sequence[_Decision]) -> Dict[str, int]:
    """How many decisions carried each degradation flag, by the flag's name (only flags that occurred)."""
    from coto_arbiter.arbitration import Degradation
    counts: Counter = Counter()
    for decision in decisions:
        counts.update(Degradation(decision.degraded_flags).names())
    return {name: counts[name] for name in sorted(counts, key=lambda n: Degradation[n.upper()].value)}


def _collect(group: _Group, role: str, t: float, msg) -> None:
    """Append one decoded message to its group's series (``t``: seconds since the log started)."""
    if role == 'step_feedback':
        group.steps.append(_Step(t, int(msg.episode), int(msg.step), float(msg.reward),
                                 float(msg.episode_return), int(msg.goals_reached),
                                 bool(msg.terminated or msg.truncated), int(msg.command.source)))
    elif role == 'decision':
        group.decisions.append(_Decision(
            t, int(msg.episode), int(msg.step), int(msg.mode), int(msg.winner), float(msg.to_reward),
            float(msg.rl_reward), float(msg.rl_margin), bool(msg.to_available), bool(msg.rl_available),
            bool(msg.planner_degraded), str(msg.degraded_reason),
            {name_: float(getattr(msg, name_)) for name_ in _TIMING_FIELDS}, int(msg.degraded_flags)))
    elif role == 'episode_summary':
        group.summaries[int(msg.episode)] = {
            'return': float(msg.episode_return), 'goals_reached': int(msg.goals_reached),
            'steps': int(msg.steps), 'rl_share': float(msg.rl_share)}
    elif role == 'odometry':
        position = msg.pose.pose.position
        group.odometry.append((t, float(position.x), float(position.y)))
    elif role == 'goal':
        group.goals.append((t, float(msg.point.x), float(msg.point.y)))


def _share(numerator: int, denominator: int) -> Optional[float]:
    return numerator / denominator if denominator else None


def _arbitration_violations(decisions: Sequence[_Decision]) -> int:
    """CoTO steps where both candidates were simulated but the executed one was not the better: judged by the
    arbiter's own rule (``coto_arbiter.arbitration.rl_wins``, with the ``rl_margin`` each decision records)."""
    from coto_arbiter.arbitration import rl_wins

    violations = 0
    for d in decisions:
        if d.mode != MODE_COTO or not (d.to_available and d.rl_available):
            continue
        if not (math.isfinite(d.to_reward) and math.isfinite(d.rl_reward)):
            continue
        if d.winner not in (SOURCE_RL, SOURCE_TO):
            continue
        expected = SOURCE_RL if rl_wins(d.to_reward, d.rl_reward, d.rl_margin) else SOURCE_TO
        violations += d.winner != expected
    return violations


def _group_figures(group: _Group) -> dict:
    steps_by_episode: Dict[int, List[_Step]] = defaultdict(list)
    for step in group.steps:
        steps_by_episode[step.episode].append(step)
    decisions_by_episode: Dict[int, List[_Decision]] = defaultdict(list)
    for decision in group.decisions:
        decisions_by_episode[decision.episode].append(decision)
    episodes = []
    for episode in sorted(set(steps_by_episode) | set(decisions_by_episode) | set(group.summaries)):
        steps = sorted(steps_by_episode.get(episode, []), key=lambda s: s.step)
        decisions = decisions_by_episode.get(episode, [])
        summary = group.summaries.get(episode)
        if summary is not None:
            episode_return, goals, n_steps = summary['return'], summary['goals_reached'], summary['steps']
        elif steps:
            episode_return, goals, n_steps = steps[-1].episode_return, steps[-1].goals_reached, len(steps)
        else:
            episode_return, goals, n_steps = None, None, len(decisions)
        if decisions:
            ppo_share = _share(sum(d.winner == SOURCE_RL for d in decisions), len(decisions))
        elif steps:
            ppo_share = _share(sum(s.source == SOURCE_RL for s in steps), len(steps))
        else:
            ppo_share = summary['rl_share'] if summary and math.isfinite(summary['rl_share']) else None
        episodes.append({
            'episode': episode, 'return': episode_return, 'steps': n_steps, 'goals_reached': goals,
            'ppo_share': ppo_share,
            'complete': summary is not None or any(s.done for s in steps),
        })
    winners = Counter(SOURCE_NAMES.get(d.winner, str(d.winner)) for d in group.decisions)
    if not group.decisions:
        winners = Counter(SOURCE_NAMES.get(s.source, str(s.source)) for s in group.steps)
    executed = sum(winners.values())
    timings = {name: percentiles_ms(d.timings[name] for d in group.decisions) for name in _TIMING_FIELDS}
    complete_returns = [e['return'] for e in episodes if e['complete'] and e['return'] is not None]
    return {
        'topics': dict(sorted(group.topics.items())),
        'episodes': episodes,
        'complete_episodes': sum(e['complete'] for e in episodes),
        'mean_return': float(np.mean(complete_returns)) if complete_returns else None,
        'steps': len(group.steps),
        'decisions': len(group.decisions),
        'ppo_share': _share(winners.get('rl', 0), executed),
        'winners': dict(sorted(winners.items())),
        'planner_solve_time_ms': timings['planner_solve_time'],
        'decision_latency_ms': timings['decision_latency'],
        'latencies_ms': {name: timings[name] for name in ('planner_latency', 'learner_latency',
                                                          'simulate_latency')},
        'degraded': {
            'planner_degraded': sum(d.planner_degraded for d in group.decisions),
            'planner_unavailable': sum(not d.to_available for d in group.decisions),
            'learner_unavailable': sum(not d.rl_available for d in group.decisions),
            'with_reason': sum(bool(d.degraded_reason) for d in group.decisions),
            # Decision.degraded_flags, per flag (coto_arbiter.arbitration.Degradation): steps that had it.
            'flags': _flag_counts(group.decisions),
        },
        'arbitration_violations': _arbitration_violations(group.decisions),
    }


def _json_safe(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


# ------------------------------------------------------------------------------------------------------------
# Plots (matplotlib's object API with the Agg canvas: no pyplot, no global backend, safe in any process)
# ------------------------------------------------------------------------------------------------------------

def _figure(n_groups: int, rows: int, width: float = 6.0, height: float = 4.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    columns = max(1, n_groups)
    figure = Figure(figsize=(width * columns, height * rows), layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.subplots(rows, columns, squeeze=False)
    return figure, axes


def _no_data(axis, text: str) -> None:
    axis.text(0.5, 0.5, text, ha='center', va='center', transform=axis.transAxes, color='grey')
    axis.set_xticks([])
    axis.set_yticks([])


def _episode_starts(group: _Group) -> Tuple[List[float], List[int]]:
    first: Dict[int, float] = {}
    for step in group.steps:
        first[step.episode] = min(first.get(step.episode, step.t), step.t)
    ordered = sorted(first.items(), key=lambda item: item[1])
    return [t for _, t in ordered], [e for e, _ in ordered]


def _plot_path(groups: Sequence[_Group], path: Path) -> None:
    figure, axes = _figure(len(groups), 1, width=5.5, height=5.5)
    for axis, group in zip(axes[0], groups):
        axis.set_title(f'{group.name}: path and flags')
        if not group.odometry:
            _no_data(axis, 'no odometry in this log')
            continue
        starts, episodes = _episode_starts(group)
        colours = [f'C{i % 10}' for i in range(max(1, len(episodes)))]
        points = np.asarray([(x, y) for _, x, y in group.odometry])
        times = [t for t, _, _ in group.odometry]
        # Episode of each sample: the last episode started at or before it (reset samples: the new one).
        index = [max(0, bisect.bisect_right(starts, t) - 1) for t in times] if starts else [0] * len(times)
        jumps = np.linalg.norm(np.diff(points, axis=0), axis=1) > PATH_BREAK_M if len(points) > 1 else []
        segment_start = 0
        labelled = set()
        for i in range(1, len(points) + 1):
            if i == len(points) or jumps[i - 1] or index[i] != index[segment_start]:
                episode_index = index[segment_start]
                label = None
                if episodes and episode_index not in labelled and len(labelled) < 10:
                    label = f'episode {episodes[episode_index]}'
                    labelled.add(episode_index)
                segment = points[segment_start:i]
                axis.plot(segment[:, 0], segment[:, 1], color=colours[episode_index % len(colours)],
                          linewidth=1.2, label=label)
                segment_start = i
        axis.plot(points[0, 0], points[0, 1], 'o', color='green', markersize=7, label='start')
        flags = []
        for _, x, y in group.goals:
            if not flags or math.hypot(x - flags[-1][0], y - flags[-1][1]) > 1e-6:
                flags.append((x, y))
        if flags:
            flag_array = np.asarray(flags)
            axis.plot(flag_array[:, 0], flag_array[:, 1], marker='^', linestyle='none', color='red',
                      markersize=8, label=f'flags ({len(flags)})')
        axis.set_xlabel('x [m]')
        axis.set_ylabel('y [m]')
        axis.set_aspect('equal', adjustable='datalim')
        axis.grid(True, alpha=0.3)
        axis.legend(loc='best', fontsize='small')
    figure.savefig(path, dpi=110)


def _plot_reward(groups: Sequence[_Group], path: Path) -> None:
    figure, axes = _figure(len(groups), 2, width=7.0, height=3.2)
    for column, group in enumerate(groups):
        top, bottom = axes[0][column], axes[1][column]
        top.set_title(f'{group.name}: one-step reward')
        if group.decisions:
            top.plot([d.t for d in group.decisions], [d.to_reward for d in group.decisions], '.', markersize=3,
                     color='C0', alpha=0.6, label='TO candidate')
            top.plot([d.t for d in group.decisions], [d.rl_reward for d in group.decisions], '.', markersize=3,
                     color='C1', alpha=0.6, label='PPO candidate')
        if group.steps:
            top.plot([s.t for s in group.steps], [s.reward for s in group.steps], '-', linewidth=0.8,
                     color='black', label='executed')
        if group.steps or group.decisions:
            top.set_ylabel('reward [m]')
            top.grid(True, alpha=0.3)
            top.legend(loc='best', fontsize='small')
        else:
            _no_data(top, 'no step feedback or decisions in this log')
        bottom.set_title(f'{group.name}: episode return')
        if group.steps:
            by_episode: Dict[int, List[_Step]] = defaultdict(list)
            for step in group.steps:
                by_episode[step.episode].append(step)
            for i, (episode, steps) in enumerate(sorted(by_episode.items())):
                bottom.plot([s.t for s in steps], [s.episode_return for s in steps], color=f'C{i % 10}',
                            label=f'episode {episode}' if i < 10 else None)
            bottom.set_xlabel('time since the log started [s]')
            bottom.set_ylabel('return [m]')
            bottom.grid(True, alpha=0.3)
            bottom.legend(loc='best', fontsize='small')
        else:
            _no_data(bottom, 'no step feedback in this log')
    figure.savefig(path, dpi=110)


def _plot_choices(groups: Sequence[_Group], path: Path, window: int = 20) -> None:
    figure, axes = _figure(len(groups), 1, width=7.0, height=3.2)
    levels = {SOURCE_TO: (0, 'TO'), SOURCE_RL: (1, 'PPO'), SOURCE_FALLBACK: (2, 'fallback')}
    for axis, group in zip(axes[0], groups):
        axis.set_title(f'{group.name}: who chose each step')
        choices = [(d.t, d.winner) for d in group.decisions] or [(s.t, s.source) for s in group.steps]
        if not choices:
            _no_data(axis, 'no decisions or step feedback in this log')
            continue
        for source, (level, label) in levels.items():
            times = [t for t, who in choices if who == source]
            if times:
                axis.plot(times, [level] * len(times), '|', markersize=10, color=f'C{level}',
                          label=f'{label} ({len(times)})')
        axis.set_yticks([level for level, _ in levels.values()], [label for _, label in levels.values()])
        axis.set_ylim(-0.5, 2.5)
        axis.set_xlabel('time since the log started [s]')
        share_axis = axis.twinx()
        picks = np.asarray([who == SOURCE_RL for _, who in choices], dtype=float)
        # A window of a few steps at least, and several windows per plot even for a short log.
        width = max(1, min(window, len(picks) // 4))
        rolling = np.convolve(picks, np.ones(width) / width, mode='valid')
        share_axis.plot([t for t, _ in choices][width - 1:], rolling, color='grey', linewidth=1.0,
                        label=f'PPO share (last {width} steps)')
        share_axis.set_ylim(-0.05, 1.05)
        share_axis.set_ylabel('PPO share')
        if axis.get_legend_handles_labels()[0]:   # none when every step's source is 'unknown'
            axis.legend(loc='upper left', fontsize='small')
        share_axis.legend(loc='upper right', fontsize='small')
    figure.savefig(path, dpi=110)


# ------------------------------------------------------------------------------------------------------------
# API
# ------------------------------------------------------------------------------------------------------------

def report(path, out_dir=None, plots: bool = True) -> dict:
    """Figures of a coto log (an .mcap file or a bag directory); PNGs go to ``out_dir`` (default: next to the
    log, ``<log>_report/``). Raises FileNotFoundError / ValueError for a missing or non-MCAP log."""
    reader = Rosbag2McapReader(path)
    groups_topics = group_topics(reader.channels().values())
    groups = _load(reader, groups_topics)
    figures = {name: _group_figures(group) for name, group in groups.items()}
    all_decisions = [d for g in groups.values() for d in g.decisions]
    all_episodes = [e for f in figures.values() for e in f['episodes']]
    complete_returns = [e['return'] for e in all_episodes if e['complete'] and e['return'] is not None]
    winners = Counter()
    for f in figures.values():
        winners.update(f['winners'])
    result = {
        'log': str(reader.path),
        'finalized': reader.finalized,
        'truncated': reader.truncated,
        'message_counts': dict(sorted(reader.message_counts().items())),
        'groups': figures,
        'episodes': len(all_episodes),
        'complete_episodes': len(complete_returns),
        'mean_return': float(np.mean(complete_returns)) if complete_returns else None,
        'ppo_share': _share(winners.get('rl', 0), sum(winners.values())),
        'planner_solve_time_ms': percentiles_ms(d.timings['planner_solve_time'] for d in all_decisions),
        'decision_latency_ms': percentiles_ms(d.timings['decision_latency'] for d in all_decisions),
        'arbitration_violations': sum(f['arbitration_violations'] for f in figures.values()),
        'plots': {},
    }
    if plots and groups:
        out = Path(out_dir) if out_dir is not None else default_out_dir(reader.path, Path(path))
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ValueError(f'cannot write the plots to {out}: {error.strerror} (--out must be a directory '
                             'that can be created)') from None
        ordered = [groups[name] for name in sorted(groups)]
        for kind, plot in (('path', _plot_path), ('reward', _plot_reward), ('choices', _plot_choices)):
            target = out / f'{kind}.png'
            plot(ordered, target)
            result['plots'][kind] = str(target)
    return _json_safe(result)


def default_out_dir(mcap_path: Path, given: Path) -> Path:
    if given.is_dir():
        return given / 'report'
    return mcap_path.with_name(mcap_path.stem + '_report')


def _fmt(value, spec: str = '.3f', missing: str = '-') -> str:
    return missing if value is None else format(value, spec)


def summary_lines(figures: dict) -> List[str]:
    """Human-readable lines of :func:`report`'s result."""
    lines = [f"log {figures['log']}" + ('' if figures['finalized'] else
                                         ' (not finalised: read up to its last complete chunk)')]
    if not figures['groups']:
        lines.append('no coto topics (StepFeedback, Decision, EpisodeSummary, Odometry) in this log')
    for name, group in figures['groups'].items():
        lines.append(f"group {name}: {group['steps']} steps, {group['decisions']} decisions, "
                     f"topics {', '.join(f'{r}={t}' for r, t in group['topics'].items())}")
        lines.append('  episode    return  steps  goals  ppo_share  complete')
        for e in group['episodes']:
            lines.append(f"  {e['episode']:>7}  {_fmt(e['return'], '8.3f'):>8}  {_fmt(e['steps'], 'd'):>5}  "
                         f"{_fmt(e['goals_reached'], 'd'):>5}  {_fmt(e['ppo_share'], '9.3f'):>9}  "
                         f"{'yes' if e['complete'] else 'no':>8}")
        for key, label in (('planner_solve_time_ms', 'planner solve time'),
                           ('decision_latency_ms', 'decision latency')):
            p = group[key]
            if p['count']:
                lines.append(f"  {label} [ms]: p50 {p['p50']:.3f}  p90 {p['p90']:.3f}  p99 {p['p99']:.3f}  "
                             f"max {p['max']:.3f}  (n={p['count']})")
        degraded = {k: v for k, v in group['degraded'].items() if v}
        if degraded:
            lines.append(f"  degraded steps: {degraded}")
        if group['arbitration_violations']:
            lines.append(f"  WARNING: {group['arbitration_violations']} steps executed the worse candidate")
    lines.append(f"episodes {figures['episodes']} ({figures['complete_episodes']} complete), mean return "
                 f"{_fmt(figures['mean_return'])}, PPO share {_fmt(figures['ppo_share'])}")
    for kind, target in figures['plots'].items():
        lines.append(f'plot {kind}: {target}')
    return lines


def add_report_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``coto report`` (and of ``python -m coto_bag.report``)."""
    parser.add_argument('log', help='recorded log: an .mcap file or a rosbag2 bag directory')
    parser.add_argument('--out', default=None, help='directory for the PNG plots (default: <log>_report/)')
    parser.add_argument('--no-plots', action='store_true', help='print the figures only')


def run_report(args: argparse.Namespace) -> int:
    """Print the report; the last line is one JSON object. 0 = done, 1 = no coto data in the log, 2 = bad log."""
    try:
        figures = report(args.log, args.out, plots=not args.no_plots)
    except (FileNotFoundError, ValueError) as error:
        print(f'report: {error}', file=sys.stderr)
        return 2
    for line in summary_lines(figures):
        print(line)
    print(json.dumps(figures, sort_keys=True), flush=True)
    return 0 if figures['groups'] else 1


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m coto_bag.report', description=__doc__.split('\n\n')[0])
    add_report_arguments(parser)
    return run_report(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())

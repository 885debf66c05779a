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
namespace depth at which no group has two topics of the same coto type. Plots are against the messages' header
stamps: sim time [s] in lock-step (the group's sim's clock, one per group, each on its own axis; the arbiter
stamps a decision with its observation's stamp), seconds since the first stamp for wall-clock stamps, and the
recorder's receive times (seconds since the log's first message) only for a log whose messages carry no stamps.
Every time axis marks the episodes.

:func:`report` returns the figures as a dict and writes ``path.png`` (the car's path with the flags),
``reward.png`` (reward over time) and ``choices.png`` (who chose each step). :func:`add_report_arguments` and
:func:`run_report` give the ``coto report`` subcommand; its last printed line is one JSON object.
"""
from __future__ import annotations

import argparse
import bisect
import math
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from coto_bag.command_line import module_main, print_result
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
    stamp: float = 0.0      # header stamp [s]: sim time in lock-step (the sim's clock), else wall clock
    goal_reached: bool = False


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
    stamp: float = 0.0      # header stamp [s]: the observation's, i.e. the start of the step


@dataclass
class _Group:
    name: str
    topics: Dict[str, str] = field(default_factory=dict)   # role -> topic
    steps: List[_Step] = field(default_factory=list)
    decisions: List[_Decision] = field(default_factory=list)
    summaries: Dict[int, dict] = field(default_factory=dict)
    odometry: List[Tuple[float, float, float]] = field(default_factory=list)   # (t, x, y)
    goals: List[Tuple[float, float, float]] = field(default_factory=list)
    odometry_stamps: List[float] = field(default_factory=list)
    goal_stamps: List[float] = field(default_factory=list)
    time_label: str = 'time since the log started [s]'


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
    for group in data.values():
        _use_stamps(group)
    return data


def _flag_counts(decisions: Sequence[_Decision]) -> Dict[str, int]:
    """How many decisions carried each degradation flag, by the flag's name (only flags that occurred)."""
    from coto_arbiter.arbitration import Degradation
    counts: Counter = Counter()
    for decision in decisions:
        counts.update(Degradation(decision.degraded_flags).names())
    return {name: counts[name] for name in sorted(counts, key=lambda n: Degradation[n.upper()].value)}


def _header_stamp(msg) -> float:
    stamp = msg.header.stamp
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def _collect(group: _Group, role: str, t: float, msg) -> None:
    """Append one decoded message to its group's series (``t``: seconds since the log started)."""
    if role == 'step_feedback':
        group.steps.append(_Step(t, int(msg.episode), int(msg.step), float(msg.reward),
                                 float(msg.episode_return), int(msg.goals_reached),
                                 bool(msg.terminated or msg.truncated), int(msg.command.source),
                                 _header_stamp(msg), bool(msg.goal_reached)))
    elif role == 'decision':
        group.decisions.append(_Decision(
            t, int(msg.episode), int(msg.step), int(msg.mode), int(msg.winner), float(msg.to_reward),
            float(msg.rl_reward), float(msg.rl_margin), bool(msg.to_available), bool(msg.rl_available),
            bool(msg.planner_degraded), str(msg.degraded_reason),
            {name_: float(getattr(msg, name_)) for name_ in _TIMING_FIELDS}, int(msg.degraded_flags),
            _header_stamp(msg)))
    elif role == 'episode_summary':
        from coto_arbiter.legacy_names import message_policy_share   # also reads an older log's rl_share
        group.summaries[int(msg.episode)] = {
            'return': float(msg.episode_return), 'goals_reached': int(msg.goals_reached),
            'steps': int(msg.steps), 'policy_share': message_policy_share(msg)}
    elif role == 'odometry':
        position = msg.pose.pose.position
        group.odometry.append((t, float(position.x), float(position.y)))
        group.odometry_stamps.append(_header_stamp(msg))
    elif role == 'goal':
        group.goals.append((t, float(msg.point.x), float(msg.point.y)))
        group.goal_stamps.append(_header_stamp(msg))


# Stamps above this are wall-clock (seconds since 1970); the sim's clock counts from 0 at its start.
WALL_CLOCK_STAMP_S = 1e8


def _use_stamps(group: _Group) -> None:
    """Put every series of ``group`` on the time axis of its header stamps, when the coto messages carry any.

    The sim stamps everything with its own clock (sim time in lock-step, where the recorder's receive times
    say nothing about the simulation), the arbiter stamps a decision with its observation's stamp: the
    report plots against those. Wall-clock stamps (real-time mode) count from the group's first stamp. A log
    without stamps (all zero) keeps the receive times. Series are re-sorted by stamp (ties keep receive order).
    """
    stamps = [s.stamp for s in group.steps] + [d.stamp for d in group.decisions]
    if not any(stamps):
        return
    wall = max(stamps) > WALL_CLOCK_STAMP_S
    every = stamps + [s for s in group.odometry_stamps + group.goal_stamps if s]
    origin = min(s for s in every if s) if wall else 0.0
    # Each group's sim is a clock of its own (with several lock-step groups, /g<i>/clock): its axis says whose.
    clock_of = '' if group.name == '/' else f'{group.name} '
    group.time_label = 'time since the first stamp [s] (wall clock)' if wall else f'{clock_of}sim time [s]'
    for item in group.steps + group.decisions:
        item.t = item.stamp - origin
    group.steps.sort(key=lambda s: s.t)
    group.decisions.sort(key=lambda d: d.t)
    for series, series_stamps in (('odometry', group.odometry_stamps), ('goals', group.goal_stamps)):
        samples = getattr(group, series)
        if samples and any(series_stamps):
            moved = [(stamp - origin, x, y) for stamp, (_, x, y) in zip(series_stamps, samples)]
            setattr(group, series, sorted(moved, key=lambda sample: sample[0]))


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
            policy_share = _share(sum(d.winner == SOURCE_RL for d in decisions), len(decisions))
        elif steps:
            policy_share = _share(sum(s.source == SOURCE_RL for s in steps), len(steps))
        else:
            policy_share = summary['policy_share'] if summary and math.isfinite(summary['policy_share']) else None
        episodes.append({
            'episode': episode, 'return': episode_return, 'steps': n_steps, 'goals_reached': goals,
            'policy_share': policy_share,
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
        'policy_share': _share(winners.get('rl', 0), executed),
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

def _figure(n_groups: int, rows: int, width: float = 6.0, height: float = 4.0, sharex: bool = False,
            height_ratios: Optional[Sequence[float]] = None):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    columns = max(1, n_groups)
    figure = Figure(figsize=(width * columns, height * rows), layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.subplots(rows, columns, squeeze=False, sharex='col' if sharex else False,
                           gridspec_kw={'height_ratios': height_ratios} if height_ratios else None)
    return figure, axes


def _no_data(axis, text: str) -> None:
    axis.text(0.5, 0.5, text, ha='center', va='center', transform=axis.transAxes, color='grey')
    axis.set_xticks([])
    axis.set_yticks([])


def _episode_colour(index: int) -> str:
    return f'C{index % 10}'


# gid of the artists that mark episodes on a time axis (tests find them by it).
EPISODE_MARK_GID = 'episode-boundary'


@dataclass
class _EpisodeSpan:
    episode: int
    start: float             # the episode's first decision (its reset observation), on the group's time axis
    end: float               # its last step feedback (or last decision)
    last_decision: Optional[float]
    goals_reached: Optional[int]


def _episode_spans(group: _Group) -> List[_EpisodeSpan]:
    """The episodes of ``group`` in time order, each from its reset to its last step."""
    decisions: Dict[int, List[float]] = defaultdict(list)
    for d in group.decisions:
        decisions[d.episode].append(d.t)
    steps: Dict[int, List[_Step]] = defaultdict(list)
    for s in group.steps:
        steps[s.episode].append(s)
    times = sorted(s.t for s in group.steps)
    interval = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    spans = []
    for episode in sorted(set(decisions) | set(steps)):
        feedback = sorted(steps.get(episode, []), key=lambda s: s.t)
        if decisions.get(episode):
            start, last_decision = min(decisions[episode]), max(decisions[episode])
        else:
            start, last_decision = feedback[0].t - interval, None
        end = feedback[-1].t if feedback else last_decision
        goals = group.summaries.get(episode, {}).get('goals_reached')
        if goals is None and feedback:
            goals = max(s.goals_reached for s in feedback)
        spans.append(_EpisodeSpan(episode, start, max(start, end), last_decision, goals))
    spans.sort(key=lambda span: span.start)
    return spans


def _episode_index(spans: Sequence[_EpisodeSpan], t: float) -> int:
    """Index in ``spans`` of the episode a sample at ``t`` belongs to: the last one started at or before it
    (one before the first episode: the first)."""
    return max(0, bisect.bisect_right([span.start for span in spans], t) - 1)


def _sample_episodes(spans: Sequence[_EpisodeSpan], times: Sequence[float]) -> List[int]:
    """Index in ``spans`` of each of a time-sorted series' samples (odometry, goals: they carry no episode).

    A reset is stamped like the step that ended the previous episode: of the samples stamped exactly at an
    episode's start, the first is the previous episode's last (when that episode ran up to then) and the
    ones after it (the reset's) are the new episode's.
    """
    index = [_episode_index(spans, t) for t in times]
    for i, t in enumerate(times):
        e = index[i]
        if e > 0 and abs(t - spans[e].start) < 1e-9 and spans[e - 1].end >= t - 1e-9 and \
                (i == 0 or abs(times[i - 1] - t) >= 1e-9):
            index[i] = e - 1
    return index


def _span_of_episode(spans: Sequence[_EpisodeSpan]) -> Dict[int, int]:
    return {span.episode: i for i, span in enumerate(spans)}


# More episodes than this on one axis: their numbers are not written (the lines and shading still are).
NAMED_EPISODES_MAX = 20


def _mark_episodes(axis, spans: Sequence[_EpisodeSpan], name_them: bool = False) -> None:
    """Shade every other episode and draw a dashed line at each episode's start; ``name_them`` writes each
    episode's number at the top of the axis (up to NAMED_EPISODES_MAX episodes)."""
    from matplotlib.transforms import blended_transform_factory

    for i, span in enumerate(spans):
        if i % 2 == 1:
            axis.axvspan(span.start, span.end, color='grey', alpha=0.08, linewidth=0, gid=EPISODE_MARK_GID)
        axis.axvline(span.start, color='grey', linestyle='--', linewidth=0.8, gid=EPISODE_MARK_GID,
                     label='episode start' if i == 0 else None)
        if name_them and len(spans) <= NAMED_EPISODES_MAX:
            axis.text(span.start, 0.98, f' ep {span.episode}', transform=blended_transform_factory(
                axis.transData, axis.transAxes), ha='left', va='top', fontsize='small', color='dimgrey')


def _flags_by_episode(group: _Group, spans: Sequence[_EpisodeSpan]) -> List[List[Tuple[float, float, bool]]]:
    """Per episode (as ``spans``), its flags in order as ``(x, y, reached)``: the goals the car was steering
    for at its decisions; every flag but the last was reached, the last is pending when the episode ended (all
    are reached when the flag drawn on the episode's last step is not in the log). A goal stamped at a reset
    is also the previous episode's final one: the episode keeps the last goals_reached + 1 of its flags."""
    samples: List[List[Tuple[float, float]]] = [[] for _ in spans]
    indices = _sample_episodes(spans, [t for t, _, _ in group.goals])
    for (t, x, y), index in zip(group.goals, indices):
        span = spans[index]
        cutoff = span.last_decision if span.last_decision is not None else span.end
        if t > cutoff + 1e-9:
            continue
        flags = samples[index]
        if not flags or math.hypot(x - flags[-1][0], y - flags[-1][1]) > 1e-6:
            flags.append((x, y))
    result = []
    for span, flags in zip(spans, samples):
        goals = span.goals_reached
        if goals is not None and len(flags) > goals + 1:
            flags = flags[len(flags) - (goals + 1):]
        all_reached = goals is not None and len(flags) <= goals
        result.append([(x, y, all_reached or i < len(flags) - 1) for i, (x, y) in enumerate(flags)])
    return result


def _plot_path(groups: Sequence[_Group]):
    from matplotlib.lines import Line2D

    figure, axes = _figure(len(groups), 1, width=9.0, height=5.2)
    for axis, group in zip(axes[0], groups):
        axis.set_title(f'{group.name}: path and flags, by episode')
        if not group.odometry and not group.goals:
            _no_data(axis, 'no odometry in this log')
            continue
        spans = _episode_spans(group)
        handles = []
        if group.odometry:
            points = np.asarray([(x, y) for _, x, y in group.odometry])
            index = _sample_episodes(spans, [t for t, _, _ in group.odometry]) if spans else [0] * len(points)
            jumps = np.linalg.norm(np.diff(points, axis=0), axis=1) > PATH_BREAK_M if len(points) > 1 else []
            segment_start = 0
            for i in range(1, len(points) + 1):
                if i == len(points) or jumps[i - 1] or index[i] != index[segment_start]:
                    segment = points[segment_start:i]
                    axis.plot(segment[:, 0], segment[:, 1], color=_episode_colour(index[segment_start]),
                              linewidth=1.2)
                    segment_start = i
            starts = {}
            for i, point in enumerate(points):
                if index[i] not in starts and (i == 0 or index[i] != index[i - 1] or jumps[i - 1]):
                    starts[index[i]] = point
            if not starts:
                starts[0] = points[0]
            start_array = np.unique(np.round(np.asarray(list(starts.values())), 3), axis=0)
            axis.plot(start_array[:, 0], start_array[:, 1], 'o', color='black', markersize=6, zorder=4)
        flags = _flags_by_episode(group, spans) if spans else [[(x, y, False) for _, x, y in group.goals[-1:]]]
        for index, episode_flags in enumerate(flags):
            colour = _episode_colour(index)
            for x, y, reached in episode_flags:
                axis.plot(x, y, marker='^', linestyle='none', markersize=9, markeredgewidth=1.6,
                          color=colour, markerfacecolor=colour if reached else 'white', zorder=5,
                          gid=f'flag-{"reached" if reached else "pending"}-{index}')
        for index, span in enumerate(spans[:10]):
            reached = sum(r for _, _, r in flags[index]) if index < len(flags) else 0
            handles.append(Line2D([], [], color=_episode_colour(index), linewidth=1.5,
                                  label=f'episode {span.episode}: {reached} flag{"s" * (reached != 1)} reached'))
        if len(spans) > 10:
            handles.append(Line2D([], [], color='none', label=f'... {len(spans) - 10} more episodes'))
        handles += [
            Line2D([], [], marker='^', linestyle='none', color='dimgrey', markersize=9, label='flag reached (filled)'),
            Line2D([], [], marker='^', linestyle='none', color='dimgrey', markerfacecolor='white',
                   markeredgewidth=1.6, markersize=9, label='flag pending at the episode end (hollow)'),
        ]
        if group.odometry:
            handles.append(Line2D([], [], marker='o', linestyle='none', color='black', markersize=6,
                                  label='start (reset position)'))
        axis.set_xlabel('x [m]')
        axis.set_ylabel('y [m]')
        axis.set_aspect('equal', adjustable='box')
        axis.grid(True, alpha=0.3)
        axis.legend(handles=handles, loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small',
                    borderaxespad=0.0)
    return figure


def _plot_reward(groups: Sequence[_Group]):
    figure, axes = _figure(len(groups), 3, width=8.0, height=2.7, sharex=True)
    winner_style = {SOURCE_RL: ('C1', 'PPO executed'), SOURCE_TO: ('C0', 'TO executed')}
    for column, group in enumerate(groups):
        difference, executed, returns = axes[0][column], axes[1][column], axes[2][column]
        spans = _episode_spans(group)
        compared = [d for d in group.decisions if math.isfinite(d.rl_reward) and math.isfinite(d.to_reward)]
        difference.set_title(f'{group.name}: PPO minus TO candidate, one-step reward (simulated one step ahead)')
        if compared:
            for source, (colour, label) in winner_style.items():
                chosen = [d for d in compared if d.winner == source]
                if chosen:
                    difference.plot([d.t for d in chosen], [1e3 * (d.rl_reward - d.to_reward) for d in chosen],
                                    '.', markersize=4, color=colour, label=f'{label} ({len(chosen)})')
            others = [d for d in compared if d.winner not in winner_style]
            if others:
                difference.plot([d.t for d in others], [1e3 * (d.rl_reward - d.to_reward) for d in others], 'x',
                                markersize=4, color='black', label=f'other executed ({len(others)})')
            difference.axhline(0.0, color='black', linewidth=0.8)
            margins = sorted({d.rl_margin for d in compared if math.isfinite(d.rl_margin) and d.rl_margin})
            if len(margins) == 1:
                difference.axhline(1e3 * margins[0], color='C1', linestyle=':', linewidth=1.0,
                                   label=f'rl_margin {1e3 * margins[0]:g} mm (PPO wins above)')
            difference.set_ylabel('PPO - TO [mm]')
            difference.grid(True, alpha=0.3)
            _mark_episodes(difference, spans, name_them=True)
            difference.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small', borderaxespad=0.0)
        else:
            _no_data(difference, 'no decision with both candidates simulated in this log')
        executed.set_title(f'{group.name}: executed one-step reward')
        span_of = _span_of_episode(spans)
        if group.steps:
            by_index: Dict[int, List[_Step]] = defaultdict(list)
            for step in group.steps:
                by_index[span_of.get(step.episode, 0)].append(step)
            for index, steps in sorted(by_index.items()):
                executed.plot([s.t for s in steps], [s.reward for s in steps], color='black', linewidth=0.9,
                              label='executed step' if index == min(by_index) else None)
            executed.set_ylabel('reward [m]')
            executed.grid(True, alpha=0.3)
            _mark_episodes(executed, spans)
            executed.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small', borderaxespad=0.0)
        else:
            _no_data(executed, 'no step feedback in this log')
        returns.set_title(f'{group.name}: episode return so far')
        if group.steps:
            by_index = defaultdict(list)
            for step in group.steps:
                by_index[span_of.get(step.episode, 0)].append(step)
            for index, steps in sorted(by_index.items()):
                returns.plot([s.t for s in steps], [s.episode_return for s in steps], color=_episode_colour(index),
                             label=f'episode {spans[index].episode}' if index < 10 and spans else None)
            returns.set_ylabel('return [m]')
            returns.grid(True, alpha=0.3)
            _mark_episodes(returns, spans)
            returns.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small', borderaxespad=0.0)
        else:
            _no_data(returns, 'no step feedback in this log')
        axes[-1][column].set_xlabel(group.time_label)
    return figure


def _plot_choices(groups: Sequence[_Group], window: int = 20):
    figure, axes = _figure(len(groups), 2, width=8.0, height=2.4, sharex=True)
    names = {SOURCE_TO: 'TO', SOURCE_RL: 'PPO', SOURCE_FALLBACK: 'fallback'}
    for column, group in enumerate(groups):
        who, share = axes[0][column], axes[1][column]
        spans = _episode_spans(group)
        who.set_title(f'{group.name}: who chose each executed step')
        share.set_title(f'{group.name}: policy share of executed steps')
        choices = [(d.t, d.winner, d.episode) for d in group.decisions] or \
            [(s.t, s.source, s.episode) for s in group.steps]
        if not choices:
            _no_data(who, 'no decisions or step feedback in this log')
            _no_data(share, 'no decisions or step feedback in this log')
            continue
        present = [source for source in (SOURCE_TO, SOURCE_RL, SOURCE_FALLBACK)
                   if any(w == source for _, w, _ in choices)]
        present += sorted({w for _, w, _ in choices} - set(present) - {0})
        for level, source in enumerate(present):
            times = [t for t, w, _ in choices if w == source]
            who.plot(times, [level] * len(times), '|', markersize=12, color=f'C{[0, 1, 3][level % 3]}'
                     if source in names else 'black', label=f'{names.get(source, SOURCE_NAMES.get(source, source))}'
                     f' ({len(times)})')
        if present:
            who.set_yticks(range(len(present)), [names.get(s, SOURCE_NAMES.get(s, str(s))) for s in present])
            who.set_ylim(-0.6, len(present) - 0.4)
        else:
            who.set_yticks([])
        unknown = sum(w == 0 for _, w, _ in choices)
        if unknown:
            who.text(0.5, 0.5, f'{unknown} steps of unknown source', transform=who.transAxes, ha='center',
                     color='grey')
        who.set_ylabel('executed')
        _mark_episodes(who, spans, name_them=True)
        who.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small', borderaxespad=0.0)
        # Rolling policy share within each episode (a window never spans a reset), and each episode's share.
        by_index: Dict[int, List[Tuple[float, int]]] = defaultdict(list)
        span_of = _span_of_episode(spans)
        for t, w, episode in choices:
            by_index[span_of.get(episode, 0)].append((t, w))
        width = max(1, min(window, len(choices) // 4))
        for n, (_index, members) in enumerate(sorted(by_index.items())):
            members.sort()
            picks = np.asarray([w == SOURCE_RL for _, w in members], dtype=float)
            if len(picks) >= width:
                rolling = np.convolve(picks, np.ones(width) / width, mode='valid')
                share.plot([t for t, _ in members][width - 1:], rolling, color='C1', linewidth=1.0,
                           label=f'last {width} steps' if n == 0 else None)
            share.hlines(picks.mean(), members[0][0], members[-1][0], color='black', linewidth=1.8,
                         label='episode mean' if n == 0 else None)
        share.set_ylim(-0.05, 1.05)
        share.set_ylabel('policy share [fraction]')
        share.grid(True, alpha=0.3)
        _mark_episodes(share, spans)
        share.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small', borderaxespad=0.0)
        share.set_xlabel(group.time_label)
    return figure


PLOTS = (('path', _plot_path), ('reward', _plot_reward), ('choices', _plot_choices))


def report_figures(path) -> dict:
    """The report's matplotlib Figures of a log, ``{'path', 'reward', 'choices': Figure}``, not saved."""
    reader = Rosbag2McapReader(path)
    groups = _load(reader, group_topics(reader.channels().values()))
    ordered = [groups[name] for name in sorted(groups)]
    return {kind: plot(ordered) for kind, plot in PLOTS} if ordered else {}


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
        'policy_share': _share(winners.get('rl', 0), sum(winners.values())),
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
        for kind, plot in PLOTS:
            target = out / f'{kind}.png'
            plot(ordered).savefig(target, dpi=110)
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
        lines.append('  episode    return  steps  goals  policy_share  complete')
        for e in group['episodes']:
            lines.append(f"  {e['episode']:>7}  {_fmt(e['return'], '8.3f'):>8}  {_fmt(e['steps'], 'd'):>5}  "
                         f"{_fmt(e['goals_reached'], 'd'):>5}  {_fmt(e['policy_share'], '12.3f'):>12}  "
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
                 f"{_fmt(figures['mean_return'])}, policy share {_fmt(figures['policy_share'])}")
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
    return print_result('report', lambda: report(args.log, args.out, plots=not args.no_plots), summary_lines,
                        lambda figures: figures['groups'])


def main(argv: Optional[List[str]] = None) -> int:
    return module_main('python -m coto_bag.report', __doc__, add_report_arguments, run_report, argv)


if __name__ == '__main__':
    sys.exit(main())

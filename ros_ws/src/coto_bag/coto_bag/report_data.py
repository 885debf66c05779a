"""What ``coto report`` reads from a recorded coto graph, and the numbers it makes of it (no matplotlib, no rclpy).

Topics are found by message type, never by name, so renamed and namespaced graphs work:

=====================================  ========================================================
``coto_interfaces/msg/StepFeedback``   per executed step: reward, episode return, goals (sim)
``coto_interfaces/msg/Decision``       per control step: both candidates' rewards, the winner,
                                       planner solve time, decision latency, degraded flags, what
                                       the comparison added and, under the horizon comparison,
                                       both candidates' continued paths (arbiter)
``coto_interfaces/msg/EpisodeSummary`` per finished episode
``nav_msgs/msg/Odometry``              the car's path
``geometry_msgs/msg/PointStamped``     the goal (flag)
=====================================  ========================================================

Several sim + arbiter groups in one log (``/g1/...``, ``/g2/...``) are told apart by namespace: the shallowest
namespace depth at which no group has two topics of the same coto type (:func:`group_topics`). :func:`read_log`
loads every group's series (:class:`LogGroup`) on the time axis of the messages' header stamps: sim time [s] in
lock-step (the group's sim's clock, one per group; the arbiter stamps a decision with its observation's stamp),
seconds since the first stamp for wall-clock stamps, and the recorder's receive times (seconds since the log's
first message) only for a log whose messages carry no stamps. :func:`group_figures` makes a group's numbers:
per-episode returns and policy share, timing percentiles, degraded steps, steps that executed the worse
candidate, and how many decisions the horizon comparison made.

The plots of these series are :mod:`coto_bag.report_plots`; the command, :mod:`coto_bag.report`.
"""
from __future__ import annotations

import math
from collections import Counter, defaultdict
from dataclasses import dataclass, field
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
#: Decision.comparison of the horizon comparison: its decisions carry both candidates' continued paths.
HORIZON = 'horizon'


@dataclass
class LoggedStep:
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
class LoggedDecision:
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
    to_ahead_value: float = math.nan    # what the comparison added to each reward (NaN: one-step, or an older log)
    rl_ahead_value: float = math.nan
    comparison: str = ''                # what the candidates were compared on ('': an older log)
    # Horizon comparison: each candidate's continued path, shape (n, 2) [m] (empty: other comparisons, or the
    # continuations did not come in time).
    to_continuation: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    rl_continuation: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))

    @property
    def has_continuations(self) -> bool:
        """Both candidates' continued paths are in the record (a horizon decision whose world answered)."""
        return len(self.to_continuation) > 0 and len(self.rl_continuation) > 0


@dataclass
class LogGroup:
    name: str
    topics: Dict[str, str] = field(default_factory=dict)   # role -> topic
    steps: List[LoggedStep] = field(default_factory=list)
    decisions: List[LoggedDecision] = field(default_factory=list)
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


def read_log(path) -> Tuple[Rosbag2McapReader, Dict[str, LogGroup]]:
    """The reader of a coto log (an .mcap file or a bag directory) and its groups' series, by group namespace.
    Raises FileNotFoundError / ValueError for a missing or non-MCAP log, or one of another coto_interfaces."""
    reader = Rosbag2McapReader(path)
    return reader, _load(reader, group_topics(reader.channels().values()))


def _load(reader: Rosbag2McapReader, groups: Mapping[str, Mapping[str, str]]) -> Dict[str, LogGroup]:
    data = {name: LogGroup(name=name, topics=dict(roles)) for name, roles in groups.items()}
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


def _flag_counts(decisions: Sequence[LoggedDecision]) -> Dict[str, int]:
    """How many decisions carried each degradation flag, by the flag's name (only flags that occurred)."""
    from coto_arbiter.arbitration import Degradation
    counts: Counter = Counter()
    for decision in decisions:
        counts.update(Degradation(decision.degraded_flags).names())
    return {name: counts[name] for name in sorted(counts, key=lambda n: Degradation[n.upper()].value)}


def _header_stamp(msg) -> float:
    stamp = msg.header.stamp
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def _path_xy(flat: Sequence[float]) -> np.ndarray:
    """A path flattened as x0, y0, x1, y1, ... as rows of (x, y); an odd trailing number is dropped."""
    values = np.asarray(flat, dtype=float)
    return values[:values.size - values.size % 2].reshape(-1, 2)


def _collect(group: LogGroup, role: str, t: float, msg) -> None:
    """Append one decoded message to its group's series (``t``: seconds since the log started)."""
    if role == 'step_feedback':
        group.steps.append(LoggedStep(t, int(msg.episode), int(msg.step), float(msg.reward),
                                 float(msg.episode_return), int(msg.goals_reached),
                                 bool(msg.terminated or msg.truncated), int(msg.command.source),
                                 _header_stamp(msg), bool(msg.goal_reached)))
    elif role == 'decision':
        group.decisions.append(LoggedDecision(
            t, int(msg.episode), int(msg.step), int(msg.mode), int(msg.winner), float(msg.to_reward),
            float(msg.rl_reward), float(msg.rl_margin), bool(msg.to_available), bool(msg.rl_available),
            bool(msg.planner_degraded), str(msg.degraded_reason),
            {name_: float(getattr(msg, name_)) for name_ in _TIMING_FIELDS}, int(msg.degraded_flags),
            _header_stamp(msg), float(getattr(msg, 'to_ahead_value', math.nan)),
            float(getattr(msg, 'rl_ahead_value', math.nan)), str(getattr(msg, 'comparison', '')),
            _path_xy(getattr(msg, 'to_continuation_xy', ())), _path_xy(getattr(msg, 'rl_continuation_xy', ()))))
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


def _use_stamps(group: LogGroup) -> None:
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


def share(numerator: int, denominator: int) -> Optional[float]:
    """``numerator / denominator``; None for no denominator."""
    return numerator / denominator if denominator else None


def _arbitration_violations(decisions: Sequence[LoggedDecision]) -> int:
    """CoTO steps where both candidates were simulated but the executed one was not the better: judged by the
    arbiter's own rule (``coto_arbiter.arbitration.rl_wins``, with the ``rl_margin`` each decision records), on the
    one-step rewards plus what the comparison added to them (the look-ahead's or horizon's values, when the record
    has both)."""
    from coto_arbiter.arbitration import rl_wins

    violations = 0
    for d in decisions:
        if d.mode != MODE_COTO or not (d.to_available and d.rl_available):
            continue
        if not (math.isfinite(d.to_reward) and math.isfinite(d.rl_reward)):
            continue
        if d.winner not in (SOURCE_RL, SOURCE_TO):
            continue
        to_score, rl_score = d.to_reward, d.rl_reward
        if math.isfinite(d.to_ahead_value) and math.isfinite(d.rl_ahead_value):
            to_score, rl_score = to_score + d.to_ahead_value, rl_score + d.rl_ahead_value
        expected = SOURCE_RL if rl_wins(to_score, rl_score, d.rl_margin) else SOURCE_TO
        violations += d.winner != expected
    return violations


def group_figures(group: LogGroup) -> dict:
    """The numbers of one group (see the module docstring), JSON-ready once passed through :func:`json_safe`."""
    steps_by_episode: Dict[int, List[LoggedStep]] = defaultdict(list)
    for step in group.steps:
        steps_by_episode[step.episode].append(step)
    decisions_by_episode: Dict[int, List[LoggedDecision]] = defaultdict(list)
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
            policy_share = share(sum(d.winner == SOURCE_RL for d in decisions), len(decisions))
        elif steps:
            policy_share = share(sum(s.source == SOURCE_RL for s in steps), len(steps))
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
        'policy_share': share(winners.get('rl', 0), executed),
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
        # The horizon comparison's decisions, and those of them that hold both continued paths (the others
        # fell back to the one-step rewards: the continuations did not come in time).
        'horizon_decisions': sum(d.comparison == HORIZON for d in group.decisions),
        'horizon_decisions_with_continuations': sum(d.comparison == HORIZON and d.has_continuations
                                                    for d in group.decisions),
    }


def json_safe(value):
    """``value`` with NaN and infinities as None and numpy scalars as Python numbers: printable as JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return json_safe(value.item())
    return value


"""The PNG plots of ``coto report``: matplotlib figures of the series :mod:`coto_bag.report_data` loads.

One column per group (``/g1``, ``/g2``, ...), every time axis the group's own clock with its episodes marked
(a dashed line at each start, every other episode shaded):

* ``path``: the car's path and the flags, by episode (a flag filled when reached, hollow when pending);
* ``reward``: both candidates' one-step rewards (policy minus TO, by who was executed), the executed reward and
  the episode return;
* ``choices``: who chose each executed step and the rolling policy share;
* ``continuations`` (only for a log with horizon decisions that hold continuations, one row per such group):
  a few sampled horizon decisions, each with the car's path, both candidates' continued paths (the winner's
  solid, the loser's dashed), the flag and who won; drawn in the colours of the arbiter's markers
  (``coto_arbiter.markers``: the TO blue, the policy orange).

matplotlib's object API with the Agg canvas: no pyplot, no global backend, safe in any process.
"""
from __future__ import annotations

import bisect
import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from coto_bag.report_data import (SOURCE_FALLBACK, SOURCE_NAMES, SOURCE_RL, SOURCE_TO, LoggedDecision, LoggedStep,
                                  LogGroup)

#: Where every legend goes: outside the axes, to their right, so that it hides no data.
LEGEND_OUTSIDE = dict(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small', borderaxespad=0.0)
# A jump this large between two odometry samples is a reset, not driving (3 m/s * 0.05 s = 0.15 m per step).
PATH_BREAK_M = 1.0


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


def _episode_spans(group: LogGroup) -> List[_EpisodeSpan]:
    """The episodes of ``group`` in time order, each from its reset to its last step."""
    decisions: Dict[int, List[float]] = defaultdict(list)
    for d in group.decisions:
        decisions[d.episode].append(d.t)
    steps: Dict[int, List[LoggedStep]] = defaultdict(list)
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


def _finish_time_axis(axis, ylabel: str, spans: Sequence[_EpisodeSpan], name_them: bool = False,
                      grid: bool = True) -> None:
    """What every time axis gets once drawn: its label, a grid, the episodes marked, the legend outside."""
    axis.set_ylabel(ylabel)
    if grid:
        axis.grid(True, alpha=0.3)
    _mark_episodes(axis, spans, name_them=name_them)
    axis.legend(**LEGEND_OUTSIDE)


def _flags_by_episode(group: LogGroup, spans: Sequence[_EpisodeSpan]) -> List[List[Tuple[float, float, bool]]]:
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


def _plot_path(groups: Sequence[LogGroup]):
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
        axis.legend(handles=handles, **LEGEND_OUTSIDE)
    return figure


def _plot_reward(groups: Sequence[LogGroup]):
    figure, axes = _figure(len(groups), 3, width=8.0, height=2.7, sharex=True)
    winner_style = {SOURCE_RL: ('C1', 'policy executed'), SOURCE_TO: ('C0', 'TO executed')}
    for column, group in enumerate(groups):
        difference, executed, returns = axes[0][column], axes[1][column], axes[2][column]
        spans = _episode_spans(group)
        compared = [d for d in group.decisions if math.isfinite(d.rl_reward) and math.isfinite(d.to_reward)]
        difference.set_title(f'{group.name}: policy minus TO candidate, one-step reward (simulated one step ahead)')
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
                                   label=f'rl_margin {1e3 * margins[0]:g} mm (the policy wins above)')
            _finish_time_axis(difference, 'policy - TO [mm]', spans, name_them=True)
        else:
            _no_data(difference, 'no decision with both candidates simulated in this log')
        executed.set_title(f'{group.name}: executed one-step reward')
        span_of = _span_of_episode(spans)
        by_index: Dict[int, List[LoggedStep]] = defaultdict(list)      # the steps of each episode, in time order
        for step in group.steps:
            by_index[span_of.get(step.episode, 0)].append(step)
        if group.steps:
            for index, steps in sorted(by_index.items()):
                executed.plot([s.t for s in steps], [s.reward for s in steps], color='black', linewidth=0.9,
                              label='executed step' if index == min(by_index) else None)
            _finish_time_axis(executed, 'reward [m]', spans)
        else:
            _no_data(executed, 'no step feedback in this log')
        returns.set_title(f'{group.name}: episode return so far')
        if group.steps:
            for index, steps in sorted(by_index.items()):
                returns.plot([s.t for s in steps], [s.episode_return for s in steps], color=_episode_colour(index),
                             label=f'episode {spans[index].episode}' if index < 10 and spans else None)
            _finish_time_axis(returns, 'return [m]', spans)
        else:
            _no_data(returns, 'no step feedback in this log')
        axes[-1][column].set_xlabel(group.time_label)
    return figure


def _plot_choices(groups: Sequence[LogGroup], window: int = 20):
    figure, axes = _figure(len(groups), 2, width=8.0, height=2.4, sharex=True)
    names = {SOURCE_TO: 'TO', SOURCE_RL: 'policy', SOURCE_FALLBACK: 'fallback'}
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
        _finish_time_axis(who, 'executed', spans, name_them=True, grid=False)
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
        _finish_time_axis(share, 'policy share [fraction]', spans)
        share.set_xlabel(group.time_label)
    return figure


# ------------------------------------------------------------------------------------------------------------
# The horizon comparison's continuations
# ------------------------------------------------------------------------------------------------------------

#: Horizon decisions drawn per group in ``continuations.png``, and panels per row.
CONTINUATION_PANELS = 6
CONTINUATION_COLUMNS = 3
#: The candidates' colours, as the arbiter's markers draw them (coto_arbiter.markers.COLOURS: TO blue, policy
#: orange), and the flag's.
CANDIDATE_STYLE = {SOURCE_TO: ('C0', 'TO'), SOURCE_RL: ('C1', 'policy')}
FLAG_COLOUR = 'C3'
#: The smallest view of one decision [m], and how near the continuations a flag must be to be inside it [m].
CONTINUATION_VIEW_M = 1.5
FLAG_NEAR_M = 1.0
#: Continued paths whose ends are farther apart than this [m] are two different futures: shown first.
DISTINCT_PATHS_M = 0.1


def _evenly(items: Sequence, count: int) -> list:
    """``count`` of ``items`` spread evenly from the first to the last (all of them when there are no more)."""
    if count >= len(items):
        return list(items)
    return [items[i] for i in np.linspace(0, len(items) - 1, count).round().astype(int)] if count > 0 else []


def _apart_m(decision: LoggedDecision) -> float:
    """How far apart the two continued paths end [m]."""
    return float(np.hypot(*(decision.to_continuation[-1] - decision.rl_continuation[-1])))


def _winners_balanced(decisions: Sequence[LoggedDecision], count: int) -> List[LoggedDecision]:
    """Up to ``count`` of ``decisions`` (in time order), spread evenly over them: half won by the TO and half by
    another (the policy), as far as each occurred."""
    to_won = [d for d in decisions if d.winner == SOURCE_TO]
    others = [d for d in decisions if d.winner != SOURCE_TO]
    take_to = min(len(to_won), max(count - len(others), count // 2))
    return _evenly(to_won, take_to) + _evenly(others, min(len(others), count - take_to))


def sample_horizon_decisions(decisions: Sequence[LoggedDecision],
                             count: int = CONTINUATION_PANELS) -> List[LoggedDecision]:
    """Up to ``count`` of the decisions that hold both continued paths, in time order. First those whose
    continued paths end more than ``DISTINCT_PATHS_M`` apart (there the comparison chose between two futures;
    where both candidates lead to the same place it shows little), then, if they are fewer, the others; each
    spread evenly over the log, half won by the TO and half by the policy, as far as each occurred."""
    held = sorted((d for d in decisions if d.has_continuations), key=lambda d: d.t)
    distinct = [d for d in held if _apart_m(d) > DISTINCT_PATHS_M]
    chosen = _winners_balanced(distinct, count)
    chosen += _winners_balanced([d for d in held if _apart_m(d) <= DISTINCT_PATHS_M], count - len(chosen))
    return sorted(chosen, key=lambda d: d.t)


def _one_step_winner(decision: LoggedDecision) -> Optional[int]:
    """Who the one-step rewards alone would have executed (the arbiter's rule with its margin); None: not known."""
    from coto_arbiter.arbitration import rl_wins

    if not (math.isfinite(decision.to_reward) and math.isfinite(decision.rl_reward)):
        return None
    return SOURCE_RL if rl_wins(decision.to_reward, decision.rl_reward, decision.rl_margin) else SOURCE_TO


def _car_path_around(group: LogGroup, spans: Sequence[_EpisodeSpan], odometry_episodes: Sequence[int],
                     decision: LoggedDecision, after: int) -> Tuple[np.ndarray, np.ndarray]:
    """The car's odometry in the decision's episode (``odometry_episodes``: the index in ``spans`` of each
    sample): up to the decision (its last row: the car at the decision), and the ``after`` samples that followed
    it (what the car then did)."""
    span_index = _span_of_episode(spans).get(decision.episode)
    mine = [(t, x, y) for (t, x, y), index in zip(group.odometry, odometry_episodes) if index == span_index]
    before = np.asarray([(x, y) for t, x, y in mine if t <= decision.t + 1e-9]).reshape(-1, 2)
    later = np.asarray([(x, y) for t, x, y in mine if t > decision.t + 1e-9][:after]).reshape(-1, 2)
    return before, later


def _flag_at(group: LogGroup, t: float) -> Optional[Tuple[float, float]]:
    """The goal in force at ``t``: the last one published at or before it (None: none yet)."""
    index = bisect.bisect_right([g[0] for g in group.goals], t + 1e-9) - 1
    return None if index < 0 else (group.goals[index][1], group.goals[index][2])


def _draw_continuations(axis, group: LogGroup, spans: Sequence[_EpisodeSpan], odometry_episodes: Sequence[int],
                        decision: LoggedDecision) -> None:
    """One horizon decision: the car's path, both candidates' continued paths from the car, the flag."""
    paths = {SOURCE_TO: decision.to_continuation, SOURCE_RL: decision.rl_continuation}
    before, later = _car_path_around(group, spans, odometry_episodes, decision, max(len(p) for p in paths.values()))
    car = before[-1] if len(before) else None
    if len(before) > 1:
        axis.plot(before[:, 0], before[:, 1], color='grey', linewidth=1.0, alpha=0.7, gid='car-before')
    if car is not None and len(later):
        executed = np.vstack([car, later])
        axis.plot(executed[:, 0], executed[:, 1], color='black', linewidth=1.2, linestyle=':', zorder=3.5,
                  gid='car-after')
    values = {SOURCE_TO: decision.to_ahead_value, SOURCE_RL: decision.rl_ahead_value}
    drawn = [later]
    for source, (colour, _name) in CANDIDATE_STYLE.items():
        won = decision.winner == source
        path = paths[source] if car is None else np.vstack([car, paths[source]])
        axis.plot(path[:, 0], path[:, 1], color=colour, linewidth=2.2 if won else 1.4,
                  linestyle='-' if won else '--', alpha=1.0 if won else 0.75, zorder=3 if won else 2,
                  gid=f'continuation-{SOURCE_NAMES[source]}-{"won" if won else "lost"}')
        axis.plot(path[-1, 0], path[-1, 1], marker='o', markersize=4, color=colour, zorder=3)
        drawn.append(path)
    if car is not None:
        axis.plot(car[0], car[1], marker='o', markersize=6, color='black', zorder=4, gid='car')
    # The view: the decision's neighbourhood, square, at least CONTINUATION_VIEW_M across - the continuations,
    # the car and what it then did, and the flag when it is near; a farther flag is an arrow from the car.
    points = np.vstack(drawn)
    low, high = points.min(axis=0), points.max(axis=0)
    flag = _flag_at(group, decision.t)
    flag_near = flag is not None and bool(np.all(np.abs(np.subtract(flag, np.clip(flag, low - FLAG_NEAR_M,
                                                                                 high + FLAG_NEAR_M))) == 0.0))
    if flag_near:
        low, high = np.minimum(low, flag), np.maximum(high, flag)
    centre, half = (low + high) / 2.0, max(float((high - low).max()) / 2.0 + 0.25, CONTINUATION_VIEW_M / 2.0)
    axis.set_xlim(centre[0] - half, centre[0] + half)
    axis.set_ylim(centre[1] - half, centre[1] + half)
    axis.set_aspect('equal', adjustable='box')
    if flag is not None:
        axis.plot(*flag, marker='^', markersize=10, color=FLAG_COLOUR, linestyle='none', zorder=5, gid='flag',
                  clip_on=True)
    if flag is not None and not flag_near:
        # A compass arrow toward the flag, in the corner of the view farthest from what is drawn.
        offset = np.subtract(flag, car if car is not None else centre)
        direction = offset / float(np.hypot(*offset))
        in_view = (points - (centre - half)) / (2.0 * half)          # axes fractions (the view is square)
        corner = max((np.array([x, y]) for x in (0.15, 0.85) for y in (0.15, 0.85)),
                     key=lambda c: float(np.hypot(*(in_view - c).T).min()))
        axis.annotate('', xy=corner + 0.08 * direction, xytext=corner - 0.08 * direction, xycoords='axes fraction',
                      arrowprops=dict(arrowstyle='->', color=FLAG_COLOUR, linewidth=1.6), gid='flag-direction')
        axis.text(corner[0], corner[1] + (0.12 if corner[1] < 0.5 else -0.12), f'flag {float(np.hypot(*offset)):.1f} m',
                  transform=axis.transAxes, color=FLAG_COLOUR, fontsize='small', ha='center', va='center')
    winner = CANDIDATE_STYLE.get(decision.winner, (None, SOURCE_NAMES.get(decision.winner, '?')))[1]
    one_step = _one_step_winner(decision)
    overturned = one_step is not None and one_step != decision.winner
    worth = ', '.join(f'{name} {values[source]:+.2f} m' for source, (_, name) in CANDIDATE_STYLE.items()
                      if math.isfinite(values[source]))
    axis.set_title(f'{group.name} episode {decision.episode}, step {decision.step}: {winner} won'
                   + (f'\n(the one-step rewards alone would have picked the {CANDIDATE_STYLE[one_step][1]})'
                      if overturned else '')
                   + (f'\nhorizon value {worth}' if worth else ''), fontsize='medium')
    axis.grid(True, alpha=0.3)
    axis.set_xlabel('x [m]')
    axis.set_ylabel('y [m]')


def plot_continuations(groups: Sequence[LogGroup], count: int = CONTINUATION_PANELS):
    """``continuations.png``: for each group with horizon decisions that hold continuations, ``count`` of them
    (:func:`sample_horizon_decisions`); None when no group has any (then there is no such plot)."""
    from matplotlib.lines import Line2D

    rows = [(group, sample_horizon_decisions(group.decisions, count)) for group in groups]
    rows = [(group, chosen) for group, chosen in rows if chosen]
    if not rows:
        return None
    columns = min(CONTINUATION_COLUMNS, max(len(chosen) for _, chosen in rows))
    layout = [(group, chosen[i:i + columns]) for group, chosen in rows for i in range(0, len(chosen), columns)]
    figure, axes = _figure(columns, len(layout), width=4.4, height=4.2)
    episodes_of = {}            # group name -> (its episode spans, the span of each odometry sample)
    for group, _chosen in rows:
        spans = _episode_spans(group)
        episodes_of[group.name] = spans, _sample_episodes(spans, [t for t, _, _ in group.odometry]) if spans else []
    for row, (group, chosen) in enumerate(layout):
        for column in range(columns):
            if column < len(chosen):
                _draw_continuations(axes[row][column], group, *episodes_of[group.name], chosen[column])
            else:
                axes[row][column].set_axis_off()
    shown = ', '.join(f'{group.name}: {len(chosen)} of {sum(d.has_continuations for d in group.decisions)}'
                      for group, chosen in rows)
    figure.suptitle(f'Horizon comparison: each candidate continued by its own controller over the TO\'s horizon '
                    f'(decisions shown {shown})', fontsize='large')
    handles = [Line2D([], [], color=colour, linewidth=2.0, label=f'{name} candidate, continued')
               for colour, name in CANDIDATE_STYLE.values()]
    handles += [Line2D([], [], color='dimgrey', linewidth=2.2, label='solid: the executed (winning) candidate'),
                Line2D([], [], color='dimgrey', linewidth=1.4, linestyle='--', label='dashed: the other'),
                Line2D([], [], color='grey', linewidth=1.0, label='the car so far in the episode'),
                Line2D([], [], color='black', linewidth=1.0, linestyle=':', label='what the car then did'),
                Line2D([], [], color='black', marker='o', linestyle='none', label='the car at the decision'),
                Line2D([], [], color=FLAG_COLOUR, marker='^', markersize=9, linestyle='none', label='the flag')]
    figure.legend(handles=handles, loc='outside lower center', ncols=4, fontsize='small')
    return figure


#: The plots of every report, by file name (``continuations`` only when there is something to draw).
PLOTS = (('path', _plot_path), ('reward', _plot_reward), ('choices', _plot_choices))
OPTIONAL_PLOTS = (('continuations', plot_continuations),)


def report_plots(groups: Sequence[LogGroup]) -> dict:
    """``{kind: Figure}`` of the groups (in their order), the optional plots only where they have something to
    draw."""
    figures = {kind: plot(groups) for kind, plot in PLOTS}
    for kind, plot in OPTIONAL_PLOTS:
        figure = plot(groups)
        if figure is not None:
            figures[kind] = figure
    return figures


"""Tests of ``coto_bag.report`` (the core of ``coto report LOG.mcap``) on synthetic logs written with coto_bag's
own writer: two namespaced groups laid out differently, numbers known in advance, a deliberately wrong
arbitration, an unfinished episode, a distractor point topic, and a log cut as a crash would leave it."""
from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest

serialization = pytest.importorskip('rclpy.serialization')
from coto_interfaces.msg import CarCommand, Decision, EpisodeSummary, StepFeedback  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from coto_bag.message_definitions import MessageDefinitionSource  # noqa: E402
from coto_bag.report import (EPISODE_MARK_GID, add_report_arguments, group_topics, report,  # noqa: E402
                             report_figures, run_report)
from coto_bag.rosbag2_mcap import (McapStorageOptions, Rosbag2McapReader, Rosbag2McapWriter,  # noqa: E402
                                   TopicMetadata)

DT_NS = 50_000_000
T0_NS = 1_700_000_000_000_000_000
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


@dataclass
class Expected:
    returns: Dict[str, List[float]] = field(default_factory=dict)
    policy_share: Dict[str, List[float]] = field(default_factory=dict)
    solve_times_s: Dict[str, List[float]] = field(default_factory=dict)
    latencies_s: Dict[str, List[float]] = field(default_factory=dict)
    flags: Dict[str, set] = field(default_factory=dict)


class LogBuilder:
    def __init__(self, path: Path, chunk_size: int = 256 * 1024):
        self.writer = Rosbag2McapWriter(path, McapStorageOptions(chunk_size=chunk_size))
        self.definitions = MessageDefinitionSource()
        self.time_ns = T0_NS
        self.sim_ns = 0          # the sim's clock: header stamps (one control step = DT_NS), never reset

    def topic(self, name: str, type_name: str) -> None:
        self.writer.create_topic(TopicMetadata(name, type_name), self.definitions.get(type_name))

    def write(self, name: str, message) -> None:
        self.writer.write(name, serialization.serialize_message(message), self.time_ns, self.time_ns)
        self.time_ns += 1_000   # keep every receive time distinct and ordered


def _stamped(message, ns: int):
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return message


def _odometry(x: float, y: float) -> Odometry:
    message = Odometry()
    message.pose.pose.position.x, message.pose.pose.position.y = x, y
    return message


def _point(x: float, y: float) -> PointStamped:
    message = PointStamped()
    message.point.x, message.point.y = x, y
    return message


def write_episode(log: LogBuilder, topics: Dict[str, str], episode: int, steps: int, expected: Expected,
                  group: str, done: bool, summary: bool, wrong_pick_at: int = -1,
                  flags: tuple = ((2.0, 1.0),)) -> None:
    episode_return, goals, policy_picks = 0.0, 0, 0
    for k in range(1, steps + 1):
        to_reward = 0.10 + 0.01 * k
        rl_reward = to_reward + (0.02 if k % 3 == 0 else -0.02) + 0.001 * episode
        winner = CarCommand.SOURCE_RL if rl_reward > to_reward else CarCommand.SOURCE_TO
        if k == wrong_pick_at:
            winner = CarCommand.SOURCE_TO if winner == CarCommand.SOURCE_RL else CarCommand.SOURCE_RL
        executed_reward = rl_reward if winner == CarCommand.SOURCE_RL else to_reward
        policy_picks += winner == CarCommand.SOURCE_RL
        solve_time, latency = 0.0005 * k + 0.0001 * episode, 0.002 + 0.0003 * k
        expected.solve_times_s.setdefault(group, []).append(solve_time)
        expected.latencies_s.setdefault(group, []).append(latency)
        flag = flags[min(len(flags) - 1, (k - 1) * len(flags) // steps)]
        expected.flags.setdefault(group, set()).add(flag)
        start_ns, end_ns = log.sim_ns, log.sim_ns + DT_NS       # the step's observation, its outcome
        log.write(topics['goal'], _stamped(_point(*flag), start_ns))
        decision = Decision(stream_id=group, episode=episode, step=k, mode=Decision.MODE_COTO, to_reward=to_reward,
                            rl_reward=rl_reward, to_available=True, rl_available=True, winner=winner,
                            planner_success=True, planner_solve_time=solve_time, decision_latency=latency,
                            planner_latency=solve_time + 0.0002, learner_latency=0.0004, simulate_latency=0.003)
        decision.executed.source = winner
        _stamped(decision, start_ns)
        if k % 4 == 0:          # every 4th step degraded: the planner late, its previous plan shifted
            decision.degraded_flags = Decision.DEGRADED_PLANNER_LATE | Decision.DEGRADED_PLANNER_SHIFTED
            decision.degraded_reason = 'plan: no answer within 20.0 ms; planner degraded: previous plan shifted'
        log.write(topics['decision'], decision)
        episode_return += executed_reward
        goal_reached = episode == 0 and k == 5
        goals += goal_reached
        feedback = StepFeedback(episode=episode, step=k, reward=executed_reward, episode_return=episode_return,
                                goals_reached=goals, goal_reached=goal_reached, truncated=done and k == steps)
        feedback.command.source = winner
        log.write(topics['step_feedback'], _stamped(feedback, end_ns))
        log.write(topics['odometry'], _stamped(_odometry(0.15 * k, 0.05 * episode), end_ns))
        log.time_ns += DT_NS
        log.sim_ns = end_ns
    if summary:
        log.write(topics['episode_summary'], EpisodeSummary(stream_id=group, episode=episode,
                                                            episode_return=episode_return, goals_reached=goals,
                                                            steps=steps, policy_share=policy_picks / steps))
    expected.returns.setdefault(group, []).append(episode_return)
    expected.policy_share.setdefault(group, []).append(policy_picks / steps)


G1 = {'step_feedback': '/g1/sim/step_feedback', 'odometry': '/g1/sim/odom', 'goal': '/g1/sim/goal',
      'decision': '/g1/arbiter/decision', 'episode_summary': '/g1/arbiter/episode_summary'}
G2 = {'step_feedback': '/g2/step_feedback', 'odometry': '/g2/odom', 'goal': '/g2/goal', 'decision': '/g2/decision'}
TYPES = {'step_feedback': 'coto_interfaces/msg/StepFeedback', 'odometry': 'nav_msgs/msg/Odometry',
         'goal': 'geometry_msgs/msg/PointStamped', 'decision': 'coto_interfaces/msg/Decision',
         'episode_summary': 'coto_interfaces/msg/EpisodeSummary'}


def build_two_group_log(path: Path, chunk_size: int = 256 * 1024) -> Expected:
    log = LogBuilder(path, chunk_size)
    for topics in (G1, G2):
        for role, name in topics.items():
            log.topic(name, TYPES[role])
    log.topic('/g1/sim/clicked_point', 'geometry_msgs/msg/PointStamped')   # same type as the goal: a distractor
    log.topic('/chatter', 'std_msgs/msg/String')
    log.write('/g1/sim/clicked_point', _point(50.0, 50.0))
    log.write('/chatter', String(data='not part of the report'))
    expected = Expected()
    write_episode(log, G1, 0, 10, expected, '/g1', done=True, summary=True, flags=((2.0, 1.0), (-1.0, 3.0)))
    write_episode(log, G1, 1, 10, expected, '/g1', done=True, summary=True, flags=((0.0, -2.0),))
    write_episode(log, G2, 0, 8, expected, '/g2', done=False, summary=False, wrong_pick_at=4)
    log.writer.close()
    return expected


@pytest.fixture(scope='module')
def two_group_log(tmp_path_factory):
    root = tmp_path_factory.mktemp('report')
    expected = build_two_group_log(root / 'run.mcap')
    figures = report(root / 'run.mcap', root / 'plots')
    return root, expected, figures


def _percentiles_ms(values_s):
    values = np.asarray(values_s) * 1e3
    p50, p90, p99 = np.percentile(values, [50, 90, 99])
    return {'count': len(values), 'p50': p50, 'p90': p90, 'p99': p99, 'max': values.max()}


def _close(actual: dict, expected: dict) -> bool:
    return all(math.isclose(actual[k], expected[k], rel_tol=1e-9, abs_tol=1e-12) for k in expected)


def test_topics_are_grouped_by_namespace_and_type(two_group_log):
    root, _expected, figures = two_group_log
    assert set(figures['groups']) == {'/g1', '/g2'}
    assert figures['groups']['/g1']['topics'] == dict(sorted(G1.items()))
    assert figures['groups']['/g2']['topics'] == dict(sorted(G2.items()))
    # One group at the root when nothing is namespaced.
    channels = Rosbag2McapReader(root / 'run.mcap').channels().values()
    flat = [c for c in channels if c.topic.startswith('/g2/')]
    assert list(group_topics(flat)) == ['/g2']


def test_per_episode_reward_and_policy_share(two_group_log):
    _root, expected, figures = two_group_log
    g1, g2 = figures['groups']['/g1'], figures['groups']['/g2']
    assert [e['episode'] for e in g1['episodes']] == [0, 1]
    for got, want in zip(g1['episodes'], expected.returns['/g1']):
        assert math.isclose(got['return'], want, rel_tol=1e-12)
    assert [e['policy_share'] for e in g1['episodes']] == pytest.approx(expected.policy_share['/g1'])
    assert [e['goals_reached'] for e in g1['episodes']] == [1, 0]
    assert [e['steps'] for e in g1['episodes']] == [10, 10]
    assert all(e['complete'] for e in g1['episodes'])
    (unfinished,) = g2['episodes']
    assert not unfinished['complete'] and unfinished['steps'] == 8
    assert math.isclose(unfinished['return'], expected.returns['/g2'][0], rel_tol=1e-12)
    assert figures['episodes'] == 3 and figures['complete_episodes'] == 2
    assert math.isclose(figures['mean_return'], float(np.mean(expected.returns['/g1'])), rel_tol=1e-12)
    all_shares = [3 / 10, 3 / 10, (2 + 1) / 8]   # k = 3, 6 picked PPO in g2, plus the flipped step 4
    assert expected.policy_share['/g1'] + expected.policy_share['/g2'] == pytest.approx(all_shares)
    assert figures['policy_share'] == pytest.approx((3 + 3 + 3) / 28)


def test_timing_percentiles(two_group_log):
    _root, expected, figures = two_group_log
    g1 = figures['groups']['/g1']
    assert _close(g1['planner_solve_time_ms'], _percentiles_ms(expected.solve_times_s['/g1']))
    assert _close(g1['decision_latency_ms'], _percentiles_ms(expected.latencies_s['/g1']))
    everything = expected.latencies_s['/g1'] + expected.latencies_s['/g2']
    assert _close(figures['decision_latency_ms'], _percentiles_ms(everything))
    assert figures['planner_solve_time_ms']['count'] == 28


def test_wrong_arbitration_is_counted(two_group_log):
    _root, _expected, figures = two_group_log
    assert figures['groups']['/g1']['arbitration_violations'] == 0
    assert figures['groups']['/g2']['arbitration_violations'] == 1
    assert figures['arbitration_violations'] == 1


def test_the_violation_check_uses_the_margin_the_arbiter_recorded(tmp_path):
    """A 2 mm margin makes the TO win a step the policy led by 1 mm: no violation, by the arbiter's own rule."""
    log = LogBuilder(tmp_path / 'margin.mcap')
    log.topic(G2['decision'], TYPES['decision'])
    for k, (margin, winner) in enumerate(((0.002, CarCommand.SOURCE_TO), (0.0, CarCommand.SOURCE_TO),
                                          (-0.002, CarCommand.SOURCE_RL)), start=1):
        rl_reward = 0.101 if k < 3 else 0.099      # 1 mm ahead, 1 mm ahead, 1 mm behind (inside a tie band)
        decision = Decision(stream_id='/g2', episode=0, step=k, mode=Decision.MODE_COTO, to_reward=0.100,
                            rl_reward=rl_reward, rl_margin=margin, to_available=True, rl_available=True,
                            winner=winner)
        decision.executed.source = winner
        log.write(G2['decision'], decision)
        log.time_ns += DT_NS
    log.writer.close()
    figures = report(tmp_path / 'margin.mcap', tmp_path / 'plots')
    assert figures['groups']['/g2']['arbitration_violations'] == 1      # only step 2 (margin 0, TO executed)


def test_plots_are_written(two_group_log):
    root, _expected, figures = two_group_log
    assert set(figures['plots']) == {'path', 'reward', 'choices'}
    for kind, target in figures['plots'].items():
        data = Path(target).read_bytes()
        assert Path(target).parent == root / 'plots' and Path(target).name == f'{kind}.png'
        assert data[:8] == PNG_MAGIC and len(data) > 10_000, kind


def test_run_report_prints_lines_then_one_json_object(two_group_log, tmp_path, capsys):
    root, _expected, figures = two_group_log
    parser = argparse.ArgumentParser()
    add_report_arguments(parser)
    assert run_report(parser.parse_args([str(root / 'run.mcap'), '--out', str(tmp_path)])) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    printed = json.loads(lines[-1])
    assert printed['groups'] == json.loads(json.dumps(figures['groups']))
    assert any(line.startswith('group /g1:') for line in lines)
    assert any('WARNING: 1 steps executed the worse candidate' in line for line in lines)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['choices.png', 'path.png', 'reward.png']


def test_run_report_exit_codes(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_report_arguments(parser)
    log = LogBuilder(tmp_path / 'chatter.mcap')
    log.topic('/chatter', 'std_msgs/msg/String')
    log.write('/chatter', String(data='hi'))
    log.writer.close()
    assert run_report(parser.parse_args([str(tmp_path / 'chatter.mcap'), '--no-plots'])) == 1
    assert 'no coto topics' in capsys.readouterr().out
    assert run_report(parser.parse_args([str(tmp_path / 'missing.mcap')])) == 2


def test_degraded_steps_are_counted_by_flag(two_group_log):
    _root, _expected, figures = two_group_log
    g1 = figures['groups']['/g1']['degraded']
    steps = [k for k in range(1, 11) if k % 4 == 0]          # write_episode's steps 1..10, twice
    assert g1['flags'] == {'planner_late': 2 * len(steps), 'planner_shifted': 2 * len(steps)}
    assert g1['with_reason'] == 2 * len(steps)


def test_an_output_directory_that_cannot_be_made_is_one_line_not_a_traceback(two_group_log, tmp_path, capsys):
    root, _expected, _figures = two_group_log
    parser = argparse.ArgumentParser()
    add_report_arguments(parser)
    assert run_report(parser.parse_args([str(root / 'run.mcap'), '--out', '/dev/null/x'])) == 2
    error = capsys.readouterr().err.strip()
    assert error == 'report: cannot write the plots to /dev/null/x: Not a directory (--out must be a directory ' \
                    'that can be created)'
    assert run_report(parser.parse_args([str(root / 'run.mcap'), '--out', str(tmp_path)])) == 0  # still works


def test_report_on_a_log_cut_by_a_crash(tmp_path):
    build_two_group_log(tmp_path / 'full.mcap', chunk_size=2048)
    data = (tmp_path / 'full.mcap').read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(data[:len(data) // 2])
    figures = report(tmp_path / 'cut.mcap', tmp_path / 'plots')
    assert not figures['finalized'] and figures['truncated']
    g1 = figures['groups']['/g1']
    assert 0 < g1['steps'] < 20
    assert set(figures['plots']) == {'path', 'reward', 'choices'}


def test_a_log_with_an_older_message_layout_is_refused_with_a_reason(tmp_path, capsys):
    import struct

    from coto_bag.message_definitions import MessageDefinition

    writer = Rosbag2McapWriter(tmp_path / 'old.mcap')
    old_layout = 'uint32 episode\nfloat64 reward\n'   # a StepFeedback without most of today's fields
    writer.create_topic(TopicMetadata('/step_feedback', 'coto_interfaces/msg/StepFeedback'),
                        MessageDefinition('coto_interfaces/msg/StepFeedback', 'ros2msg', old_layout))
    cdr = b'\x00\x01\x00\x00' + struct.pack('<I', 3) + b'\x00' * 4 + struct.pack('<d', 0.5)
    writer.write('/step_feedback', cdr, T0_NS, T0_NS)
    writer.close()
    parser = argparse.ArgumentParser()
    add_report_arguments(parser)
    assert run_report(parser.parse_args([str(tmp_path / 'old.mcap'), '--no-plots'])) == 2
    assert 'another coto_interfaces' in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------------------
# The figures themselves (matplotlib Figure objects, not pixels)
# ------------------------------------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def two_group_figures(two_group_log):
    root, _expected, _figures = two_group_log
    return report_figures(root / 'run.mcap')


def _episode_starts_drawn(axis) -> List[float]:
    return sorted(line.get_xdata()[0] for line in axis.get_lines() if line.get_gid() == EPISODE_MARK_GID)


def _time_axes(figure):
    return [axis for axis in figure.axes if axis.get_title() and 'path' not in axis.get_title()]


def test_time_axes_are_sim_time_and_mark_every_episode(two_group_figures):
    """g1: episodes 0 and 1 (10 steps each) start at sim time 0 and 0.5 s; g2's episode starts at 1.0 s."""
    for kind in ('reward', 'choices'):
        figure = two_group_figures[kind]
        columns = {'/g1': [], '/g2': []}
        for axis in _time_axes(figure):
            columns[axis.get_title().split(':')[0]].append(axis)
        for group, starts in (('/g1', [0.0, 0.5]), ('/g2', [1.0])):
            assert columns[group], (kind, group)
            for axis in columns[group]:
                assert _episode_starts_drawn(axis) == pytest.approx(starts), (kind, axis.get_title())
            assert columns[group][-1].get_xlabel() == f'{group} sim time [s]'      # each group's own clock


def test_reward_plots_the_candidates_difference_in_mm_by_winner(two_group_figures):
    figure = two_group_figures['reward']
    (difference,) = [a for a in figure.axes if a.get_title().startswith('/g1: policy minus TO')]
    assert difference.get_ylabel() == 'policy - TO [mm]'
    dots = {line.get_label().split(' (')[0]: line for line in difference.get_lines()
            if line.get_linestyle() == 'None'}
    assert set(dots) == {'policy executed', 'TO executed'}
    # write_episode: PPO leads by 20 mm (+1 mm per episode) on every third step, else trails by 20 mm.
    assert sorted(set(np.round(dots['policy executed'].get_ydata(), 6))) == pytest.approx([20.0, 21.0])
    assert sorted(set(np.round(dots['TO executed'].get_ydata(), 6))) == pytest.approx([-20.0, -19.0])
    assert dots['policy executed'].get_color() != dots['TO executed'].get_color()
    labels = [a.get_ylabel() for a in figure.axes if a.get_title().startswith('/g1')]
    assert labels == ['policy - TO [mm]', 'reward [m]', 'return [m]']


def test_path_flags_take_their_episode_colour_reached_filled_pending_hollow(two_group_figures):
    from matplotlib.colors import to_rgba

    (axis,) = [a for a in two_group_figures['path'].axes if a.get_title().startswith('/g1')]
    flags = [line for line in axis.get_lines() if (line.get_gid() or '').startswith('flag-')]
    seen = {(tuple(np.round([line.get_xdata()[0], line.get_ydata()[0]], 6)), line.get_gid()): line for line in flags}
    # Episode 0 reached its first flag (2, 1) at step 5 and was heading for (-1, 3); episode 1 never reached
    # (0, -2). Only those three, though every step republished its goal.
    assert set(seen) == {((2.0, 1.0), 'flag-reached-0'), ((-1.0, 3.0), 'flag-pending-0'),
                         ((0.0, -2.0), 'flag-pending-1')}
    paths = [line for line in axis.get_lines() if line.get_gid() is None and line.get_linestyle() == '-']
    episode_colours = [to_rgba(f'C{i}') for i in (0, 1)]
    assert [to_rgba(line.get_color()) for line in paths] == episode_colours      # one unbroken line each
    # Episode 0's last pose is stamped like episode 1's start: it ends episode 0's line, not starts episode 1's.
    assert paths[0].get_xdata()[-1] == pytest.approx(1.5) and paths[0].get_ydata()[-1] == pytest.approx(0.0)
    assert paths[1].get_xdata()[0] == pytest.approx(0.15) and paths[1].get_ydata()[0] == pytest.approx(0.05)
    for (_, gid), line in seen.items():
        colour = episode_colours[int(gid.rsplit('-', 1)[1])]
        assert to_rgba(line.get_markeredgecolor()) == colour
        face = to_rgba(line.get_markerfacecolor())
        assert face == (colour if 'reached' in gid else to_rgba('white')), gid
    legend = [text.get_text() for text in axis.get_legend().get_texts()]
    assert 'flag reached (filled)' in legend and 'flag pending at the episode end (hollow)' in legend
    assert 'episode 0: 1 flag reached' in legend and 'episode 1: 0 flags reached' in legend


def test_choices_has_a_row_per_source_that_occurred_only(two_group_figures):
    figure = two_group_figures['choices']
    for axis in figure.axes:
        if 'who chose' in axis.get_title():
            assert [t.get_text() for t in axis.get_yticklabels()] == ['TO', 'policy']     # no empty fallback row
            assert axis.get_ylabel() == 'executed'
        else:
            assert axis.get_ylabel() == 'policy share [fraction]'
            assert axis.get_ylim()[0] < 0 < 1 < axis.get_ylim()[1]


def _executed_reward_line(log_path):
    """The reward figure of a one-episode log, and its executed-reward line (the one curve of that panel)."""
    figure = report_figures(log_path)['reward']
    (executed,) = [a for a in figure.axes if 'executed' in a.get_title()]
    (line,) = [line for line in executed.get_lines() if line.get_gid() is None]
    return figure, line


def test_a_log_without_stamps_falls_back_to_receive_times(tmp_path):
    log = LogBuilder(tmp_path / 'unstamped.mcap')
    log.topic(G2['step_feedback'], TYPES['step_feedback'])
    for k in range(1, 5):
        log.write(G2['step_feedback'], StepFeedback(episode=0, step=k, reward=0.1, episode_return=0.1 * k))
        log.time_ns += DT_NS
    log.writer.close()
    figure, line = _executed_reward_line(tmp_path / 'unstamped.mcap')
    assert line.get_xdata() == pytest.approx([0.0, 0.05, 0.1, 0.15], abs=1e-5)
    assert figure.axes[-1].get_xlabel() == 'time since the log started [s]'


def test_wall_clock_stamps_count_from_the_first_stamp(tmp_path):
    """Real-time mode stamps with the wall clock: the axis starts at the group's first stamp, and says so."""
    log = LogBuilder(tmp_path / 'wall.mcap')
    log.topic(G2['step_feedback'], TYPES['step_feedback'])
    for k in range(1, 5):
        feedback = StepFeedback(episode=0, step=k, reward=0.1, episode_return=0.1 * k)
        log.write(G2['step_feedback'], _stamped(feedback, T0_NS + 3 * DT_NS + k * DT_NS))
        log.time_ns += DT_NS
    log.writer.close()
    figure, line = _executed_reward_line(tmp_path / 'wall.mcap')
    assert line.get_xdata() == pytest.approx([0.0, 0.05, 0.1, 0.15], abs=1e-6)
    assert figure.axes[-1].get_xlabel() == 'time since the first stamp [s] (wall clock)'


# ------------------------------------------------------------------------------------------------------------
# The horizon comparison's continuations
# ------------------------------------------------------------------------------------------------------------

HORIZON_FLAG = (2.0, 1.0)
HORIZON_STEPS = 12


def _continuation(start_x: float, bend: float, points: int = 8) -> np.ndarray:
    """A continued path from just ahead of (start_x, 0): straight along x (bend 0) or curving toward the flag."""
    k = np.arange(1, points + 1)
    return np.column_stack([start_x + 0.12 * k, bend * 0.02 * k ** 2])


def build_horizon_log(path: Path) -> dict:
    """One group whose arbiter compared on the horizon: the car drives along x toward a flag at (2, 1); at each
    step the TO's continuation goes straight, the policy's bends toward the flag. The policy wins every other step
    although its one-step reward trails the TO's (the horizon overturns the one-step verdict); every fourth step's
    continuations did not come in time (empty, values NaN: compared on the one-step rewards, the TO won)."""
    log = LogBuilder(path)
    for role in ('decision', 'step_feedback', 'odometry', 'goal'):
        log.topic(G2[role], TYPES[role])
    recorded = {}
    episode_return = 0.0
    for k in range(HORIZON_STEPS):
        x = 0.15 * k
        start_ns, end_ns = log.sim_ns, log.sim_ns + DT_NS
        log.write(G2['goal'], _stamped(_point(*HORIZON_FLAG), start_ns))
        if k == 0:
            log.write(G2['odometry'], _stamped(_odometry(x, 0.0), start_ns))
        answered = k % 4 != 3
        to_path, rl_path = _continuation(x, 0.0), _continuation(x, 0.4)
        policy_wins = answered and k % 2 == 0
        winner = CarCommand.SOURCE_RL if policy_wins else CarCommand.SOURCE_TO
        decision = Decision(stream_id='/g2', episode=0, step=k, mode=Decision.MODE_COTO, to_reward=0.150,
                            rl_reward=0.140, to_available=True, rl_available=True, winner=winner,
                            comparison='horizon',
                            to_ahead_value=0.50 if answered else math.nan,
                            rl_ahead_value=(0.62 if policy_wins else 0.45) if answered else math.nan)
        if answered:
            decision.to_continuation_xy = to_path.ravel().tolist()
            decision.rl_continuation_xy = rl_path.ravel().tolist()
            recorded[k] = (to_path, rl_path, (x, 0.0))
        decision.executed.source = winner
        log.write(G2['decision'], _stamped(decision, start_ns))
        episode_return += 0.15
        feedback = StepFeedback(episode=0, step=k, reward=0.15, episode_return=episode_return)
        feedback.command.source = winner
        log.write(G2['step_feedback'], _stamped(feedback, end_ns))
        log.write(G2['odometry'], _stamped(_odometry(x + 0.15, 0.0), end_ns))
        log.time_ns += DT_NS
        log.sim_ns = end_ns
    log.writer.close()
    return recorded


@pytest.fixture(scope='module')
def horizon_log(tmp_path_factory):
    root = tmp_path_factory.mktemp('horizon')
    recorded = build_horizon_log(root / 'horizon.mcap')
    return root, recorded, report(root / 'horizon.mcap', root / 'plots')


def test_horizon_decisions_are_counted_and_judged_on_what_the_comparison_added(horizon_log):
    _root, recorded, figures = horizon_log
    group = figures['groups']['/g2']
    assert figures['horizon_decisions'] == group['horizon_decisions'] == HORIZON_STEPS
    assert group['horizon_decisions_with_continuations'] == len(recorded) == 9
    # The policy won with a lower one-step reward, by the horizon's values: not the worse candidate.
    assert group['arbitration_violations'] == 0


def test_a_log_with_continuations_gets_a_continuations_png(horizon_log):
    root, _recorded, figures = horizon_log
    assert set(figures['plots']) == {'path', 'reward', 'choices', 'continuations'}
    target = Path(figures['plots']['continuations'])
    assert target == root / 'plots' / 'continuations.png'
    data = target.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 10_000


def test_the_continuations_figure_draws_sampled_decisions_from_the_car(horizon_log):
    root, recorded, _figures = horizon_log
    figure = report_figures(root / 'horizon.mcap')['continuations']
    panels = [axis for axis in figure.axes if axis.get_title()]
    assert len(panels) == 6                                       # of the 9 decisions that hold continuations
    winners = []
    for axis in panels:
        title = axis.get_title()
        step = int(title.split('step ')[1].split(':')[0])
        to_path, rl_path, car = recorded[step]
        lines = {line.get_gid(): line for line in axis.get_lines() if line.get_gid()}
        (to_gid,) = [gid for gid in lines if gid.startswith('continuation-to-')]
        (rl_gid,) = [gid for gid in lines if gid.startswith('continuation-rl-')]
        # Each continued path is drawn from the car at the decision, as recorded.
        for gid, path in ((to_gid, to_path), (rl_gid, rl_path)):
            drawn = np.column_stack([lines[gid].get_xdata(), lines[gid].get_ydata()])
            assert drawn == pytest.approx(np.vstack([car, path])), (title, gid)
        assert (lines['car'].get_xdata()[0], lines['car'].get_ydata()[0]) == pytest.approx(car)
        assert (lines['flag'].get_xdata()[0], lines['flag'].get_ydata()[0]) == HORIZON_FLAG
        won = 'policy' if rl_gid.endswith('-won') else 'TO'
        assert to_gid.endswith('-lost' if won == 'policy' else '-won')
        assert lines[f'continuation-{"rl" if won == "policy" else "to"}-won'].get_linestyle() == '-'
        assert lines[f'continuation-{"to" if won == "policy" else "rl"}-lost'].get_linestyle() == '--'
        assert f': {won} won' in title
        # The one-step rewards favoured the TO: a policy win says the horizon overturned them.
        assert ('one-step rewards alone would have picked the TO' in title) == (won == 'policy')
        winners.append(won)
    assert sorted(winners) == ['TO'] * 3 + ['policy'] * 3              # both kinds of decision are shown


def test_the_summary_counts_the_horizon_decisions(horizon_log, tmp_path, capsys):
    root, _recorded, _figures = horizon_log
    parser = argparse.ArgumentParser()
    add_report_arguments(parser)
    assert run_report(parser.parse_args([str(root / 'horizon.mcap'), '--no-plots'])) == 0
    out = capsys.readouterr().out
    assert '  horizon comparison: 12 decisions, 9 with both continued paths' in out
    assert json.loads(out.strip().splitlines()[-1])['horizon_decisions'] == 12


def test_a_log_without_continuations_has_no_continuations_png(two_group_log):
    root, _expected, figures = two_group_log
    assert figures['horizon_decisions'] == 0 and 'continuations' not in figures['plots']
    assert not (root / 'plots' / 'continuations.png').exists()
    assert 'continuations' not in report_figures(root / 'run.mcap')

"""The graph in real time: the sim steps at 20 Hz on its timer and the arbiter reacts to its observations.

sim (``real_time:=true``), planner, learner and arbiter (``lock_step:=false``) run as ``ros2 run`` processes.
The tests check that decisions (source RL or TO) follow the sim's observations and that the sim executes the
commands (its StepFeedback echoes the command with its stamp), and that when the sim goes away the arbiter
publishes no command and says why in its decision records, then resumes when a sim is back.
"""
from __future__ import annotations

import math
import re
import time

import pytest

from test_graph_support import START_TIMEOUT, NodeProcess, Probe, make_policy_file, stop_all

from coto_interfaces.msg import CarCommand, Decision, Observation, StepFeedback  # noqa: E402
from coto_interfaces.srv import Act, Plan  # noqa: E402

pytestmark = pytest.mark.graph

NS = '/trt'
STEPS = 30                   # short episodes: the sim resets on its own within the test
SOURCE_RL, SOURCE_TO, SOURCE_FALLBACK = CarCommand.SOURCE_RL, CarCommand.SOURCE_TO, CarCommand.SOURCE_FALLBACK
UNKNOWN = CarCommand.SOURCE_UNKNOWN
WINDOW = 60                  # control steps observed (3 s at 20 Hz)


def start_sim(out, number: int) -> NodeProcess:
    return NodeProcess(f'sim{number}', 'coto_sim', 'sim', out, namespace=NS,
                       parameters={'real_time': True, 'env.episode_steps': STEPS})


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    out = tmp_path_factory.mktemp('graph_realtime')
    probe = Probe('realtime_probe')
    topics = {name: probe.subscribe(msg_type, f'{NS}/{name}') for name, msg_type in
              (('decision', Decision), ('cmd', CarCommand), ('observation', Observation),
               ('step_feedback', StepFeedback))}
    processes = [NodeProcess('planner', 'coto_planner', 'planner', out, namespace=NS),
                 NodeProcess('learner', 'coto_learner', 'learner', out, namespace=NS,
                             parameters={'policy_file': str(make_policy_file(out / 'policy.pt'))}),
                 NodeProcess('arbiter', 'coto_arbiter', 'arbiter', out, namespace=NS,
                             parameters={'lock_step': False, 'deterministic': True})]
    state = {'probe': probe, 'topics': topics, 'processes': processes, 'out': out, 'sims': 0}
    try:
        # The sim last: its 20 Hz clock starts once the others serve, so no start-up period is judged.
        probe.wait_for_services({f'{NS}/plan': Plan, f'{NS}/act': Act}, START_TIMEOUT, processes)
        assert probe.wait_until(lambda: topics['decision'].subscription.get_publisher_count() > 0, START_TIMEOUT,
                                processes)
        state['sim'] = start_sim(out, 0)
        processes.append(state['sim'])
        yield state
        stop_all([p for p in processes if p.alive])
    finally:
        for process in processes:
            process.kill()
        probe.close()


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def wait_for_flowing_decisions(graph, count: int) -> list:
    """The next ``count`` decisions with a TO or RL winner, once the probe hears the sim and commands flow."""
    probe, topics = graph['probe'], graph['topics']
    decisions = topics['decision']
    heard = (len(topics['observation']), len(topics['step_feedback']))
    assert probe.wait_until(lambda: len(topics['observation']) > heard[0] and len(topics['step_feedback']) > heard[1],
                            START_TIMEOUT, graph['processes']), 'the probe never heard the sim'
    since = len(decisions)

    def first():
        return next((i for i in range(since, len(decisions))
                     if decisions.messages[i].winner in (SOURCE_RL, SOURCE_TO)), None)

    assert probe.wait_until(lambda: first() is not None, START_TIMEOUT, graph['processes']), \
        'no decision with a TO or RL winner:\n' + graph['processes'][2].log()[-3000:]
    start = first() + 1
    assert probe.wait_until(lambda: len(decisions) >= start + count, START_TIMEOUT, graph['processes']), \
        f'{len(decisions) - start} of {count} decisions in {START_TIMEOUT:.0f} s'
    with probe.condition:
        window = list(decisions.messages[start:start + count])
    graph['seen'] = start + count
    return window


def without_stalls(window: list) -> list:
    """The decisions of a window that command the car with a candidate, which must be most of them; the others
    can only be what a loaded machine causes, and the arbiter says so: 'sim absent' records (the sim's
    observations held back for three periods) and braking for want of any candidate (planner and learner both
    past their 20 ms deadlines, with no previous plan to shift, e.g. at an episode's start). How often that
    happens is the load's, measured by bench/coto.py; an arbiter that mostly missed the sim or its peers would
    fail here."""
    stalls = [d for d in window if (d.winner == UNKNOWN and 'sim absent' in d.degraded_reason)
              or (d.winner == SOURCE_FALLBACK and 'no candidate: braking' in d.degraded_reason
                  and d.executed.velocity == 0.0)]
    assert len(stalls) <= len(window) // 4, [d.degraded_reason for d in stalls]
    window = [d for d in window if all(d is not stall for stall in stalls)]
    assert {d.winner for d in window} <= {SOURCE_RL, SOURCE_TO}, [d.degraded_reason for d in window]
    return window


def test_decisions_follow_the_20_hz_observations_and_the_sim_executes_them(graph):
    probe, topics = graph['probe'], graph['topics']
    window = wait_for_flowing_decisions(graph, WINDOW)
    # Let the sim's feedback of the window's last step arrive.
    last = window[-1]
    assert probe.wait_until(lambda: any((f.episode, f.step) == (last.episode, last.step + 1) or f.episode > last.episode
                                        for f in topics['step_feedback'].messages), 30.0)
    with probe.condition:
        observations = {(o.episode, o.step): o for o in topics['observation'].messages}
        feedback = {(f.episode, f.step): f for f in topics['step_feedback'].messages}
    window = without_stalls(window)
    decided = {stamp_ns(d.executed.header.stamp): d for d in decisions_since(probe, topics, window[0])}
    on_time, braked, episodes = 0, 0, set()
    for d in window:
        where = f'episode {d.episode} step {d.step}: {d.degraded_reason!r}'
        assert (d.episode, d.step) in observations, where            # a decision answers an observation
        assert math.isfinite(d.decision_latency) and d.decision_latency > 0.0, where
        assert d.executed.source == d.winner, where
        chosen = d.rl_command if d.winner == SOURCE_RL else d.to_command
        assert (d.executed.velocity, d.executed.steering_angle) == (chosen.velocity, chosen.steering_angle), where
        if d.to_available and d.rl_available and math.isfinite(d.to_reward):
            assert d.winner == (SOURCE_RL if d.rl_reward > d.to_reward else SOURCE_TO), where
        episodes.add(d.episode)
        step = feedback.get((d.episode, d.step + 1))
        if step is None:
            continue
        # The sim drove with the arbiter's commands: a step executes the command decided for the step before
        # when it arrived in time, else an older one of the same stream (a late command is still fresh to the
        # sim's watchdog, which judges from its arrival); it brakes only after 0.2 s without one.
        if step.command.source == SOURCE_FALLBACK:
            braked += 1
            continue
        executed = decided.get(stamp_ns(step.command.header.stamp))
        assert executed is not None and step.command.source in (SOURCE_RL, SOURCE_TO), \
            f'{where}: the sim executed {step.command}'
        assert executed.episode != d.episode or 0 <= d.step - executed.step <= 10, where
        on_time += executed is d
    # One decision per control step, in order. How many periods a loaded machine misses, and how often the
    # watchdog then brakes, is the bench's to measure (bench/coto.py); a graph whose commands were always a
    # period late, or that mostly left the sim braking, would not pass this.
    keys = [(d.episode, d.step) for d in window]
    assert keys == sorted(set(keys))
    assert on_time >= 1, f'none of {len(window)} commands was executed in its period'
    assert braked <= len(window) / 4, f'the watchdog braked on {braked} of {len(window)} steps'
    assert len(episodes) >= 2, 'the window should cross an automatic reset'


def decisions_since(probe, topics, first) -> list:
    """Every decision from a few periods before ``first`` on (a step may execute an older command)."""
    with probe.condition:
        messages = list(topics['decision'].messages)
    index = next(i for i, d in enumerate(messages) if d is first)
    return messages[max(0, index - 12):]


RESETS = 4                   # automatic resets watched for a decision about an episode that is over
STALE_SIMULATION = re.compile(r'simulate answered from episode (\d+) step \d+, not (\d+) step')


def test_no_decision_or_command_for_an_episode_that_is_over(graph):
    """At an automatic reset the sim publishes the episode's last observation (truncated) and at once the next
    episode's first, in one timer callback: the old state no longer exists. The arbiter must not decide it - no
    decision record, no command for it - nor anything else of an episode once the sim is in the next one (a
    shadow simulation answered from another episode)."""
    probe, topics = graph['probe'], graph['topics']
    wait_for_flowing_decisions(graph, 1)
    with probe.condition:
        since = {name: len(topic) for name, topic in topics.items()}
        first_episode = topics['observation'].messages[-1].episode

    def watched() -> bool:
        # Records come in order: once the third step of the last episode is decided, any record about the
        # episodes before it has arrived.
        return any(d.episode >= first_episode + RESETS and d.step >= 2 and d.winner != UNKNOWN
                   for d in topics['decision'].messages[since['decision']:])
    assert probe.wait_until(watched, START_TIMEOUT, graph['processes']), \
        f'{RESETS} episodes were not decided:\n' + graph['processes'][2].log()[-3000:]
    with probe.condition:
        observations = list(topics['observation'].messages[since['observation']:])
        commands = list(topics['cmd'].messages[since['cmd']:])
    # The last observation of each episode that ended in the window.
    ended = {(o.episode, o.step) for o in observations if o.step == STEPS}
    assert len(ended) >= RESETS - 1, sorted(ended)
    # A command goes out just before its record: wait for the records of the commands heard.
    decided = lambda: {stamp_ns(d.executed.header.stamp): d for d in topics['decision'].messages  # noqa: E731
                       if d.winner != UNKNOWN}
    assert probe.wait_until(lambda: all(stamp_ns(c.header.stamp) in decided() for c in commands), 30.0)
    with probe.condition:
        decisions = list(topics['decision'].messages[since['decision']:])
        records = decided()
    about_the_end = [(d.episode, d.step, d.degraded_reason) for d in decisions if (d.episode, d.step) in ended]
    assert about_the_end == [], f'decided the last observation of an episode that is over: {about_the_end}'
    other_episode = [d.degraded_reason for d in decisions if (m := STALE_SIMULATION.search(d.degraded_reason))
                     and m.group(1) != m.group(2)]
    assert other_episode == [], f'decided for an episode the sim had left: {other_episode}'
    # Every command on cmd is one of those records' (none for a state that no longer exists).
    for command in commands:
        d = records[stamp_ns(command.header.stamp)]
        assert (d.episode, d.step) not in ended, (d.episode, d.step)


def test_absent_sim_means_no_command_and_the_record_says_so_then_commands_resume(graph):
    probe, topics = graph['probe'], graph['topics']
    wait_for_flowing_decisions(graph, 10)
    graph['sim'].stop()
    stopped_wall_ns = time.time_ns()      # the sim has exited: a 'sim absent' record from now on is about that
    graph['processes'].remove(graph['sim'])
    decisions, commands = topics['decision'], topics['cmd']

    def absent_records() -> list[int]:
        return [i for i, d in enumerate(decisions.messages) if d.winner == UNKNOWN and 'sim absent' in d.degraded_reason
                and i >= graph['seen'] and stamp_ns(d.header.stamp) > stopped_wall_ns]

    assert probe.wait_until(lambda: len(absent_records()) >= 3, 30.0, graph['processes']), \
        'the arbiter did not report the sim absent'
    with probe.condition:
        first_absent = stamp_ns(decisions.messages[absent_records()[0]].header.stamp)
        records = [decisions.messages[i] for i in absent_records()]
        # Stamps, not arrival times: the arbiter stamps both when it writes them, and this probe may take a
        # command from its queue after a later record of the other topic.
        late_commands = [c for c in commands.messages if stamp_ns(c.header.stamp) > first_absent]
    assert late_commands == [], f'{len(late_commands)} commands published with the sim absent'
    for record in records:
        assert record.winner == UNKNOWN and not record.to_available and not record.rl_available
        assert 'no command published' in record.degraded_reason
        assert math.isnan(record.to_reward) and math.isnan(record.rl_reward)
    # A sim comes back: the arbiter reacts to it without a restart.
    graph['sims'] += 1
    graph['sim'] = start_sim(graph['out'], graph['sims'])
    graph['processes'].append(graph['sim'])
    without_stalls(wait_for_flowing_decisions(graph, 10))

"""The full graph in lock-step: recorder, sim, planner, learner and arbiter as `ros2 run` processes.

One module-scoped run drives three short evaluation episodes (``env.episode_steps`` = 40) and records every
topic of the group to MCAP; the tests then check, from the log and from an independent subscriber:

* every executed command is the argmax of the two recorded candidate rewards (ties to TO), and is what the
  sim executed with that reward (its StepFeedback);
* the graph's episodes are the in-process CoTO episodes, bit for bit (same policy, seeds and planner);
* the MCAP decodes with ``mcap_ros2``, every expected topic is there, and the counts equal what was
  published (the episode count gives them; a subscriber in this process saw the same);
* ``ros2 run coto_bag replay`` of the log republishes exactly those counts.

Start order makes the counts exact: sim, planner and arbiter start first; once the sim's latched goal shows its
start-up reset is published, the recorder and the probe's counting subscriptions start; the learner (which the
arbiter waits for, up to its startup_timeout_s) starts only once both subscribe every topic. So each of them
hears every message of the run and none of the start-up reset (but its latched goal, for the recorder).
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from test_graph_support import (EVALUATION_SEED, LATCHED, START_TIMEOUT, NodeProcess, Probe, make_policy_file,
                                stop_all)

from coto_interfaces.msg import (CarCommand, CarState, Decision, EpisodeSummary, Observation, StepFeedback,  # noqa: E402
                                 Transition)
from geometry_msgs.msg import PointStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path as PathMsg  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

pytestmark = pytest.mark.graph

NS = '/tls'
EPISODES = 3
STEPS = 40
RUN_TIMEOUT = 240.0
SOURCE_RL, SOURCE_TO = CarCommand.SOURCE_RL, CarCommand.SOURCE_TO
#: Timing out is not under test here: generous deadlines and no planner budget keep every step exact.
ARBITER_PARAMETERS = {'episodes': EPISODES, 'first_seed': EVALUATION_SEED, 'deterministic': True, 'mode': 'coto',
                      'planner_timeout_s': 5.0, 'learner_timeout_s': 5.0, 'simulate_timeout_s': 5.0,
                      'step_timeout_s': 10.0, 'startup_timeout_s': 300.0}
PLANNER_PARAMETERS = {'time_budget_s': 10.0}

# topic -> (type, messages published by the run); the sim's start-up reset is published before anyone listens.
EXPECTED = {
    f'{NS}/decision': (Decision, EPISODES * STEPS),
    f'{NS}/cmd': (CarCommand, EPISODES * STEPS),
    f'{NS}/transition': (Transition, EPISODES * STEPS),
    f'{NS}/step_feedback': (StepFeedback, EPISODES * STEPS),
    f'{NS}/episode_summary': (EpisodeSummary, EPISODES),
    f'{NS}/observation': (Observation, EPISODES * (STEPS + 1)),      # each reset and each step
    f'{NS}/car_state': (CarState, EPISODES * (STEPS + 1)),
    f'{NS}/odom': (Odometry, EPISODES * (STEPS + 1)),
    f'{NS}/goal': (PointStamped, EPISODES * (STEPS + 1)),
    '/clock': (Clock, EPISODES * (STEPS + 1)),
    # one plan per step, plus look-ahead plans for steps that never came: counted, not predicted
    f'{NS}/planned_path': (PathMsg, None),
}


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp('graph_lockstep')
    policy = make_policy_file(out / 'policy.pt')
    mcap_path, counts_path = out / 'graph.mcap', out / 'counts.json'
    probe = Probe('lockstep_probe')
    processes: list[NodeProcess] = []
    topics = {}
    try:
        sim = NodeProcess('sim', 'coto_sim', 'sim', out, namespace=NS, parameters={'env.episode_steps': STEPS})
        planner = NodeProcess('planner', 'coto_planner', 'planner', out, namespace=NS, parameters=PLANNER_PARAMETERS)
        arbiter = NodeProcess('arbiter', 'coto_arbiter', 'arbiter', out, namespace=NS, parameters=ARBITER_PARAMETERS)
        processes += [sim, planner, arbiter]
        # The sim publishes its start-up reset before anyone could listen - or not, under load. Its latched goal
        # says when it has: only then do the recorder and the counting subscriptions start.
        startup_goal = probe.subscribe(PointStamped, f'{NS}/goal', LATCHED)
        assert probe.wait_until(lambda: len(startup_goal) > 0, START_TIMEOUT, processes), 'the sim never started'
        probe.unsubscribe(f'{NS}/goal')
        topics.update({topic: probe.subscribe(msg_type, topic) for topic, (msg_type, _) in EXPECTED.items()})
        recorder = NodeProcess('recorder', 'coto_bag', 'recorder', out, parameters={
            'output': str(mcap_path), 'counts_file': str(counts_path), 'include_regex': f'{NS}/.*|/clock',
            'topic_polling_interval': 0.05})
        processes.append(recorder)
        everyone_listens = lambda: all(  # noqa: E731
            probe.subscribed_by(topic, 'recorder') and record.subscription.get_publisher_count() > 0
            for topic, record in topics.items())
        assert probe.wait_until(everyone_listens, START_TIMEOUT, processes), \
            'the recorder or the probe never subscribed every topic:\n' + recorder.log()[-3000:]
        learner = NodeProcess('learner', 'coto_learner', 'learner', out, namespace=NS,
                              parameters={'policy_file': str(policy)})
        processes.append(learner)
        summaries = topics[f'{NS}/episode_summary']
        probe.wait_until(lambda: len(summaries) >= EPISODES or not arbiter.alive, RUN_TIMEOUT,
                         [sim, planner, learner, recorder])
        assert arbiter.wait(30.0) == 0, arbiter.log()
        # Everything the arbiter published before it exited is delivered (it waits for acknowledgements).
        assert probe.wait_until(lambda: len(summaries) >= EPISODES, 30.0), \
            f'{len(summaries)} of {EPISODES} episode summaries arrived:\n{arbiter.log()[-3000:]}'
        expected = {topic: count for topic, (_, count) in EXPECTED.items() if count is not None}
        assert probe.wait_until(lambda: all(len(topics[t]) >= n for t, n in expected.items()), 30.0), \
            f'the probe is missing messages: {probe.counts()}'
        stop_all([learner, planner, sim, recorder])      # the recorder last: it records everything
        counts = json.loads(counts_path.read_text())
        yield {'out': out, 'mcap': mcap_path, 'counts': counts, 'probe': probe.counts(), 'policy': policy,
               'arbiter_log': arbiter.log()}
    finally:
        for process in processes:
            process.kill()
        probe.close()


def read_log(path: Path) -> list:
    """(topic, message) of every message in the log, decoded by mcap_ros2 from the log's own schemas."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        return [(channel.topic, message) for _, channel, _, message in reader.iter_decoded_messages()]


@pytest.fixture(scope='module')
def log(run):
    return read_log(run['mcap'])


def by_topic(log, name: str) -> list:
    return [message for topic, message in log if topic == f'{NS}/{name}']


def test_every_executed_command_is_the_argmax_of_the_recorded_rewards(log):
    decisions = by_topic(log, 'decision')
    feedback = {(f.episode, f.step): f for f in by_topic(log, 'step_feedback')}
    assert len(decisions) == EPISODES * STEPS
    winners = {SOURCE_RL: 0, SOURCE_TO: 0}
    for d in decisions:
        where = f'episode {d.episode} step {d.step}'
        assert d.degraded_reason == '', where
        assert d.to_available and d.rl_available, where
        assert math.isfinite(d.to_reward) and math.isfinite(d.rl_reward), where
        expected = SOURCE_RL if d.rl_reward > d.to_reward else SOURCE_TO          # ties go to TO
        assert d.winner == expected, where
        winners[d.winner] += 1
        chosen = d.rl_command if expected == SOURCE_RL else d.to_command
        assert (d.executed.velocity, d.executed.steering_angle) == (chosen.velocity, chosen.steering_angle), where
        assert d.executed.source == expected, where
        # The sim executed exactly that command, and its reward is the shadow prediction of the winner.
        executed = feedback[(d.episode, d.step + 1)]
        assert (executed.command.velocity, executed.command.steering_angle, executed.command.source) == \
            (d.executed.velocity, d.executed.steering_angle, d.executed.source), where
        assert executed.reward == (d.rl_reward if expected == SOURCE_RL else d.to_reward), where
    # Both sides won steps: the argmax was really exercised (the test policy is built for that).
    assert winners[SOURCE_RL] > 0 and winners[SOURCE_TO] > 0, winners


def test_graph_episodes_equal_the_in_process_coto_episodes(run, log):
    from coto_arbiter.in_process import CoTOController
    from coto_learner.checkpoint import load_policy
    from coto_planner.config import PlannerConfig
    from coto_planner.to_controller import TOController
    from coto_sim.car_flag_run import CarFlagRunEnv

    decisions = by_topic(log, 'decision')
    episodes = sorted({d.episode for d in decisions})
    assert len(episodes) == EPISODES
    policy, _ = load_policy(run['policy'])
    controller = CoTOController(TOController(PlannerConfig(**PLANNER_PARAMETERS)), policy, deterministic=True)
    env = CarFlagRunEnv(episode_steps=STEPS)
    summaries = {s.episode: s for s in by_topic(log, 'episode_summary')}
    try:
        for index, episode in enumerate(episodes):
            graph = sorted((d for d in decisions if d.episode == episode), key=lambda d: d.step)
            assert summaries[episode].seed == EVALUATION_SEED + index
            observation, _ = env.reset(seed=EVALUATION_SEED + index)
            controller.reset(env)
            episode_return = 0.0
            for d in graph:
                step = controller.decide(env, observation)
                where = f'episode {episode} step {d.step}'
                assert (d.to_command.velocity, d.to_command.steering_angle) == tuple(step.to.action), where
                assert (d.rl_command.velocity, d.rl_command.steering_angle) == tuple(step.rl.action), where
                assert (d.to_reward, d.rl_reward) == (step.verdict.to_reward, step.verdict.rl_reward), where
                assert d.winner == int(step.verdict.winner), where
                observation, reward, _, truncated, _ = env.step(step.verdict.action)
                episode_return += reward
            assert truncated
            assert summaries[episode].episode_return == pytest.approx(episode_return, abs=1e-12)
    finally:
        env.close()
    # The arbiter asked planner and learner ahead from the shadow outcome, and the prediction always held
    # (only a reset or a reached flag, whose successor is unknown, need the step's answer first).
    used, missed = map(int, re.findall(r'early requests used (\d+), missed (\d+)', run['arbiter_log'])[-1])
    assert missed == 0 and used >= 0.8 * EPISODES * STEPS, (used, missed)


def test_the_log_decodes_and_holds_every_topic_with_the_published_counts(run, log):
    from mcap.reader import make_reader
    counts = run['counts']
    assert counts['finalized'] and not counts['messages_lost']
    recorded = counts['message_counts']
    for topic, (msg_type, published) in EXPECTED.items():
        assert topic in recorded, f'{topic} missing from the log'
        if published is not None:
            # The goal is latched (transient local): the recorder also got the start-up one; the probe listens
            # volatile and did not.
            latched = 1 if topic == f'{NS}/goal' else 0
            assert recorded[topic] == published + latched, topic
            assert run['probe'][topic] == published, topic
        else:
            assert recorded[topic] == run['probe'][topic], topic
        type_name = msg_type.__module__.split('.')[0] + '/msg/' + msg_type.__name__
        assert counts['topic_types'][topic] == type_name
    assert recorded[f'{NS}/planned_path'] >= EPISODES * STEPS
    # mcap_ros2 decoded every message (the `log` fixture); as many as the recorder wrote, per topic.
    decoded: dict[str, int] = {}
    for topic, _ in log:
        decoded[topic] = decoded.get(topic, 0) + 1
    assert decoded == {topic: n for topic, n in recorded.items() if n}
    # rosbag2's format: profile ros2, ros2msg schemas, CDR messages, the offered QoS in the channel metadata.
    with open(run['mcap'], 'rb') as stream:
        reader = make_reader(stream)
        header, summary = reader.get_header(), reader.get_summary()
    assert header.profile == 'ros2'
    assert {schema.encoding for schema in summary.schemas.values()} == {'ros2msg'}
    assert {channel.message_encoding for channel in summary.channels.values()} == {'cdr'}
    assert all('offered_qos_profiles' in channel.metadata for channel in summary.channels.values())


def test_replay_republishes_the_recorded_counts(run):
    import importlib
    recorded = {topic: n for topic, n in run['counts']['message_counts'].items() if n}
    probe = Probe('replay_probe')
    replay = None
    try:
        topics = {}
        for topic, type_name in run['counts']['topic_types'].items():
            if topic not in recorded:
                continue
            package, _, name = type_name.split('/')
            msg_type = getattr(importlib.import_module(f'{package}.msg'), name)
            topics[topic] = probe.subscribe(msg_type, topic)   # volatile: every replayed message, none latched
        replay = NodeProcess('replay', 'coto_bag', 'replay', run['out'],
                             extra_args=[str(run['mcap']), '--rate', '4', '--wait-for-subscribers',
                                         '--wait-timeout', '60'])
        assert replay.wait(RUN_TIMEOUT) == 0, replay.log()
        summary = json.loads(replay.log().strip().splitlines()[-1])
        assert summary['published'] == recorded
        assert probe.wait_until(lambda: probe.counts() == recorded, 30.0), (probe.counts(), recorded)
    finally:
        if replay is not None:
            replay.kill()
        probe.close()

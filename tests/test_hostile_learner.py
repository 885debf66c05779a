"""Hostile input for the learner: bounded memory whatever the senders do, and nothing dropped silently.

Core (no ROS): a stream id longer than MAX_STREAM_ID_LENGTH or holding a NUL is refused before anything is
stored; at most ``max_streams`` streams keep per-stream state, the idle ones evicted; a wrong-sized action is
described by its size, not echoed.

Node (a learner process in training mode, fed by a probe):

* a flood of valid transitions that each carry a new 1 MB stream id (they made the learner grow by
  ~1 MB each, for good): dropped unread, counted in ``diagnostics``, the node's RSS within a stated bound;
* transitions from thousands of streams: the per-stream state stays at ``max_streams``;
* raw CDR that is no Transition, or whose strings hold a NUL: counted and reported, never silent, and the
  valid transitions in between are all learned from;
* a flood of rejections costs one short log line per period.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from coto_interfaces.msg import CarCommand, LearnerStatus, Transition  # noqa: E402
from coto_learner.config import PPOConfig  # noqa: E402
from coto_learner.learner_node import check_transition_head, max_transition_bytes  # noqa: E402
from coto_learner.online import MAX_STREAM_ID_LENGTH, OnlineLearner  # noqa: E402
from coto_learner.policy import BetaPolicy  # noqa: E402

from graph_harness import rss_bytes, NodeProcess, Probe, node_environment, wait_until, write_fresh_policy  # noqa: E402

pytestmark = pytest.mark.graph

RL, TO = CarCommand.SOURCE_RL, CarCommand.SOURCE_TO
MiB = 1024 * 1024
WAIT_S = 120.0          # generous: a loaded 2-core machine; what is asserted is what arrives, not when
MAX_STREAMS = 16
UPDATE_EVERY = 10 ** 6  # no update during these tests: memory is the point, not learning
#: Stated bounds: what a flood may add to the learner's RSS, and to its log.
RSS_GROWTH_BOUND = 160 * MiB
LOG_GROWTH_BOUND = 64 * 1024


# ------------------------------------------------------------------ core
def core(**kwargs) -> OnlineLearner:
    return OnlineLearner(BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7]), PPOConfig(), training=True,
                         update_every=UPDATE_EVERY, **kwargs)


def add(learner: OnlineLearner, stream, step: int = 0, terminated: bool = False, **changes) -> None:
    values = dict(chose_policy=False, observation=[0.1] * 7, action=[1.0, 0.1], reward=0.5,
                  next_observation=[0.2] * 7, terminated=terminated, truncated=False, episode=1, step=step)
    values.update(changes)
    learner.add_transition(stream, **values)


def test_a_long_or_nul_stream_id_is_refused_before_anything_is_stored():
    learner = core()
    for stream, complaint in (('x' * MiB, f'{MiB} characters, more than {MAX_STREAM_ID_LENGTH}'),
                              ('a\x00evil', 'NUL')):
        with pytest.raises(ValueError, match=complaint):
            add(learner, stream)
    status = learner.status()
    assert (status.transitions_received, status.transitions_rejected, status.streams_active) == (0, 2, 0)
    assert not learner._last_step and not learner._episode_returns and len(learner._buffer) == 0
    add(learner, 'x' * MAX_STREAM_ID_LENGTH)
    assert learner.status().transitions_received == 1


def test_per_stream_state_is_kept_for_the_most_recent_max_streams_streams():
    learner = core(max_streams=4)
    for index in range(10):
        add(learner, f'arbiter_{index}')
    status = learner.status()
    assert (status.streams_active, status.streams_evicted) == (4, 6)
    assert set(learner._last_step) == {f'arbiter_{index}' for index in range(6, 10)}
    add(learner, 'arbiter_6', step=1)                 # heard from again: now the most recent
    add(learner, 'arbiter_new')                        # evicts arbiter_7, the least recent
    assert 'arbiter_6' in learner._last_step and 'arbiter_7' not in learner._last_step
    add(learner, 'arbiter_new', step=1, terminated=True)   # an episode's end frees its stream at once
    assert learner.status().streams_active == 3 and 'arbiter_new' not in learner._episode_returns
    for index in range(5000):
        add(learner, f'flood_{index}')
    assert len(learner._last_step) == len(learner._episode_returns) == learner.status().streams_active == 4


def test_a_wrong_sized_action_is_described_by_its_size_not_echoed():
    learner = core()
    with pytest.raises(ValueError) as refused:
        add(learner, 'a', action=[1.0] * 10 ** 6)
    assert len(str(refused.value)) < 100 and '1000000' in str(refused.value)


def test_the_head_check_reads_both_strings_in_place():
    def raw(frame: str, stream: str, swap: tuple[bytes, bytes] = (b'', b'')) -> bytes:
        message = Transition(stream_id=stream, observation=[0.0] * 7, next_observation=[0.0] * 7, action=[0.0] * 2)
        message.header.frame_id = frame
        data = serialize_message(message)
        return data.replace(*swap) if swap[0] else data

    def problem(data: bytes) -> tuple[str, bool]:
        found = check_transition_head(data)
        assert found is not None
        return found
    assert check_transition_head(raw('odom', 'arbiter')) is None
    assert check_transition_head(raw('f' * 256, 's' * 256)) is None
    assert problem(raw('f' * 257, 's')) == ('header.frame_id is 257 characters, more than 256', False)
    assert problem(raw('f', 's' * 257)) == ('stream_id is 257 characters, more than 256', False)
    assert problem(raw('odomXevil', 's', (b'odomXevil', b'odom\x00evil'))) == \
        ('header.frame_id contains a NUL character', False)
    assert problem(raw('', 'armXevil', (b'armXevil', b'arm\x00evil'))) == ('stream_id contains a NUL character', False)
    assert problem(raw('odom', 'arbiter')[:14])[1]          # cut inside a string: malformed
    assert problem(b'\x00\x01\x00\x00')[1] and problem(b'\x00')[1]
    assert problem(raw('odom', 'arbiter')[:12] + b'\xff\xff\xff\x7f' + raw('odom', 'arbiter')[16:])[1]
    longest = raw('f' * 256, 's' * 256)
    assert len(longest) <= max_transition_bytes(7, 2)


# ------------------------------------------------------------------ node
class Learner:
    def __init__(self, root) -> None:
        self.namespace = f'/hostile_learner_{os.getpid()}_{root.name}'
        policy = write_fresh_policy(root / 'policy.pt')
        self.node = NodeProcess('learner', 'learner', [
            '-r', f'__ns:={self.namespace}', '-p', f'policy_file:={policy}', '-p', 'training:=true',
            '-p', f'out_dir:={root / "run"}', '-p', f'update_every:={UPDATE_EVERY}',
            '-p', f'max_streams:={MAX_STREAMS}', '-p', 'status_period_s:=0.2'], root,
            env=node_environment(udp_only=True)).start()
        self.probe = Probe('hostile_learner_probe', self.namespace)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.statuses = self.probe.subscribe(LearnerStatus, 'learner_status', latched)
        self.diagnostics = self.probe.subscribe(DiagnosticArray, 'diagnostics', 10)
        self.publisher = self.probe.node.create_publisher(Transition, 'transition', QoSProfile(
            depth=5000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST))
        assert wait_until(lambda: self.publisher.get_subscription_count() > 0 and self.report(), WAIT_S), \
            self.node.log()[-3000:]

    def report(self) -> dict[str, str]:
        """The latest ``learner: input`` diagnostic, as a dict (empty before the first)."""
        arrays = self.probe.snapshot(self.diagnostics)
        if not arrays:
            return {}
        status = arrays[-1][1].status[0]
        return {'level': status.level, 'message': status.message,
                **{value.key: value.value for value in status.values}}

    def wait_for(self, **expected: int) -> dict[str, str]:
        def arrived() -> bool:
            report = self.report()
            return all(int(report.get(key, -1)) >= value for key, value in expected.items())
        assert self.publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=WAIT_S))
        assert wait_until(arrived, WAIT_S, poll=0.05), (expected, self.report(), self.node.log()[-2000:])
        return self.report()

    def close(self) -> None:
        self.probe.close()
        if self.node.alive:
            self.node.kill()


@pytest.fixture
def learner(tmp_path):
    started = Learner(tmp_path)
    try:
        yield started
    finally:
        started.close()


def transition(stream: str, step: int, source: int = TO) -> Transition:
    return Transition(stream_id=stream, episode=1, step=step, source=source, observation=[0.1] * 7,
                      next_observation=[0.2] * 7, action=[1.0, 0.1], reward=0.5, log_prob=-1.0, value=0.3)


@pytest.mark.slow
def test_new_1_mb_stream_ids_are_dropped_unread_and_memory_stays_bounded(learner):
    """A flood in which each valid transition carries a new 1 MB stream id (three passes of 200)."""
    learner.publisher.publish(transition('warm_up', 0))
    learner.wait_for(transitions_received=1)
    rss_before = rss_bytes(learner.node.pid)
    log_before = len(learner.node.log())
    for index in range(600):
        learner.publisher.publish(transition(f'{index:08d}' + 'x' * MiB, 0))
        if index % 50 == 49:   # paced: the publisher's history holds what is not yet acknowledged
            assert learner.publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=WAIT_S))
    report = learner.wait_for(transitions_malformed=600)
    assert int(report['transitions_received']) == 1 and int(report['streams_active']) == 1, report
    learner.publisher.publish(transition('warm_up', 1))
    learner.wait_for(transitions_received=2)
    growth = rss_bytes(learner.node.pid) - rss_before
    assert growth < RSS_GROWTH_BOUND, f'RSS grew by {growth / MiB:.0f} MiB'
    log = learner.node.log()
    assert len(log) - log_before < LOG_GROWTH_BOUND and 'xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx' not in log
    assert 'dropped unread' in log
    assert learner.node.interrupt() == 0, learner.node.log()[-3000:]


@pytest.mark.slow
def test_transitions_from_thousands_of_streams_keep_max_streams_of_state(learner):
    rss_before = None
    for index in range(3000):
        learner.publisher.publish(transition(f'stream_{index:05d}_' + 's' * 200, 0))
        if index == 199:
            learner.wait_for(transitions_received=200)
            rss_before = rss_bytes(learner.node.pid)
    report = learner.wait_for(transitions_received=3000)
    assert int(report['streams_active']) == MAX_STREAMS, report
    assert int(report['streams_evicted']) == 3000 - MAX_STREAMS, report
    growth = rss_bytes(learner.node.pid) - rss_before
    assert growth < RSS_GROWTH_BOUND, f'RSS grew by {growth / MiB:.0f} MiB'
    assert learner.node.interrupt() == 0, learner.node.log()[-3000:]


@pytest.mark.slow
def test_malformed_raw_cdr_is_counted_and_reported_and_valid_transitions_still_arrive(learner):
    valid = serialize_message(transition('clean', 0))
    rng = np.random.default_rng(0)
    # No Transition at all: a bare header, cut in half, random bytes, a string length past the end.
    malformed = [b'\x00\x01\x00\x00', valid[:len(valid) // 2], valid[:4] + bytes(rng.integers(0, 256, 64, np.uint8)),
                 valid[:12] + b'\xff\xff\xff\x7f' + valid[16:]]
    # Transitions with a string the node refuses: a NUL inside the stream id, a 257-character frame id.
    refused_message = transition('long_frame', 0)
    refused_message.header.frame_id = 'f' * 257
    refused = [serialize_message(transition('armXevil', 0)).replace(b'armXevil', b'arm\x00evil'),
               serialize_message(refused_message)]
    rounds = 20
    for step in range(rounds):
        for data in malformed + refused:
            learner.publisher.publish(data)
        message = transition('clean', step)
        message.header.stamp.sec = -(2 ** 31) if step % 2 else 2 ** 31 - 1   # stamps are not used: any will do
        learner.publisher.publish(serialize_message(message))
    report = learner.wait_for(transitions_received=rounds, transitions_malformed=rounds * len(malformed),
                              transitions_rejected=rounds * len(refused))
    assert int(report['transitions_received']) == rounds, report
    assert int(report['transitions_malformed']) == rounds * len(malformed), report
    assert int(report['transitions_rejected']) == rounds * len(refused), report
    warned = [array for _, array in learner.probe.snapshot(learner.diagnostics) if array.status[0].level == b'\x01']
    assert warned, 'no WARN diagnostic after transitions were dropped'
    log = learner.node.log()
    assert 'no Transition' in log and 'rejected' in log
    assert log.count('transition') < 50, 'every dropped transition was logged'
    status = learner.probe.snapshot(learner.statuses)[-1][1]
    assert status.transitions_received == rounds
    assert learner.node.interrupt() == 0, learner.node.log()[-3000:]

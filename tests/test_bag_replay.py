"""Integration tests of ``coto_bag replay`` over real DDS, on a synthetic log with known timing: the rate factor,
the topic filter, the start offset, looping and a Ctrl-C that still reports what was published.

The replay runs as a subprocess (as ``ros2 run coto_bag replay`` starts it); this process subscribes, once it
has discovered the replay's publishers (see :meth:`Listener.subscribe_when_published`). Timing is judged on
the replay's own publication stamps, never on when this process got to a message. Waits poll a condition with
a timeout; nothing relies on a fixed sleep.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from coto_bag.message_definitions import MessageDefinitionSource  # noqa: E402
from coto_bag.qos_profiles import QosProfileRecord  # noqa: E402
from coto_bag.rosbag2_mcap import Rosbag2McapWriter, TopicMetadata  # noqa: E402

pytestmark = pytest.mark.graph

PACKAGE_DIR = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src' / 'coto_bag'
PERIOD_NS = 50_000_000
COUNT = 40
TIMEOUT = 40.0


@pytest.fixture(scope='module')
def synthetic_log(tmp_path_factory) -> Path:
    """40 String and 40 Odometry messages 50 ms apart (1.95 s), and a topic the tests filter out."""
    path = tmp_path_factory.mktemp('replay') / 'timed.mcap'
    definitions = MessageDefinitionSource()
    reliable = QosProfileRecord(history='unknown', depth=0, reliability='reliable', durability='volatile')
    with Rosbag2McapWriter(path) as writer:
        for name, type_name in (('/bag_replay/chatter', 'std_msgs/msg/String'),
                                ('/bag_replay/odom', 'nav_msgs/msg/Odometry'),
                                ('/bag_replay/excluded', 'std_msgs/msg/String')):
            writer.create_topic(TopicMetadata(name, type_name, offered_qos_profiles=(reliable,)),
                                definitions.get(type_name))
        t0 = 1_000_000_000_000
        for i in range(COUNT):
            odometry = Odometry()
            odometry.pose.pose.position.x = float(i)
            writer.write('/bag_replay/chatter', serialize_message(String(data=f'chatter {i}')),
                         t0 + i * PERIOD_NS, t0 + i * PERIOD_NS)
            writer.write('/bag_replay/odom', serialize_message(odometry), t0 + i * PERIOD_NS + 1_000_000,
                         t0 + i * PERIOD_NS)
            writer.write('/bag_replay/excluded', serialize_message(String(data='no')), t0 + i * PERIOD_NS + 2,
                         t0 + i * PERIOD_NS)
    return path


class Listener:
    def __init__(self):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('bag_replay_listener', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: Dict[str, List[tuple]] = {}

    def subscribe(self, message_type, topic: str) -> None:
        """Keep (publication stamp [s], message) of each message: the stamp is the replay's clock when it sent it."""
        self.received[topic] = []
        self.node.create_subscription(
            message_type, topic,
            lambda message, info, t=topic: self.received[t].append((info['source_timestamp'] * 1e-9, message)), 100)

    def subscribe_when_published(self, replay: subprocess.Popen, topics: Dict[str, type]) -> None:
        """Subscribe once this node has discovered the replay's publisher of each topic. A reader created then is
        matched with them at once, so the replay (--wait-for-subscribers) starts only after both sides matched;
        the other way round its first messages could reach a reader that had not matched it yet, and arrive only
        when repaired, late."""
        assert self.spin_until(lambda: all(self.node.count_publishers(t) > 0 for t in topics)
                               or replay.poll() is not None, TIMEOUT), "the replay's publishers never appeared"
        for topic, message_type in topics.items():
            self.subscribe(message_type, topic)

    def spin_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def counts(self) -> Dict[str, int]:
        return {topic: len(messages) for topic, messages in self.received.items()}

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def start_replay(log: Path, *options: str) -> subprocess.Popen:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(PACKAGE_DIR)] + [p for p in sys.path if p])
    return subprocess.Popen([sys.executable, '-m', 'coto_bag.replay_node', str(log), *options], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(process: subprocess.Popen, listener: Listener) -> str:
    assert listener.spin_until(lambda: process.poll() is not None, TIMEOUT), 'replay did not finish'
    return process.stdout.read()


def test_replay_keeps_the_timing_scaled_by_the_rate_and_honours_the_filter(synthetic_log):
    listener = Listener()
    replay = start_replay(synthetic_log, '--rate', '2', '--exclude-regex', '.*/excluded',
                          '--wait-for-subscribers', '--wait-timeout', str(TIMEOUT))
    try:
        listener.subscribe_when_published(replay, {'/bag_replay/chatter': String, '/bag_replay/odom': Odometry})
        listener.subscribe(String, '/bag_replay/excluded')     # never published: nothing to wait for
        output = finish(replay, listener)
        assert replay.returncode == 0, output
        expected = {'/bag_replay/chatter': COUNT, '/bag_replay/odom': COUNT, '/bag_replay/excluded': 0}
        assert listener.spin_until(lambda: listener.counts() == expected, TIMEOUT), (listener.counts(), output)
    finally:
        if replay.poll() is None:
            replay.kill()
        listener.close()
    summary = json.loads(output.strip().splitlines()[-1])
    assert summary['published'] == {'/bag_replay/chatter': COUNT, '/bag_replay/odom': COUNT}
    assert summary['topics_without_subscribers'] == []
    assert [m.data for _, m in listener.received['/bag_replay/chatter']] == [f'chatter {i}' for i in range(COUNT)]
    assert [m.pose.pose.position.x for _, m in listener.received['/bag_replay/odom']] == list(map(float, range(COUNT)))
    # Message k is due k x 50 ms / 2 after the start and sent no earlier, at most max_lateness_s later (what
    # the replay measured just before sending; 0.2 s more for a process preempted between measuring and
    # stamping): relative to the first, each is that close to its scaled schedule. How late a loaded machine
    # makes it is not asserted; a rate ignored (50 ms apart) would be off by up to 0.975 s.
    sent = np.asarray([t for t, _ in listener.received['/bag_replay/chatter']])
    due = np.arange(COUNT) * PERIOD_NS * 1e-9 / 2
    off_schedule = np.abs((sent - sent[0]) - due)
    assert off_schedule.max() <= summary['max_lateness_s'] + 0.2, \
        (float(off_schedule.max()), summary['max_lateness_s'])


def test_replay_start_offset_loop_and_ctrl_c(synthetic_log):
    listener = Listener()
    replay = start_replay(synthetic_log, '--include-regex', '/bag_replay/chatter', '--start-offset', '1.0',
                          '--loop', '--rate', '4', '--wait-for-subscribers', '--wait-timeout', str(TIMEOUT))
    try:
        listener.subscribe_when_published(replay, {'/bag_replay/chatter': String})
        # From 1.0 s on: messages 20..39 per pass. A second pass has begun once more than 20 arrived.
        assert listener.spin_until(lambda: listener.counts()['/bag_replay/chatter'] > 25, TIMEOUT), \
            listener.counts()
        replay.send_signal(signal.SIGINT)
        output = finish(replay, listener)
    finally:
        if replay.poll() is None:
            replay.kill()
        listener.close()
    assert replay.returncode == 0, output
    summary = json.loads(output.strip().splitlines()[-1])
    assert summary['passes'] >= 2
    received = [m.data for _, m in listener.received['/bag_replay/chatter']]
    assert received[:20] == [f'chatter {i}' for i in range(20, 40)]
    assert received[20:25] == [f'chatter {i}' for i in range(20, 25)]
    assert len(received) <= summary['published']['/bag_replay/chatter']


def test_replay_refuses_a_missing_log(tmp_path):
    replay = start_replay(tmp_path / 'nothing.mcap')
    output, _ = replay.communicate(timeout=TIMEOUT)
    assert replay.returncode == 2 and 'no such log' in output


def test_replay_refuses_a_parameter_it_does_not_have_in_one_line(synthetic_log):
    replay = start_replay(synthetic_log, '--ros-args', '-p', 'use_sim_tim:=true')
    output, _ = replay.communicate(timeout=TIMEOUT)
    assert replay.returncode == 2, output
    assert ("replay: invalid configuration: node 'replay' has no parameter 'use_sim_tim' "
            "(did you mean 'use_sim_time'?)") in output.splitlines(), output
    assert 'Traceback' not in output

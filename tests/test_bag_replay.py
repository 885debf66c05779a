"""Integration tests of ``coto_bag replay`` over real DDS, on a synthetic log with known timing: the rate factor,
the topic filter, the start offset, looping and a Ctrl-C that still reports what was published.

The replay runs as a subprocess (as ``ros2 run coto_bag replay`` starts it); this process subscribes.
Waits poll a condition with a timeout; nothing relies on a fixed sleep.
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
        self.received[topic] = []
        self.node.create_subscription(
            message_type, topic, lambda message, t=topic: self.received[t].append((time.monotonic(), message)), 100)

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
    listener.subscribe(String, '/bag_replay/chatter')
    listener.subscribe(Odometry, '/bag_replay/odom')
    listener.subscribe(String, '/bag_replay/excluded')
    replay = start_replay(synthetic_log, '--rate', '2', '--exclude-regex', '.*/excluded',
                          '--wait-for-subscribers', '--wait-timeout', '20')
    try:
        output = finish(replay, listener)
        assert replay.returncode == 0, output
        expected = {'/bag_replay/chatter': COUNT, '/bag_replay/odom': COUNT, '/bag_replay/excluded': 0}
        assert listener.spin_until(lambda: listener.counts() == expected, 5.0), (listener.counts(), output)
    finally:
        if replay.poll() is None:
            replay.kill()
        listener.close()
    summary = json.loads(output.strip().splitlines()[-1])
    assert summary['published'] == {'/bag_replay/chatter': COUNT, '/bag_replay/odom': COUNT}
    assert summary['topics_without_subscribers'] == []
    assert [m.data for _, m in listener.received['/bag_replay/chatter']] == [f'chatter {i}' for i in range(COUNT)]
    assert [m.pose.pose.position.x for _, m in listener.received['/bag_replay/odom']] == list(map(float, range(COUNT)))
    # 39 periods of 50 ms at rate 2: 0.975 s between the first and last chatter message, 25 ms per period.
    arrivals = np.asarray([t for t, _ in listener.received['/bag_replay/chatter']])
    span, spacing = arrivals[-1] - arrivals[0], float(np.median(np.diff(arrivals)))
    assert 0.9 < span < 1.4, span
    assert 0.020 < spacing < 0.035, spacing
    assert summary['max_lateness_s'] < 0.25


def test_replay_start_offset_loop_and_ctrl_c(synthetic_log):
    listener = Listener()
    listener.subscribe(String, '/bag_replay/chatter')
    replay = start_replay(synthetic_log, '--include-regex', '/bag_replay/chatter', '--start-offset', '1.0',
                          '--loop', '--rate', '4', '--wait-for-subscribers', '--wait-timeout', '20')
    try:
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

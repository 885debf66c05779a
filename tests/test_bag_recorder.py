"""Integration tests of ``coto_bag recorder`` (and of replaying what it recorded) over real DDS.

The recorder runs as a subprocess, exactly as ``ros2 run coto_bag recorder`` starts it; this process publishes
std_msgs, nav_msgs/Odometry and coto_interfaces/Decision and checks the file with the MCAP libraries' own
readers. Every wait polls a condition with a timeout; nothing relies on a fixed sleep.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List

import pytest

rclpy = pytest.importorskip('rclpy')
from coto_interfaces.msg import CarCommand, Decision  # noqa: E402
from mcap.reader import NonSeekingReader, make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from coto_bag.message_definitions import DELIMITER_LINE, MessageDefinitionSource  # noqa: E402
from coto_bag.qos_profiles import parse_offered_qos_profiles  # noqa: E402
from coto_bag.rosbag2_mcap import Rosbag2McapReader  # noqa: E402

pytestmark = pytest.mark.graph

PACKAGE_DIR = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src' / 'coto_bag'
DISCOVERY_TIMEOUT = 20.0
#: A Python node process from exec to publishing (rclpy and the MCAP reader import) on a loaded 2-core machine.
START_TIMEOUT = 60.0
EXIT_TIMEOUT = 20.0
COUNT = 30


def wait_until(condition: Callable[[], bool], timeout: float, spin: Callable[[], None]) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        spin()
    return condition()


def subprocess_env(**extra: str) -> Dict[str, str]:
    env = dict(os.environ)   # the root conftest's ROS_DOMAIN_ID / discovery range / log dir
    env['PYTHONPATH'] = os.pathsep.join([str(PACKAGE_DIR)] + [p for p in sys.path if p])
    env['PYTHONUNBUFFERED'] = '1'
    env.update(extra)
    return env


def start_recorder(output: Path, *parameters: str, env: Dict[str, str] | None = None,
                   include_regex: str = '/bag_test/.*') -> subprocess.Popen:
    command = [sys.executable, '-m', 'coto_bag.recorder_node', '--ros-args', '-p', f'output:={output}',
               '-p', f'include_regex:={include_regex}']
    for parameter in parameters:
        command += ['-p', parameter]
    return subprocess.Popen(command, env=env or subprocess_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def stop(process: subprocess.Popen, signum: int) -> str:
    process.send_signal(signum)
    try:
        output, _ = process.communicate(timeout=EXIT_TIMEOUT)
    except subprocess.TimeoutExpired:
        process.kill()
        output, _ = process.communicate()
        pytest.fail(f'recorder did not exit within {EXIT_TIMEOUT} s after signal {signum}:\n{output}')
    return output


def clean_up(recorder: subprocess.Popen, graph: 'Publishers') -> None:
    """After a test, passed or failed: a recorder still running is killed, the test's own node closed."""
    if recorder.poll() is None:
        recorder.kill()
        recorder.communicate()
    graph.close()


class Publishers:
    """A node of our own in its own context, publishing the test topics."""

    def __init__(self, name: str):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.publishers = {}

    def add(self, message_type, topic: str, qos: QoSProfile | int = 10):
        self.publishers[topic] = self.node.create_publisher(message_type, topic, qos)
        return self.publishers[topic]

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.02)

    def wait_for_subscribers(self, topics: List[str] | None = None) -> None:
        pubs = [self.publishers[t] for t in (topics or self.publishers)]
        assert wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), DISCOVERY_TIMEOUT,
                          self.spin), 'the recorder never subscribed'

    def wait_for_acks(self) -> None:
        for publisher in self.publishers.values():
            assert publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=10.0))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def make_decision(i: int) -> Decision:
    message = Decision(stream_id='/bag_test', episode=1, step=i, to_reward=0.01 * i, rl_reward=-0.01 * i,
                       planner_solve_time=0.001 * (i + 1), decision_latency=0.002)
    message.executed = CarCommand(velocity=1.0, steering_angle=0.1, source=CarCommand.SOURCE_TO)
    message.winner = CarCommand.SOURCE_TO
    return message


def make_odometry(i: int) -> Odometry:
    message = Odometry()
    message.header.frame_id = 'odom'
    message.child_frame_id = 'base_link'
    message.pose.pose.position.x = 0.25 * i
    return message


@dataclass
class Recording:
    bag_dir: Path
    counts_file: Path
    output: str
    published: Dict[str, list]
    started_ns: int
    stopped_ns: int


@pytest.fixture(scope='module')
def recording(tmp_path_factory) -> Recording:
    """One recording stopped with SIGINT: 30 String, 30 Odometry (best effort) and 30 Decision messages."""
    root = tmp_path_factory.mktemp('recording')
    bag_dir, counts_file = root / 'bag', root / 'counts.json'
    graph = Publishers('bag_test_publisher')
    best_effort = QoSProfile(depth=50, reliability=QoSReliabilityPolicy.BEST_EFFORT)
    latched = QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    graph.add(String, '/bag_test/chatter', 50)
    graph.add(Odometry, '/bag_test/odom', best_effort)
    graph.add(Decision, '/bag_test/decision', 50)
    graph.add(String, '/bag_test/latched', latched)
    started_ns = time.time_ns()
    recorder = start_recorder(bag_dir, f'counts_file:={counts_file}')
    try:
        graph.wait_for_subscribers()
        published = {'/bag_test/chatter': [], '/bag_test/odom': [], '/bag_test/decision': [],
                     '/bag_test/latched': []}
        latched_message = String(data='latched')
        graph.publishers['/bag_test/latched'].publish(latched_message)
        published['/bag_test/latched'].append(latched_message)
        for i in range(COUNT):
            messages = {'/bag_test/chatter': String(data=f'chatter {i}'), '/bag_test/odom': make_odometry(i),
                        '/bag_test/decision': make_decision(i)}
            for topic, message in messages.items():
                graph.publishers[topic].publish(message)
                published[topic].append(message)
            graph.spin()   # 20 ms apart: a gentle 50 Hz, nothing for best effort to drop on loopback
        graph.wait_for_acks()
        output = stop(recorder, signal.SIGINT)
        stopped_ns = time.time_ns()
    finally:
        clean_up(recorder, graph)
    assert recorder.returncode == 0, output
    return Recording(bag_dir, counts_file, output, published, started_ns, stopped_ns)


def _mcap(recording: Recording) -> Path:
    return recording.bag_dir / 'bag_0.mcap'


def test_sigint_finalises_the_file_with_summary_and_index(recording):
    with open(_mcap(recording), 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.chunk_indexes, 'no chunk index: the file was not finalised'
    assert _mcap(recording).read_bytes()[-8:] == b'\x89MCAP0\r\n'
    assert (recording.bag_dir / 'metadata.yaml').is_file()
    assert Rosbag2McapReader(recording.bag_dir).bag_metadata()['message_count'] == 3 * COUNT + 1


def test_counts_equal_what_was_published(recording):
    expected = {topic: len(messages) for topic, messages in recording.published.items()}
    assert Rosbag2McapReader(recording.bag_dir).message_counts() == expected
    sidecar = json.loads(recording.counts_file.read_text())
    assert sidecar['message_counts'] == expected and sidecar['finalized'] is True
    # The final log line states the counts too.
    assert f'/bag_test/decision: {COUNT}' in recording.output and 'recorded 91 messages' in recording.output


def test_messages_decode_with_mcap_ros2_to_what_was_published(recording):
    decoded: Dict[str, list] = {topic: [] for topic in recording.published}
    with open(_mcap(recording), 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        for _schema, channel, message, ros_msg in reader.iter_decoded_messages():
            decoded[channel.topic].append((message, ros_msg))
            # Receive time is the recorder's, between start and stop; publish time the sender's, not later.
            assert recording.started_ns <= message.log_time <= recording.stopped_ns
            assert message.publish_time <= message.log_time + 1_000_000
    assert [m.data for _, m in decoded['/bag_test/chatter']] == [m.data for m in recording.published['/bag_test/chatter']]
    assert [m.pose.pose.position.x for _, m in decoded['/bag_test/odom']] == \
        [m.pose.pose.position.x for m in recording.published['/bag_test/odom']]
    assert [(m.step, m.planner_solve_time, m.executed.velocity) for _, m in decoded['/bag_test/decision']] == \
        [(m.step, m.planner_solve_time, m.executed.velocity) for m in recording.published['/bag_test/decision']]
    for topic, pairs in decoded.items():
        assert [message.sequence for message, _ in pairs] == list(range(1, len(pairs) + 1)), topic


def test_schemas_carry_rosbag2s_full_definitions(recording):
    with open(_mcap(recording), 'rb') as stream:
        summary = make_reader(stream).get_summary()
    schemas = {schema.name: schema for schema in summary.schemas.values()}
    assert set(schemas) == {'std_msgs/msg/String', 'nav_msgs/msg/Odometry', 'coto_interfaces/msg/Decision'}
    source = MessageDefinitionSource()
    for name, schema in schemas.items():
        assert schema.encoding == 'ros2msg'
        assert schema.data.decode() == source.get(name).text
    decision = schemas['coto_interfaces/msg/Decision'].data.decode()
    separator = '\n' + '=' * 80 + '\n'
    assert DELIMITER_LINE == '=' * 80
    assert f'{separator}MSG: coto_interfaces/CarCommand\n' in decision
    assert f'{separator}MSG: std_msgs/Header\n' in decision
    assert f'{separator}MSG: builtin_interfaces/Time\n' in decision


def test_channels_carry_the_offered_qos_and_type_hash(recording):
    channels = Rosbag2McapReader(recording.bag_dir).topics()
    for topic in recording.published:
        assert channels[topic].message_encoding == 'cdr'
        assert channels[topic].type_description_hash.startswith('RIHS01_')
        assert 'offered_qos_profiles' in channels[topic].metadata
    assert [p.reliability for p in channels['/bag_test/odom'].offered_qos_profiles] == ['best_effort']
    assert [p.reliability for p in channels['/bag_test/chatter'].offered_qos_profiles] == ['reliable']
    latched = parse_offered_qos_profiles(channels['/bag_test/latched'].metadata['offered_qos_profiles'])
    assert [p.durability for p in latched] == ['transient_local']


def test_replay_republishes_the_recorded_counts(recording):
    """The recorded log, replayed by ``coto_bag replay``, reaches a subscriber with the same counts and bytes.

    The listener subscribes only once it has discovered the replay's publishers: a new reader is matched at
    once with the writers its participant already knows, so the replay, which starts publishing when *it*
    sees the subscriptions (--wait-for-subscribers), can only see them after they were matched on this side.
    The other way round (subscriptions first), the replay could see a subscription before that reader had
    matched its writer, and the best-effort odometry it then sent would be dropped: it is never repaired.
    """
    graph = Publishers('bag_test_replay_listener')
    received: Dict[str, List[bytes]] = {topic: [] for topic in recording.published}
    best_effort = QoSProfile(depth=100, reliability=QoSReliabilityPolicy.BEST_EFFORT)
    latched = QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    replay = subprocess.Popen([sys.executable, '-m', 'coto_bag.replay_node', str(recording.bag_dir),
                               '--wait-for-subscribers', '--wait-timeout', str(START_TIMEOUT)],
                              env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        topics = (('/bag_test/chatter', String, 100), ('/bag_test/odom', Odometry, best_effort),
                  ('/bag_test/decision', Decision, 100), ('/bag_test/latched', String, latched))
        assert wait_until(lambda: all(graph.node.count_publishers(topic) > 0 for topic, _, _ in topics)
                          or replay.poll() is not None, START_TIMEOUT, graph.spin), \
            'the replay\'s publishers never appeared'
        for topic, message_type, qos in topics:
            graph.node.create_subscription(message_type, topic, lambda data, t=topic: received[t].append(data),
                                           qos, raw=True)
        expected = {topic: len(messages) for topic, messages in recording.published.items()}
        assert wait_until(lambda: replay.poll() is not None, 2 * START_TIMEOUT, graph.spin), 'the replay never ended'
        output = replay.stdout.read()
        assert replay.returncode == 0, output
        assert wait_until(lambda: {t: len(v) for t, v in received.items()} == expected, 30.0, graph.spin), \
            ({t: len(v) for t, v in received.items()}, output)
    finally:
        if replay.poll() is None:
            replay.kill()
        graph.close()
    assert json.loads(output.strip().splitlines()[-1])['published'] == expected
    recorded = {topic: [m.data for m in Rosbag2McapReader(recording.bag_dir).messages(lambda t, x=topic: t == x)]
                for topic in recording.published}
    assert received == recorded


def test_sigterm_finalises_and_topics_appearing_later_are_recorded(tmp_path):
    graph = Publishers('bag_test_late_publisher')
    graph.add(String, '/bag_test/early', 20)
    recorder = start_recorder(tmp_path / 'late.mcap', 'flush_interval:=0.2')
    try:
        graph.wait_for_subscribers()
        graph.publishers['/bag_test/early'].publish(String(data='early'))
        # A topic that appears while recording must be picked up by the graph polling.
        graph.add(Odometry, '/bag_test/late_odom', 20)
        graph.wait_for_subscribers(['/bag_test/late_odom'])
        for i in range(5):
            graph.publishers['/bag_test/late_odom'].publish(make_odometry(i))
        graph.wait_for_acks()
        output = stop(recorder, signal.SIGTERM)
    finally:
        clean_up(recorder, graph)
    assert recorder.returncode == 0, output
    reader = Rosbag2McapReader(tmp_path / 'late.mcap')
    assert reader.finalized
    assert reader.message_counts() == {'/bag_test/early': 1, '/bag_test/late_odom': 5}


def test_a_misspelt_parameter_is_refused_in_one_line_before_any_file_is_opened(tmp_path):
    """rclpy ignores undeclared overrides: `-p output_dir:=...` would record to the default place unnoticed."""
    recorder = start_recorder(tmp_path / 'refused.mcap', 'output_dir:=/nowhere')
    output, _ = recorder.communicate(timeout=EXIT_TIMEOUT)
    assert recorder.returncode == 2, output
    assert ("recorder: invalid configuration: node 'recorder' has no parameter 'output_dir' "
            "(did you mean 'output'?)") in output.splitlines(), output
    assert 'Traceback' not in output
    assert not (tmp_path / 'refused.mcap').exists()


def test_sigkill_leaves_a_file_readable_up_to_its_last_complete_chunk(tmp_path):
    path = tmp_path / 'killed.mcap'
    graph = Publishers('bag_test_kill_publisher')
    graph.add(String, '/bag_test/chatter', 100)
    # UDP only for the process we kill: a killed Fast DDS participant would leave its shared-memory files behind.
    recorder = start_recorder(path, 'flush_interval:=0.2', 'chunk_size:=4096',
                              env=subprocess_env(FASTDDS_BUILTIN_TRANSPORTS='UDPv4'))
    try:
        graph.wait_for_subscribers()
        for i in range(40):
            graph.publishers['/bag_test/chatter'].publish(String(data=f'flushed {i}'))
        graph.wait_for_acks()

        def readable() -> int:
            return len(list(Rosbag2McapReader(path).messages()))

        # The periodic flush (0.2 s) writes the open chunk out: wait until all 40 are readable from disk.
        assert wait_until(lambda: readable() == 40, 10.0, graph.spin), readable()
        for i in range(10):   # these may still sit in the open chunk when the process dies
            graph.publishers['/bag_test/chatter'].publish(String(data=f'in flight {i}'))
        recorder.kill()
        recorder.communicate(timeout=EXIT_TIMEOUT)
    finally:
        clean_up(recorder, graph)
    assert recorder.returncode == -signal.SIGKILL
    reader = Rosbag2McapReader(path)
    assert not reader.finalized
    data = [m.data for m in reader.messages()]
    assert 40 <= len(data) <= 50
    with open(path, 'rb') as stream:   # the MCAP library's own reader agrees on the readable prefix
        library_count = 0
        try:
            for _ in NonSeekingReader(stream).iter_messages(log_time_order=False):
                library_count += 1
        except Exception:  # noqa: BLE001 - the library raises at the cut tail; what came before counts
            pass
        assert library_count >= 40


def test_with_sim_time_receive_times_come_from_clock(tmp_path):
    """As rosbag2: with use_sim_time the log time is the node's /clock time (publish time stays the sender's)."""
    graph = Publishers('bag_test_clock_publisher')
    graph.add(Clock, '/clock', 10)
    graph.add(String, '/bag_test/sim_chatter', 20)
    sim_start_ns = 1_000 * 1_000_000_000
    ticks = [0]

    def tick() -> None:   # the sim's 10 ms clock, published while we wait
        ticks[0] += 1
        stamp = sim_start_ns + ticks[0] * 10_000_000
        graph.publishers['/clock'].publish(Clock(clock=rclpy.time.Time(nanoseconds=stamp).to_msg()))
        graph.spin()

    recorder = start_recorder(tmp_path / 'sim.mcap', 'use_sim_time:=true',
                              include_regex='/bag_test/.*|/clock')
    try:
        chatter = graph.publishers['/bag_test/sim_chatter']
        assert wait_until(lambda: chatter.get_subscription_count() > 0, DISCOVERY_TIMEOUT, tick)
        for i in range(5):
            chatter.publish(String(data=f'sim {i}'))
            tick()
        graph.wait_for_acks()
        output = stop(recorder, signal.SIGINT)
    finally:
        clean_up(recorder, graph)
    assert recorder.returncode == 0, output
    messages = list(Rosbag2McapReader(tmp_path / 'sim.mcap').messages(lambda topic: topic == '/bag_test/sim_chatter'))
    # Compare decoded: the middleware pads CDR payloads to 4 bytes, and the recorder keeps the bytes as received.
    assert [deserialize_message(m.data, String).data for m in messages] == [f'sim {i}' for i in range(5)]
    last_tick_ns = sim_start_ns + ticks[0] * 10_000_000
    assert all(sim_start_ns < m.log_time_ns <= last_tick_ns for m in messages)
    assert all(m.publish_time_ns > 1_600_000_000 * 1_000_000_000 for m in messages)   # wall clock


def test_ready_answers_once_every_asked_topic_is_recorded_and_nothing_after_it_is_missed(tmp_path):
    """The lock-step start handshake (an arbiter's recorder_node): ``/recorder/ready`` answers ready only when the
    recorder holds a subscription to every asked topic it records, matched with each of its publishers, and says
    which it lacks until then; a topic its rules leave out is named as excluded, never waited for. A message
    published once that answer came and the publisher has matched in turn (as the arbiter checks of its own
    publishers) is in the file."""
    from coto_interfaces.srv import RecordingReady
    output_path = tmp_path / 'ready.mcap'
    graph = Publishers('bag_test_ready')
    client = graph.node.create_client(RecordingReady, '/recorder/ready')
    recorder = start_recorder(output_path, 'topic_polling_interval:=30.0')   # only the handshake discovers
    asked = ['/bag_test/first', '/bag_test/second', '/elsewhere']
    try:
        assert wait_until(client.service_is_ready, START_TIMEOUT, graph.spin), 'no /recorder/ready'

        def ask() -> RecordingReady.Response:
            future = client.call_async(RecordingReady.Request(topics=asked))
            assert wait_until(future.done, DISCOVERY_TIMEOUT, graph.spin), 'no answer from /recorder/ready'
            return future.result()
        answer = ask()     # nothing published yet: both recorded topics pending, the third excluded
        assert (answer.ready, list(answer.pending), list(answer.excluded)) == \
            (False, asked[:2], ['/elsewhere']), answer
        assert answer.message == 'not yet: /bag_test/first, /bag_test/second'
        first = graph.add(String, '/bag_test/first', 10)
        second = graph.add(Decision, '/bag_test/second', 50)
        deadline = time.monotonic() + DISCOVERY_TIMEOUT
        while not answer.ready:
            assert time.monotonic() < deadline, answer.message
            answer = ask()
            assert set(answer.pending) <= set(asked[:2]) and list(answer.excluded) == ['/elsewhere'], answer
        assert answer.message == 'recording 2 of the 3 topics asked'
        graph.wait_for_subscribers()
        first.publish(String(data='right after ready'))
        second.publish(make_decision(1))
        graph.wait_for_acks()
        output = stop(recorder, signal.SIGINT)
    finally:
        clean_up(recorder, graph)
    assert recorder.returncode == 0, output
    assert Rosbag2McapReader(output_path).message_counts() == {'/bag_test/first': 1, '/bag_test/second': 1}

"""The live view (``ros2 run coto_bag live_view``): a running sim's topics reach a plain WebSocket client that speaks
the Foxglove protocol (subprotocol foxglove.sdk.v1), as Foxglove does: advertised with their ROS type and full
ros2msg schema, subscribed, received as CDR that decodes to the sim's messages; the server listens on loopback.
A port already taken is one line and exit 2, and the launcher's graph carries on without its live view."""
from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import struct
import subprocess
import time

import pytest

pytest.importorskip('rclpy')
websockets = pytest.importorskip('websockets')
pytest.importorskip('foxglove')

from rclpy.serialization import deserialize_message  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from graph_harness import NodeProcess, node_environment  # noqa: E402
from test_graph_support import REPO, make_policy_file  # noqa: E402

pytestmark = pytest.mark.graph

NAMESPACE = f'/live_{os.getpid()}'
TIMEOUT_S = 60.0
MESSAGE_DATA = 0x01        # Foxglove WebSocket protocol: binary opcode of a message


def listening_addresses(port: int) -> set[str]:
    """The local addresses that listen on TCP ``port`` (from /proc/net/tcp, hex little-endian IPv4)."""
    found = set()
    with open('/proc/net/tcp') as table:
        for line in table.readlines()[1:]:
            local, _remote, state = line.split()[1:4]
            address, local_port = local.split(':')
            if int(local_port, 16) == port and state == '0A':       # LISTEN
                found.add('.'.join(str(b) for b in reversed(bytes.fromhex(address))))
    return found


@pytest.fixture
def graph(tmp_path):
    environment = node_environment(udp_only=True)
    sim = NodeProcess('sim', 'sim', ['-r', f'__ns:={NAMESPACE}', '-p', 'real_time:=true'], tmp_path,
                      env=environment).start()
    view = NodeProcess('live_view', 'live_view', ['-p', 'port:=0', '-p', f'include_regex:=^{NAMESPACE}/',
                                                  '-p', 'topic_polling_interval_s:=0.2'], tmp_path,
                       env=environment).start()
    try:
        yield sim, view
    finally:
        for process in (view, sim):
            if process.alive:
                assert process.interrupt() == 0, process.log()[-3000:]


async def receive(port: int, wanted: dict[str, type]) -> dict[str, object]:
    """Connect as Foxglove does, subscribe to the ``wanted`` topics once advertised, return one decoded message
    of each and their advertisements."""
    async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'],
                                  max_size=None) as socket:
        assert socket.subprotocol == 'foxglove.sdk.v1'
        channels, subscribed, decoded = {}, {}, {}
        deadline = time.monotonic() + TIMEOUT_S
        while len(decoded) < len(wanted):
            remaining = deadline - time.monotonic()
            assert remaining > 0, f'advertised {sorted(c["topic"] for c in channels.values())}, got {sorted(decoded)}'
            frame = await asyncio.wait_for(socket.recv(), timeout=remaining)
            if isinstance(frame, str):
                message = json.loads(frame)
                if message['op'] == 'advertise':
                    for channel in message['channels']:
                        channels[channel['id']] = channel
                        if channel['topic'] in wanted and channel['topic'] not in subscribed.values():
                            subscription = len(subscribed) + 1
                            subscribed[subscription] = channel['topic']
                            await socket.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                                {'id': subscription, 'channelId': channel['id']}]}))
                elif message['op'] == 'status' and 'Unknown channel ID' in message.get('message', ''):
                    # A subscription that raced the channel's registration (seen with foxglove-sdk 0.30.3, about
                    # one run in three): subscribe again, as a client that retries.
                    await asyncio.sleep(0.1)
                    by_topic = {c['topic']: c['id'] for c in channels.values()}
                    for subscription, topic in subscribed.items():
                        if topic not in decoded:
                            await socket.send(json.dumps({'op': 'unsubscribe', 'subscriptionIds': [subscription]}))
                            await socket.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                                {'id': subscription, 'channelId': by_topic[topic]}]}))
                continue
            assert frame[0] == MESSAGE_DATA, frame[:1]
            subscription, _log_time = struct.unpack_from('<IQ', frame, 1)
            topic = subscribed[subscription]
            decoded.setdefault(topic, deserialize_message(frame[13:], wanted[topic]))
        return {'decoded': decoded, 'channels': {c['topic']: c for c in channels.values()}}


def test_a_foxglove_client_receives_the_graphs_topics_live(graph):
    _sim, view = graph
    deadline = time.monotonic() + TIMEOUT_S
    while not (match := re.search(r'ws://127\.0\.0\.1:(\d+)', view.log())) and time.monotonic() < deadline:
        assert view.alive, view.log()[-3000:]
        time.sleep(0.1)                     # the node's log: no event to wait on
    assert match, view.log()[-3000:]
    port = int(match.group(1))
    assert listening_addresses(port) == {'127.0.0.1'}, listening_addresses(port)     # loopback only

    wanted = {f'{NAMESPACE}/odom': Odometry, f'{NAMESPACE}/tf': TFMessage}
    got = asyncio.run(receive(port, wanted))
    odom_channel = got['channels'][f'{NAMESPACE}/odom']
    assert (odom_channel['encoding'], odom_channel['schemaName'], odom_channel['schemaEncoding']) == \
        ('cdr', 'nav_msgs/msg/Odometry', 'ros2msg')
    assert 'MSG: geometry_msgs/PoseWithCovariance' in odom_channel['schema']      # the full definition
    odometry, transforms = got['decoded'][f'{NAMESPACE}/odom'], got['decoded'][f'{NAMESPACE}/tf']
    assert (odometry.header.frame_id, odometry.child_frame_id) == ('odom', 'base_link')
    assert transforms.transforms[0].child_frame_id == 'base_link'
    assert '/rosout' not in got['channels']             # only the selected topics


@pytest.fixture
def taken_port():
    """A loopback TCP port this test listens on, as another live view or Foxglove server would."""
    with socket.socket() as holder:
        holder.bind(('127.0.0.1', 0))
        holder.listen()
        yield holder.getsockname()[1]


def test_a_taken_port_is_one_line_and_exit_2(tmp_path, taken_port):
    view = NodeProcess('live_view', 'live_view', ['-p', f'port:={taken_port}'], tmp_path).start()
    try:
        code = view.process.wait(timeout=TIMEOUT_S)
    finally:
        if view.alive:
            view.process.kill()
    lines = [line for line in view.log().splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1, view.log()[-3000:]
    assert f'ws://127.0.0.1:{taken_port}' in lines[0] and 'port:=' in lines[0], lines[0]


def test_the_graph_carries_on_when_its_live_view_cannot_start(tmp_path, taken_port):
    """launch_graph.sh with the live view on a taken port: one line says so, the episodes go on, Ctrl-C stops it."""
    import yaml
    config = tmp_path / 'graph.yaml'
    config.write_text(yaml.safe_dump({
        'graph': {'groups': 1, 'lock_step': True, 'episodes': 0, 'first_seed': 1_000_000_000,
                  'policy_file': str(make_policy_file(tmp_path / 'policy.pt')), 'record': False},
        'sim': {'ros__parameters': {'env': {'episode_steps': 20}}},
    }))
    output = tmp_path / 'launch.log'
    with open(output, 'w') as log:
        launcher = subprocess.Popen(['bash', str(REPO / 'scripts' / 'launch_graph.sh'), str(config),
                                     '--live-view-port', str(taken_port)], stdout=log,
                                    stderr=subprocess.STDOUT, start_new_session=True, cwd=REPO)
    try:
        def arbiter_log() -> str:
            found = re.search(r'--params-file (\S+)/params/', output.read_text())
            path = found and os.path.join(found.group(1), 'logs', 'g0_arbiter.log')
            return open(path).read() if path and os.path.exists(path) else ''

        def episodes_done() -> int:
            return len(re.findall(r'\]: episode \d+ \(seed', arbiter_log(), re.M))

        def wait_for(condition) -> None:
            deadline = time.monotonic() + 3 * TIMEOUT_S
            while launcher.poll() is None and time.monotonic() < deadline and not condition():
                time.sleep(0.1)             # the launcher's output and the arbiter's log: no event to wait on
            assert condition() and launcher.poll() is None, output.read_text()[-3000:] + arbiter_log()[-2000:]

        wait_for(lambda: 'live_view stopped' in output.read_text())
        stopped = [line for line in output.read_text().splitlines() if 'live_view stopped' in line]
        assert len(stopped) == 1 and f'ws://127.0.0.1:{taken_port}' in stopped[0], stopped
        done = episodes_done()
        wait_for(lambda: episodes_done() > done)            # the graph went on without its live view
        os.killpg(launcher.pid, signal.SIGINT)
        assert launcher.wait(timeout=TIMEOUT_S) == 130, output.read_text()[-3000:]
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()

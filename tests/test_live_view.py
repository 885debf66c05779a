"""The live view (``ros2 run coto_bag live_view``): a running sim's topics reach a plain WebSocket client that speaks
the Foxglove protocol (subprotocol foxglove.sdk.v1), as Foxglove does: advertised with their ROS type and full
ros2msg schema, subscribed, received as CDR that decodes to the sim's messages; the server listens on loopback."""
from __future__ import annotations

import asyncio
import json
import os
import re
import struct
import time

import pytest

pytest.importorskip('rclpy')
websockets = pytest.importorskip('websockets')
pytest.importorskip('foxglove')

from rclpy.serialization import deserialize_message  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from graph_harness import NodeProcess, node_environment  # noqa: E402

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

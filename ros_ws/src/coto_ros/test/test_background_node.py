"""BackgroundNode: a node in its own context, spun in a thread, closed without touching anyone else's context."""

import threading

import pytest

rclpy = pytest.importorskip('rclpy')
from std_msgs.msg import String  # noqa: E402

from coto_ros.background_node import BackgroundNode  # noqa: E402

pytestmark = pytest.mark.graph


@pytest.mark.parametrize('executor', ['single', 'multi', 'events'])
def test_a_message_published_in_one_background_node_arrives_in_another(executor):
    talker = BackgroundNode('bg_talker', '/bg_test', executor=executor)
    listener = BackgroundNode('bg_listener', '/bg_test', executor=executor)
    arrived = threading.Event()
    try:
        listener.node.create_subscription(String, 'chatter', lambda message: arrived.set(), 10)
        publisher = talker.node.create_publisher(String, 'chatter', 10)
        # Until discovery has matched them (no event to wait on), then one message.
        for _ in range(300):
            if publisher.get_subscription_count() > 0:
                break
            arrived.wait(0.05)
        publisher.publish(String(data='hello'))
        assert arrived.wait(10.0), 'the listener never heard the talker'
    finally:
        talker.close()
        listener.close()
    assert not talker.context.ok() and not listener.context.ok()


def test_close_is_idempotent_and_leaves_the_default_context_alone():
    rclpy.init()
    try:
        probe = BackgroundNode('bg_probe')
        probe.close()
        probe.close()
        assert rclpy.ok(), 'closing a background node shut down the default context'
    finally:
        rclpy.try_shutdown()


def test_spin_false_leaves_the_spinning_to_the_caller():
    probe = BackgroundNode('bg_manual', spin=False)
    try:
        fired = []
        probe.node.create_timer(0.01, lambda: fired.append(1))
        for _ in range(100):
            if fired:
                break
            probe.executor.spin_once(timeout_sec=0.05)
        assert fired, 'the timer never fired when the caller spun'
    finally:
        probe.close()


def test_an_unknown_executor_kind_is_refused_by_name():
    with pytest.raises(ValueError, match="executor must be 'single', 'multi' or 'events', not 'threads'"):
        BackgroundNode('bg_bad', executor='threads')

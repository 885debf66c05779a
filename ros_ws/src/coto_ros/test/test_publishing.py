"""coto_ros.publishing.reaches_anyone: a volatile topic only while someone subscribes, a latched one always."""
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from coto_ros.publishing import reaches_anyone  # noqa: E402

pytestmark = pytest.mark.graph


def wait_until(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_a_volatile_topic_reaches_someone_only_while_subscribed_and_a_latched_one_always():
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('publishing_test', context=context)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        volatile_pub = node.create_publisher(String, 'publishing_test/volatile', 10)
        latched_pub = node.create_publisher(String, 'publishing_test/latched', latched)
        assert not reaches_anyone(volatile_pub)
        assert reaches_anyone(latched_pub)

        subscription = node.create_subscription(String, 'publishing_test/volatile', lambda _: None, 10)
        assert wait_until(lambda: reaches_anyone(volatile_pub), timeout=10.0), 'the subscriber was never matched'
        node.destroy_subscription(subscription)
        assert wait_until(lambda: not reaches_anyone(volatile_pub), timeout=10.0), 'the subscriber never left'
        assert reaches_anyone(latched_pub)
    finally:
        rclpy.shutdown(context=context)

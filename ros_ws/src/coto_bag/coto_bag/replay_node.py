"""``ros2 run coto_bag replay LOG``: republishes a log with its original timing, as ``ros2 bag play`` does.

    ros2 run coto_bag replay logs/run1.mcap --rate 2 --include-regex '/g1/.*' --wait-for-subscribers

Each topic is published with its recorded type and a QoS adapted to the recorded offers (the recorded
publishers' reliability and durability when they all agreed), as raw CDR bytes: nothing is decoded. The
replay ends after the last message (or loops with ``--loop`` until Ctrl-C), waits for reliable subscribers to
acknowledge, prints the count per topic and, as its last line, one JSON object.
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Dict, List, Optional

import rclpy
from rclpy.duration import Duration
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.utilities import remove_ros_args

from coto_ros.node_main import run_node

from coto_bag.playback import PlaybackPlan, ReplaySummary, add_replay_arguments, config_from_arguments
from coto_bag.rclpy_conversions import import_message_type, qos_profile_from_record


class _Stopped(Exception):
    """Ctrl-C or SIGTERM during the replay."""


class ReplayNode(Node):
    """Owns one publisher per replayed topic and publishes the plan's messages on time."""

    def __init__(self, plan: PlaybackPlan, node_name: str = 'replay', **kwargs):
        super().__init__(node_name, **kwargs)
        self.plan = plan
        self.publishers_by_topic: Dict[str, Publisher] = {}
        for topic in list(plan.topics.values()):
            try:
                message_type = import_message_type(topic.type_name)
            except (ImportError, ValueError) as error:
                plan.drop_topic(topic.name, f'type {topic.type_name} is not available here ({error})')
                continue
            self.publishers_by_topic[topic.name] = self.create_publisher(
                message_type, topic.name, qos_profile_from_record(topic.qos))
        for topic, reason in sorted(plan.skipped.items()):
            self.get_logger().warning(f'not replaying {topic}: {reason}')


class ReplayRunner:
    """Drives the node: optional wait for subscribers, timed publishing, acknowledgement wait."""

    def __init__(self, node: ReplayNode, executor: Executor, stop_requested: threading.Event):
        self.node = node
        self.executor = executor
        self.stop_requested = stop_requested

    def _spin_until(self, deadline: float) -> None:
        """Serve the node until ``deadline`` (monotonic); never oversleeps by more than the middleware wait."""
        while True:
            if self.stop_requested.is_set() or not rclpy.ok():
                raise _Stopped()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                self.executor.spin_once(timeout_sec=min(remaining, 0.05))
            except (KeyboardInterrupt, ExternalShutdownException):
                raise _Stopped() from None

    def wait_for_subscribers(self, timeout_s: float) -> List[str]:
        """Wait until every publisher has a matched subscription; returns the topics still without one.

        Matched as this side sees it: a subscription created before its node had discovered the replay may not
        have matched the replay's writer yet on its side, and then misses best-effort messages sent meanwhile
        (reliable ones are repaired). A subscriber that must get everything subscribes once it sees the
        replay's publishers (tests/test_bag_recorder.py does).
        """
        deadline = time.monotonic() + timeout_s
        while True:
            missing = sorted(t for t, pub in self.node.publishers_by_topic.items() if pub.get_subscription_count() == 0)
            if not missing or time.monotonic() >= deadline:
                return missing
            self._spin_until(min(deadline, time.monotonic() + 0.02))

    def play(self) -> ReplaySummary:
        config = self.node.plan.config
        published = {topic: 0 for topic in self.node.publishers_by_topic}
        without_subscribers: List[str] = []
        started = time.monotonic()
        passes, max_lateness, subscriber_wait = 0, 0.0, 0.0
        try:
            if config.wait_for_subscribers and published:
                without_subscribers = self.wait_for_subscribers(config.wait_timeout)
                if without_subscribers:
                    self.node.get_logger().warning(
                        f'no subscriber after {config.wait_timeout:.1f} s on {without_subscribers}; '
                        'playing anyway')
            subscriber_wait = time.monotonic() - started
            started = time.monotonic()
            while True:
                passes += 1
                pass_start = time.monotonic()
                published_this_pass = 0
                for scheduled in self.node.plan.schedule():
                    publisher = self.node.publishers_by_topic.get(scheduled.message.channel.topic)
                    if publisher is None:
                        continue
                    self._spin_until(pass_start + scheduled.due_s)
                    max_lateness = max(max_lateness, time.monotonic() - (pass_start + scheduled.due_s))
                    publisher.publish(scheduled.message.data)
                    published[scheduled.message.channel.topic] += 1
                    published_this_pass += 1
                if not config.loop or published_this_pass == 0:
                    break
        except _Stopped:
            print('replay: interrupted, stopping early', file=sys.stderr)
        # Reliable subscribers may not have every sample yet: leaving now would drop the tail of the log.
        ack_deadline = Duration(seconds=config.ack_timeout)
        for topic, publisher in self.node.publishers_by_topic.items():
            if self.stop_requested.is_set() or not rclpy.ok():
                break
            if not publisher.wait_for_all_acked(ack_deadline):
                self.node.get_logger().warning(f'{topic}: not all subscribers acknowledged within '
                                               f'{config.ack_timeout:.1f} s')
        return ReplaySummary(published=published, passes=passes, duration_s=time.monotonic() - started,
                             max_lateness_s=max_lateness, topics_without_subscribers=without_subscribers,
                             subscriber_wait_s=subscriber_wait)


def replay(node: ReplayNode, executor: Executor, stop_requested: threading.Event) -> int:
    """Play the log, then print the count per topic and, as the last line, the summary as one JSON object."""
    try:
        summary = ReplayRunner(node, executor, stop_requested).play()
    except (KeyboardInterrupt, ExternalShutdownException):
        print('replay: interrupted before it could publish', file=sys.stderr)
        return 130
    for line in summary.lines():
        print(line)
    print(json.dumps(summary.as_dict(), sort_keys=True), flush=True)
    return 0


def main(args: Optional[List[str]] = None) -> int:
    argv = sys.argv if args is None else args
    parser = argparse.ArgumentParser(prog='replay', description=__doc__.split('\n\n')[0])
    add_replay_arguments(parser)
    options = parser.parse_args(remove_ros_args(argv)[1:])
    try:
        config = config_from_arguments(options)
        plan = PlaybackPlan(config)
    except (ValueError, FileNotFoundError) as error:
        print(f'replay: {error}', file=sys.stderr)
        return 2
    # Ctrl-C and SIGTERM set a flag checked between publications: the replay stops at the next message and
    # still prints what it published.
    return run_node('replay', lambda: ReplayNode(plan), args=argv, stop_on_signal_flag=True, run=replay)


if __name__ == '__main__':
    sys.exit(main())

"""``ros2 run coto_bag recorder``: records every topic of the graph to MCAP, as rosbag2 would.

    ros2 run coto_bag recorder --ros-args -p output:=logs/run1.mcap -p exclude_regex:='/rosout'

The graph is polled every ``topic_polling_interval``; a topic is subscribed as soon as it has a publisher
(whose QoS decides the subscription's: reliable/transient-local only if every publisher offers it, like
rosbag2). Subscriptions are raw: the CDR bytes are written as received, never decoded. Receive time is the
middleware's reception timestamp (the node's clock with ``use_sim_time``), publish time the source timestamp.

Ctrl-C (SIGINT) and SIGTERM both end the recording cleanly: messages already delivered are taken, the file
gets its summary and index, and the message counts per topic are logged (and written to ``counts_file`` if set). After a SIGKILL the file is
readable up to its last complete chunk, which is at most ``flush_interval`` old. A parameter the recorder does
not have (``-p output_dir:=...``) is refused, as by every node, before any file is opened.
"""
from __future__ import annotations

import sys
import threading
import time
from typing import Dict, Iterable, List, Optional, Set

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.subscription import Subscription

from coto_interfaces.srv import RecordingReady
from coto_ros.node_main import refuse_unknown_parameters, run_node, spin_until
from coto_ros.parameters import declare_config

from coto_bag.rclpy_conversions import (common_type_hash, import_message_type, published_topics,
                                        qos_offers, qos_profile_from_record)
from coto_bag.recording import RecorderConfig, RecordingSession

class RecorderNode(Node):
    """Discovers topics, subscribes raw, hands bytes to a :class:`RecordingSession`."""

    def __init__(self, node_name: str = 'recorder', **kwargs):
        super().__init__(node_name, **kwargs)
        self.config = self._declare_config()
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._recorded_topics: Dict[str, Subscription] = {}
        self._unrecordable: Set[str] = set()
        self._warned_multiple_types: Set[str] = set()
        self.session = RecordingSession(self.config, warn=self.get_logger().warning)
        try:
            self.get_logger().info(f'recording to {self.session.mcap_path}')
            # Polling and flushing run on the steady clock: with use_sim_time a paused or slowed /clock must
            # neither stop discovery nor stretch what a crash can lose.
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            self._discovery_timer = self.create_timer(self.config.topic_polling_interval, self.discover_topics,
                                                      clock=steady)
            self._flush_timer = (self.create_timer(self.config.flush_interval, self.session.flush, clock=steady)
                                 if self.config.flush_interval > 0 else None)
            self.discover_topics()
            # The start handshake of a lock-step graph: an arbiter asks before its first reset (its recorder_node
            # parameter), so nothing its group publishes can go by unrecorded.
            self._ready_service = self.create_service(RecordingReady, '~/ready', self._on_ready)
        except BaseException:
            self.session.close()   # never leave a file without its summary behind
            raise

    def _declare_config(self) -> RecorderConfig:
        config = declare_config(self, RecorderConfig)   # raises ValueError on a bad value, with what was wrong
        # rclpy silently ignores overrides of undeclared parameters: a misspelt `-p output_dir:=...` would
        # record to the default place. Refused as run_node refuses them, but here, before the file is opened.
        refuse_unknown_parameters(self)
        return config

    def discover_topics(self) -> None:
        """Subscribe to every selected topic that has appeared on the graph (with at least one publisher)."""
        # With use_sim_time, receive times come from /clock, but the recorder does not wait for it: a lock-step
        # sim's clock starts at 0 (its reset), which is a time, not "no clock yet"; waiting for a nonzero clock
        # lost the start of every lock-step log. A message before the first /clock is logged at time 0.
        for name, types, publishers in published_topics(
                self, lambda name: name not in self._recorded_topics and self.records(name)):
            if len(types) > 1 and name not in self._warned_multiple_types:
                self._warned_multiple_types.add(name)
                self.get_logger().warning(f'topic {name} is published with several types {types}; '
                                          f'recording {types[0]}')
            try:
                self._subscribe(name, types[0], publishers)
            except Exception as error:  # noqa: BLE001 - one odd topic must not stop the recording of the rest
                self._unrecordable.add(name)
                self.get_logger().error(f'not recording {name} [{types[0]}]: {error!r}')

    def records(self, topic: str) -> bool:
        """Does the recorder record ``topic`` (its include/exclude rules select it, and it is not a topic it
        could not subscribe to)?"""
        return topic not in self._unrecordable and self.session.select(topic)

    def pending_topics(self, topics: Iterable[str]) -> tuple[List[str], List[str]]:
        """Of ``topics``: those the recorder would miss a message of now (it records them but has no subscription
        yet, or one not yet matched with every publisher the graph shows, or sees no publisher at all yet), and
        those its include/exclude rules leave out. Both sorted."""
        pending, excluded = set(), set()
        for name in topics:
            if not self.records(name):
                excluded.add(name)
                continue
            publishers = len(self.get_publishers_info_by_topic(name))
            subscription = self._recorded_topics.get(name)
            if not publishers or subscription is None or subscription.get_publisher_count() < publishers:
                pending.add(name)
        return sorted(pending), sorted(excluded)

    def _on_ready(self, request: RecordingReady.Request, response: RecordingReady.Response
                  ) -> RecordingReady.Response:
        """``~/ready``: are the asked topics recorded from now on (see ``RecordingReady.srv``)?"""
        self.discover_topics()
        response.pending, response.excluded = self.pending_topics(request.topics)
        response.ready = not response.pending
        shown = ', '.join(response.pending[:8]) + (' ...' if len(response.pending) > 8 else '')
        response.message = (f'recording {len(request.topics) - len(response.excluded)} of the '
                            f'{len(request.topics)} topics asked' if response.ready else f'not yet: {shown}')
        return response

    def _subscribe(self, name: str, type_name: str, publishers) -> None:
        try:
            message_type = import_message_type(type_name)
        except (ImportError, ValueError) as error:
            self._unrecordable.add(name)
            self.get_logger().warning(f'not recording {name}: type {type_name} is not available here ({error})')
            return
        request = self.session.add_topic(name, type_name, qos_offers(publishers),
                                         common_type_hash(info.topic_type_hash for info in publishers))
        events = SubscriptionEventCallbacks(
            message_lost=lambda info, topic=name: self._on_messages_lost(topic, info))

        def on_message(data: bytes, info: dict, topic: str = name) -> None:
            self._on_message(topic, data, info)

        self._recorded_topics[name] = self.create_subscription(
            message_type, name, on_message, qos_profile_from_record(request), raw=True, event_callbacks=events)
        self.get_logger().info(f'subscribed to {name} [{type_name}] ({request.reliability}, '
                               f'{request.durability})')

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        if self._use_sim_time:
            receive_ns = self.get_clock().now().nanoseconds
        else:
            receive_ns = info.get('received_timestamp') or time.time_ns()
        publish_ns = info.get('source_timestamp') or receive_ns
        self.session.record(topic, data, receive_ns, publish_ns)

    def drain(self, executor: Executor, quiet_s: float = 0.1, limit_s: float = 2.0) -> int:
        """Before finalising: stop discovering, then take the messages already delivered to our subscriptions
        until none arrived for ``quiet_s`` (at most ``limit_s``). Returns how many were taken."""
        for timer in (self._discovery_timer, self._flush_timer):
            if timer is not None:
                timer.cancel()
        taken_before = total = sum(self.session.message_counts.values())
        deadline = time.monotonic() + limit_s
        quiet_since = time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - quiet_since < quiet_s:
            executor.spin_once(timeout_sec=quiet_s / 4)
            now_total = sum(self.session.message_counts.values())
            if now_total != total:
                total, quiet_since = now_total, time.monotonic()
        return total - taken_before

    def finalise(self) -> None:
        """Close the file (its summary and index) and log the message counts: through the logger while the
        context is up, else on stderr (the logger could no longer reach /rosout)."""
        summary = self.session.close()
        if rclpy.ok():
            self.get_logger().info(summary.log_line())
        else:
            print(f'[INFO] [{self.get_name()}]: {summary.log_line()}', file=sys.stderr, flush=True)

    def _on_messages_lost(self, topic: str, info: QoSMessageLostInfo) -> None:
        self.session.note_lost(topic, info.total_count_change)
        self.get_logger().warning(f'{info.total_count_change} messages lost on {topic} before reaching the '
                                  f'recorder ({info.total_count} in total)')


def record(node: RecorderNode, executor: Executor, stop_requested: threading.Event) -> int:
    """Record until Ctrl-C or SIGTERM, then take the messages already delivered (the context still up)."""
    spin_until(executor, stop_requested.is_set)
    if rclpy.ok():
        node.drain(executor)
    return 0


def main(args: Optional[List[str]] = None) -> int:
    # Signals only set a flag, checked between two spin_once calls: one never interrupts a write, and the
    # context stays up to drain. After an error the file is still finalised (on_stop), with one line and exit 1.
    return run_node('recorder', RecorderNode, args=args, stop_on_signal_flag=True, run=record,
                    on_stop=lambda node, executor: node.finalise(), error_exit_code=1)


if __name__ == '__main__':
    sys.exit(main())

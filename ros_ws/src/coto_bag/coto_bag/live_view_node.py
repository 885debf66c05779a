"""The ``live_view`` node: the running graph's topics, live, in Foxglove (the Foxglove WebSocket protocol,
served by ``foxglove-sdk``).

    ros2 run coto_bag live_view                     # then in Foxglove: Open connection -> ws://127.0.0.1:8765
    ros2 run coto_bag live_view --ros-args -p port:=8766 -p include_regex:='/g0/.*'

Like the recorder it discovers topics as they appear (every ``topic_polling_interval_s``, on the steady clock)
and subscribes raw, with QoS adapted to what the publishers offer; each topic becomes a Foxglove channel with
message encoding ``cdr`` and the type's full ``ros2msg`` definition as its schema (the text the recorder writes
into MCAP files), so Foxglove decodes every message as it would decode the log. Messages are passed on as the
middleware delivered them (no deserialisation); a channel is only sent to clients that subscribed to it.

Binds 127.0.0.1 by default: other machines cannot connect unless ``host`` is set to an address they can reach,
which is the user's decision (the project never talks off the machine by default).
"""
from __future__ import annotations

import dataclasses
import re
import sys
from dataclasses import dataclass
import time
from typing import Any, Dict, Optional, Set

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from coto_config.options import check_options, option
from coto_ros.node_main import run_node
from coto_ros.parameters import declare_config

from coto_bag.message_definitions import MessageDefinitionSource
from coto_bag.rclpy_conversions import import_message_type, published_topics, qos_offers, qos_profile_from_record
from coto_bag.recording import adapt_request_to_offers

@dataclass(frozen=True)
class LiveViewConfig:
    """The live view's parameters, all read at start-up (read-only). The port, the polling interval and the
    depth are checked by the node, with messages that say what to do."""

    host: str = option('127.0.0.1', 'address the WebSocket server binds to (127.0.0.1: this machine only)')
    port: int = option(8765, 'TCP port of the WebSocket server (0: any free port, logged at start)')
    include_regex: str = option('.*', 'serve the topics whose full name matches this regular expression')
    exclude_regex: str = option('^/rosout$|^/parameter_events$', 'and not this one (empty: exclude nothing)')
    topic_polling_interval_s: float = option(1.0, 'how often to look for new topics [s]', unit='s')
    qos_depth: int = option(10, 'depth of each subscription queue')

    def __post_init__(self) -> None:
        check_options(self)


class LiveViewNode(Node):
    """Serves every selected topic of the graph as a Foxglove channel (see the module docstring)."""

    def __init__(self, node_name: str = 'live_view', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        values = dataclasses.asdict(declare_config(self, LiveViewConfig))
        try:
            self._include = re.compile(values['include_regex'])
            self._exclude = re.compile(values['exclude_regex']) if values['exclude_regex'] else None
        except re.error as error:
            raise ValueError(f'include_regex/exclude_regex: not a valid regular expression: {error}') from None
        if not 0 <= int(values['port']) <= 65535:
            raise ValueError(f"port must be in [0, 65535], got {values['port']}")
        if not float(values['topic_polling_interval_s']) > 0:
            raise ValueError(f"topic_polling_interval_s must be > 0 s, got {values['topic_polling_interval_s']}")
        self._depth = int(values['qos_depth'])
        if self._depth < 1:
            raise ValueError(f'qos_depth must be >= 1, got {self._depth}')
        import foxglove
        self._foxglove = foxglove
        self._definitions = MessageDefinitionSource(warn=self.get_logger().warning)
        self._served_channels: Dict[str, Any] = {}
        self._served_subscriptions: Dict[str, Any] = {}
        self._skipped: Set[str] = set()
        self.messages_forwarded = 0
        try:
            self.server = foxglove.start_server(name='coto', host=str(values['host']), port=int(values['port']))
        except RuntimeError as error:     # foxglove's FoxgloveError, e.g. "Failed to bind port: Address in use"
            raise ValueError(f"cannot serve ws://{values['host']}:{values['port']} ({error}); is another live "
                             'view or Foxglove server running? Choose another port: -p port:=N (0: any free '
                             'port)') from None
        self.port = int(self.server.port)
        self.get_logger().info(f"Foxglove WebSocket server on ws://{values['host']}:{self.port} "
                               '(Foxglove: Open connection -> Foxglove WebSocket)')
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(float(values['topic_polling_interval_s']), self.discover_topics, clock=steady)
        self.discover_topics()

    def selected(self, topic: str) -> bool:
        return bool(self._include.search(topic)) and not (self._exclude and self._exclude.search(topic))

    def discover_topics(self) -> None:
        for name, types, publishers in published_topics(self, lambda name: name not in self._served_channels
                                                        and name not in self._skipped and self.selected(name)):
            type_name = types[0]
            definition = self._definitions.get(type_name)
            try:
                message_type = import_message_type(type_name)
            except (ImportError, ValueError) as error:
                definition = None
                self.get_logger().warning(f'not serving {name}: type {type_name} is not available here ({error})')
            if definition is None or definition.encoding != 'ros2msg':
                self._skipped.add(name)
                continue
            channel = self._foxglove.Channel(name, message_encoding='cdr', schema=self._foxglove.Schema(
                name=type_name, encoding='ros2msg', data=definition.text.encode('utf-8')))
            qos = qos_profile_from_record(adapt_request_to_offers(qos_offers(publishers), self._depth))

            def forward(data: bytes, channel: Any = channel) -> None:
                channel.log(data, log_time=time.time_ns())
                self.messages_forwarded += 1
            self._served_channels[name] = channel
            self._served_subscriptions[name] = self.create_subscription(message_type, name, forward, qos, raw=True)
            self.get_logger().info(f'serving {name} [{type_name}]')

    def destroy_node(self) -> None:
        try:
            self.server.stop()
        finally:
            super().destroy_node()


def main(args: Optional[list[str]] = None) -> int:
    return run_node('live_view', LiveViewNode, args=args)


if __name__ == '__main__':
    sys.exit(main())

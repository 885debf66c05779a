"""The replay's logic without ROS: configuration, which topics to replay with which QoS, and when each message
is due. :mod:`coto_bag.replay_node` publishes the scheduled bytes.

Timing follows ``ros2 bag play``: message k is due ``(log_time_k - bag_start - start_offset) / rate`` seconds
after playback starts, where ``bag_start`` is the log's first receive time over all topics (so a filtered replay
keeps the original gaps). Messages before ``bag_start + start_offset`` are skipped.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Dict, Iterator, List, Optional, Sequence

from coto_config.options import add_arguments, option

from coto_bag.qos_profiles import QosProfileRecord, adapt_offer_to_recorded_offers
from coto_bag.recording import TopicSelector
from coto_bag.rosbag2_mcap import RecordedChannel, RecordedMessage, Rosbag2McapReader


@dataclass(frozen=True)
class ReplayConfig:
    """Replay settings (the command-line options of ``coto_bag replay``, the same names)."""

    bag: str                          # .mcap file or rosbag2 bag directory (the command's argument)
    rate: float = option(1.0, 'playback speed factor (2 = twice as fast)')
    include_regex: str = option('.*', 'replay only topics whose full name matches')
    exclude_regex: str = option('', 'never replay topics whose full name matches')
    include_hidden_topics: bool = option(False, "also replay hidden ('_') topics")
    loop: bool = option(False, 'start over at the end until interrupted')
    start_offset: float = option(0.0, "skip this much of the log's beginning", unit='s')
    wait_for_subscribers: bool = option(False, 'before playing, wait until every replayed topic has at least one '
                                               'subscriber')
    wait_timeout: float = option(10.0, 'longest wait for subscribers (then play anyway, with a warning)', unit='s')
    qos_depth: int = option(100, 'keep-last depth of the publishers')
    ack_timeout: float = option(5.0, 'at the end, wait this long for reliable subscribers to acknowledge',
                                unit='s')

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ValueError(f'rate must be > 0, got {self.rate}')
        if self.start_offset < 0:
            raise ValueError(f'start_offset must be >= 0 s, got {self.start_offset}')
        if self.wait_timeout < 0 or self.ack_timeout < 0:
            raise ValueError('wait_timeout and ack_timeout must be >= 0 s')
        if self.qos_depth < 1:
            raise ValueError(f'qos_depth must be >= 1, got {self.qos_depth}')
        TopicSelector(self.include_regex, self.exclude_regex)  # validates the expressions


#: ReplayConfig field -> (flags, metavar) of ``coto_bag replay``; help and type come from the fields.
_REPLAY_FLAGS = {
    'rate': (('-r', '--rate'), None),
    'include_regex': (('--include-regex', '--topics-regex'), None),
    'exclude_regex': ('--exclude-regex', None),
    'include_hidden_topics': ('--include-hidden-topics', None),
    'loop': (('-l', '--loop'), None),
    'start_offset': ('--start-offset', None),
    'wait_for_subscribers': ('--wait-for-subscribers', None),
    'wait_timeout': ('--wait-timeout', None),
    'qos_depth': ('--qos-depth', None),
    'ack_timeout': ('--ack-timeout', None),
}


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', help='log to replay: an .mcap file or a rosbag2 bag directory')
    add_arguments(parser, ReplayConfig, _REPLAY_FLAGS, defaults=True)


def config_from_arguments(args: argparse.Namespace) -> ReplayConfig:
    return ReplayConfig(bag=args.bag, **{name: getattr(args, name) for name in _REPLAY_FLAGS})


@dataclass(frozen=True)
class ReplayTopic:
    channel: RecordedChannel
    qos: QosProfileRecord

    @property
    def name(self) -> str:
        return self.channel.topic

    @property
    def type_name(self) -> str:
        return self.channel.schema_name


@dataclass(frozen=True)
class ScheduledMessage:
    due_s: float                 # seconds after the start of this pass
    message: RecordedMessage


class PlaybackPlan:
    """What to replay from a log, with which QoS, and when."""

    def __init__(self, config: ReplayConfig, reader: Optional[Rosbag2McapReader] = None):
        self.config = config
        self.reader = reader or Rosbag2McapReader(config.bag)
        select = TopicSelector(config.include_regex, config.exclude_regex, config.include_hidden_topics)
        self.topics: Dict[str, ReplayTopic] = {}
        self.skipped: Dict[str, str] = {}   # topic -> why it is not replayed
        for channel in sorted(self.reader.channels().values(), key=lambda ch: ch.topic):
            if not select(channel.topic):
                continue
            if channel.message_encoding != 'cdr' or not channel.schema_name:
                self.skipped[channel.topic] = (f'not a ROS 2 CDR channel (encoding {channel.message_encoding!r}, '
                                               f'schema {channel.schema_name!r})')
                continue
            self.topics[channel.topic] = ReplayTopic(
                channel, adapt_offer_to_recorded_offers(channel.offered_qos_profiles, config.qos_depth))
        self.bag_start_ns = self.reader.start_time_ns()

    def drop_topic(self, topic: str, reason: str) -> None:
        """Leave a topic out (e.g. its type cannot be imported here)."""
        if self.topics.pop(topic, None) is not None:
            self.skipped[topic] = reason

    def schedule(self) -> Iterator[ScheduledMessage]:
        """One pass over the selected messages, in log-time order, each with its due time."""
        if self.bag_start_ns is None or not self.topics:
            return
        origin_ns = self.bag_start_ns + round(self.config.start_offset * 1e9)
        for message in self.reader.messages(topic_filter=lambda topic: topic in self.topics,
                                            start_time_ns=origin_ns):
            yield ScheduledMessage((message.log_time_ns - origin_ns) * 1e-9 / self.config.rate, message)


@dataclass
class ReplaySummary:
    published: Dict[str, int]
    passes: int
    duration_s: float
    max_lateness_s: float
    topics_without_subscribers: List[str]
    subscriber_wait_s: float = 0.0

    @property
    def total(self) -> int:
        return sum(self.published.values())

    def as_dict(self) -> dict:
        return {'published': dict(sorted(self.published.items())), 'total': self.total, 'passes': self.passes,
                'duration_s': round(self.duration_s, 6), 'max_lateness_s': round(self.max_lateness_s, 6),
                'topics_without_subscribers': self.topics_without_subscribers,
                'subscriber_wait_s': round(self.subscriber_wait_s, 6)}

    def lines(self) -> Sequence[str]:
        out = [f'replayed {self.total} messages on {len(self.published)} topics in {self.duration_s:.2f} s '
               f'({self.passes} pass{"es" if self.passes != 1 else ""}, max lateness '
               f'{self.max_lateness_s * 1e3:.1f} ms)']
        out += [f'  {topic}: {count}' for topic, count in sorted(self.published.items())]
        return out


__all__ = ['PlaybackPlan', 'ReplayConfig', 'ReplaySummary', 'ReplayTopic', 'ScheduledMessage',
           'add_replay_arguments', 'config_from_arguments']

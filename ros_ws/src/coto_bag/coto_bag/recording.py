"""The recorder's logic without ROS: configuration, topic selection, and a recording session that turns
discovered topics and received CDR bytes into a rosbag2-format MCAP file, counting what it wrote.

:mod:`coto_bag.recorder_node` maps graph discovery, subscriptions and parameters onto this.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Dict, Optional, Sequence

from coto_config.options import option

from coto_bag.message_definitions import MessageDefinitionSource
from coto_bag.qos_profiles import QosProfileRecord, adapt_request_to_offers
from coto_bag.rosbag2_mcap import (DEFAULT_CHUNK_SIZE, McapStorageOptions, Rosbag2McapWriter, TopicMetadata,
                                   resolve_output)

# Topics that are infrastructure of rosbag2 itself and never recorded by default (as in rosbag2).
_ALWAYS_EXCLUDED = ('/events/write_split',)


@dataclass(frozen=True)
class RecorderConfig:
    """Recorder settings (the ROS parameters of ``coto_bag recorder``, same names; all read-only: a recording
    keeps its settings from start to end)."""

    output: str = option(
        '', "Where to write: a path ending in .mcap is that one file; any other path is a rosbag2 bag directory "
            "(<dir>/<dir>_0.mcap + metadata.yaml), which must not exist yet; '' creates rosbag2_<date>-<time>/ in "
            "the working directory.")
    include_regex: str = option(
        '.*', 'Record topics whose full name matches this regular expression (Python re, full match).')
    exclude_regex: str = option(
        '', "Never record topics whose full name matches this regular expression ('' = none).")
    include_hidden_topics: bool = option(
        False, "Also record hidden topics (a name component starting with '_').")   # service events, ...
    topic_polling_interval: float = option(
        0.1, 'Period of graph polling [s]: new topics are subscribed within this time.', unit='s', low=0.01,
        high=60.0)
    qos_depth: int = option(
        100, 'Queue depth (keep-last) of each subscription; QoS reliability and durability follow the '
             'publishers (reliable / transient_local only if every publisher offers it).', low=1, high=100000)
    chunk_size: int = option(
        DEFAULT_CHUNK_SIZE, 'MCAP chunk size [bytes]: a chunk is written out when it grows past this.',
        unit='bytes', low=1024, high=1 << 30)
    compression: str = option('none', 'Chunk compression: none (rosbag2 default), lz4 or zstd.',
                              choices=('none', 'lz4', 'zstd'))
    flush_interval: float = option(
        1.0, 'The open chunk is written out at least this often [s] (0 = only when full); bounds what a '
             'SIGKILL can lose.', unit='s', low=0.0, high=3600.0)
    fsync: bool = option(False, 'fsync the file on each periodic flush (also survives power loss; costs a disk '
                                'sync).')
    counts_file: str = option('', "Write a JSON summary (messages per topic, path, duration) here at the end "
                                  "('' = none).")

    def __post_init__(self) -> None:
        for name in ('include_regex', 'exclude_regex'):
            try:
                re.compile(getattr(self, name))
            except re.error as error:
                raise ValueError(f'{name} {getattr(self, name)!r} is not a valid regular expression: {error}') from None
        if not self.topic_polling_interval > 0:
            raise ValueError(f'topic_polling_interval must be > 0 s, got {self.topic_polling_interval}')
        if self.qos_depth < 1:
            raise ValueError(f'qos_depth must be >= 1, got {self.qos_depth}')
        if self.flush_interval < 0:
            raise ValueError(f'flush_interval must be >= 0 s, got {self.flush_interval}')
        McapStorageOptions(chunk_size=self.chunk_size, compression=self.compression)  # validates both


def hidden_topic(topic_name: str) -> bool:
    """A name component starts with '_' (ROS hides these: service event topics, action internals)."""
    return any(part.startswith('_') for part in topic_name.split('/') if part)


class TopicSelector:
    """Which topics to record: include regex, then exclude regex, hidden topics only on request."""

    def __init__(self, include_regex: str = '.*', exclude_regex: str = '', include_hidden_topics: bool = False):
        self._include = re.compile(include_regex)
        self._exclude = re.compile(exclude_regex) if exclude_regex else None
        self._include_hidden = include_hidden_topics

    def __call__(self, topic_name: str) -> bool:
        if topic_name in _ALWAYS_EXCLUDED:
            return False
        if not self._include_hidden and hidden_topic(topic_name):
            return False
        if self._exclude is not None and self._exclude.fullmatch(topic_name):
            return False
        return self._include.fullmatch(topic_name) is not None


@dataclass
class RecordingSummary:
    """What a recording wrote; ``as_dict`` is the counts JSON sidecar."""

    path: str
    bag_dir: Optional[str]
    finalized: bool
    message_counts: Dict[str, int]
    messages_lost: Dict[str, int] = field(default_factory=dict)
    topic_types: Dict[str, str] = field(default_factory=dict)
    duration_s: float = 0.0

    @property
    def total_messages(self) -> int:
        return sum(self.message_counts.values())

    def as_dict(self) -> dict:
        data = asdict(self)
        data['total_messages'] = self.total_messages
        return data

    def log_line(self) -> str:
        topics = ', '.join(f'{name}: {count}' for name, count in sorted(self.message_counts.items()))
        lost = sum(self.messages_lost.values())
        lost_text = f'; {lost} reported lost by the middleware' if lost else ''
        return (f'recorded {self.total_messages} messages on {len(self.message_counts)} topics to {self.path}'
                f'{lost_text} ({topics or "no topics"})')


class RecordingSession:
    """One recording: topics are added as they are discovered, messages appended as received."""

    def __init__(self, config: RecorderConfig, definitions: Optional[MessageDefinitionSource] = None,
                 warn: Callable[[str], None] = lambda message: None):
        self.config = config
        self.select = TopicSelector(config.include_regex, config.exclude_regex, config.include_hidden_topics)
        self._definitions = definitions or MessageDefinitionSource(warn=warn)
        paths = resolve_output(config.output)
        if paths.bag_dir is None and paths.mcap_path.exists():
            warn(f'overwriting the existing log {paths.mcap_path}')
        self._writer = Rosbag2McapWriter(
            paths,
            McapStorageOptions(chunk_size=config.chunk_size, compression=config.compression))
        self._lost: Dict[str, int] = {}
        self._summary: Optional[RecordingSummary] = None

    @property
    def mcap_path(self) -> Path:
        return self._writer.paths.mcap_path

    @property
    def bag_dir(self) -> Optional[Path]:
        return self._writer.paths.bag_dir

    def add_topic(self, name: str, type_name: str, offers: Sequence[QosProfileRecord],
                  type_description_hash: str = '') -> QosProfileRecord:
        """Create the topic's schema and channel; returns the QoS to subscribe with (adapted to the offers)."""
        definition = self._definitions.get(type_name)
        self._writer.create_topic(
            TopicMetadata(name=name, type=type_name, offered_qos_profiles=tuple(offers),
                          type_description_hash=type_description_hash),
            definition)
        return adapt_request_to_offers(offers, self.config.qos_depth)

    def record(self, topic_name: str, data: bytes, receive_time_ns: int, publish_time_ns: int) -> int:
        return self._writer.write(topic_name, data, receive_time_ns, publish_time_ns)

    def note_lost(self, topic_name: str, count: int) -> None:
        """The middleware reported ``count`` messages lost on this topic (QoS message-lost event)."""
        self._lost[topic_name] = self._lost.get(topic_name, 0) + int(count)

    def flush(self) -> None:
        if not self._writer.closed:
            self._writer.flush(fsync=self.config.fsync)

    @property
    def message_counts(self) -> Dict[str, int]:
        return self._writer.message_counts

    def close(self) -> RecordingSummary:
        """Finalise the file (idempotent) and write the counts sidecar if configured."""
        if self._summary is not None:
            return self._summary
        metadata = self._writer.close()
        self._summary = RecordingSummary(
            path=str(self.mcap_path), bag_dir=str(self.bag_dir) if self.bag_dir else None, finalized=True,
            message_counts=self._writer.message_counts, messages_lost=dict(self._lost),
            topic_types={topic.name: topic.type for topic in self._writer.topics},
            duration_s=metadata['duration']['nanoseconds'] * 1e-9)
        if self.config.counts_file:
            write_json_atomically(Path(self.config.counts_file), self._summary.as_dict())
        return self._summary


def write_json_atomically(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + '\n', encoding='utf-8')
    os.replace(tmp, path)


__all__ = ['RecorderConfig', 'RecordingSession', 'RecordingSummary', 'TopicSelector', 'hidden_topic',
           'write_json_atomically']

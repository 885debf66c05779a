"""Write and read MCAP files in the layout of rosbag2's MCAP storage plugin (``rosbag2_storage_mcap``, Jazzy).

What rosbag2 writes, and so what this writer writes:

- header profile ``ros2``;
- one schema per type: name ``pkg/msg/Type``, encoding ``ros2msg``, data = the full definition text
  (:mod:`coto_bag.message_definitions`);
- one channel per topic: message encoding ``cdr``, metadata ``offered_qos_profiles`` (YAML of the publishers'
  QoS, :mod:`coto_bag.qos_profiles`) and ``topic_type_hash`` (``RIHS01_...``);
- messages with the CDR bytes as received, log time = receive time, publish time = the publisher's source
  timestamp, and a sequence number (here: per channel, 1, 2, 3, ... in receive order, so a reader can see
  losses inside one file);
- at close, a metadata record ``rosbag2`` holding ``serialized_metadata`` (the bag's metadata.yaml content),
  then the summary: schemas, channels, statistics, chunk/metadata indexes and summary offsets.

Given a directory as output, the layout is rosbag2's: ``<dir>/<dir name>_0.mcap`` plus ``<dir>/metadata.yaml``,
so ``ros2 bag info/play <dir>`` on a full ROS 2 install reads it. Given a path ending in ``.mcap``, only that
file is written.

Crash safety: messages are grouped in chunks, each written out when it reaches ``chunk_size`` or on
:meth:`Rosbag2McapWriter.flush` (the recorder flushes periodically). A process killed without a chance to close
leaves a file without summary that is readable up to its last complete chunk: :class:`Rosbag2McapReader` reads
such a file by a linear scan and reports it as not finalised.

Pure Python, no rclpy.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import BinaryIO, Callable, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import yaml
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer
from mcap.writer import __version__ as MCAP_PYTHON_VERSION

from coto_bag import __version__
from coto_bag.message_definitions import MessageDefinition
from coto_bag.qos_profiles import (QosProfileRecord, dump_yaml, parse_offered_qos_profiles,
                                   serialize_offered_qos_profiles)

PROFILE = 'ros2'
STORAGE_IDENTIFIER = 'mcap'
SERIALIZATION_FORMAT = 'cdr'
BAG_METADATA_VERSION = 9          # rosbag2 Jazzy
BAG_METADATA_RECORD = 'rosbag2'   # name of the MCAP metadata record rosbag2 writes at close
METADATA_FILE = 'metadata.yaml'
LIBRARY = f'coto_bag {__version__} (rosbag2_storage_mcap layout) on mcap-python/{MCAP_PYTHON_VERSION}'
DEFAULT_CHUNK_SIZE = 256 * 1024

_COMPRESSION = {'none': CompressionType.NONE, 'lz4': CompressionType.LZ4, 'zstd': CompressionType.ZSTD}

try:  # a damaged compressed chunk raises the compressor's own error
    from zstandard import ZstdError
except ImportError:  # pragma: no cover - zstandard is pinned in requirements.lock
    class ZstdError(Exception):
        pass

# Errors that mean "the file ends (or is damaged) here" while scanning a file that was never closed.
_TRUNCATION_ERRORS = (McapError, EOFError, struct.error, ValueError, RuntimeError, ZstdError, UnicodeDecodeError)


@dataclass(frozen=True)
class McapStorageOptions:
    """How the MCAP file is laid out. ``compression`` is per chunk: none (rosbag2's default), lz4 or zstd."""

    chunk_size: int = DEFAULT_CHUNK_SIZE
    compression: str = 'none'
    chunk_crcs: bool = True   # rosbag2 skips them by default for speed; they let a reader trust a crash prefix

    def __post_init__(self) -> None:
        if self.compression not in _COMPRESSION:
            raise ValueError(f'compression must be one of {sorted(_COMPRESSION)}, got {self.compression!r}')
        if self.chunk_size < 1024:
            raise ValueError(f'chunk_size must be at least 1024 bytes, got {self.chunk_size}')


@dataclass(frozen=True)
class TopicMetadata:
    """A topic as rosbag2 describes it (``rosbag2_storage::TopicMetadata``)."""

    name: str
    type: str
    serialization_format: str = SERIALIZATION_FORMAT
    offered_qos_profiles: Tuple[QosProfileRecord, ...] = ()
    type_description_hash: str = ''

    def to_rosbag2_dict(self) -> dict:
        return {
            'name': self.name,
            'type': self.type,
            'serialization_format': self.serialization_format,
            'offered_qos_profiles': [profile.to_rosbag2_dict() for profile in self.offered_qos_profiles],
            'type_description_hash': self.type_description_hash,
        }


@dataclass(frozen=True)
class BagPaths:
    """Where a recording goes: ``mcap_path`` always; ``bag_dir`` (with metadata.yaml) in rosbag2 directory mode."""

    mcap_path: Path
    bag_dir: Optional[Path] = None

    @property
    def metadata_path(self) -> Optional[Path]:
        return self.bag_dir / METADATA_FILE if self.bag_dir is not None else None


def resolve_output(output: Union[str, Path, None], now: Optional[datetime] = None) -> BagPaths:
    """Map the recorder's ``output`` parameter to files, as ``ros2 bag record -s mcap -o`` does.

    Empty: a new directory ``rosbag2_YYYY_MM_DD-HH_MM_SS`` in the working directory. A path ending in
    ``.mcap``: exactly that file (parent directories are created). Anything else: a bag directory, which must
    not exist yet or be empty (rosbag2 refuses to overwrite a bag).
    """
    text = str(output or '').strip()
    if not text:
        stamp = (now or datetime.now()).strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        text = stamp
    path = Path(text).expanduser()
    if path.suffix == '.mcap':
        if path.is_dir():
            raise ValueError(f'output {path} is a directory, not an .mcap file')
        return BagPaths(mcap_path=path.absolute())
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise ValueError(f'output bag directory {path} already exists and is not empty; choose a new name')
    path = path.absolute()
    return BagPaths(mcap_path=path / f'{path.name}_0.mcap', bag_dir=path)


def build_bag_metadata(topics: Sequence[TopicMetadata], message_counts: Mapping[str, int],
                       start_time_ns: Optional[int], end_time_ns: Optional[int], file_name: str,
                       ros_distro: Optional[str] = None) -> dict:
    """``rosbag2_storage::BagMetadata`` (version 9) as rosbag2 serialises it."""
    start = start_time_ns if start_time_ns is not None else 0
    duration = (end_time_ns - start_time_ns) if start_time_ns is not None and end_time_ns is not None else 0
    total = sum(message_counts.get(topic.name, 0) for topic in topics)
    return {
        'version': BAG_METADATA_VERSION,
        'storage_identifier': STORAGE_IDENTIFIER,
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': total,
        'topics_with_message_count': [
            {'topic_metadata': topic.to_rosbag2_dict(), 'message_count': message_counts.get(topic.name, 0)}
            for topic in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{
            'path': file_name,
            'starting_time': {'nanoseconds_since_epoch': start},
            'duration': {'nanoseconds': duration},
            'message_count': total,
        }],
        'custom_data': None,
        'ros_distro': ros_distro or os.environ.get('ROS_DISTRO') or 'jazzy',
    }


class Rosbag2McapWriter:
    """Writes one rosbag2-format MCAP file (and metadata.yaml in directory mode). Not thread-safe: call it
    from one thread (the recorder node runs all callbacks in one single-threaded executor)."""

    def __init__(self, output: Union[BagPaths, str, Path], options: McapStorageOptions = McapStorageOptions(),
                 library: str = LIBRARY):
        self.paths = output if isinstance(output, BagPaths) else resolve_output(output)
        self.options = options
        self.paths.mcap_path.parent.mkdir(parents=True, exist_ok=True)
        self._stream: BinaryIO = open(self.paths.mcap_path, 'wb')
        self._writer = Writer(self._stream, chunk_size=options.chunk_size,
                              compression=_COMPRESSION[options.compression], index_types=IndexType.ALL,
                              repeat_channels=True, repeat_schemas=True, use_chunking=True,
                              use_statistics=True, use_summary_offsets=True, enable_crcs=options.chunk_crcs)
        self._writer.start(profile=PROFILE, library=library)
        # Header on disk at once: a file killed before its first chunk is still recognisably MCAP.
        self._writer.flush()
        self._schema_ids: Dict[str, int] = {}
        self._channel_ids: Dict[str, int] = {}
        self._topics: Dict[str, TopicMetadata] = {}
        self._sequence: Dict[str, int] = {}
        self._start_ns: Optional[int] = None
        self._end_ns: Optional[int] = None
        self._closed = False
        self.bag_metadata: Optional[dict] = None

    # -- topics --------------------------------------------------------------------------------------------
    def has_topic(self, name: str) -> bool:
        return name in self._channel_ids

    @property
    def topics(self) -> List[TopicMetadata]:
        return list(self._topics.values())

    def create_topic(self, topic: TopicMetadata, definition: MessageDefinition) -> None:
        """Register a topic (schema once per type, channel once per topic). A second call is ignored, as in
        rosbag2: the first publishers' QoS stays the recorded offer."""
        self._check_open()
        if topic.name in self._channel_ids:
            return
        if definition.topic_type != topic.type:
            raise ValueError(f'definition is for {definition.topic_type}, topic {topic.name} has type {topic.type}')
        schema_id = self._schema_ids.get(topic.type)
        if schema_id is None:
            schema_id = self._writer.register_schema(name=topic.type, encoding=definition.encoding,
                                                     data=definition.text.encode('utf-8'))
            self._schema_ids[topic.type] = schema_id
        metadata = {
            'offered_qos_profiles': serialize_offered_qos_profiles(topic.offered_qos_profiles),
            'topic_type_hash': topic.type_description_hash,
        }
        self._channel_ids[topic.name] = self._writer.register_channel(
            topic=topic.name, message_encoding=topic.serialization_format, schema_id=schema_id, metadata=metadata)
        self._topics[topic.name] = topic
        self._sequence[topic.name] = 0

    # -- messages ------------------------------------------------------------------------------------------
    def write(self, topic_name: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> int:
        """Append one serialized message; returns its sequence number within the channel."""
        self._check_open()
        channel_id = self._channel_ids.get(topic_name)
        if channel_id is None:
            raise ValueError(f'unknown topic {topic_name!r}: create_topic() it first')
        if log_time_ns < 0 or publish_time_ns < 0:
            raise ValueError(f'timestamps must be >= 0 ns, got log {log_time_ns}, publish {publish_time_ns}')
        sequence = self._sequence[topic_name] + 1
        self._sequence[topic_name] = sequence
        self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=bytes(data),
                                 publish_time=publish_time_ns, sequence=sequence & 0xFFFFFFFF)
        self._start_ns = log_time_ns if self._start_ns is None else min(self._start_ns, log_time_ns)
        self._end_ns = log_time_ns if self._end_ns is None else max(self._end_ns, log_time_ns)
        return sequence

    @property
    def message_counts(self) -> Dict[str, int]:
        """Messages written so far, per topic (every created topic, zero included)."""
        return dict(self._sequence)

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self, fsync: bool = False) -> None:
        """Close the open chunk (if it holds messages) and push everything to the OS, so that a crash loses
        nothing written so far. ``fsync`` also survives a power loss, at the cost of a disk sync."""
        self._check_open()
        self._writer.flush()
        if fsync:
            os.fsync(self._stream.fileno())

    def close(self) -> dict:
        """Finalise: the ``rosbag2`` metadata record, summary, footer; metadata.yaml in directory mode.
        Returns the bag metadata. Idempotent."""
        if self._closed:
            return self.bag_metadata or {}
        file_name = self.paths.mcap_path.name
        self.bag_metadata = build_bag_metadata(self.topics, self._sequence, self._start_ns, self._end_ns,
                                               file_name)
        try:
            self._writer.add_metadata(BAG_METADATA_RECORD, {'serialized_metadata': dump_yaml(self.bag_metadata)})
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
            self._closed = True
        if self.paths.metadata_path is not None:
            tmp = self.paths.metadata_path.with_suffix('.yaml.tmp')
            tmp.write_text(dump_yaml({'rosbag2_bagfile_information': self.bag_metadata}) + '\n',
                           encoding='utf-8')
            os.replace(tmp, self.paths.metadata_path)
        return self.bag_metadata

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f'{self.paths.mcap_path} is already closed')

    def __enter__(self) -> 'Rosbag2McapWriter':
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


# ------------------------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RecordedChannel:
    """A channel of a log, with its schema and the recorded QoS offers."""

    id: int
    topic: str
    message_encoding: str
    schema_id: int
    schema_name: str
    schema_encoding: str
    schema_text: str
    metadata: Mapping[str, str] = field(default_factory=dict)

    @property
    def offered_qos_profiles(self) -> List[QosProfileRecord]:
        """The recorded publishers' QoS ([] when absent or unreadable: replay then uses the defaults)."""
        try:
            return parse_offered_qos_profiles(self.metadata.get('offered_qos_profiles', ''))
        except ValueError:
            return []

    @property
    def type_description_hash(self) -> str:
        return self.metadata.get('topic_type_hash', '')


@dataclass(frozen=True)
class RecordedMessage:
    channel: RecordedChannel
    sequence: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def find_mcap_file(path: Union[str, Path]) -> Path:
    """The .mcap file of ``path``: the file itself, or the one file of a rosbag2 bag directory."""
    path = Path(path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise FileNotFoundError(f'no such log file or bag directory: {path}')
    metadata = path / METADATA_FILE
    names: List[str] = []
    if metadata.is_file():
        info = (yaml.safe_load(metadata.read_text(encoding='utf-8')) or {}).get('rosbag2_bagfile_information', {})
        names = [str(name) for name in info.get('relative_file_paths', [])]
    if not names:
        names = sorted(p.name for p in path.glob('*.mcap'))
    if not names:
        raise FileNotFoundError(f'bag directory {path} holds no .mcap file')
    if len(names) > 1:
        raise ValueError(f'bag directory {path} is split into {len(names)} files; read them one by one: {names}')
    return path / Path(names[0]).name


class Rosbag2McapReader:
    """Reads a log written by rosbag2 or by :class:`Rosbag2McapWriter`, finalised or not.

    A finalised file is read through its index (messages in log-time order). A file without a readable summary
    (the writer was killed) is scanned record by record up to its last complete record; messages then come in
    file order, which is receive order for a single recorder, and :attr:`truncated` tells whether an
    incomplete tail was skipped.
    """

    def __init__(self, path: Union[str, Path]):
        self.path = find_mcap_file(path)
        self.truncated = False
        self._summary = None
        self._channels: Optional[Dict[int, RecordedChannel]] = None
        self._header: Optional[Header] = None
        self._bag_metadata: Optional[dict] = None
        self._metadata_records: Dict[str, Dict[str, str]] = {}
        with open(self.path, 'rb') as stream:
            try:
                self._summary = SeekingReader(stream).get_summary()
            except _TRUNCATION_ERRORS + (OSError,):  # OSError: shorter than a footer
                self._summary = None
            stream.seek(0)
            try:
                first = next(iter(StreamReader(stream, emit_chunks=True).records), None)
            except _TRUNCATION_ERRORS:
                first = None
            if not isinstance(first, Header):
                raise ValueError(f'{self.path} is not an MCAP file (no header record)')
            self._header = first

    @property
    def finalized(self) -> bool:
        """The file has a summary (it was closed properly)."""
        return self._summary is not None

    @property
    def profile(self) -> str:
        return self._header.profile

    @property
    def library(self) -> str:
        return self._header.library

    # -- channels ------------------------------------------------------------------------------------------
    def channels(self) -> Dict[int, RecordedChannel]:
        if self._channels is None:
            if self._summary is not None:
                self._channels = {cid: _recorded_channel(ch, self._summary.schemas.get(ch.schema_id))
                                  for cid, ch in self._summary.channels.items()}
            else:
                self._channels = {}
                for _ in self._scan():
                    pass
        return dict(self._channels)

    def topics(self) -> Dict[str, RecordedChannel]:
        return {channel.topic: channel for channel in self.channels().values()}

    def message_counts(self) -> Dict[str, int]:
        """Messages per topic: from the statistics record when finalised, else by counting the readable prefix."""
        counts = {channel.topic: 0 for channel in self.channels().values()}
        if self._summary is not None and self._summary.statistics is not None:
            for channel_id, count in self._summary.statistics.channel_message_counts.items():
                counts[self._channels[channel_id].topic] = count
            return counts
        for message in self.messages():
            counts[message.channel.topic] += 1
        return counts

    def start_time_ns(self) -> Optional[int]:
        """Earliest log time in the file (None if it holds no message)."""
        statistics = self._summary.statistics if self._summary is not None else None
        if statistics is not None:
            return statistics.message_start_time if statistics.message_count else None
        return min((message.log_time_ns for message in self._scan()), default=None)

    def metadata_records(self) -> Dict[str, Dict[str, str]]:
        """Metadata records by name (e.g. ``rosbag2``), read from the whole file."""
        if not self._metadata_records:
            with open(self.path, 'rb') as stream:
                try:
                    for record in StreamReader(stream, emit_chunks=True).records:
                        if isinstance(record, Metadata):
                            self._metadata_records[record.name] = dict(record.metadata)
                except _TRUNCATION_ERRORS:
                    pass
        return dict(self._metadata_records)

    def bag_metadata(self) -> Optional[dict]:
        """The ``serialized_metadata`` rosbag2 stores at close, parsed; None for a file that was not closed."""
        record = self.metadata_records().get(BAG_METADATA_RECORD)
        if not record or 'serialized_metadata' not in record:
            return None
        return yaml.safe_load(record['serialized_metadata'])

    # -- messages ------------------------------------------------------------------------------------------
    def messages(self, topic_filter: Optional[Callable[[str], bool]] = None,
                 start_time_ns: Optional[int] = None) -> Iterator[RecordedMessage]:
        """Messages whose topic passes ``topic_filter`` and whose log time is >= ``start_time_ns``."""
        if self._summary is not None:
            channels = self.channels()
            with open(self.path, 'rb') as stream:
                wanted = None
                if topic_filter is not None:
                    wanted = [ch.topic for ch in channels.values() if topic_filter(ch.topic)]
                for _schema, channel, message in SeekingReader(stream).iter_messages(
                        topics=wanted, starting_at=start_time_ns, log_time_order=True):
                    yield _recorded_message(channels[channel.id], message)
            return
        for message in self._scan():
            if topic_filter is not None and not topic_filter(message.channel.topic):
                continue
            if start_time_ns is not None and message.log_time_ns < start_time_ns:
                continue
            yield message

    def _scan(self) -> Iterator[RecordedMessage]:
        """Linear read of a file without summary; stops quietly at the first incomplete or damaged record."""
        schemas: Dict[int, Schema] = {}
        channels: Dict[int, RecordedChannel] = {}
        self.truncated = False

        def handle(record) -> Iterator[RecordedMessage]:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = _recorded_channel(record, schemas.get(record.schema_id))
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise ValueError(f'message on channel {record.channel_id} before its channel record')
                yield _recorded_message(channel, record)
            elif isinstance(record, Metadata):
                self._metadata_records[record.name] = dict(record.metadata)

        with open(self.path, 'rb') as stream:
            records = StreamReader(stream, emit_chunks=True).records
            while True:
                try:
                    record = next(records)
                    # A chunk is decoded as a whole before any of its messages is yielded: a chunk cut by
                    # the crash (or failing its CRC) contributes nothing.
                    inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
                except StopIteration:
                    break
                except _TRUNCATION_ERRORS:
                    self.truncated = True
                    break
                for item in inner:
                    yield from handle(item)
        if self._channels is None or len(channels) > len(self._channels):
            self._channels = channels

    def decoded_messages(self, topic_filter: Optional[Callable[[str], bool]] = None
                         ) -> Iterator[Tuple[RecordedMessage, object]]:
        """``(message, decoded)`` pairs, decoded from the schema text with mcap_ros2 (no ROS install needed).
        Channels whose schema is not ``ros2msg`` are skipped."""
        from mcap_ros2._dynamic import generate_dynamic

        decoders: Dict[int, Optional[Callable[[bytes], object]]] = {}
        for message in self.messages(topic_filter):
            channel = message.channel
            if channel.schema_id not in decoders:
                decoders[channel.schema_id] = None
                if channel.message_encoding == SERIALIZATION_FORMAT and channel.schema_encoding == 'ros2msg':
                    decoders[channel.schema_id] = generate_dynamic(channel.schema_name, channel.schema_text).get(
                        channel.schema_name)
            decode = decoders[channel.schema_id]
            if decode is not None:
                yield message, decode(message.data)


def recover(source: Union[str, Path], output: Union[BagPaths, str, Path],
            options: McapStorageOptions = McapStorageOptions()) -> Dict[str, int]:
    """Rewrite the readable part of a log whose writer was killed into a finalised file (summary, index,
    ``rosbag2`` metadata), for tools that need the index (``ros2 bag play``, seeking in Foxglove). Schemas,
    channel metadata, timestamps and bytes are kept; sequence numbers restart at 1 per channel, which for a
    prefix written by :class:`Rosbag2McapWriter` is what they were. Returns the messages written per topic."""
    reader = Rosbag2McapReader(source)
    with Rosbag2McapWriter(output, options) as writer:
        for channel in sorted(reader.channels().values(), key=lambda ch: ch.id):
            writer.create_topic(
                TopicMetadata(name=channel.topic, type=channel.schema_name,
                              serialization_format=channel.message_encoding,
                              offered_qos_profiles=tuple(channel.offered_qos_profiles),
                              type_description_hash=channel.type_description_hash),
                MessageDefinition(channel.schema_name, channel.schema_encoding, channel.schema_text))
        for message in reader.messages():
            writer.write(message.channel.topic, message.data, message.log_time_ns, message.publish_time_ns)
    return writer.message_counts


def _recorded_channel(channel: Channel, schema: Optional[Schema]) -> RecordedChannel:
    return RecordedChannel(
        id=channel.id, topic=channel.topic, message_encoding=channel.message_encoding,
        schema_id=channel.schema_id,
        schema_name=schema.name if schema else '',
        schema_encoding=schema.encoding if schema else '',
        schema_text=schema.data.decode('utf-8', errors='replace') if schema else '',
        metadata=dict(channel.metadata))


def _recorded_message(channel: RecordedChannel, message: Message) -> RecordedMessage:
    return RecordedMessage(channel=channel, sequence=message.sequence, log_time_ns=message.log_time,
                           publish_time_ns=message.publish_time, data=bytes(message.data))


__all__ = [
    'BAG_METADATA_RECORD', 'BagPaths', 'LIBRARY', 'McapStorageOptions', 'PROFILE', 'RecordedChannel',
    'RecordedMessage', 'Rosbag2McapReader', 'Rosbag2McapWriter', 'SERIALIZATION_FORMAT', 'TopicMetadata',
    'build_bag_metadata', 'find_mcap_file', 'recover', 'resolve_output',
]

"""Unit tests of coto_bag's pure core: rosbag2's QoS YAML, message definition texts, the rosbag2-format MCAP
writer and the reader (finalised and crash-truncated files). No DDS traffic: fast and deterministic.

Files are checked with the MCAP libraries' own readers (``mcap.reader.make_reader`` + ``mcap_ros2``), not only
with coto_bag's reader, so the format claims do not rest on our own code.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from coto_bag.message_definitions import DELIMITER_LINE, MessageDefinitionSource
from coto_bag.playback import PlaybackPlan, ReplayConfig
from coto_bag.qos_profiles import (DURATION_INFINITE_NS, QosProfileRecord, adapt_offer_to_recorded_offers,
                                   adapt_request_to_offers, parse_offered_qos_profiles,
                                   serialize_offered_qos_profiles)
from coto_bag.recording import RecorderConfig, RecordingSession, TopicSelector
from coto_bag.rosbag2_mcap import (McapStorageOptions, Rosbag2McapReader, Rosbag2McapWriter, TopicMetadata,
                                   recover, resolve_output)

serialization = pytest.importorskip('rclpy.serialization')
from coto_interfaces.msg import CarCommand, Decision  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from std_msgs.msg import String  # noqa: E402

SHARE = Path(__file__).resolve().parents[1] / '.venv' / 'share'
MCAP_MAGIC = b'\x89MCAP0\r\n'

# What a Fast DDS publisher's endpoint info reports (history/depth are not sent over discovery).
DISCOVERED_OFFER = QosProfileRecord(history='unknown', depth=0, reliability='reliable', durability='volatile',
                                    deadline_ns=DURATION_INFINITE_NS, lifespan_ns=DURATION_INFINITE_NS,
                                    liveliness='automatic', liveliness_lease_duration_ns=DURATION_INFINITE_NS)

# offered_qos_profiles as rosbag2 Jazzy writes it for that publisher (yaml-cpp layout, no trailing newline).
ROSBAG2_OFFER_YAML = """- history: unknown
  depth: 0
  reliability: reliable
  durability: volatile
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: automatic
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false"""


# -- QoS ---------------------------------------------------------------------------------------------------

def test_offered_qos_yaml_is_rosbag2s_and_round_trips():
    assert serialize_offered_qos_profiles([DISCOVERED_OFFER]) == ROSBAG2_OFFER_YAML
    assert parse_offered_qos_profiles(ROSBAG2_OFFER_YAML) == [DISCOVERED_OFFER]
    assert serialize_offered_qos_profiles([]) == '[]'
    assert parse_offered_qos_profiles('') == []


def test_offered_qos_from_old_metadata_versions_parse():
    # Metadata <= 8 (Humble) wrote the rmw enum integers, and Fast DDS reported infinity as 0x7FFFFFFF s.
    humble = ('- history: 3\n  depth: 0\n  reliability: 2\n  durability: 1\n'
              '  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n'
              '  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  liveliness: 1\n'
              '  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n'
              '  avoid_ros_namespace_conventions: false\n')
    (profile,) = parse_offered_qos_profiles(humble)
    assert (profile.history, profile.reliability, profile.durability, profile.liveliness) == \
        ('unknown', 'best_effort', 'transient_local', 'automatic')
    assert profile.deadline_ns == DURATION_INFINITE_NS
    with pytest.raises(ValueError, match='sequence'):
        parse_offered_qos_profiles('history: keep_last')


def test_recording_qos_adapts_to_every_offer_like_rosbag2():
    reliable = QosProfileRecord(reliability='reliable', durability='transient_local')
    best_effort = QosProfileRecord(reliability='best_effort', durability='volatile')
    both = adapt_request_to_offers([reliable, best_effort], depth=50)
    assert (both.reliability, both.durability, both.depth) == ('best_effort', 'volatile', 50)
    only_reliable = adapt_request_to_offers([reliable, reliable], depth=5)
    assert (only_reliable.reliability, only_reliable.durability) == ('reliable', 'transient_local')
    nobody = adapt_request_to_offers([], depth=10)
    assert (nobody.reliability, nobody.durability) == ('reliable', 'volatile')


def test_replay_qos_repeats_agreeing_offers_and_defaults_otherwise():
    latched = QosProfileRecord(history='unknown', depth=0, reliability='reliable', durability='transient_local')
    offer = adapt_offer_to_recorded_offers([latched, latched], depth=7)
    assert (offer.history, offer.depth, offer.durability) == ('keep_last', 7, 'transient_local')
    mixed = adapt_offer_to_recorded_offers([latched, QosProfileRecord(reliability='best_effort')], depth=7)
    assert (mixed.reliability, mixed.durability) == ('reliable', 'volatile')


# -- message definitions -----------------------------------------------------------------------------------

def _sections(full_text: str):
    """[(type, text)] of a rosbag2 full definition; the root's type is None."""
    parts = full_text.split('\n' + DELIMITER_LINE + '\n')
    sections = [(None, parts[0])]
    for part in parts[1:]:
        header, _, body = part.partition('\n')
        assert header.startswith('MSG: '), header
        sections.append((header[len('MSG: '):], body))
    return sections


def test_nested_definition_is_rosbag2s_concatenation():
    definition = MessageDefinitionSource().get('coto_interfaces/msg/Decision')
    assert definition.encoding == 'ros2msg'
    sections = _sections(definition.text)
    assert sections[0][1] == (SHARE / 'coto_interfaces/msg/Decision.msg').read_text()
    # Depth first, sorted, each once: CarCommand pulls in Header, which pulls in Time.
    assert [name for name, _ in sections[1:]] == ['coto_interfaces/CarCommand', 'std_msgs/Header',
                                                  'builtin_interfaces/Time']
    for name, body in sections[1:]:
        package, type_name = name.split('/')
        assert body == (SHARE / package / 'msg' / f'{type_name}.msg').read_text()
    assert f'\n{"=" * 80}\nMSG: std_msgs/Header\n' in definition.text


def test_odometry_dependency_order_matches_rosbag2():
    sections = _sections(MessageDefinitionSource().get('nav_msgs/msg/Odometry').text)
    assert [name for name, _ in sections[1:]] == [
        'geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose', 'geometry_msgs/Point',
        'geometry_msgs/Quaternion', 'geometry_msgs/TwistWithCovariance', 'geometry_msgs/Twist',
        'geometry_msgs/Vector3', 'std_msgs/Header', 'builtin_interfaces/Time']


def test_definition_qualifies_bare_names_and_falls_back(tmp_path):
    msg_dir = tmp_path / 'share' / 'demo_msgs' / 'msg'
    msg_dir.mkdir(parents=True)
    (msg_dir / 'Outer.msg').write_text('# comment Inner words\nInner[] items\nInner single\nuint8 X=1\n')
    (msg_dir / 'Inner.msg').write_text('float64 value\n')
    idl_dir = tmp_path / 'share' / 'idl_msgs' / 'msg'
    idl_dir.mkdir(parents=True)
    (idl_dir / 'OnlyIdl.idl').write_text('module idl_msgs { module msg { struct OnlyIdl { double v; }; }; };\n')
    source = MessageDefinitionSource([tmp_path])
    outer = source.get('demo_msgs/msg/Outer')
    assert outer.text == ('# comment Inner words\nInner[] items\nInner single\nuint8 X=1\n'
                          f'\n{DELIMITER_LINE}\nMSG: demo_msgs/Inner\nfloat64 value\n')
    only_idl = source.get('idl_msgs/msg/OnlyIdl')
    assert only_idl.encoding == 'ros2idl'
    assert only_idl.text.startswith(f'{DELIMITER_LINE}\nIDL: idl_msgs/msg/OnlyIdl\nmodule idl_msgs')
    missing = source.get('nowhere_msgs/msg/Nothing')
    assert (missing.encoding, missing.text) == ('unknown', '')


# -- writer and reader -------------------------------------------------------------------------------------

def _decision(step: int) -> Decision:
    message = Decision(stream_id='/g1', episode=2, step=step, to_reward=0.1 * step, rl_reward=-0.5)
    message.executed = CarCommand(velocity=1.5, steering_angle=-0.2, source=CarCommand.SOURCE_TO)
    message.winner = CarCommand.SOURCE_TO
    return message


def _write_sample_bag(output, options=None, count=25):
    options = McapStorageOptions() if options is None else options
    definitions = MessageDefinitionSource()
    best_effort = QosProfileRecord(history='unknown', depth=0, reliability='best_effort')
    topics = {
        '/chatter': ('std_msgs/msg/String', lambda i: String(data=f'hello {i}'), (DISCOVERED_OFFER,)),
        '/odom': ('nav_msgs/msg/Odometry', _odometry, (best_effort, DISCOVERED_OFFER)),
        '/decision': ('coto_interfaces/msg/Decision', _decision, (DISCOVERED_OFFER,)),
    }
    written = {name: [] for name in topics}
    with Rosbag2McapWriter(output, options) as writer:
        for name, (type_name, _make, offers) in topics.items():
            writer.create_topic(TopicMetadata(name, type_name, offered_qos_profiles=offers,
                                              type_description_hash='RIHS01_' + '0' * 64),
                                definitions.get(type_name))
        for i in range(count):
            for k, (name, (_type, make, _offers)) in enumerate(topics.items()):
                message = make(i)
                log_time = 1_000_000_000 + i * 50_000_000 + k
                assert writer.write(name, serialization.serialize_message(message), log_time, log_time - 7) == i + 1
                written[name].append(message)
    return writer, written


def _odometry(i: int) -> Odometry:
    message = Odometry()
    message.header.frame_id = 'odom'
    message.child_frame_id = 'base_link'
    message.pose.pose.position.x = 0.1 * i
    message.pose.pose.position.y = -0.05 * i
    return message


def test_written_file_is_rosbag2_mcap_and_decodes_with_mcap_ros2(tmp_path):
    _writer, written = _write_sample_bag(tmp_path / 'run.mcap')
    path = tmp_path / 'run.mcap'
    assert path.read_bytes()[:8] == MCAP_MAGIC and path.read_bytes()[-8:] == MCAP_MAGIC
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        assert reader.get_header().library.startswith('coto_bag ')
        summary = reader.get_summary()
        assert {s.name: s.encoding for s in summary.schemas.values()} == {
            'std_msgs/msg/String': 'ros2msg', 'nav_msgs/msg/Odometry': 'ros2msg',
            'coto_interfaces/msg/Decision': 'ros2msg'}
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        odom_channel = next(c for c in summary.channels.values() if c.topic == '/odom')
        assert [p.reliability for p in parse_offered_qos_profiles(odom_channel.metadata['offered_qos_profiles'])] \
            == ['best_effort', 'reliable']
        assert sorted(summary.statistics.channel_message_counts.values()) == [25, 25, 25]
        decoded = {name: [] for name in written}
        sequences = {name: [] for name in written}
        for _schema, channel, message, ros_msg in reader.iter_decoded_messages():
            decoded[channel.topic].append(ros_msg)
            sequences[channel.topic].append(message.sequence)
            assert message.publish_time == message.log_time - 7
    assert [m.data for m in decoded['/chatter']] == [m.data for m in written['/chatter']]
    assert [m.pose.pose.position.x for m in decoded['/odom']] == [m.pose.pose.position.x for m in written['/odom']]
    assert [(m.step, m.to_reward, m.executed.velocity, m.executed.source) for m in decoded['/decision']] == \
        [(m.step, m.to_reward, m.executed.velocity, m.executed.source) for m in written['/decision']]
    assert all(seq == list(range(1, 26)) for seq in sequences.values())
    # The metadata record rosbag2 reads back ("rosbag2" / serialized_metadata).
    metadata = Rosbag2McapReader(path).bag_metadata()
    assert metadata['version'] == 9 and metadata['storage_identifier'] == 'mcap'
    assert metadata['message_count'] == 75
    assert {t['topic_metadata']['name']: t['message_count'] for t in metadata['topics_with_message_count']} == \
        {'/chatter': 25, '/odom': 25, '/decision': 25}
    assert metadata['duration']['nanoseconds'] == 24 * 50_000_000 + 2


def test_bag_directory_layout_has_rosbag2_metadata_yaml(tmp_path):
    bag = tmp_path / 'my_bag'
    _write_sample_bag(bag, count=3)
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'my_bag_0.mcap']
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == ['my_bag_0.mcap']
    assert info['files'][0]['message_count'] == 9
    offers = info['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles']
    assert isinstance(offers, list) and offers[0]['reliability'] in ('reliable', 'best_effort')
    reader = Rosbag2McapReader(bag)
    assert reader.finalized and reader.message_counts() == {'/chatter': 3, '/odom': 3, '/decision': 3}
    with pytest.raises(ValueError, match='not empty'):
        resolve_output(bag)


@pytest.mark.parametrize('compression, chunk_crcs', [('lz4', True), ('zstd', True), ('none', False)])
def test_compressed_chunks_decode(tmp_path, compression, chunk_crcs):
    # ('none', no chunk CRCs) is rosbag2's default layout: our reader must take such files too, cut or not.
    options = McapStorageOptions(chunk_size=2048, compression=compression, chunk_crcs=chunk_crcs)
    _write_sample_bag(tmp_path / 'c.mcap', options, count=40)
    with open(tmp_path / 'c.mcap', 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert {c.compression for c in reader.get_summary().chunk_indexes} == {'' if compression == 'none'
                                                                                else compression}
        assert sum(1 for _ in reader.iter_decoded_messages()) == 120
        last_chunk = max(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = (tmp_path / 'c.mcap').read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(data[:last_chunk.chunk_start_offset + last_chunk.chunk_length // 2])
    assert 0 < len(list(Rosbag2McapReader(tmp_path / 'cut.mcap').messages())) < 120


def test_a_killed_writer_leaves_a_prefix_readable_up_to_its_last_complete_chunk(tmp_path):
    """Cut a file at many offsets (what a SIGKILL leaves): the reader returns exactly the messages of the
    chunks that end before the cut, in order, and never raises."""
    path = tmp_path / 'full.mcap'
    _write_sample_bag(path, McapStorageOptions(chunk_size=1024), count=30)
    full = path.read_bytes()
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    chunk_ends = sorted((c.chunk_start_offset + c.chunk_length, c.chunk_start_offset) for c in summary.chunk_indexes)
    assert len(chunk_ends) >= 5, 'the test needs several chunks'
    all_messages = [(m.channel.topic, m.data) for m in Rosbag2McapReader(path).messages()]
    # Messages per chunk, in file order.
    per_chunk = []
    with open(path, 'rb') as stream:
        for record in StreamReader(stream, emit_chunks=True).records:
            if isinstance(record, Chunk):
                per_chunk.append(sum(isinstance(r, Message) for r in breakup_chunk(record)))
    cut_file = tmp_path / 'cut.mcap'
    data_end = max(end for end, _ in chunk_ends)
    # The header is on disk before anything else (the writer flushes it at once): cut anywhere after it.
    first_chunk_start = chunk_ends[0][1]
    offsets = sorted(set(list(range(first_chunk_start, data_end + 200, 97)) + [end for end, _ in chunk_ends] +
                         [end - 1 for end, _ in chunk_ends]))
    for cut in offsets:
        cut_file.write_bytes(full[:cut])
        reader = Rosbag2McapReader(cut_file)
        assert not reader.finalized
        got = [(m.channel.topic, m.data) for m in reader.messages()]
        complete = sum(n for (end, _), n in zip(chunk_ends, per_chunk) if end <= cut)
        assert got == all_messages[:complete], f'cut at byte {cut}'


def test_recover_finalises_the_readable_prefix(tmp_path):
    _write_sample_bag(tmp_path / 'full.mcap', McapStorageOptions(chunk_size=1024), count=30)
    full = (tmp_path / 'full.mcap').read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(full[:len(full) * 2 // 3])
    cut = Rosbag2McapReader(tmp_path / 'cut.mcap')
    prefix = [(m.channel.topic, m.data, m.log_time_ns, m.publish_time_ns) for m in cut.messages()]
    counts = recover(tmp_path / 'cut.mcap', tmp_path / 'recovered.mcap')
    assert sum(counts.values()) == len(prefix) > 0
    with open(tmp_path / 'recovered.mcap', 'rb') as stream:   # indexed again, decodable by the library
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_summary().chunk_indexes
        assert sum(1 for _ in reader.iter_decoded_messages()) == len(prefix)
    recovered = Rosbag2McapReader(tmp_path / 'recovered.mcap')
    assert [(m.channel.topic, m.data, m.log_time_ns, m.publish_time_ns) for m in recovered.messages()] == prefix
    assert {t: ch.metadata for t, ch in recovered.topics().items()} == \
        {t: ch.metadata for t, ch in Rosbag2McapReader(tmp_path / 'full.mcap').topics().items()}


def test_a_file_killed_before_its_first_chunk_reads_as_empty(tmp_path):
    writer = Rosbag2McapWriter(tmp_path / 'early.mcap')
    writer.create_topic(TopicMetadata('/chatter', 'std_msgs/msg/String'),
                        MessageDefinitionSource().get('std_msgs/msg/String'))
    writer.write('/chatter', serialization.serialize_message(String(data='x')), 5, 5)
    # No flush, no close: only the header reached the file (the process dies here).
    reader = Rosbag2McapReader(tmp_path / 'early.mcap')
    assert not reader.finalized and list(reader.messages()) == [] and reader.message_counts() == {}
    writer.close()
    assert Rosbag2McapReader(tmp_path / 'early.mcap').message_counts() == {'/chatter': 1}


def test_writer_rejects_bad_input(tmp_path):
    writer = Rosbag2McapWriter(tmp_path / 'bad.mcap')
    with pytest.raises(ValueError, match='unknown topic'):
        writer.write('/nope', b'', 1, 1)
    with pytest.raises(ValueError, match='definition is for'):
        writer.create_topic(TopicMetadata('/a', 'std_msgs/msg/String'),
                            MessageDefinitionSource().get('std_msgs/msg/Header'))
    writer.close()
    with pytest.raises(ValueError, match='closed'):
        writer.create_topic(TopicMetadata('/a', 'std_msgs/msg/String'),
                            MessageDefinitionSource().get('std_msgs/msg/String'))
    with pytest.raises(ValueError, match='compression'):
        McapStorageOptions(compression='gzip')


def test_output_resolution_follows_ros2_bag_record(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    single = resolve_output('logs/run.mcap')
    assert single.bag_dir is None and single.mcap_path == tmp_path / 'logs' / 'run.mcap'
    directory = resolve_output('bags/run2')
    assert directory.bag_dir == tmp_path / 'bags' / 'run2'
    assert directory.mcap_path == tmp_path / 'bags' / 'run2' / 'run2_0.mcap'
    default = resolve_output('')
    assert default.bag_dir.name.startswith('rosbag2_') and default.bag_dir.parent == tmp_path


# -- configuration and topic selection ---------------------------------------------------------------------

def test_recorder_config_rejects_bad_values_with_a_reason():
    with pytest.raises(ValueError, match='include_regex'):
        RecorderConfig(include_regex='(')
    with pytest.raises(ValueError, match='compression'):
        RecorderConfig(compression='bz2')
    with pytest.raises(ValueError, match='qos_depth'):
        RecorderConfig(qos_depth=0)


def test_topic_selection():
    select = TopicSelector(include_regex='/g[0-9]+/.*|/clock', exclude_regex='.*/debug')
    assert select('/g1/odom') and select('/clock')
    assert not select('/g1/debug') and not select('/rosout') and not select('/g1/_private/x')
    assert TopicSelector(include_hidden_topics=True)('/g1/_private/x')
    assert not TopicSelector()('/events/write_split')


def test_replay_schedule_follows_log_times_rate_offset_and_filter(tmp_path):
    _write_sample_bag(tmp_path / 's.mcap', count=20)   # 50 ms apart, first at t0 = 1 s
    plan = PlaybackPlan(ReplayConfig(bag=str(tmp_path / 's.mcap'), rate=2.0, start_offset=0.5,
                                     exclude_regex='/decision'))
    assert sorted(plan.topics) == ['/chatter', '/odom']
    assert plan.topics['/odom'].qos.reliability == 'reliable'   # recorded offers disagreed: the default
    scheduled = list(plan.schedule())
    assert len(scheduled) == 2 * 10                          # steps 10..19 are at or after t0 + 0.5 s
    assert [s.message.channel.topic for s in scheduled[:2]] == ['/chatter', '/odom']
    assert math.isclose(scheduled[0].due_s, 0.0, abs_tol=1e-9)
    assert math.isclose(scheduled[-1].due_s, (9 * 0.05 + 1e-9) / 2.0, rel_tol=1e-6)
    with pytest.raises(ValueError, match='rate'):
        ReplayConfig(bag='x', rate=0)


def test_reader_rejects_what_is_not_mcap(tmp_path):
    (tmp_path / 'x.mcap').write_bytes(b'not an mcap file at all')
    with pytest.raises(ValueError, match='not an MCAP'):
        Rosbag2McapReader(tmp_path / 'x.mcap')
    with pytest.raises(FileNotFoundError):
        Rosbag2McapReader(tmp_path / 'missing.mcap')


def test_rclpy_qos_conversions_round_trip_and_tolerate_unknown_policies():
    from rclpy.duration import Infinite
    from rclpy.qos import QoSPresetProfiles, QoSProfile

    from coto_bag.rclpy_conversions import qos_profile_from_record, qos_record_from_rclpy

    for preset in (QoSProfile(depth=5), QoSPresetProfiles.SENSOR_DATA.value,
                   QoSProfile(depth=1, durability=1, deadline=Infinite)):
        record = qos_record_from_rclpy(preset)
        assert qos_profile_from_record(record) == preset
    discovered = QoSProfile(history=3, depth=0, reliability=1, durability=2)   # what discovery reports
    record = qos_record_from_rclpy(discovered)
    assert (record.history, record.depth) == ('unknown', 0)
    requestable = qos_profile_from_record(record)
    assert requestable.history == 0   # 'unknown' cannot be requested: system default instead


def test_coto_bag_is_a_standard_ament_python_package():
    """What `ros2 run coto_bag recorder|replay|live_view` on a real Jazzy install needs from the package files."""
    import configparser
    import re

    from catkin_pkg.package import parse_package

    root = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src' / 'coto_bag'
    package = parse_package(root / 'package.xml')
    assert package.package_format == 3 and package.name == 'coto_bag'
    assert [e.content for e in package.exports if e.tagname == 'build_type'] == ['ament_python']
    assert {'rclpy', 'coto_interfaces', 'std_msgs', 'nav_msgs', 'geometry_msgs', 'rosgraph_msgs'} <= \
        {d.name for d in package.build_depends + package.exec_depends}
    assert (root / 'resource' / 'coto_bag').is_file()
    setup_cfg = configparser.ConfigParser()
    setup_cfg.read(root / 'setup.cfg')
    assert setup_cfg['install']['install_scripts'] == '$base/lib/coto_bag'
    entry_points = re.findall(r"'(\w+) = (coto_bag\.\w+):(\w+)'", (root / 'setup.py').read_text())
    assert entry_points == [('recorder', 'coto_bag.recorder_node', 'main'), ('replay', 'coto_bag.replay_node', 'main'),
                            ('live_view', 'coto_bag.live_view_node', 'main')]
    import importlib
    for _name, module, function in entry_points:
        assert callable(getattr(importlib.import_module(module), function))


def test_recording_session_counts_and_writes_its_sidecar(tmp_path):
    config = RecorderConfig(output=str(tmp_path / 'bag'), counts_file=str(tmp_path / 'counts.json'), qos_depth=7)
    session = RecordingSession(config)
    request = session.add_topic('/chatter', 'std_msgs/msg/String', [DISCOVERED_OFFER, QosProfileRecord(
        reliability='best_effort')])
    assert (request.reliability, request.depth) == ('best_effort', 7)
    for i in range(3):
        session.record('/chatter', serialization.serialize_message(String(data=str(i))), 10 + i, 9 + i)
    session.note_lost('/chatter', 2)
    session.flush()
    summary = session.close()
    assert session.close() is summary   # idempotent: a second signal cannot break the file
    sidecar = json.loads((tmp_path / 'counts.json').read_text())
    assert sidecar['message_counts'] == {'/chatter': 3} and sidecar['messages_lost'] == {'/chatter': 2}
    assert sidecar['bag_dir'] == str(tmp_path / 'bag') and sidecar['total_messages'] == 3
    assert 'recorded 3 messages on 1 topics' in summary.log_line() and '2 reported lost' in summary.log_line()

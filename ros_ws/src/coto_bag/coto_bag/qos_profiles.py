"""QoS profiles as rosbag2 stores them, and rosbag2's rules for choosing QoS when recording and replaying.

rosbag2 (Jazzy, bag metadata version 9) writes the QoS profiles offered by a topic's publishers into the MCAP
channel metadata key ``offered_qos_profiles`` as a YAML sequence, one mapping per publisher, with policies as
the strings of ``rmw/qos_string_conversions.h`` and durations as ``{sec, nsec}``:

    - history: keep_last
      depth: 10
      reliability: reliable
      durability: volatile
      deadline:
        sec: 9223372036
        nsec: 854775807
      ...

This module is pure Python (no rclpy): the nodes convert rclpy's ``QoSProfile`` to and from
:class:`QosProfileRecord` with the policy names, which are the lower-cased rclpy enum names.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Iterable, List, Mapping, Sequence

import yaml

# rmw's RMW_DURATION_INFINITE (INT64_MAX nanoseconds) and RMW_DURATION_UNSPECIFIED.
DURATION_INFINITE_NS = 0x7FFFFFFFFFFFFFFF
DURATION_UNSPECIFIED_NS = 0

# "Infinity" as Foxy-era RMW implementations reported it; rosbag2 maps these to infinite when reading.
_FOXY_INFINITE_SEC_NSEC = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF),
                           divmod(0x7FFFFFFFFFFFFFFF, 1_000_000_000)}

HISTORY_POLICIES = ('system_default', 'keep_last', 'keep_all', 'unknown')
RELIABILITY_POLICIES = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
DURABILITY_POLICIES = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
LIVELINESS_POLICIES = ('system_default', 'automatic', 'manual_by_topic', 'unknown', 'best_available')

# Metadata versions <= 8 stored the policies as the integers of the rmw enums, in this order.
_LEGACY_ENUMS = {
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available'),
    'liveliness': ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
                   'best_available'),
}


@dataclass(frozen=True)
class QosProfileRecord:
    """One QoS profile, with the policy names and units rosbag2 uses (durations in nanoseconds)."""

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = DURATION_UNSPECIFIED_NS
    lifespan_ns: int = DURATION_UNSPECIFIED_NS
    liveliness: str = 'system_default'
    liveliness_lease_duration_ns: int = DURATION_UNSPECIFIED_NS
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for field, allowed in (('history', HISTORY_POLICIES), ('reliability', RELIABILITY_POLICIES),
                               ('durability', DURABILITY_POLICIES), ('liveliness', LIVELINESS_POLICIES)):
            if getattr(self, field) not in allowed:
                raise ValueError(f'QoS {field} must be one of {allowed}, got {getattr(self, field)!r}')
        if self.depth < 0:
            raise ValueError(f'QoS depth must be >= 0, got {self.depth}')
        for field in ('deadline_ns', 'lifespan_ns', 'liveliness_lease_duration_ns'):
            if getattr(self, field) < 0:
                raise ValueError(f'QoS {field} must be >= 0, got {getattr(self, field)}')

    def to_rosbag2_dict(self) -> dict:
        """The mapping rosbag2 writes for this profile, keys in rosbag2's order."""
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': _duration_to_dict(self.deadline_ns),
            'lifespan': _duration_to_dict(self.lifespan_ns),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': _duration_to_dict(self.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_rosbag2_dict(cls, node: Mapping[str, Any]) -> 'QosProfileRecord':
        """Parse one profile as written by rosbag2 (policy names, or the integers of metadata <= 8)."""
        try:
            return cls(
                history=_policy_name('history', node['history']),
                depth=int(node['depth']),
                reliability=_policy_name('reliability', node['reliability']),
                durability=_policy_name('durability', node['durability']),
                deadline_ns=_duration_from_dict(node['deadline']),
                lifespan_ns=_duration_from_dict(node['lifespan']),
                liveliness=_policy_name('liveliness', node['liveliness']),
                liveliness_lease_duration_ns=_duration_from_dict(node['liveliness_lease_duration']),
                avoid_ros_namespace_conventions=bool(node.get('avoid_ros_namespace_conventions', False)),
            )
        except (KeyError, TypeError) as error:
            raise ValueError(f'not a rosbag2 QoS profile: {dict(node)!r} ({error})') from error


def _duration_to_dict(nanoseconds: int) -> dict:
    sec, nsec = divmod(int(nanoseconds), 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def _duration_from_dict(node: Mapping[str, Any]) -> int:
    sec, nsec = int(node['sec']), int(node['nsec'])
    if (sec, nsec) in _FOXY_INFINITE_SEC_NSEC:
        return DURATION_INFINITE_NS
    return min(sec * 1_000_000_000 + nsec, DURATION_INFINITE_NS)


def _policy_name(policy: str, value: Any) -> str:
    if isinstance(value, bool):
        raise ValueError(f'QoS {policy} must be a name or an rmw enum integer, got {value!r}')
    if isinstance(value, int):
        names = _LEGACY_ENUMS[policy]
        if not 0 <= value < len(names):
            raise ValueError(f'QoS {policy} enum value {value} is out of range')
        name = names[value]
        return 'manual_by_topic' if name == 'manual_by_node' else name
    return str(value)


class _YamlCppStyleDumper(yaml.SafeDumper):
    """Emit YAML the way yaml-cpp (rosbag2's emitter) lays it out: nested sequences indented under their key,
    empty strings as "", null as ~. Readers do not care; people diffing metadata.yaml files do."""

    def increase_indent(self, flow: bool = False, indentless: bool = False):  # noqa: D102
        return super().increase_indent(flow, False)


def _represent_str(dumper: yaml.SafeDumper, value: str):
    if value == '':
        return dumper.represent_scalar('tag:yaml.org,2002:str', '', style='"')
    return dumper.represent_str(value)


def _represent_none(dumper: yaml.SafeDumper, _value: None):
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


_YamlCppStyleDumper.add_representer(str, _represent_str)
_YamlCppStyleDumper.add_representer(type(None), _represent_none)


def dump_yaml(node: Any) -> str:
    """Serialise like ``YAML::Dump`` (block style, insertion order, no trailing newline)."""
    return yaml.dump(node, Dumper=_YamlCppStyleDumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True, width=1 << 16).rstrip('\n')


def serialize_offered_qos_profiles(profiles: Iterable[QosProfileRecord]) -> str:
    """The ``offered_qos_profiles`` channel metadata value rosbag2 writes (``[]`` when there is none)."""
    return dump_yaml([profile.to_rosbag2_dict() for profile in profiles])


def parse_offered_qos_profiles(text: str) -> List[QosProfileRecord]:
    """Parse an ``offered_qos_profiles`` value (empty text means no profiles, as in rosbag2)."""
    if not text.strip():
        return []
    try:
        node = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f'offered_qos_profiles is not YAML: {error}') from error
    if node is None:
        return []
    if not isinstance(node, list):
        raise ValueError(f'offered_qos_profiles must be a YAML sequence, got {type(node).__name__}')
    return [QosProfileRecord.from_rosbag2_dict(item) for item in node]


def adapt_request_to_offers(offers: Sequence[QosProfileRecord], depth: int) -> QosProfileRecord:
    """The subscription QoS rosbag2's recorder requests for a topic with these publishers.

    Reliable only if every publisher is reliable, transient-local only if every publisher is: a request never
    stricter than an offer, so every publisher matches. Deadline and liveliness stay unspecified (compatible
    with all offers); history is keep-last with the recorder's queue depth.
    """
    if depth < 1:
        raise ValueError(f'subscription depth must be >= 1, got {depth}')
    all_reliable = bool(offers) and all(p.reliability == 'reliable' for p in offers)
    all_transient_local = bool(offers) and all(p.durability == 'transient_local' for p in offers)
    return QosProfileRecord(
        history='keep_last', depth=depth,
        reliability='reliable' if all_reliable or not offers else 'best_effort',
        durability='transient_local' if all_transient_local else 'volatile',
    )


def incompatible_offers(request: QosProfileRecord, offers: Sequence[QosProfileRecord]) -> List[str]:
    """Why some of these publishers cannot deliver to a subscription with ``request`` (empty when all can)."""
    problems = []
    for offer in offers:
        if request.reliability == 'reliable' and offer.reliability == 'best_effort':
            problems.append('a publisher offers best_effort reliability but the subscription requests reliable')
        if request.durability == 'transient_local' and offer.durability == 'volatile':
            problems.append('a publisher offers volatile durability but the subscription requests transient_local')
    return problems


def adapt_offer_to_recorded_offers(recorded: Sequence[QosProfileRecord], depth: int) -> QosProfileRecord:
    """The publisher QoS rosbag2's player offers when replaying a topic recorded with these offers.

    If every recorded publisher agreed on the policies that affect compatibility (reliability, durability,
    deadline, liveliness), replay offers the same; otherwise the default profile (reliable, volatile). History
    never affects compatibility: replay uses keep-last with its own depth (recorded depths are usually unknown).
    """
    if depth < 1:
        raise ValueError(f'publisher depth must be >= 1, got {depth}')
    if not recorded:
        return QosProfileRecord(history='keep_last', depth=depth)
    first = recorded[0]

    def compatibility_key(profile: QosProfileRecord):
        return (profile.reliability, profile.durability, profile.deadline_ns, profile.liveliness,
                profile.liveliness_lease_duration_ns)

    if any(compatibility_key(p) != compatibility_key(first) for p in recorded[1:]):
        return QosProfileRecord(history='keep_last', depth=depth)
    # 'unknown' (what discovery reports for a policy it could not see) is not a valid request: fall back to
    # the default for that policy.
    reliability = first.reliability if first.reliability in ('reliable', 'best_effort') else 'reliable'
    durability = first.durability if first.durability in ('transient_local', 'volatile') else 'volatile'
    liveliness = first.liveliness if first.liveliness in ('automatic', 'manual_by_topic') else 'system_default'
    return dataclasses.replace(first, history='keep_last', depth=depth, reliability=reliability,
                               durability=durability, liveliness=liveliness)

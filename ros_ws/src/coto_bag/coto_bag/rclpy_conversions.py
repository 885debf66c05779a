"""Conversions between rclpy objects and the pure core's records (QoS profiles, type names, type hashes), and
the graph polling of the nodes that subscribe to whatever appears (the recorder, the live view).

Shared by the nodes; imports rclpy, so the core modules never import this one.
"""
from __future__ import annotations

import importlib
from typing import Callable, Iterable, Iterator, List, Tuple, Type

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import (QoSDurabilityPolicy, QoSHistoryPolicy, QoSLivelinessPolicy, QoSProfile,
                       QoSReliabilityPolicy)
from rclpy.topic_endpoint_info import TopicEndpointInfo

from coto_bag.message_definitions import split_type_name
from coto_bag.qos_profiles import DURATION_INFINITE_NS, QosProfileRecord


def qos_record_from_rclpy(profile: QoSProfile) -> QosProfileRecord:
    """rclpy's profile -> the record rosbag2 would write (policy names are the rmw strings = enum names)."""
    return QosProfileRecord(
        history=_policy_name(QoSHistoryPolicy, profile.history),
        depth=int(profile.depth),
        reliability=_policy_name(QoSReliabilityPolicy, profile.reliability),
        durability=_policy_name(QoSDurabilityPolicy, profile.durability),
        deadline_ns=_clamped_ns(profile.deadline),
        lifespan_ns=_clamped_ns(profile.lifespan),
        liveliness=_policy_name(QoSLivelinessPolicy, profile.liveliness),
        liveliness_lease_duration_ns=_clamped_ns(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def qos_profile_from_record(record: QosProfileRecord) -> QoSProfile:
    """A profile rclpy can create an endpoint with. 'unknown' (what discovery reports for policies it cannot
    see, e.g. a remote publisher's history) is not requestable: it becomes the system default."""

    def policy(enum, name: str):
        return enum.SYSTEM_DEFAULT if name == 'unknown' else enum[name.upper()]

    history = policy(QoSHistoryPolicy, record.history)
    return QoSProfile(
        history=history,
        depth=max(1, record.depth) if history == QoSHistoryPolicy.KEEP_LAST else record.depth,
        reliability=policy(QoSReliabilityPolicy, record.reliability),
        durability=policy(QoSDurabilityPolicy, record.durability),
        deadline=Duration(nanoseconds=record.deadline_ns),
        lifespan=Duration(nanoseconds=record.lifespan_ns),
        liveliness=policy(QoSLivelinessPolicy, record.liveliness),
        liveliness_lease_duration=Duration(nanoseconds=record.liveliness_lease_duration_ns),
        avoid_ros_namespace_conventions=record.avoid_ros_namespace_conventions,
    )


def _policy_name(enum, value) -> str:
    """The rmw string of a policy; 'unknown' for a value this rclpy does not know (e.g. a deprecated one)."""
    try:
        name = enum(value).name.lower()
    except ValueError:
        return 'unknown'
    return name if name in _RECORDABLE_NAMES else 'unknown'


_RECORDABLE_NAMES = {'system_default', 'keep_last', 'keep_all', 'reliable', 'best_effort', 'best_available',
                     'transient_local', 'volatile', 'automatic', 'manual_by_topic', 'unknown'}


def _clamped_ns(duration: Duration) -> int:
    return min(max(int(duration.nanoseconds), 0), DURATION_INFINITE_NS)


def import_message_type(type_name: str) -> Type:
    """``pkg/msg/Type`` -> the generated Python class. Raises ImportError/ValueError when not available."""
    package, namespace, name = split_type_name(type_name)
    module = importlib.import_module(f'{package}.{namespace}')
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError(f'{package}.{namespace} has no type {name}') from None


def common_type_hash(type_hashes: Iterable[object]) -> str:
    """The ``RIHS01_...`` hash all publishers agree on, '' when none is known or they conflict (as rosbag2)."""
    known = {str(h) for h in type_hashes if getattr(h, 'version', 0) > 0}
    known.discard('INVALID')
    return known.pop() if len(known) == 1 else ''


def published_topics(node: Node, wanted: Callable[[str], bool]
                     ) -> Iterator[Tuple[str, List[str], List[TopicEndpointInfo]]]:
    """The topics of the graph ``node`` sees that ``wanted(name)`` (not subscribed yet, selected) and that have a
    publisher: (name, types, publishers). A topic with only subscribers so far is left for a later poll, so that
    its first publisher's QoS decides the subscription's (see :func:`qos_offers`)."""
    for name, types in node.get_topic_names_and_types():
        if not wanted(name):
            continue
        publishers = node.get_publishers_info_by_topic(name)
        if publishers:
            yield name, types, publishers


def qos_offers(publishers: Iterable[TopicEndpointInfo]) -> List[QosProfileRecord]:
    """What ``publishers`` offer, as records: what a subscription's QoS is adapted to."""
    return [qos_record_from_rclpy(info.qos_profile) for info in publishers]

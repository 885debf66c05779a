"""Whether a message published now would reach anyone: one rule for every coto node.

A message on a *volatile* topic reaches only the subscribers matched when it is published; one published while
nobody subscribes is lost. Building and publishing it anyway costs CPU, and in a lock-step graph that CPU is what
the step's other nodes are waiting for (the sim's odometry, tf and observations, the planner's path, the arbiter's
markers). A *transient-local* (latched) topic is different: its last message is kept for a subscriber that comes
later, so it is always published.
"""
from __future__ import annotations

from typing import Any

__all__ = ['reaches_anyone']


def reaches_anyone(publisher: Any) -> bool:
    """Whether a message published on ``publisher`` (an rclpy Publisher) now would reach anyone: always for a
    transient-local topic (a later subscriber gets the last message), else only while someone subscribes."""
    from rclpy.qos import DurabilityPolicy
    return (publisher.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
            or publisher.get_subscription_count() > 0)

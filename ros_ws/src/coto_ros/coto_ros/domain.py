"""A ROS domain of our own on this machine: one no running DDS participant uses (pure: sockets only, no rclpy).

Processes in one ``ROS_DOMAIN_ID`` hear each other: a test's or a demo's nodes in the domain of a user's
training graph would feed its learner and step its sims (seen: a 100k-step graph run whose learner got another
graph's transitions, found by ``coto training-audit``). A Fast DDS participant binds the unicast discovery port
``7400 + 250 d + 10 + 2 i`` (domain d, participant index i; the RTPS well-known port mapping), so a domain with
one of its first ones taken is in use.

    python -m coto_ros.domain          # prints a free domain in 1..100 (0 is everyone's default)

(``scripts/demo.sh`` takes one when ``ROS_DOMAIN_ID`` is not set; the test session's ``conftest.py`` too.)
"""
from __future__ import annotations

import os
import socket
import sys

#: Domains handed out: 1..100 (Fast DDS on Linux accepts 0..101; 0 is the default everyone else is in).
FIRST_DOMAIN, LAST_DOMAIN = 1, 100
#: How many participant indices to probe per domain.
PROBED_PARTICIPANTS = 4


def discovery_port(domain: int, participant: int) -> int:
    """The unicast metatraffic (discovery) port of participant ``participant`` in ``domain``."""
    return 7400 + 250 * domain + 10 + 2 * participant


def domain_in_use(domain: int) -> bool:
    """True when a DDS participant on this machine holds one of ``domain``'s first discovery ports."""
    for participant in range(PROBED_PARTICIPANTS):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(('0.0.0.0', discovery_port(domain, participant)))
            except OSError:
                return True
    return False


def free_domain(start: int = 0) -> int:
    """The first domain in 1..100, from ``start`` on (cyclically), that nobody here uses; ``start``'s own when
    every one is taken (then nothing better exists)."""
    count = LAST_DOMAIN - FIRST_DOMAIN + 1
    candidates = [FIRST_DOMAIN + (start + k) % count for k in range(count)]
    return next((domain for domain in candidates if not domain_in_use(domain)), candidates[0])


def main() -> int:
    print(free_domain(os.getpid()))
    return 0


if __name__ == '__main__':
    sys.exit(main())

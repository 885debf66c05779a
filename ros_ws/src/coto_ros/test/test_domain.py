"""coto_ros.domain: a domain in use is one whose discovery port a participant holds; a free one is never it."""
from __future__ import annotations

import socket
import subprocess
import sys

from coto_ros.domain import FIRST_DOMAIN, LAST_DOMAIN, discovery_port, domain_in_use, free_domain


def test_a_held_discovery_port_marks_its_domain_in_use_and_free_domain_skips_it():
    start = next(d for d in range(40, 90) if not domain_in_use(d) and not domain_in_use(d + 1))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(('0.0.0.0', discovery_port(start, 1)))    # as a second participant of that domain would
        assert domain_in_use(start)
        assert free_domain(start - FIRST_DOMAIN) == start + 1
    assert not domain_in_use(start) and free_domain(start - FIRST_DOMAIN) == start


def test_free_domain_stays_in_range_and_the_module_prints_one():
    assert all(FIRST_DOMAIN <= free_domain(start) <= LAST_DOMAIN for start in (0, 99, 12345, -7))
    printed = subprocess.run([sys.executable, '-m', 'coto_ros.domain'], capture_output=True, text=True, check=True)
    assert FIRST_DOMAIN <= int(printed.stdout) <= LAST_DOMAIN

"""The two test tiers are declared where they are true: a module whose tests start ROS nodes (rclpy in this
process, node processes, a launched graph) says ``pytestmark = pytest.mark.graph``, so `make check` (``-m unit``)
never starts a node and `make test` runs the graph tests one at a time; and a module that declares ``graph``
does start nodes (a pure module there would be kept out of the parallel tier for nothing)."""
from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'scripts'))
from test_durations import DECLARES_GRAPH  # noqa: E402  (the one pattern that names a module's tier)
#: What starting a node looks like in a test module's source.
STARTS_NODES = re.compile(r"rclpy\.init\(|importorskip\('rclpy'\)|from (graph_harness|test_graph_support) import"
                          r"|BackgroundNode\(|NodeProcess\(|run_graph\(")
#: Modules that match STARTS_NODES in text only: what they start has no DDS (a fake `ros2` on PATH; `coto train`;
#: a sleeping process that tests the process handling).
NO_NODES = {'tests/test_security_localhost.py', 'tests/test_crash_training.py', 'ros_ws/src/coto_ros/test/test_processes.py'}


def _test_modules() -> list[Path]:
    return sorted(p for p in [*REPO.glob('tests/test_*.py'), *REPO.glob('ros_ws/src/*/test/test_*.py')])


@pytest.mark.parametrize('path', _test_modules(), ids=lambda p: str(p.relative_to(REPO)))
def test_a_module_that_starts_nodes_declares_the_graph_tier(path):
    text = path.read_text()
    name = str(path.relative_to(REPO))
    if name in NO_NODES or name == 'tests/test_test_tiers.py':
        assert not DECLARES_GRAPH.search(text), f'{name} starts no node: it belongs to the unit tier'
        return
    starts = bool(STARTS_NODES.search(text))
    declared = bool(DECLARES_GRAPH.search(text))
    if starts:
        assert declared, f'{name} starts ROS nodes: declare pytestmark = pytest.mark.graph'
    elif declared:
        assert 'graph' in text, name   # declared but nothing found: say so if the pattern misses a new harness
        pytest.fail(f'{name} declares the graph tier but starts no node that {STARTS_NODES.pattern} recognises')

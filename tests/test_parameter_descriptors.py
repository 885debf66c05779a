"""What every node declares - each parameter's name, default, type, description, range, choices and whether it
is read-only, as ``ros2 param describe`` shows them - is what ``tests/data/parameter_descriptors.json`` holds.

The file was written from the nodes before they moved onto ``coto_ros.parameters.declare_config``; its git
history is the record of what the move changed (the choices of ``env.goal_region``, ``env.action_out_of_range``
and four ``ppo.*`` strings moved into ``additional_constraints``, nothing else). A deliberate change to a
parameter rewrites it: ``python tests/parameter_descriptors.py``.
"""
from __future__ import annotations

import json

import pytest

pytest.importorskip('rclpy')

from parameter_descriptors import DATA, describe_all  # noqa: E402

pytestmark = pytest.mark.graph


@pytest.mark.slow
def test_every_node_declares_the_recorded_parameters():
    recorded = json.loads(DATA.read_text())
    declared = json.loads(json.dumps(describe_all()))      # the same JSON types as the file (tuples as lists)
    assert sorted(declared) == sorted(recorded)
    for node in recorded:
        assert sorted(declared[node]) == sorted(recorded[node]), f'{node}: other parameter names'
        differ = {name: {key: (recorded[node][name][key], declared[node][name][key])
                         for key in recorded[node][name] if recorded[node][name][key] != declared[node][name][key]}
                  for name in recorded[node] if declared[node][name] != recorded[node][name]}
        assert differ == {}, f'{node}: (recorded, declared) differ: {differ}'

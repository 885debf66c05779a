"""What ``ros2 param describe`` and ``ros2 param get`` would show for every parameter of every coto node, built
in this process: the check that moving the nodes onto one configuration mechanism changed no name, default,
range or description (``tests/data/parameter_descriptors.json`` holds them; ``python tests/parameter_descriptors.py``
rewrites it)."""
from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

DATA = Path(__file__).resolve().parent / 'data' / 'parameter_descriptors.json'
#: A policy file for the continuation node, which needs one to start (its policy_file is per run, not described).
POLICY = Path(__file__).resolve().parents[1] / 'results' / 'ppo' / 'policy.pt'
#: Parameters rclpy declares on every node by itself.
BUILT_IN = {'use_sim_time', 'start_type_description_service'}


def _makers():
    from coto_arbiter.arbiter_node import ArbiterNode
    from coto_arbiter.continuation_node import ContinuationNode
    from coto_bag.live_view_node import LiveViewNode
    from coto_bag.recorder_node import RecorderNode
    from coto_learner.learner_node import LearnerNode
    from coto_planner.planner_node import PlannerNode
    from coto_sim.sim_node import SimNode
    return {'arbiter': ArbiterNode, 'continuation': ContinuationNode, 'learner': LearnerNode, 'live_view': LiveViewNode, 'planner': PlannerNode,
            'recorder': RecorderNode, 'sim': SimNode}


def _plain(value):
    return list(value) if isinstance(value, (list, tuple)) or hasattr(value, 'tolist') else value


def describe(node, ordered: bool = False) -> dict[str, dict]:
    """name -> the parameter's value and descriptor fields, as ``ros2 param describe`` reports them (sorted by
    name, or with ``ordered`` in the order the node declared them)."""
    described = {}
    for name in (list(node._parameters) if ordered else sorted(node._parameters)):
        if name in BUILT_IN:
            continue
        descriptor = node.describe_parameter(name)
        described[name] = {
            'value': _plain(node.get_parameter(name).value),
            'type': descriptor.type,
            'description': descriptor.description,
            'additional_constraints': descriptor.additional_constraints,
            'read_only': descriptor.read_only,
            'integer_range': [[r.from_value, r.to_value, r.step] for r in descriptor.integer_range],
            'floating_point_range': [[r.from_value, r.to_value, r.step] for r in descriptor.floating_point_range],
        }
    return described


def describe_all(ordered: bool = False) -> dict[str, dict]:
    import rclpy
    described = {}
    with tempfile.TemporaryDirectory() as scratch:
        for name, make in _makers().items():
            per_run = {'recorder': ['-p', f'output:={Path(scratch) / "describe.mcap"}'],
                       'live_view': ['-p', 'port:=0'],
                       'continuation': ['-p', f'policy_file:={POLICY}']}.get(name, [])
            context = rclpy.Context()
            rclpy.init(context=context, args=['--ros-args', *per_run])
            try:
                node = make(context=context)
                try:
                    described[name] = describe(node, ordered)
                finally:
                    node.destroy_node()
            finally:
                rclpy.try_shutdown(context=context)
    for name in ('recorder', 'live_view', 'continuation'):      # the per-run values given above, not defaults
        described[name].pop({'recorder': 'output', 'live_view': 'port', 'continuation': 'policy_file'}[name])
    return described


if __name__ == '__main__':
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else DATA
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(describe_all(), indent=1, sort_keys=True) + '\n')
    print(f'wrote {out}')

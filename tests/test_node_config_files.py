"""Every node ships a params file, ``ros_ws/src/<package>/config/<node>.yaml``, that it loads as it is: no name
the node does not have, every parameter the node declares listed, every value the node's own default (the file
documents the defaults; a change to a default must change the file too)."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')

from coto_ros.node_main import unknown_parameters  # noqa: E402

pytestmark = pytest.mark.graph

SRC = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src'
#: Parameters rclpy declares on every node by itself.
BUILT_IN = {'use_sim_time', 'start_type_description_service'}


def _sim(**kw):
    from coto_sim.sim_node import SimNode
    return SimNode(**kw)


def _planner(**kw):
    from coto_planner.planner_node import PlannerNode
    return PlannerNode(**kw)


def _learner(**kw):
    from coto_learner.learner_node import LearnerNode
    return LearnerNode(**kw)


def _arbiter(**kw):
    from coto_arbiter.arbiter_node import ArbiterNode
    return ArbiterNode(**kw)


def _continuation(**kw):
    from coto_arbiter.continuation_node import ContinuationNode
    return ContinuationNode(**kw)


def _live_view(**kw):
    from coto_bag.live_view_node import LiveViewNode
    return LiveViewNode(**kw)


def _recorder(**kw):
    from coto_bag.recorder_node import RecorderNode
    return RecorderNode(**kw)


NODES = {
    'sim': (SRC / 'coto_sim' / 'config' / 'sim.yaml', _sim),
    'planner': (SRC / 'coto_planner' / 'config' / 'planner.yaml', _planner),
    'learner': (SRC / 'coto_learner' / 'config' / 'learner.yaml', _learner),
    'arbiter': (SRC / 'coto_arbiter' / 'config' / 'arbiter.yaml', _arbiter),
    'continuation': (SRC / 'coto_arbiter' / 'config' / 'continuation.yaml', _continuation),
    'recorder': (SRC / 'coto_bag' / 'config' / 'recorder.yaml', _recorder),
    'live_view': (SRC / 'coto_bag' / 'config' / 'live_view.yaml', _live_view),
}


#: Parameters whose shipped value is a placeholder the test must replace (the recorder opens its output file, the
#: continuation node loads its policy file).
PER_RUN = {'output', 'port', 'policy_file'}
POLICY = SRC.parents[1] / 'results' / 'ppo' / 'policy.pt'


def _parameters(make, args, tmp_path):
    context = rclpy.Context()
    per_run = ['-p', f'output:={tmp_path / "test.mcap"}'] if make is _recorder else []
    per_run += ['-p', 'port:=0'] if make is _live_view else []       # two servers in one test: any free port
    per_run += ['-p', f'policy_file:={POLICY}'] if make is _continuation else []
    rclpy.init(context=context, args=[*(args or ['--ros-args']), *per_run])
    try:
        node = make(context=context)
        try:
            values = {name: node.get_parameter(name).value for name in node._parameters
                      if name not in BUILT_IN | PER_RUN}
            return values, unknown_parameters(node)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return list(a) == list(b) if isinstance(a, (list, tuple)) or hasattr(a, 'tolist') else a == b


@pytest.mark.parametrize('name', sorted(NODES))
def test_the_shipped_params_file_loads_into_its_node_and_states_its_defaults(name, tmp_path):
    path, make = NODES[name]
    assert path.is_file(), f'{path} is missing'
    defaults, _ = _parameters(make, None, tmp_path / 'defaults')
    loaded, unknown = _parameters(make, ['--ros-args', '--params-file', str(path)], tmp_path / 'file')
    assert unknown == [], f'{path.name} names parameters the {name} node does not have: {unknown}'
    text = path.read_text()
    missing = sorted(key for key in defaults if f'{key.rsplit(".", 1)[-1]}:' not in text)
    assert missing == [], f'{path.name} does not list {missing}'
    differ = {key: (loaded[key], defaults[key]) for key in defaults if not _same(loaded[key], defaults[key])}
    assert differ == {}, f'{path.name} differs from the node defaults (file, default): {differ}'

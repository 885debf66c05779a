"""launch/graph.launch.py (for `ros2 launch` on a full ROS 2 install) starts what scripts/launch_graph.sh starts:
the same plan, node for node. `launch` and `launch_ros` have no wheels, so where they are missing the test puts
small stand-ins of the four names the file uses in their place and reads what the file asked them for."""
from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1]
LAUNCH_FILE = PACKAGE / 'launch' / 'graph.launch.py'


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


def _stand_ins() -> dict[str, types.ModuleType]:
    modules = {name: types.ModuleType(name) for name in
               ('launch', 'launch.actions', 'launch.substitutions', 'launch_ros', 'launch_ros.actions')}
    modules['launch'].LaunchDescription = _Recorded
    modules['launch.actions'].DeclareLaunchArgument = _Recorded
    modules['launch.actions'].OpaqueFunction = _Recorded
    modules['launch.substitutions'].LaunchConfiguration = _LaunchConfiguration
    modules['launch_ros.actions'].Node = _Recorded
    return modules


@pytest.fixture
def launch_file(monkeypatch):
    try:
        import launch_ros.actions  # noqa: F401 - a full ROS 2 install: the real ones
        real = True
    except ImportError:
        real = False
        for name, module in _stand_ins().items():
            monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('graph_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, real


@pytest.mark.parametrize('config', sorted(p.name for p in (PACKAGE / 'config').glob('graph*.yaml')))
def test_the_launch_file_starts_the_launchers_plan(launch_file, config, tmp_path):
    module, real = launch_file
    if real:
        pytest.skip('a full ROS 2 install: `ros2 launch` itself is the check')
    from coto_bringup.graph import load, plan

    context = {'config': str(PACKAGE / 'config' / config), 'repo_root': str(tmp_path), 'params_dir': str(tmp_path / 'a'),
               'real_time': '', 'groups': '2', 'episodes': '', 'policy_file': '', 'record_dir': ''}
    nodes = module.graph_nodes(context)
    graph, parameters = load(PACKAGE / 'config' / config, {'groups': 2})
    expected = plan(graph, parameters, tmp_path / 'b', tmp_path.resolve())
    assert len(nodes) == len(expected) > 0
    for node, process in zip(nodes, expected):
        got = node.kwargs
        assert (got['package'], got['executable'], got['namespace']) == \
            (process.package, process.executable, process.namespace)
        assert Path(got['parameters'][0]).name == process.params_file.name and got['parameters'][1] == process.parameters
        assert Path(got['parameters'][0]).read_text() == process.params_file.read_text()
        assert dict(got['remappings']) == process.remaps
    description = module.generate_launch_description()
    declared = {action.args[0] for action in description.args[0] if action.args}
    assert {'config', 'groups', 'episodes', 'real_time'} <= declared

"""Every params file shipped in ``ros_ws/src/*/config/`` loads into the configuration dataclasses of the nodes it
configures, without starting one: no name a node does not have (each named with the closest valid one), no value
its dataclass refuses. And every node ships ``config/<node>.yaml``. (``test_node_config_files`` then loads the
single-node files into real nodes and compares them with the defaults.)"""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

pytest.importorskip('rclpy')

from coto_config.options import check_value, flatten_parameters, option_fields, refuse_unknown_names  # noqa: E402

pytestmark = pytest.mark.graph

SRC = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src'
#: Parameters rclpy declares on every node by itself (a params file may set them).
BUILT_IN = {'use_sim_time', 'start_type_description_service'}
#: Keys of a params file that are no node (launch_graph.sh's own settings).
NOT_NODES = {'graph'}


def node_configs() -> dict[str, list[tuple[str, type]]]:
    """node name -> its configuration dataclasses, each with the prefix of its parameters."""
    from coto_arbiter.arbiter_node import ArbiterNodeConfig
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.continuation_node import ContinuationNodeConfig
    from coto_bag.live_view_node import LiveViewConfig
    from coto_bag.recording import RecorderConfig
    from coto_learner.config import PPOConfig
    from coto_learner.learner_node import LearnerNodeConfig
    from coto_planner.config import PlannerConfig
    from coto_planner.planner_node import PlannerNodeConfig
    from coto_sim.car_flag_run import CarFlagRunConfig
    from coto_sim.sim_node import SimNodeConfig
    return {'sim': [('', SimNodeConfig), ('env.', CarFlagRunConfig)],
            'planner': [('', PlannerNodeConfig), ('', PlannerConfig)],
            'learner': [('', LearnerNodeConfig), ('ppo.', PPOConfig)],
            'arbiter': [('', ArbitrationConfig), ('', ArbiterNodeConfig)],
            'continuation': [('', ContinuationNodeConfig), ('', PlannerConfig), ('env.', CarFlagRunConfig)],
            'recorder': [('', RecorderConfig)],
            'live_view': [('', LiveViewConfig)]}


def load_into_configs(node: str, parameters: dict) -> list:
    """The configurations ``parameters`` (one node's ros__parameters) give ``node``; ValueError naming what is
    wrong, as the node itself would refuse it."""
    flat = flatten_parameters(parameters)
    groups = node_configs()[node]
    known = {prefix + spec.name for prefix, config_class in groups for spec in option_fields(config_class)}
    refuse_unknown_names(f'node {node!r}', set(flat) - BUILT_IN, known)
    configs = []
    for prefix, config_class in groups:
        values = {spec.name: check_value(config_class.__name__, spec, flat[prefix + spec.name])
                  for spec in option_fields(config_class) if prefix + spec.name in flat}
        configs.append(config_class(**values))
    return configs


def shipped_sections() -> list[tuple[str, str]]:
    """(params file relative to ros_ws/src, node) for every node section of every shipped params file."""
    sections = []
    for path in sorted(SRC.glob('*/config/*.yaml')):
        document = yaml.safe_load(path.read_text()) or {}
        for key in document:
            if key in NOT_NODES:
                continue
            node = path.stem if key == '/**' else key.strip('/')
            sections.append((str(path.relative_to(SRC)), node))
    return sections


def test_every_node_ships_its_params_file():
    packages = {'sim': 'coto_sim', 'planner': 'coto_planner', 'learner': 'coto_learner',
                'arbiter': 'coto_arbiter', 'continuation': 'coto_arbiter', 'recorder': 'coto_bag', 'live_view': 'coto_bag'}
    assert set(packages) == set(node_configs())
    missing = [f'{package}/config/{node}.yaml' for node, package in packages.items()
               if not (SRC / package / 'config' / f'{node}.yaml').is_file()]
    assert missing == []


@pytest.mark.parametrize(('relative_path', 'node'), shipped_sections())
def test_a_shipped_params_file_loads_into_its_nodes_configs(relative_path, node):
    document = yaml.safe_load((SRC / relative_path).read_text())
    section = document['/**' if '/**' in document else node]
    assert node in node_configs(), f'{relative_path} configures {node!r}, which is no coto node'
    assert set(section) == {'ros__parameters'}, f'{relative_path}: {node} has keys beside ros__parameters'
    configs = load_into_configs(node, section['ros__parameters'] or {})
    assert len(configs) == len(node_configs()[node])


def test_a_misspelt_name_or_a_bad_value_is_refused_by_name():
    with pytest.raises(ValueError, match=r"node 'arbiter' has no parameter 'planer_timeout' "
                                         r"\(did you mean 'planner_timeout_s'\?\)"):
        load_into_configs('arbiter', {'planer_timeout': 0.05})
    with pytest.raises(ValueError, match=r"node 'sim' has no parameter 'env\.physics_dtt' "
                                         r"\(did you mean 'env\.physics_dt'\?\)"):
        load_into_configs('sim', {'env': {'physics_dtt': 0.01}})
    with pytest.raises(ValueError, match=r'CarFlagRunConfig\.physics_dt must be in \[0\.001, 0\.05\]'):
        load_into_configs('sim', {'env': {'physics_dt': 0.5}})
    with pytest.raises(ValueError, match=r"PPOConfig\.bc_loss must be one of mode_mse, nll, got 'mse'"):
        load_into_configs('learner', {'ppo': {'bc_loss': 'mse'}})


@pytest.mark.parametrize('module', ['coto_bag.recorder_node', 'coto_bag.live_view_node'])
@pytest.mark.parametrize('content', ['recorder: [ros__parameters:\n  x: {\n', None])     # malformed; no such file
def test_a_bad_params_file_is_one_line_and_exit_2_for_the_bag_nodes_too(tmp_path, module, content):
    """The recorder runs run_node with its own signal handling (a flag, so that it can finalise its file): its
    params-file errors are one line and exit 2 like every other node's, not rcl's traceback."""
    import subprocess
    import sys
    params = tmp_path / 'params.yaml'
    if content is not None:
        params.write_text(content)
    result = subprocess.run([sys.executable, '-m', module, '--ros-args', '--params-file', str(params)],
                            capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    program = module.rsplit('.', 1)[-1].removesuffix('_node')
    ours = [line for line in result.stderr.splitlines() if line.startswith(f'{program}: invalid configuration: ')]
    assert len(ours) == 1 and "Couldn't parse params file" in ours[0], result.stderr
    assert 'Traceback' not in result.stderr

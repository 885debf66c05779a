"""The coto graph with `ros2 launch`, on a full ROS 2 Jazzy install:

    ros2 launch coto_bringup graph.launch.py                                  # the main job (config/graph.yaml)
    ros2 launch coto_bringup graph.launch.py config:=$(ros2 pkg prefix coto_bringup)/share/coto_bringup/config/graph-paper.yaml
    ros2 launch coto_bringup graph.launch.py groups:=2 episodes:=5 real_time:=true

The processes are the ones ``scripts/launch_graph.sh`` starts, from the same plan (``coto_bringup.graph.plan``): the
same nodes, namespaces, parameter files, parameters and remappings (a test holds the two equal). Relative paths in
a configuration (the policy file, the record directory) start at ``repo_root`` (default: the current directory).
The launcher script adds what `launch` has no word for: the recorder stopped last, and a start that waits for
each node's services.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

#: Launch arguments -> the graph section's keys they override ('' keeps the configuration's value).
OVERRIDES = {'groups': int, 'episodes': int, 'policy_file': str, 'record_dir': str}


def _default_config() -> str:
    try:
        from ament_index_python.packages import get_package_share_directory
        return str(Path(get_package_share_directory('coto_bringup')) / 'config' / 'graph.yaml')
    except Exception:  # noqa: BLE001 - not installed: the source tree's
        return str(Path(__file__).resolve().parents[1] / 'config' / 'graph.yaml')


def graph_nodes(context, *args, **kwargs) -> list:
    """The Node actions of the configuration named by the launch arguments (coto_bringup.graph.plan)."""
    from coto_bringup.graph import load, plan

    value = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    overrides = {key: kind(value(key)) for key, kind in OVERRIDES.items() if value(key) != ''}
    if value('real_time') != '':
        overrides['lock_step'] = value('real_time').lower() not in ('true', '1', 'yes')
    graph, node_parameters = load(Path(value('config')), overrides)
    params_dir = Path(value('params_dir') or tempfile.mkdtemp(prefix='coto-launch-params-'))
    return [Node(package=process.package, executable=process.executable, namespace=process.namespace,
                 parameters=[str(process.params_file), dict(process.parameters)],
                 remappings=list(process.remaps.items()), output='screen')
            for process in plan(graph, node_parameters, params_dir, Path(value('repo_root')).resolve())]


def generate_launch_description() -> LaunchDescription:
    arguments = [DeclareLaunchArgument('config', default_value=_default_config(),
                                       description='graph configuration (coto_bringup/config/*.yaml)'),
                 DeclareLaunchArgument('repo_root', default_value='.',
                                       description='where relative paths of the configuration start'),
                 DeclareLaunchArgument('params_dir', default_value='',
                                       description='where the per-node parameter files go (default: a new temp dir)'),
                 DeclareLaunchArgument('real_time', default_value='',
                                       description='true: 20 Hz real time; false: lock-step (default: the config)')]
    arguments += [DeclareLaunchArgument(key, default_value='', description=f'graph.{key} (default: the config)')
                  for key in OVERRIDES]
    return LaunchDescription([*arguments, OpaqueFunction(function=graph_nodes)])

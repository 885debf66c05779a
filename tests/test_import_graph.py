"""The architecture, checked: the cores never import rclpy (or the ROS plumbing), and no package imports one
above it. Read from the source (ast), so it fails on the commit that breaks it, whatever the tests import.

Layers, bottom up: coto_config (the one configuration path, pure, imports no other coto package) < coto_ros
(plumbing) < coto_sim < coto_planner, coto_learner (not each other) < coto_arbiter < coto_bag < coto_cli. ROS is
for the nodes: ``*_node.py``, coto_ros, and coto_bag's message conversions. The exception is
``coto_ros.processes``, the argv of a node and its process (the graph's plan builds its command lines with it):
pure Python, checked here to stay free of rclpy.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src'
LAYER = {'coto_config': -1, 'coto_ros': 0, 'coto_sim': 1, 'coto_planner': 2, 'coto_learner': 2, 'coto_arbiter': 3, 'coto_bag': 4,
         'coto_cli': 5, 'coto_bringup': 5}
#: Modules that are ROS-side although their name does not end in _node.py.
ROS_MODULES = {'coto_bag/rclpy_conversions.py'}
ROS_IMPORTS = ('rclpy', 'coto_ros')
#: Modules of coto_ros that are pure Python, which the cores may import.
PURE_ROS_MODULES = {'coto_ros.processes'}


def imports(path: Path) -> set[str]:
    """The top-level packages ``path`` imports (a pure coto_ros module does not count as coto_ros)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return {name.split('.')[0] for name in names if name not in PURE_ROS_MODULES}


def modules(package: str) -> list[Path]:
    return sorted((SRC / package / package).rglob('*.py'))


def is_ros_side(package: str, path: Path) -> bool:
    return package == 'coto_ros' or path.name.endswith('_node.py') or \
        f'{package}/{path.relative_to(SRC / package / package)}' in ROS_MODULES


@pytest.mark.parametrize('package', sorted(LAYER))
def test_cores_never_import_ros(package):
    offenders = [f'{path.relative_to(SRC)} imports {sorted(imports(path) & set(ROS_IMPORTS))}'
                 for path in modules(package) if not is_ros_side(package, path) and imports(path) & set(ROS_IMPORTS)]
    assert offenders == []


@pytest.mark.parametrize('package', sorted(LAYER))
def test_no_package_imports_one_above_it(package):
    offenders = [f'{path.relative_to(SRC)} imports {other}' for path in modules(package)
                 for other in sorted((imports(path) & set(LAYER)) - {package})
                 if LAYER[other] >= LAYER[package]]
    assert offenders == []


def test_the_pure_coto_ros_modules_import_no_ros():
    for module in sorted(PURE_ROS_MODULES):
        path = SRC / 'coto_ros' / (module.replace('.', '/') + '.py')
        assert not imports(path) & {'rclpy', 'rcl_interfaces'} and 'coto_ros' not in imports(path), path


def test_every_package_is_placed():
    packages = {path.parent.name for path in SRC.glob('coto_*/setup.py')}
    assert packages == set(LAYER), packages ^ set(LAYER)
    assert all(modules(package) for package in LAYER)        # the checks above read real files
    assert 'rclpy' in imports(SRC / 'coto_sim' / 'coto_sim' / 'sim_node.py')   # ... and see their imports


def test_the_configuration_package_imports_no_ros_and_no_other_coto_package():
    offenders = [f'{path.relative_to(SRC)} imports {sorted(found)}' for path in modules('coto_config')
                 for found in [imports(path) & ({'rclpy', 'rcl_interfaces'} | set(LAYER) - {'coto_config'})] if found]
    assert offenders == []

"""The container files name only real things: executables of our packages, files that exist.

No Docker engine runs on the development machines, so this is what keeps docker/ honest.
"""
import ast
import re
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
DOCKER = REPO / 'docker'


def package_executables() -> dict[str, set[str]]:
    """Console scripts of every ament_python package, read from its setup.py."""
    found = {}
    for setup_py in (REPO / 'ros_ws' / 'src').glob('*/setup.py'):
        tree = ast.parse(setup_py.read_text())
        scripts = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                match = re.fullmatch(r'\s*([\w-]+)\s*=\s*[\w.]+:\w+\s*', node.value)
                if match:
                    scripts.add(match.group(1))
        found[setup_py.parent.name] = scripts
    return found


def compose():
    return yaml.safe_load((DOCKER / 'compose.yaml').read_text())


def test_every_compose_command_runs_a_real_executable_of_ours():
    executables = package_executables()
    services = compose()['services']
    assert {'sim', 'planner', 'learner', 'arbiter', 'recorder'} <= set(services)
    for name, service in services.items():
        command = service['command']
        assert command[:2] == ['ros2', 'run'], name
        package, executable = command[2], command[3]
        assert package in executables, f'{name}: no package {package}'
        assert executable in executables[package], f'{name}: {package} has no executable {executable}'


def test_every_mounted_file_exists_and_parses():
    anchor = compose()['x-coto']
    for volume in anchor['volumes']:
        source = volume.split(':')[0]
        path = (DOCKER / source).resolve()
        if source.endswith('.yaml'):
            assert path.is_file(), f'mounted config {source} does not exist'
            parameters = yaml.safe_load(path.read_text())
            for node, section in parameters.items():
                assert 'ros__parameters' in section, f'{source}: {node} is not a ROS parameter section'


def test_dockerfile_copies_and_runs_what_exists():
    text = (DOCKER / 'Dockerfile').read_text()
    assert text.startswith('#') and 'FROM ros:jazzy' in text
    for source in re.findall(r'^COPY\s+(\S+)\s+\S+', text, flags=re.MULTILINE):
        assert (REPO / source).exists(), f'COPY {source}: no such path'
    cmd = re.search(r'^CMD\s+(\[.*\])', text, flags=re.MULTILINE)
    package, executable = ast.literal_eval(cmd.group(1))[2:4]
    assert executable in package_executables()[package]
    assert (DOCKER / 'entrypoint.sh').stat().st_mode & 0o111, 'entrypoint.sh must be executable'
    assert 'torch==2.13.0' in text  # pinned: a bare torch would be a multi-GB CUDA build

"""The container files name only real things: executables of our packages, files that exist.

No Docker engine runs on the development machines, so this is what keeps docker/ honest.
"""
import ast
import re
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.graph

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


# ---------------------------------------------------------------------------- what a fresh clone builds from
def tracked(path: str) -> bool:
    """``path`` (a file or directory of the repository) is in git: a fresh clone, as `docker build`'s context
    in CI, has it. (An untracked or ignored file exists only on the machine that made it.)"""
    import subprocess
    listed = subprocess.run(['git', 'ls-files', '--', path], cwd=REPO, capture_output=True, text=True, check=True)
    return bool(listed.stdout.strip())


def test_everything_the_image_copies_or_mounts_read_only_is_in_git():
    text = (DOCKER / 'Dockerfile').read_text()
    for source in re.findall(r'^COPY\s+(\S+)\s+\S+', text, flags=re.MULTILINE):
        assert tracked(source), f'COPY {source}: not in git, a fresh clone cannot build the image'
    for volume in compose()['x-coto']['volumes']:
        source, _target, *mode = volume.split(':')
        if mode == ['ro']:
            assert tracked(str((DOCKER / source).resolve().relative_to(REPO))), f'{volume}: not in git'


def _image_paths() -> dict[str, Path]:
    """Where the Dockerfile puts repository paths in the image: /coto/<dest> -> repo/<source>."""
    text = (DOCKER / 'Dockerfile').read_text()
    workdir = re.search(r'^WORKDIR\s+(\S+)', text, flags=re.MULTILINE).group(1)
    return {str(Path(workdir) / destination): REPO / source
            for source, destination in re.findall(r'^COPY\s+(\S+)\s+(\S+)', text, flags=re.MULTILINE)
            if not destination.startswith('/')}


def test_files_the_container_config_names_exist_in_the_image():
    """e.g. the learner's policy_file: an absolute path in the image, which must come from a tracked file."""
    parameters = yaml.safe_load((DOCKER / '../ros_ws/src/coto_bringup/config/docker.yaml').resolve().read_text())
    image = _image_paths()
    named = [(node, key, value) for node, section in parameters.items()
             for key, value in section['ros__parameters'].items()
             if isinstance(value, str) and value.startswith('/')]
    assert named, 'docker.yaml names no file: update this test'
    for node, key, value in named:
        prefix = next((p for p in image if value.startswith(p + '/')), None)
        assert prefix is not None, f'{node}.{key} = {value}: not under a path the Dockerfile copies into the image'
        source = image[prefix] / Path(value).relative_to(prefix)
        assert source.is_file() and tracked(str(source.relative_to(REPO))), f'{node}.{key}: {source} not in git'


def _lock_pins() -> dict[str, str]:
    pins = {}
    for line in (REPO / 'requirements.lock').read_text().splitlines():
        match = re.match(r'^([A-Za-z0-9_.-]+)==(\S+)', line)
        if match:
            pins[match.group(1).lower().replace('_', '-')] = match.group(2)
    return pins


def test_pip_installs_in_the_image_are_pinned_to_the_lock_file():
    text = (DOCKER / 'Dockerfile').read_text().replace('\\\n', ' ')
    pins = _lock_pins()
    installed = []
    for command in re.findall(r'pip3? install ([^&\n]+)', text):
        installed += [word for word in command.split() if not word.startswith(('-', '$', '"'))]
    assert installed
    for requirement in installed:
        name, _, version = requirement.partition('==')
        assert version, f'{requirement}: unpinned in the image (the lock file pins {pins.get(name.lower())})'
        assert pins.get(name.lower()) == version, f'{requirement}: requirements.lock pins {pins.get(name.lower())}'


def test_container_parameters_are_ones_the_nodes_declare():
    """A misspelt parameter in docker.yaml would be silently ignored by rclpy: each must be declared by its node."""
    rclpy = pytest.importorskip('rclpy')
    from rclpy.context import Context

    from coto_arbiter.arbiter_node import ArbiterNode
    from coto_learner.learner_node import LearnerNode
    from coto_sim.sim_node import SimNode

    nodes = {'sim': SimNode, 'arbiter': ArbiterNode, 'learner': LearnerNode}
    parameters = yaml.safe_load((REPO / 'ros_ws/src/coto_bringup/config/docker.yaml').read_text())
    assert set(parameters) <= set(nodes) | {'planner', 'recorder'}, f'unknown nodes {set(parameters) - set(nodes)}'
    services = {service['command'][3] for service in compose()['services'].values()}
    assert set(parameters) <= services, 'docker.yaml configures a node no service runs'
    context = Context()
    rclpy.init(context=context)
    try:
        for name, section in parameters.items():
            node = nodes[name](context=context)   # defaults: a policy_file path of the image is not read here
            try:
                declared = set(node._parameters)
            finally:
                node.destroy_node()
            given = set(_flatten(section['ros__parameters']))
            assert given <= declared, f'{name}: undeclared parameters {sorted(given - declared)}'
    finally:
        rclpy.shutdown(context=context)


def _flatten(section: dict, prefix: str = '') -> list[str]:
    names = []
    for key, value in section.items():
        if isinstance(value, dict):
            names += _flatten(value, f'{prefix}{key}.')
        else:
            names.append(prefix + key)
    return names

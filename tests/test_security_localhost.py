"""DDS stays on this machine by default: every way coto starts ROS processes sets
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (ROS 2's own default, SUBNET, multicasts to the whole network).

* `source setup.bash` sets LOCALHOST whatever the caller's environment says; only the explicit
  COTO_DISCOVERY_RANGE opts out (for a multi-host graph).
* `scripts/launch_graph.sh`: every process it starts gets LOCALHOST, even from a caller whose environment says
  SUBNET; the documented opt-in for a graph across hosts, COTO_DISCOVERY_RANGE=SUBNET, gives them SUBNET with a
  warning, and any other value is refused. `make demo` (scripts/demo.sh) stays on LOCALHOST even then. Checked
  without any DDS traffic: a stand-in `ros2` first on PATH records the environment each process would have run
  with.
* Every other script either sets it, sources setup.bash, or starts no ROS process at all; the container files
  set it; the test session sets it (root conftest) and so does every node subprocess of the tests.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import stat
import subprocess
from pathlib import Path

import pytest

from graph_harness import REPO, wait_until

LAUNCH = REPO / 'scripts' / 'launch_graph.sh'
#: Scripts that start no ROS process, and why (a new script must set LOCALHOST or be listed here).
NO_ROS = {'lock.sh': 'pip-compile of requirements.lock only'}
ROS_STARTERS = re.compile(r'ros2 |launch_graph|python[^\n]* -m coto_|\bcoto |rclpy|colcon test')


def bash(command: str, **env: str) -> str:
    clean = {k: v for k, v in os.environ.items()
             if k not in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'COTO_DISCOVERY_RANGE')}
    clean.update(env)
    return subprocess.run(['bash', '-c', command], cwd=REPO, env=clean, capture_output=True, text=True,
                          timeout=60, check=True).stdout


def test_setup_bash_sets_localhost_whatever_the_caller_had():
    assert bash('source setup.bash >/dev/null && echo $ROS_AUTOMATIC_DISCOVERY_RANGE').strip() == 'LOCALHOST'
    assert bash('source setup.bash >/dev/null && echo $ROS_AUTOMATIC_DISCOVERY_RANGE',
                ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET').strip() == 'LOCALHOST'
    # The one documented opt-out.
    assert bash('source setup.bash >/dev/null && echo $ROS_AUTOMATIC_DISCOVERY_RANGE',
                COTO_DISCOVERY_RANGE='SUBNET').strip() == 'SUBNET'


WARNING = '[launch] warning: COTO_DISCOVERY_RANGE=SUBNET: every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET'


def per_process(tmp_path: Path, suffix: str) -> dict[str, str]:
    """What the fake ros2 wrote to ``<pid><suffix>``, per '<package> <executable>' it was started as."""
    found = {}
    for path in (tmp_path / 'envs').glob(f'*{suffix}'):
        arguments = path.with_suffix('.args').read_text().split()
        found[' '.join(arguments[1:3])] = path.read_text().strip()
    return found


def run_with_fake_ros2(tmp_path: Path, command: list[str], expected: int, sigint_ignored: bool = False,
                       **env: str) -> tuple[dict, str]:
    """Run ``command`` (the launcher, or a script that runs it) with a stand-in ``ros2`` first on PATH until it
    has started ``expected`` processes, then Ctrl-C it. Returns {'package executable': the discovery range the
    process had} and the command's output. ``sigint_ignored``: start the command with SIGINT ignored, as a
    background job of a non-interactive shell or nohup starts it."""
    fake_bin, env_dir = tmp_path / 'bin', tmp_path / 'envs'
    fake_bin.mkdir()
    env_dir.mkdir()
    fake = fake_bin / 'ros2'
    # Records its environment and arguments, then idles until the launcher stops it; opens no DDS participant.
    fake.write_text('#!/bin/bash\nawk \'{print $19}\' /proc/$$/stat > "$COTO_FAKE_ROS2_DIR/$$.nice"\n'
                    # rt_priority and policy (0 SCHED_OTHER, 1 SCHED_FIFO)
                    'awk \'{print $40, $41}\' /proc/$$/stat > "$COTO_FAKE_ROS2_DIR/$$.sched"\n'
                    'env > "$COTO_FAKE_ROS2_DIR/$$.env"\necho "$*" > "$COTO_FAKE_ROS2_DIR/$$.args"\n'
                    'trap "echo INT > $COTO_FAKE_ROS2_DIR/$$.stopped; exit 0" INT\n'
                    'trap "echo TERM > $COTO_FAKE_ROS2_DIR/$$.stopped; exit 0" TERM\n'
                    'while true; do sleep 0.1; done\n')
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    environment = {k: v for k, v in os.environ.items() if k != 'COTO_DISCOVERY_RANGE'}
    environment.update(PATH=f'{fake_bin}{os.pathsep}{environment["PATH"]}', COTO_FAKE_ROS2_DIR=str(env_dir),
                       ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')      # a caller who would leak
    environment.update(env)
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
    launcher = subprocess.Popen(command, cwd=REPO, env=environment, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True, preexec_fn=ignore)
    try:
        assert wait_until(lambda: len(list(env_dir.glob('*.env'))) >= expected and
                          all(p.stat().st_size for p in env_dir.glob('*.env')), 60.0, poll=0.05)
        os.killpg(launcher.pid, signal.SIGINT)
        output, _ = launcher.communicate(timeout=60.0)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.communicate()
            # A killed launcher stops nothing (each process it started has its group): the stand-ins go too.
            for env_file in env_dir.glob('*.env'):
                try:
                    os.kill(int(env_file.stem), signal.SIGKILL)
                except ProcessLookupError:
                    pass
    started = {name: dict(line.split('=', 1) for line in text.splitlines() if '=' in line)
               .get('ROS_AUTOMATIC_DISCOVERY_RANGE') for name, text in per_process(tmp_path, '.env').items()}
    assert len(list(env_dir.glob('*.env'))) == expected, (started, output)
    return started, output


def launch(tmp_path: Path, **env: str) -> tuple[dict, str]:
    command = ['bash', str(LAUNCH), '--real-time', '--groups', '2', '--record-dir', str(tmp_path / 'record')]
    started, output = run_with_fake_ros2(tmp_path, command, 2 + 4 * 2, **env)   # recorder, learner, 2 x 4
    assert len(started) == 6, (started, output)   # sim, planner, continuation, arbiter, learner, recorder
    return started, output


def test_every_process_the_launcher_starts_gets_localhost(tmp_path):
    started, output = launch(tmp_path)
    assert set(started.values()) == {'LOCALHOST'}, started
    assert '[launch] warning' not in output, output


def test_control_nice_applies_to_the_control_loop_and_not_the_recorder(tmp_path):
    command = ['bash', str(LAUNCH), '--real-time', '--control-nice', '7', '--record-dir', str(tmp_path / 'record')]
    run_with_fake_ros2(tmp_path, command, 6)
    niceness = {name: int(value) for name, value in per_process(tmp_path, '.nice').items()}
    base = os.nice(0)
    assert niceness.pop('coto_bag recorder') == base, niceness
    assert niceness and set(niceness.values()) == {min(base + 7, 19)}, niceness


def may_use_sched_fifo() -> bool:
    return subprocess.run(['chrt', '-f', '1', 'true'], capture_output=True).returncode == 0


@pytest.mark.skipif(not may_use_sched_fifo(), reason='this user may not use SCHED_FIFO (root or CAP_SYS_NICE)')
def test_control_rt_runs_the_control_loop_under_sched_fifo_and_not_the_recorder(tmp_path):
    command = ['bash', str(LAUNCH), '--real-time', '--control-rt', '7', '--record-dir', str(tmp_path / 'record')]
    run_with_fake_ros2(tmp_path, command, 6)
    scheduling = per_process(tmp_path, '.sched')
    assert scheduling.pop('coto_bag recorder') == '0 0', scheduling
    assert scheduling.pop('coto_sim sim') == '8 1', scheduling          # the graph's clock, one above
    assert len(scheduling) == 4 and set(scheduling.values()) == {'7 1'}, scheduling


def test_control_rt_is_refused_before_anything_starts_where_sched_fifo_is_not_allowed():
    # Without CAP_SYS_NICE (and with RLIMIT_RTPRIO 0, the default) SCHED_FIFO is refused, even to root.
    command = ['bash', str(LAUNCH), '--real-time', '--control-rt', '10']
    if may_use_sched_fifo():
        if os.geteuid() != 0 or shutil.which('setpriv') is None:
            pytest.skip('SCHED_FIFO is allowed here and dropping CAP_SYS_NICE needs root and setpriv')
        command = ['setpriv', '--bounding-set', '-sys_nice', '--inh-caps', '-sys_nice'] + command
    result = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=60,
                            preexec_fn=no_realtime_limit)
    assert result.returncode == 2, result
    assert '--control-rt 10: this user may not use SCHED_FIFO at 11' in result.stderr, result.stderr
    assert '[launch]' not in result.stdout


def no_realtime_limit() -> None:
    import resource
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))


@pytest.mark.parametrize('value', ['0', '99', 'high', ''])
def test_control_rt_refuses_a_priority_outside_1_to_98(value):
    result = subprocess.run(['bash', str(LAUNCH), '--real-time', '--control-rt', value], cwd=REPO,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result
    assert f"--control-rt takes a priority from 1 to 98, not '{value}'" in result.stderr
    assert '[launch]' not in result.stdout


def test_ctrl_c_stops_a_launcher_started_with_sigint_ignored(tmp_path):
    """`launch_graph.sh ... &` in a script (or under nohup) starts with SIGINT ignored, which a shell can then
    neither trap nor pass on: the launcher starts itself again with the default, so Ctrl-C still stops the
    graph in order and every node gets its SIGINT."""
    command = ['bash', str(LAUNCH), '--real-time', '--record-dir', str(tmp_path / 'record')]
    _, output = run_with_fake_ros2(tmp_path, command, 6, sigint_ignored=True)
    assert '[launch] stopping the graph' in output and 'ignored SIGINT' not in output, output
    stopped = per_process(tmp_path, '.stopped')
    assert len(stopped) == 6 and set(stopped.values()) == {'INT'}, stopped


def test_the_launcher_honours_the_documented_opt_in_and_warns(tmp_path):
    started, output = launch(tmp_path, COTO_DISCOVERY_RANGE='SUBNET')
    assert set(started.values()) == {'SUBNET'}, started
    assert WARNING in output, output


@pytest.mark.parametrize('value', ['SYSTEM_DEFAULT', 'subnet', 'EVERYWHERE'])
def test_the_launcher_refuses_any_other_discovery_range(tmp_path, value):
    result = subprocess.run(['bash', str(LAUNCH), '--real-time'], cwd=REPO, capture_output=True, text=True,
                            timeout=60, env=dict(os.environ, COTO_DISCOVERY_RANGE=value))
    assert result.returncode == 2, result
    assert f"COTO_DISCOVERY_RANGE must be LOCALHOST or SUBNET, not '{value}'" in result.stderr
    assert '[launch]' not in result.stdout        # nothing was started


def test_the_demo_stays_local_even_with_the_opt_in(tmp_path):
    import socket
    with socket.socket() as probe:          # a port free now, so that the demo's live view is started too
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    command = ['bash', str(REPO / 'scripts' / 'demo.sh'), '--out', str(tmp_path / 'demo'),
               '--live-view-port', str(port)]
    # recorder, live view, learner, sim, planner, continuation, arbiter
    started, output = run_with_fake_ros2(tmp_path, command, 7, COTO_DISCOVERY_RANGE='SUBNET')
    assert set(started.values()) == {'LOCALHOST'}, started
    assert 'coto_bag live_view' in started, started
    assert f'ws://127.0.0.1:{port}' in output, output
    assert '[launch] warning' not in output, output


def scripts() -> list[Path]:
    return sorted(REPO.glob('scripts/*.sh')) + [REPO / 'docker' / 'entrypoint.sh']


@pytest.mark.parametrize('script', scripts(), ids=lambda path: path.name)
def test_every_script_keeps_dds_local_or_starts_no_ros(script):
    text = script.read_text()
    sets_localhost = re.search(r'^\s*export ROS_AUTOMATIC_DISCOVERY_RANGE=("?\$\{ROS_AUTOMATIC_DISCOVERY_RANGE:-)?'
                               r'"?LOCALHOST', text, re.M)
    sources_setup = re.search(r'^\s*(source|\.)\s.*/setup\.bash"?\s*(\|\||$)', text, re.M)
    if script.name in NO_ROS:
        assert not ROS_STARTERS.search(text), f'{script.name} starts ROS processes now: it must set LOCALHOST'
    else:
        assert sets_localhost or sources_setup, f'{script} neither sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ' \
                                                'nor sources setup.bash'


def test_container_files_set_localhost():
    import yaml
    dockerfile = (REPO / 'docker' / 'Dockerfile').read_text()
    assert re.search(r'^ENV[^\n]*(\\\n[^\n]*)*ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST', dockerfile, re.M)
    compose = yaml.safe_load((REPO / 'docker' / 'compose.yaml').read_text())
    for name, service in compose['services'].items():
        environment = {**compose['x-coto'].get('environment', {}), **service.get('environment', {})}
        assert environment.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST', name


def test_the_test_session_and_its_node_subprocesses_are_local():
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'     # the root conftest
    assert os.environ['COTO_DISCOVERY_RANGE'] == 'LOCALHOST'              # launched graphs too, whatever the shell had
    from graph_harness import node_environment
    assert node_environment()['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert node_environment(udp_only=True)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'

"""coto_ros.processes: the argv of a node (the graph's rules), and a process stopped with SIGINT, then SIGKILL."""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest

from coto_ros.processes import (IgnoredSignal, NodeProcess, interrupt_all, ros2_run_command, ros_arguments,
                                ros_value)

#: A child that says it is ready (so a signal never lands before its handlers are set) and sleeps.
SLEEPER = ('import signal, sys, time\n'
           'if sys.argv[1] == "ignore": signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
           'print("ready", flush=True)\n'
           'time.sleep(60)\n')
START_TIMEOUT_S = 30.0


def sleeper(tmp_path: Path, name: str, sigint: str = 'default', **kw) -> NodeProcess:
    return NodeProcess(name, [sys.executable, '-c', SLEEPER, sigint], tmp_path, **kw)


def wait_ready(process: NodeProcess) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while 'ready' not in process.log():
        assert process.alive, process.log()
        assert time.monotonic() < deadline, f'{process.name} not ready within {START_TIMEOUT_S} s'
        time.sleep(0.01)


def test_ros_values_are_written_as_ros_reads_them():
    assert [ros_value(v) for v in (True, False, 3, 0.05, 'a b')] == ['true', 'false', '3', '0.05', 'a b']


def test_the_argv_has_namespace_remaps_params_file_and_parameters_in_order():
    argv = ros2_run_command('coto_arbiter', 'arbiter', namespace='/g0', remaps={'act': '/act', '/clock': '/g0/clock'},
                            params_file=Path('/tmp/arbiter.yaml'), parameters={'lock_step': True, 'episodes': 3})
    assert argv == ['ros2', 'run', 'coto_arbiter', 'arbiter', '--ros-args', '-r', '__ns:=/g0',
                    '-r', 'act:=/act', '-r', '/clock:=/g0/clock', '--params-file', '/tmp/arbiter.yaml',
                    '-p', 'lock_step:=true', '-p', 'episodes:=3']


@pytest.mark.parametrize('namespace', [None, '', '/'])
def test_the_root_namespace_needs_no_remap(namespace):
    assert ros_arguments(namespace, parameters={'training': False}) == ['--ros-args', '-p', 'training:=false']


def test_extra_arguments_and_another_ros2_go_before_the_ros_arguments():
    assert ros2_run_command('coto_sim', 'sim', ros2='/x/ros2', extra_args=('--prefix', 'nice')) == \
        ['/x/ros2', 'run', 'coto_sim', 'sim', '--prefix', 'nice', '--ros-args']


def test_a_process_that_exits_on_sigint_is_interrupted_and_restarted(tmp_path):
    process = sleeper(tmp_path, 'a/node', numbered_logs=True)
    with pytest.raises(RuntimeError, match='never started'):
        _ = process.pid
    assert not process.alive and process.returncode is None
    wait_ready(process.start())
    assert process.alive and process.pid > 0 and process.returncode is None
    assert process.log_path == tmp_path / 'a_node.1.log'
    with pytest.raises(RuntimeError, match='already running'):
        process.start()
    assert process.interrupt(timeout=START_TIMEOUT_S) != 0      # KeyboardInterrupt: a traceback, status 1
    assert not process.alive and 'KeyboardInterrupt' in process.log_tail(500)
    assert process.interrupt(timeout=1.0) == process.returncode  # not running: its status, no signal
    first_pid = process.pid
    wait_ready(process.restart())
    assert process.pid != first_pid and process.log_path == tmp_path / 'a_node.2.log' and process.starts == 2
    process.kill()
    assert process.returncode == -signal.SIGKILL


def test_a_process_that_ignores_sigint_is_killed_after_the_timeout(tmp_path):
    process = sleeper(tmp_path, 'stubborn', 'ignore').start()
    wait_ready(process)
    started = time.monotonic()
    with pytest.raises(IgnoredSignal, match='stubborn ignored signal 2 for 0.5 s'):
        process.interrupt(timeout=0.5)
    assert time.monotonic() - started >= 0.5
    assert not process.alive and process.returncode == -signal.SIGKILL
    assert process.log_path == tmp_path / 'stubborn.log'


def test_interrupt_all_signals_every_process_and_kills_those_that_ignore_it(tmp_path):
    polite, stubborn = sleeper(tmp_path, 'polite').start(), sleeper(tmp_path, 'stubborn', 'ignore').start()
    for process in (polite, stubborn):
        wait_ready(process)
    assert interrupt_all([polite, stubborn], timeout=0.5) == [stubborn]
    assert polite.returncode not in (None, -signal.SIGKILL) and stubborn.returncode == -signal.SIGKILL
    assert interrupt_all([polite, stubborn], timeout=0.5) == []

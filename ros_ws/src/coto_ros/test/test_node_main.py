"""coto_ros.node_main: what every serving node's main() does after start-up."""

import subprocess
import sys
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]

FREEZE_THEN_COLLECT = '''
import gc, weakref
import numpy  # a start-up import, as the nodes have (torch, CasADi, PyBullet)
from coto_ros.node_main import freeze_start_up_objects
freeze_start_up_objects()
frozen = gc.get_freeze_count()

class Node:
    pass
a, b = Node(), Node()
a.other, b.other = b, a          # a reference cycle made after start-up, then dropped
alive = weakref.ref(a)
del a, b
gc.collect()
print(frozen, alive() is None)
'''


def test_start_up_objects_are_frozen_and_what_comes_after_is_still_collected():
    # A fresh interpreter: freezing is process-wide, and this test process must keep its collector as it is.
    result = subprocess.run([sys.executable, '-c', FREEZE_THEN_COLLECT], capture_output=True, text=True,
                            timeout=60, cwd=PACKAGE_ROOT, check=True)
    frozen, collected = result.stdout.split()
    assert int(frozen) > 1000, 'start-up objects were not frozen'
    assert collected == 'True', 'a cycle made after start-up leaked'


#: A node under run_node with the recorder's options: a signal only sets the flag, an error is one line.
FLAG_AND_ERROR_PROBE = '''
import sys
import rclpy
from rclpy.node import Node
from coto_ros.node_main import run_node

class Probe(Node):
    def __init__(self):
        super().__init__('node_main_probe')
        if sys.argv[1] == 'error':
            self.create_timer(0.05, self.fail)

    def fail(self):
        raise RuntimeError('probe failed')

def started(node, executor):
    print('started', flush=True)

def stopped(node, executor):
    print(f'on_stop with the context up: {rclpy.ok()}', flush=True)

sys.exit(run_node('probe', Probe, args=sys.argv, stop_on_signal_flag=True, on_start=started, on_stop=stopped,
                  error_exit_code=1))
'''


def start_probe(mode: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-c', FLAG_AND_ERROR_PROBE, mode], cwd=PACKAGE_ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_with_the_signal_flag_sigterm_ends_the_loop_and_on_stop_still_has_the_context():
    import signal
    probe = start_probe('signal')
    try:
        assert probe.stdout.readline().strip() == 'started'     # blocks until the node spins (or the probe died)
        probe.send_signal(signal.SIGTERM)
        output, errors = probe.communicate(timeout=60)
    finally:
        if probe.poll() is None:
            probe.kill()
            probe.communicate()
    assert probe.returncode == 0, errors
    assert output.splitlines() == ['on_stop with the context up: True'], (output, errors)
    assert 'Traceback' not in errors


def test_with_an_error_exit_code_an_error_in_the_loop_is_one_line_and_on_stop_still_runs():
    probe = start_probe('error')
    output, errors = probe.communicate(timeout=60)
    assert probe.returncode == 1, errors
    assert output.splitlines() == ['started', 'on_stop with the context up: True'], (output, errors)
    assert "probe: stopping after an error: RuntimeError('probe failed')" in errors.splitlines(), errors
    assert 'Traceback' not in errors

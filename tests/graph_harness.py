"""Shared harness of the reliability tests (test_faults_*, test_fuzz_*, test_crash_*, test_security_*) and of
bench/soak.py: node processes started, killed and restarted exactly as `ros2 run` starts them, and a probe
node of our own (its own rclpy context, spun in a thread) that subscribes, publishes and calls services.

Every wait polls a condition with a timeout; nothing relies on a fixed sleep. Processes inherit the root
conftest's ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST / ROS_LOG_DIR (checked: a subprocess
without them would talk to other runs, or off the machine).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from coto_ros import processes
from coto_ros.background_node import BackgroundNode

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / 'ros_ws' / 'src'
#: executable -> module of its node (what `ros2 run <package> <executable>` runs).
NODE_MODULES = {
    'sim': 'coto_sim.sim_node',
    'planner': 'coto_planner.planner_node',
    'learner': 'coto_learner.learner_node',
    'arbiter': 'coto_arbiter.arbiter_node',
    'recorder': 'coto_bag.recorder_node',
    'live_view': 'coto_bag.live_view_node',
    'continuation': 'coto_arbiter.continuation_node',
}
ROS_VARIABLES = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOG_DIR')


#: Fast DDS drops a response when the server has not matched the client's response reader within 100 ms of
#: answering ("failed to send response (timeout): client will not receive response"): on a loaded machine the
#: first call after wait_for_service() can be answered and still lost. Idempotent calls are sent again.
RESEND_AFTER_S = 5.0


def call_idempotent(client, request, wait: Callable[[Any, float], Any], timeout: float,
                    resend_after: float = RESEND_AFTER_S):
    """The response of an idempotent service (plan, act, reset with a seed, simulate), sending the request
    again each ``resend_after`` seconds without an answer, or None after ``timeout`` seconds.

    ``wait(future, seconds)`` returns when the future is done or the seconds have passed (an executor's
    ``spin_until_future_complete``, or an event set by a done-callback when another thread spins).
    """
    deadline = time.monotonic() + timeout
    while True:
        future = client.call_async(request)
        wait(future, max(min(resend_after, deadline - time.monotonic()), 0.0))
        if future.done():
            return future.result()
        client.remove_pending_request(future)  # a late answer to this attempt is dropped, never mistaken
        if time.monotonic() >= deadline:
            return None


def wait_on_future(future, seconds: float) -> None:
    """``wait`` for :func:`call_idempotent` when another thread spins the client's executor."""
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    done.wait(seconds)


def wait_until(condition: Callable[[], Any], timeout: float, poll: float = 0.01) -> bool:
    """Poll ``condition`` until it is true or ``timeout`` seconds have passed; its last value as a bool."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(poll)
    return bool(condition())


def interrupt_and_read(process: subprocess.Popen, name: str, timeout: float) -> str:
    """Ctrl-C a node started with its output on a pipe, and that output. A node that has not exited within
    ``timeout`` seconds is killed and fails the test: every node must exit on SIGINT."""
    process.send_signal(signal.SIGINT)
    try:
        output, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        output, _ = process.communicate()
        raise AssertionError(f'{name} did not exit within {timeout} s of SIGINT:\n{output}') from None
    return output


def node_environment(udp_only: bool = False, **extra: str) -> dict[str, str]:
    """The environment of a node subprocess: this run's ROS settings, the source packages on PYTHONPATH.

    ``udp_only``: Fast DDS without shared memory, for processes a test SIGKILLs (a killed participant would
    leave its /dev/shm segments behind).
    """
    env = dict(os.environ)
    missing = [name for name in ROS_VARIABLES if not env.get(name)]
    assert not missing, f'{missing} not set: the root conftest sets them for every test run'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    packages = [str(path.parent) for path in sorted(SRC.glob('*/setup.py'))]
    env['PYTHONPATH'] = os.pathsep.join(packages + [p for p in sys.path if p])
    env['PYTHONUNBUFFERED'] = '1'
    if udp_only:
        env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
    env.update(extra)
    return env


class NodeProcess(processes.NodeProcess):
    """One node executable in a subprocess as `ros2 run` starts it (``python -m`` its module); the output of
    start n goes to ``log_dir/<name>.<n>.log``. Restartable."""

    def __init__(self, name: str, executable: str, ros_args: Sequence[str], log_dir: Path,
                 env: Optional[dict[str, str]] = None) -> None:
        super().__init__(name, [sys.executable, '-m', NODE_MODULES[executable], '--ros-args', *ros_args], log_dir,
                         env=env if env is not None else node_environment(udp_only=True), cwd=REPO,
                         numbered_logs=True)

    def start(self) -> 'NodeProcess':
        assert not self.alive, f'{self.name} is already running'
        return super().start()

    def kill(self) -> float:
        """SIGKILL (the node gets no chance to clean up); returns the monotonic time of the signal."""
        assert self.alive, f'{self.name} is not running:\n{self.log()}'
        return super().kill()

    def interrupt(self, timeout: float = 20.0) -> int:
        """SIGINT, as Ctrl-C or a launcher sends it; SIGKILL if it has not exited within ``timeout`` (and the
        test fails: every node must exit on SIGINT)."""
        try:
            return super().interrupt(timeout)
        except processes.IgnoredSignal:
            raise AssertionError(f'{self.name} ignored SIGINT for {timeout} s:\n{self.log()}') from None


class Probe(BackgroundNode):
    """A node of our own in its own context, spun by a MultiThreadedExecutor in a background thread."""

    def __init__(self, name: str, namespace: str = '/') -> None:
        super().__init__(name, namespace, executor='multi', num_threads=3)
        self._lock = threading.Lock()

    def subscribe(self, msg_type, topic: str, qos: Any = 200, raw: bool = False) -> list:
        """Messages of ``topic`` as (monotonic arrival time, message), appended as they arrive."""
        received: list = []

        def store(message) -> None:
            with self._lock:
                received.append((time.monotonic(), message))
        self.node.create_subscription(msg_type, topic, store, qos, raw=raw)
        return received

    def snapshot(self, received: list) -> list:
        with self._lock:
            return list(received)

    def client(self, srv_type, name: str, timeout: float = 30.0):
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), f'service {client.srv_name} never appeared'
        return client

    def call(self, client, request, timeout: float = 10.0, idempotent: bool = False):
        """The response, or None when none arrived within ``timeout`` (the request is then forgotten).
        ``idempotent``: send it again while unanswered (see :func:`call_idempotent`)."""
        if idempotent:
            return call_idempotent(client, request, wait_on_future, timeout)
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            client.remove_pending_request(future)
            return None
        return future.result()

def rss_bytes(pid: int) -> int:
    """Resident memory of process ``pid`` [bytes] (Linux /proc)."""
    with open(f'/proc/{pid}/status') as status:
        for line in status:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) * 1024
    raise AssertionError(f'no VmRSS for {pid}')


def write_fresh_policy(path: Path, seed: int = 0, version: int = 1) -> Path:
    """A freshly initialised CarFlagRun policy file (a real one: what the learner loads in production)."""
    import numpy as np
    import torch

    from coto_learner.checkpoint import save_policy_file
    from coto_learner.policy import BetaPolicy

    torch.manual_seed(seed)
    policy = BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7])
    policy.obs_rms.update(np.random.default_rng(seed).normal(size=(200, 7)) * 2.0)
    save_policy_file(path, policy, version=version)
    return path


def stamp_seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec

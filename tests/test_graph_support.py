"""Shared helpers of the graph and arbiter integration tests (``tests/test_graph_*.py``, ``tests/test_arbiter_*.py``).

No tests live here. What the helpers give:

* :class:`NodeProcess` - one ``ros2 run <package> <executable> --ros-args ...`` subprocess in its own session
  (so a signal reaches it alone), logging to a file, stopped with SIGINT (SIGKILL only after a timeout, which
  fails the test: a node must exit on Ctrl-C).
* :class:`Probe` - a node of the test in an rclpy context of its own, spun by an executor thread; it counts and
  keeps what arrives on topics and answers ``wait_until(condition, timeout)`` on every arrival (graph state is
  re-checked on a short period: discovery has no event to wait on).
* :func:`make_policy_file` - a deterministic policy that drives straight at 2.4 m/s: it beats the trajectory
  optimizer on some steps and loses on others, so arbitration tests see both winners.

The root conftest fixes ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST / ROS_LOG_DIR for the whole run;
every subprocess inherits them.
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

import pytest

pytest.importorskip('rclpy')
from coto_ros import processes  # noqa: E402
from coto_ros.background_node import BackgroundNode  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

pytestmark = pytest.mark.graph

REPO = Path(__file__).resolve().parents[1]
ROS2 = shutil.which('ros2') or str(REPO / 'scripts' / 'ros2-shim' / 'ros2')
EVALUATION_SEED = 1_000_000_000
#: Discovery between processes takes 1-2.5 s, a node's start (torch, CasADi) several more on a loaded machine.
START_TIMEOUT = 90.0
STOP_TIMEOUT = 20.0
GRAPH_POLL_S = 0.02

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class NodeProcess(processes.NodeProcess):
    """``ros2 run package executable`` with ROS arguments, output in ``log_dir/name.log``; started at once."""

    def __init__(self, name: str, package: str, executable: str, log_dir: Path, *, namespace: Optional[str] = None,
                 parameters: Optional[dict[str, Any]] = None, remaps: Optional[dict[str, str]] = None,
                 extra_args: Iterable[str] = ()) -> None:
        argv = processes.ros2_run_command(package, executable, namespace=namespace, remaps=remaps,
                                          parameters=parameters, ros2=ROS2, extra_args=tuple(extra_args))
        super().__init__(name, argv, log_dir, env=dict(os.environ, PYTHONUNBUFFERED='1'), cwd=REPO,
                         new_session=True)
        self.start()

    def check_alive(self) -> None:
        if not self.alive:
            pytest.fail(f'{self.name} exited with {self.returncode}:\n{self.log_tail()}')

    def wait(self, timeout: float) -> int:
        try:
            return super().wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f'{self.name} did not exit within {timeout:.0f} s:\n{self.log_tail()}')

    def stop(self, signum: int = signal.SIGINT, timeout: float = STOP_TIMEOUT) -> int:
        """Signal the node and wait for it; a node that ignores SIGINT fails the test (after a SIGKILL)."""
        try:
            return self.interrupt(timeout, signum)
        except processes.IgnoredSignal:
            pytest.fail(f'{self.name} ignored signal {signum} for {timeout:.0f} s:\n{self.log_tail()}')


def stop_all(processes: Iterable[NodeProcess]) -> None:
    """Stop in order; a failure to stop does not leave the others running."""
    failures = []
    for process in processes:
        try:
            process.stop()
        except BaseException as error:  # noqa: BLE001 - pytest.fail raises; collect, stop the rest, re-raise
            failures.append(error)
    for process in processes:
        process.kill()
    if failures:
        raise failures[0]


class Topic:
    """What a probe received on one topic: messages and arrival times (monotonic)."""

    def __init__(self) -> None:
        self.messages: list[Any] = []
        self.arrivals: list[float] = []
        self.subscription = None

    def __len__(self) -> int:
        return len(self.messages)


class Probe(BackgroundNode):
    """A test node in a context of its own, spun by a SingleThreadedExecutor in a background thread."""

    def __init__(self, name: str = 'graph_probe', namespace: Optional[str] = None) -> None:
        self.condition = threading.Condition()
        self.topics: dict[str, Topic] = {}
        super().__init__(name, namespace, executor='single')

    def subscribe(self, msg_type, topic: str, qos: QoSProfile = RELIABLE) -> Topic:
        record = Topic()

        def on_message(message) -> None:
            with self.condition:
                record.messages.append(message)
                record.arrivals.append(time.monotonic())
                self.condition.notify_all()

        record.subscription = self.node.create_subscription(msg_type, topic, on_message, qos)
        self.topics[topic] = record
        return record

    def unsubscribe(self, topic: str) -> None:
        self.node.destroy_subscription(self.topics.pop(topic).subscription)

    def wait_until(self, condition: Callable[[], bool], timeout: float,
                   processes: Iterable[NodeProcess] = (), poll: float = GRAPH_POLL_S) -> bool:
        """True once ``condition()`` holds (checked on every arrival, and every ``poll`` s for graph state);
        False after ``timeout``. A process in ``processes`` that dies fails the test at once."""
        processes = list(processes)
        deadline = time.monotonic() + timeout
        with self.condition:
            while True:
                if condition():
                    return True
                for process in processes:
                    process.check_alive()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self.condition.wait(min(remaining, poll))

    def wait_for_services(self, services: dict[str, Any], timeout: float = START_TIMEOUT,
                          processes: Iterable[NodeProcess] = ()) -> None:
        clients = {name: self.node.create_client(srv, name) for name, srv in services.items()}
        ready = self.wait_until(lambda: all(c.service_is_ready() for c in clients.values()), timeout, processes)
        missing = [name for name, c in clients.items() if not c.service_is_ready()]
        for client in clients.values():
            self.node.destroy_client(client)
        assert ready, f'services {missing} did not appear within {timeout:.0f} s'

    def subscribed_by(self, topic: str, node_name: str) -> bool:
        """Whether a node named ``node_name`` subscribes ``topic`` (as this node's discovery sees it)."""
        return any(info.node_name == node_name for info in self.node.get_subscriptions_info_by_topic(topic))

    def counts(self) -> dict[str, int]:
        with self.condition:
            return {topic: len(record) for topic, record in self.topics.items()}


def inverse_softplus(y: float) -> float:
    return math.log(math.expm1(y))


def make_policy_file(path: Path) -> Path:
    """Write the deterministic 'straight ahead at 2.4 m/s' policy (mode v = 0.9 of the range, steering 0)."""
    import torch
    from coto_learner.checkpoint import save_policy_file
    from coto_learner.policy import BetaPolicy
    torch.manual_seed(0)
    policy = BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7]).eval()
    with torch.no_grad():
        # softplus heads (alpha - 1) of [v, delta] then (beta - 1) of [v, delta]: mode = a / (a + b).
        policy.actor[-1].bias.copy_(torch.tensor([inverse_softplus(1.8), inverse_softplus(1.0),
                                                  inverse_softplus(0.2), inverse_softplus(1.0)]))
    save_policy_file(path, policy)
    return path


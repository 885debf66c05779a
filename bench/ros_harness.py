"""The ROS side of the benchmarks (bench/coto.py, bench/comparisons.py): node processes in a private domain, a
node that records topics raw with their arrival times, one lock-step episode driven by an arbiter process, and
the figures made from decision records. The benchmarks themselves - what is measured, side by side - stay in
their own files."""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for _package in ('coto_ros', 'coto_sim', 'coto_planner', 'coto_learner', 'coto_arbiter'):
    if str(REPO / 'ros_ws' / 'src' / _package) not in sys.path:
        sys.path.insert(0, str(REPO / 'ros_ws' / 'src' / _package))

from coto_ros.background_node import BackgroundNode  # noqa: E402  (rclpy is imported when one is made)
from coto_ros.processes import NodeProcess, interrupt_all, ros2_run_command  # noqa: E402

PERCENTILES = (50, 90, 99)


def reason_counts(decisions) -> dict[str, int]:
    """How often each degraded reason occurred, numbers masked ('no answer within # ms')."""
    counts: dict[str, int] = {}
    for decision in decisions:
        if decision.degraded_reason:
            key = re.sub(r'[0-9]+(\.[0-9]+)?', '#', decision.degraded_reason)
            counts[key] = counts.get(key, 0) + 1
    return dict(sorted(counts.items(), key=lambda item: -item[1]))


def percentiles_ms(values_s, extra_max: bool = True) -> dict[str, float]:
    values = np.asarray([v for v in values_s if v is not None and math.isfinite(v)], dtype=float) * 1e3
    if values.size == 0:
        return {'count': 0}
    out = {f'p{p}': round(float(np.percentile(values, p)), 3) for p in PERCENTILES}
    if extra_max:
        out['max'] = round(float(values.max()), 3)
    out['count'] = int(values.size)
    return out


# ====================================================================== ROS process helpers
PACKAGES = {'sim': 'coto_sim', 'planner': 'coto_planner', 'learner': 'coto_learner', 'arbiter': 'coto_arbiter',
            'continuation': 'coto_arbiter'}


class RosProcesses:
    """Node processes in one namespace of a private domain; stopped with SIGINT (then SIGKILL) on close."""

    def __init__(self, workdir: Path, domain_id: int, namespace: str) -> None:
        self.workdir = workdir
        self.namespace = namespace
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                        ROS_LOG_DIR=str(workdir / 'roslog'), PYTHONUNBUFFERED='1')
        self.processes: list[NodeProcess] = []

    def start(self, name: str, parameters: dict[str, Any]) -> NodeProcess:
        """``ros2 run`` node ``name`` in this namespace, logging to ``<name>-<i>.log``."""
        argv = ros2_run_command(PACKAGES[name], name, namespace=self.namespace, parameters=parameters)
        return self.add(name, argv, log_stem=f'{name}-{len(self.processes)}', cwd=REPO)

    def add(self, name: str, argv: list[str], log_stem: str, cwd: Optional[Path] = None) -> NodeProcess:
        """Any other process in this domain, stopped with the nodes."""
        process = NodeProcess(name, argv, self.workdir, env=self.env, cwd=cwd, new_session=True, log_stem=log_stem)
        self.processes.append(process.start())
        return process

    def check_alive(self) -> None:
        for process in self.processes:
            if not process.alive and not (process.name == 'arbiter' and process.returncode == 0):
                raise RuntimeError(f'{process.name} exited with {process.returncode}:\n{process.log_tail(2000)}')

    def close(self) -> None:
        for process in interrupt_all(reversed(self.processes), timeout=15):
            print(f'  {process.name} ignored SIGINT for 15 s: SIGKILL', file=sys.stderr)
        self.processes = []


class Observer(BackgroundNode):
    """A node in this process recording topics raw (CDR bytes, decoded after the run: no decoding competes
    with the graph while it is measured), with arrival times (monotonic, and ROS clock ns)."""

    TOPICS = {'episode_summary': 'EpisodeSummary', 'decision': 'Decision', 'observation': 'Observation',
              'step_feedback': 'StepFeedback', 'cmd': 'CarCommand'}

    def __init__(self, namespace: str, topics: tuple[str, ...]) -> None:
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        import coto_interfaces.msg as msgs
        super().__init__('coto_bench_observer', namespace, executor='single', spin_period_s=0.1)
        self.condition = threading.Condition()
        self.types = {topic: getattr(msgs, self.TOPICS[topic]) for topic in topics}
        self.raw: dict[str, list[tuple[float, int, bytes]]] = {topic: [] for topic in topics}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        for topic in topics:
            self.node.create_subscription(self.types[topic], topic, self._store(self.raw[topic]), qos, raw=True)

    def _store(self, sink: list):
        clock = self.node.get_clock()

        def callback(data: bytes) -> None:
            arrival = (time.monotonic(), clock.now().nanoseconds, data)
            with self.condition:
                sink.append(arrival)
                self.condition.notify_all()
        return callback

    def wait_for_services(self, services: dict[str, Any], timeout: float, processes: RosProcesses) -> None:
        """Wait until every service (relative name -> type) has a server (discovery: a graph query, no event)."""
        clients = [self.node.create_client(srv, name) for name, srv in services.items()]
        deadline = time.monotonic() + timeout
        while not all(client.service_is_ready() for client in clients):
            if time.monotonic() > deadline:
                missing = [c.srv_name for c in clients if not c.service_is_ready()]
                raise RuntimeError(f'services {missing} did not appear within {timeout:.0f} s')
            processes.check_alive()
            time.sleep(0.05)
        for client in clients:
            self.node.destroy_client(client)

    def count(self, topic: str) -> int:
        with self.condition:
            return len(self.raw[topic])

    def messages(self, topic: str, start: int = 0) -> list[tuple[float, int, Any]]:
        """(monotonic arrival, ROS-clock arrival ns, decoded message) of ``topic`` from index ``start``."""
        from rclpy.serialization import deserialize_message
        with self.condition:
            raw = list(self.raw[topic][start:])
        return [(t, ns, deserialize_message(data, self.types[topic])) for t, ns, data in raw]

    def wait_for(self, predicate, timeout: float, processes: Optional[RosProcesses] = None) -> bool:
        """Wait until ``predicate()`` (checked on every arrival) or ``timeout``; re-raises a process's death."""
        deadline = time.monotonic() + timeout
        with self.condition:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self.condition.wait(min(remaining, 1.0))
                if processes is not None:
                    processes.check_alive()
        return True


def _domain_id() -> int:
    """A domain of this run's own (0 is everyone's default; Fast DDS allows 0..101 here)."""
    return 1 + (os.getpid() + 37) % 100


def drive_one_episode(processes: RosProcesses, observer: Observer, parameters: dict[str, Any],
                      timeout: float) -> tuple[int, float, list, float]:
    """One ``ros2 run coto_arbiter arbiter`` process driving one lock-step episode (``parameters`` give it
    ``episodes: 1`` and its seed): (step intervals, their seconds from the decision records' arrivals, the
    decision records, the episode's return)."""
    first_summary, first_decision = observer.count('episode_summary'), observer.count('decision')
    arbiter = processes.start('arbiter', parameters)
    if not observer.wait_for(lambda: observer.count('episode_summary') > first_summary, timeout, processes):
        raise RuntimeError(f'an arbiter run did not finish its episode within {timeout:.0f} s')
    try:
        arbiter.wait(timeout=30)
    except subprocess.TimeoutExpired:
        raise RuntimeError('the arbiter did not exit after its episodes') from None
    if arbiter.returncode != 0:
        raise RuntimeError(f'the arbiter exited with {arbiter.returncode}:\n{arbiter.log_tail(2000)}')
    received = observer.messages('decision', first_decision)
    episode_return = float(observer.messages('episode_summary', first_summary)[-1][2].episode_return)
    return (len(received) - 1, received[-1][0] - received[0][0], [message for _, _, message in received],
            episode_return)

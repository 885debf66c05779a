"""Integration tests of the coto_sim `sim` node over real DDS: lock-step episodes through its services (node
in this process, and node started by `ros2 run`), real-time rate and watchdog.

Every wait on the graph has a timeout and polls a condition; nothing relies on a fixed sleep. The root
conftest fixes ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_LOG_DIR for this run, and each test uses
its own namespace.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from coto_interfaces.msg import CarCommand, StepFeedback  # noqa: E402
from coto_interfaces.srv import Reset, Simulate, Step  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from coto_sim.car_flag_run import CarFlagRunEnv  # noqa: E402
from coto_sim.sim_node import SimNode  # noqa: E402
from coto_sim.background_node import BackgroundNode  # noqa: E402
from graph_harness import call_idempotent, wait_on_future, wait_until  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
SIM_PACKAGE_DIR = REPO_ROOT / 'ros_ws' / 'src' / 'coto_sim'
SERVICE_TIMEOUT = 10.0


class Graph(BackgroundNode):
    """An rclpy context of our own with a client node, spun by a MultiThreadedExecutor in a thread."""

    def __init__(self, namespace: str) -> None:
        self.namespace = namespace
        self.received: dict[str, list] = {}
        self._lock = threading.Lock()
        super().__init__('sim_test_client', namespace, executor='multi', num_threads=4)

    def add_node(self, node) -> None:
        self.executor.add_node(node)

    def subscribe(self, msg_type, topic: str, qos: int = 100) -> list:
        messages: list = []

        def store(message):
            with self._lock:
                messages.append((time.monotonic(), message))
        self.node.create_subscription(msg_type, topic, store, qos)
        self.received[topic] = messages
        return messages

    def clients(self):
        clients = {name: self.node.create_client(srv, name) for name, srv in
                   (('reset', Reset), ('step', Step), ('simulate', Simulate))}
        for name, client in clients.items():
            assert client.wait_for_service(timeout_sec=30.0), f'service {self.namespace}/{name} never appeared'
        return clients


def call(client, request, timeout: float = SERVICE_TIMEOUT):
    """A step is sent once (sent twice it would execute twice); reset (seeded) and simulate are sent again
    while unanswered: a first answer can be lost at discovery on a loaded machine (graph_harness)."""
    idempotent = isinstance(request, Simulate.Request) or (isinstance(request, Reset.Request) and request.seed >= 0)
    if idempotent:
        response = call_idempotent(client, request, wait_on_future, timeout=3 * timeout)
    else:
        response = client.call(request, timeout_sec=timeout)
    assert response is not None, f'no response from {client.srv_name} within {timeout} s'
    return response


def command(velocity: float, steering: float, source: int = CarCommand.SOURCE_EXTERNAL) -> CarCommand:
    return CarCommand(velocity=float(velocity), steering_angle=float(steering), source=source)


def observation_values(message) -> list[float]:
    return [message.distance_to_goal, message.heading_error, message.steering_angle, message.vx, message.vy,
            message.yaw_rate, message.steering_rate]


def drive_lock_step_episode(clients, reference: CarFlagRunEnv, seed: int, steps: int) -> list:
    """Reset both, then each step simulate two candidates, execute the better one; compare with the core."""
    response = call(clients['reset'], Reset.Request(seed=seed))
    assert response.success, response.message
    expected_observation, _ = reference.reset(seed=seed)
    assert observation_values(response.observation) == expected_observation.tolist()
    assert (response.goal.point.x, response.goal.point.y) == tuple(reference.goal)
    rng = np.random.default_rng(seed)
    observation = expected_observation
    feedbacks = []
    for step in range(steps):
        towards = [2.0, float(np.clip(observation[1], -0.7, 0.7))]
        exploring = rng.uniform([-3.0, -0.7], [3.0, 0.7]).tolist()
        shadow = call(clients['simulate'], Simulate.Request(candidates=[command(*towards, CarCommand.SOURCE_TO),
                                                                        command(*exploring, CarCommand.SOURCE_RL)]))
        assert shadow.success, shadow.message
        assert shadow.step == step and len(shadow.outcomes) == 2
        expected_outcomes = reference.simulate([towards, exploring])
        assert [o.reward for o in shadow.outcomes] == [o.reward for o in expected_outcomes]
        winner = 0 if shadow.outcomes[0].reward >= shadow.outcomes[1].reward else 1
        chosen = (towards, exploring)[winner]
        result = call(clients['step'], Step.Request(command=command(*chosen)))
        assert result.success, result.message
        observation, reward, _, truncated, info = reference.step(chosen)
        # The node is the core, bit for bit, and the executed candidate is its shadow prediction.
        assert observation_values(result.observation) == observation.tolist()
        assert observation_values(shadow.outcomes[winner].observation) == observation.tolist()
        assert result.feedback.reward == reward == shadow.outcomes[winner].reward
        assert (result.state.x, result.state.y, result.state.yaw) == (info['state'].x, info['state'].y,
                                                                     info['state'].yaw)
        assert result.feedback.step == step + 1 and result.feedback.truncated == truncated
        assert result.feedback.goals_reached == info['goals_reached']
        feedbacks.append(result.feedback)
    return feedbacks


@pytest.fixture
def in_process_lock_step():
    graph = Graph('/sim_inproc')
    sim = SimNode(namespace='/sim_inproc', context=graph.context,
                  parameter_overrides=[Parameter('env.episode_steps', value=60)])
    graph.add_node(sim)
    yield graph, sim
    graph.executor.remove_node(sim)
    sim.destroy_node()
    graph.close()


def test_lock_step_episode_in_process(in_process_lock_step):
    graph, sim = in_process_lock_step
    odometry = graph.subscribe(Odometry, 'odom')
    clock = graph.subscribe(Clock, '/clock')
    feedback_topic = graph.subscribe(StepFeedback, 'step_feedback')
    clients = graph.clients()
    assert wait_until(lambda: sim.odom_pub.get_subscription_count() >= 1 and
                      sim.feedback_pub.get_subscription_count() >= 1, timeout=10.0)
    reference = CarFlagRunEnv(episode_steps=60)
    feedbacks = drive_lock_step_episode(clients, reference, seed=42, steps=60)
    assert feedbacks[-1].truncated and not any(f.truncated for f in feedbacks[:-1])
    assert feedbacks[-1].episode_return == pytest.approx(sum(f.reward for f in feedbacks))

    # The episode is over: stepping is refused with a reason, simulating too; the node lives on.
    refused = call(clients['step'], Step.Request(command=command(1.0, 0.0)))
    assert not refused.success and 'reset' in refused.message
    assert not call(clients['simulate'], Simulate.Request(candidates=[command(1.0, 0.0)])).success

    # Published topics: odometry per reset/step, the step feedback, and /clock in simulated time.
    assert wait_until(lambda: len(feedback_topic) >= 60 and len(odometry) >= 61, timeout=10.0)
    last_odometry = odometry[-1][1]
    assert last_odometry.header.frame_id == 'odom' and last_odometry.child_frame_id == 'base_link'
    assert last_odometry.pose.pose.position.x == reference.car_state().x
    assert last_odometry.twist.twist.linear.x == pytest.approx(reference.car_state().forward_speed)
    assert wait_until(lambda: clock and clock[-1][1].clock.sec == 3, timeout=5.0)  # 60 x 0.05 s
    assert [f.step for _, f in feedback_topic[-60:]] == list(range(1, 61))
    reference.close()


def test_bad_requests_get_error_responses_and_the_node_keeps_working(in_process_lock_step):
    graph, _ = in_process_lock_step
    clients = graph.clients()
    assert call(clients['reset'], Reset.Request(seed=1)).success
    for bad in (command(math.nan, 0.0), command(0.0, math.inf), command(-math.inf, 0.1)):
        response = call(clients['step'], Step.Request(command=bad))
        assert not response.success and 'finite' in response.message
        shadow = call(clients['simulate'], Simulate.Request(candidates=[command(1.0, 0.0), bad]))
        assert not shadow.success and 'finite' in shadow.message and not shadow.outcomes
    assert call(clients['simulate'], Simulate.Request(candidates=[])).success
    clipped = call(clients['step'], Step.Request(command=command(7.0, -2.0)))
    assert clipped.success and (clipped.feedback.command.velocity, clipped.feedback.command.steering_angle) == \
        (3.0, -0.7)
    ok = call(clients['step'], Step.Request(command=command(1.0, 0.2)))
    assert ok.success and ok.feedback.step == 2


def sim_command_line(namespace: str, params_file: Path, extra: list[str]) -> tuple[list[str], str]:
    """`ros2 run coto_sim sim` when ros2 is on PATH (after `source setup.bash`), else the module itself."""
    ros_args = ['--ros-args', '-r', f'__ns:={namespace}', '--params-file', str(params_file), *extra]
    if shutil.which('ros2'):
        return ['ros2', 'run', 'coto_sim', 'sim', *ros_args], 'ros2 run'
    return [sys.executable, '-m', 'coto_sim.sim_node', *ros_args], 'python -m coto_sim.sim_node'


def test_lock_step_episode_with_the_node_in_a_subprocess(tmp_path):
    params_file = tmp_path / 'sim.yaml'
    params_file.write_text((SIM_PACKAGE_DIR / 'config' / 'sim.yaml').read_text()
                           .replace('goal_region: square', 'goal_region: ring'))
    argv, how = sim_command_line('/sim_subprocess', params_file, ['-p', 'env.episode_steps:=25'])
    environment = dict(os.environ)
    for name in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOG_DIR'):
        environment[name] = os.environ[name]  # set by the root conftest for this run: must be shared
    environment['PYTHONPATH'] = os.pathsep.join(filter(None, [str(SIM_PACKAGE_DIR),
                                                              environment.get('PYTHONPATH', '')]))
    process = subprocess.Popen(argv, env=environment, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    graph = Graph('/sim_subprocess')
    try:
        clients = graph.clients()
        reference = CarFlagRunEnv(goal_region='ring', episode_steps=25)  # what the YAML + -p override say
        feedbacks = drive_lock_step_episode(clients, reference, seed=9, steps=25)
        assert feedbacks[-1].truncated, f'episode_steps from the command line not applied ({how})'
        reference.close()
    finally:
        graph.close()
        process.send_signal(signal.SIGINT)
        try:
            output, _ = process.communicate(timeout=20.0)
        except subprocess.TimeoutExpired:
            process.kill()
            output, _ = process.communicate()
            pytest.fail(f'sim ({how}) did not exit within 20 s of SIGINT:\n{output}')
    assert process.returncode == 0, f'sim ({how}) exited with {process.returncode}:\n{output}'
    assert 'CarFlagRun ready (lock-step mode' in output


@pytest.fixture
def real_time_sim():
    graph = Graph('/sim_rt')
    sim = SimNode(namespace='/sim_rt', context=graph.context,
                  parameter_overrides=[Parameter('real_time', value=True)])
    graph.add_node(sim)
    yield graph, sim
    graph.executor.remove_node(sim)
    sim.destroy_node()
    graph.close()


# Wall-clock rates: a machine starved for seconds (seen once in CI: 10 Hz for one window) cannot show them, a
# broken timer fails every attempt. Reruns tell the two apart, as in test_graph_realtime.
REAL_TIME = pytest.mark.flaky(reruns=2, reruns_delay=2)


@REAL_TIME
def test_real_time_mode_publishes_at_20_hz_and_refuses_lock_step(real_time_sim):
    graph, sim = real_time_sim
    odometry = graph.subscribe(Odometry, 'odom')
    assert wait_until(lambda: sim.odom_pub.get_subscription_count() >= 1, timeout=10.0)
    assert wait_until(lambda: len(odometry) >= 2, timeout=5.0)
    start = len(odometry)
    assert wait_until(lambda: len(odometry) >= start + 40, timeout=5.0), 'fewer than 40 odometry messages in 5 s'
    window = odometry[start:start + 41]
    rate = (len(window) - 1) / (window[-1][0] - window[0][0])
    assert 18.0 <= rate <= 22.0, f'odometry at {rate:.1f} Hz'
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in window]
    periods = np.diff(stamps)
    assert np.median(periods) == pytest.approx(0.05, abs=0.005)
    clients = graph.clients()
    refused = call(clients['step'], Step.Request(command=command(1.0, 0.0)))
    assert not refused.success and 'lock-step' in refused.message


@REAL_TIME
def test_watchdog_brakes_when_commands_stop(real_time_sim):
    graph, sim = real_time_sim
    feedback = graph.subscribe(StepFeedback, 'step_feedback')
    cmd_pub = graph.node.create_publisher(CarCommand, 'cmd', 10)
    assert wait_until(lambda: cmd_pub.get_subscription_count() >= 1 and
                      sim.feedback_pub.get_subscription_count() >= 1, timeout=10.0)
    streaming = {'on': True, 'last_sent': 0.0}

    def send():
        if streaming['on']:
            cmd_pub.publish(command(2.0, 0.0))
            streaming['last_sent'] = time.monotonic()
    timer = graph.node.create_timer(0.05, send)
    # Driven at 2 m/s by a 20 Hz command stream (reaches ~2 m/s in about a second).
    assert wait_until(lambda: sum(f.command.velocity == 2.0 for _, f in feedback) >= 20, timeout=5.0)
    assert wait_until(lambda: sim.env.car_state().forward_speed > 1.6, timeout=5.0)
    assert all(f.command.source == CarCommand.SOURCE_EXTERNAL for _, f in feedback[-10:]), \
        'the watchdog braked while commands were streaming at 20 Hz'

    streaming['on'] = False
    timer.cancel()
    stopped_at = time.monotonic()
    assert wait_until(lambda: feedback and feedback[-1][1].command.source == CarCommand.SOURCE_FALLBACK,
                      timeout=2.0), 'the watchdog never took over'
    first_fallback = next(t for t, f in feedback
                          if t > streaming['last_sent'] and f.command.source == CarCommand.SOURCE_FALLBACK)
    silence = first_fallback - streaming['last_sent']
    assert 0.2 <= silence <= 0.45, f'braked after {silence:.3f} s of silence (watchdog_timeout 0.2 s)'
    assert feedback[-1][1].command.velocity == 0.0
    assert wait_until(lambda: abs(sim.env.car_state().forward_speed) < 0.05, timeout=3.0), \
        f'still moving at {sim.env.car_state().forward_speed:.2f} m/s {time.monotonic() - stopped_at:.1f} s later'

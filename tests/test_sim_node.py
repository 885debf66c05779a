"""Integration tests of the coto_sim `sim` node over real DDS: lock-step episodes through its services (node
in this process, and node started by `ros2 run`), real-time stepping and watchdog.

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
from coto_interfaces.msg import CarCommand, Observation, StepFeedback  # noqa: E402
from coto_interfaces.srv import Reset, Simulate, Step  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.time import Time  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from coto_sim.car_flag_run import CarFlagRunEnv  # noqa: E402
from coto_sim.sim_node import SimNode  # noqa: E402
from coto_ros.background_node import BackgroundNode  # noqa: E402
from graph_harness import call_idempotent, wait_on_future, wait_until  # noqa: E402

pytestmark = pytest.mark.graph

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
    transforms = graph.subscribe(TFMessage, 'tf')
    clock = graph.subscribe(Clock, '/clock')
    feedback_topic = graph.subscribe(StepFeedback, 'step_feedback')
    clients = graph.clients()
    assert wait_until(lambda: sim.odom_pub.get_subscription_count() >= 1 and sim.tf_pub.get_subscription_count() >= 1
                      and sim.feedback_pub.get_subscription_count() >= 1, timeout=10.0)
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
    # /tf carries the same pose as odom -> base_link, with the same stamp (RViz and Foxglove place the car by it).
    assert wait_until(lambda: len(transforms) >= 61, timeout=10.0)
    (last_transform,) = transforms[-1][1].transforms
    assert (last_transform.header.frame_id, last_transform.child_frame_id) == ('odom', 'base_link')
    assert last_transform.header.stamp == last_odometry.header.stamp
    assert last_transform.transform.translation.x == last_odometry.pose.pose.position.x
    assert last_transform.transform.translation.y == last_odometry.pose.pose.position.y
    assert last_transform.transform.rotation == last_odometry.pose.pose.orientation
    assert wait_until(lambda: clock and clock[-1][1].clock.sec == 3, timeout=5.0)  # 60 x 0.05 s
    assert [f.step for _, f in feedback_topic[-60:]] == list(range(1, 61))
    reference.close()


def test_a_volatile_topic_is_published_only_while_someone_subscribes_and_the_latched_goal_always(
        in_process_lock_step):
    """A message on a volatile topic that nobody subscribes to is lost anyway: the sim neither builds nor publishes
    it (in lock-step those publications take CPU from the step's other nodes); goal is latched and always sent."""
    graph, sim = in_process_lock_step
    published: list[str] = []
    for publisher in (sim.odom_pub, sim.tf_pub, sim.goal_pub, sim.observation_pub, sim.state_pub, sim.feedback_pub,
                      sim.clock_pub):
        def spy(message, publisher=publisher, publish=publisher.publish):
            published.append(publisher.topic_name)
            publish(message)
        publisher.publish = spy
    ours = ('/sim_inproc/odom', '/sim_inproc/goal', '/sim_inproc/observation', '/sim_inproc/car_state',
            '/sim_inproc/step_feedback')       # /tf and /clock are global: another node of the domain may listen

    def published_of_ours() -> list[str]:
        return [topic for topic in published if topic in ours]
    assert all(sim.count_subscribers(topic) == 0 for topic in ours)
    sim._reset(3)
    sim._step(command(1.0, 0.1))
    assert published_of_ours() == ['/sim_inproc/goal', '/sim_inproc/goal'], published

    odometry = graph.subscribe(Odometry, 'odom')
    feedback = graph.subscribe(StepFeedback, 'step_feedback')
    assert wait_until(lambda: sim.odom_pub.get_subscription_count() == 1 and
                      sim.feedback_pub.get_subscription_count() == 1, timeout=10.0), 'no discovery'
    published.clear()
    sim._step(command(1.0, 0.1))
    assert published_of_ours() == ['/sim_inproc/odom', '/sim_inproc/goal', '/sim_inproc/step_feedback'], published
    assert wait_until(lambda: len(odometry) == 1 and len(feedback) == 1, timeout=10.0)
    assert feedback[0][1].step == 2 and odometry[0][1].header.stamp == feedback[0][1].header.stamp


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


def test_publications_left_for_after_an_answer_are_not_lost_at_shutdown():
    """A reset answered just before the node is destroyed still publishes its state (the executor never ran the
    after-answer timer here: the node is not spun)."""
    graph = Graph('/sim_flush')
    try:
        observations = graph.subscribe(Observation, '/sim_flush/observation')
        sim = SimNode(namespace='/sim_flush', context=graph.context)
        assert wait_until(lambda: graph.node.count_publishers('/sim_flush/observation') == 1
                          and sim.count_subscribers('/sim_flush/observation') == 1, timeout=10.0), 'no discovery'
        reference = CarFlagRunEnv()
        expected = reference.reset(seed=7)[0].tolist()
        reference.close()
        sim._reset(7, after_answer=True)
        assert sim._after_answer.pending == 1
        sim.destroy_node()
        assert wait_until(lambda: any(observation_values(message) == expected for _, message in observations),
                          timeout=10.0), 'the answered reset\'s observation was lost'
    finally:
        graph.close()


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


WATCHDOG = 0.2           # the sim's default watchdog_timeout_s [s]
PERIOD = 0.05            # its control period [s]


def stamp_seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def test_real_time_mode_steps_on_its_own_clock_and_refuses_lock_step(real_time_sim):
    """Real time: the sim steps on its timer with nobody calling it, never faster than its control period,
    and stamps in wall-clock time; the step service is refused. (How close to 20 Hz a machine lets it run
    is bench/sim_rate.py's to measure: a rate asserted here would measure the machine's load.)"""
    graph, sim = real_time_sim
    odometry = graph.subscribe(Odometry, 'odom')
    assert wait_until(lambda: sim.odom_pub.get_subscription_count() >= 1, timeout=30.0)
    assert wait_until(lambda: len(odometry) >= 2, timeout=30.0), 'the real-time sim never published'
    # The clock read first and last: the steps counted lie within the time counted.
    counted_from = time.monotonic()
    start, steps_from, observed_from = len(odometry), sim.control_steps_taken, time.time()
    assert wait_until(lambda: sim.control_steps_taken >= steps_from + 40 and len(odometry) >= start + 40,
                      timeout=60.0), f'{sim.control_steps_taken - steps_from} steps in 60 s: the timer does not step'
    steps, counted = sim.control_steps_taken - steps_from, time.monotonic() - counted_from
    observed_to = time.time()
    # Never faster than the control period: the timer's ticks lie on a fixed 50 ms grid, and a late tick is
    # followed by the next grid point, never by a burst of catch-up ticks (a loaded machine only loses some).
    assert steps <= counted / PERIOD + 3, f'{steps} steps in {counted:.3f} s: faster than one per {PERIOD} s'
    stamps = [stamp_seconds(m.header.stamp) for _, m in odometry[start:start + 40]]
    # Stamped in wall-clock time (lock-step stamps are simulated time, seconds after zero), in order.
    assert observed_from - 5.0 <= stamps[0] and stamps[-1] <= observed_to + 1.0, (stamps[0], stamps[-1])
    assert all(b > a for a, b in zip(stamps, stamps[1:])), 'odometry stamps not strictly increasing'
    clients = graph.clients()
    refused = call(clients['step'], Step.Request(command=command(1.0, 0.0)))
    assert not refused.success and 'lock-step' in refused.message


def stamped_command(velocity: float, steering: float) -> CarCommand:
    """A command stamped with the wall-clock time just before it is published: the sim echoes the stamp in
    its step feedback, which tells which command each step executed and bounds when the sim received it."""
    message = command(velocity, steering)
    message.header.stamp = Time(nanoseconds=time.time_ns()).to_msg()
    return message


def test_watchdog_brakes_when_commands_stop(real_time_sim):
    """Driven by a 20 Hz stream, then silence: the sim brakes at its first control tick after watchdog_timeout_s
    of silence, never before, and stops the car.

    Judged on the sim's own stamps, not on when this process heard of it: the executed command carries the
    stamp its sender gave it just before publishing (so the sim received it later), a braking step the
    stamp of the sim's decision. A loaded machine can starve the sender here for longer than the timeout;
    the sim then rightly brakes, and the driving phase only requires that the car follows the stream."""
    graph, sim = real_time_sim
    feedback = graph.subscribe(StepFeedback, 'step_feedback')
    cmd_pub = graph.node.create_publisher(CarCommand, 'cmd', 10)
    assert wait_until(lambda: cmd_pub.get_subscription_count() >= 1 and
                      sim.feedback_pub.get_subscription_count() >= 1, timeout=30.0)
    streaming = {'on': True}
    sending = threading.Lock()

    def send():
        with sending:
            if streaming['on']:
                cmd_pub.publish(stamped_command(2.0, 0.0))
    graph.node.create_timer(PERIOD, send)     # ticks until the graph is closed
    # Driven at 2 m/s by the stream (reaches ~2 m/s in about a second of simulated time).
    assert wait_until(lambda: sum(f.command.velocity == 2.0 for _, f in feedback) >= 20, timeout=60.0), \
        'the sim did not execute the streamed commands'
    assert wait_until(lambda: sim.env.car_state().forward_speed > 1.6, timeout=60.0), \
        f'the car did not follow the 2 m/s stream: {sim.env.car_state().forward_speed:.2f} m/s'

    with sending:            # from here on nothing is sent
        streaming['on'] = False
    # (The timer is left to tick idle: cancelled from this thread, it can be taken by the background
    # MultiThreadedExecutor between its readiness check and its call, and rclpy then raises "timer is canceled"
    # in the spin thread, which stops the sim's clock too.)
    # Every command sent is in the sim's queue once acknowledged (delivery goes through the transport).
    assert cmd_pub.wait_for_all_acked(Duration(seconds=30.0)), 'the sim never acknowledged the last commands'
    stopped_at_step = sim.control_steps_taken
    # The next tick has taken the last command; ten ticks later it is older than the timeout (ten ticks span
    # at least eight periods): from then on every step brakes. Wait until one of those steps has been heard.
    assert wait_until(lambda: sim.control_steps_taken >= stopped_at_step + 10, timeout=60.0), \
        'the sim stopped stepping'
    braking_since = time.time()
    assert wait_until(lambda: feedback and stamp_seconds(feedback[-1][1].header.stamp) > braking_since,
                      timeout=30.0), 'no step feedback after the stream stopped'
    steps = [f for _, f in feedback]
    last_driven = max(i for i, f in enumerate(steps) if f.command.source == CarCommand.SOURCE_EXTERNAL)
    first_brake = steps[last_driven + 1]
    assert first_brake.command.source == CarCommand.SOURCE_FALLBACK and first_brake.command.velocity == 0.0
    # Never before the timeout: the sim received the last command after its stamp, and decided to brake
    # (the fallback command's stamp) more than watchdog_timeout_s after receiving it.
    silence = stamp_seconds(first_brake.command.header.stamp) - stamp_seconds(steps[last_driven].command.header.stamp)
    # (1 ms: the stamps are system time, the watchdog's steady clock may be slewed against it.)
    assert silence >= WATCHDOG - 0.001, f'braked after {silence:.3f} s of silence (watchdog_timeout_s {WATCHDOG} s)'
    # At the first tick after it: within the timeout the last command is executed at most once per control
    # period of the timer's grid (a tick may run late, never early; missed ticks are not caught up), so a
    # watchdog that waited longer than its timeout would repeat it more often than this.
    last_stamp = steps[last_driven].command.header.stamp
    repeats = sum(f.command.header.stamp == last_stamp for f in steps)
    assert repeats <= round(WATCHDOG / PERIOD) + 3, \
        f'the last command was executed {repeats} times before the brake: the watchdog waited too long'
    assert all(f.command.source == CarCommand.SOURCE_FALLBACK and f.command.velocity == 0.0
               for f in steps[last_driven + 1:])
    stopped_at = time.monotonic()
    assert wait_until(lambda: abs(sim.env.car_state().forward_speed) < 0.05, timeout=30.0), \
        f'still moving at {sim.env.car_state().forward_speed:.2f} m/s {time.monotonic() - stopped_at:.1f} s later'


def test_watchdog_counts_commands_queued_while_the_sim_itself_was_stalled(real_time_sim):
    """A stall of the sim (a starved process, a long step) is not silence of its commander.

    The sim's control loop is held for three watchdog timeouts (the test holds its world lock, as a long
    step would); a command is published meanwhile and waits in the sim's queue. When the loop runs again the
    overdue tick must execute that command - the commander is alive - instead of braking on the age of the
    last command it had dispatched before the stall."""
    graph, sim = real_time_sim
    feedback = graph.subscribe(StepFeedback, 'step_feedback')
    cmd_pub = graph.node.create_publisher(CarCommand, 'cmd', 10)
    assert wait_until(lambda: cmd_pub.get_subscription_count() >= 1 and
                      sim.feedback_pub.get_subscription_count() >= 1, timeout=30.0)
    before = stamped_command(1.0, 0.0)
    cmd_pub.publish(before)
    assert wait_until(lambda: any(f.command.header.stamp == before.header.stamp for _, f in feedback),
                      timeout=30.0), 'the sim never executed the first command'
    with sim._env_lock:
        stalled_from = time.monotonic()
        # The stall is the stimulus (its length is what the watchdog judges), not a wait for an event.
        time.sleep(3 * WATCHDOG)
        queued = stamped_command(1.5, 0.1)
        cmd_pub.publish(queued)
        # Delivered into the sim's queue (it acknowledges what it has received), not yet dispatched.
        assert cmd_pub.wait_for_all_acked(Duration(seconds=30.0)), 'the sim never received the queued command'
        released_at = time.time()
        stalled_for = time.monotonic() - stalled_from
    assert wait_until(lambda: any(stamp_seconds(f.header.stamp) > released_at for _, f in feedback), timeout=30.0), \
        'the sim did not step after the stall'
    first_after = next(f for _, f in feedback if stamp_seconds(f.header.stamp) > released_at)
    assert first_after.command.source == CarCommand.SOURCE_EXTERNAL and \
        first_after.command.header.stamp == queued.header.stamp, \
        (f'after a {stalled_for:.2f} s stall of the sim the first step executed {first_after.command} instead of '
         'the command queued during the stall')

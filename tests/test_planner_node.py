"""The planner node answers plan requests, rejects malformed ones and keeps serving, and exits cleanly."""

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from coto_interfaces.msg import CarCommand  # noqa: E402
from coto_interfaces.srv import Plan  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from coto_planner.planner_node import PlannerNode  # noqa: E402
from graph_harness import call_idempotent, interrupt_and_read  # noqa: E402
from test_hostile_planner_core import RESET_SEED_1_GOAL, RESET_SEED_1_STATE  # noqa: E402

pytestmark = pytest.mark.graph

REPO = Path(__file__).resolve().parents[1]
PLANNER_YAML = REPO / 'ros_ws' / 'src' / 'coto_planner' / 'config' / 'planner.yaml'
TIMEOUT_S = 20.0


@pytest.fixture
def graph():
    """A private context with the planner node, a client node and one executor spinning both."""
    context = rclpy.Context()
    rclpy.init(context=context)
    # A generous time budget: these tests are about the service, not speed (a late solve is degraded).
    planner = PlannerNode(context=context, parameter_overrides=[Parameter('time_budget_s', value=1.0)])
    client_node = rclpy.create_node('planner_test_client', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(planner)
    executor.add_node(client_node)
    client = client_node.create_client(Plan, 'plan')
    try:
        yield planner, client_node, client, executor
    finally:
        executor.shutdown()
        client_node.destroy_node()
        planner.destroy_node()
        rclpy.shutdown(context=context)


def _request(x=0.0, y=0.0, yaw=0.0, steering=0.0, goal=(3.0, 1.0), frame='odom', cold_start=False):
    request = Plan.Request()
    request.state.header.frame_id = frame
    request.state.x, request.state.y, request.state.yaw = x, y, yaw
    request.state.steering_angle = steering
    request.goal.x, request.goal.y = goal
    request.cold_start = cold_start
    return request


def _call(executor, client, request):
    assert client.wait_for_service(timeout_sec=TIMEOUT_S), 'plan service did not appear'
    response = call_idempotent(client, request, lambda future, seconds: executor.spin_until_future_complete(
        future, timeout_sec=seconds), timeout=3 * TIMEOUT_S)
    assert response is not None, f'plan service did not answer in {3 * TIMEOUT_S:.0f} s'
    return response


def _subscribe_paths(planner, client_node, executor) -> list:
    """A planned_path subscription the planner has discovered (it builds paths only while someone listens)."""
    received = []
    client_node.create_subscription(PathMsg, 'planned_path', received.append, 10)
    deadline = time.monotonic() + TIMEOUT_S
    while planner._path_publisher.get_subscription_count() == 0:
        assert time.monotonic() < deadline, 'the planner never saw the planned_path subscription'
        executor.spin_once(timeout_sec=0.05)
    return received


def test_plan_request_is_answered_with_command_and_path(graph):
    planner, client_node, client, executor = graph
    received = _subscribe_paths(planner, client_node, executor)
    response = _call(executor, client, _request(goal=(3.0, 1.0)))
    assert response.success, response.message
    assert response.solver_success and not response.degraded
    assert response.command.source == CarCommand.SOURCE_TO
    assert response.command.velocity > 1.0          # goal ahead-left: drive forward...
    assert 0.0 < response.command.steering_angle <= 0.7  # ...turning left
    n = planner.config.horizon_steps
    assert len(response.path.poses) == n + 1
    assert response.path.header.frame_id == 'odom'
    first, last = response.path.poses[0].pose.position, response.path.poses[-1].pose.position
    assert (first.x, first.y) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert math.hypot(last.x - 3.0, last.y - 1.0) < math.hypot(3.0, 1.0) - 1.0
    assert 0.0 < response.solve_time < 1.0
    assert 0.0 < response.time_to_goal < 10.0 and math.isfinite(response.cost)
    assert response.iterations > 0
    # The same plan is published for viewers.
    deadline = time.monotonic() + TIMEOUT_S
    while not received and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    assert received and len(received[0].poses) == n + 1


def test_omit_path_leaves_the_answer_without_a_path_and_every_plan_is_still_published(graph):
    """A caller that does not read the path (the arbiter) asks for none; viewers still get every plan's path,
    in the order of the plans, each as it would have been in the answer."""
    planner, client_node, client, executor = graph
    received = _subscribe_paths(planner, client_node, executor)
    with_path = _call(executor, client, _request(goal=(3.0, 1.0), cold_start=True))
    request = _request(goal=(3.0, 1.0), cold_start=True)
    request.omit_path = True
    without_path = _call(executor, client, request)
    assert with_path.success and without_path.success, (with_path.message, without_path.message)
    assert len(with_path.path.poses) == planner.config.horizon_steps + 1
    assert len(without_path.path.poses) == 0 and without_path.path.header.frame_id == ''
    assert list(without_path.planned_velocities) == list(with_path.planned_velocities)
    assert list(without_path.planned_steering_angles) == list(with_path.planned_steering_angles)
    deadline = time.monotonic() + TIMEOUT_S
    while len(received) < 2 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    assert len(received) == 2, f'{len(received)} planned paths published for 2 plans'
    for published in received:     # the same cold plan twice: the same path, that of the first answer
        assert published == with_path.path


def test_no_path_is_built_while_nobody_subscribes_to_planned_path(graph):
    """planned_path is volatile: a path published to nobody is lost, so none is built or queued for it."""
    planner, client_node, client, executor = graph
    built = []
    build_path = planner._path_message
    planner._path_message = lambda plan, stamp: built.append(build_path(plan, stamp)) or built[-1]
    request = _request(cold_start=True)
    request.omit_path = True
    assert _call(executor, client, request).success
    for _ in range(5):
        executor.spin_once(timeout_sec=0.01)
    assert built == [] and planner._after_answer.pending == 0
    received = _subscribe_paths(planner, client_node, executor)
    assert _call(executor, client, request).success
    deadline = time.monotonic() + TIMEOUT_S
    while not received and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    assert len(built) == 1 and received == built


@pytest.mark.parametrize('request_kwargs, complaint', [
    (dict(yaw=float('nan')), 'yaw'),
    (dict(x=float('inf')), 'x'),
    (dict(goal=(float('nan'), 1.0)), 'goal'),
    (dict(frame='map'), 'frame'),
])
def test_malformed_request_is_rejected_and_the_node_keeps_serving(graph, request_kwargs, complaint):
    _, _, client, executor = graph
    rejected = _call(executor, client, _request(**request_kwargs))
    assert not rejected.success
    assert complaint in rejected.message
    assert len(rejected.path.poses) == 0
    served = _call(executor, client, _request())
    assert served.success and served.solver_success


def test_parameter_change_rebuilds_the_optimizer_and_invalid_ones_are_refused(graph):
    planner, _, client, executor = graph
    result = planner.set_parameters([Parameter('horizon_steps', value=10)])[0]
    assert result.successful, result.reason
    assert len(_call(executor, client, _request(cold_start=True)).path.poses) == 11
    # Outside the declared range, and a valid value that makes the set inconsistent: both refused.
    assert not planner.set_parameters([Parameter('horizon_steps', value=0)])[0].successful
    assert not planner.set_parameters([Parameter('velocity_command_stage', value=10)])[0].successful
    assert not planner.set_parameters([Parameter('solver', value='snopt')])[0].successful
    assert planner.config.horizon_steps == 10
    assert _call(executor, client, _request()).success


@pytest.mark.slow
def test_past_the_failure_limit_requests_are_answered_degraded_without_a_solve(graph):
    """With the warm-start rule off, the far warm plan spins fatrop past the hard bound: after
    failed_solve_limit such abandoned solves the node answers from the previous plan with the "solver paused"
    status; a run-time change of the limit takes effect without a new worker."""
    planner, _, client, executor = graph
    changes = [Parameter('warm_start_max_offset_m', value=1e7), Parameter('solve_timeout_s', value=2.0),
               Parameter('time_budget_s', value=2.0), Parameter('failed_solve_limit', value=2),
               Parameter('failed_solve_window_s', value=3600.0)]
    assert all(result.successful for result in planner.set_parameters(changes))
    def seed_1(cold_start=False, **changes):    # the reset(seed=1) car, every field (the hang needs them)
        request = _request(goal=RESET_SEED_1_GOAL, cold_start=cold_start)
        for name, value in dict(RESET_SEED_1_STATE, **changes).items():
            setattr(request.state, name, float(value))
        return request
    for _ in range(2):
        deadline = time.monotonic() + 120.0      # served by a (replacement) worker again
        while not _call(executor, client, seed_1(cold_start=True)).solver_success:
            assert time.monotonic() < deadline, 'no worker served a plan again'
        hung = _call(executor, client, seed_1(x=1e6))
        assert hung.success and hung.degraded and 'hard bound' in hung.status, hung.status
    for _ in range(3):
        paused = _call(executor, client, seed_1())
        assert paused.success and paused.degraded and not paused.solver_success, paused.status
        assert paused.status.startswith('solver paused') and 'failed_solve_limit=2' in paused.message
        assert paused.iterations == 0 and len(paused.planned_velocities) == planner.config.horizon_steps
    assert planner.paused_answers == 3 and planner.restarts == 2
    worker = planner._planner.worker_pid
    assert planner.set_parameters([Parameter('failed_solve_limit', value=0)])[0].successful
    assert planner._planner.worker_pid == worker       # the limit alone: the same worker serves on
    resumed = _call(executor, client, seed_1())
    assert resumed.success and not resumed.status.startswith('solver paused'), resumed.status
    assert planner.paused_answers == 3
    assert not planner.set_parameters([Parameter('failed_solve_window_s', value=0.0)])[0].successful

def _node_environment():
    env = dict(os.environ)
    src = REPO / 'ros_ws' / 'src'
    env['PYTHONPATH'] = os.pathsep.join([str(src / 'coto_planner'), str(src / 'coto_sim'),
                                         env.get('PYTHONPATH', '')])
    return env


def test_planner_executable_loads_yaml_serves_and_exits_cleanly_on_sigint():
    process = subprocess.Popen(
        [sys.executable, '-m', 'coto_planner.planner_node', '--ros-args', '--params-file', str(PLANNER_YAML),
         '-p', 'horizon_steps:=15', '-p', 'time_budget_s:=1.0'],
        env=_node_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('planner_subprocess_client', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        client = node.create_client(Plan, 'plan')
        response = _call(executor, client, _request(goal=(-2.0, 2.0)))
        assert response.success and len(response.path.poses) == 16
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        output = interrupt_and_read(process, 'planner', TIMEOUT_S)
    assert process.returncode == 0, output
    assert 'planner ready' in output


def test_planner_executable_refuses_an_out_of_range_parameter():
    completed = subprocess.run(
        [sys.executable, '-m', 'coto_planner.planner_node', '--ros-args', '-p', 'horizon_steps:=0'],
        env=_node_environment(), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert completed.returncode == 2
    assert 'horizon_steps' in completed.stderr

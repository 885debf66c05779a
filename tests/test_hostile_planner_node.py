"""Hostile input for the `planner` node, each against a planner process of its own.

* The warm plan that hung the node for good (x = 1e6 m, then x = 117126.87 m with yaw_rate = -6.35e5 after a
  cold plan from the reset(seed=1) state) is answered, and so is the next request.
* With the warm-start rule switched off (``warm_start_max_offset_m``) the same request reaches fatrop's
  endless loop: it is answered degraded past the hard bound (``solve_timeout_s``), the worker is replaced,
  and the node serves on. SIGINT or SIGTERM mid-solve stops the node at once (the bound is ten minutes
  there: the node does not wait for it), and its worker with it.
* A flood of long frame ids costs one short warning per period, not a copy of each: the log stays small
  and the node's memory within a stated bound; bursts of 1 MiB frame ids raise it to a plateau, not more.
* Smaller fields: a stamp at the end of int32 saturates instead of wrapping, goal.z must be finite, an
  embedded NUL never reaches the node (rclpy ends the string there), ``service_queue_depth`` is read-only.
"""
from __future__ import annotations

import math
import os
import signal
import time

import pytest

rclpy = pytest.importorskip('rclpy')
from rcl_interfaces.srv import GetParameters  # noqa: E402

from coto_interfaces.srv import Plan  # noqa: E402

from graph_harness import rss_bytes, NodeProcess, Probe, node_environment, wait_until  # noqa: E402
from test_hostile_planner_core import (HOSTILE_STATES, RESET_SEED_1_GOAL, RESET_SEED_1_STATE, cpu_ticks,  # noqa: E402
                                       pid_alive)

pytestmark = [pytest.mark.graph, pytest.mark.slow]

ANSWER_TIMEOUT_S = 60.0     # generous: a loaded 2-core machine; what is asserted is that an answer comes
EXIT_TIMEOUT_S = 15.0       # a node asked to stop mid-solve; far below the ten-minute bound it runs with
MiB = 1024 * 1024


def request(fields: dict, goal=RESET_SEED_1_GOAL, cold_start=False, frame='odom') -> Plan.Request:
    message = Plan.Request(cold_start=cold_start)
    message.state.header.frame_id = frame
    for name, value in fields.items():
        setattr(message.state, name, float(value))
    message.goal.x, message.goal.y = (float(value) for value in goal)
    return message


def children(pid: int) -> list[int]:
    found = []
    for task in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{task}/children') as listing:
                found += [int(child) for child in listing.read().split()]
        except OSError:
            pass
    return found


class Planner:
    """A planner process in its own namespace and a probe with a plan client."""

    def __init__(self, tmp_path, *parameters: str) -> None:
        self.namespace = f'/hostile_planner_{os.getpid()}_{tmp_path.name}'
        args = ['-r', f'__ns:={self.namespace}', '-p', 'time_budget_s:=1.0']
        for parameter in parameters:
            args += ['-p', parameter]
        self.node = NodeProcess('planner', 'planner', args, tmp_path, env=node_environment(udp_only=True)).start()
        self.probe = Probe('hostile_planner_probe', self.namespace)
        self.client = self.probe.client(Plan, 'plan', timeout=ANSWER_TIMEOUT_S)

    def call(self, message: Plan.Request, timeout: float = ANSWER_TIMEOUT_S) -> Plan.Response:
        response = self.probe.call(self.client, message, timeout=timeout)
        assert response is not None, f'plan did not answer within {timeout} s:\n{self.node.log()[-3000:]}'
        return response

    def close(self) -> None:
        self.probe.close()
        if self.node.alive:
            self.node.kill()


@pytest.fixture
def planner_factory(tmp_path):
    started = []

    def start(*parameters: str, name: str = 'planner') -> Planner:
        directory = tmp_path / f'{name}{len(started)}'
        planner = Planner(directory, *parameters)
        started.append(planner)
        return planner
    try:
        yield start
    finally:
        for planner in started:
            planner.close()


def assert_served(response: Plan.Response) -> None:
    assert response.success, response.message
    assert math.isfinite(response.command.velocity) and abs(response.command.velocity) <= 3.0
    assert math.isfinite(response.command.steering_angle) and abs(response.command.steering_angle) <= 0.7


def test_the_warm_plans_that_hung_the_node_are_answered_and_the_next_is_served(planner_factory):
    planner = planner_factory()
    first = planner.call(request(RESET_SEED_1_STATE, cold_start=True))
    assert_served(first)
    assert first.solver_success, first.status
    for hostile in HOSTILE_STATES:
        far = planner.call(request(hostile))
        assert_served(far)
        assert 'from the warm start' in far.status, far.status
        back = planner.call(request(RESET_SEED_1_STATE))
        assert_served(back)
        assert back.solver_success, back.status
    assert 'abandoned' not in planner.node.log()
    assert planner.node.interrupt() == 0, planner.node.log()[-3000:]


def test_a_solve_past_the_hard_bound_is_answered_degraded_and_the_node_serves_on(planner_factory):
    # The warm-start rule off: the request reaches the solver's endless loop, only the hard bound ends it.
    planner = planner_factory('warm_start_max_offset_m:=10000000.0', 'solve_timeout_s:=1.0')
    assert planner.call(request(RESET_SEED_1_STATE, cold_start=True)).solver_success
    late = planner.call(request(HOSTILE_STATES[0]))
    assert late.success and late.degraded and not late.solver_success, late.status
    assert 'hard bound' in late.message and 'previous plan shifted' in late.message, late.message
    assert len(late.planned_velocities) == len(late.planned_steering_angles) == 20 and len(late.path.poses) == 21
    # Served again: first (while the replacement starts) degraded, then by the solver.
    deadline = time.monotonic() + 120.0
    while True:
        response = planner.call(request(RESET_SEED_1_STATE))
        assert_served(response)
        if response.solver_success:
            break
        assert time.monotonic() < deadline, f'never served by the solver again: {response.status}'
    assert 'hard bound' in planner.node.log()
    assert planner.node.interrupt() == 0, planner.node.log()[-3000:]


def spinning_worker(planner: Planner) -> int:
    """Send the hanging request without waiting for it; the node's worker once it burns CPU in the solve."""
    assert planner.call(request(RESET_SEED_1_STATE, cold_start=True)).solver_success
    workers = children(planner.node.pid)
    assert len(workers) == 1, workers
    spent = cpu_ticks(workers[0])
    planner.client.call_async(request(HOSTILE_STATES[0]))
    assert wait_until(lambda: cpu_ticks(workers[0]) > spent + 50, 60.0), 'the worker never got into the solve'
    return workers[0]


@pytest.mark.parametrize('signal_number', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_the_node_stops_mid_solve_on_a_signal(planner_factory, signal_number):
    planner = planner_factory('warm_start_max_offset_m:=10000000.0', 'solve_timeout_s:=600.0')
    worker = spinning_worker(planner)
    sent = time.monotonic()
    planner.node.process.send_signal(signal_number)
    try:
        code = planner.node.process.wait(timeout=EXIT_TIMEOUT_S)
    except Exception:
        raise AssertionError(f'the planner ignored {signal_number!r} mid-solve for {EXIT_TIMEOUT_S} s:\n'
                             f'{planner.node.log()[-3000:]}') from None
    stopped_after = time.monotonic() - sent
    assert code == 0, planner.node.log()[-3000:]
    assert stopped_after < EXIT_TIMEOUT_S
    assert wait_until(lambda: not pid_alive(worker), 30.0), 'the worker outlived its node'


def test_a_killed_node_takes_its_spinning_worker_with_it(planner_factory):
    planner = planner_factory('warm_start_max_offset_m:=10000000.0', 'solve_timeout_s:=600.0')
    worker = spinning_worker(planner)
    planner.node.kill()
    assert wait_until(lambda: not pid_alive(worker), 30.0), 'the worker outlived its SIGKILLed node'


#: The hostile pass: 300 requests with long frame ids, 35 of them 16 MB (here 10 of 16 MB and 290 of up to
#: 256 KiB: the same per-request cost in the log, a tenth of the traffic for a loaded test machine).
HUGE_FRAME_IDS = 10
HUGE_FRAME_ID_LENGTH = 16 * MiB
LONG_FRAME_IDS = 290
#: Stated bounds: a flood of rejections adds at most this much to the node's log and to its memory.
LOG_GROWTH_BOUND = 64 * 1024
RSS_GROWTH_BOUND = 128 * MiB


def test_a_flood_of_long_frame_ids_costs_one_short_line_per_period(planner_factory):
    planner = planner_factory()
    assert_served(planner.call(request(RESET_SEED_1_STATE, cold_start=True)))
    log_before = len(planner.node.log())
    rss_before = rss_bytes(planner.node.pid)
    lengths = [HUGE_FRAME_ID_LENGTH] * HUGE_FRAME_IDS + [257 + 907 * k % (256 * 1024) for k in range(LONG_FRAME_IDS)]
    for index, length in enumerate(lengths):
        refused = planner.call(request(RESET_SEED_1_STATE, frame='x' * length))
        assert not refused.success and 'frame_id' in refused.message, refused.message[:200]
        assert len(refused.message) <= 300 and not refused.planned_velocities, len(refused.message)
        if index % 50 == 0:
            assert_served(planner.call(request(RESET_SEED_1_STATE)))
    assert_served(planner.call(request(RESET_SEED_1_STATE)))
    log = planner.node.log()
    growth = len(log) - log_before
    assert growth < LOG_GROWTH_BOUND, growth
    assert 'xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx' not in log
    assert 'more rejected' in log or log.count('rejected') >= 1
    rss_growth = rss_bytes(planner.node.pid) - rss_before
    assert rss_growth < RSS_GROWTH_BOUND, f'RSS grew by {rss_growth / MiB:.0f} MiB'
    assert planner.node.interrupt() == 0, planner.node.log()[-3000:]


#: The sequence that grew the planner's memory in the 10-minute hostile soak
#: (results/archive/soak-hostile-planner-memory/README.md): plan requests with 1 MiB frame ids, several in flight
#: at once. Without them the planner's RSS stays flat under the same client (bench/hostile.py --plan-kinds).
BURST = 10                     # requests in flight at once (the default service_queue_depth)
BURSTS = 24
#: Stated bound: once the first half of the bursts has been answered, the second half adds at most this much
#: to the planner's resident memory. What the first half adds (a few MiB, more on a loaded machine) is the
#: high-water mark of the buffers below rclpy that held the largest requests at once, reused afterwards; a
#: planner that kept anything per request (a frame id, a message, a log record) would add 120 MiB here.
PLATEAU_BOUND = 4 * MiB
#: ... and the high-water mark itself is at most two copies of a burst (measured: one, +10 MiB).
HIGH_WATER_BOUND = 2 * BURST * MiB


def test_bursts_of_megabyte_frame_ids_raise_memory_to_a_plateau_not_without_bound(planner_factory):
    planner = planner_factory()
    assert_served(planner.call(request(RESET_SEED_1_STATE, cold_start=True)))
    message = request(RESET_SEED_1_STATE, frame='x' * MiB)
    before = rss_bytes(planner.node.pid)
    rss = []
    for _ in range(BURSTS):
        futures = [planner.client.call_async(message) for _ in range(BURST)]
        assert wait_until(lambda burst=futures: all(future.done() for future in burst), ANSWER_TIMEOUT_S), \
            f'a burst of {BURST} was not answered:\n{planner.node.log()[-3000:]}'
        assert all(not future.result().success and 'frame_id' in future.result().message for future in futures)
        rss.append(rss_bytes(planner.node.pid))
    assert_served(planner.call(request(RESET_SEED_1_STATE)))
    second_half = rss[-1] - rss[BURSTS // 2 - 1]
    trace = f'RSS before, then after each burst [MiB]: {[round(value / MiB, 1) for value in [before] + rss]}'
    assert second_half < PLATEAU_BOUND, trace
    assert rss[-1] - before < HIGH_WATER_BOUND + PLATEAU_BOUND, trace
    assert planner.node.interrupt() == 0, planner.node.log()[-3000:]


def test_small_fields_are_validated_or_saturated(planner_factory):
    planner = planner_factory('service_queue_depth:=3')
    message = request(RESET_SEED_1_STATE, cold_start=True)
    message.state.header.stamp.sec = 2 ** 31 - 1
    message.state.header.stamp.nanosec = 999_999_000
    planned = planner.call(message)
    assert_served(planned)
    stamps = [(pose.header.stamp.sec, pose.header.stamp.nanosec) for pose in planned.path.poses]
    assert stamps[0] == (2 ** 31 - 1, 999_999_000) and planned.path.header.stamp.sec == 2 ** 31 - 1
    assert all(stamp == (2 ** 31 - 1, 999_999_999) for stamp in stamps[1:]), stamps[:3]   # saturated, not wrapped
    message = request(RESET_SEED_1_STATE)
    message.state.header.stamp.sec = -(2 ** 31)
    early = planner.call(message)
    assert_served(early)
    assert [pose.header.stamp.sec for pose in early.path.poses[:2]] == [-(2 ** 31), -(2 ** 31)]
    message = request(RESET_SEED_1_STATE)
    message.state.header.stamp.sec, message.state.header.stamp.nanosec = 5, 3_000_000_000   # nanosec >= 1e9
    carried = planner.call(message)
    assert_served(carried)
    assert (carried.path.header.stamp.sec, carried.path.header.stamp.nanosec) == (8, 0)
    assert (carried.path.poses[1].header.stamp.sec, carried.path.poses[1].header.stamp.nanosec) == (8, 50_000_000)
    for z in (math.nan, math.inf, -math.inf):
        message = request(RESET_SEED_1_STATE)
        message.goal.z = z
        refused = planner.call(message)
        assert not refused.success and 'goal must be finite' in refused.message, refused.message
    # rclpy ends a string at its first NUL when it serialises the request: the node is sent 'odom'.
    served = planner.call(request(RESET_SEED_1_STATE, frame='odom\x00evil'))
    assert_served(served)
    assert served.path.header.frame_id == 'odom'
    refused = planner.call(request(RESET_SEED_1_STATE, frame='evil\x00odom'))
    assert not refused.success and "'evil'" in refused.message, refused.message
    # The queue depth is a documented, read-only parameter.
    parameters = planner.probe.client(GetParameters, f'{planner.namespace}/planner/get_parameters')
    answer = planner.probe.call(parameters, GetParameters.Request(names=['service_queue_depth']), timeout=30.0)
    assert answer is not None and answer.values[0].integer_value == 3
    assert 'queue 3' in planner.node.log()
    assert planner.node.interrupt() == 0, planner.node.log()[-3000:]

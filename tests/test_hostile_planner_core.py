"""Hostile input for the planner's core: plans that spin the solver forever without the warm-start
rule, and the hard bound.

* In process: a cold plan from the ``reset(seed=1)`` state, then a warm plan whose state differs only in
  x = 1e6 m (or x = 117126.87 m with yaw_rate = -6.35e5) spun fatrop forever. The optimizer now starts
  cold when the car is far from its warm start, and both plans return. Each runs in a subprocess of its own
  with a timeout, so a regression fails this test instead of hanging the run.
* BoundedPlanner (the planner node's solver): with that rule switched off, the same input reaches the
  solver's endless loop; the worker is abandoned past the hard bound, the answer is the previous plan
  shifted (degraded), and later requests are served by its replacement. A busy worker is killed on close,
  and a worker dies with its parent even mid-solve.
* Property (hypothesis): any finite state and goal within the accepted ranges, in any order, warm or cold,
  gets an answer from the solver itself: no plan needs the hard bound.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from coto_planner.config import PlannerConfig
from coto_planner.solver_worker import BoundedPlanner
from coto_planner.to_controller import plan_to_action
from coto_planner.trajectory_optimizer import MAX_ANGLE_RAD, MAX_COORDINATE_M

SUBPROCESS_TIMEOUT_S = 240.0   # a fresh interpreter, PyBullet, CasADi and a few solves on a loaded machine
#: The car at reset(seed=1) and that episode's first flag (CarFlagRunEnv().reset(seed=1); the start pose is
#: the same for every seed, the flag is seed 1's).
RESET_SEED_1_STATE = dict(x=6.216799985245096e-05, y=8.314026273737577e-08, yaw=-4.639813341023883e-07,
                          steering_angle=5.10380035479745e-07, vx=0.00038668733776294465, vy=-3.504452054219326e-07,
                          yaw_rate=-1.8099588368485303e-06, steering_rate=2.7528389840523925e-06)
RESET_SEED_1_GOAL = (0.11827842, 4.50463705)
#: The two hostile states: the reset(seed=1) state moved to x = 1e6 m, and to x = 117126.87 m with a
#: yaw rate of -6.35e5 rad/s (the yaw rate is not used by the plan; the position is what matters).
HOSTILE_STATES = [dict(RESET_SEED_1_STATE, x=1e6),
                  dict(RESET_SEED_1_STATE, x=117126.87, yaw_rate=-6.35e5)]
#: A hard bound this long cannot be hit by an ordinary solve on a loaded machine: a plan that needs it hung.
GENEROUS_BOUND_S = 20.0
#: Slack allowed past a bound for a loaded machine to schedule the waiting parent [s].
SCHEDULING_SLACK_S = 10.0


class State:
    """A CarState-like object, as the node passes the ROS message (no ``forward_speed``)."""

    def __init__(self, **fields: float) -> None:
        self.__dict__.update(fields)

    def __repr__(self) -> str:
        return f'State({", ".join(f"{name}={value!r}" for name, value in vars(self).items())})'


def run_python(code: str) -> dict:
    """Run ``code`` in a fresh interpreter with this run's import path; the JSON it prints last."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(path for path in sys.path if path))
    try:
        done = subprocess.run([sys.executable, '-c', textwrap.dedent(code)], env=env, capture_output=True,
                              text=True, timeout=SUBPROCESS_TIMEOUT_S)
    except subprocess.TimeoutExpired as expired:
        raise AssertionError(f'no answer within {SUBPROCESS_TIMEOUT_S:.0f} s: the solver hangs\n'
                             f'{(expired.stderr or b"")[-2000:]!r}') from None
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize('hostile', HOSTILE_STATES, ids=['x=1e6', 'x=117126.87,yaw_rate=-6.35e5'])
def test_the_in_process_optimizer_answers_a_warm_plan_far_from_its_warm_start(hostile):
    """Cold from reset(seed=1), then warm from the hostile state: both return; so does the next plan."""
    result = run_python(f'''
        import dataclasses, json
        from coto_sim.car_flag_run import CarFlagRunEnv
        from coto_planner.config import PlannerConfig
        from coto_planner.trajectory_optimizer import TrajectoryOptimizer
        env = CarFlagRunEnv()
        env.reset(seed=1)
        state, goal = env.car_state(), env.goal
        optimizer = TrajectoryOptimizer(PlannerConfig(time_budget_s=10.0))   # not a speed test
        first = optimizer.solve(state, goal)
        far = optimizer.solve(dataclasses.replace(state, **{hostile!r}), goal)
        back = optimizer.solve(state, goal)
        print(json.dumps(dict(first=first.success, far_cold=far.cold_start, far_status=far.status,
                              far_action=far.action.tolist(), back=back.success, back_cold=back.cold_start,
                              seed_1_state=dataclasses.asdict(state), seed_1_goal=goal.tolist())))
    ''')
    assert result['first'], result
    assert result['far_cold'] and 'from the warm start' in result['far_status'], result
    assert all(math.isfinite(value) for value in result['far_action']), result
    assert result['back'] and result['back_cold'], result       # back from 1e6 m away: cold again
    # The constants above are what reset(seed=1) gives (the node tests replay them without PyBullet).
    assert result['seed_1_state'] == pytest.approx(RESET_SEED_1_STATE, abs=1e-12), result
    assert result['seed_1_goal'] == pytest.approx(RESET_SEED_1_GOAL, abs=1e-7), result


def test_ordinary_steps_keep_the_warm_start():
    """The offset rule only fires far from the warm start: a step of a few centimetres stays warm."""
    from coto_planner.trajectory_optimizer import TrajectoryOptimizer
    optimizer = TrajectoryOptimizer(PlannerConfig(time_budget_s=10.0))
    optimizer.solve([0.0, 0.0, 0.0, 0.0], (3.0, 1.0))
    plan = optimizer.solve([0.12, 0.01, 0.05, 0.1], (3.0, 1.0))
    assert not plan.cold_start and 'warm start' not in plan.status and plan.success, plan.status
    jumped = optimizer.solve([10.5, 0.0, 0.0, 0.0], (3.0, 1.0))
    assert jumped.cold_start and 'from the warm start' in jumped.status, jumped.status


@pytest.fixture
def unguarded():
    """A BoundedPlanner whose optimizer keeps any warm start (the offset rule off): the hang is reachable."""
    planner = BoundedPlanner(PlannerConfig(warm_start_max_offset_m=1e7, solve_timeout_s=1.0, time_budget_s=1.0))
    try:
        yield planner
    finally:
        planner.close()


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie is dead too (its parent has not reaped it yet)
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().split(')')[-1].split()[0] != 'Z'
    except OSError:
        return False


def cpu_ticks(pid: int) -> int:
    """User + system CPU time of a process in clock ticks (0 once it is gone)."""
    try:
        with open(f'/proc/{pid}/stat') as stat:
            fields = stat.read().split(')')[-1].split()
    except OSError:
        return 0
    return int(fields[11]) + int(fields[12])


def wait_for(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return bool(condition())


@pytest.mark.slow
def test_a_solve_past_the_hard_bound_is_abandoned_and_the_next_plans_are_served(unguarded):
    planner = unguarded
    first = planner.plan(State(**RESET_SEED_1_STATE), RESET_SEED_1_GOAL)
    assert first.success and not first.abandoned, first.status
    hung_worker = planner.worker_pid
    started = time.monotonic()
    late = planner.plan(State(**HOSTILE_STATES[0]), RESET_SEED_1_GOAL)
    elapsed = time.monotonic() - started
    assert late.abandoned and late.degraded and not late.success, late.status
    assert 'hard bound' in late.status and 'previous plan shifted' in late.status, late.status
    assert elapsed < planner.bound_s + SCHEDULING_SLACK_S, elapsed
    # The previous plan shifted by one step: its stage k+1 is this answer's stage k.
    np.testing.assert_array_equal(late.states[:-1], first.states[1:])
    assert planner.restarts == 1 and planner.worker_pid != hung_worker
    assert wait_for(lambda: not pid_alive(hung_worker), 10.0), 'the abandoned worker still runs'
    # The next requests are answered within the bound; once the replacement is up, by the solver again.
    deadline = time.monotonic() + 120.0
    while True:
        started = time.monotonic()
        plan = planner.plan(State(**RESET_SEED_1_STATE), RESET_SEED_1_GOAL)
        assert time.monotonic() - started < planner.bound_s + SCHEDULING_SLACK_S
        if plan.success:
            break
        assert plan.abandoned and 'still starting' in plan.status, plan.status
        assert time.monotonic() < deadline, 'the replacement worker never served a plan'
    assert planner.restarts == 1


def test_a_worker_plans_exactly_what_the_in_process_controller_plans():
    """Same inputs, same numbers: the node's plans through the worker equal Table 1's in-process ones."""
    from coto_planner.to_controller import TOController
    config = PlannerConfig(time_budget_s=10.0)
    reference = TOController(config)
    states = [dict(RESET_SEED_1_STATE), dict(RESET_SEED_1_STATE, x=0.1, vx=1.0, steering_angle=0.2),
              dict(RESET_SEED_1_STATE, x=0.25, y=0.05, yaw=0.3, vx=2.0)]
    goals = [RESET_SEED_1_GOAL, RESET_SEED_1_GOAL, (-3.0, 2.0)]
    with BoundedPlanner(config) as planner:
        for fields, goal in zip(states, goals):
            ours = planner.plan(State(**fields), goal)
            theirs = reference.plan(State(**fields), np.asarray(goal))
            np.testing.assert_array_equal(ours.states, theirs.states)
            np.testing.assert_array_equal(ours.controls, theirs.controls)
            assert (ours.cost, ours.status, ours.cold_start) == (theirs.cost, theirs.status, theirs.cold_start)


def test_input_the_optimizer_refuses_is_refused_before_any_worker_sees_it():
    with BoundedPlanner(PlannerConfig(time_budget_s=1.0)) as planner:
        worker = planner.worker_pid
        with pytest.raises(ValueError, match='outside the plannable range'):
            planner.plan(State(**dict(RESET_SEED_1_STATE, x=2e6)), RESET_SEED_1_GOAL)
        with pytest.raises(ValueError, match='finite'):
            planner.plan(State(**dict(RESET_SEED_1_STATE, y=math.nan)), RESET_SEED_1_GOAL)
        assert planner.plan(State(**RESET_SEED_1_STATE), RESET_SEED_1_GOAL).success
        assert planner.worker_pid == worker and planner.restarts == 0


@pytest.mark.slow
def test_a_caller_that_must_stop_abandons_a_solve_at_once():
    """What the node does on SIGINT/SIGTERM mid-solve: should_stop turns true, the wait ends, the worker
    is killed, although the hard bound would have let the solve spin for ten minutes."""
    with BoundedPlanner(PlannerConfig(warm_start_max_offset_m=1e7, solve_timeout_s=600.0)) as planner:
        planner.plan(State(**RESET_SEED_1_STATE), RESET_SEED_1_GOAL)
        worker = planner.worker_pid
        started = time.monotonic()

        def stop_after_a_second() -> bool:
            return time.monotonic() - started > 1.0
        plan = planner.plan(State(**HOSTILE_STATES[0]), RESET_SEED_1_GOAL, should_stop=stop_after_a_second)
        assert plan.abandoned and 'shutting down' in plan.status, plan.status
        assert time.monotonic() - started < 1.0 + SCHEDULING_SLACK_S
        assert wait_for(lambda: not pid_alive(worker), 10.0), 'the worker was left spinning'


@pytest.mark.slow
def test_a_worker_dies_with_its_parent_even_mid_solve(tmp_path):
    """SIGKILL the process that owns a worker spinning in fatrop (it has burnt CPU time in the solve):
    the kernel ends the worker too."""
    pid_file = tmp_path / 'worker.pid'
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(path for path in sys.path if path))
    parent = subprocess.Popen([sys.executable, '-c', textwrap.dedent(f'''
        import pathlib, types
        from coto_planner.config import PlannerConfig
        from coto_planner.solver_worker import BoundedPlanner
        planner = BoundedPlanner(PlannerConfig(warm_start_max_offset_m=1e7, solve_timeout_s=600.0))
        planner.plan(types.SimpleNamespace(**{RESET_SEED_1_STATE!r}), {RESET_SEED_1_GOAL!r})
        pathlib.Path({str(pid_file)!r}).write_text(str(planner.worker_pid))
        planner.plan(types.SimpleNamespace(**{HOSTILE_STATES[0]!r}), {RESET_SEED_1_GOAL!r})   # spins
    ''')], env=env)
    try:
        assert wait_for(lambda: pid_file.exists() and pid_file.read_text(), SUBPROCESS_TIMEOUT_S)
        worker = int(pid_file.read_text())
        assert pid_alive(worker)
        spent = cpu_ticks(worker)
        assert wait_for(lambda: cpu_ticks(worker) > spent + 20, 60.0), 'the worker never got into the solve'
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=30.0)
        assert wait_for(lambda: not pid_alive(worker), 30.0), f'worker {worker} outlived its parent'
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


# ------------------------------------------------------------------ the property
ANSWER_BOUND_S = 20.0     # generous: an ordinary solve is milliseconds; a plan that needs the bound hung
coordinate = st.one_of(st.floats(-5.0, 5.0), st.floats(-MAX_COORDINATE_M, MAX_COORDINATE_M),
                       st.sampled_from([MAX_COORDINATE_M, -MAX_COORDINATE_M, 117126.87, 1e5, 0.0]))
angle = st.one_of(st.floats(-math.pi, math.pi), st.floats(-MAX_ANGLE_RAD, MAX_ANGLE_RAD))
any_finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def car_states(draw) -> State:
    return State(x=draw(coordinate), y=draw(coordinate), yaw=draw(angle), steering_angle=draw(any_finite),
                 vx=draw(any_finite), vy=draw(any_finite), yaw_rate=draw(any_finite),
                 steering_rate=draw(any_finite))


@st.composite
def requests(draw) -> tuple[State, tuple[float, float], bool]:
    state = draw(car_states())
    near = draw(st.booleans())
    goal = ((state.x + draw(st.floats(-10.0, 10.0)), state.y + draw(st.floats(-10.0, 10.0))) if near
            else (draw(coordinate), draw(coordinate)))
    goal = tuple(float(np.clip(value, -MAX_COORDINATE_M, MAX_COORDINATE_M)) for value in goal)
    return state, goal, draw(st.booleans())


@pytest.mark.slow
@settings(max_examples=150, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(sequence=st.lists(requests(), min_size=1, max_size=4))
def test_any_finite_state_within_the_accepted_ranges_gets_an_answer_within_the_budget(bounded_for_property,
                                                                                      sequence):
    planner = bounded_for_property
    for state, goal, cold in sequence:
        started = time.monotonic()
        plan = planner.plan(state, goal, cold_start=cold)
        elapsed = time.monotonic() - started
        assert not plan.abandoned, (state, goal, cold, plan.status)   # the solver answered by itself
        assert elapsed < ANSWER_BOUND_S + SCHEDULING_SLACK_S
        command = plan_to_action(plan, state.steering_angle, planner.config)     # what the node sends
        assert np.all(np.isfinite(command)) and abs(command[0]) <= 3.0 and abs(command[1]) <= 0.7, command
    assert planner.restarts == 0


@pytest.fixture(scope='module')
def bounded_for_property():
    # The planner node's solver with its defaults, the bound raised so that only a hang can reach it.
    planner = BoundedPlanner(PlannerConfig(solve_timeout_s=ANSWER_BOUND_S, time_budget_s=1.0))
    try:
        yield planner
    finally:
        planner.close()


# ------------------------------------------------------------------ the failure limit
class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_the_failure_limit_counts_failures_in_a_sliding_window():
    from coto_planner.admission import PAUSED_STATUS, FailureLimit
    clock = FakeClock()
    limit = FailureLimit(2, 10.0, clock=clock)
    assert not limit.reached()
    limit.record()
    clock.now += 4.0
    assert not limit.reached()
    limit.record()
    assert limit.reached()
    reason = limit.pause_reason()
    assert reason.startswith(PAUSED_STATUS) and 'failed_solve_limit=2' in reason and 'in 6.0 s' in reason, reason
    assert limit.reached()
    clock.now += 6.0     # the first failure leaves the window
    assert not limit.reached()
    limit.record()
    assert limit.reached()    # the second (4 s ago) and this one
    for _ in range(10_000):  # memory: at most `limit` timestamps, whatever the failures
        limit.record()
    assert len(limit._failures) == 2
    unlimited = FailureLimit(0, 10.0, clock=clock)
    for _ in range(100):
        unlimited.record()
    assert not unlimited.reached()
    with pytest.raises(ValueError):
        FailureLimit(-1, 10.0)


@pytest.mark.slow
def test_past_the_failure_limit_a_plan_is_answered_at_once_without_a_solve():
    """Two solves abandoned at the hard bound (the warm plan that spins fatrop, the offset rule off) within the
    window, then the planner answers from the previous plan without asking a worker, until the window has
    passed. Refused input and late solves never count."""
    from coto_planner.admission import PAUSED_STATUS, FailureLimit
    config = PlannerConfig(warm_start_max_offset_m=1e7, solve_timeout_s=2.0, time_budget_s=2.0,
                           failed_solve_limit=2, failed_solve_window_s=30.0)
    with BoundedPlanner(config) as planner:
        clock = FakeClock()
        planner.failures = FailureLimit(2, 30.0, clock=clock)
        solves = []
        solve = planner._solve

        def counted(*args, **kwargs):
            solves.append(args[0])
            return solve(*args, **kwargs)
        planner._solve = counted
        for _ in range(5):     # refused: never a failure of the solver
            with pytest.raises(ValueError):
                planner.plan(State(**dict(RESET_SEED_1_STATE, y=math.nan)), RESET_SEED_1_GOAL)
        for _ in range(2):
            assert wait_for(lambda: planner.plan(State(**RESET_SEED_1_STATE), RESET_SEED_1_GOAL,
                                                 cold_start=True).success, SUBPROCESS_TIMEOUT_S)
            assert not planner.failures.reached()
            hung = planner.plan(State(**HOSTILE_STATES[0]), RESET_SEED_1_GOAL)
            assert hung.abandoned and 'hard bound' in hung.status, hung.status
        assert planner.restarts == 2 and planner.failures.reached()
        solved = len(solves)
        paused = planner.plan(State(**RESET_SEED_1_STATE), RESET_SEED_1_GOAL)
        assert len(solves) == solved, 'the worker was asked to solve past the failure limit'
        assert paused.degraded and paused.abandoned and paused.status.startswith(PAUSED_STATUS), paused.status
        assert 'failed_solve_limit=2' in paused.status, paused.status
        np.testing.assert_array_equal(paused.states[:-1], hung.states[1:])     # the previous plan shifted
        assert planner.paused_answers == 1 and planner.restarts == 2
        clock.now += 30.0
        assert wait_for(lambda: planner.plan(State(**RESET_SEED_1_STATE), RESET_SEED_1_GOAL).success,
                        SUBPROCESS_TIMEOUT_S), 'the window passed, yet the planner did not solve'
        assert len(solves) > solved and planner.paused_answers == 1
        # The limit changes without a new worker; 0 is no limit.
        worker = planner.worker_pid
        planner.set_failure_limit(config.replace(failed_solve_limit=0))
        assert planner.worker_pid == worker and not planner.failures.reached()
        with pytest.raises(ValueError, match='failure limit only'):
            planner.set_failure_limit(config.replace(horizon_steps=10))


def test_late_solves_do_not_count_towards_the_failure_limit():
    """A time budget of a microsecond: every solve is late (degraded), none is abandoned, none pauses."""
    config = PlannerConfig(time_budget_s=1e-6, failed_solve_limit=1, failed_solve_window_s=3600.0)
    with BoundedPlanner(config) as planner:
        plans = [planner.plan(State(**RESET_SEED_1_STATE), RESET_SEED_1_GOAL) for _ in range(4)]
        assert all(plan.degraded and not plan.abandoned for plan in plans), [plan.status for plan in plans]
        assert not planner.failures.reached() and planner.paused_answers == 0

# ------------------------------------------------------------------ what a replaced worker leaves behind
RESTART_CYCLES = 6
#: Stated bound: after the second cycle, abandoning and replacing a worker RESTART_CYCLES - 2 more times adds at
#: most this much to the parent's resident memory [bytes] (a leaked socket or unreaped worker per cycle is
#: smaller than that: those are counted exactly).
RESTART_RSS_BOUND = 2 * 1024 * 1024


def own_resources() -> dict:
    """This process's open file descriptors, threads and child processes (zombies included). (Not a count of
    Python objects: in a test run it drifts by a few per cycle whatever the planner does.)"""
    import gc
    gc.collect()    # a dropped worker's socket is closed now, not whenever the collector runs
    task = '/proc/self/task'
    return dict(fds=len(os.listdir('/proc/self/fd')), threads=len(os.listdir(task)),
                children=sum(len(open(f'{task}/{t}/children').read().split()) for t in os.listdir(task)))


def own_rss() -> int:
    with open('/proc/self/status') as status:
        return next(int(line.split()[1]) * 1024 for line in status if line.startswith('VmRSS:'))


@pytest.mark.slow
def test_a_worker_abandoned_and_replaced_again_and_again_leaves_nothing_behind():
    """The hostile sequence that ends in a restart (a cold plan, then the warm plan that spins fatrop past the
    hard bound), RESTART_CYCLES times: every killed worker is reaped and its socket closed; the parent's
    descriptors, threads and children are the same after each cycle (from the second on), its memory within a
    bound."""
    config = PlannerConfig(warm_start_max_offset_m=1e7, solve_timeout_s=2.0, time_budget_s=2.0,
                           failed_solve_limit=0)
    with BoundedPlanner(config) as planner:
        seen = []
        for _ in range(RESTART_CYCLES):
            # The replacement of the last cycle may still be starting: served degraded until it is up.
            assert wait_for(lambda: planner.plan(State(**RESET_SEED_1_STATE), RESET_SEED_1_GOAL,
                                                 cold_start=True).success, SUBPROCESS_TIMEOUT_S)
            killed, restarts = planner.worker_pid, planner.restarts
            assert planner.plan(State(**HOSTILE_STATES[0]), RESET_SEED_1_GOAL).abandoned
            assert planner.restarts > restarts and planner.worker_pid != killed
            assert wait_for(lambda pid=killed: not pid_alive(pid), 10.0)
            seen.append((own_resources(), own_rss()))
        # From the second cycle on (the first one fills caches: imports, the first fallback plan).
        reference, rss_reference = seen[1]
        for cycle, (resources, _) in enumerate(seen[2:], start=3):
            assert resources == reference, f'cycle {cycle} left more behind than cycle 2: {resources} vs {reference}'
        growth = seen[-1][1] - rss_reference
        assert growth < RESTART_RSS_BOUND, f'{RESTART_CYCLES} restarts grew RSS by {growth / 1024:.0f} KiB'

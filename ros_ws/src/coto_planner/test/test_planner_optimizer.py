"""The trajectory optimizer's solution is feasible for the paper's model, drives toward the goal, warm-starts
correctly and never leaves the caller without an action."""

import math

import numpy as np
import pytest

from coto_planner.car_model import backward_euler_step_numpy, nonholonomic_residuals
from coto_planner.config import PlannerConfig
from coto_planner.trajectory_optimizer import TrajectoryOptimizer

SOLVERS = ('fatrop', 'ipopt')
# Tests check what a solve returns, not how fast: a generous budget keeps them deterministic on a loaded
# machine (a solve over budget is degraded by design). Timing lives in bench/planner.py.
RELAXED = PlannerConfig(time_budget_s=1.0)
# A spread of situations: goal ahead, beside, behind, far, near, with the wheels already turned.
CASES = [
    ([0.0, 0.0, 0.0, 0.0], [3.0, 0.0]),
    ([0.0, 0.0, 0.0, 0.0], [0.5, 2.0]),
    ([1.0, -2.0, 2.5, 0.3], [-4.0, 4.0]),
    ([0.0, 0.0, math.pi / 2, -0.6], [0.0, -3.0]),
    ([2.0, 2.0, -3.1, 0.0], [2.3, 1.9]),
    ([-4.0, 3.0, 0.7, 0.7], [5.0, -5.0]),
]


@pytest.fixture(scope='module', params=SOLVERS)
def optimizer(request):
    return TrajectoryOptimizer(RELAXED.replace(solver=request.param))


def _continuous_derivative(q, u, config):
    """Independent NumPy transcription of the bicycle ODE, for checking the collocation residual."""
    v, omega = u
    theta_dot = v * math.tan(q[3]) / config.wheelbase_m
    a = config.rear_axle_to_com_m
    return np.array([v * math.cos(q[2]) - a * theta_dot * math.sin(q[2]),
                     v * math.sin(q[2]) + a * theta_dot * math.cos(q[2]), theta_dot, omega])


@pytest.mark.parametrize('state, goal', CASES)
def test_solution_respects_bounds_pin_and_collocation(optimizer, state, goal):
    config = optimizer.config
    plan = optimizer.solve(state, goal, cold_start=True)
    assert plan.success and not plan.degraded, plan.status
    n = config.horizon_steps
    assert plan.states.shape == (n + 1, 4) and plan.controls.shape == (n, 2)
    np.testing.assert_allclose(plan.states[0], state, atol=1e-9)
    tolerance = 1e-7
    assert np.all(np.abs(plan.controls[:, 0]) <= config.max_velocity_mps + tolerance)
    assert np.all(np.abs(plan.controls[:, 1]) <= config.max_steering_rate_radps + tolerance)
    assert np.all(np.abs(plan.states[1:, 3]) <= config.max_steering_rad + tolerance)
    h = config.step_s
    for k in range(n):
        q, q_next, u = plan.states[k], plan.states[k + 1], plan.controls[k]
        # Backward Euler, written implicitly: q_{k+1} - q_k - h f(q_{k+1}, u_k) = 0.
        collocation = q_next - q - h * _continuous_derivative(q_next, u, config)
        assert np.max(np.abs(collocation)) < config.tolerance, (k, collocation)
        # The paper's wheel constraints with the collocation velocity (q_{k+1} - q_k) / h at q_{k+1}:
        # velocities, so a position residual below the tolerance shows up divided by h.
        wheels = nonholonomic_residuals(q_next, (q_next - q) / h, u[0], config.wheelbase_m,
                                        config.rear_axle_to_com_m)
        assert np.max(np.abs(wheels)) < 2 * config.tolerance / h, (k, wheels)
    action = plan.action
    assert action.shape == (2,)
    assert action[0] == pytest.approx(plan.controls[0, 0])
    assert action[1] == pytest.approx(plan.states[1, 3])
    assert plan.solve_time_s > 0 and plan.iterations > 0
    assert math.isfinite(plan.time_to_goal_s) and plan.time_to_goal_s >= 0


def test_goal_ahead_drives_straight_toward_it(optimizer):
    # Facing the goal 3 m ahead: full speed forward, wheels straight, and one step gets closer.
    state = np.array([1.0, 1.0, math.pi / 4, 0.0])
    goal = state[:2] + 3.0 * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    plan = optimizer.solve(state, goal, cold_start=True)
    v, delta = plan.action
    assert v > 0.9 * optimizer.config.max_velocity_mps
    assert abs(delta) < 0.02
    after = backward_euler_step_numpy(state, plan.controls[0], optimizer.config.step_s,
                                      optimizer.config.wheelbase_m, optimizer.config.rear_axle_to_com_m)
    assert np.hypot(*(goal - after[:2])) < np.hypot(*(goal - state[:2])) - 0.1


def test_goal_ahead_left_steers_left_and_ahead_right_steers_right(optimizer):
    left = optimizer.solve([0, 0, 0, 0], [2.0, 1.5], cold_start=True)
    right = optimizer.solve([0, 0, 0, 0], [2.0, -1.5], cold_start=True)
    assert left.action[0] > 0 and left.action[1] > 0.05
    assert right.action[0] > 0 and right.action[1] < -0.05


@pytest.mark.parametrize('solver', SOLVERS)
def test_warm_start_reaches_the_cold_solution_in_fewer_iterations(solver):
    config = RELAXED.replace(solver=solver)
    warm_optimizer = TrajectoryOptimizer(config)
    cold_optimizer = TrajectoryOptimizer(config)
    state = np.array([0.0, 0.0, 0.3, 0.1])
    goal = np.array([2.5, 2.0])
    warm_iterations, cold_iterations = [], []
    for _ in range(8):
        warm = warm_optimizer.solve(state, goal)
        cold = cold_optimizer.solve(state, goal, cold_start=True)
        assert warm.success and cold.success
        # The regulariser makes the valley of near-optimal plans shallow: 1 mm and 1 cm/s are within the
        # solver tolerance there, the cost must agree much more tightly.
        np.testing.assert_allclose(warm.states, cold.states, atol=1e-3)
        np.testing.assert_allclose(warm.controls, cold.controls, atol=1e-2)
        assert warm.cost == pytest.approx(cold.cost, rel=1e-4, abs=1e-7)
        if not warm.cold_start:
            warm_iterations.append(warm.iterations)
            cold_iterations.append(cold.iterations)
        # Follow the plan, as the closed loop would.
        state = backward_euler_step_numpy(state, warm.controls[0], config.step_s, config.wheelbase_m,
                                          config.rear_axle_to_com_m)
    assert len(warm_iterations) == 7
    assert sum(warm_iterations) < sum(cold_iterations)
    assert all(w < c for w, c in zip(warm_iterations, cold_iterations)), (warm_iterations, cold_iterations)


def test_solve_after_reset_is_cold_and_yaw_wrap_does_not_disturb_the_warm_start():
    optimizer = TrajectoryOptimizer(RELAXED)
    first = optimizer.solve([0.0, 0.0, math.pi - 0.01, 0.0], [-3.0, 0.2])
    assert first.cold_start
    # The same pose with its yaw reported on the other branch of [-pi, pi].
    state = first.states[1].copy()
    state[2] = math.remainder(state[2], 2 * math.pi)
    second = optimizer.solve(state, [-3.0, 0.2])
    assert not second.cold_start and second.success
    np.testing.assert_allclose(second.states[0], state, atol=1e-9)
    assert np.all(np.abs(np.diff(second.states[:, 2])) < 0.5)
    optimizer.reset()
    assert optimizer.solve(state, [-3.0, 0.2]).cold_start


class _FailingSolver:
    """Stands in for a CasADi nlpsol Function whose solve did not converge."""

    def __init__(self, real):
        self.real = real

    def __call__(self, **arguments):
        solution = self.real(**arguments)
        self._stats = dict(self.real.stats(), success=False, return_status='Maximum_Iterations_Exceeded')
        return solution

    def stats(self):
        return self._stats


def test_solver_failure_returns_previous_plan_shifted_and_flagged_degraded():
    optimizer = TrajectoryOptimizer(RELAXED)
    goal = [3.0, 1.0]
    good = optimizer.solve([0.0, 0.0, 0.0, 0.0], goal)
    assert good.success and not good.degraded
    # Every solver call fails: the warm solve and the cold retries from rollouts.
    optimizer._warm_solver = _FailingSolver(optimizer._warm_solver)
    optimizer._cold_solver = _FailingSolver(optimizer._cold_solver)
    failed = optimizer.solve(good.states[1], goal)
    assert failed.degraded and not failed.success and not failed.converged
    assert failed.attempts == 1 + optimizer.config.escape_attempts
    assert 'Maximum_Iterations_Exceeded' in failed.status
    np.testing.assert_allclose(failed.states[:-1], good.states[1:])
    np.testing.assert_allclose(failed.controls[:-1], good.controls[1:])
    np.testing.assert_allclose(failed.action, [good.controls[1, 0], good.states[2, 3]])
    # A second failure in a row shifts once more: the caller always has an action.
    again = optimizer.solve(failed.states[1], goal)
    assert again.degraded
    np.testing.assert_allclose(again.states[:-2], good.states[2:])


def test_failed_warm_solve_is_rescued_by_a_cold_retry():
    optimizer = TrajectoryOptimizer(RELAXED)
    good = optimizer.solve([0.0, 0.0, 0.0, 0.0], [3.0, 1.0])
    optimizer._warm_solver = _FailingSolver(optimizer._warm_solver)
    rescued = optimizer.solve(good.states[1], [3.0, 1.0])
    assert rescued.success and not rescued.degraded
    assert rescued.attempts == 1 + optimizer.config.escape_attempts


def _trap_in_standstill(optimizer, state):
    """Make the warm start 'stand still at ``state``' (primal and dual), a stationary point of the cost
    for a goal abeam - where a closed loop can get stuck creeping."""
    optimizer.solve(state, [5.0, 0.0])
    optimizer._warm_primal[:] = 0.0
    optimizer._warm_primal[optimizer._state_index] = state
    if optimizer._warm_constraint_duals is not None:  # only IPOPT is given multipliers
        optimizer._warm_constraint_duals[:] = 0.0
        optimizer._warm_bound_duals[:] = 0.0


@pytest.mark.parametrize('solver', SOLVERS)
def test_a_stalled_plan_is_retried_from_rollouts_and_escapes(solver):
    state, abeam = np.zeros(4), [0.0, 1.9]
    trapped = TrajectoryOptimizer(RELAXED.replace(solver=solver, escape_attempts=0))
    _trap_in_standstill(trapped, state)
    stuck = trapped.solve(state, abeam)
    assert stuck.success and np.hypot(*(stuck.states[-1, :2] - abeam)) > 1.8  # converged, going nowhere
    escaping = TrajectoryOptimizer(RELAXED.replace(solver=solver))
    _trap_in_standstill(escaping, state)
    escaped = escaping.solve(state, abeam)
    assert escaped.success and escaped.attempts > 1 and 'best of' in escaped.status
    assert np.hypot(*(escaped.states[-1, :2] - abeam)) < 0.2
    assert escaped.cost < 0.1 * stuck.cost


def test_time_budget_overrun_is_degraded_and_without_history_stops_the_car():
    optimizer = TrajectoryOptimizer(PlannerConfig(time_budget_s=1e-6))
    result = optimizer.solve([0.0, 0.0, 0.0, 0.2], [3.0, 1.0])
    assert result.degraded and not result.success and result.converged
    assert 'time budget' in result.status
    np.testing.assert_allclose(result.action, [0.0, 0.2])
    assert result.states.shape == (optimizer.config.horizon_steps + 1, 4)
    # The late solution still seeds the next step; the returned plan is the previous (stop) plan, shifted.
    second = optimizer.solve([0.0, 0.0, 0.0, 0.2], [3.0, 1.0])
    assert second.degraded and not second.cold_start


@pytest.mark.parametrize('state, goal', [
    ([0.0, 0.0, float('nan'), 0.0], [1.0, 1.0]),
    ([0.0, 0.0, 0.0], [1.0, 1.0]),
    ([0.0, 0.0, 0.0, 0.0], [float('inf'), 1.0]),
    ([0.0, 0.0, 0.0, 0.0], [1.0]),
])
def test_malformed_input_raises_value_error(optimizer, state, goal):
    with pytest.raises(ValueError):
        optimizer.solve(state, goal)


def test_steering_measured_past_the_limit_stays_feasible(optimizer):
    plan = optimizer.solve([0.0, 0.0, 0.0, 0.74], [2.0, -2.0], cold_start=True)
    assert plan.success
    assert np.all(np.abs(plan.states[1:, 3]) <= optimizer.config.max_steering_rad + 1e-7)


def test_config_rejects_bad_values_and_unknown_keys():
    with pytest.raises(ValueError, match='horizon_steps'):
        PlannerConfig(horizon_steps=0)
    with pytest.raises(ValueError, match='solver'):
        PlannerConfig(solver='snopt')
    with pytest.raises(ValueError, match='max_velocity_mps'):
        PlannerConfig(max_velocity_mps=float('nan'))
    with pytest.raises(ValueError, match='PlannerConfig has no setting horizon'):
        PlannerConfig.from_dict({'horizon': 10})
    assert PlannerConfig.from_dict({'weight_x': 2}).weight_x == 2.0


# --- acceleration limit (PlannerConfig.max_acceleration_mps2; off by default) ---------------------------------
LIMITED = RELAXED.replace(max_acceleration_mps2=5.0)


@pytest.fixture(scope='module', params=SOLVERS)
def limited(request):
    return TrajectoryOptimizer(LIMITED.replace(solver=request.param))


def _assert_speed_changes_within_the_limit(plan, measured_speed, config):
    step = config.max_acceleration_mps2 * config.step_s
    start = np.clip(measured_speed, -config.max_velocity_mps - step, config.max_velocity_mps + step)
    speeds = np.concatenate([[start], plan.controls[:, 0]])
    assert np.max(np.abs(np.diff(speeds))) <= step + 1e-7, np.diff(speeds)
    assert np.all(np.abs(plan.controls[:, 0]) <= config.max_velocity_mps + 1e-7)


@pytest.mark.parametrize('speed', [0.0, -2.5, 3.4])
@pytest.mark.parametrize('state, goal', CASES[:4])
def test_acceleration_limit_holds_from_the_measured_speed_cold_and_warm(limited, state, goal, speed):
    config = limited.config
    plan = limited.solve(state, goal, cold_start=True, speed=speed)
    assert plan.success and not plan.degraded, plan.status
    np.testing.assert_allclose(plan.states[0], state, atol=1e-9)
    _assert_speed_changes_within_the_limit(plan, speed, config)
    h = config.step_s
    for k in range(config.horizon_steps):  # the model is unchanged: backward Euler still holds
        q, q_next, u = plan.states[k], plan.states[k + 1], plan.controls[k]
        assert np.max(np.abs(q_next - q - h * _continuous_derivative(q_next, u, config))) < config.tolerance
    # The closed loop: one step later, at the speed the plan commanded, warm.
    follow = limited.solve(plan.states[1], goal, speed=plan.controls[0, 0])
    assert follow.success and not follow.cold_start, follow.status
    _assert_speed_changes_within_the_limit(follow, plan.controls[0, 0], config)
    assert math.isfinite(follow.time_to_goal_s) and follow.time_to_goal_s >= 0


def test_acceleration_limit_off_is_the_papers_problem_and_an_inactive_limit_changes_nothing(optimizer):
    config = optimizer.config
    n = config.horizon_steps
    # Off (the default): the NLP of design.md §2, unchanged in size and parameters.
    assert not config.acceleration_limited and PlannerConfig().max_acceleration_mps2 == 0.0
    assert optimizer._variable_count == 6 * n + 4 and optimizer._constraint_count == 4 * n + 4
    assert optimizer._nlp['p'].numel() == 7
    # A limit that can never bind (a_max*dt = 50 m/s > 2 v_max) gives the same plans, cold and warm, to
    # within the solver tolerance of the shallow valley of near-optimal plans (see the warm-start test).
    loose = TrajectoryOptimizer(config.replace(max_acceleration_mps2=1000.0))
    for state, goal in CASES:
        reference = optimizer.solve(state, goal, cold_start=True)
        candidate = loose.solve(state, goal, cold_start=True, speed=0.0)
        for _ in range(2):
            np.testing.assert_allclose(candidate.states, reference.states, atol=1e-3)
            np.testing.assert_allclose(candidate.controls, reference.controls, atol=1e-2)
            assert candidate.cost == pytest.approx(reference.cost, rel=1e-4, abs=1e-7)
            after = reference.states[1]
            reference = optimizer.solve(after, goal)
            candidate = loose.solve(after, goal, speed=candidate.controls[0, 0])


def test_acceleration_limited_plan_reads_the_speed_of_a_car_state_and_refuses_to_guess_it(limited):
    from types import SimpleNamespace

    with pytest.raises(ValueError, match='speed'):
        limited.solve([0.0, 0.0, 0.0, 0.0], [2.0, 0.0])
    with pytest.raises(ValueError, match='speed'):
        limited.solve([0.0, 0.0, 0.0, 0.0], [2.0, 0.0], speed=float('nan'))
    # The ROS CarState layout: world-frame vx, vy and yaw; the forward speed is their projection.
    yaw = 0.8
    message = SimpleNamespace(x=0.0, y=0.0, yaw=yaw, steering_angle=0.0,
                              vx=-2.0 * math.cos(yaw), vy=-2.0 * math.sin(yaw))
    plan = limited.solve(message, [2.0, 2.0], cold_start=True)
    assert plan.success
    _assert_speed_changes_within_the_limit(plan, -2.0, limited.config)
    assert plan.controls[0, 0] < 0  # reversing at 2 m/s, it cannot be driving forward one step later
    # An explicit speed wins over the state's.
    explicit = limited.solve(message, [2.0, 2.0], cold_start=True, speed=1.0)
    _assert_speed_changes_within_the_limit(explicit, 1.0, limited.config)

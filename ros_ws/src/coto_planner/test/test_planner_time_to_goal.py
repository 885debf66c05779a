"""The time-to-goal estimate is an achievable (upper-bound) time under the planning model."""

import math

import numpy as np
import pytest

from coto_planner.config import PlannerConfig
from coto_planner.time_to_goal import plan_arrival_time, turn_then_straight_time
from coto_planner.trajectory_optimizer import TrajectoryOptimizer

CONFIG = PlannerConfig(time_budget_s=1.0)  # generous: these tests are about results, not speed
MANOEUVRE = dict(wheelbase=CONFIG.wheelbase_m, rear_axle_to_com=CONFIG.rear_axle_to_com_m,
                 max_velocity=CONFIG.max_velocity_mps, max_steering=CONFIG.max_steering_rad,
                 max_steering_rate=CONFIG.max_steering_rate_radps, goal_radius=CONFIG.goal_radius_m)


def _drive_turn_then_straight(state, goal, side, direction, dt=1e-4):
    """Drive the manoeuvre by brute-force integration of the bicycle ODE (no geometry shortcuts):
    steer to full lock ``side`` at standstill, drive the arc at ``direction * v_max`` until the goal is on
    the heading line through the centre of mass, straighten at standstill, drive straight (either way)
    until inside the goal radius. Every time the goal crosses the heading line during one full circle is
    tried; returns the fastest, or inf if the goal never lines up."""
    c = CONFIG
    x, y, theta, delta = map(float, state)
    goal = np.asarray(goal, dtype=float)
    if math.hypot(goal[0] - x, goal[1] - y) <= c.goal_radius_m:
        return 0.0
    steering = (abs(side * c.max_steering_rad - delta) + c.max_steering_rad) / c.max_steering_rate_radps
    delta = side * c.max_steering_rad
    v = direction * c.max_velocity_mps

    def cross_to_goal(x, y, theta):
        return math.cos(theta) * (goal[1] - y) - math.sin(theta) * (goal[0] - x)

    best = math.inf
    arc_time = 0.0
    previous = cross_to_goal(x, y, theta)
    circle_time = 2 * math.pi * c.wheelbase_m / math.tan(c.max_steering_rad) / c.max_velocity_mps
    while arc_time < circle_time + 10 * dt:
        theta_dot = v * math.tan(delta) / c.wheelbase_m
        x += dt * (v * math.cos(theta) - c.rear_axle_to_com_m * theta_dot * math.sin(theta))
        y += dt * (v * math.sin(theta) + c.rear_axle_to_com_m * theta_dot * math.cos(theta))
        theta += dt * theta_dot
        arc_time += dt
        current = cross_to_goal(x, y, theta)
        if (previous > 0) != (current > 0):
            along = math.cos(theta) * (goal[0] - x) + math.sin(theta) * (goal[1] - y)
            straight = max(abs(along) - c.goal_radius_m, 0.0) / c.max_velocity_mps
            best = min(best, steering + arc_time + straight)
        previous = current
    return best


@pytest.mark.parametrize('seed', range(16))
def test_turn_then_straight_time_matches_a_driven_manoeuvre(seed):
    rng = np.random.default_rng(seed)
    state = [*rng.uniform(-3, 3, 2), rng.uniform(-math.pi, math.pi), rng.uniform(-0.7, 0.7)]
    goal = rng.uniform(-5, 5, 2)
    estimate = turn_then_straight_time(state, goal, **MANOEUVRE)
    driven = min(_drive_turn_then_straight(state, goal, side, direction)
                 for side in (1.0, -1.0) for direction in (1.0, -1.0))
    assert math.isfinite(estimate)
    assert estimate == pytest.approx(driven, abs=2e-3)


def test_goal_beside_the_car_is_still_finite_and_goal_reached_is_zero():
    # Goal level with the centre of mass, just outside the radius: inside the near turning circle.
    assert math.isfinite(turn_then_straight_time([0, 0, 0, 0], [0.0, 0.25], **MANOEUVRE))
    assert turn_then_straight_time([0, 0, 0, 0], [0.1, 0.1], **MANOEUVRE) == 0.0
    straight_ahead = turn_then_straight_time([0, 0, 0, 0], [3.2, 0.0], **MANOEUVRE)
    # Stop-steer-straighten costs 2 * 0.7 / omega_max; the arc is ~0; 3 m at 3 m/s.
    assert straight_ahead == pytest.approx(2 * 0.7 / CONFIG.max_steering_rate_radps + 1.0, abs=1e-6)


def test_plan_arrival_time_is_the_first_stage_inside_the_radius():
    path = np.zeros((5, 4))
    path[:, 0] = [0.0, 0.5, 1.0, 1.5, 2.0]
    assert plan_arrival_time(path, (1.6, 0.0), 0.05, 0.2) == pytest.approx(0.15)
    assert plan_arrival_time(path, (5.0, 0.0), 0.05, 0.2) is None


def test_plan_time_to_goal_is_the_plan_arrival_when_the_goal_is_within_the_horizon():
    optimizer = TrajectoryOptimizer(CONFIG)
    near = optimizer.solve([0, 0, 0, 0], [1.5, 0.0])
    assert near.time_to_goal_s <= CONFIG.horizon_s
    assert near.time_to_goal_s == pytest.approx(
        plan_arrival_time(near.states, (1.5, 0.0), CONFIG.step_s, CONFIG.goal_radius_m))
    far = optimizer.solve([0, 0, 0, 0], [0.0, -8.0], cold_start=True)
    assert far.time_to_goal_s > 8.0 / CONFIG.max_velocity_mps
    assert far.time_to_goal_s <= turn_then_straight_time(far.states[0], (0.0, -8.0), **MANOEUVRE)


def test_braking_and_drive_segments_cost_time_under_an_acceleration_limit():
    from coto_planner.time_to_goal import stop_under_acceleration_limit

    braking = dict(max_acceleration=5.0, step_s=0.05, wheelbase=CONFIG.wheelbase_m,
                   rear_axle_to_com=CONFIG.rear_axle_to_com_m)
    at_rest, stopping = stop_under_acceleration_limit([0.0, 0.0, 0.0, 0.0], 3.0, **braking)
    # 3 m/s down by 0.25 m/s a step: 12 steps, covering 0.05 * (2.75 + 2.5 + ... + 0) = 0.825 m.
    assert stopping == pytest.approx(0.6)
    np.testing.assert_allclose(at_rest, [0.825, 0.0, 0.0, 0.0], atol=1e-12)
    reversing, _ = stop_under_acceleration_limit([0.0, 0.0, 0.0, 0.0], -3.0, **braking)
    assert reversing[0] == pytest.approx(-0.825)
    unlimited = stop_under_acceleration_limit([1.0, 2.0, 0.0, 0.1], 3.0, **{**braking, 'max_acceleration': math.inf})
    assert unlimited[1] == 0.0 and unlimited[0].tolist() == [1.0, 2.0, 0.0, 0.1]
    # Straight ahead: one drive segment, from rest to rest, adds v_max / a_max.
    straight = turn_then_straight_time([0, 0, 0, 0], [3.2, 0.0], **MANOEUVRE)
    limited = turn_then_straight_time([0, 0, 0, 0], [3.2, 0.0], max_acceleration=5.0, **MANOEUVRE)
    assert limited == pytest.approx(straight + CONFIG.max_velocity_mps / 5.0)


def test_acceleration_limited_time_to_goal_is_no_shorter_than_the_instant_speed_one():
    instant = TrajectoryOptimizer(CONFIG)
    limited = TrajectoryOptimizer(CONFIG.replace(max_acceleration_mps2=5.0))
    for goal in ([0.0, -8.0], [-6.0, 1.0], [1.5, 0.0]):
        fast = instant.solve([0, 0, 0, 0], goal, cold_start=True)
        slow = limited.solve([0, 0, 0, 0], goal, cold_start=True, speed=0.0)
        assert slow.success and math.isfinite(slow.time_to_goal_s)
        assert slow.time_to_goal_s >= fast.time_to_goal_s - 1e-9

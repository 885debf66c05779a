"""Plan -> command mapping, the TO controller on CarFlagRun, and the command-line hooks."""

import argparse
import math

import numpy as np
import pytest

from coto_planner.config import PlannerConfig
from coto_planner.evaluation import add_planner_arguments, make_to_controller, planner_config_from_args
from coto_planner.car_model import DELTA, VELOCITY
from coto_planner.to_controller import (PathTracking, TOController, plan_to_action, plan_to_actions,
                                       steering_lag_factor)
from coto_planner.trajectory_optimizer import PlanResult


def _plan(v0=1.0, v1=2.0, delta1=0.3, n=3):
    states = np.zeros((n + 1, 4))
    states[1:, 3] = delta1
    controls = np.zeros((n, 2))
    controls[0, 0], controls[1:, 0] = v0, v1
    return PlanResult(action=np.array([v0, delta1]), states=states, controls=controls, cost=0.0,
                      solve_time_s=1e-3, success=True, degraded=False, iterations=3, status='ok',
                      time_to_goal_s=1.0, cold_start=False)


def _first_order_lag(start, target, lag_s, step_s, substeps=20000):
    """Exact response of a first-order lag over one step, sampled finely: (mean, end)."""
    t = np.linspace(0.0, step_s, substeps + 1)
    angle = target + (start - target) * np.exp(-t / lag_s)
    return float(np.trapezoid(angle, t) / step_s), float(angle[-1])


@pytest.mark.parametrize('command, index', [('mean_lag_compensated', 0), ('end_lag_compensated', 1)])
def test_lag_compensated_steering_makes_the_lagging_hinge_match_the_plan(command, index):
    config = PlannerConfig(steering_command=command)
    measured, planned = 0.1, 0.3
    action = plan_to_action(_plan(delta1=planned), measured, config)
    assert abs(action[1]) < config.max_steering_rad  # not clipped, so the match must be exact
    achieved = _first_order_lag(measured, action[1], config.steering_lag_s, config.step_s)[index]
    assert achieved == pytest.approx(planned, abs=1e-6)
    # Commanding the planned angle as is falls short of it by the lag.
    uncompensated = _first_order_lag(measured, planned, config.steering_lag_s, config.step_s)[index]
    assert uncompensated < planned - 0.01


def test_mapping_velocity_stage_clipping_and_no_compensation():
    planned = PlannerConfig(steering_command='planned')
    np.testing.assert_allclose(plan_to_action(_plan(), 0.0, planned), [1.0, 0.3])
    np.testing.assert_allclose(plan_to_action(_plan(), 0.0, planned.replace(velocity_command_stage=1)), [2.0, 0.3])
    # A large correction saturates at the steering bound rather than asking for more than the car has.
    assert plan_to_action(_plan(delta1=0.69), -0.7, PlannerConfig())[1] == pytest.approx(0.7)
    assert steering_lag_factor(0.05, 0.0, 'mean_lag_compensated') == 0.0
    assert steering_lag_factor(0.05, 0.028, 'end_lag_compensated') == pytest.approx(math.exp(-0.05 / 0.028))


def test_every_stage_gets_the_command_that_follows_the_plan_from_that_stage():
    plan = _plan(v0=1.0, v1=2.0, delta1=0.3, n=3)
    plan.states[2:, 3] = [0.4, 0.45]
    config = PlannerConfig()
    actions = plan_to_actions(plan, 0.1, config)
    assert actions.shape == (3, 2)
    np.testing.assert_array_equal(actions[0], plan_to_action(plan, 0.1, config))  # bitwise: stage 0 == command
    np.testing.assert_allclose(actions[:, 0], [1.0, 2.0, 2.0])
    # From stage k on, the hinge is where the plan put it: its lagging mean angle over the step is delta_{k+1}.
    for k in (1, 2):
        mean, _ = _first_order_lag(plan.states[k, 3], actions[k, 1], config.steering_lag_s, config.step_s)
        assert mean == pytest.approx(plan.states[k + 1, 3], abs=1e-6)
    ahead = plan_to_actions(plan, 0.1, config.replace(velocity_command_stage=1))
    np.testing.assert_allclose(ahead[:, 0], [2.0, 2.0, 2.0])


def _stage_action(plan, k, steering_now, config):
    """The rule for one stage, in Python floats (the reference plan_to_actions must equal row by row)."""
    stage = min(k + config.velocity_command_stage, plan.controls.shape[0] - 1)
    velocity = float(plan.controls[stage, VELOCITY])
    planned = float(plan.states[k + 1, DELTA])
    share = steering_lag_factor(config.step_s, config.steering_lag_s, config.steering_command)
    steering = (planned - share * float(steering_now)) / (1.0 - share)
    return np.array([float(np.clip(velocity, -config.max_velocity_mps, config.max_velocity_mps)),
                     float(np.clip(steering, -config.max_steering_rad, config.max_steering_rad))])


@pytest.mark.parametrize('command', ['planned', 'end_lag_compensated', 'mean_lag_compensated'])
@pytest.mark.parametrize('velocity_command_stage', [0, 1])
def test_plan_to_actions_is_every_stage_action_bit_for_bit(command, velocity_command_stage):
    """All rows at once (what the plan service sends) are the one-row rule applied stage by stage, to the bit."""
    config = PlannerConfig(steering_command=command, velocity_command_stage=velocity_command_stage)
    rng = np.random.default_rng(5)
    for _ in range(50):
        plan = _plan(n=20)
        plan.states[:] = rng.normal(0.0, 0.6, plan.states.shape)     # beyond the limits too: clipped
        plan.controls[:] = rng.normal(0.0, 3.0, plan.controls.shape)
        measured = float(rng.normal(0.0, 0.5))
        rows = [_stage_action(plan, 0, measured, config)]
        rows += [_stage_action(plan, k, plan.states[k, 3], config) for k in range(1, 20)]
        np.testing.assert_array_equal(plan_to_actions(plan, measured, config), np.array(rows))
        np.testing.assert_array_equal(plan_to_action(plan, measured, config), rows[0])


def test_path_tracking_compares_each_plan_with_the_positions_that_followed():
    tracking = PathTracking(horizon_steps=2)
    tracking.start_episode()
    for t in range(3):
        plan = _plan(n=2)
        plan.states[:, 0] = [t, t + 1.0, t + 2.0]  # predicts 1 m per step along x
        tracking.record(plan, np.array([float(t), 0.0]))
    tracking.finish_episode(np.array([3.5, 0.0]))  # last step went 0.5 m further than predicted
    summary = tracking.episode_summary()
    # One-step errors: 0, 0, 0.5; two-step errors: 0 (t=0), 0.5 (t=1).
    assert summary['path_error_1step_m'] == pytest.approx(0.5 / 3)
    assert summary['path_error_horizon_mean_m'] == pytest.approx(1.0 / 5)
    assert summary['path_error_horizon_end_m'] == pytest.approx(0.25)


def test_planner_arguments_precedence_yaml_then_flags(tmp_path):
    yaml_file = tmp_path / 'planner.yaml'
    yaml_file.write_text('planner:\n  ros__parameters:\n    frame_id: odom\n    horizon_steps: 12\n'
                         '    solver: ipopt\n    weight_x: 2.0\n')
    parser = argparse.ArgumentParser()
    add_planner_arguments(parser.add_argument_group('planner'))
    config = planner_config_from_args(parser.parse_args(
        ['--planner-config', str(yaml_file), '--planner-solver', 'fatrop', '--planner-dt', '0.1']))
    assert (config.horizon_steps, config.solver, config.weight_x, config.step_s) == (12, 'fatrop', 2.0, 0.1)
    assert planner_config_from_args(parser.parse_args([])) == PlannerConfig()
    assert not planner_config_from_args(parser.parse_args(['--planner-cold-start-only'])).warm_start
    with pytest.raises(ValueError, match='horizon_steps'):
        planner_config_from_args(parser.parse_args(['--planner-horizon', '0']))
    with pytest.raises(ValueError, match='cannot read'):
        planner_config_from_args(parser.parse_args(['--planner-config', str(tmp_path / 'missing.yaml')]))
    assert isinstance(make_to_controller(parser.parse_args(['--planner-horizon', '8'])), TOController)
    assert make_to_controller(PlannerConfig(horizon_steps=9)).config.horizon_steps == 9


@pytest.fixture(scope='module')
def env():
    from coto_sim.car_flag_run import CarFlagRunEnv

    environment = CarFlagRunEnv()
    yield environment
    environment.close()


# Results, not speed, are tested here: a generous time budget keeps a loaded machine from degrading solves.
RELAXED = PlannerConfig(time_budget_s=1.0)


def test_facing_the_goal_the_car_drives_toward_it(env):
    controller = TOController(RELAXED)
    env.reset(seed=7, options={'goal': (3.0, 0.0)})  # the car starts at the origin facing +x
    controller.reset(env)
    start = env.distance_to_goal
    action, info = controller.act(env, None)
    assert info['to_success'] and info['to_cold_start']
    assert action[0] > 2.0 and abs(action[1]) < 0.05
    distances = [start]
    for _ in range(10):
        env.step(action)
        distances.append(env.distance_to_goal)
        action, info = controller.act(env, None)
        assert info['to_success'] and not info['to_cold_start']
    # Every step gets closer; from standstill the car accelerates at ~5 m/s^2, so 0.5 s cover ~0.6 m.
    assert np.all(np.diff(distances) < 0)
    assert distances[-1] < start - 0.5


def test_to_controller_runs_an_episode_and_reports_tracking(env):
    from coto_sim.rollout import evaluation_seeds, run_episodes

    controller = make_to_controller(RELAXED)
    (result,) = run_episodes(env, controller, evaluation_seeds(1), progress=False)
    assert result.steps == env.config.episode_steps
    assert result.episode_return > 3.0 and result.goals_reached >= 1
    assert result.info['to_success'] == 1.0 and result.info['to_degraded'] == 0.0
    # Cold at the start and at every new flag, warm otherwise.
    assert result.info['to_cold_start'] == pytest.approx((1 + result.goals_reached) / result.steps)
    assert 0.0 < result.info['path_error_1step_m'] < 0.05
    assert result.info['path_error_1step_m'] < result.info['path_error_horizon_mean_m']
    assert 0.0 < result.info['to_solve_time_max_s'] < 1.0


def test_acceleration_limited_to_controller_commands_speeds_the_car_can_reach(env):
    config = RELAXED.replace(max_acceleration_mps2=5.0)
    controller = TOController(config)
    env.reset(seed=7, options={'goal': (-0.8, 1.85)})  # 2 m away, 113 deg to the left of the heading
    controller.reset(env)
    step = config.max_acceleration_mps2 * config.step_s
    velocities = []
    for _ in range(30):
        measured = env.car_state().forward_speed
        action, info = controller.act(env, None)
        assert info['to_success'], info
        assert abs(action[0] - measured) <= step + 1e-7, (action[0], measured)
        velocities.append(action[0])
        env.step(action)
    # The plan is consistent with the motion it started: one direction, no forward/reverse flip-flopping.
    assert np.count_nonzero(np.diff(np.sign(velocities)[1:])) <= 1, velocities


def test_plan_ahead_leaves_the_warm_start_alone_and_an_adopted_plan_is_the_solve_it_replaces():
    """The arbiter's look-ahead solves from shadow states; the controller's next step must not notice, and
    adopting the plan made from the state the car did land in must equal solving there (bit for bit)."""
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv

    env = CarFlagRunEnv(CarFlagRunConfig())
    try:
        def first_two_steps(look_ahead: bool):
            env.reset(seed=3)
            controller = TOController(PlannerConfig(time_budget_s=10.0))
            controller.reset(env)
            action, _ = controller.act(env, None)
            outcomes = env.simulate([np.array([-1.0, 0.5]), action])   # a candidate the car will not take
            if look_ahead:
                controller.plan_ahead(outcomes[0].state, env.goal)      # must leave no trace
                ahead = controller.plan_ahead(outcomes[1].state, env.goal)
                controller.offer([ahead])
            env.step(action)
            second, info = controller.act(env, None)
            return controller.last_plan, second, (ahead if look_ahead else None)

        plain_plan, plain_action, _ = first_two_steps(False)
        plan, action, ahead = first_two_steps(True)
        assert plan is ahead.plan                                     # adopted: no second solve
        np.testing.assert_array_equal(plan.states, plain_plan.states)
        np.testing.assert_array_equal(action, plain_action)
    finally:
        env.close()


def test_an_adopted_plan_is_dropped_when_the_car_lands_elsewhere():
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv

    env = CarFlagRunEnv(CarFlagRunConfig())
    try:
        env.reset(seed=3)
        controller = TOController(PlannerConfig(time_budget_s=10.0))
        controller.reset(env)
        action, _ = controller.act(env, None)
        other = np.array([-1.0, 0.5])
        outcomes = env.simulate([other, action])
        controller.offer([controller.plan_ahead(outcomes[1].state, env.goal)])
        env.step(other)                                               # the car went elsewhere
        controller.act(env, None)
        np.testing.assert_array_equal(controller.last_plan.states[0, :2], [env.car_state().x, env.car_state().y])
    finally:
        env.close()

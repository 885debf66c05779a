"""CarFlagRun core: Gymnasium conformance, determinism, exact shadow simulation, physics, validation."""

import math
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import coto_sim
from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv, observation_from_state

CONTROL_DT = 0.05


@pytest.fixture
def env():
    environment = CarFlagRunEnv()
    yield environment
    environment.close()


@pytest.fixture
def twin_envs():
    first, second = CarFlagRunEnv(), CarFlagRunEnv()
    yield first, second
    first.close()
    second.close()


def random_actions(seed, count, bounds=(3.0, 0.7)):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, size=(count, 2)) * np.asarray(bounds)


def snapshot(env, observation, reward=None, info=None):
    """Everything observable about the env after a step, for exact comparisons."""
    return {'physics': env.world.full_physics_state(), 'observation': np.array(observation), 'reward': reward,
            'state': env.car_state().as_array(), 'goal': env.goal,
            'goals_reached': None if info is None else info['goals_reached']}


def assert_snapshots_equal(a, b, context=''):
    for key in a:
        if isinstance(a[key], np.ndarray):
            assert np.array_equal(a[key], b[key]), f'{key} differs {context}'
        else:
            assert a[key] == b[key], f'{key} differs {context}: {a[key]!r} != {b[key]!r}'


def test_check_env_passes_direct_and_registered():
    with warnings.catch_warnings():
        # Physical-unit action bounds and unbounded velocities are deliberate (design.md §1); check_env only
        # *recommends* otherwise. Everything else it reports would be an error.
        warnings.simplefilter('ignore', UserWarning)
        direct = CarFlagRunEnv()
        check_env(direct)
        direct.close()
        registered = gymnasium.make(coto_sim.ENV_ID)
        check_env(registered.unwrapped)
        assert isinstance(registered.unwrapped, CarFlagRunEnv)
        registered.close()


def test_rgb_render_produces_an_image():
    rendering = CarFlagRunEnv(render_mode='rgb_array')
    rendering.reset(seed=0)
    image = rendering.render()
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8 and image.std() > 0
    rendering.close()


def test_same_seed_gives_bit_identical_episode_across_instances_and_history(twin_envs):
    first, second = twin_envs
    second.reset(seed=99)  # some unrelated history first: resets must not depend on it
    for action in random_actions(5, 30):
        second.step(action)
    obs_a, _ = first.reset(seed=7)
    obs_b, _ = second.reset(seed=7)
    assert np.array_equal(obs_a, obs_b)
    for step, action in enumerate(random_actions(1, 120)):
        result_a = first.step(action)
        result_b = second.step(action)
        assert_snapshots_equal(snapshot(first, result_a[0], result_a[1], result_a[4]),
                               snapshot(second, result_b[0], result_b[1], result_b[4]), f'at step {step}')


def test_different_seeds_give_different_goals(env):
    _, info_a = env.reset(seed=1)
    _, info_b = env.reset(seed=2)
    assert not np.array_equal(info_a['goal'], info_b['goal'])


@pytest.mark.parametrize('checkpoint_interval', [1, 2, 3])
def test_simulate_then_step_equals_step_alone_bit_for_bit(checkpoint_interval):
    """Covers every commit path: last candidate, earlier candidate, an unsimulated action, repeats,
    plain steps between shadow steps, with the checkpoint replayed or freshly saved."""
    shadowed = CarFlagRunEnv(shadow_checkpoint_interval=checkpoint_interval)
    plain = CarFlagRunEnv()
    shadowed.reset(seed=11)
    plain.reset(seed=11)
    rng = np.random.default_rng(3)
    for step in range(80):
        candidates = list(random_actions(1000 + step, 3 if step % 5 == 0 else 2))
        pattern = step % 5
        if pattern == 4:                                 # a plain step: the checkpoint ages unused
            result_s, result_p = shadowed.step(candidates[0]), plain.step(candidates[0])
            assert_snapshots_equal(snapshot(shadowed, result_s[0], result_s[1], result_s[4]),
                                   snapshot(plain, result_p[0], result_p[1], result_p[4]), f'at step {step}')
            continue
        if pattern == 0:
            chosen = candidates[-1]                      # the world already holds it
        elif pattern == 1:
            chosen = candidates[0]                       # restored and re-simulated
        elif pattern == 2:
            chosen = rng.uniform([-3, -0.7], [3, 0.7])   # none of them
        else:
            shadowed.simulate(candidates[:1])            # several simulate calls from one state
            chosen = candidates[1]
        before = shadowed.car_state()
        shadowed.simulate(candidates)
        assert shadowed.car_state() == before, 'simulate must not change the real state'
        result_s = shadowed.step(chosen)
        result_p = plain.step(chosen)
        assert_snapshots_equal(snapshot(shadowed, result_s[0], result_s[1], result_s[4]),
                               snapshot(plain, result_p[0], result_p[1], result_p[4]),
                               f'at step {step} (pattern {pattern})')
    shadowed.close()
    plain.close()


@pytest.mark.parametrize('checkpoint_interval,expected_saves', [(1, 19), (2, 9), (3, 6)])
def test_shadow_steps_save_only_every_checkpoint_interval(monkeypatch, checkpoint_interval, expected_saves):
    env = CarFlagRunEnv(shadow_checkpoint_interval=checkpoint_interval)
    env.reset(seed=0)
    saves = []
    original_save = env.world.save
    monkeypatch.setattr(env.world, 'save', lambda: saves.append(1) or original_save())
    for step in range(20):  # the first step uses the start snapshot: no save
        candidates = random_actions(step, 2)
        env.simulate(candidates)
        env.step(candidates[-1])
    assert len(saves) == expected_saves
    for _ in range(30):  # plain steps never save, and drop the aged checkpoint instead of growing it
        env.step([1.0, 0.0])
    assert len(saves) == expected_saves and env._checkpoint is None
    env.close()


def test_executed_candidate_matches_its_shadow_prediction(env):
    env.reset(seed=4)
    for step in range(40):
        candidates = random_actions(step, 2)
        outcomes = env.simulate(candidates)
        winner = int(np.argmax([o.reward for o in outcomes]))
        observation, reward, _, _, info = env.step(candidates[winner])
        predicted = outcomes[winner]
        assert predicted.reward == reward
        assert np.array_equal(predicted.observation, observation)
        assert predicted.state == info['state'] == env.car_state()
        assert predicted.goal_reached == info['goal_reached']


def test_duplicate_candidates_share_one_outcome(env):
    env.reset(seed=0)
    a, b = [1.0, 0.2], [-1.0, 0.0]
    first, second, again = env.simulate([a, b, a])
    assert again is first
    assert first.state != second.state


def test_shadow_outcome_observation_is_read_only(env):
    env.reset(seed=0)
    (outcome,) = env.simulate([[1.0, 0.0]])
    with pytest.raises(ValueError):
        outcome.observation[0] = 0.0
    observation, *_ = env.step([1.0, 0.0])
    observation[0] = -1.0  # what step returns is the caller's own array
    assert outcome.observation[0] != -1.0


@pytest.mark.parametrize('velocity', [0.5, 1.5, 3.0, -1.0, -3.0])
def test_commanded_velocity_is_reached_at_steady_state(env, velocity):
    env.reset(seed=0)
    speeds = []
    for step in range(60):  # 3 s: the car reaches 3 m/s in about 1 s
        _, _, _, _, info = env.step([velocity, 0.0])
        if step >= 40:
            speeds.append(info['state'].forward_speed)
    mean_speed = float(np.mean(speeds))
    assert abs(mean_speed - velocity) <= 0.1 * abs(velocity), f'{mean_speed:.3f} m/s for {velocity} m/s'
    assert abs(env.car_state().lateral_speed) < 0.1 * abs(velocity)


@pytest.mark.parametrize('steering', [0.7, -0.35, 0.0, -0.7])
def test_steering_reaches_its_target(env, steering):
    env.reset(seed=0)
    for _ in range(10):  # 0.5 s
        env.step([1.0, steering])
    state = env.car_state()
    assert abs(state.steering_angle - steering) < 0.01
    assert abs(state.steering_rate) < 0.05
    if steering != 0.0:  # positive steering turns left (counter-clockwise) when driving forward
        assert math.copysign(1.0, state.yaw_rate) == math.copysign(1.0, steering)


def test_flag_moves_within_goal_radius_without_reward_jump(env):
    env.reset(seed=21, options={'goal': (0.8, 0.0)})  # straight ahead of the car, which faces +x
    old_goal = env.goal
    for _ in range(40):
        distance_before = env.distance_to_goal
        observation, reward, _, _, info = env.step([1.0, 0.0])
        distance_to_old_goal = math.hypot(old_goal[0] - env.car_state().x, old_goal[1] - env.car_state().y)
        if info['goal_reached']:
            break
        assert distance_to_old_goal > 0.2
    else:
        pytest.fail('the car never reached a flag 0.8 m straight ahead')
    assert distance_before > 0.2 >= distance_to_old_goal
    # The reward of the switching step is the progress towards the OLD flag: no jump to the new one.
    assert reward == pytest.approx(distance_before - distance_to_old_goal, abs=1e-12)
    assert 0.0 < reward <= 1.5 * 1.0 * CONTROL_DT
    assert info['goals_reached'] == 1 == env.goals_reached
    new_goal = info['goal']
    assert not np.array_equal(new_goal, old_goal)
    assert np.array_equal(observation, observation_from_state(env.car_state(), new_goal))
    assert abs(new_goal).max() <= 5.0  # the square of 10 m centred on the start
    _, next_reward, _, _, _ = env.step([1.0, 0.0])
    assert abs(next_reward) <= 1.5 * 1.0 * CONTROL_DT  # measured against the new flag from its first step


def test_shadow_of_a_goal_reaching_step_predicts_the_new_flag_and_draws_nothing(twin_envs):
    shadowed, plain = twin_envs
    for environment in twin_envs:
        environment.reset(seed=5, options={'goal': (0.35, 0.0)})
    reached_in_shadow = False
    for _ in range(20):
        (outcome,) = shadowed.simulate([[1.0, 0.0]])
        reached_in_shadow |= outcome.goal_reached
        result_s = shadowed.step([1.0, 0.0])
        result_p = plain.step([1.0, 0.0])
        assert np.array_equal(outcome.observation, result_s[0])
        assert_snapshots_equal(snapshot(shadowed, result_s[0], result_s[1], result_s[4]),
                               snapshot(plain, result_p[0], result_p[1], result_p[4]))
    assert reached_in_shadow and shadowed.goals_reached >= 1


def test_episode_lasts_exactly_episode_steps_then_requires_reset(env):
    env.reset(seed=0)
    for step in range(1, 201):
        _, _, terminated, truncated, info = env.step([0.5, 0.1])
        assert terminated is False
        assert truncated is (step == 200)
        assert info['step'] == step == env.episode_step
    assert info['sim_time'] == pytest.approx(10.0)
    with pytest.raises(RuntimeError, match='reset'):
        env.step([0.0, 0.0])
    with pytest.raises(RuntimeError, match='reset'):
        env.simulate([[0.0, 0.0]])
    env.reset(seed=0)
    assert env.episode_step == 0
    env.step([0.0, 0.0])


def test_step_before_reset_is_a_clear_error():
    fresh = CarFlagRunEnv()
    with pytest.raises(RuntimeError, match='reset'):
        fresh.step([0.0, 0.0])
    fresh.close()


BAD_ACTIONS = [
    ([math.nan, 0.0], 'finite'),
    ([0.0, math.inf], 'finite'),
    ([-math.inf, 0.1], 'finite'),
    ([1.0, 0.0, 0.0], 'shape'),
    ([[1.0, 0.0]], 'shape'),
    (1.0, 'shape'),
    ([], 'shape'),
    (['fast', 'left'], 'two numbers'),
    (None, 'shape'),
]


@pytest.mark.parametrize('action,message', BAD_ACTIONS)
def test_invalid_actions_raise_and_leave_env_usable(twin_envs, action, message):
    env, reference = twin_envs
    env.reset(seed=3)
    reference.reset(seed=3)
    env.step([1.0, 0.1])
    reference.step([1.0, 0.1])
    env.simulate([[0.5, 0.0], [2.0, -0.3]])
    with pytest.raises(ValueError, match=message):
        env.step(action)
    with pytest.raises(ValueError, match=message):
        env.simulate([[0.5, 0.0], action])
    assert env.episode_step == 1
    result = env.step([2.0, -0.3])
    expected = reference.step([2.0, -0.3])
    assert_snapshots_equal(snapshot(env, result[0], result[1], result[4]),
                           snapshot(reference, expected[0], expected[1], expected[4]))


def test_simulate_rejects_a_bare_action_instead_of_iterating_its_numbers(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match='sequence of actions'):
        env.simulate(np.array([1.0, 0.0]))
    assert env.simulate([]) == []


def test_out_of_range_actions_are_clipped_by_default(twin_envs):
    env, reference = twin_envs
    env.reset(seed=2)
    reference.reset(seed=2)
    assert np.array_equal(env.validate_action([5.0, -2.0]), [3.0, -0.7])
    for raw, clipped in (([5.0, 1.0], [3.0, 0.7]), ([-10.0, -0.9], [-3.0, -0.7])):
        result = env.step(raw)
        expected = reference.step(clipped)
        assert_snapshots_equal(snapshot(env, result[0], result[1], result[4]),
                               snapshot(reference, expected[0], expected[1], expected[4]))
    outcome, = env.simulate([[9.0, 0.0]])
    assert outcome is env.simulate([[3.0, 0.0]])[0], 'a clipped candidate is the clipped action'


def test_out_of_range_actions_are_errors_when_configured():
    strict = CarFlagRunEnv(CarFlagRunConfig(action_out_of_range='error'))
    strict.reset(seed=0)
    with pytest.raises(ValueError, match='outside the bounds'):
        strict.step([3.5, 0.0])
    with pytest.raises(ValueError, match='outside the bounds'):
        strict.simulate([[0.0, 0.0], [0.0, -0.71]])
    strict.step([3.0, -0.7])  # the bounds themselves are valid
    assert strict.episode_step == 1
    strict.close()


def test_reset_options_are_validated(env):
    with pytest.raises(ValueError, match='goal'):
        env.reset(seed=0, options={'goal': (math.nan, 0.0)})
    with pytest.raises(ValueError, match='unknown reset option'):
        env.reset(seed=0, options={'start': (0.0, 0.0)})
    _, info = env.reset(seed=0, options={'goal': (1.5, -2.0)})
    assert np.array_equal(info['goal'], [1.5, -2.0])


@pytest.mark.parametrize('region', ['square', 'ring'])
def test_goals_are_drawn_in_their_region(region):
    environment = CarFlagRunEnv(goal_region=region, goal_radius=100.0, episode_steps=60)
    environment.reset(seed=8)
    goals = [environment.goal]
    for _ in range(59):  # a huge radius makes every step reach the flag: a new goal per step
        _, _, _, _, info = environment.step([0.0, 0.0])
        goals.append(info['goal'])
    goals = np.array(goals)
    assert len(np.unique(goals, axis=0)) == 60
    if region == 'square':
        assert np.all(np.abs(goals) <= 5.0)
    else:
        distances = np.hypot(goals[:, 0], goals[:, 1])
        assert np.all((distances >= 1.0 - 1e-3) & (distances <= 5.0 + 1e-3))
    environment.close()


def test_gamma_below_one_shapes_the_reward():
    discounted = CarFlagRunEnv(reward_gamma=0.9)
    discounted.reset(seed=1, options={'goal': (3.0, 0.0)})
    before = discounted.distance_to_goal
    _, reward, _, _, _ = discounted.step([0.0, 0.0])
    assert reward == pytest.approx(before - 0.9 * discounted.distance_to_goal)
    discounted.close()


def test_observation_is_the_papers_seven_numbers(env):
    observation, info = env.reset(seed=6, options={'goal': (-1.0, 1.0)})
    state = info['state']
    assert observation.shape == (7,)
    assert observation[0] == pytest.approx(math.hypot(-1.0 - state.x, 1.0 - state.y))
    assert observation[1] == pytest.approx(math.atan2(1.0 - state.y, -1.0 - state.x) - state.yaw)
    for _ in range(10):
        observation, *_ , info = env.step([2.0, 0.5])
    state = info['state']
    assert np.array_equal(observation[2:], [state.steering_angle, state.vx, state.vy, state.yaw_rate,
                                             state.steering_rate])
    assert -math.pi <= observation[1] <= math.pi


@pytest.mark.parametrize('checkpoint_interval', [1, 2])
def test_shadow_continuation_predicts_the_steps_it_simulates_and_leaves_the_episode_exact(checkpoint_interval):
    """The path is what stepping those commands gives, row 0 is simulate's outcome, and every way of
    executing afterwards (the continued candidate, the other one, none of them) equals the plain run."""
    shadowed, plain = CarFlagRunEnv(shadow_checkpoint_interval=checkpoint_interval), CarFlagRunEnv()
    shadowed.reset(seed=5)
    plain.reset(seed=5)
    history = []
    for step in range(12):
        candidates = list(random_actions(2000 + step, 2))
        commands = random_actions(3000 + step, 6)
        outcomes = shadowed.simulate(candidates)
        before = shadowed.car_state()
        continued = step % 2
        path, last = shadowed.shadow_continuation(
            candidates[continued], lambda k, state, obs, commands=commands: commands[k], 6)
        assert (path[-1] == [last.x, last.y]).all()
        assert shadowed.car_state() == before, 'a continuation must not change the real state'
        assert (path[0] == [outcomes[continued].state.x, outcomes[continued].state.y]).all()
        # What the path claims: the same commands stepped for real from the same state.
        probe = CarFlagRunEnv()
        probe.reset(seed=5)
        for action in history + [candidates[continued]]:
            probe.step(action)
        expected = [probe.car_state()]
        for command in commands:
            probe.step(command)
            expected.append(probe.car_state())
        probe.close()
        assert np.array_equal(path, np.array([[s.x, s.y] for s in expected])), f'at step {step}'
        chosen = [candidates[0], candidates[1], random_actions(4000 + step, 1)[0]][step % 3]
        result_s, result_p = shadowed.step(chosen), plain.step(chosen)
        history.append(np.asarray(chosen))
        assert_snapshots_equal(snapshot(shadowed, result_s[0], result_s[1], result_s[4]),
                               snapshot(plain, result_p[0], result_p[1], result_p[4]), f'at step {step}')
    shadowed.close()
    plain.close()


def test_shadow_continuation_stops_on_none_and_rejects_bad_commands_without_harm(env):
    env.reset(seed=7)
    path, _ = env.shadow_continuation([1.0, 0.0], lambda k, state, obs: [3.0, 0.0] if k < 2 else None, 5)
    assert path.shape == (6, 2) and (path[3:] == path[2]).all() and path[2, 0] > path[0, 0]
    with pytest.raises(ValueError, match='action must be finite'):
        env.shadow_continuation([1.0, 0.0], lambda k, state, obs: [math.nan, 0.0], 3)
    with pytest.raises(ValueError, match='steps must be a whole number'):
        env.shadow_continuation([1.0, 0.0], lambda k, state, obs: [1.0, 0.0], -1)
    observation, reward, *_ = env.step([1.0, 0.0])                # the env is still usable, and exact
    fresh = CarFlagRunEnv()
    fresh.reset(seed=7)
    assert np.array_equal(fresh.step([1.0, 0.0])[0], observation)
    fresh.close()

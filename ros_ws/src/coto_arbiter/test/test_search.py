"""The exact-simulator search (coto_arbiter.search): it leaves the episode alone, it is a function of its seed, it
acts with any budget, and it never learns the next flag.

Budgets here are tiny (a few rollouts of a few steps): these check the rules, not the search's strength
(bench/ceiling.py measures that).
"""
import math

import numpy as np
import pytest

from coto_arbiter.search import SearchConfig, SearchController
from coto_planner.config import PlannerConfig
from coto_planner.evaluation import load_preset
from coto_planner.to_controller import TOController
from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv

SEED = 1_000_000_003
TINY = dict(samples=8, horizon_steps=8, rounds=2, elites=2, previous_elites=2)


class TinyPolicy:
    """A deterministic stand-in for a policy: full speed, steering toward the flag (heading error, clipped)."""

    def mode_actions(self, observations):
        observations = np.atleast_2d(observations)
        return np.column_stack([np.full(len(observations), 3.0), np.clip(observations[:, 1], -0.7, 0.7)])


def planner():
    return TOController(PlannerConfig.from_dict(load_preset('progress')).replace(time_budget_s=10.0))


@pytest.fixture(scope='module')
def envs():
    made = [CarFlagRunEnv(CarFlagRunConfig()) for _ in range(2)]
    yield made
    for env in made:
        env.close()


def rng_state(env):
    return env.np_random.bit_generator.state


def test_the_search_leaves_the_real_state_the_flags_and_the_random_stream_untouched(envs):
    searched, plain = envs
    controller = SearchController(SearchConfig(**TINY), planner(), TinyPolicy())
    observation, _ = searched.reset(seed=SEED)
    plain.reset(seed=SEED)
    controller.reset(searched)
    for _ in range(4):
        before = (searched.car_state(), searched.goal, searched._next_goal.copy(), rng_state(searched),
                  searched.episode_step, searched.distance_to_goal)
        action, info = controller.act(searched, observation)
        after = (searched.car_state(), searched.goal, searched._next_goal.copy(), rng_state(searched),
                 searched.episode_step, searched.distance_to_goal)
        assert before[0] == after[0] and before[3] == after[3] and before[4:] == after[4:]
        assert np.array_equal(before[1], after[1]) and np.array_equal(before[2], after[2])
        assert info['search_rollouts'] == TINY['samples']
        # The world the search left behind continues exactly as a world that never searched.
        observation, reward, *_ = searched.step(action)
        _, plain_reward, *_ = plain.step(action)
        assert reward == plain_reward and searched.car_state() == plain.car_state()
        assert np.array_equal(searched.world.full_physics_state(), plain.world.full_physics_state())
        assert rng_state(searched) == rng_state(plain)


def actions_of(env, config, steps=5, seed=SEED, with_planner=False):
    controller = SearchController(config, planner() if with_planner else None, TinyPolicy())
    observation, _ = env.reset(seed=seed)
    controller.reset(env)
    actions = []
    for _ in range(steps):
        action, _ = controller.act(env, observation)
        actions.append(action)
        observation, *_ = env.step(action)
    return np.array(actions)


def test_the_search_is_a_function_of_its_seed_and_the_episode(envs):
    env = envs[0]
    first = actions_of(env, SearchConfig(**TINY, seed=7), with_planner=True)
    actions_of(env, SearchConfig(**TINY, seed=7), seed=SEED + 1)        # another episode in between
    again = actions_of(env, SearchConfig(**TINY, seed=7), with_planner=True)
    other = actions_of(env, SearchConfig(**TINY, seed=8), with_planner=True)
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)


@pytest.mark.parametrize('config', [SearchConfig(samples=1, horizon_steps=1, to_warm_start=False,
                                                 policy_warm_start=False, previous_elites=0),
                                    SearchConfig(samples=1, horizon_steps=3)])
def test_a_tiny_budget_still_gives_a_valid_action(envs, config):
    env = envs[0]
    actions = actions_of(env, config, steps=3)
    assert actions.shape == (3, 2) and np.all(np.isfinite(actions))
    assert np.all(np.abs(actions[:, 0]) <= 3.0) and np.all(np.abs(actions[:, 1]) <= 0.7)


def test_the_horizon_stops_at_the_episode_end():
    env = CarFlagRunEnv(CarFlagRunConfig(episode_steps=3))
    try:
        controller = SearchController(SearchConfig(samples=2, horizon_steps=40), None, TinyPolicy())
        observation, _ = env.reset(seed=SEED)
        controller.reset(env)
        simulated = []
        for _ in range(3):
            action, info = controller.act(env, observation)
            simulated.append(info['search_sim_steps'] / info['search_rollouts'])
            observation, *_ = env.step(action)
        assert max(simulated) <= 3 and simulated[-1] == 1
    finally:
        env.close()


def test_a_recorded_closed_loop_replays_to_the_value_it_was_given(envs):
    env = envs[0]
    controller = SearchController(SearchConfig(**TINY), planner(), TinyPolicy())
    observation, _ = env.reset(seed=SEED)
    controller.reset(env)
    step = controller._step_context(env)
    from coto_arbiter.search import SearchStats
    stats = SearchStats()
    for closed in (controller._to_rollout(env, observation, step, stats),
                   controller._policy_rollout(env, observation, step, stats)):
        replayed = controller._evaluate(env, step, closed.actions, 'previous', stats)
        assert replayed.value == closed.value and math.isfinite(closed.value)


def test_the_next_flag_never_changes_what_the_search_does():
    """Two episodes alike but for the flag after the first: the search acts alike until it reaches the first."""
    config = SearchConfig(**TINY)
    worlds = [CarFlagRunEnv(CarFlagRunConfig()) for _ in range(2)]
    try:
        controllers = [SearchController(config, planner(), TinyPolicy()) for _ in worlds]
        observations = []
        for env, controller, next_goal in zip(worlds, controllers, ([4.0, 4.0], [-4.0, -3.0])):
            observation, _ = env.reset(seed=SEED, options={'goal': (0.8, 0.1)})
            env._next_goal = np.array(next_goal)      # the only difference, hidden where the env keeps it
            controller.reset(env)
            observations.append(observation)
        for _ in range(30):
            actions = [controller.act(env, observation)[0]
                       for env, controller, observation in zip(worlds, controllers, observations)]
            assert np.array_equal(actions[0], actions[1])
            steps = [env.step(action) for env, action in zip(worlds, actions)]
            observations = [s[0] for s in steps]
            if steps[0][4]['goal_reached']:
                break
        else:
            pytest.fail('the first flag, 0.8 m ahead, was not reached in 30 steps')
        assert not np.array_equal(worlds[0].goal, worlds[1].goal)      # from here on the episodes differ
    finally:
        for env in worlds:
            env.close()


def test_the_vectorised_way_to_go_is_the_planners_turn_then_straight_length():
    from coto_arbiter.search import way_to_go_lengths
    from coto_planner.time_to_goal import turn_then_straight_time

    rng = np.random.default_rng(0)
    for _ in range(50):
        position, yaw = rng.uniform(-5, 5, 2), rng.uniform(-4, 4)
        goals = np.vstack([rng.uniform(-5, 5, (4, 2)), position + rng.uniform(-0.3, 0.3, 2)])
        lengths = way_to_go_lengths(position, yaw, goals, wheelbase=0.325, rear_axle_to_com=0.2, max_steering=0.7,
                                    goal_radius=0.2)
        expected = [3.0 * turn_then_straight_time((*position, yaw, 0.1), goal, wheelbase=0.325, rear_axle_to_com=0.2,
                                                  max_velocity=3.0, max_steering=0.7, max_steering_rate=math.inf,
                                                  goal_radius=0.2) for goal in goals]
        np.testing.assert_allclose(lengths, expected, rtol=0, atol=1e-12)


def test_virtual_flags_cover_the_region_flags_are_drawn_from():
    from coto_arbiter.search import virtual_flags

    square = virtual_flags(CarFlagRunConfig(), (1.0, -2.0), 8)
    assert square.shape == (64, 2)
    np.testing.assert_allclose(square.mean(axis=0), [1.0, -2.0], atol=1e-12)
    assert np.all(np.abs(square - [1.0, -2.0]) < 5.0)
    ring = virtual_flags(CarFlagRunConfig(goal_region='ring'), (0.0, 0.0), 4)
    assert np.all((np.hypot(*ring.T) > 1.0) & (np.hypot(*ring.T) < 5.0))
    assert virtual_flags(CarFlagRunConfig(), (0.0, 0.0), 0).shape == (0, 2)

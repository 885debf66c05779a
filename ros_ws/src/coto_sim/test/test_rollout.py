"""Controller protocol, run_episodes and the seed convention."""

import numpy as np
import pytest

from coto_sim.car_flag_run import CarFlagRunEnv
from coto_sim.rollout import (EVALUATION_SEED_BASE, TEST_SEED_BASE, episode_set_of, seed_range, Controller, EpisodeResult, run_episodes, evaluation_seeds,
                              training_episode_seed)


class ShadowPicker:
    """Simulates two candidates and executes the better one: the shape of the CoTO arbiter."""

    def __init__(self):
        self.resets = 0

    def reset(self, env):
        self.resets += 1

    def act(self, env, observation):
        heading_error = observation[1]
        towards = np.array([1.5, np.clip(heading_error, -0.7, 0.7)])
        away = np.array([-1.0, 0.0])
        rewards = [outcome.reward for outcome in env.simulate([towards, away])]
        picked_towards = rewards[0] >= rewards[1]
        return (towards if picked_towards else away), {'picked_towards': picked_towards, 'label': 'x'}

    def episode_info(self):
        return {'resets_so_far': self.resets}


@pytest.fixture
def short_env():
    env = CarFlagRunEnv(episode_steps=25)
    yield env
    env.close()


def test_run_episodes_returns_results_and_step_records(short_env):
    controller = ShadowPicker()
    assert isinstance(controller, Controller)
    records = []
    results = run_episodes(short_env, controller, evaluation_seeds(2), progress=False, on_step=records.append)
    assert [r.seed for r in results] == [EVALUATION_SEED_BASE, EVALUATION_SEED_BASE + 1]
    assert all(isinstance(r, EpisodeResult) and r.steps == 25 for r in results)
    assert len(records) == 50 and records[0].step == 0 and records[-1].truncated
    first_episode = [rec for rec in records if rec.seed == EVALUATION_SEED_BASE]
    assert results[0].episode_return == pytest.approx(sum(rec.reward for rec in first_episode))
    assert 0.0 <= results[0].info['picked_towards'] <= 1.0
    assert 'label' not in results[0].info  # only numbers and booleans are averaged
    assert results[1].info['resets_so_far'] == 2
    assert results[0].episode_return > 0.5  # it does drive towards the flag
    assert np.array_equal(records[1].observation, records[0].next_observation)


def test_run_episodes_is_reproducible(short_env):
    first = run_episodes(short_env, ShadowPicker(), [3, 4], progress=False)
    second = run_episodes(short_env, ShadowPicker(), [3, 4], progress=False)
    assert [r.episode_return for r in first] == [r.episode_return for r in second]


def test_seed_convention_separates_training_from_evaluation():
    assert evaluation_seeds(3, start=10) == [EVALUATION_SEED_BASE + 10, EVALUATION_SEED_BASE + 11,
                                             EVALUATION_SEED_BASE + 12]
    seeds = {training_episode_seed(train_seed, episode) for train_seed in range(5) for episode in range(2000)}
    assert len(seeds) == 10000  # no collisions in a realistic range
    assert all(0 <= seed < EVALUATION_SEED_BASE for seed in seeds)
    assert training_episode_seed(1, 7) == training_episode_seed(1, 7)
    with pytest.raises(ValueError):
        training_episode_seed(-1, 0)
    with pytest.raises(ValueError):
        evaluation_seeds(-1)


def test_the_test_set_is_disjoint_from_development_training_and_graph_groups():
    dev, test = evaluation_seeds(100), evaluation_seeds(100, episode_set='test')
    assert test == [TEST_SEED_BASE + i for i in range(100)] and dev[0] == EVALUATION_SEED_BASE
    assert not set(dev) & set(test)
    assert evaluation_seeds(2, start=5, episode_set='test') == [TEST_SEED_BASE + 5, TEST_SEED_BASE + 6]
    # Graph group g evaluates from first_seed + 100000 g: 4999 groups of 100 development episodes stay below it.
    assert max(EVALUATION_SEED_BASE + 100_000 * 4999 + i for i in range(100)) < TEST_SEED_BASE
    assert {episode_set_of(s) for s in dev} == {'dev'} and {episode_set_of(s) for s in test} == {'test'}
    assert episode_set_of(training_episode_seed(0, 3)) is None
    with pytest.raises(ValueError, match="unknown episode set 'tset'"):
        evaluation_seeds(1, episode_set='tset')
    with pytest.raises(ValueError, match='start \\+ n'):
        evaluation_seeds(2, start=TEST_SEED_BASE - EVALUATION_SEED_BASE - 1)


def test_seed_ranges_name_the_set():
    assert seed_range(evaluation_seeds(100, episode_set='test')) == 'test 1500000000..1500000099'
    assert seed_range([1_000_000_003]) == 'dev 1000000003'
    assert seed_range([5, 6, 9]) == '5..6 + 9'
    assert seed_range([]) == 'no episodes'

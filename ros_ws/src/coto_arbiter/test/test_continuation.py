"""The horizon comparison's world outside the arbiter (coto_arbiter.continuation): in step with the real episode by
its seed and executed commands, it answers what the in-process comparison computes, bit for bit."""
import numpy as np
import pytest
import torch

from coto_arbiter.arbitration_config import ArbitrationConfig
from coto_arbiter.comparisons import Horizon
from coto_arbiter.continuation import ContinuationWorld
from coto_arbiter.in_process import CoTOController
from coto_learner.policy import BetaPolicy
from coto_planner.config import PlannerConfig
from coto_planner.evaluation import in_process_planner_config, load_preset
from coto_planner.to_controller import TOController
from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv

SEED = 1_000_000_002
STEPS = 12


def planner_config():
    return in_process_planner_config(PlannerConfig.from_dict(load_preset('progress')))


def policy():
    torch.manual_seed(3)
    return BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7])


@pytest.fixture(scope='module')
def episode():
    """An in-process horizon episode's first steps: per step the verdict's values, the candidates, the order and
    the commands executed before it."""
    env = CarFlagRunEnv(CarFlagRunConfig())
    controller = CoTOController(TOController(planner_config()), policy(), ArbitrationConfig(comparison='horizon'),
                                deterministic=True)
    steps = []
    try:
        observation, _ = env.reset(seed=SEED)
        controller.reset(env)
        executed = []
        likely = controller._last_winner
        for _ in range(STEPS):
            step = controller.decide(env, observation)
            steps.append({'executed': list(executed), 'to': step.to.action.copy(), 'rl': step.rl.action.copy(),
                          'likely': likely, 'goal': tuple(float(g) for g in env.goal),
                          'values': (step.verdict.to_value, step.verdict.rl_value)})
            likely = step.verdict.winner
            observation, *_ = env.step(step.verdict.action)
            executed.append(tuple(float(a) for a in step.verdict.action))
    finally:
        env.close()
    return steps


def question(step):
    from coto_arbiter.arbitration import simulation_order

    outcomes = [type('O', (), {'goal_reached': False, 'state': None})()] * 2
    return Horizon().question([step['to'], step['rl']], outcomes, simulation_order(step['likely']), step['goal'])


def test_a_world_in_step_answers_what_the_in_process_comparison_computed(episode):
    world = ContinuationWorld(CarFlagRunConfig(), planner_config(), policy())
    try:
        for step in episode:
            answer = world.answer(SEED, step['executed'], question(step))
            assert answer.values == step['values']                       # bit for bit
            assert answer.to_matches                                       # its plan is the planner's
            assert len(answer.to_path_xy) == len(answer.rl_path_xy) == 2 * 20
        assert world.replays == 1                                          # one reset; then it stepped along
    finally:
        world.close()


def test_a_world_out_of_step_replays_the_episode_and_answers_the_same(episode):
    world = ContinuationWorld(CarFlagRunConfig(), planner_config(), policy())
    try:
        late = episode[-1]
        assert world.answer(SEED, late['executed'], question(late)).values == late['values']   # joined late
        early = episode[3]
        assert world.answer(SEED, early['executed'], question(early)).values == early['values']  # went back
        assert world.replays == 2
    finally:
        world.close()


def test_a_world_refuses_a_policy_version_it_does_not_hold_and_a_goal_that_is_not_the_episodes(episode):
    import dataclasses

    world = ContinuationWorld(CarFlagRunConfig(), planner_config(), policy(), policy_version=4)
    try:
        step = episode[0]
        with pytest.raises(ValueError, match='policy version 0; this continuation holds version 4'):
            world.answer(SEED, step['executed'], question(step))
        wrong_goal = dataclasses.replace(question(step), goal_xy=(9.0, 9.0), policy_version=4)
        with pytest.raises(ValueError, match="goal .* is not this episode's"):
            world.answer(SEED, step['executed'], wrong_goal)
        assert np.isfinite(world.answer(SEED, step['executed'],
                                        dataclasses.replace(question(step), policy_version=4)).values).all()
    finally:
        world.close()

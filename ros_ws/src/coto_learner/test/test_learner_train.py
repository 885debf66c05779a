"""The pure-PPO trainer: logs, checkpoints, and resume that reproduces an uninterrupted run exactly."""
import numpy as np
import pytest
import torch

from coto_learner.checkpoint import CheckpointError, Checkpointer, load_policy, read_archive
from coto_learner.config import PPOConfig
from coto_learner.policy import BetaPolicy
from coto_learner.toy_env import PointGoalEnv
from coto_learner.train_ppo import RunControl, train
from coto_learner.training_log import TIMING_COLUMNS, read_csv

SMALL = PPOConfig(n_steps=64, n_minibatches=4, n_epochs=3)


def toy_seed(train_seed, k):
    return 1000 * train_seed + k


def algorithmic(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def assert_same_run(dir_a, dir_b):
    a, b = read_csv(dir_a / 'progress.csv'), read_csv(dir_b / 'progress.csv')
    assert len(a) == len(b) > 0
    assert algorithmic(a) == algorithmic(b)
    ca, cb = read_archive(dir_a / 'checkpoint.pt'), read_archive(dir_b / 'checkpoint.pt')
    for key, value in ca['policy_state'].items():
        assert torch.equal(value, cb['policy_state'][key]), key
    assert ca['algorithm']['env_steps'] == cb['algorithm']['env_steps']
    assert torch.equal(ca['rng']['torch'], cb['rng']['torch'])


@pytest.mark.parametrize('num_envs', [1, 2])
def test_resume_reproduces_uninterrupted_toy_run(tmp_path, num_envs):
    kw = dict(steps=5 * 64, seed=3, num_envs=num_envs, env_factory=PointGoalEnv, seed_fn=toy_seed,
              progress=False, tensorboard=False, plot=False)
    full = train(SMALL, tmp_path / 'full', **kw)
    assert full['updates'] == 5 and full['finished']
    part = train(SMALL, tmp_path / 'cut', stop_after_updates=2, **kw)
    assert part['updates'] == 2 and not part['finished']
    rest = train(SMALL, tmp_path / 'cut', resume=True, **kw)
    assert rest['updates'] == 5
    assert_same_run(tmp_path / 'full', tmp_path / 'cut')


def test_resume_reproduces_uninterrupted_carflagrun_run_mid_episode(tmp_path):
    # 64-step rollouts inside 200-step episodes: every resume point is in the middle of an episode.
    kw = dict(steps=3 * 64, seed=0, progress=False, tensorboard=False, plot=False)
    train(SMALL, tmp_path / 'full', **kw)
    train(SMALL, tmp_path / 'cut', stop_after_updates=1, **kw)
    state = read_archive(tmp_path / 'cut' / 'checkpoint.pt')
    slot = state['trainer']['envs']['slots'][0]
    assert slot['actions'].shape == (64, 2)  # the replay log of the unfinished episode
    train(SMALL, tmp_path / 'cut', resume=True, **kw)
    assert_same_run(tmp_path / 'full', tmp_path / 'cut')


def test_outputs_and_guards(tmp_path):
    out = tmp_path / 'run'
    res = train(SMALL, out, steps=130, seed=1, env_factory=PointGoalEnv, seed_fn=toy_seed, progress=False)
    assert res['updates'] == 3 and res['env_steps'] == 192          # rounded up to whole updates
    rows = read_csv(out / 'progress.csv')
    for col in ('env_steps', 'ep_reward_mean', 'ep_reward_mean_100', 'policy_loss', 'value_loss', 'entropy',
                'approx_kl', 'clip_fraction', 'explained_variance', 'learning_rate', 'fps'):
        assert col in rows[0]
    assert [int(r['env_steps']) for r in rows] == [64, 128, 192]
    assert np.isfinite(float(rows[-1]['ep_reward_mean']))
    assert list((out / 'tb').glob('events.out.tfevents.*'))
    assert (out / 'learning_curve.png').stat().st_size > 10_000
    assert read_archive(out / 'policy.pt')['policy_version'] == 3
    with pytest.raises(ValueError, match='already holds a run'):
        train(SMALL, out, steps=130, seed=1, env_factory=PointGoalEnv, seed_fn=toy_seed, progress=False)
    with pytest.raises(CheckpointError, match='nothing to resume'):
        train(SMALL, tmp_path / 'empty', steps=130, resume=True, env_factory=PointGoalEnv, progress=False)
    with pytest.raises(ValueError, match='divisible'):
        train(SMALL, tmp_path / 'x', steps=64, num_envs=3, env_factory=PointGoalEnv, progress=False)


def test_resume_after_crash_between_log_and_checkpoint_leaves_no_duplicate_row(tmp_path):
    kw = dict(steps=3 * 64, seed=2, env_factory=PointGoalEnv, seed_fn=toy_seed, progress=False, plot=False)
    train(SMALL, tmp_path / 'full', tensorboard=False, **kw)
    train(SMALL, tmp_path / 'cut', stop_after_updates=2, tensorboard=False, **kw)
    csv_path = tmp_path / 'cut' / 'progress.csv'
    lines = csv_path.read_text().splitlines()
    csv_path.write_text('\n'.join(lines + [lines[-1].replace(lines[-1].split(',')[0], '3', 1)]) + '\n')  # a row
    train(SMALL, tmp_path / 'cut', resume=True, tensorboard=False, **kw)  # of update 3 whose checkpoint was lost
    assert_same_run(tmp_path / 'full', tmp_path / 'cut')


class FailingEnv(PointGoalEnv):
    """Raises on a large action: the trainer must report the worker's error, not hang or crash obscurely."""

    def step(self, action):
        if float(np.asarray(action).reshape(-1)[0]) > 0.99:
            raise ValueError('action too large for this test environment')
        return super().step(action)


@pytest.mark.parametrize('num_envs', [1, 2])
def test_environment_errors_surface_with_their_message(num_envs):
    from coto_learner.envs import EnvRunner
    runner = EnvRunner(FailingEnv, {}, num_envs, lambda k: k)
    try:
        runner.start()
        runner.step(np.zeros((num_envs, 1)))
        with pytest.raises((RuntimeError, ValueError), match='action too large'):
            runner.step(np.ones((num_envs, 1)))
    finally:
        runner.close()


@pytest.mark.parametrize('num_envs', [1, 2])
def test_runner_call_reaches_every_environment(num_envs):
    from coto_learner.envs import EnvRunner
    runner = EnvRunner(PointGoalEnv, {}, num_envs, lambda k: 7 + k)
    try:
        runner.start()
        runner.step(np.full((num_envs, 1), 0.5))
        got = runner.call('_obs', [()] * num_envs)
        np.testing.assert_array_equal(np.stack(got), runner.observations)
        with pytest.raises(ValueError, match='one argument tuple per environment'):
            runner.call('_obs', [()] * (num_envs + 1))
    finally:
        runner.close()


def test_snapshots_are_kept_at_each_multiple_of_snapshot_every_across_a_resume(tmp_path):
    out = tmp_path / 'run'
    kw = dict(steps=64 * 5, seed=2, env_factory=PointGoalEnv, seed_fn=toy_seed, progress=False, tensorboard=False,
              plot=False, snapshot_every=100)
    stopped = train(SMALL, out, stop_at_steps=100, **kw)     # 64, 128: passes 100, then stops (resumable)
    assert stopped['env_steps'] == 128 and not stopped['finished']
    train(SMALL, out, resume=True, **kw)                     # 192, 256, 320: passes 200 and 300
    snapshots = Checkpointer(out).snapshots()
    assert [steps for steps, _ in snapshots] == [0, 128, 256, 320]   # the untrained policy too
    versions = [read_archive(path)['policy_version'] for _, path in snapshots]
    assert versions == [0, 2, 4, 5]
    torch.manual_seed(2)   # the step-0 snapshot is the policy the run's seed builds
    fresh = BetaPolicy(2, PointGoalEnv().action_space.low, PointGoalEnv().action_space.high)
    untrained, _ = load_policy(snapshots[0][1])
    for key, value in fresh.state_dict().items():
        assert torch.equal(value, untrained.state_dict()[key]), key
    assert read_archive(snapshots[-1][1])['metadata']['env_steps'] == 320
    latest, _ = load_policy(out / 'policy.pt')
    last_snapshot, _ = load_policy(snapshots[-1][1])
    for key, value in latest.state_dict().items():
        assert torch.equal(value, last_snapshot.state_dict()[key]), key
    with pytest.raises(ValueError, match='snapshot_every'):
        train(SMALL, tmp_path / 'bad', steps=64, env_factory=PointGoalEnv, progress=False, snapshot_every=-1)


def test_run_control_stops_at_the_first_limit_reached_and_snapshots_on_passing_a_multiple():
    assert not RunControl().should_stop(10**6, 10.0**6, 10**9)        # no limit: only the step budget ends a run
    assert RunControl(stop_after_updates=2).should_stop(2, 0.0, 0)
    assert not RunControl(stop_after_updates=2).should_stop(1, 0.0, 0)
    assert RunControl(stop_after_seconds=5.0).should_stop(0, 5.0, 0)
    at_100 = RunControl(stop_at_steps=100)
    assert at_100.should_stop(0, 0.0, 128) and not at_100.should_stop(0, 0.0, 64)
    every_100 = RunControl(snapshot_every=100)
    assert [steps for steps in range(64, 64 * 6, 64) if every_100.snapshot_due(steps, 64)] == [128, 256, 320]
    assert not RunControl().snapshot_due(128, 64)
    with pytest.raises(ValueError, match='snapshot_every'):
        RunControl(snapshot_every=-1)

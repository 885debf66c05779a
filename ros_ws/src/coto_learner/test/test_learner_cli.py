"""`coto train --algo ppo` hooks and the policy Controller used by `coto evaluate --mode ppo`."""
import argparse
import json

import numpy as np
import pytest
import torch

from coto_learner.checkpoint import CheckpointError, save_policy_file
from coto_learner.cli import add_train_arguments, main, resolve_train_args, run_train
from coto_learner.controller import make_policy_controller
from coto_learner.policy import BetaPolicy
from coto_learner.training_log import read_csv

SHORT = ['--set', 'n_steps=64', '--set', 'n_minibatches=4', '--set', 'n_epochs=2', '--no-progress',
         '--no-tensorboard']


def parse(argv):
    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    return parser.parse_args(argv)


def test_train_then_resume_from_the_command_line(tmp_path, capsys):
    out = tmp_path / 'run'
    assert main(['--steps', '64', '--seed', '4', '--out', str(out), *SHORT]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['algo'] == 'ppo' and summary['updates'] == 1 and summary['env_steps'] == 64
    assert main(['--resume', str(out), '--steps', '128', '--no-progress', '--no-tensorboard']) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['updates'] == 2 and summary['finished']
    assert [r['update'] for r in read_csv(out / 'progress.csv')] == ['1', '2']
    assert (out / 'learning_curve.png').exists() and (out / 'policy.pt').exists()


@pytest.mark.parametrize('argv, complaint', [
    (['--steps', '64'], '--out'),
    (['--out', 'x', '--set', 'n_stepz=3'], 'PPOConfig has no setting n_stepz (did you mean n_steps?)'),
    (['--out', 'x', '--set', 'gamma=2'], 'gamma'),
    (['--out', 'x', '--steps', '0'], '--steps'),
    (['--out', 'x', '--stop-at', '0'], '--stop-at'),
    (['--out', 'x', '--snapshot-every', '-5'], '--snapshot-every'),
    (['--resume', 'a', '--out', 'b'], 'different directories'),
    (['--resume', 'a', '--set', 'gamma=0.9'], 'cannot change a resumed run'),
    (['--resume', 'a', '--seed', '3'], '--seed cannot change a resumed run'),
    (['--resume', 'a', '--num-envs', '2'], '--num-envs cannot change a resumed run'),
])
def test_bad_arguments_are_one_line_errors(argv, complaint, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert run_train(parse(argv)) == 2
    err = capsys.readouterr().err.strip()
    assert complaint in err and len(err.splitlines()) == 1, err


def test_resume_of_nothing_and_config_file(tmp_path, capsys):
    assert run_train(parse(['--resume', str(tmp_path / 'none')])) == 2
    assert 'no such file' in capsys.readouterr().err
    cfg = tmp_path / 'ppo.yaml'
    cfg.write_text('n_steps: 512\nlearning_rate: 1.0e-4\n')
    opts = resolve_train_args(parse(['--out', 'x', '--config', str(cfg), '--set', 'n_epochs=3']))
    assert (opts['config'].n_steps, opts['config'].learning_rate, opts['config'].n_epochs) == (512, 1e-4, 3)


def test_policy_controller_on_carflagrun(tmp_path):
    from coto_sim.car_flag_run import CarFlagRunEnv
    from coto_sim.rollout import evaluation_seeds, run_episodes

    torch.manual_seed(0)
    policy = BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7])
    path = tmp_path / 'policy.pt'
    save_policy_file(path, policy)
    env = CarFlagRunEnv()
    try:
        seeds = evaluation_seeds(1)
        det = [run_episodes(env, make_policy_controller(path, deterministic=True), seeds, progress=False)[0]
               for _ in range(2)]
        sto = [run_episodes(env, make_policy_controller(path, deterministic=False), seeds, progress=False)[0]
               for _ in range(2)]
        assert det[0].episode_return == det[1].episode_return          # reproducible
        assert sto[0].episode_return == sto[1].episode_return          # own seeded RNG stream
        assert sto[0].episode_return != det[0].episode_return
        assert det[0].steps == 200 and 'value' in det[0].info
        torch.manual_seed(123)
        state = torch.get_rng_state()
        run_episodes(env, make_policy_controller(path, deterministic=False), seeds, progress=False)
        assert torch.equal(torch.get_rng_state(), state)                # the global RNG is left alone
        wrong = tmp_path / 'wrong.pt'
        save_policy_file(wrong, BetaPolicy(7, [-1.0, -1.0], [1.0, 1.0]))
        with pytest.raises(ValueError, match='bounds'):
            run_episodes(env, make_policy_controller(wrong), seeds, progress=False)
    finally:
        env.close()
    bad = tmp_path / 'bad.pt'
    bad.write_bytes(b'\x00' * 10)
    with pytest.raises(CheckpointError):
        make_policy_controller(bad)
    assert issubclass(CheckpointError, ValueError)
    assert np.isfinite(det[0].episode_return)


def test_resume_says_when_there_is_nothing_to_do_and_extends_on_request(tmp_path, capsys):
    """A finished run: exit 0 with a line saying how to extend it, and no new TensorBoard file; a --steps
    below the steps done is refused; --stop-at and --snapshot-every persist across a resume."""
    out = tmp_path / 'run'
    assert main(['--steps', '256', '--stop-at', '64', '--snapshot-every', '128', '--out', str(out), *SHORT[:6],
                 '--no-progress']) == 0
    capsys.readouterr()
    events = sorted((out / 'tb').iterdir())
    assert main(['--resume', str(out), '--no-progress']) == 0          # keeps its own --stop-at 64
    err = capsys.readouterr().err
    assert 'has done its 64 of 64 steps: nothing to do' in err and '--stop-at N' in err
    assert sorted((out / 'tb').iterdir()) == events
    assert main(['--resume', str(out), '--stop-at', '192', '--no-progress', '--no-tensorboard']) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['env_steps'] == 192 and not summary['finished']
    assert [p.name for p in sorted((out / 'snapshots').iterdir())] == ['policy-00000000.pt', 'policy-00000128.pt']
    assert main(['--resume', str(out), '--steps', '100', '--no-progress']) == 2
    assert '--steps 100 is below the 192 steps this run has done' in capsys.readouterr().err
    assert main(['--resume', str(out), '--no-progress', '--no-tensorboard']) == 0   # --stop-at 192 kept
    assert 'nothing to do' in capsys.readouterr().err

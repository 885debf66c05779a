"""`coto train --algo ppo` hooks and the policy Controller used by `coto evaluate --mode ppo`."""
import argparse
import json

import numpy as np
import pytest
import torch

from coto_learner.checkpoint import CheckpointError, save_policy_file
from coto_learner.cli import add_train_arguments, main, request_from_arguments, train_from_arguments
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
    (['--resume', 'a'], 'a holds no checkpoint.pt to resume'),
])
def test_bad_arguments_are_one_line_errors(argv, complaint, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert train_from_arguments(parse(argv)) == 2
    err = capsys.readouterr().err.strip()
    assert complaint in err and len(err.splitlines()) == 1, err


def test_a_resumed_run_refuses_only_values_that_differ_from_its_own(tmp_path, capsys):
    out = tmp_path / 'run'
    assert main(['--steps', '64', '--seed', '4', '--out', str(out), *SHORT]) == 0
    capsys.readouterr()
    # Its own values change nothing: accepted (and the run is done: nothing to do, exit 0).
    assert main(['--resume', str(out), '--seed', '4', '--num-envs', '1', '--set', 'n_steps=64', '--no-progress']) == 0
    assert 'nothing to do' in capsys.readouterr().err
    for argv, complaint in ((['--seed', '3'], '--seed 3 (the run has 4)'),
                            (['--num-envs', '2'], '--num-envs 2 (the run has 1)'),
                            (['--set', 'gamma=0.9'], '--config/--set gamma 0.9 (the run has 0.99)')):
        assert main(['--resume', str(out), *argv, '--no-progress']) == 2
        err = capsys.readouterr().err.strip()
        assert complaint in err and 'a resumed run keeps the settings of its checkpoint' in err, err
        assert len(err.splitlines()) == 1, err


def test_resume_of_nothing_and_config_file(tmp_path, capsys):
    assert train_from_arguments(parse(['--resume', str(tmp_path / 'none')])) == 2
    assert 'holds no checkpoint.pt' in capsys.readouterr().err
    cfg = tmp_path / 'ppo.yaml'
    cfg.write_text('n_steps: 512\nlearning_rate: 1.0e-4\n')
    request = request_from_arguments(parse(['--out', 'x', '--config', str(cfg), '--set', 'n_epochs=3']))
    assert (request.config.n_steps, request.config.learning_rate, request.config.n_epochs) == (512, 1e-4, 3)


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

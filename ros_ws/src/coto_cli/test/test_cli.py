"""The `coto` front end: dispatch, error messages, and the evaluate JSON line."""
import json

import pytest

from coto_cli.main import main


def test_help_lists_every_subcommand(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    for name in ('evaluate', 'train', 'report', 'table1', 'figures', 'never-worse'):
        assert name in out


def test_evaluate_needs_a_policy_for_policy_modes(capsys, tmp_path):
    assert main(['evaluate', '--mode', 'ppo', '--trials', '1', '--out', str(tmp_path)]) == 2
    assert '--mode ppo needs --policy FILE' in capsys.readouterr().err
    assert main(['evaluate', '--mode', 'coto', '--policy', str(tmp_path / 'missing.pt'), '--trials', '1']) == 2
    assert 'missing.pt: no such file' in capsys.readouterr().err


@pytest.mark.parametrize('mode', ['ppo', 'coto'])
def test_evaluate_names_what_is_wrong_with_a_policy_file(capsys, tmp_path, mode):
    """A directory, a text file renamed .pt, a policy made for other action bounds or another number of
    actions: one line each, exit 2, naming what was expected."""
    from coto_learner.checkpoint import save_policy_file
    from coto_learner.policy import BetaPolicy

    text = tmp_path / 'notes.pt'
    text.write_text('not a policy\n')
    small = tmp_path / 'small-bounds.pt'
    save_policy_file(small, BetaPolicy(7, [-1.0, -0.3], [1.0, 0.3]))
    three = tmp_path / 'three-actions.pt'
    save_policy_file(three, BetaPolicy(7, [-3.0, -0.7, 0.0], [3.0, 0.7, 1.0]))
    cases = [(tmp_path, 'is a directory, expected a coto_learner policy or checkpoint file'),
             (text, 'not a torch archive'),
             (small, "policy action bounds [-1.0, -0.3]..[1.0, 0.3] do not match the environment's "
                     "[-3.0, -0.7]..[3.0, 0.7]"),
             (three, 'the policy has 3 action dimensions, the environment 2')]
    for policy, message in cases:
        assert main(['evaluate', '--mode', mode, '--policy', str(policy), '--trials', '1', '--no-progress',
                     '--out', str(tmp_path / 'out')]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err


def test_evaluate_rejects_bad_trial_counts(capsys):
    assert main(['evaluate', '--mode', 'to', '--trials', '0']) == 2
    assert '--trials must be at least 1' in capsys.readouterr().err


@pytest.mark.slow
def test_evaluate_to_prints_its_json_summary_last(capsys, tmp_path):
    assert main(['evaluate', '--mode', 'to', '--trials', '2', '--no-progress', '--out', str(tmp_path)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['mode'] == 'to' and summary['trials'] == 2 and summary['deterministic'] is True
    for key in ('reward_mean', 'reward_std', 'goals_mean'):
        assert isinstance(summary[key], float)
    assert summary['reward_mean'] > 5.0  # the TO makes real progress towards the flags
    rows = (tmp_path / 'episodes.csv').read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith('episode,seed,episode_return')


def test_train_resume_of_a_missing_run_is_a_clear_error(capsys, tmp_path):
    assert main(['train', '--resume', str(tmp_path / 'nothing'), '--no-progress']) == 2
    assert 'checkpoint.pt: no such file' in capsys.readouterr().err


@pytest.mark.slow
def test_table1_trains_evaluates_and_resumes_from_its_cache(tmp_path, capsys, monkeypatch):
    # A miniature Table 1: 64-step updates, 1 environment, 2 trials; the real one is the same command.
    from coto_learner import config as learner_config
    monkeypatch.setattr(learner_config.PPOConfig, '__init__', _small_ppo_init(learner_config.PPOConfig.__init__))
    argv = ['table1', '--steps', '64', '--trials', '2', '--num-envs', '1', '--no-progress',
            '--runs-dir', str(tmp_path / 'runs'), '--out', str(tmp_path / 'results')]
    assert main(argv) == 0
    out = capsys.readouterr().out
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary['finished'] is True
    assert len(summary['rows']) == 9  # five rows, the TO deterministic only
    table = (tmp_path / 'results' / 'table1.md').read_text()
    for name in ('pure PPO', 'Trajectory Optimization', 'CoTO-PPO', 'CoTO-PPO, policy only', 'CoTO-(pure PPO)'):
        assert f'| {name} |' in table
    assert '[15.7]' in table  # the paper's value beside ours
    cached = sorted((tmp_path / 'runs' / 'eval').glob('*.json'))
    assert len(cached) == 9
    stamps = [p.stat().st_mtime_ns for p in cached]
    assert main(argv) == 0  # nothing left to do: training finished, every evaluation cached
    assert [p.stat().st_mtime_ns for p in cached] == stamps


def _small_ppo_init(original):
    def init(self, *args, **kwargs):
        kwargs.setdefault('n_steps', 64)
        kwargs.setdefault('n_minibatches', 4)
        kwargs.setdefault('n_epochs', 2)
        original(self, *args, **kwargs)
    return init


def test_train_resume_refuses_planner_and_arbitration_flags_it_would_ignore(capsys, tmp_path):
    for flags, named in ((['--planner-preset', 'progress'], '--planner-preset'),
                         (['--planner-max-acceleration', '7'], '--planner-max-acceleration'),
                         (['--rl-margin', '0.001'], '--rl-margin'),
                         (['--arbitration', 'lookahead'], '--arbitration')):
        assert main(['train', '--algo', 'coto-ppo', '--resume', str(tmp_path), *flags]) == 2
        err = capsys.readouterr().err.strip()
        assert f'{named} cannot change a resumed run' in err and len(err.splitlines()) == 1, err


def test_train_refuses_the_evaluation_only_comparison_in_one_line_before_making_a_run(capsys, tmp_path):
    out = tmp_path / 'run'
    assert main(['train', '--algo', 'coto-ppo', '--arbitration', 'lookahead-best', '--steps', '64',
                 '--out', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err.strip()
    assert "'lookahead-best' rolls the policy out" in err and len(err.splitlines()) == 1, err
    assert not out.exists()

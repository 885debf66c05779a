"""The `coto` front end: dispatch, error messages, and the evaluate JSON line."""
import json

import pytest

from coto_cli.main import main


def test_help_lists_every_subcommand(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    for name in ('evaluate', 'train', 'report', 'table1', 'figures', 'never-worse'):
        assert name in out


def test_evaluate_needs_a_policy_for_policy_modes_and_refuses_one_the_to_would_not_use(capsys, tmp_path):
    assert main(['evaluate', '--mode', 'ppo', '--trials', '1', '--out', str(tmp_path)]) == 2   # the old name
    assert '--mode policy needs --policy FILE' in capsys.readouterr().err
    assert main(['evaluate', '--mode', 'to', '--policy', str(tmp_path / 'p.pt'), '--trials', '1']) == 2
    err = capsys.readouterr().err.strip()
    assert '--mode to runs no policy: drop --policy' in err and len(err.splitlines()) == 1, err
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
    assert '--trials must be in [1, 500000000], got 0' in capsys.readouterr().err
    assert main(['evaluate', '--mode', 'to', '--episode-set', 'test', '--first-trial', '-1']) == 2
    assert '--first-trial must be in [0, 499999999], got -1' in capsys.readouterr().err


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
    assert 'nothing holds no checkpoint.pt to resume' in capsys.readouterr().err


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


@pytest.mark.slow
def test_train_resume_refuses_only_planner_and_arbitration_values_that_differ_from_the_runs(capsys, tmp_path):
    assert main(_tiny_coto_run(tmp_path, '--steps', '64', '--to-reference-episodes', '0')) == 0
    capsys.readouterr()
    run = str(tmp_path / 'run')
    # The run's own values change nothing: taken (and the run is done: nothing to do, exit 0).
    for flags in (['--planner-preset', 'paper'], ['--rl-margin', '0'], ['--comparison', 'one-step'],
                  ['--seed', '5'], ['--num-envs', '1']):
        assert main(['train', '--algo', 'coto-ppo', '--resume', run, *flags, '--no-progress']) == 0, flags
        assert 'nothing to do' in capsys.readouterr().err
    for flags, named in ((['--planner-preset', 'progress'], '--planner-preset: stage_distance_weight'),
                         (['--planner-max-acceleration', '7'], '--planner-max-acceleration: max_acceleration_mps2 7.0'),
                         (['--rl-margin', '0.001'], '--rl-margin 0.001 (the run has 0.0)'),
                         (['--arbitration', 'lookahead'], "--comparison 'lookahead' (the run has 'one-step')")):
        assert main(['train', '--algo', 'coto-ppo', '--resume', run, *flags, '--no-progress']) == 2
        err = capsys.readouterr().err.strip()
        assert named in err and 'a resumed run keeps the settings of its checkpoint' in err, err
        assert len(err.splitlines()) == 1, err


def test_train_refuses_the_deployment_only_comparison_in_one_line_before_making_a_run(capsys, tmp_path):
    out = tmp_path / 'run'
    assert main(['train', '--algo', 'coto-ppo', '--comparison', 'horizon', '--steps', '64',
                 '--out', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err.strip()
    assert "--comparison horizon continues the policy's candidate" in err and len(err.splitlines()) == 1, err
    assert not out.exists()
    assert main(['train', '--algo', 'coto-ppo', '--arbitration', 'lookahead-best', '--steps', '64',
                 '--out', str(out), '--no-progress']) == 2        # a comparison there is not: argparse's line
    assert not out.exists()


def _tiny_coto_run(tmp_path, *extra):
    """A CoTO-PPO run of 2 updates of 64 steps on 20-step episodes: argv for coto train."""
    env_config = tmp_path / 'env.yaml'
    env_config.write_text('episode_steps: 20\n')
    return ['train', '--algo', 'coto-ppo', '--steps', '128', '--num-envs', '1', '--seed', '5', '--set', 'n_steps=64',
            '--set', 'n_minibatches=4', '--set', 'n_epochs=2', '--train-env-config', str(env_config),
            '--out', str(tmp_path / 'run'), '--no-progress', '--no-tensorboard', *extra]


@pytest.mark.slow
def test_coto_training_draws_the_to_alone_on_the_same_footing(tmp_path, capsys):
    """learning_curve.png gets the TO alone's return: the run's planner and environment (20-step episodes) on the
    seeds of its first training episodes, the same numbers as an evaluation of that TO made here; cached, and
    evaluated again only for another episode count."""
    import io

    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.evaluation import EvaluationConfig, make_controller
    from coto_cli import train
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv
    from coto_sim.rollout import run_episodes, training_episode_seed

    assert main(_tiny_coto_run(tmp_path, '--to-reference-episodes', '2')) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])       # the JSON line stays last
    run = tmp_path / 'run'
    reference = json.loads((run / train.TO_REFERENCE_FILE).read_text())
    seeds = [training_episode_seed(5, i) for i in range(2)]
    env = CarFlagRunEnv(CarFlagRunConfig(episode_steps=20))
    try:
        expected = [r.episode_return for r in run_episodes(
            env, make_controller(EvaluationConfig(ArbitrationConfig(mode='to'))), seeds, progress=False)]
    finally:
        env.close()
    assert (reference['episodes'], reference['seeds'], reference['returns']) == (2, seeds, expected)
    assert reference['mean_return'] == pytest.approx(sum(expected) / 2)
    assert reference['env_config'] == {'episode_steps': 20}
    # What coto train wrote is the learning curve with that line (the figure drawn here, byte for byte).
    from coto_learner.training_log import learning_curve_figure
    drawn = io.BytesIO()
    figure = learning_curve_figure(run / 'progress.csv', 'CoTO-PPO on CarFlagRun',
                                   references=[(train.reference_label(reference), reference['mean_return'])])
    figure.savefig(drawn, format='png', dpi=100)
    assert (run / 'learning_curve.png').read_bytes() == drawn.getvalue() and summary['learning_curve']
    (line,) = [line for line in figure.axes[0].get_lines() if line.get_linestyle() == '--']
    assert set(line.get_ydata()) == {reference['mean_return']} and 'TO alone' in line.get_label()

    cached = (run / train.TO_REFERENCE_FILE).stat().st_mtime_ns
    assert main(['train', '--resume', str(run), '--to-reference-episodes', '2', '--no-progress']) == 0
    assert (run / train.TO_REFERENCE_FILE).stat().st_mtime_ns == cached          # nothing evaluated again
    assert main(['train', '--resume', str(run), '--to-reference-episodes', '3', '--no-progress']) == 0
    three = json.loads((run / train.TO_REFERENCE_FILE).read_text())
    assert three['episodes'] == 3 and three['returns'][:2] == expected          # the TO is deterministic


def test_the_to_reference_is_refused_where_it_cannot_be_drawn(tmp_path, capsys):
    assert main(['train', '--algo', 'ppo', '--steps', '64', '--out', str(tmp_path / 'ppo'), '--no-progress',
                 '--to-reference-episodes', '2']) == 2
    err = capsys.readouterr().err.strip()
    assert '--to-reference-episodes apply to --algo coto-ppo only' in err and len(err.splitlines()) == 1, err
    assert main(_tiny_coto_run(tmp_path, '--to-reference-episodes', '-1')) == 2
    err = capsys.readouterr().err.strip()
    assert 'must be >= 0' in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / 'ppo').exists() and not (tmp_path / 'run').exists()

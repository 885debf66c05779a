"""`coto figures`: Fig. 4 and 5 from synthetic training logs whose means are known in closed form."""
import csv
import json

import pytest

from coto_cli.main import main

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def _write_run(run_dir, steps, reward, share=None, missing_reward_at=()):
    """A progress.csv with the columns the trainers write that the figures read (plus one they ignore)."""
    run_dir.mkdir(parents=True)
    with (run_dir / 'progress.csv').open('w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['update', 'env_steps', 'ep_reward_mean', 'ep_reward_mean_100']
                        + (['policy_share'] if share else []) + ['fps'])
        for update, step in enumerate(steps, start=1):
            value = '' if step in missing_reward_at else repr(reward(step))
            writer.writerow([update, step, value, value] + ([repr(share(step))] if share else []) + [100.0])
    return run_dir


@pytest.fixture
def runs(tmp_path):
    # Linear curves: interpolation is exact, so the plotted means are known. Seeds log at different
    # intervals, start at different steps and run for different lengths, as real seeds do.
    return {
        'ppo': [_write_run(tmp_path / 'ppo-s0', range(100, 5001, 100), lambda s: s / 1000,
                           missing_reward_at={1500}),
                _write_run(tmp_path / 'ppo-s1', range(250, 6001, 250), lambda s: s / 1000 + 2)],
        'coto': [_write_run(tmp_path / 'coto-s0', range(200, 4001, 200), lambda s: 5 + s / 2000,
                            share=lambda s: 0.2 + s / 10000),
                 _write_run(tmp_path / 'coto-s1', range(100, 4501, 100), lambda s: 7 + s / 2000,
                            share=lambda s: 0.4 + s / 10000)],
    }


def _read(path):
    with path.open(newline='') as handle:
        return [{key: float(value) for key, value in row.items()} for row in csv.DictReader(handle)]


def _argv(runs, out, budget=4000):
    return (['figures', '--ppo', *map(str, runs['ppo']), '--coto', *map(str, runs['coto']), '--budget', str(budget),
             '--to-reward', '3.5', '--to-std', '0.5', '--grid-points', '16', '--out', str(out)])


def test_figures_plot_the_mean_and_min_max_of_the_seeds_on_a_common_grid(runs, tmp_path, capsys):
    out = tmp_path / 'figs'
    argv = _argv(runs, out) + ['--long-ppo', str(runs['ppo'][1]), '--long-coto', str(runs['coto'][1]),
                               '--long-budget', '4500']
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for name in ('fig4_reward', 'fig5_policy_share', 'fig4_reward_long', 'fig5_policy_share_long'):
        assert (out / f'{name}.png').read_bytes()[:8] == PNG_MAGIC
    assert printed['seeds']['fig4'] == str(out / 'fig4_reward.png')

    reward = _read(out / 'fig4_reward.csv')
    assert len(reward) == 16
    assert reward[0]['env_steps'] == 250 and reward[-1]['env_steps'] == 4000  # where all seeds logged .. budget
    for row in reward:
        s = row['env_steps']
        assert row['ppo_mean'] == pytest.approx(s / 1000 + 1, rel=1e-5)
        assert (row['ppo_min'], row['ppo_max']) == (pytest.approx(s / 1000, rel=1e-5), pytest.approx(s / 1000 + 2))
        assert row['coto_mean'] == pytest.approx(6 + s / 2000, rel=1e-5)
        assert (row['coto_min'], row['coto_max']) == (pytest.approx(5 + s / 2000), pytest.approx(7 + s / 2000))
        assert (row['to_reward'], row['to_std']) == (3.5, 0.5)
    share = _read(out / 'fig5_policy_share.csv')
    assert [row['coto_policy_share_mean'] for row in share] == [pytest.approx(0.3 + r['env_steps'] / 10000, rel=1e-5)
                                                                for r in share]
    long_reward = _read(out / 'fig4_reward_long.csv')
    assert long_reward[-1]['env_steps'] == 4500
    assert long_reward[-1]['ppo_mean'] == pytest.approx(6.5) and long_reward[-1]['coto_mean'] == pytest.approx(9.25)

    manifest = json.loads((out / 'figures.json').read_text())
    assert manifest['band'] == 'min-max over seeds'
    assert [r['env_steps'] for r in manifest['seeds']['runs']['ppo']] == [5000, 6000]
    assert manifest['seeds']['final_reward_mean'] == {'ppo': 5.0, 'coto': 8.0}


def _one_line_error(capsys):
    err = capsys.readouterr().err.strip()
    assert '\n' not in err, err
    return err


def test_a_run_shorter_than_the_budget_is_refused_with_its_length(runs, tmp_path, capsys):
    assert main(_argv(runs, tmp_path / 'figs', budget=4200)) == 2
    err = _one_line_error(capsys)
    assert 'coto-s0 is only 4,000 environment steps long' in err and 'budget of 4,200' in err
    assert not (tmp_path / 'figs' / 'fig4_reward.png').exists()


def test_missing_runs_and_empty_seed_lists_are_one_line_errors(runs, tmp_path, capsys):
    base = ['figures', '--to-reward', '3', '--budget', '4000', '--out', str(tmp_path / 'figs')]
    assert main(base + ['--ppo', '--coto', str(runs['coto'][0])]) == 2
    assert 'no pure PPO (--ppo) runs given' in _one_line_error(capsys)
    assert main(base + ['--ppo', str(runs['ppo'][0])]) == 2
    assert 'no CoTO-PPO (--coto) runs given' in _one_line_error(capsys)
    assert main(base + ['--ppo', str(tmp_path / 'nowhere'), '--coto', str(runs['coto'][0])]) == 2
    assert 'nowhere: no such run directory' in _one_line_error(capsys)
    (tmp_path / 'empty-run').mkdir()
    assert main(base + ['--ppo', str(runs['ppo'][0]), '--coto', str(tmp_path / 'empty-run')]) == 2
    assert 'empty-run/progress.csv: no such file' in _one_line_error(capsys)
    # A pure PPO log has no policy_share: it cannot stand in for a CoTO-PPO run.
    assert main(base + ['--ppo', str(runs['ppo'][0]), '--coto', str(runs['ppo'][1])]) == 2
    assert 'no column policy_share' in _one_line_error(capsys)

"""`coto never-worse`: snapshots against the TO on the same episodes, cached, every point below the TO named."""
import csv
import hashlib
import json
import shutil

import pytest
import torch

from coto_cli.main import main


@pytest.fixture
def tiny_run(tmp_path):
    """Two snapshots of untrained policies and 10-step (0.5 s) episodes: the command's path, at a tiny cost."""
    from coto_learner.checkpoint import Checkpointer
    from coto_learner.policy import BetaPolicy

    torch.manual_seed(0)
    run = tmp_path / 'run'
    checkpointer = Checkpointer(run)
    for version, steps in enumerate((2048, 4096)):
        checkpointer.save_snapshot(BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7]), steps, version)
    env_config = tmp_path / 'env.yaml'
    env_config.write_text('episode_steps: 10\n')
    return run, env_config


def _rows(path):
    with path.open(newline='') as handle:
        return list(csv.DictReader(handle))


def _last_json(capsys):
    out = capsys.readouterr().out
    return out, json.loads(out.strip().splitlines()[-1])


@pytest.mark.slow
def test_never_worse_evaluates_each_snapshot_once_and_names_every_point_below_the_to(tiny_run, tmp_path, capsys,
                                                                                      monkeypatch):
    run, env_config = tiny_run
    snapshot = run / 'snapshots' / 'policy-00002048.pt'
    elsewhere = tmp_path / 'old' / 'policy.pt'  # an older policy kept outside the run: same file, same cache entry
    elsewhere.parent.mkdir()
    shutil.copy(snapshot, elsewhere)
    argv = ['never-worse', str(run), '--trials', '2', '--env-config', str(env_config), '--no-progress',
            '--policy', f'{elsewhere}@1000']
    assert main(argv) == 0
    out, summary = _last_json(capsys)
    assert summary['points'] == 3
    assert summary['evaluated_now'] == 3  # the TO and two distinct policy files; the copy came from the cache

    rows = _rows(run / 'never_worse.csv')
    assert [int(row['env_steps']) for row in rows] == [1000, 2048, 4096]
    assert [row['source'] for row in rows] == ['extra', 'snapshot', 'snapshot']
    digest = hashlib.sha256(snapshot.read_bytes()).hexdigest()[:16]
    assert rows[0]['policy_sha256'] == rows[1]['policy_sha256'] == digest != rows[2]['policy_sha256']
    for row in rows:
        assert int(row['trials']) == 2
        assert int(row['wins']) + int(row['ties']) + int(row['losses']) == 2
        assert float(row['to_mean']) == float(rows[0]['to_mean'])  # one TO evaluation for every point
        assert float(row['difference']) == pytest.approx(float(row['coto_mean']) - float(row['to_mean']), abs=2e-6)
        assert 0.0 <= float(row['policy_share']) <= 1.0
        assert (row['below_to'] == 'True') == (float(row['coto_mean']) < float(row['to_mean']))
        # Every point below the TO is in the printed summary, none is left out.
        assert (f"{int(row['env_steps']):>9,} steps (" in out) == (row['below_to'] == 'True')
    assert summary['below_to'] == [int(row['env_steps']) for row in rows if row['below_to'] == 'True']
    assert (run / 'never_worse.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'

    # Second call: everything comes from the cache. A TO that did 100 m better per episode (written into its
    # cache entry) puts every point below it, so the report must name all three.
    import coto_arbiter.evaluation

    def no_evaluation(*_args, **_kwargs):
        raise AssertionError('evaluated again although cached')
    monkeypatch.setattr(coto_arbiter.evaluation, 'evaluate', no_evaluation)
    (to_cache,) = (run / 'eval').glob('to-det-2-none-*.json')
    cached = json.loads(to_cache.read_text())
    cached['reward_mean'] += 100.0
    for episode in cached['episodes']:
        episode['episode_return'] += 100.0
    to_cache.write_text(json.dumps(cached))
    assert main(argv) == 0
    out, summary = _last_json(capsys)
    assert summary['evaluated_now'] == 0
    assert summary['below_to'] == [1000, 2048, 4096]
    assert 'CoTO-PPO is below the TO at 3 of 3 evaluation points' in out
    for steps in ('1,000', '2,048', '4,096'):
        assert f'{steps} steps (' in out
    assert all(row['below_to'] == 'True' and int(row['losses']) == 2 for row in _rows(run / 'never_worse.csv'))


def test_never_worse_refuses_bad_input_in_one_line(tiny_run, tmp_path, capsys):
    run, _ = tiny_run
    cases = [
        ([str(tmp_path / 'nowhere')], 'nowhere: no such run directory'),
        ([str(tmp_path)], 'has no snapshots/policy-*.pt'),
        ([str(run), '--policy', 'policy.pt'], 'expected FILE@STEPS'),
        ([str(run), '--policy', f'{run}/snapshots/policy-00002048.pt@soon'], 'STEPS must be an integer'),
        ([str(run), '--policy', f'{tmp_path}/missing.pt@10'], 'no such file'),
        ([str(run), '--trials', '0'], '--trials must be at least 1'),
        ([str(run), '--episode-set', 'tset'], "invalid choice: 'tset'"),
    ]
    for extra, message in cases:
        assert main(['never-worse', *extra, '--no-progress']) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and '\n' not in err, err
    assert not (run / 'eval').exists()  # nothing was evaluated


def test_cache_names_depend_on_settings_only_when_they_differ_from_the_defaults(tmp_path):
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.evaluation import EvaluationConfig
    from coto_cli.eval_cache import cache_path
    from coto_sim.car_flag_run import CarFlagRunConfig
    from coto_sim.rollout import EvaluationEpisodes

    hundred = EvaluationEpisodes(trials=100)
    to = EvaluationConfig(ArbitrationConfig(mode='to'), hundred)
    default = cache_path(tmp_path, to, label='to-none-det')
    assert default.name == 'to-none-det-100-none.json'  # the name coto table1 has always used
    short = cache_path(tmp_path, to.replace(env=CarFlagRunConfig(episode_steps=10)), label='to-none-det')
    margin = cache_path(tmp_path, EvaluationConfig(ArbitrationConfig(rl_margin=0.1), hundred, 'p.pt'),
                        policy_digest='ab' * 8)
    assert short.name.startswith('to-none-det-100-none-') and short != default
    assert margin.name.startswith('coto-sto-100-abababababababab-')

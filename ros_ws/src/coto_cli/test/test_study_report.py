"""coto study's report from real (tiny) runs without Ray: pure-PPO reference runs given by directory, points,
cached evaluations (nothing evaluated twice) and every table and figure file."""
import json
import math

import pytest
import yaml

from coto_cli.study import build_report, collect_points, evaluation_jobs, make_trials
from coto_cli.study_eval import run_evaluations
from coto_cli.study_spec import load_study
from coto_cli.study_trials import train_kwargs

PPO = {'n_steps': 64, 'n_minibatches': 4, 'n_epochs': 1}


def _train(trial, run_dir=None):
    from coto_learner.train_ppo import train

    kwargs = train_kwargs(trial, resume=False)
    if run_dir is not None:
        kwargs['out_dir'] = run_dir
    train(**kwargs, tensorboard=False, plot=False)


@pytest.mark.slow
def test_report_with_reference_runs_by_directory(tmp_path):
    spec = {'name': 'r', 'out': str(tmp_path / 'study'), 'algo': 'ppo', 'steps': 128, 'snapshot_every': 64,
            'seeds': [0, 1], 'evaluation': {'trials': 2, 'deterministic': [True, False]},
            'references': {'ppo': [str(tmp_path / 'ref-a'), str(tmp_path / 'ref-b')], 'to': True},
            'variants': {'wide': {'ppo': {**PPO, 'hidden_sizes': [16]}}}}
    file = tmp_path / 'r.yaml'
    file.write_text(yaml.safe_dump(spec))
    study = load_study(file)
    trials = make_trials(study)
    for trial in trials:
        _train(trial)
    # Reference runs: the same schedule and snapshots, the default network.
    for name, trial in zip(('ref-a', 'ref-b'), trials):
        _train(trial.__class__(**{**trial.to_dict(), 'ppo': {**trial.ppo, 'hidden_sizes': [64, 64]}}),
               tmp_path / name)

    points = collect_points(study)
    assert sorted({(p.group, p.point) for p in points}) == [(g, s) for g in ('ppo reference', 'wide')
                                                            for s in (0, 64, 128)]
    policy_jobs, to_jobs = evaluation_jobs(study, points)
    jobs = [job for per_mode in policy_jobs.values() for job in per_mode.values()] + list(to_jobs.values())
    summaries = run_evaluations(jobs, study.eval_cache_dir, progress=False)
    assert sum(not s['from_cache'] for s in summaries.values()) == len(set(jobs))
    again = run_evaluations(jobs, study.eval_cache_dir, progress=False)
    assert all(s['from_cache'] for s in again.values())  # nothing evaluated twice

    report = build_report(study, points, policy_jobs, to_jobs, summaries)
    rows = report['tables'][128]
    assert [row['variant'] for row in rows] == ['wide']
    row = rows[0]
    assert row['seeds'] == 2 and row['det_minus_ppo_n'] == 2 and row['sto_minus_ppo_n'] == 2
    by_seed = [summaries[policy_jobs[p][True]]['reward_mean'] for p in points if p.group == 'wide' and p.point == 128]
    assert row['det_return_mean'] == pytest.approx(sum(by_seed) / 2)
    assert not math.isnan(row['wall_time_s']) and row['steps_per_s'] > 0
    out = study.report_dir
    for name in ('README.md', 'never_worse.md', 'never_worse.csv', 'never_worse.json', 'evaluations.json'):
        assert (out / name).is_file(), name
    for stem in ('table-000000000', 'table-000000064', 'table-000000128'):
        for suffix in ('.md', '.csv', '.json'):
            assert (out / f'{stem}{suffix}').is_file()
    for stem in ('training_reward', 'evaluated_return'):
        for suffix in ('.png', '.csv', '.json'):
            assert (out / f'{stem}{suffix}').stat().st_size > 0
    series = json.loads((out / 'evaluated_return.json').read_text())
    assert {s['series'] for s in series} >= {'wide', 'ppo reference', 'TO alone (planner preset paper)'}
    assert '| wide (ppo) | 2 |' in (out / 'table-000000128.md').read_text()

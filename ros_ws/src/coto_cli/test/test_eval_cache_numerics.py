"""Evaluation caches are keyed by the numerics a policy computed with (coto_learner.numerics), and
`coto table1 --policy`."""
import json
from pathlib import Path

import pytest

from coto_arbiter.arbitration_config import COMPARISONS, ArbitrationConfig
from coto_arbiter.evaluation import EvaluationConfig
from coto_cli import eval_cache
from coto_cli.eval_cache import cache_path, cached_evaluate
from coto_sim.rollout import EvaluationEpisodes


def evaluation(mode, trials, policy='p.pt', deterministic=False, **arbitration):
    """The EvaluationConfig of `coto evaluate --mode MODE --trials TRIALS ...`."""
    return EvaluationConfig(ArbitrationConfig(mode=mode, **arbitration), EvaluationEpisodes(trials=trials),
                            None if mode == 'to' else str(policy), deterministic)


def test_policy_evaluations_carry_the_numerics_and_the_to_keeps_its_old_name(tmp_path):
    to = cache_path(tmp_path, evaluation('to', 100), label='to-none-det')
    assert to.name == 'to-none-det-100-none.json'  # runs no policy: the same on every CPU, old caches stay valid
    for mode in ('policy', 'coto'):
        name = cache_path(tmp_path, evaluation(mode, 100), policy_digest='ab' * 8).name
        assert name == f'{mode}-sto-100-abababababababab-cnr1.json', name
    margin = cache_path(tmp_path, evaluation('coto', 100, rl_margin=0.1), policy_digest='ab' * 8)
    assert margin.name.startswith('coto-sto-100-abababababababab-') and margin.name.endswith('-cnr1.json')


def test_a_file_under_the_modes_old_name_is_found(tmp_path):
    old = tmp_path / 'ppo-det-100-abababababababab-cnr1.json'
    assert cache_path(tmp_path, evaluation('policy', 100, deterministic=True), policy_digest='ab' * 8).name == \
        'policy-det-100-abababababababab-cnr1.json'
    old.write_text('{}')
    assert cache_path(tmp_path, evaluation('policy', 100, deterministic=True), policy_digest='ab' * 8) == old


def test_the_comparison_and_the_test_set_key_entries_only_when_they_are_not_the_defaults(tmp_path):
    def name(episode_set='dev', **options):
        config = evaluation('coto', 30, **options)
        config = config.replace(episodes=EvaluationEpisodes(episode_set=episode_set, trials=30))
        return cache_path(tmp_path, config, policy_digest='ab' * 8).name

    assert name() == name(comparison='one-step')       # every entry cached before the option stays valid
    assert len({name(comparison=c) for c in COMPARISONS}) == len(COMPARISONS)
    assert name(comparison='horizon') != name(comparison='horizon', horizon_replan_steps=2)
    assert name(comparison='lookahead') == name(comparison='lookahead', horizon_replan_steps=2)   # not horizon's
    assert name(episode_set='test') != name()


def test_a_cpu_specific_path_gets_a_name_of_its_own(tmp_path, monkeypatch):
    portable = cache_path(tmp_path, evaluation('policy', 5), policy_digest='cd' * 8)
    monkeypatch.setattr(eval_cache, 'numerics_tag', lambda: 'mkl-auto-1a2b3c4d')
    tied = cache_path(tmp_path, evaluation('policy', 5), policy_digest='cd' * 8)
    assert tied.name == 'policy-sto-5-cdcdcdcdcdcdcdcd-mkl-auto-1a2b3c4d.json' and tied != portable


def test_an_entry_from_before_the_numerics_were_keyed_is_not_reused(tmp_path, monkeypatch):
    import coto_arbiter.evaluation

    policy = tmp_path / 'policy.pt'
    policy.write_bytes(b'not really a policy: evaluate is replaced below')
    config = evaluation('policy', 2, policy=policy, deterministic=True)
    fresh = cache_path(tmp_path, config)
    old = fresh.with_name(fresh.name.replace('-cnr1', ''))
    old.write_text(json.dumps({'reward_mean': -1.0, 'episodes': [{'seed': 1, 'episode_return': -1.0}]}))
    calls = []

    def fake_evaluate(evaluated, out_dir, progress=True):
        calls.append(evaluated)
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / 'episodes.csv').write_text(
            'episode,seed,episode_return,goals_reached,steps\n0,1000000000,1.500000,1,200\n'
            '1,1000000001,2.500000,2,200\n')
        return {'mode': 'policy', 'reward_mean': 2.0, 'trials': 2}
    monkeypatch.setattr(coto_arbiter.evaluation, 'evaluate', fake_evaluate)

    first = cached_evaluate(tmp_path, config)
    assert first['from_cache'] is False and first['reward_mean'] == 2.0 and calls == [config]
    assert first['cache'] == str(fresh) and json.loads(fresh.read_text())['numerics'] == 'cnr1'
    again = cached_evaluate(tmp_path, config)
    assert again['from_cache'] is True and len(calls) == 1


def test_table1_policy_option_is_parsed_or_refused_in_one_line(tmp_path):
    from coto_cli.table1 import parse_policy

    policy = tmp_path / 'policy.pt'
    policy.write_bytes(b'x')
    assert parse_policy(f'ppo={policy}@1,001,472') == ('ppo', policy, 1_001_472)
    assert parse_policy(f'coto-ppo={policy}@300_000') == ('coto-ppo', policy, 300_000)
    for text, message in ((f'sac={policy}@10', 'expected ppo=FILE@STEPS'), (f'ppo={policy}', 'expected'),
                          (f'ppo={policy}@soon', 'STEPS must be an integer'), (f'ppo={policy}@-1', '>= 0'),
                          (f'ppo={tmp_path}/missing.pt@10', 'no such file')):
        with pytest.raises(ValueError, match=message):
            parse_policy(text)

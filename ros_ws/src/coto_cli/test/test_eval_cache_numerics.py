"""Evaluation caches are keyed by the numerics a policy computed with (coto_learner.numerics), and
`coto table1 --policy`."""
import json
from pathlib import Path

import pytest

from coto_cli import eval_cache
from coto_cli.eval_cache import cache_path, cached_evaluate, evaluation_args
from coto_cli.evaluate import ARBITRATION_CHOICES


def test_policy_evaluations_carry_the_numerics_and_the_to_keeps_its_old_name(tmp_path):
    to = cache_path(tmp_path, evaluation_args('to', trials=100), label='to-none-det')
    assert to.name == 'to-none-det-100-none.json'  # runs no policy: the same on every CPU, old caches stay valid
    for mode in ('ppo', 'coto', 'policy-only'):
        name = cache_path(tmp_path, evaluation_args(mode, trials=100), policy_digest='ab' * 8).name
        assert name == f'{mode}-sto-100-abababababababab-cnr1.json', name
    margin = cache_path(tmp_path, evaluation_args('coto', trials=100, rl_margin=0.1), policy_digest='ab' * 8)
    assert margin.name.startswith('coto-sto-100-abababababababab-') and margin.name.endswith('-cnr1.json')


def test_the_arbitration_comparison_keys_coto_entries_only_when_it_is_not_the_papers(tmp_path):
    def name(**options):
        return cache_path(tmp_path, evaluation_args('coto', trials=30, **options), policy_digest='ab' * 8).name

    assert name() == name(arbitration='one-step')          # every entry cached before the option stays valid
    assert name(arbitration='lookahead') != name() != name(arbitration='lookahead-best')
    assert name(arbitration='lookahead') != name(arbitration='lookahead-best')
    assert len({name(arbitration=a) for a in ARBITRATION_CHOICES}) == len(ARBITRATION_CHOICES)


def test_the_arbitration_flag_offers_every_comparison_the_arbiter_knows():
    from coto_arbiter.arbitration import Comparison

    assert ARBITRATION_CHOICES == tuple(c.value for c in Comparison)


def test_a_cpu_specific_path_gets_a_name_of_its_own(tmp_path, monkeypatch):
    portable = cache_path(tmp_path, evaluation_args('ppo', trials=5), policy_digest='cd' * 8)
    monkeypatch.setattr(eval_cache, 'numerics_tag', lambda: 'mkl-auto-1a2b3c4d')
    tied = cache_path(tmp_path, evaluation_args('ppo', trials=5), policy_digest='cd' * 8)
    assert tied.name == 'ppo-sto-5-cdcdcdcdcdcdcdcd-mkl-auto-1a2b3c4d.json' and tied != portable


def test_an_entry_from_before_the_numerics_were_keyed_is_not_reused(tmp_path, monkeypatch):
    import coto_cli.evaluate

    policy = tmp_path / 'policy.pt'
    policy.write_bytes(b'not really a policy: evaluate is replaced below')
    args = evaluation_args('ppo', policy=policy, trials=2, deterministic=True, no_progress=True)
    fresh = cache_path(tmp_path, args)
    old = fresh.with_name(fresh.name.replace('-cnr1', ''))
    old.write_text(json.dumps({'reward_mean': -1.0, 'episodes': [{'seed': 1, 'episode_return': -1.0}]}))
    calls = []

    def fake_evaluate(namespace):
        calls.append(namespace)
        Path(namespace.out).mkdir(parents=True, exist_ok=True)
        (Path(namespace.out) / 'episodes.csv').write_text(
            'episode,seed,episode_return,goals_reached,steps\n0,1000000000,1.500000,1,200\n'
            '1,1000000001,2.500000,2,200\n')
        return {'mode': 'ppo', 'reward_mean': 2.0, 'trials': 2}
    monkeypatch.setattr(coto_cli.evaluate, 'evaluate', fake_evaluate)

    first = cached_evaluate(tmp_path, args)
    assert first['from_cache'] is False and first['reward_mean'] == 2.0 and len(calls) == 1
    assert first['cache'] == str(fresh) and json.loads(fresh.read_text())['numerics'] == 'cnr1'
    again = cached_evaluate(tmp_path, args)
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

"""The committed results hang together: Table 1 was made with the policy files shipped in results/, the main
job runs the shipped CoTO-PPO policy, and evaluating the shipped policies again gives Table 1's episodes.

Evaluation is deterministic on one machine (same seeds, deterministic policy, in-process planner without a
wall-clock budget): here the returns match to the 1e-6 m the CSV keeps. Another CPU may round a matrix product
differently and drift over 200 steps, hence the tolerance, a tenth of the table's spread (std 2-3 m).
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from coto_cli.eval_cache import evaluation_args, read_episodes, sha256_of

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'results'
SHIPPED = {'ppo': RESULTS / 'ppo' / 'policy.pt', 'coto-ppo': RESULTS / 'coto-ppo' / 'policy.pt'}
EPISODE_TOLERANCE_M = 0.3


def test_table1_was_made_with_the_shipped_policies():
    table = (RESULTS / 'table1.md').read_text()
    for algo, policy in SHIPPED.items():
        line = re.search(rf'^- {algo}: seed \d+, ([\d,]+) of ([\d,]+) steps.* sha256 ([0-9a-f]{{16}})$', table, re.M)
        assert line, f'results/table1.md names no {algo} training run'
        reached, planned = (int(group.replace(',', '')) for group in line.group(1, 2))
        assert reached >= planned and 'unfinished' not in line.group(0), line.group(0)
        assert sha256_of(policy).startswith(line.group(3)), \
            f'{policy.relative_to(REPO)} is not the policy of results/table1.md ({line.group(3)})'


def test_the_main_job_runs_the_shipped_coto_ppo_policy():
    config = yaml.safe_load((REPO / 'ros_ws' / 'src' / 'coto_arbiter' / 'config' / 'graph.yaml').read_text())
    found = [value for value in _values(config, 'policy_file')]
    assert found and all(value == 'results/coto-ppo/policy.pt' for value in found), found


def _values(tree, key):
    if isinstance(tree, dict):
        for k, v in tree.items():
            if k == key:
                yield v
            else:
                yield from _values(v, key)
    elif isinstance(tree, list):
        for v in tree:
            yield from _values(v, key)


@pytest.mark.parametrize('mode, algo', [('ppo', 'ppo'), ('coto', 'coto-ppo')])
def test_evaluating_a_shipped_policy_again_gives_table1s_first_episodes(mode, algo, tmp_path):
    from coto_cli.evaluate import evaluate

    policy = SHIPPED[algo]
    cell = RESULTS / 'eval' / f'{mode}-{algo}-det-100-{sha256_of(policy)[:16]}' / 'episodes.csv'
    assert cell.is_file(), f'{cell.relative_to(REPO)}: the per-episode results of this Table 1 cell are missing'
    committed = read_episodes(cell)[:3]
    evaluate(evaluation_args(mode, policy=policy, trials=3, deterministic=True, out=tmp_path, no_progress=True))
    again = read_episodes(tmp_path / 'episodes.csv')
    assert [e['seed'] for e in again] == [e['seed'] for e in committed]
    for new, old in zip(again, committed):
        print(f"seed {new['seed']}: {new['episode_return']:.6f} m now, {old['episode_return']:.6f} m in Table 1")
        assert new['episode_return'] == pytest.approx(old['episode_return'], abs=EPISODE_TOLERANCE_M), (new, old)

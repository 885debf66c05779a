"""The committed results hang together: Table 1 was made with the policy files shipped in results/, the main
job runs the shipped CoTO-PPO policy, and evaluating the shipped policies again gives Table 1's episodes.

How each number is compared (results/README.md, "Reproducibility"):

* Evaluations are portable, so they are compared exactly (to the 1e-6 m the CSVs keep): the TO computes the
  same on every x86-64 CPU, and a policy acts through MKL's CNR branch COMPATIBLE (coto_learner.numerics).
  One test makes this CPU take its lowest kernel paths (MKL_ENABLE_INSTRUCTIONS=SSE4_2, honoured by MKL on
  Intel CPUs; ATEN_CPU_CAPABILITY=default, torch's scalar kernels, honoured everywhere; OpenBLAS on its
  oldest core), so a number that depended on the kernel would fail here, not only on another machine.
  Not the stochastic CoTO cells: they were made while CoTOController sampled from torch's global generator,
  which torch seeds at random per process (it has its own seeded stream since; results/README.md says so).
* A number that is not portable is compared statistically, with its false-failure rate stated: here the
  evaluation with CNR off (MKL's kernel for this CPU, what coto computed before its portable numerics), which must not
  differ from the table by more than rounding noise does (an exact sign test, false failures 4.0e-4).
  Never a per-episode tolerance.
"""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from coto_cli.eval_cache import cache_path, read_cache_file, read_episodes, sha256_of

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'results'
SHIPPED = {'ppo': RESULTS / 'ppo' / 'policy.pt', 'coto-ppo': RESULTS / 'coto-ppo' / 'policy.pt'}
#: Variables that choose kernels, set to their lowest level (and removed from the tests' own environment).
LOWEST_KERNELS = {'MKL_ENABLE_INSTRUCTIONS': 'SSE4_2', 'ATEN_CPU_CAPABILITY': 'default', 'OPENBLAS_CORETYPE': 'Prescott'}


def test_table1_was_made_with_the_shipped_policies():
    table = (RESULTS / 'table1.md').read_text()
    for algo, policy in SHIPPED.items():
        line = re.search(rf'^- {algo}: seed \d+, ([\d,]+) of ([\d,]+) steps.* sha256 ([0-9a-f]{{16}})$', table, re.M)
        assert line, f'results/table1.md names no {algo} training run'
        reached, planned = (int(group.replace(',', '')) for group in line.group(1, 2))
        assert reached >= planned and 'unfinished' not in line.group(0), line.group(0)
        assert sha256_of(policy).startswith(line.group(3)), \
            f'{policy.relative_to(REPO)} is not the policy of results/table1.md ({line.group(3)})'


def test_the_readme_shows_table1():
    rows = [line for line in (RESULTS / 'table1.md').read_text().splitlines()
            if line.startswith('| ') and not line.startswith('| Algorithm |')]
    assert len(rows) == 5, rows
    readme = (RESULTS / 'README.md').read_text()
    for row in rows:
        cells = [cell.strip() for cell in row.strip('|').split('|')]
        # The README abbreviates the headings and writes '–' where table1.md has '-' / '- [-]'.
        shown = next((line for line in readme.splitlines() if line.startswith(f'| {cells[0]} |')), None)
        assert shown, f'results/README.md has no Table 1 row {cells[0]!r}'
        ours = [re.sub(r'^- \[-\]$|^-$', '–', cell) for cell in cells[1:]]
        assert [cell.strip() for cell in shown.strip('|').split('|')][1:] == ours, (shown, row)


def test_the_main_job_runs_the_controller_that_is_best_on_the_test_set():
    """graph.yaml deploys pure PPO's 1M policy with the `progress` TO under the horizon comparison: the
    configuration results/test-set/README.md finds best (above pure PPO alone, paired, on the test set)."""
    config = yaml.safe_load((REPO / 'ros_ws' / 'src' / 'coto_bringup' / 'config' / 'graph.yaml').read_text())
    found = [value for value in _values(config, 'policy_file')]
    assert found and all(value == 'results/ppo/policy.pt' for value in found), found
    assert config['graph']['planner_preset'] == 'progress'
    assert config['arbiter']['ros__parameters']['comparison'] == 'horizon'
    assert config['arbiter']['ros__parameters']['deterministic'] is True


def test_the_papers_configuration_is_a_named_graph_configuration():
    config = yaml.safe_load((REPO / 'ros_ws' / 'src' / 'coto_bringup' / 'config' / 'graph-paper.yaml').read_text())
    assert [value for value in _values(config, 'policy_file')] == ['results/coto-ppo/policy.pt']
    assert config['graph']['planner_preset'] == 'paper'
    assert config['arbiter']['ros__parameters']['comparison'] == 'one-step'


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


def evaluation(mode: str, policy, trials: int, deterministic: bool, preset: str | None = None,
               comparison: str = 'one-step'):
    """What `coto evaluate --mode MODE --policy POLICY --trials TRIALS [--deterministic] ...` runs."""
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.evaluation import EvaluationConfig
    from coto_planner.config import PlannerConfig
    from coto_planner.evaluation import in_process_planner_config, load_preset
    from coto_sim.rollout import EvaluationEpisodes

    planner = in_process_planner_config(PlannerConfig.from_dict(load_preset(preset)) if preset else None)
    return EvaluationConfig(ArbitrationConfig(mode=mode, comparison=comparison), EvaluationEpisodes(trials=trials),
                            None if policy is None else str(policy), deterministic, planner)


def _committed_cell(mode: str, algo: str | None, deterministic: bool) -> Path:
    """Table 1's per-episode CSV of a cell: the cache entry `coto table1` made (coto_cli.eval_cache)."""
    args = evaluation(mode, SHIPPED[algo] if algo else None, 100, deterministic)
    label = f"{mode}-{algo or 'none'}-{'det' if deterministic or mode == 'to' else 'sto'}"
    cell = cache_path(RESULTS / 'eval', args, label=label).with_suffix('') / 'episodes.csv'
    assert cell.is_file(), f'{cell.relative_to(REPO)}: the per-episode results of this Table 1 cell are missing'
    return cell


def _as_stored(episodes):
    """What episodes.csv keeps of each episode: seed, return to 1e-6 m, flags, steps, policy share."""
    return [(e['seed'], f"{e['episode_return']:.6f}", e['goals_reached'], e['steps'], e.get('policy_share'))
            for e in episodes]


def _print_side_by_side(new, old):
    for a, b in zip(new, old):
        print(f"seed {a['seed']}: {a['episode_return']:.6f} m now, {b['episode_return']:.6f} m in Table 1")


@pytest.mark.parametrize('mode, algo, deterministic', [('ppo', 'ppo', True), ('coto', 'coto-ppo', True),
                                                       ('ppo', 'ppo', False), ('to', None, True)])
def test_evaluating_again_gives_table1s_first_episodes_exactly(mode, algo, deterministic, tmp_path):
    import torch

    from coto_arbiter.evaluation import evaluate
    from coto_learner.numerics import ensure_portable

    state = ensure_portable(torch)
    assert state['branch'] in (None, 'COMPATIBLE'), \
        f'MKL is in branch {state["branch"]}, not COMPATIBLE: something computed with torch before coto_learner ' \
        f'was imported, or MKL_CBWR was set ({state})'
    committed = read_episodes(_committed_cell(mode, algo, deterministic))[:3]
    evaluate(evaluation(mode, SHIPPED[algo] if algo else None, 3, deterministic), tmp_path, progress=False)
    again = read_episodes(tmp_path / 'episodes.csv')
    _print_side_by_side(again, committed)
    assert _as_stored(again) == _as_stored(committed)


def _evaluate_in_subprocess(tmp_path: Path, mode: str, algo: str, trials: int, env: dict[str, str],
                            cnr_off: bool = False) -> list[dict]:
    out = tmp_path / f'{mode}-{algo}'
    environment = {k: v for k, v in os.environ.items() if k not in (*LOWEST_KERNELS, 'MKL_CBWR')}
    environment.update(env)
    # CNR off: torch computes before coto_learner is imported, so MKL keeps its own kernel for this CPU.
    code = ('import warnings; warnings.simplefilter("ignore", RuntimeWarning)\n'
            + ('import torch; torch.ones(2, 2) @ torch.ones(2, 2)\n' if cnr_off else '')
            + 'import sys; from coto_cli.main import main; sys.exit(main(sys.argv[1:]))')
    command = [sys.executable, '-c', code, 'evaluate', '--mode', mode, '--policy', str(SHIPPED[algo]),
               '--trials', str(trials), '--deterministic', '--out', str(out), '--no-progress']
    done = subprocess.run(command, env=environment, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert done.returncode == 0, done.stderr
    return read_episodes(out / 'episodes.csv')


@pytest.mark.slow
@pytest.mark.parametrize('mode, algo', [('ppo', 'ppo'), ('coto', 'coto-ppo')])
def test_the_lowest_kernel_paths_give_table1s_episodes_exactly(mode, algo, tmp_path):
    again = _evaluate_in_subprocess(tmp_path, mode, algo, 3, LOWEST_KERNELS)
    committed = read_episodes(_committed_cell(mode, algo, True))[:3]
    _print_side_by_side(again, committed)
    assert _as_stored(again) == _as_stored(committed)


#: Episodes of the CNR-off comparison, and the sign test's rejection region for them.
SIGN_TEST_EPISODES = 20
SIGN_TEST_ALPHA = 1e-3


def sign_test_p(positive: int, n: int) -> float:
    """Two-sided exact sign test: P(a count at least this far from n/2 | each sign has probability 1/2)."""
    if n == 0:
        return 1.0
    k = min(positive, n - positive)
    return min(1.0, 2.0 * sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n)


def test_the_sign_tests_false_failure_rate_is_as_stated():
    # With 20 episodes a failure needs at most 2 (or at least 18) of them higher: P = 2 * 211 / 2**20 = 4.0e-4.
    rejected = [k for k in range(SIGN_TEST_EPISODES + 1) if sign_test_p(k, SIGN_TEST_EPISODES) < SIGN_TEST_ALPHA]
    assert rejected == [0, 1, 2, 18, 19, 20]
    assert sum(math.comb(20, k) for k in rejected) / 2 ** 20 == pytest.approx(4.0e-4, abs=5e-6)


@pytest.mark.slow
def test_this_cpus_own_kernels_differ_from_table1_only_by_noise(tmp_path):
    # Not portable: with CNR off MKL uses its kernel for this CPU, and 200 closed-loop steps turn its last-bit
    # differences into different episodes. Swapping one rounding for another cannot make the policy better
    # or worse, so each episode is as likely to come out above the table as below it (H0 of the sign test;
    # ties, the same episode, are dropped). False failures: 4.0e-4 (test above); a real shift of the mean
    # fails. Where this CPU's kernel is the portable one, every episode ties and the test passes.
    own = _evaluate_in_subprocess(tmp_path, 'ppo', 'ppo', SIGN_TEST_EPISODES, {}, cnr_off=True)
    table = read_episodes(_committed_cell('ppo', 'ppo', True))[:SIGN_TEST_EPISODES]
    assert [e['seed'] for e in own] == [e['seed'] for e in table]
    differences = [round(a['episode_return'] - b['episode_return'], 6) for a, b in zip(own, table)]
    nonzero = [d for d in differences if d != 0.0]
    positive = sum(d > 0 for d in nonzero)
    p = sign_test_p(positive, len(nonzero))
    print(f'CNR off vs Table 1, {len(differences)} episodes: {len(nonzero)} differ, {positive} higher; '
          f'mean difference {sum(differences) / len(differences):+.4f} m; sign test p = {p:.3g}')
    assert p >= SIGN_TEST_ALPHA, differences


# --- beyond the paper: the horizon configuration, results/coto-horizon/ --------------------------------------------
HORIZON = RESULTS / 'coto-horizon'


def test_the_horizon_policy_is_the_300k_snapshot_of_seed_0_of_the_lookahead_runs():
    snapshot = RESULTS / 'lookahead' / 'progress-la-cfbc-s0' / 'snapshots' / 'policy-00301056.pt'
    assert sha256_of(HORIZON / 'policy.pt') == sha256_of(snapshot)


@pytest.mark.slow  # an evaluation under the horizon comparison
def test_evaluating_the_horizon_configuration_again_gives_its_first_episodes_exactly(tmp_path):
    from coto_arbiter.evaluation import evaluate

    committed = read_episodes(HORIZON / 'episodes.csv')[:2]
    evaluate(evaluation('coto', HORIZON / 'policy.pt', 2, True, 'progress', 'horizon'), tmp_path, progress=False)
    again = read_episodes(tmp_path / 'episodes.csv')
    _print_side_by_side(again, committed)
    assert _as_stored(again) == _as_stored(committed)


def test_the_committed_evaluations_written_with_the_older_names_of_the_policy_share_read_as_policy_share():
    # The never-worse caches and their episodes.csv were written when the share was ppo_action_share / rl_share.
    caches = sorted((RESULTS / 'never-worse' / 'eval').glob('coto-det-30-*.json'))
    assert caches, 'results/never-worse/eval holds no cached CoTO evaluation'
    for cache in caches:
        summary = read_cache_file(cache)
        assert 0.0 <= summary['policy_share'] <= 1.0 and 'ppo_action_share' not in summary, cache.name
        from_csv = read_episodes(cache.with_suffix('') / 'episodes.csv')
        assert [e['policy_share'] for e in summary['episodes']] == [e['policy_share'] for e in from_csv]
        assert all('rl_share' not in e for e in summary['episodes'] + from_csv), cache.name
        steps = sum(e['steps'] for e in from_csv)
        pooled = sum(e['policy_share'] * e['steps'] for e in from_csv) / steps
        assert summary['policy_share'] == pytest.approx(pooled, abs=1e-3), cache.name


TEST_SET = RESULTS / 'test-set'


def test_the_main_job_is_above_pure_ppo_alone_on_the_test_set():
    """The deployed configuration, paired with pure PPO at 1M alone on the first 50 test episodes: above it with
    a 95 % interval that excludes 0 (results/test-set/README.md)."""
    from coto_cli.compare import compare, read_returns

    main_job = read_returns(TEST_SET / 'ppo1m-progress-horizon-det')
    summary = yaml.safe_load((TEST_SET / 'ppo1m-progress-horizon-det' / 'summary.json').read_text())
    assert (summary['policy'], summary['comparison'], summary['episode_set']) == \
        ('results/ppo/policy.pt', 'horizon', 'test')
    result = compare(main_job, read_returns(TEST_SET / 'ppo1m-alone-det'), episodes=50)
    assert result['seeds'] == '1500000000..1500000049'
    assert result['difference_mean'] - result['difference_ci95'] > 0, result


@pytest.mark.slow  # an evaluation under the horizon comparison
def test_evaluating_the_main_job_on_the_test_set_again_gives_its_first_episode_exactly(tmp_path):
    from dataclasses import replace

    from coto_arbiter.evaluation import evaluate
    from coto_sim.rollout import EvaluationEpisodes

    config = replace(evaluation('coto', RESULTS / 'ppo' / 'policy.pt', 1, True, 'progress', 'horizon'),
                     episodes=EvaluationEpisodes(trials=1, episode_set='test'))
    evaluate(config, tmp_path, progress=False)
    again = read_episodes(tmp_path / 'episodes.csv')
    committed = read_episodes(TEST_SET / 'ppo1m-progress-horizon-det' / 'episodes.csv')[:1]
    _print_side_by_side(again, committed)
    assert _as_stored(again) == _as_stored(committed)

"""bench/'s small tools run from a checkout: the head-start physics counts, the lock-step comparison and the planner
worker's side-by-side replay."""
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=300)


def test_the_head_start_after_a_to_win_costs_no_physics_beyond_no_head_start():
    """Counts, not times: the same on any CPU. With winners in runs, a head start on every step costs control
    steps (committing a policy's candidate the world no longer holds); today's rule costs none."""
    done = _run('bench/head_start_physics.py', '--steps', '40', '--seeds', '1')
    assert done.returncode == 0, done.stderr[-2000:]
    cells = {(c['persistence'], c['rule']): c for c in json.loads(done.stdout.strip().splitlines()[-1])['cells']}
    for persistence in (0.5, 0.8, 0.95):
        never, always, rule = (cells[(persistence, r)] for r in ('never', 'always', 'after a TO win'))
        assert rule['control_steps_per_step'] == never['control_steps_per_step']
        assert rule['saves_per_step'] == never['saves_per_step'] == always['saves_per_step']
    assert cells[(0.95, 'always')]['control_steps_per_step'] > cells[(0.95, 'never')]['control_steps_per_step'] + 0.3


def test_compare_lockstep_reads_the_committed_runs_and_refuses_an_unknown_baseline():
    runs = 'results/archive/bench-lockstep-head-start-after-a-to-win/lockstep-runs.jsonl'
    done = _run('bench/compare_lockstep.py', runs, '--baseline', 'HEAD')
    assert done.returncode == 0, done.stderr[-2000:]
    assert 'HEAD: 7 runs, 27 rounds' in done.stdout and 'all three changes vs HEAD: per-round ratio median' in done.stdout
    refused = _run('bench/compare_lockstep.py', runs, '--baseline', 'nope')
    assert refused.returncode == 2 and "no run has code 'nope'" in refused.stderr


def test_the_planner_worker_replay_gives_the_in_process_plans_bit_for_bit():
    """bench/planner_worker.py: the hard-bound worker and the in-process controller on the same recorded states.
    Their times depend on the CPU and are only printed; that every plan is the same is asserted (exit 0)."""
    done = _run('bench/planner_worker.py', '--episodes', '1', '--rounds', '1')
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result['identical'] and result['plans'] > 0
    assert 'bit-identical to the in-process one: True' in done.stdout
    refused = _run('bench/planner_worker.py', '--rounds', '0')
    assert refused.returncode == 2 and 'at least 1' in refused.stderr


def test_the_comparison_benchmark_takes_the_median_ratio_over_rounds_and_counts_equal_returns():
    sys.path.insert(0, str(REPO / 'bench'))
    from comparisons import summarise

    rows = [{'seed': s, 'in_process_steps_per_s': 10.0, 'graph_steps_per_s': g, 'vs_in_process': g / 10.0,
             'in_process_return': 5.0, 'graph_return': r, 'plan_rtt_ms': 5.0, 'act_rtt_ms': 3.0,
             'simulate_rtt_ms': 4.0, 'comparison_ms': float('nan'), 'decision_ms': 12.0, 'degraded_steps': d,
             'degraded_reasons': {}} for s, g, r, d in ((1, 6.0, 5.0, 0), (2, 8.0, 5.0, 0), (3, 7.0, 4.9, 2))]
    summary = summarise('lookahead', rows)
    assert summary['vs_in_process'] == 0.7 and summary['vs_in_process_by_round'] == [0.6, 0.8, 0.7]
    assert summary['meets_goal'] is True and summary['goal'] == 0.6
    assert summary['returns_equal'] == 2 and summary['degraded_steps'] == 2
    assert summary['comparison_ms'] != summary['comparison_ms']          # NaN: no round measured one

"""coto study's statistics against hand computations on fixed small inputs (study_stats, study_report)."""
import math

import pytest

from coto_cli.study_report import RunEvaluation, VariantPoint, never_worse, point_row
from coto_cli.study_stats import mean_by_episode, mean_interval, paired_difference, student_t_quantile


@pytest.mark.parametrize('dof, tabulated', [(1, 12.7062), (2, 4.3027), (3, 3.1824), (4, 2.7764), (9, 2.2622),
                                            (29, 2.0452), (100, 1.9840)])
def test_t_quantile_matches_the_printed_table(dof, tabulated):
    """Two-sided 95 %: t_{0.975, dof} as printed in any statistics table (4 decimals)."""
    assert student_t_quantile(0.975, dof) == pytest.approx(tabulated, abs=6e-5)


def test_mean_interval_by_hand():
    # 1, 2, 3, 4: mean 2.5; s^2 = (2.25 + 0.25 + 0.25 + 2.25) / 3 = 5/3; half-width t_{.975,3} * s / 2.
    interval = mean_interval([1.0, 2.0, 3.0, 4.0])
    assert interval.mean == 2.5 and interval.n == 4
    assert interval.half_width == pytest.approx(3.182446305 * math.sqrt(5 / 3) / 2, rel=1e-9)
    assert (interval.low, interval.high) == pytest.approx((2.5 - interval.half_width, 2.5 + interval.half_width))


def test_one_value_has_no_interval_and_none_has_no_mean():
    assert mean_interval([7.0]).mean == 7.0 and math.isnan(mean_interval([7.0]).half_width)
    assert math.isnan(mean_interval([]).mean) and mean_interval([]).n == 0


def test_paired_difference_by_hand():
    # Differences per episode 2, 1, 0: mean 1, s = 1, half-width t_{.975,2} / sqrt(3).
    ours = {11: 10.0, 12: 12.0, 13: 9.0}
    reference = {11: 8.0, 12: 11.0, 13: 9.0}
    interval = paired_difference(ours, reference)
    assert interval.mean == pytest.approx(1.0) and interval.n == 3
    assert interval.half_width == pytest.approx(4.302652730 / math.sqrt(3), rel=1e-9)


def test_paired_difference_refuses_different_episodes():
    with pytest.raises(ValueError, match='same evaluation episodes'):
        paired_difference({1: 1.0, 2: 2.0}, {1: 1.0, 3: 2.0})


def test_mean_by_episode_averages_runs_per_episode():
    assert mean_by_episode([{1: 2.0, 2: 4.0}, {1: 4.0, 2: 8.0}]) == {1: 3.0, 2: 6.0}
    with pytest.raises(ValueError, match='different episodes'):
        mean_by_episode([{1: 2.0}, {2: 4.0}])


def test_never_worse_counts_ties_as_not_worse():
    share, worst, count = never_worse([(10.0, 9.0), (9.0, 9.0), (8.5, 9.0), (9.0 - 5e-6, 9.0)])
    assert (share, worst, count) == (0.75, pytest.approx(-0.5), 4)


def test_table_row_by_hand():
    """Two seeds of a variant, two PPO reference runs and the TO, on the same three evaluation episodes."""
    episodes = {'s0': {1: 10.0, 2: 12.0, 3: 14.0}, 's1': {1: 12.0, 2: 12.0, 3: 15.0},
                'ppo0': {1: 9.0, 2: 10.0, 3: 11.0}, 'ppo1': {1: 11.0, 2: 10.0, 3: 13.0},
                'to': {1: 10.0, 2: 11.0, 3: 12.0}}

    def run(name, seed, share=math.nan, wall=math.nan):
        values = episodes[name]
        return RunEvaluation(seed, 1024, sum(values.values()) / 3, values, share, wall)

    vp = VariantPoint('v', 'coto-ppo', 'paper')
    vp.runs = {True: [run('s0', 0, 0.5, 100.0), run('s1', 1, 0.7, 50.0)]}
    vp.ppo_reference = {True: [run('ppo0', None), run('ppo1', None)]}
    vp.to_reference = run('to', None)
    vp.history = [(12.0, 11.0), (13.0, 11.0), (10.5, 11.0)]
    row = point_row(1024, vp)
    # Seed means 12 and 13: mean 12.5, s = sqrt(0.5), half-width t_{.975,1} * sqrt(0.5) / sqrt(2) = 12.7062 / 2.
    assert row['det_return_mean'] == pytest.approx(12.5)
    assert row['det_return_ci95'] == pytest.approx(12.706204736 * 0.5, rel=1e-8)
    assert row['det_return_n'] == 2 and row['seeds'] == 2
    # Per episode, variant mean (11, 12, 14.5) minus PPO mean (10, 10, 12) = (1, 2, 2.5): mean 11/6.
    d = [1.0, 2.0, 2.5]
    mean = sum(d) / 3
    s = math.sqrt(sum((x - mean) ** 2 for x in d) / 2)
    assert row['det_minus_ppo_mean'] == pytest.approx(mean)
    assert row['det_minus_ppo_ci95'] == pytest.approx(4.302652730 * s / math.sqrt(3), rel=1e-8)
    # Minus the TO (10, 11, 12): (1, 1, 2.5).
    d = [1.0, 1.0, 2.5]
    mean = sum(d) / 3
    s = math.sqrt(sum((x - mean) ** 2 for x in d) / 2)
    assert row['det_minus_to_mean'] == pytest.approx(mean)
    assert row['det_minus_to_ci95'] == pytest.approx(4.302652730 * s / math.sqrt(3), rel=1e-8)
    assert row['det_policy_share'] == pytest.approx(0.6)
    assert (row['never_worse_share'], row['never_worse_worst_gap'], row['never_worse_snapshots']) == (
        pytest.approx(2 / 3), pytest.approx(-0.5), 3)
    assert row['wall_time_s'] == pytest.approx(75.0)
    assert row['steps_per_s'] == pytest.approx((1024 / 100 + 1024 / 50) / 2)

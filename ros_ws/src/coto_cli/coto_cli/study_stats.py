"""The statistics of `coto study`'s tables: means with Student-t confidence intervals, paired differences.

Pure functions of plain numbers (no I/O), so the tables can be checked against a hand computation.

* :func:`mean_interval` - the mean of independent values (one per training seed) and the half-width of its
  two-sided t interval, ``t_{(1+c)/2, n-1} * s / sqrt(n)`` with ``s`` the sample standard deviation.
* :func:`paired_difference` - the mean of per-episode differences between two controllers that drove the same
  evaluation episodes (same seeds), with the t interval of that mean: pairing removes the episodes' own
  difficulty from the comparison.

The t quantile is computed here (Student's t CDF through the regularised incomplete beta function, inverted by
bisection) so the package needs no SciPy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

CONFIDENCE = 0.95


@dataclass(frozen=True)
class Interval:
    """A mean and the half-width of its confidence interval (NaN when n < 2), over ``n`` values."""
    mean: float
    half_width: float
    n: int

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width

    def as_dict(self, prefix: str) -> dict[str, float | int]:
        return {f'{prefix}_mean': self.mean, f'{prefix}_ci95': self.half_width, f'{prefix}_n': self.n}


NAN_INTERVAL = Interval(math.nan, math.nan, 0)


def _continued_fraction(a: float, b: float, x: float) -> float:
    """Lentz's continued fraction of the incomplete beta function (Numerical Recipes, betacf)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 500):
        m2 = 2 * m
        for numerator in (m * (b - m) * x / ((qam + m2) * (a + m2)),
                          -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))):
            d = 1.0 + numerator * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + numerator / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < eps:
            break
    return h


def regularized_incomplete_beta(a: float, b: float, x: float) -> float:
    """I_x(a, b) for a, b > 0 and x in [0, 1]."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _continued_fraction(a, b, x) / a
    return 1.0 - math.exp(log_front) * _continued_fraction(b, a, 1.0 - x) / b


def student_t_cdf(t: float, dof: int) -> float:
    """P(T <= t) for Student's t with ``dof`` degrees of freedom."""
    tail = 0.5 * regularized_incomplete_beta(dof / 2.0, 0.5, dof / (dof + t * t))
    return 1.0 - tail if t >= 0 else tail


def student_t_quantile(probability: float, dof: int) -> float:
    """The t with P(T <= t) = ``probability`` (0.5 < probability < 1), by bisection to 1e-12."""
    if not 0.5 < probability < 1.0:
        raise ValueError(f'probability must be in (0.5, 1), got {probability}')
    if dof < 1:
        raise ValueError(f'degrees of freedom must be >= 1, got {dof}')
    low, high = 0.0, 1.0
    while student_t_cdf(high, dof) < probability:
        high *= 2.0
    while high - low > 1e-12 * max(1.0, high):
        middle = 0.5 * (low + high)
        if student_t_cdf(middle, dof) < probability:
            low = middle
        else:
            high = middle
    return 0.5 * (low + high)


def mean_interval(values: Iterable[float], confidence: float = CONFIDENCE) -> Interval:
    """The mean of ``values`` and its two-sided t-interval half-width (NaN for fewer than two values)."""
    data = [float(v) for v in values if not math.isnan(float(v))]
    n = len(data)
    if n == 0:
        return NAN_INTERVAL
    mean = math.fsum(data) / n
    if n == 1:
        return Interval(mean, math.nan, 1)
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in data) / (n - 1))
    return Interval(mean, student_t_quantile(0.5 + confidence / 2.0, n - 1) * std / math.sqrt(n), n)


def paired_difference(returns: Mapping[int, float], reference: Mapping[int, float],
                      confidence: float = CONFIDENCE) -> Interval:
    """Mean of ``returns[e] - reference[e]`` over the evaluation episodes ``e`` (their seeds), with its t interval.

    Both must hold the same episodes: a comparison on different episodes is not paired (ValueError).
    """
    if set(returns) != set(reference):
        raise ValueError('a paired difference needs the same evaluation episodes on both sides '
                         f'({len(set(returns) ^ set(reference))} episode seeds differ)')
    return mean_interval((returns[e] - reference[e] for e in sorted(returns)), confidence)


def mean_by_episode(evaluations: Sequence[Mapping[int, float]]) -> dict[int, float]:
    """Per-episode mean over several runs (training seeds) evaluated on the same episodes."""
    if not evaluations:
        return {}
    episodes = set(evaluations[0])
    if any(set(e) != episodes for e in evaluations):
        raise ValueError('the runs were evaluated on different episodes: they cannot be averaged per episode')
    return {e: math.fsum(run[e] for run in evaluations) / len(evaluations) for e in sorted(episodes)}


__all__ = ['CONFIDENCE', 'Interval', 'NAN_INTERVAL', 'mean_interval', 'paired_difference', 'mean_by_episode',
           'student_t_quantile', 'student_t_cdf', 'regularized_incomplete_beta']

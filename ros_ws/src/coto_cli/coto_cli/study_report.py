"""The output of `coto study`: a table per table point, the never-worse summary and Fig. 4-style curves.

Everything is written into ``<out>/report/``, each table and figure with a CSV and a JSON of the same numbers
beside it, and ``README.md`` that holds every table in markdown:

* ``table-<steps>.{md,csv,json}`` - per variant at that point: deterministic and stochastic evaluation return,
  the mean over training seeds with its 95 % t interval; the paired difference to each reference on the same
  evaluation episodes (per episode: the variant's return averaged over its seeds minus the reference's,
  averaged over its runs; the mean of those differences with its 95 % t interval over episodes); the share of
  executed actions that came from the policy; "never worse than its TO" (the share of the variant's
  snapshots so far, over all seeds, whose deterministic mean return is at or above the TO's with the same
  planner settings, and the worst gap); the wall time and steps/s of training to that point.
* ``never_worse.{md,csv,json}`` - the never-worse column over every snapshot, per variant.
* ``training_reward.{png,csv,json}`` - ep_reward_mean_100 of progress.csv against environment steps, all
  variants overlaid, mean over seeds with the min-max band over seeds.
* ``evaluated_return.{png,csv,json}`` - evaluation return against snapshot steps (deterministic and stochastic
  side by side), with the TO and PPO references.

:func:`point_table` and the statistics it uses are pure (numbers in, rows out).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

from coto_cli.study_stats import NAN_INTERVAL, Interval, mean_by_episode, mean_interval, paired_difference

#: Within this the two returns count as equal (episodes.csv keeps 1e-6 m; as coto never-worse).
TIE_TOLERANCE_M = 1e-5
MODES = {True: 'det', False: 'sto'}


@dataclass
class RunEvaluation:
    """One policy's evaluation: its mean return [m], per-episode returns, policy share, training cost."""
    seed: Optional[int]
    env_steps: int
    reward_mean: float
    episodes: dict[int, float]
    policy_share: float = math.nan
    wall_time_s: float = math.nan


@dataclass
class VariantPoint:
    """What the table needs of one variant at one point: per mode, one evaluation per seed."""
    variant: str
    algo: str
    preset: Optional[str]
    runs: dict[bool, list[RunEvaluation]] = field(default_factory=dict)       # deterministic? -> per seed
    ppo_reference: dict[bool, list[RunEvaluation]] = field(default_factory=dict)
    to_reference: Optional[RunEvaluation] = None                              # deterministic
    history: list[tuple[float, float]] = field(default_factory=list)          # (return, TO return) so far


def difference_to(runs: Sequence[RunEvaluation], reference: Sequence[RunEvaluation]) -> Interval:
    """Paired difference on the same episodes: per episode, mean over runs minus mean over reference runs."""
    if not runs or not reference:
        return NAN_INTERVAL
    return paired_difference(mean_by_episode([r.episodes for r in runs]),
                             mean_by_episode([r.episodes for r in reference]))


def never_worse(history: Sequence[tuple[float, float]]) -> tuple[float, float, int]:
    """(share of snapshots at or above the TO, worst gap = min(return - TO) [m], number of snapshots)."""
    if not history:
        return math.nan, math.nan, 0
    gaps = [value - to for value, to in history]
    return sum(g >= -TIE_TOLERANCE_M for g in gaps) / len(gaps), min(gaps), len(gaps)


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return math.fsum(finite) / len(finite) if finite else math.nan


def point_row(point: int, vp: VariantPoint) -> dict[str, Any]:
    """One table row (flat, numbers) of a variant at a point."""
    row: dict[str, Any] = {'point_steps': point, 'variant': vp.variant, 'algo': vp.algo,
                           'planner_preset': vp.preset or ''}
    seeds: set[Optional[int]] = set()
    for deterministic, runs in vp.runs.items():
        mode = MODES[deterministic]
        seeds.update(r.seed for r in runs)
        row.update(mean_interval(r.reward_mean for r in runs).as_dict(f'{mode}_return'))
        row[f'{mode}_policy_share'] = _mean([r.policy_share for r in runs])
        row.update(difference_to(runs, vp.ppo_reference.get(deterministic, [])).as_dict(f'{mode}_minus_ppo'))
        to = [vp.to_reference] if vp.to_reference is not None else []
        row.update(difference_to(runs, to).as_dict(f'{mode}_minus_to'))
    row['seeds'] = len(seeds)
    share, worst, count = never_worse(vp.history)
    row.update(never_worse_share=share, never_worse_worst_gap=worst, never_worse_snapshots=count)
    any_runs = next(iter(vp.runs.values()), [])
    row['env_steps'] = _mean([r.env_steps for r in any_runs])
    row['wall_time_s'] = _mean([r.wall_time_s for r in any_runs])
    row['steps_per_s'] = _mean([r.env_steps / r.wall_time_s for r in any_runs if r.wall_time_s > 0])
    return row


def point_table(point: int, variants: Sequence[VariantPoint]) -> list[dict[str, Any]]:
    return [point_row(point, vp) for vp in variants]


# --- formatting -----------------------------------------------------------------------------------------------
def fmt_interval(mean: float, half: float, n: int, signed: bool = False, unit_n: str = 'seeds') -> str:
    if n == 0 or math.isnan(mean):
        return '-'
    text = f'{mean:+.2f}' if signed else f'{mean:.2f}'
    return f'{text} ± {half:.2f}' if not math.isnan(half) else f'{text} (n={n}, no interval)'


def _cell(row: Mapping[str, Any], prefix: str, signed: bool = False) -> str:
    return fmt_interval(row.get(f'{prefix}_mean', math.nan), row.get(f'{prefix}_ci95', math.nan),
                        int(row.get(f'{prefix}_n', 0)), signed)


def _pct(value: float) -> str:
    return '-' if value is None or math.isnan(value) else f'{100 * value:.0f} %'


def markdown_table(rows: Sequence[dict[str, Any]], modes: Sequence[bool], has_ppo: bool, has_to: bool) -> list[str]:
    headers = ['variant', 'seeds']
    headers += [f'{MODES[m]} return [m]' for m in modes]
    if has_ppo:
        headers += [f'{MODES[m]} − PPO [m]' for m in modes]
    if has_to:
        headers += [f'{MODES[m]} − TO [m]' for m in modes]
    headers += [f'policy share {MODES[m]}' for m in modes]
    if has_to:
        headers += ['never worse than TO (worst gap)']
    headers += ['wall time', 'steps/s']
    lines = ['| ' + ' | '.join(headers) + ' |', '|' + '---|' * len(headers)]
    for row in rows:
        cells = [f"{row['variant']} ({row['algo']}{', ' + row['planner_preset'] if row['planner_preset'] else ''})",
                 str(row['seeds'])]
        cells += [_cell(row, f'{MODES[m]}_return') for m in modes]
        if has_ppo:
            cells += [_cell(row, f'{MODES[m]}_minus_ppo', signed=True) for m in modes]
        if has_to:
            cells += [_cell(row, f'{MODES[m]}_minus_to', signed=True) for m in modes]
        cells += [_pct(row.get(f'{MODES[m]}_policy_share', math.nan)) for m in modes]
        if has_to:
            count = row['never_worse_snapshots']
            cells.append('-' if not count else
                         f"{_pct(row['never_worse_share'])} of {count} ({row['never_worse_worst_gap']:+.2f} m)")
        wall = row['wall_time_s']
        cells.append('-' if math.isnan(wall) else f'{wall / 60:.1f} min')
        cells.append('-' if math.isnan(row['steps_per_s']) else f"{row['steps_per_s']:.0f}")
        lines.append('| ' + ' | '.join(cells) + ' |')
    return lines


TABLE_NOTE = ('Returns in metres towards the flags, on the {episodes} evaluation episodes. '
              'Return: mean over training seeds ± the half-width of its 95 % t interval. '
              '− PPO / − TO: paired difference on the same episodes (per episode, the variant averaged over its '
              'seeds minus the reference averaged over its runs), mean ± 95 % t interval over episodes; it does '
              'not include the spread between training seeds. Policy share: executed actions that came from '
              'the policy. Never worse: share of the snapshots so far (all seeds) whose deterministic mean is at '
              'or above the TO with the same planner settings, and the worst gap. Wall time and steps/s: '
              'training to this point, mean over seeds. In the CSV/JSON, *_n counts seeds for returns and '
              'episodes for differences; *_ci95 is the half-width of the 95 % interval.')


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    columns: list[str] = []
    for row in rows:
        columns += [key for key in row if key not in columns]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='') as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f'{v:.6f}' if isinstance(v, float) else v) for k, v in row.items()})


def json_safe(value: Any) -> Any:
    """NaN -> None, recursively (JSON has no NaN)."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def _count(n: int, noun: str) -> str:
    return f'{n} {noun}{"s" if n != 1 else ""}'


# --- figures --------------------------------------------------------------------------------------------------
STEPS_LABEL = 'environment steps'
RETURN_LABEL = 'episode reward (m towards the flags)'


Curve = Sequence[tuple[float, float]]  # (environment steps, value)


def seed_band(curves: Sequence[Curve]) -> tuple[list[float], list[float], list[float], list[float]]:
    """Steps present in every curve, and the mean, min and max over curves at each."""
    if not curves:
        return [], [], [], []
    common = sorted(set.intersection(*(set(x for x, _ in c) for c in curves)))
    lookup = [dict(c) for c in curves]
    mean = [_mean([c[x] for c in lookup]) for x in common]
    low = [min(c[x] for c in lookup) for x in common]
    high = [max(c[x] for c in lookup) for x in common]
    return common, mean, low, high


def plot_training_reward(path: Path, curves: Mapping[str, Sequence[Sequence[tuple[float, float]]]],
                         references: Sequence[Sequence[tuple[float, float]]], budget: int) -> list[dict[str, Any]]:
    """Fig. 4 style: training reward against steps for every variant (mean, min-max over seeds)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 5.5))
    series = []
    for index, (variant, runs) in enumerate(curves.items()):
        x, mean, low, high = seed_band(runs)
        if not x:
            continue
        color = f'C{index % 10}'
        ax.plot(x, mean, color=color, lw=1.8, label=f'{variant} (mean of {_count(len(runs), "seed")})')
        if len(runs) > 1:
            ax.fill_between(x, low, high, color=color, alpha=0.18, lw=0)
        series.append({'series': variant, 'env_steps': x, 'mean': mean, 'min': low, 'max': high, 'runs': len(runs)})
    if references:
        x, mean, low, high = seed_band(references)
        if x:
            ax.plot(x, mean, color='grey', ls='--', lw=1.5,
                    label=f'PPO reference (mean of {_count(len(references), "run")})')
            series.append({'series': 'ppo reference', 'env_steps': x, 'mean': mean, 'min': low, 'max': high,
                           'runs': len(references)})
    ax.set_xlim(0, budget)
    ax.set_xlabel(STEPS_LABEL)
    ax.set_ylabel('training reward, mean of the last 100 episodes (m)')
    ax.set_title('Training reward of every variant')
    ax.grid(alpha=0.3)
    if not series:
        ax.text(0.5, 0.5, 'no training episode has finished yet', transform=ax.transAxes, ha='center', va='center')
        ax.set_yticks([])
    else:
        if any(s['runs'] > 1 for s in series):
            ax.plot([], [], color='black', alpha=0.18, lw=8, label='band: min-max over seeds')
        ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return series


def plot_evaluated_return(path: Path, curves: Mapping[bool, Mapping[str, Sequence[Sequence[tuple[float, float]]]]],
                          to_lines: Mapping[str, float], ppo: Mapping[bool, Sequence[Sequence[tuple[float, float]]]],
                          trials: int, budget: int) -> list[dict[str, Any]]:
    """Evaluation return against snapshot steps: deterministic and stochastic side by side."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    modes = sorted(curves, reverse=True)
    fig, axes = plt.subplots(1, len(modes), figsize=(6.5 * len(modes) + 2.5, 5.5), sharey=True, squeeze=False)
    series = []
    variants = sorted({v for mode in modes for v in curves[mode]}, key=list(dict.fromkeys(
        v for mode in modes for v in curves[mode])).index)
    for ax, deterministic in zip(axes[0], modes):
        for index, variant in enumerate(variants):
            runs = curves[deterministic].get(variant, [])
            x, mean, low, high = seed_band(runs)
            if not x:
                continue
            color = f'C{index % 10}'
            ax.plot(x, mean, color=color, marker='o', ms=4, lw=1.6, label=f'{variant} ({_count(len(runs), "seed")})')
            if len(runs) > 1:
                ax.fill_between(x, low, high, color=color, alpha=0.18, lw=0)
            series.append({'series': variant, 'deterministic': deterministic, 'env_steps': x, 'mean': mean,
                           'min': low, 'max': high, 'runs': len(runs)})
        x, mean, low, high = seed_band(ppo.get(deterministic, []))
        if x:
            ax.plot(x, mean, color='grey', marker='s', ms=4, ls='--', lw=1.4, label='PPO reference')
            series.append({'series': 'ppo reference', 'deterministic': deterministic, 'env_steps': x,
                           'mean': mean, 'min': low, 'max': high, 'runs': len(ppo[deterministic])})
        for line_index, (label, value) in enumerate(to_lines.items()):
            ax.axhline(value, color='black', ls=(0, (4, 2 + 2 * line_index)), lw=1.2, label=f'TO alone ({label})')
        ax.set_xlim(0, budget * 1.02)
        ax.set_xlabel(f'{STEPS_LABEL} (snapshot)')
        ax.set_title(f'{"deterministic" if deterministic else "stochastic"} policy, {trials} episodes per point')
        ax.grid(alpha=0.3)
    for label, value in to_lines.items():
        series.append({'series': f'TO alone ({label})', 'deterministic': True, 'return': value})
    axes[0][0].set_ylabel(f'evaluation {RETURN_LABEL}')
    if any(s.get('runs', 0) > 1 for s in series):
        axes[0][-1].plot([], [], color='black', alpha=0.18, lw=8, label='band: min-max over seeds')
    # One legend, outside the plots, so that it hides no data (the panels share their series).
    axes[0][-1].legend(loc='upper left', bbox_to_anchor=(1.02, 1.0), fontsize=8, borderaxespad=0)
    fig.suptitle('Evaluated return of every variant at its snapshots')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return series


def long_rows(series: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """A figure's series as one CSV row per plotted point."""
    rows = []
    for s in series:
        if 'env_steps' not in s:
            rows.append({k: v for k, v in s.items()})
            continue
        for i, x in enumerate(s['env_steps']):
            mode = {'deterministic': s['deterministic']} if 'deterministic' in s else {}
            rows.append({'series': s['series'], **mode, 'env_steps': x, 'mean': s['mean'][i], 'min': s['min'][i],
                         'max': s['max'][i], 'runs': s['runs']})
    return rows


def table_note(episode_set: str, trials: int) -> str:
    """The tables' note, naming the episodes every number comes from: their set and seeds."""
    from coto_sim.rollout import evaluation_seeds, seed_range

    return TABLE_NOTE.format(episodes=f"{trials} {episode_set} (seeds {seed_range(evaluation_seeds(trials, 0, episode_set)).split(' ', 1)[1]})")

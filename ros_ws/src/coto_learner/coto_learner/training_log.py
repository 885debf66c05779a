"""Training logs shared by the pure-PPO and the CoTO-PPO trainers: CSV + TensorBoard, resume-safe, and the
learning-curve PNG.

One row per update. On resume, rows (and TensorBoard events) written after the checkpoint being resumed are
dropped first, so a run that died between its last log write and its checkpoint leaves no duplicate.
"""

from __future__ import annotations

import csv
import math
import os
from collections import deque
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

CSV_NAME = 'progress.csv'
TB_DIR = 'tb'
PNG_NAME = 'learning_curve.png'

# Columns that measure the machine, not the algorithm: excluded when comparing runs for exact resume.
TIMING_COLUMNS = ('time_elapsed', 'fps', 'update_seconds', 'rollout_seconds')

# TensorBoard tag per column (Baselines-like groups); columns not listed go under 'train/'.
_TB_TAGS = {
    'ep_reward_mean': 'rollout/ep_reward_mean', 'ep_reward_mean_100': 'rollout/ep_reward_mean_100',
    'ep_goals_mean': 'rollout/ep_goals_mean', 'episodes': 'rollout/episodes',
    'fps': 'time/fps', 'time_elapsed': 'time/elapsed', 'update_seconds': 'time/update_seconds',
    'rollout_seconds': 'time/rollout_seconds',
}


class TrainingLogger:
    """``log(step, row)`` appends a CSV row and TensorBoard scalars (x axis: environment steps)."""

    def __init__(self, run_dir: str | Path, resume_update: int | None = None, tensorboard: bool = True) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.run_dir / CSV_NAME
        self._columns: list[str] | None = None
        purge_step = None
        if resume_update is not None and self.csv_path.exists():
            purge_step = self._truncate_csv(resume_update)
        elif resume_update is None and self.csv_path.exists():
            self.csv_path.unlink()
        self._writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter
            self._writer = SummaryWriter(str(self.run_dir / TB_DIR), purge_step=purge_step)

    def _truncate_csv(self, keep_updates: int) -> int | None:
        """Keep the rows of updates <= keep_updates; return the first environment step to purge in TB."""
        with self.csv_path.open(newline='') as f:
            reader = csv.DictReader(f)
            columns = reader.fieldnames
            rows = list(reader)
        if not columns:
            self.csv_path.unlink()
            return None
        kept = [r for r in rows if int(float(r['update'])) <= keep_updates]
        self._columns = list(columns)
        tmp = self.csv_path.with_suffix('.csv.tmp')
        with tmp.open('w', newline='') as f:
            w = csv.DictWriter(f, fieldnames=columns)
            w.writeheader()
            w.writerows(kept)
        os.replace(tmp, self.csv_path)
        return int(float(kept[-1]['env_steps'])) + 1 if kept else 0

    def log(self, step: int, row: Mapping[str, Any]) -> None:
        row = dict(row)
        if self._columns is None:
            self._columns = list(row)
            with self.csv_path.open('w', newline='') as f:
                csv.DictWriter(f, fieldnames=self._columns).writeheader()
        unknown = set(row) - set(self._columns)
        if unknown:
            raise ValueError(f'log row has columns not in {self.csv_path}: {sorted(unknown)}')
        with self.csv_path.open('a', newline='') as f:
            csv.DictWriter(f, fieldnames=self._columns).writerow({k: _fmt(row.get(k, '')) for k in self._columns})
        if self._writer is not None:
            for key, value in row.items():
                if key in ('update', 'env_steps') or not isinstance(value, (int, float)) or isinstance(value, bool):
                    continue
                if math.isfinite(value):
                    self._writer.add_scalar(_TB_TAGS.get(key, f'train/{key}'), value, step)
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _fmt(value: Any) -> Any:
    if isinstance(value, float):
        return repr(value)  # shortest repr that round-trips: exact comparison of resumed runs
    return value


def read_csv(path: str | Path) -> list[dict[str, str]]:
    with Path(path).open(newline='') as f:
        return list(csv.DictReader(f))


# Episodes in the running mean of ep_reward_mean_100: EpisodeTracker's window, and what the
# learning curve says it averaged.
RUNNING_WINDOW = 100


class EpisodeTracker:
    """Finished-episode statistics: those of the current update and a Baselines-style last-100 window.

    Shared by the in-process trainers and the learner node. ``goals=False`` for a source that does not know the
    flags reached (the learner node sees transitions, not flags): its rows have no ``ep_goals_mean``.
    """

    def __init__(self, window: int = RUNNING_WINDOW, goals: bool = True) -> None:
        self.goals = bool(goals)
        self.recent_returns: deque[float] = deque(maxlen=window)
        self.recent_goals: deque[float] = deque(maxlen=window)
        self.update_returns: list[float] = []
        self.update_goals: list[float] = []
        self.episodes = 0

    def add(self, episode: dict[str, Any]) -> None:
        self.recent_returns.append(float(episode['return']))
        self.update_returns.append(float(episode['return']))
        if self.goals:
            self.recent_goals.append(float(episode['goals']))
            self.update_goals.append(float(episode['goals']))
        self.episodes += 1

    def row(self) -> dict[str, float]:
        """Statistics for the log row of this update; then starts a new update."""
        nan = float('nan')
        row = {
            'episodes': self.episodes,
            'ep_reward_mean': float(np.mean(self.update_returns)) if self.update_returns else nan,
            'ep_reward_mean_100': float(np.mean(self.recent_returns)) if self.recent_returns else nan,
        }
        if self.goals:
            row['ep_goals_mean'] = float(np.mean(self.update_goals)) if self.update_goals else nan
        self.update_returns, self.update_goals = [], []
        return row

    def state(self) -> dict[str, Any]:
        return {'recent_returns': list(self.recent_returns), 'recent_goals': list(self.recent_goals),
                'update_returns': list(self.update_returns), 'update_goals': list(self.update_goals),
                'episodes': self.episodes}

    def load_state(self, state: dict[str, Any]) -> None:
        self.recent_returns.extend(state['recent_returns'])
        self.recent_goals.extend(state['recent_goals'])
        self.update_returns = list(state['update_returns'])
        self.update_goals = list(state['update_goals'])
        self.episodes = int(state['episodes'])

# (column, y label with its unit, colour, scale, factor): one panel each, after the return panel.
_PANELS = (
    ('policy_share', "policy's share of executed actions [%]", 'tab:blue', 'linear', 100.0),
    ('entropy', 'policy entropy [nats, summed over actions]', 'tab:green', 'linear', 1.0),
    ('value_loss', 'value loss [m^2]', 'tab:orange', 'log', 1.0),
    ('policy_loss', 'clipped surrogate loss [-]', 'tab:red', 'linear', 1.0),
    ('explained_variance', 'explained variance of the returns [-]', 'tab:brown', 'linear', 1.0),
    ('approx_kl', 'approximate KL per update [nats]', 'tab:red', 'log', 1.0),
    ('clip_fraction', 'clipped share of ratios [-]', 'tab:purple', 'linear', 1.0),
    ('bc_loss', 'BC loss after the update [unit box^2]', 'tab:olive', 'log', 1.0),
)

# Legend entry of a CoTO-PPO run's return panel when no TO reference is given: progress.csv records the
# arbitration's returns only (the TO's candidate reward is that of a step the mixed controller drove to).
NO_TO_REFERENCE = 'TO alone: return not in this run\'s log (no reference line)'


def _running_mean_label(episodes: list[float], steps: list[float]) -> str:
    """What ep_reward_mean_100 averaged, from the run's episode counts: the last 100 episodes, or all of them
    while fewer had finished (the only thing it ever was when the run ended with fewer than 100)."""
    counts = [int(e) for e in episodes if math.isfinite(e)]
    if not counts:
        return f'running mean, last {RUNNING_WINDOW} episodes'
    total = counts[-1]
    if total < RUNNING_WINDOW:
        return f'running mean of all {total} episodes so far\n(fewer than {RUNNING_WINDOW} in the whole run)'
    first_full = next(s for s, e in zip(steps, episodes) if math.isfinite(e) and e >= RUNNING_WINDOW)
    return (f'running mean of the last {RUNNING_WINDOW} episodes\n(of every episode so far until '
            f'{first_full:,.0f} steps; {total} episodes in all)')


def learning_curve_figure(csv_path: str | Path, title: str = 'pure PPO on CarFlagRun',
                          references: Iterable[tuple[str, float]] = ()):
    """The training log as a matplotlib Figure, one quantity per axis, against environment steps.

    First the episode return [m] (per update and the running mean, with the window it really had), with
    ``references`` such as the TO alone as dashed lines; a CoTO-PPO run without a TO reference says so in the
    legend. Then one panel per logged quantity (policy share [%], entropy [nats], value and policy loss,
    explained variance [-], approximate KL [nats], clip fraction [-], BC loss); a quantity the run did not
    log has no panel.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    rows = read_csv(csv_path)
    if not rows:
        raise ValueError(f'{csv_path} has no rows to plot')

    def col(name: str) -> list[float]:
        return [float(r[name]) if r.get(name, '') not in ('', None) else math.nan for r in rows]

    steps = col('env_steps')
    panels = [panel for panel in _PANELS if panel[0] in rows[0]]
    n_cols = 3
    n_rows = 1 + math.ceil(len(panels) / n_cols)
    fig = Figure(figsize=(5 * n_cols, 3.3 * n_rows), layout='constrained')
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(n_rows, n_cols)
    # The return across the whole first row (its legend beside it), then one panel per quantity.
    axes = [fig.add_subplot(grid[0, :])] + [fig.add_subplot(grid[1 + i // n_cols, i % n_cols])
                                            for i in range(len(panels))]
    missing = [name for name in ('policy_share', 'bc_loss') if name not in rows[0]]
    fig.suptitle(title + (f" (this log has no {' or '.join(m.replace('_', ' ').replace('bc ', 'BC ') for m in missing)})"
                          if missing else ''))

    ax = axes[0]
    episodes = col('episodes') if 'episodes' in rows[0] else []
    per_update = [b - a for a, b in zip([0.0] + episodes[:-1], episodes) if math.isfinite(a) and math.isfinite(b)]
    typical = f' (~{round(sum(per_update) / len(per_update))} each)' if per_update else ''
    ax.plot(steps, col('ep_reward_mean'), color='tab:blue', alpha=0.35, lw=1,
            label=f'mean of the episodes finished in each update{typical}')
    ax.plot(steps, col('ep_reward_mean_100'), color='tab:blue', lw=2, label=_running_mean_label(episodes, steps))
    references = list(references)
    for label, value in references:
        ax.axhline(value, ls='--', lw=1.2, color='black', label=label)
    handles, labels = ax.get_legend_handles_labels()
    if 'policy_share' in rows[0] and not references:
        handles.append(Line2D([], [], color='none'))
        labels.append(NO_TO_REFERENCE)
    ax.set_ylabel('episode return [m towards the flags]')
    ax.set_title('episode return')
    ax.legend(handles, labels, loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)
    for ax, (name, ylabel, colour, scale, factor) in zip(axes[1:], panels):
        values = [v * factor for v in col(name)]
        if scale == 'log':  # zeros cannot be drawn on a log axis
            values = [v if v > 0 else math.nan for v in values]
        ax.plot(steps, values, color=colour, lw=1.2)
        if scale == 'log':
            ax.set_yscale('log')
        ax.set_ylabel(ylabel)
        ax.set_title(name.replace('_', ' '))
    for ax in axes:
        ax.set_xlabel('environment steps')
        ax.grid(alpha=0.3)
    return fig


def plot_learning_curve(csv_path: str | Path, png_path: str | Path, title: str = 'pure PPO on CarFlagRun',
                        references: Iterable[tuple[str, float]] = ()) -> Path:
    """Write :func:`learning_curve_figure` of ``csv_path`` to ``png_path``."""
    png_path = Path(png_path)
    learning_curve_figure(csv_path, title, references).savefig(png_path, dpi=100)
    return png_path

"""learning_curve.png: one quantity per axis with its unit, the running mean's real window, the TO reference."""
from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from coto_learner.training_log import NO_TO_REFERENCE, learning_curve_figure, plot_learning_curve

PPO_COLUMNS = ('entropy', 'value_loss', 'policy_loss', 'explained_variance', 'approx_kl', 'clip_fraction')
COTO_COLUMNS = ('policy_share', 'bc_loss')


def _write_progress(path: Path, updates: int, episodes_per_update: int, coto: bool) -> Path:
    columns = ['update', 'env_steps', 'episodes', 'ep_reward_mean', 'ep_reward_mean_100', *PPO_COLUMNS]
    if coto:
        columns += list(COTO_COLUMNS)
    with path.open('w', newline='') as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for u in range(1, updates + 1):
            row = {name: 0.01 * u for name in columns}
            row.update(update=u, env_steps=2048 * u, episodes=episodes_per_update * u, ep_reward_mean=float(u),
                       ep_reward_mean_100=float(u))
            writer.writerow(row)
    return path


def _legend(axis) -> list[str]:
    return [text.get_text() for text in axis.get_legend().get_texts()]


@pytest.mark.parametrize('coto', [False, True])
def test_one_quantity_per_axis_each_with_a_unit(tmp_path, coto):
    figure = learning_curve_figure(_write_progress(tmp_path / 'progress.csv', 4, 10, coto))
    axes = figure.axes
    assert len(axes) == 1 + len(PPO_COLUMNS) + (len(COTO_COLUMNS) if coto else 0)
    for axis in axes:
        assert re.search(r'\[[^\]]+\]$', axis.get_ylabel()), axis.get_ylabel()     # a unit, '[-]' if none
        assert axis.get_xlabel() == 'environment steps'
        assert axis.get_lines(), axis.get_ylabel()                                 # nothing empty
    titles = [axis.get_title() for axis in axes[1:]]
    assert len(set(titles)) == len(titles)
    assert axes[0].get_ylabel() == 'episode return [m towards the flags]'
    shares = [axis for axis in axes if axis.get_ylabel().startswith("policy's share")]
    assert len(shares) == coto and all(axis.get_ylabel().endswith('[%]') for axis in shares)


def test_the_running_mean_says_how_many_episodes_it_had(tmp_path):
    short = learning_curve_figure(_write_progress(tmp_path / 'short.csv', 3, 12, coto=False))
    assert any('all 36 episodes' in text and 'fewer than 100' in text for text in _legend(short.axes[0]))
    assert not any('last 100' in text for text in _legend(short.axes[0]))
    long = learning_curve_figure(_write_progress(tmp_path / 'long.csv', 15, 10, coto=False))
    (label,) = [text for text in _legend(long.axes[0]) if text.startswith('running mean')]
    assert 'last 100 episodes' in label and '20,480 steps' in label and '150 episodes in all' in label


def test_a_coto_run_draws_the_to_reference_or_says_it_has_none(tmp_path):
    progress = _write_progress(tmp_path / 'progress.csv', 4, 10, coto=True)
    unreferenced = learning_curve_figure(progress, title='CoTO-PPO on CarFlagRun')
    assert NO_TO_REFERENCE in _legend(unreferenced.axes[0])
    assert not [line for line in unreferenced.axes[0].get_lines() if line.get_linestyle() == '--']
    referenced = learning_curve_figure(progress, references=[('TO alone', 19.5)])
    (line,) = [line for line in referenced.axes[0].get_lines() if line.get_linestyle() == '--']
    assert list(line.get_ydata()) == [19.5, 19.5] and 'TO alone' in _legend(referenced.axes[0])
    assert NO_TO_REFERENCE not in _legend(referenced.axes[0])
    pure = learning_curve_figure(_write_progress(tmp_path / 'ppo.csv', 4, 10, coto=False))
    assert NO_TO_REFERENCE not in _legend(pure.axes[0])


def test_plot_learning_curve_writes_the_png(tmp_path):
    png = plot_learning_curve(_write_progress(tmp_path / 'progress.csv', 4, 10, coto=True), tmp_path / 'lc.png')
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000

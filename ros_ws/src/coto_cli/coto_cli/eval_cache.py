"""Evaluations cached on disk, shared by `coto table1`, `coto never-worse` and `coto study`.

One evaluation is :func:`coto_arbiter.evaluation.evaluate` - the code path of `coto evaluate` - run on a typed
:class:`~coto_arbiter.evaluation.EvaluationConfig`, and stored as::

    CACHE/<label>-<trials>-<policy sha256[:16] or 'none'>[-<settings hash>][-<numerics>].json  # summary + episodes
    CACHE/<same name without .json>/episodes.csv, summary.json                               # what `coto evaluate` writes

The settings hash (8 hex digits) covers everything else that changes the numbers - the episode set and first
trial, the resolved CarFlagRun and planner configurations, the arbitration's margin and comparison - and is left
out when they are all at their defaults, so caches written before settings were part of the key stay valid (a
setting enters the key only when it is not its default: the test set, a comparison, a replanning interval). The
numerics tag (:func:`coto_learner.numerics.fingerprint`: ``cnr1`` for MKL's portable branch, the same on every
x86-64 CPU; otherwise the MKL branch and this CPU) is part of every evaluation that runs a policy, so results
computed with other floating-point kernels (a CPU-specific path, or a cache file without the tag) are never
reused; the TO alone runs no policy and is the same on every CPU, so its name has no tag. A cache file is written
atomically after its evaluation has finished, so an interrupted command redoes only what is missing. Files named
with the modes' older names (``ppo-det-...`` for ``policy-det-...``) are found too
(:mod:`coto_arbiter.legacy_names`).
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Optional

def sha256_of(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _settings(config: Any) -> dict[str, Any]:
    """What decides an evaluation's numbers besides its mode, policy, trials and sampling (see the module doc)."""
    from coto_arbiter.arbitration import Mode

    mode, arbitration = config.mode, config.arbitration
    coto = mode is Mode.COTO
    settings = {'first_trial': int(config.episodes.first_trial), 'env': dataclasses.asdict(config.env),
                'planner': dataclasses.asdict(config.planner) if mode.needs_planner else None,
                'rl_margin': float(arbitration.rl_margin) if coto else None}
    # Only what is not at its default enters the key, so every evaluation cached before it existed stays valid.
    if coto and arbitration.comparison != 'one-step':
        settings['arbitration'] = arbitration.comparison
    if coto and arbitration.comparison == 'horizon' and arbitration.horizon_replan_steps != 1:
        settings['horizon_replan_steps'] = arbitration.horizon_replan_steps
    if config.episodes.episode_set != 'dev':
        settings['episode_set'] = config.episodes.episode_set
    return settings


def _default_settings(mode: Any) -> dict[str, Any]:
    from coto_arbiter.arbitration import Mode
    from coto_planner.evaluation import in_process_planner_config
    from coto_sim.car_flag_run import CarFlagRunConfig

    return {'first_trial': 0, 'env': dataclasses.asdict(CarFlagRunConfig()),
            'planner': dataclasses.asdict(in_process_planner_config()) if mode.needs_planner else None,
            'rl_margin': 0.0 if mode is Mode.COTO else None}


def default_label(config: Any) -> str:
    """``<mode>-<det|sto>``: the label of an evaluation's cache file unless its caller names one."""
    return f"{config.arbitration.mode}-{'det' if config.is_deterministic else 'sto'}"


def cache_path(cache_dir: Path, config: Any, label: Optional[str] = None,
               policy_digest: Optional[str] = None) -> Path:
    """Where the evaluation ``config`` (an EvaluationConfig) is cached. ``label`` defaults to ``<mode>-<det|sto>``;
    a file written under the mode's older name is returned when it exists and the current name does not."""
    from coto_arbiter.legacy_names import old_cache_labels

    if policy_digest is None:
        policy_digest = sha256_of(Path(config.policy)) if config.policy is not None else 'none'
    settings = _settings(config)
    suffix = '' if settings == _default_settings(config.mode) else '-' + hashlib.sha256(
        json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:8]
    if config.mode.needs_policy:
        suffix += '-' + numerics_tag()
    names = [label] if label is not None else [default_label(config), *old_cache_labels(default_label(config))]
    paths = [Path(cache_dir) / f'{name}-{config.episodes.trials}-{policy_digest[:16]}{suffix}.json' for name in names]
    return next((path for path in paths[1:] if path.is_file() and not paths[0].is_file()), paths[0])


def numerics_tag() -> str:
    """The numerics a policy evaluation in this process computes with (``cnr1``: portable), see the module doc."""
    from coto_learner.numerics import fingerprint

    return fingerprint()


def read_episodes(csv_path: Path) -> list[dict[str, Any]]:
    """Per-episode rows of an evaluation's episodes.csv (seed, return in m, goals, steps, policy_share if any).

    An episodes.csv written before the policy share had one name calls its column ``rl_share``: read as
    ``policy_share`` (:mod:`coto_arbiter.legacy_names`)."""
    from coto_arbiter.legacy_names import with_policy_share

    episodes = []
    with Path(csv_path).open(newline='') as handle:
        for row in map(with_policy_share, csv.DictReader(handle)):
            episode = {'seed': int(row['seed']), 'episode_return': float(row['episode_return']),
                       'goals_reached': int(row['goals_reached']), 'steps': int(row['steps'])}
            if row.get('policy_share', '') != '':
                episode['policy_share'] = float(row['policy_share'])
            episodes.append(episode)
    return episodes


def read_cache_file(path: Path) -> dict[str, Any]:
    """A cache file's summary, with the policy share under its current name in the summary and in each
    episode however old the file (:mod:`coto_arbiter.legacy_names`)."""
    from coto_arbiter.legacy_names import with_policy_share

    summary = with_policy_share(json.loads(Path(path).read_text()))
    if summary.get('episodes') is not None:
        summary['episodes'] = [with_policy_share(episode) for episode in summary['episodes']]
    return summary


def cached_evaluate(cache_dir: Path, config: Any, label: Optional[str] = None, need_episodes: bool = False,
                    progress: bool = False) -> dict[str, Any]:
    """The summary of the evaluation ``config`` describes: from the cache, or evaluated now and cached.

    The result also holds ``episodes`` (per-episode rows in seed order; None for an old cache entry whose
    episodes.csv is gone - re-evaluated instead when ``need_episodes``), ``cache`` (the JSON file) and
    ``from_cache``.
    """
    from coto_arbiter.evaluation import evaluate

    digest = sha256_of(Path(config.policy)) if config.policy is not None else None
    path = cache_path(cache_dir, config, label, digest or 'none')
    out_dir = path.with_suffix('')
    if path.is_file():
        summary = read_cache_file(path)
        if summary.get('episodes') is None:  # written before episodes were kept in the cache file
            episodes_csv = out_dir / 'episodes.csv'
            summary['episodes'] = read_episodes(episodes_csv) if episodes_csv.is_file() else None
        if summary['episodes'] is not None or not need_episodes:
            summary.update(policy_sha256=digest, cache=str(path), from_cache=True)
            return summary
    summary = evaluate(config, out_dir, progress=progress)
    summary['episodes'] = read_episodes(out_dir / 'episodes.csv')
    summary['policy_sha256'] = digest
    if config.mode.needs_policy:
        summary['numerics'] = numerics_tag()
    _write_atomically(path, json.dumps(summary, indent=2) + '\n')
    summary.update(cache=str(path), from_cache=False)
    return summary


def _write_atomically(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'w') as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise

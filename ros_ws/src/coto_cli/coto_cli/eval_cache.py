"""Evaluations cached on disk, shared by `coto table1` and `coto never-worse`.

One evaluation is :func:`coto_cli.evaluate.evaluate` - the code path of `coto evaluate`, on the same
evaluation seeds - run on a namespace built by :func:`evaluation_args`, and stored as::

    CACHE/<label>-<trials>-<policy sha256[:16] or 'none'>[-<settings hash>][-<numerics>].json  # summary + episodes
    CACHE/<same name without .json>/episodes.csv, summary.json                               # what `coto evaluate` writes

The settings hash (8 hex digits) covers everything else that changes the numbers - the first trial, the
resolved CarFlagRun and planner configurations, the arbitration margin - and is left out when they are all
at their defaults, so caches written before settings were part of the key stay valid. The numerics tag
(:func:`coto_learner.numerics.fingerprint`: ``cnr1`` for MKL's portable branch, the same on every x86-64
CPU; otherwise the MKL branch and this CPU) is part of every evaluation that runs a policy, so results
computed with other floating-point kernels (a CPU-specific path, or a cache file without the tag) are never reused; the
TO alone runs no policy and is the same on every CPU, so its name has no tag. A cache file is written
atomically after its evaluation has finished, so an interrupted command redoes only what is missing.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Optional

# The modes that run a policy (so whose numbers depend on the numerics); the TO alone runs no torch.
from coto_cli.evaluate import POLICY_MODES as _POLICY_MODES

#: Options that select what is evaluated or how it is shown, not the numbers it gives: the key names them
#: separately (label, trials, policy digest) or ignores them (output, progress).
_NOT_SETTINGS = ('mode', 'policy', 'trials', 'deterministic', 'out', 'no_progress')


def evaluation_args(mode: str, **options: Any) -> argparse.Namespace:
    """The namespace `coto evaluate --mode MODE` would get, with ``options`` (by destination) changed.

    Raises ValueError for an option `coto evaluate` does not have, so a typo cannot be silently ignored.
    """
    from coto_cli.evaluate import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    # argparse has no public call for "the default of every option"; its action list is stable API in practice.
    values = {action.dest: action.default for action in parser._actions if action.dest != 'help'}
    unknown = sorted(set(options) - set(values))
    if unknown:
        raise ValueError(f'coto evaluate has no option(s) {", ".join(unknown)}')
    values.update(options, mode=mode)
    return argparse.Namespace(**values)


def sha256_of(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    from coto_arbiter.evaluation import in_process_planner_config
    from coto_sim.car_flag_run import CarFlagRunConfig
    from coto_config.loading import load_dataclass

    try:
        env = load_dataclass(CarFlagRunConfig, args.env_config) if args.env_config else CarFlagRunConfig()
    except OSError as error:
        raise ValueError(str(error)) from error
    uses_planner = args.mode in ('to', 'coto')
    return {'first_trial': int(args.first_trial), 'env': dataclasses.asdict(env),
            'planner': dataclasses.asdict(in_process_planner_config(args)) if uses_planner else None,
            'rl_margin': float(args.rl_margin) if args.mode == 'coto' else None,
            # Only a non-default comparison enters the key, so every evaluation cached before it existed stays valid.
            **({'arbitration': args.arbitration}
               if args.mode == 'coto' and getattr(args, 'arbitration', 'one-step') != 'one-step' else {})}


def cache_path(cache_dir: Path, args: argparse.Namespace, label: Optional[str] = None,
               policy_digest: Optional[str] = None) -> Path:
    """Where the evaluation ``args`` describe is cached. ``label`` defaults to ``<mode>-<det|sto>``."""
    if label is None:
        label = f"{args.mode}-{'det' if args.deterministic or args.mode == 'to' else 'sto'}"
    if policy_digest is None:
        policy_digest = sha256_of(args.policy) if args.policy is not None else 'none'
    settings = _settings(args)
    defaults = _settings(evaluation_args(args.mode))
    suffix = '' if settings == defaults else '-' + hashlib.sha256(
        json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:8]
    if args.mode in _POLICY_MODES:
        suffix += '-' + numerics_tag()
    return Path(cache_dir) / f'{label}-{args.trials}-{policy_digest[:16]}{suffix}.json'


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


def cached_evaluate(cache_dir: Path, args: argparse.Namespace, label: Optional[str] = None,
                    need_episodes: bool = False) -> dict[str, Any]:
    """The summary of the evaluation ``args`` describe: from the cache, or evaluated now and cached.

    The result also holds ``episodes`` (per-episode rows in seed order; None for an old cache entry whose
    episodes.csv is gone - re-evaluated instead when ``need_episodes``), ``cache`` (the JSON file) and
    ``from_cache``. ``args.out`` is replaced by the cache's directory. Raises ValueError (as `coto evaluate`
    does) on bad arguments.
    """
    from coto_cli.evaluate import evaluate

    digest = sha256_of(args.policy) if args.policy is not None else None
    path = cache_path(cache_dir, args, label, digest or 'none')
    out_dir = path.with_suffix('')
    if path.is_file():
        summary = read_cache_file(path)
        if summary.get('episodes') is None:  # written before episodes were kept in the cache file
            episodes_csv = out_dir / 'episodes.csv'
            summary['episodes'] = read_episodes(episodes_csv) if episodes_csv.is_file() else None
        if summary['episodes'] is not None or not need_episodes:
            summary.update(policy_sha256=digest, cache=str(path), from_cache=True)
            return summary
    summary = evaluate(argparse.Namespace(**{**vars(args), 'out': out_dir}))
    summary['episodes'] = read_episodes(out_dir / 'episodes.csv')
    summary['policy_sha256'] = digest
    if args.mode in _POLICY_MODES:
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

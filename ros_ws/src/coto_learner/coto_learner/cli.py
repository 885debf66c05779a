"""Hooks for the ``coto`` command (coto_cli dispatches to them).

    coto train --algo ppo --steps 1000000 --seed 0 --out runs/ppo-s0 [--config FILE] [--set key=value ...]
    coto train --algo ppo --resume runs/ppo-s0                  # continue exactly where it stopped
    coto evaluate --mode ppo --policy results/ppo/policy.pt --trials 100 [--deterministic]

``add_train_arguments`` defines the options shared by ``--algo ppo`` and ``--algo coto-ppo``;
:func:`request_from_arguments` turns them, once, into a :class:`TrainRequest`, which both trainers run
(:func:`run_train`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from coto_config.options import add_arguments, check_arguments, option

from .checkpoint import CheckpointError
from .config import PPOConfig
from .controller import make_policy_controller

DEFAULT_STEPS = 1_000_000  # the paper's training budget
DEFAULT_SNAPSHOT_EVERY = 100_000

__all__ = ['add_train_arguments', 'request_from_arguments', 'run_train', 'train_from_arguments',
           'make_policy_controller', 'DEFAULT_STEPS', 'TrainRequest', 'TrainRunOptions']


@dataclass(frozen=True)
class TrainRunOptions:
    """The numbers of a training run that ``coto train`` takes as flags. None: not given, and what that means
    (a default, or a resumed run's own value) is :func:`resolve_train_args`'s to say."""

    steps: Optional[int] = option(None, f'total environment steps (default {DEFAULT_STEPS:,}; on --resume: the '
                                        'run\'s own total)', low=1, kind=int)
    seed: Optional[int] = option(None, 'run seed: weights, sampling and episode seeds (default 0; a resumed run '
                                       'keeps its own)', kind=int)
    num_envs: Optional[int] = option(None, 'environments stepped in lock step, one worker process each when > 1 '
                                           '(default 1)', low=1, kind=int)
    stop_at: Optional[int] = option(None, 'stop, resumably, once the run has STEPS environment steps; the '
                                          'learning-rate schedule still follows --steps (compare seeds at a '
                                          'budget, extend them later with --resume)', low=1, kind=int)
    snapshot_every: Optional[int] = option(
        None, f'also keep the policy every STEPS environment steps in DIR/snapshots/ (default '
              f'{DEFAULT_SNAPSHOT_EVERY:,}; 0: none) to evaluate the run along its way', low=0, kind=int)


#: TrainRunOptions field -> (flag, metavar); the flags' types, help and checks come from the fields.
_RUN_FLAGS = {'steps': ('--steps', None), 'seed': ('--seed', None), 'num_envs': ('--num-envs', None),
              'stop_at': ('--stop-at', 'STEPS'), 'snapshot_every': ('--snapshot-every', 'STEPS')}


def _run_flags(*names: str) -> dict[str, tuple[str, Optional[str]]]:
    return {name: _RUN_FLAGS[name] for name in names}


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group('training (coto_learner)')
    add_arguments(g, TrainRunOptions, _run_flags('steps', 'seed'))
    g.add_argument('--out', type=Path, default=None, help='run directory (logs, checkpoint.pt, policy.pt)')
    g.add_argument('--resume', type=Path, default=None, metavar='DIR',
                   help='continue the run saved in DIR exactly where it stopped (its seed, config, number of '
                        'environments, environment and planner settings, --stop-at and --snapshot-every come '
                        'from its checkpoint); extend a run with a larger --steps or --stop-at')
    g.add_argument('--config', type=Path, default=None, metavar='FILE',
                   help='YAML with PPOConfig overrides (flat, or a ROS parameter file such as config/learner.yaml)')
    g.add_argument('--set', dest='overrides', action='append', default=[], metavar='KEY=VALUE',
                   help='override one PPOConfig field, e.g. --set n_steps=1024 (repeatable; after --config)')
    add_arguments(g, TrainRunOptions, _run_flags('num_envs'))
    g.add_argument('--train-env-config', type=Path, default=None, metavar='FILE',
                   help='YAML with CarFlagRunConfig overrides for training')
    add_arguments(g, TrainRunOptions, _run_flags('stop_at', 'snapshot_every'))
    g.add_argument('--no-progress', dest='progress', action='store_false', help='no progress bar')
    g.add_argument('--no-tensorboard', dest='tensorboard', action='store_false', help='CSV log only')


@dataclass(frozen=True)
class TrainRequest:
    """A training run as ``coto train`` asks for it, built once from the flags (:func:`request_from_arguments`) and
    handed down to the trainer. ``steps``, ``stop_at`` and ``snapshot_every`` None: not given (a default, or a
    resumed run's own value: :func:`resume_plan`)."""

    out_dir: Path
    resume: bool
    config: PPOConfig
    seed: int = 0
    num_envs: int = 1
    env_kwargs: dict = field(default_factory=dict)
    steps: Optional[int] = None
    stop_at: Optional[int] = None
    snapshot_every: Optional[int] = None
    progress: bool = True
    tensorboard: bool = True


def saved_run(run_dir: Path) -> Optional[dict[str, Any]]:
    """The checkpoint of the run in ``run_dir`` (None: there is none yet). CheckpointError when unreadable."""
    from .checkpoint import Checkpointer

    checkpointer = Checkpointer(run_dir)
    return checkpointer.load() if checkpointer.exists() else None


def refuse_changes(given: dict[str, tuple[Any, Any]]) -> None:
    """ValueError naming every flag whose value differs from the resumed run's: ``{flag: (given, the run's)}``.
    A flag given with the run's own value is accepted (it changes nothing)."""
    changed = []
    for flag, (mine, theirs) in given.items():
        if isinstance(mine, dict) and isinstance(theirs, dict):      # a whole configuration: the fields that differ
            changed += [f'{flag}: {key} {mine.get(key)!r} (the run has {theirs.get(key)!r})'
                        for key in sorted(set(mine) | set(theirs)) if mine.get(key) != theirs.get(key)]
        elif mine != theirs:
            changed.append(f'{flag} {mine!r} (the run has {theirs!r})')
    if changed:
        raise ValueError(f'{"; ".join(changed)}: a resumed run keeps the settings of its checkpoint; start a new run '
                         'with --out to change them')


def request_from_arguments(args: argparse.Namespace, extra_env_kwargs: Optional[dict[str, Any]] = None,
                           saved_env_kwargs: Optional[dict[str, tuple[str, Any, Any]]] = None) -> TrainRequest:
    """The TrainRequest the flags describe; ValueError with a user-facing message.

    ``extra_env_kwargs``: the environment factory's keyword arguments the caller derived from its own flags (the
    planner and the arbitration of ``--algo coto-ppo``), for a new run. ``saved_env_kwargs``: for a resumed run,
    ``{key: (flag, value given, its default)}`` of those the caller's flags set, checked against the run's own
    (a run that keeps no such key has the default)."""
    from coto_config.loading import load_dataclass, read_document

    check_arguments(args, TrainRunOptions, _RUN_FLAGS)       # --steps must be >= 1, ...
    if args.resume is not None:
        if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
            raise ValueError('--out and --resume name different directories (a resumed run stays in its own)')
        out = Path(args.resume)
        saved = saved_run(out)
        if saved is None:
            raise ValueError(f'{out} holds no checkpoint.pt to resume')
        trainer, saved_config = saved['trainer'], PPOConfig.from_dict(saved['config'])
        given: dict[str, tuple[Any, Any]] = {}
        if args.seed is not None:
            given['--seed'] = (args.seed, int(trainer['seed']))
        if args.num_envs is not None:
            given['--num-envs'] = (args.num_envs, int(trainer['num_envs']))
        if args.config is not None or args.overrides:
            asked = load_dataclass(PPOConfig, args.config, overrides=args.overrides, section='ppo',
                                   base=saved_config)
            for name, value in asked.to_dict().items():
                if value != saved_config.to_dict()[name]:
                    given[f'--config/--set {name}'] = (value, saved_config.to_dict()[name])
        saved_env = dict(trainer.get('env_kwargs') or {})
        if getattr(args, 'train_env_config', None) is not None:
            for key, value in read_document(args.train_env_config).items():
                given[f'--train-env-config {key}'] = (value, saved_env.get(key))
        for key, (flag, value, default) in (saved_env_kwargs or {}).items():
            given[flag] = (value, saved_env.get(key, default))      # a run keeps no key at its default
        refuse_changes(given)
        return TrainRequest(out, True, saved_config, int(trainer['seed']), int(trainer['num_envs']), saved_env,
                            args.steps, getattr(args, 'stop_at', None), getattr(args, 'snapshot_every', None),
                            getattr(args, 'progress', True), getattr(args, 'tensorboard', True))
    if args.out is None:
        raise ValueError('--out DIR is required (or --resume DIR)')
    config = load_dataclass(PPOConfig, args.config, overrides=args.overrides, section='ppo')
    env_kwargs: dict[str, Any] = {}
    if getattr(args, 'train_env_config', None) is not None:
        from coto_sim.car_flag_run import CarFlagRunConfig
        env_kwargs = dict(read_document(args.train_env_config))
        load_dataclass(CarFlagRunConfig, env_kwargs)  # validate now, not in a worker process
    env_kwargs.update(extra_env_kwargs or {})
    snapshot_every = getattr(args, 'snapshot_every', None)
    return TrainRequest(Path(args.out), False, config, 0 if args.seed is None else args.seed, args.num_envs or 1,
                        env_kwargs, args.steps, getattr(args, 'stop_at', None),
                        DEFAULT_SNAPSHOT_EVERY if snapshot_every is None else snapshot_every,
                        getattr(args, 'progress', True), getattr(args, 'tensorboard', True))


def resume_plan(saved: dict[str, Any], steps: int | None, stop_at: int | None,
                snapshot_every: int | None) -> dict[str, Any]:
    """What a resumed run does: its schedule length, where it stops, its snapshot interval, and whether
    anything is left to do. ``saved`` is the checkpoint; ``None`` means "not given on the command line".

    The run keeps its own ``--stop-at`` and ``--snapshot-every`` unless they are given; a larger ``--steps``
    (a longer schedule) or ``--stop-at`` extends it. Raises ValueError for a target below the steps done.
    """
    trainer = saved['trainer']
    done = int(saved['algorithm']['env_steps'])
    total = int(saved['config']['total_steps']) if steps is None else int(steps)
    if stop_at is None and steps is None:
        stop_at = trainer.get('stop_at_steps')
    if snapshot_every is None:
        snapshot_every = int(trainer.get('snapshot_every', DEFAULT_SNAPSHOT_EVERY))
    target = min(total, int(stop_at)) if stop_at is not None else total
    if steps is not None and steps < done:
        raise ValueError(f'--steps {steps:,} is below the {done:,} steps this run has done (to extend it, give more)')
    if stop_at is not None and int(stop_at) < done and stop_at != trainer.get('stop_at_steps'):
        raise ValueError(f'--stop-at {stop_at:,} is below the {done:,} steps this run has done')
    return {'steps': total, 'stop_at_steps': None if stop_at is None else int(stop_at),
            'snapshot_every': snapshot_every, 'done': done, 'target': target, 'nothing_to_do': done >= target}


def run_train(request: TrainRequest, algo_name: str = 'ppo', env_factory: Any = None) -> int:
    """Train as ``request`` says; returns a process exit code; prints one JSON summary line at the end.

    ``coto train --algo coto-ppo`` comes through here too, with its arbitrated environment factory
    (``coto_arbiter.coto_env``) and the planner and arbitration in the request's ``env_kwargs``: one training
    loop for both.
    """
    from .envs import make_carflagrun
    from .train_ppo import train
    logging.basicConfig(level=logging.WARNING, format='%(levelname)s %(name)s: %(message)s')
    try:
        steps, stop_at, snapshot_every = request.steps, request.stop_at, request.snapshot_every
        saved = saved_run(request.out_dir) if request.resume else None
        if saved is not None:
            saved_algo = saved.get('metadata', {}).get('algo', 'ppo')
            if saved_algo != algo_name:
                raise ValueError(f'{request.out_dir} holds a {saved_algo} run; resume it with --algo {saved_algo}')
            plan = resume_plan(saved, steps, stop_at, snapshot_every)
            if plan['nothing_to_do']:
                print(f"coto train: {request.out_dir} has done its {plan['done']:,} of {plan['target']:,} steps: "
                      f"nothing to do (extend it with --resume {request.out_dir} --steps N or --stop-at N, "
                      f"N > {plan['done']:,})", file=sys.stderr)
                return 0
            steps, stop_at, snapshot_every = plan['steps'], plan['stop_at_steps'], plan['snapshot_every']
        elif steps is None:
            steps = DEFAULT_STEPS
        summary = train(request.config, request.out_dir, steps=steps, seed=request.seed, resume=request.resume,
                        num_envs=request.num_envs, env_kwargs=request.env_kwargs,
                        env_factory=env_factory or make_carflagrun, algo_name=algo_name,
                        progress=request.progress, tensorboard=request.tensorboard,
                        snapshot_every=snapshot_every, stop_at_steps=stop_at)
    except (ValueError, CheckpointError) as exc:
        print(f'coto train: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'coto train: interrupted; the last checkpoint is kept: coto train --resume {request.out_dir}',
              file=sys.stderr)
        return 130
    last = summary.pop('last')
    summary.update({k: last[k] for k in ('policy_loss', 'value_loss', 'approx_kl', 'explained_variance')
                    if k in last})
    print(json.dumps({'algo': algo_name, **summary}))
    return 0


def train_from_arguments(args: argparse.Namespace) -> int:
    """``coto train --algo ppo``: the request from the flags, then the run (one line and exit 2 on bad flags)."""
    try:
        request = request_from_arguments(args)
    except (ValueError, CheckpointError) as exc:
        print(f'coto train: {exc}', file=sys.stderr)
        return 2
    return run_train(request)


def main(argv: list[str] | None = None) -> int:
    """``python -m coto_learner.cli [train options]``: the pure-PPO trainer without the ``coto`` front end."""
    parser = argparse.ArgumentParser(prog='python -m coto_learner.cli',
                                     description='Train pure PPO on CarFlagRun (same options as coto train --algo ppo).')
    add_train_arguments(parser)
    return train_from_arguments(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())

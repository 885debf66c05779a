"""Hooks for the ``coto`` command (coto_cli dispatches to them).

    coto train --algo ppo --steps 1000000 --seed 0 --out runs/ppo-s0 [--config FILE] [--set key=value ...]
    coto train --algo ppo --resume runs/ppo-s0                  # continue exactly where it stopped
    coto evaluate --mode ppo --policy results/ppo/policy.pt --trials 100 [--deterministic]

``add_train_arguments`` defines the options shared by ``--algo ppo`` and ``--algo coto-ppo``;
:func:`resolve_train_args` turns them into (config, out_dir, steps, seed, resume), which both trainers use.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from coto_config.options import add_arguments, check_arguments, option

from .checkpoint import CheckpointError
from .config import PPOConfig
from .controller import make_policy_controller

DEFAULT_STEPS = 1_000_000  # the paper's training budget
DEFAULT_SNAPSHOT_EVERY = 100_000

__all__ = ['add_train_arguments', 'resolve_train_args', 'run_train', 'make_policy_controller', 'DEFAULT_STEPS',
           'TrainRunOptions']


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


def resolve_train_args(args: argparse.Namespace) -> dict[str, Any]:
    """Validate the training options; raise ValueError with a user-facing message."""
    if args.resume is not None:
        if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
            raise ValueError('--out and --resume name different directories (a resumed run stays in its own)')
        ignored = [flag for flag, given in (('--config/--set', args.config is not None or args.overrides),
                                            ('--seed', args.seed is not None),
                                            ('--num-envs', args.num_envs is not None),
                                            ('--train-env-config', getattr(args, 'train_env_config', None)))
                   if given]
        if ignored:
            raise ValueError(f'{", ".join(ignored)} cannot change a resumed run (its settings come from its '
                             'checkpoint); start a new run with --out to change them')
        out, resume = Path(args.resume), True
    else:
        if args.out is None:
            raise ValueError('--out DIR is required (or --resume DIR)')
        out, resume = Path(args.out), False
    from coto_config.loading import load_dataclass
    config = load_dataclass(PPOConfig, args.config, overrides=args.overrides, section='ppo')
    check_arguments(args, TrainRunOptions, _RUN_FLAGS)       # --steps must be >= 1, ...
    steps = args.steps
    stop_at = getattr(args, 'stop_at', None)
    snapshot_every = getattr(args, 'snapshot_every', None)
    env_kwargs: dict[str, Any] = {}
    if getattr(args, 'train_env_config', None) is not None:
        from coto_config.loading import read_document
        from coto_sim.car_flag_run import CarFlagRunConfig
        env_kwargs = dict(read_document(args.train_env_config))
        load_dataclass(CarFlagRunConfig, env_kwargs)  # validate now, not in a worker process
    return {'config': config, 'out_dir': out, 'steps': steps, 'seed': 0 if args.seed is None else args.seed,
            'resume': resume, 'num_envs': args.num_envs or 1, 'env_kwargs': env_kwargs,
            'snapshot_every': DEFAULT_SNAPSHOT_EVERY if snapshot_every is None and not resume else snapshot_every,
            'stop_at_steps': stop_at}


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


def run_train(args: argparse.Namespace, algo_name: str = 'ppo', env_factory: Any = None,
              extra_env_kwargs: dict[str, Any] | None = None) -> int:
    """``coto train --algo ppo``: returns a process exit code; prints one JSON summary line at the end.

    ``coto train --algo coto-ppo`` comes through here too, with its arbitrated environment factory
    (``coto_arbiter.coto_env``) and the planner settings in ``extra_env_kwargs``: one training loop for both.
    """
    from .envs import make_carflagrun
    from .train_ppo import train
    logging.basicConfig(level=logging.WARNING, format='%(levelname)s %(name)s: %(message)s')
    try:
        opts = resolve_train_args(args)
        from .checkpoint import Checkpointer
        if opts['resume'] and Checkpointer(opts['out_dir']).exists():
            saved_algo = Checkpointer(opts['out_dir']).load().get('metadata', {}).get('algo', 'ppo')
            if saved_algo != algo_name:
                raise ValueError(f"{opts['out_dir']} holds a {saved_algo} run; resume it with --algo {saved_algo}")
        opts['env_kwargs'].update(extra_env_kwargs or {})
        steps = opts['steps']
        if opts['resume'] and Checkpointer(opts['out_dir']).exists():
            plan = resume_plan(Checkpointer(opts['out_dir']).load(), steps, opts['stop_at_steps'],
                               opts['snapshot_every'])
            if plan['nothing_to_do']:
                print(f"coto train: {opts['out_dir']} has done its {plan['done']:,} of {plan['target']:,} steps: "
                      f"nothing to do (extend it with --resume {opts['out_dir']} --steps N or --stop-at N, "
                      f"N > {plan['done']:,})", file=sys.stderr)
                return 0
            steps, opts['stop_at_steps'], opts['snapshot_every'] = (plan['steps'], plan['stop_at_steps'],
                                                                    plan['snapshot_every'])
        elif steps is None:
            steps = DEFAULT_STEPS
        summary = train(opts['config'], opts['out_dir'], steps=steps, seed=opts['seed'], resume=opts['resume'],
                        num_envs=opts['num_envs'], env_kwargs=opts['env_kwargs'],
                        env_factory=env_factory or make_carflagrun, algo_name=algo_name,
                        progress=getattr(args, 'progress', True), tensorboard=getattr(args, 'tensorboard', True),
                        snapshot_every=opts['snapshot_every'], stop_at_steps=opts['stop_at_steps'])
    except (ValueError, CheckpointError) as exc:
        print(f'coto train: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        run_dir = args.resume if args.resume is not None else args.out
        print(f'coto train: interrupted; the last checkpoint is kept: coto train --resume {run_dir}',
              file=sys.stderr)
        return 130
    last = summary.pop('last')
    summary.update({k: last[k] for k in ('policy_loss', 'value_loss', 'approx_kl', 'explained_variance')
                    if k in last})
    print(json.dumps({'algo': algo_name, **summary}))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m coto_learner.cli [train options]``: the pure-PPO trainer without the ``coto`` front end."""
    parser = argparse.ArgumentParser(prog='python -m coto_learner.cli',
                                     description='Train pure PPO on CarFlagRun (same options as coto train --algo ppo).')
    add_train_arguments(parser)
    return run_train(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())

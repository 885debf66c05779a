"""`coto train`: in-process training (no middleware), resumable.

  coto train --algo ppo      --steps 1000000 --seed 0 --out runs/ppo-s0
  coto train --algo coto-ppo --steps 1000000 --seed 0 --out runs/coto-s0
  coto train --resume runs/coto-s0          # continues exactly where the run stopped

The training loop of each algorithm lives with its core: pure PPO in coto_learner, CoTO-PPO (which adds
the planner and the arbitration of Algorithm 1) in coto_arbiter.
"""
from __future__ import annotations

import argparse

ALGORITHMS = ('ppo', 'coto-ppo')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from coto_learner.cli import add_train_arguments
    from coto_planner.evaluation import add_planner_arguments

    parser.add_argument('--algo', choices=ALGORITHMS, default=None,
                        help='ppo: pure PPO with a Beta policy; coto-ppo: Algorithm 1 (PPO + TO + BC). '
                             'Default ppo; with --resume, the algorithm of the resumed run')
    add_train_arguments(parser)
    from coto_cli.evaluate import add_arbitration_arguments
    add_arbitration_arguments(parser.add_argument_group('arbitration (coto-ppo only)'))
    planner = parser.add_argument_group('trajectory optimizer (coto-ppo only)')
    add_planner_arguments(planner)


def _algorithm_of_run(run_dir) -> str:
    from coto_learner.checkpoint import CheckpointError, Checkpointer

    try:
        return Checkpointer(run_dir).load().get('metadata', {}).get('algo', 'ppo')
    except CheckpointError:
        return 'ppo'  # the trainer reports the unreadable checkpoint with its own message


def run(args: argparse.Namespace) -> int:
    if args.algo is None:
        args.algo = _algorithm_of_run(args.resume) if args.resume is not None else 'ppo'
    if args.algo == 'ppo':
        from coto_learner.cli import run_train
        return run_train(args)
    from coto_arbiter.cli import run_train as run_coto_train
    return run_coto_train(args)

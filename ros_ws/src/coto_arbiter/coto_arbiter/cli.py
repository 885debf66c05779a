"""`coto train --algo coto-ppo`: Algorithm 1 trained in process.

The training loop is coto_learner's (progress, CSV/TensorBoard logs, a checkpoint per update, exact resume,
worker processes with --num-envs); what makes it CoTO-PPO is the environment it steps: CarFlagRun wrapped
with the trajectory optimizer and the arbitration (coto_arbiter.coto_env), one planner per worker process.
"""
from __future__ import annotations

import argparse
import dataclasses


def planner_settings(args: argparse.Namespace) -> dict:
    """PlannerConfig fields from the command line, as plain values for the (pickled) worker factory."""
    from coto_arbiter.evaluation import in_process_planner_config

    config = in_process_planner_config(args)
    return {field.name: getattr(config, field.name) for field in dataclasses.fields(config)}


def run_train(args: argparse.Namespace) -> int:
    from coto_learner.cli import run_train as run_learner_train

    from coto_arbiter.coto_env import make_coto_carflagrun

    import sys

    from coto_arbiter.arbitration import check_rl_margin
    try:
        check_rl_margin(getattr(args, 'rl_margin', 0.0))
    except ValueError as error:
        print(f'coto train: --{error}'.replace('rl_margin', 'rl-margin', 1), file=sys.stderr)
        return 2
    # On --resume the planner settings come from the checkpoint like every other setting.
    if args.resume is not None:
        from coto_planner.evaluation import planner_flags_given
        given = planner_flags_given(args)
        if getattr(args, 'rl_margin', 0.0) != 0.0:
            given.append('--rl-margin')
        if getattr(args, 'arbitration', 'one-step') != 'one-step':
            given.append('--arbitration')
        if given:
            print(f'coto train: {", ".join(given)} cannot change a resumed run (its planner and arbitration '
                  'settings come from its checkpoint); start a new run with --out to change them', file=sys.stderr)
            return 2
    extra = None
    if args.resume is None:
        extra = {'planner': planner_settings(args), 'rl_margin': getattr(args, 'rl_margin', 0.0)}
        if getattr(args, 'arbitration', 'one-step') != 'one-step':
            extra['comparison'] = args.arbitration  # only when set: runs made before it resume unchanged
    return run_learner_train(args, algo_name='coto-ppo', env_factory=make_coto_carflagrun, extra_env_kwargs=extra)

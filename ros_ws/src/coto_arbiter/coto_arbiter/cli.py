"""`coto train --algo coto-ppo`: Algorithm 1 trained in process.

The training loop is coto_learner's (progress, CSV/TensorBoard logs, a checkpoint per update, exact resume,
worker processes with --num-envs); what makes it CoTO-PPO is the environment it steps: CarFlagRun wrapped
with the trajectory optimizer and the arbitration (coto_arbiter.coto_env), one planner per worker process. The
command's top builds the planner's and the arbitration's configurations from its flags and hands them here.
"""
from __future__ import annotations

import dataclasses
from typing import Any

from coto_arbiter.arbitration_config import ArbitrationConfig


def coto_env_kwargs(arbitration: ArbitrationConfig, planner: Any) -> dict[str, Any]:
    """The arbitrated environment's keyword arguments (``coto_env.make_coto_carflagrun``), as a run's checkpoint
    keeps them: the planner's fields, the margin, and the comparison where it is not the default (so runs made
    before the comparison existed resume unchanged)."""
    if not arbitration.arbitrates:
        raise ValueError(f"CoTO-PPO trains arbitrated: mode must be 'coto', got {arbitration.mode!r}")
    if arbitration.rule().needs_policy:
        raise ValueError(f"--comparison {arbitration.comparison} continues the policy's candidate, and the trainer's "
                         "environments do not hold the policy: train with 'one-step' or 'lookahead' (deploy with "
                         "any)")
    kwargs = {'planner': dataclasses.asdict(planner), 'rl_margin': float(arbitration.rl_margin)}
    if arbitration.comparison != 'one-step':
        kwargs['comparison'] = arbitration.comparison
    return kwargs


def run_train(request: Any) -> int:
    """Train the CoTO-PPO run ``request`` (a ``coto_learner.cli.TrainRequest``) describes."""
    from coto_learner.cli import run_train as run_learner_train

    from coto_arbiter.coto_env import make_coto_carflagrun

    return run_learner_train(request, algo_name='coto-ppo', env_factory=make_coto_carflagrun)

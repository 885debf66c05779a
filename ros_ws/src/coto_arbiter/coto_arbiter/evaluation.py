"""Controllers for `coto evaluate --mode coto`: CoTO-PPO, or CoTO-(pure PPO) with a pure-PPO policy."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional

from coto_arbiter.arbitration import Comparison, Mode
from coto_arbiter.in_process import CoTOController


#: In process nothing waits on the planner, so its solves get no wall-clock deadline (the largest budget
#: PlannerConfig allows; iteration limits still bound them): a deadline would make results depend on how
#: loaded the machine is, not only on the seed. The ROS planner node keeps its real-time budget.
IN_PROCESS_TIME_BUDGET_S = 10.0


def in_process_planner_config(args: Optional[argparse.Namespace] = None):
    """The PlannerConfig for in-process training and evaluation: the user's settings, no deadline unless asked."""
    from coto_planner.evaluation import planner_config_from_args

    config = planner_config_from_args(args)
    budget_given = args is not None and (getattr(args, 'planner_time_budget_s', None) is not None
                                         or getattr(args, 'planner_config', None) is not None)
    return config if budget_given else config.replace(time_budget_s=IN_PROCESS_TIME_BUDGET_S)


def make_coto_controller(policy_file: Path, deterministic: bool = False,
                         planner_args: Optional[argparse.Namespace] = None, rl_margin: float = 0.0,
                         comparison: str = 'one-step') -> CoTOController:
    """The arbitrated controller of Algorithm 1 with the policy in ``policy_file`` (policy or checkpoint)."""
    from coto_learner.checkpoint import load_policy
    from coto_planner.to_controller import TOController

    policy, _metadata = load_policy(policy_file)
    return CoTOController(TOController(in_process_planner_config(planner_args)), policy, Mode.COTO,
                          deterministic=deterministic, rl_margin=rl_margin, comparison=Comparison.parse(comparison))

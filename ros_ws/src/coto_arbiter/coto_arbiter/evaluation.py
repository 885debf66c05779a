"""Controllers for `coto evaluate --mode coto`: CoTO-PPO, or CoTO-(pure PPO) with a pure-PPO policy."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional

from coto_arbiter.arbitration import Mode
from coto_arbiter.in_process import CoTOController


def make_coto_controller(policy_file: Path, deterministic: bool = False,
                         planner_args: Optional[argparse.Namespace] = None) -> CoTOController:
    """The arbitrated controller of Algorithm 1 with the policy in ``policy_file`` (policy or checkpoint)."""
    from coto_learner.checkpoint import load_policy
    from coto_planner.evaluation import make_to_controller

    policy, _metadata = load_policy(policy_file)
    return CoTOController(make_to_controller(planner_args), policy, Mode.COTO, deterministic=deterministic)

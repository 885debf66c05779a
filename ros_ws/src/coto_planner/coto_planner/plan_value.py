"""What a plan promises: the progress toward the goal over its horizon (the look-ahead comparison's value).

The planner computes it for the plans it makes from the candidates' end states (``TOController.plan_values``,
the planner node's ``plan_values`` service); the arbiter adds it to each candidate's one-step reward
(``coto_arbiter.comparisons``). Pure numpy.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np


def lookahead_value(path_xy: np.ndarray, goal_xy: Sequence[float], *, goal_radius_m: float, step_s: float,
                    arrival_credit_mps: float) -> float:
    """Progress toward the goal [m] that following a plan promises over its horizon (the arbiter's look-ahead).

    ``path_xy``: the plan's centre-of-mass positions, shape (N+1, 2), row 0 where it starts. Measured as the
    env's reward measures it: the distance given up to the goal. A plan that reaches the goal (within
    ``goal_radius_m``) at time ``t`` (linear between stages) is credited ``arrival_credit_mps`` for the rest of
    the horizon, the progress the time saved can buy toward the next flag (the TO's top speed: an upper
    bound), so arriving sooner is worth more and the value is continuous at arrival on the horizon's end.
    """
    path_xy = np.asarray(path_xy, dtype=float)
    distances = np.hypot(path_xy[:, 0] - float(goal_xy[0]), path_xy[:, 1] - float(goal_xy[1]))
    horizon_s = (distances.size - 1) * step_s
    inside = np.flatnonzero(distances <= goal_radius_m)
    if inside.size == 0:
        return float(distances[0] - distances[-1])
    k = int(inside[0])
    if k == 0:
        arrival_s = 0.0
    else:
        before, after = distances[k - 1], distances[k]
        arrival_s = (k - 1 + (before - goal_radius_m) / (before - after)) * step_s
    return float(max(distances[0] - goal_radius_m, 0.0) + arrival_credit_mps * (horizon_s - arrival_s))

"""The recording the planner benchmarks replay (bench/planner.py, bench/planner_worker.py): the TO controller
drives CarFlagRun for a number of evaluation episodes, and every control step's car state and goal are kept, with
a mark where the controller started cold (episode start, new flag).

Importing it puts the checkout's coto_planner and coto_sim on ``sys.path`` (the benchmarks run from a checkout
with ``.venv/bin/python``, the workspace not sourced).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for _package in ('coto_planner', 'coto_sim'):
    sys.path.insert(0, str(REPO / 'ros_ws' / 'src' / _package))

#: Generous time budget while replaying: a late solve must count as a time, not turn into a failure or the
#: shifted previous plan (which would also make two replays of the same states part on timing alone).
BENCH_BUDGET_S = 1.0


class RecordedStep(NamedTuple):
    state: Any          # the car's CarState before the step (x, y, yaw, steering_angle, forward_speed, ...)
    goal: np.ndarray    # (2,) the flag [m]
    cold: bool          # the TO controller started cold here


def record_to_steps(episodes: int, config: Any) -> list[RecordedStep]:
    """Every control step of ``episodes`` TO-driven evaluation episodes (``config``: the PlannerConfig)."""
    from coto_planner.to_controller import TOController
    from coto_sim.car_flag_run import CarFlagRunEnv
    from coto_sim.rollout import evaluation_seeds, run_episodes

    steps: list[RecordedStep] = []

    class RecordingController(TOController):
        def act(self, env, observation):
            state, goal = env.car_state(), np.array(env.goal, dtype=float)
            action, info = super().act(env, observation)
            steps.append(RecordedStep(state, goal, bool(info['to_cold_start'])))
            return action, info

    env = CarFlagRunEnv()
    try:
        run_episodes(env, RecordingController(config), evaluation_seeds(episodes), progress=False)
    finally:
        env.close()
    return steps

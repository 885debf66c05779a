"""From a plan to CarFlagRun's action, and the TO-only controller (the paper's "Trajectory Optimization" row).

Plan -> command mapping (:func:`plan_to_action`), chosen by measuring planned against executed paths:

* velocity: the plan's stage-0 input ``v_0``. The env turns it into a wheel-speed target that the drive
  motor reaches at its torque limit (0 -> 3 m/s takes ~0.6 s, ~5 m/s^2); the plan mostly asks for
  +-3 m/s, so commanding a later stage (``velocity_command_stage=1``) changes nothing measurable.
* steering: the hinge follows its position target as a first-order lag with time constant
  ``tau = 0.028 s`` (measured: a 0.7 rad step reaches 0.582 rad after one 0.05 s control step and
  0.680 after two, a residual ratio of e^(-0.05/tau) = 0.169 both times). Backward Euler applies the
  stage's end angle ``delta_1`` over the whole step, so the default command makes the hinge's *mean*
  angle over the step equal ``delta_1``: ``delta_cmd = (delta_1 - kappa*delta_0) / (1 - kappa)``,
  ``kappa = (tau/h)(1 - e^(-h/tau)) = 0.467``, clipped to the steering bound.

Planned vs executed path: each plan says where the car will be 1..N steps ahead; the tracker compares
that with where it went. Measured with ``python -m coto_planner.tracking --episodes 50 --variants ...``
(same 50 evaluation seeds for every row; return = metres of progress per 10 s episode, paper: 12.1)::

    variant                                return          flags  1 step  horizon mean  at 1 s
    steering_command=planned               12.91 +- 2.17   2.42   2.1 cm  22.7 cm       57.1 cm
    steering_command=end_lag_compensated   12.98 +- 2.16   2.44   2.1 cm  22.4 cm       56.4 cm
    steering_command=mean_lag_compensated  13.08 +- 2.12   2.44   2.1 cm  22.2 cm       56.1 cm  (default)
    velocity_command_stage=1               13.09 +- 2.13   2.42   2.0 cm  22.1 cm       56.0 cm
    cold_start_on_new_goal=false           13.09 +- 2.11   2.44   2.1 cm  22.2 cm       56.1 cm
    warm_start=false                       13.05 +- 2.15   2.40   2.1 cm  22.4 cm       56.5 cm
    escape_attempts=0                      13.04 +- 2.17   2.42   2.0 cm  22.1 cm       56.0 cm
    stage_distance_weight=1 (not paper)    18.72 +- 2.84   3.72   5.9 cm  41.6 cm       65.3 cm

The car lands within 2 cm of where the plan put it one step ahead; over the 1 s horizon the gap grows to
~0.56 m, dominated by what no mapping can fix: the model changes speed instantly while the car
accelerates at ~5 m/s^2, and the no-slip model excludes the tyre slip of fast turns. The mapping
choices move the return by <1.5 % (mean-lag compensation is best on path error and return); the cost
function matters far more (last row). ``coto evaluate --mode to --trials 100`` with the defaults:
13.21 +- 2.21 per episode, 2.38 flags, one-step path error 2.0 cm, 21.9 cm over the horizon.

CoTO with an untrained policy (the paper: CoTO-PPO starts at the TO's level). Measured with
``.venv/bin/python bench/planner_coto_study.py --episodes 30 --extra max_acceleration_mps2=5,velocity_command_stage=1``
(same 30 evaluation seeds for every cell; policy ``torch.manual_seed(0); BetaPolicy(7, [-3, -0.7], [3, 0.7])``,
stochastic; planner time budget 10 s, so nothing depends on the machine's load; "flips": share of steps
whose TO velocity has the opposite sign of the previous step's)::

    variant                      TO-only         flips | CoTO, untrained  policy  flips  CoTO - TO (paired)
    default (design.md §2)     13.22 +- 2.04   1.1%  | 10.90 +- 5.34    33.2%   9.1%   -2.32 +- 0.93 s.e.
    max_acceleration_mps2=5      11.61 +- 1.53   1.0%  | 11.56 +- 4.38    25.1%   2.8%   -0.05 +- 0.76
    stage_distance_weight=1      18.97 +- 1.41   1.6%  | 15.39 +- 4.93    21.7%   5.4%   -3.58 +- 0.86
    both                         15.24 +- 2.27   0.4%  | 13.76 +- 5.04    19.4%   2.8%   -1.48 +- 0.79
    a_max=5, velocity stage 1    12.36 +- 1.77   1.0%  | 10.46 +- 4.82    31.6%   3.8%   -1.91 +- 0.89

* The acceleration limit does what hypothesis 1 says: it stops the TO's forward/reverse flip-flopping
  under CoTO (9.1% -> 2.8% of steps) and closes the gap between CoTO and its own TO-only row. But it
  does not raise CoTO (+0.66 +- 0.96 over the default's CoTO, not significant) and it costs the TO 1.6
  per episode (-1.61 +- 0.20, paired): a_max = 5 m/s^2 is below what the racecar does (5.5-7 m/s^2
  measured, from rest and reversing), so the plan accelerates more slowly than the car could.
  Commanding the next stage's speed does not help (last row). Solve time: +27% median (bench/planner.py,
  ``fatrop_accel_once_warm`` against ``fatrop_once_warm`` on the same states), 100% success.
* The running cost (hypothesis 2) lifts both rows, but CoTO stays 3.6 below its TO: better flag
  approaches do not stop the random picks from hurting. It changes the paper's cost (design.md §2), so it is a preset, not the default.
* What breaks CoTO here is mostly the arbitration, not the plan: from one state, any two actions move
  the car almost alike for one 0.05 s step (the speed changes by <= a*dt = 0.25 m/s), so the one-step
  rewards differ by millimetres. With the goal abeam (heading error ~ +-90 deg) both are ~0 and the
  comparison is a coin flip: in the stalled episode (seed 1000000001, CoTO return 1.8 with the
  acceleration limit) the policy wins 38 of the first 80 steps by a median margin of 1.5 mm (at most
  7.6 mm), its random signs keep the speed near 0, and the TO's reverse-and-turn never happens.
  A diagnostic run (arbiter side, not a setting of this package; once, same seeds) in which the policy
  wins only by more than 1 mm: CoTO 12.71 +- 4.44 (21.9% policy, like the paper's ~20% at the start;
  -0.51 +- 0.85 vs TO-only) with the default planner, 12.30 +- 3.50 (17.8%; +0.70 +- 0.62 vs its
  TO-only row) with the acceleration limit; 3 of 30 episodes still below 6 in both.

Recommendation: keep ``max_acceleration_mps2 = 0`` as the default (design.md §2's problem; every
figure above stays valid). The limit is a constraint, not a cost, so enabling it keeps design.md §2's
cost (and the paper pins q_dot_0 as well as q_0), but on these seeds it does not improve CoTO
and it lowers the TO's fail-safe level; ``stage_distance_weight`` stays off by default because it changes the cost.
The fix belongs to the arbiter (a tie margin, or a comparison over more than one step).

Warm start across goals: when the flag moves, the shifted plan aims at the old flag; a cold start is as
good for the return and shortens the solve-time tail (on 30 seeds its p99 about a third of the warm start's), so
:class:`TOController` starts cold on a new goal by default (``cold_start_on_new_goal``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np

from coto_planner.car_model import DELTA, VELOCITY
from coto_planner.config import PlannerConfig
from coto_planner.plan_value import lookahead_value
from coto_planner.trajectory_optimizer import PlanResult, TrajectoryOptimizer


def steering_lag_factor(step_s: float, lag_s: float, command: str) -> float:
    """Share of the current angle in the quantity the command matches, for a first-order-lag hinge.

    After one step of length ``h`` towards target ``c`` from ``delta_0``, the lag gives
    ``delta(h) = c + (delta_0 - c) e^(-h/tau)`` and a mean over the step of ``c + (delta_0 - c) kappa``
    with ``kappa = (tau/h)(1 - e^(-h/tau))``. Returns ``e^(-h/tau)`` (end-matching), ``kappa``
    (mean-matching) or 0 (no compensation).
    """
    if command == 'planned' or lag_s <= 0.0:
        return 0.0
    decay = math.exp(-step_s / lag_s)
    if command == 'end_lag_compensated':
        return decay
    if command == 'mean_lag_compensated':
        return (lag_s / step_s) * (1.0 - decay)
    raise ValueError(f'unknown steering_command {command!r}')


def plan_to_action(plan: PlanResult, measured_steering: float, config: PlannerConfig) -> np.ndarray:
    """CarFlagRun action ``[v, delta]`` that makes the car follow ``plan`` over the next control step.

    ``measured_steering`` is the steering angle now [rad] (the lag compensation starts from it).
    """
    return plan_to_actions(plan, measured_steering, config)[0].copy()


def plan_to_actions(plan: PlanResult, measured_steering: float, config: PlannerConfig) -> np.ndarray:
    """The command of every stage, shape (N, 2): row k is the action for the control step k steps from
    now if the car follows the plan (row 0 is :func:`plan_to_action`; later rows compensate the steering
    lag from the plan's angle at that stage). A caller whose next plan is late executes row 1, then 2, ...
    (the plan service's ``planned_velocities`` and ``planned_steering_angles``)."""
    # Every stage at once (the plan service answers every step with all N rows); element by element the same
    # IEEE operations as one stage alone, so row 0 is bit for bit the single-stage rule (a test holds each row
    # to a scalar reference).
    stages = plan.controls.shape[0]
    k = np.arange(stages)
    velocity = plan.controls[np.minimum(k + config.velocity_command_stage, stages - 1), VELOCITY]
    planned = plan.states[k + 1, DELTA]
    steering_now = plan.states[k, DELTA].astype(np.float64)     # a copy: row 0 starts from the measured angle
    steering_now[0] = float(measured_steering)
    share = steering_lag_factor(config.step_s, config.steering_lag_s, config.steering_command)
    # Solve "matched quantity = planned" for the target: target + (measured - target) * share = planned.
    steering = (planned - share * steering_now) / (1.0 - share)
    return np.column_stack([np.clip(velocity, -config.max_velocity_mps, config.max_velocity_mps),
                            np.clip(steering, -config.max_steering_rad, config.max_steering_rad)])


class PathTracking:
    """Planned vs executed path: where each plan put the car k steps ahead vs where the car went.

    ``record(plan, position)`` once per control step with the plan made from the car's position then;
    ``finish_episode(final_position)`` after the last step. Errors are Euclidean distances [m].
    """

    def __init__(self, horizon_steps: int) -> None:
        self.horizon_steps = horizon_steps
        self._sum = np.zeros(horizon_steps + 1)
        self._count = np.zeros(horizon_steps + 1, dtype=np.int64)
        self._episode_sum = np.zeros(horizon_steps + 1)
        self._episode_count = np.zeros(horizon_steps + 1, dtype=np.int64)
        self._plans: list[np.ndarray] = []
        self._positions: list[np.ndarray] = []

    def start_episode(self) -> None:
        self._plans, self._positions = [], []
        self._episode_sum[:] = 0.0
        self._episode_count[:] = 0

    def record(self, plan: PlanResult, position: np.ndarray) -> None:
        self._plans.append(plan.path_xy.copy())
        self._positions.append(np.asarray(position, dtype=float).copy())

    def finish_episode(self, final_position: np.ndarray) -> None:
        executed = np.vstack([*self._positions, np.asarray(final_position, dtype=float)]) \
            if self._positions else np.empty((0, 2))
        for t, planned in enumerate(self._plans):
            ahead = min(planned.shape[0] - 1, executed.shape[0] - 1 - t, self.horizon_steps)
            if ahead < 1:
                continue
            errors = np.hypot(*(planned[1:ahead + 1] - executed[t + 1:t + ahead + 1]).T)
            self._episode_sum[1:ahead + 1] += errors
            self._episode_count[1:ahead + 1] += 1
        self._sum += self._episode_sum
        self._count += self._episode_count
        self._plans, self._positions = [], []

    @staticmethod
    def _summary(sums: np.ndarray, counts: np.ndarray) -> dict[str, float]:
        with np.errstate(invalid='ignore', divide='ignore'):
            mean_by_step = sums[1:] / counts[1:]
        valid = counts[1:] > 0
        return {
            'path_error_1step_m': float(mean_by_step[0]) if valid[0] else math.nan,
            'path_error_horizon_mean_m': float(sums[1:].sum() / counts[1:].sum()) if valid.any() else math.nan,
            'path_error_horizon_end_m': float(mean_by_step[valid][-1]) if valid.any() else math.nan,
        }

    def episode_summary(self) -> dict[str, float]:
        """Errors of the last finished episode: one step ahead, mean over the horizon, at its end."""
        return self._summary(self._episode_sum, self._episode_count)

    def summary(self) -> dict[str, float]:
        """The same over every episode recorded so far (each (plan, k) pair weighs the same)."""
        return self._summary(self._sum, self._count)

    def error_by_step(self) -> np.ndarray:
        """Mean error k steps ahead, k = 1..N, over every episode so far [m]."""
        with np.errstate(invalid='ignore', divide='ignore'):
            return self._sum[1:] / self._count[1:]


@dataclass(frozen=True, eq=False)
class PlanAhead:
    """A plan made from a hypothetical state (a shadow candidate's end state), and the optimizer's warm-start
    memory after it: if the car does land in ``state``, an offered plan (:meth:`TOController.offer`) is the next
    step's without solving again (the solve would be the same one, from the same warm start)."""

    state: Any
    goal: np.ndarray
    plan: PlanResult
    memory: tuple


class TOController:
    """CarFlagRun controller that executes the trajectory optimizer's plan (implements
    ``coto_sim.rollout.Controller``). Deterministic: the TO has no distribution to sample.

    Each step: read ``env.car_state()`` and ``env.goal``, solve (warm, or cold at an episode start and,
    by default, when the flag has moved), map the plan to ``[v, delta]`` with :func:`plan_to_action`.
    The per-step info carries the solve statistics; ``episode_info()`` adds the planned-vs-executed path
    errors and the episode's worst solve time.
    """

    def __init__(self, config: Optional[PlannerConfig] = None,
                 optimizer: Optional[TrajectoryOptimizer] = None) -> None:
        if optimizer is not None and config is not None and optimizer.config != config:
            raise ValueError('TOController: config and optimizer.config differ; pass one of them')
        self.optimizer = optimizer if optimizer is not None else TrajectoryOptimizer(config or PlannerConfig())
        self.config = self.optimizer.config
        self.tracking = PathTracking(self.config.horizon_steps)
        self.last_plan: Optional[PlanResult] = None
        self._env: Any = None
        self._goal: Optional[np.ndarray] = None
        self._episode_solve_times: list[float] = []
        self._offered: tuple[PlanAhead, ...] = ()

    def reset(self, env: Any) -> None:
        self._env = env
        self.optimizer.reset()
        self.tracking.start_episode()
        self._goal = None
        self._episode_solve_times = []
        self.last_plan = None
        self._offered = ()

    def plan(self, state: Any, goal: np.ndarray) -> PlanResult:
        """Solve for ``state`` (a CarState) and ``goal``, cold when the goal moved and so configured.

        An offered :class:`PlanAhead` made from exactly this state and goal is returned instead of solving."""
        goal = np.asarray(goal, dtype=float)
        new_goal = self._goal is not None and not np.array_equal(goal, self._goal)
        self._goal = goal.copy()
        offered, self._offered = self._offered, ()
        adopted = None if new_goal else next(
            (ahead for ahead in offered if ahead.state == state and np.array_equal(ahead.goal, goal)), None)
        if adopted is not None:
            self.optimizer.restore_warm_start_memory(adopted.memory)
            plan = adopted.plan
        else:
            plan = self.optimizer.solve(state, goal, cold_start=new_goal and self.config.cold_start_on_new_goal)
        self.last_plan = plan
        return plan

    def plan_ahead(self, state: Any, goal: np.ndarray) -> PlanAhead:
        """The plan the next step would make if the car were in ``state`` with the same goal; the
        controller's own warm start is left exactly as it was (the arbiter's look-ahead)."""
        before = self.optimizer.warm_start_memory()
        try:
            plan = self.optimizer.solve(state, goal)
            return PlanAhead(state, np.array(goal, dtype=float), plan, self.optimizer.warm_start_memory())
        finally:
            self.optimizer.restore_warm_start_memory(before)

    def plan_values(self, states: Sequence[Any], reached: Sequence[bool], goal: np.ndarray) -> list[float]:
        """The look-ahead comparison's values: for each candidate end state, the progress the plan made from there
        promises (:func:`coto_planner.plan_value.lookahead_value`; NaN when that solve failed), and a candidate
        that reached the flag in its step credited the whole horizon at arrival without a plan. Equal states are
        planned once; the plans are offered to the next step (:meth:`offer`), which takes the one made from the
        state the car lands in (the winner's). The warm start is left as it was."""
        config = self.config
        goal = np.asarray(goal, dtype=float)
        value_args = dict(goal_radius_m=config.goal_radius_m, step_s=config.step_s,
                          arrival_credit_mps=config.max_velocity_mps)
        values: list[float] = []
        aheads: list[Optional[PlanAhead]] = []
        for state, arrived in zip(states, reached):
            if arrived:
                values.append(config.max_velocity_mps * config.horizon_s)   # lookahead_value of arriving at t = 0
                aheads.append(None)
                continue
            same = next((a for a in aheads if a is not None and a.state == state), None)
            ahead = same if same is not None else self.plan_ahead(state, goal)
            aheads.append(ahead)
            values.append(math.nan if ahead.plan.degraded else lookahead_value(ahead.plan.path_xy, goal, **value_args))
        self.offer(aheads)
        return values

    def offer(self, aheads: Sequence[Optional[PlanAhead]]) -> None:
        """The next step's plan is the one of ``aheads`` made from the state it starts in (if any; the others are
        dropped): the look-ahead made a plan from each candidate's end state, and the car lands in the winner's."""
        self._offered = tuple(ahead for ahead in aheads if ahead is not None)

    def act(self, env: Any, observation: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        state = env.car_state()
        plan = self.plan(state, env.goal)
        action = plan_to_action(plan, state.steering_angle, self.config)
        self.tracking.record(plan, np.array([state.x, state.y]))
        self._episode_solve_times.append(plan.solve_time_s)
        info = {
            'to_solve_time_s': plan.solve_time_s,
            'to_iterations': plan.iterations,
            'to_attempts': plan.attempts,
            'to_success': plan.success,
            'to_degraded': plan.degraded,
            'to_over_budget': plan.converged and not plan.success,
            'to_cold_start': plan.cold_start,
            'to_cost': plan.cost,
            'to_time_to_goal_s': plan.time_to_goal_s,
        }
        return action, info

    def episode_info(self) -> dict[str, float]:
        """Merged into ``EpisodeResult.info`` by ``run_episodes`` after each episode."""
        if self._env is not None:
            final = self._env.car_state()
            self.tracking.finish_episode(np.array([final.x, final.y]))
        info = self.tracking.episode_summary()
        if self._episode_solve_times:
            info['to_solve_time_max_s'] = float(max(self._episode_solve_times))
        return info

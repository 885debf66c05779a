"""What one solve of the trajectory optimizer returns, and the parts of a solve that need no NLP.

* :class:`PlanResult`: the plan - this step's action, the planned states and inputs, its cost, the solver's
  statistics and whether it is degraded.
* :func:`plan_inputs`: the measured state and goal a solve plans with, checked: a wrong size, NaN or inf, or a pose
  or goal outside the plannable range is a ``ValueError`` (found by fuzzing: far outside it the NLP's numbers
  lose the precision the solver needs); a goal farther than ``MAX_PLANNING_DISTANCE_M`` is pulled in along its
  direction.
* :func:`plan_time_to_goal`: the upper bound on the time to reach the goal following a plan
  (:mod:`coto_planner.time_to_goal`; with the acceleration limit the manoeuvres brake to a stop first).
* :func:`shifted_plan`: the degraded answer of a solve that failed, came too late or was abandoned - the previous
  plan shifted by one step, or, with none, a stop command.

The optimizer (:mod:`coto_planner.trajectory_optimizer`) builds its results with these; the planner node's hard
bound (:mod:`coto_planner.solver_worker`) answers with them when its worker process gives no plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from coto_planner.car_model import CONTROL_SIZE, DELTA, STATE_SIZE, THETA, VELOCITY, X, Y, backward_euler_step_numpy
from coto_planner.config import PlannerConfig
from coto_planner.time_to_goal import plan_arrival_time, stop_under_acceleration_limit, turn_then_straight_time


@dataclass
class PlanResult:
    """What one call of :meth:`TrajectoryOptimizer.solve` returns. SI units throughout."""

    action: np.ndarray
    """[v, delta] for this control step as planned: rear-axle speed of stage 0 [m/s] and the steering
    angle at the end of stage 0 [rad], in CarFlagRun's action layout. The TO controller and the plan
    service command ``to_controller.plan_to_action(plan, ...)``, which also compensates the steering lag."""
    states: np.ndarray
    """Planned states, shape (N+1, 4): rows q_0..q_N = [x, y, theta, delta]; q_0 is the measured state."""
    controls: np.ndarray
    """Planned inputs, shape (N, 2): rows u_0..u_{N-1} = [v, omega]."""
    cost: float
    """Objective value of the plan (terminal cost + input regulariser [+ optional running cost])."""
    solve_time_s: float
    """Wall time of this step's solver call(s) [s], every attempt included (the NLP is never rebuilt)."""
    success: bool
    """The solver converged this time (and within the time budget)."""
    degraded: bool
    """The returned plan is the previous plan shifted by one step (or a stop command if none existed)."""
    iterations: int
    status: str
    """Solver's return status, or why the result is degraded."""
    time_to_goal_s: float
    """Upper bound on the time to reach the goal under the planning model [s] (see ``time_to_goal``)."""
    cold_start: bool
    """This solve started cold (no usable previous solution)."""
    converged: bool = True
    """The solver converged, in time or not: ``converged and not success`` means over the time budget."""
    attempts: int = 1
    """Solver calls this step: 1, or more when a stalled or failed solve was retried from rollouts."""
    abandoned: bool = False
    """No solver answered: the solve ran past its hard bound in a worker process, or no worker was ready
    (``coto_planner.solver_worker``); the plan is the degraded fallback."""
    step_s: float = field(repr=False, default=0.05)

    @property
    def path_xy(self) -> np.ndarray:
        """Planned centre-of-mass positions, shape (N+1, 2)."""
        return self.states[:, :2]



def as_finite_vector(value: Sequence[float], sizes: tuple[int, ...], name: str) -> np.ndarray:
    """``value`` as a flat float vector of one of ``sizes``; ValueError naming ``name`` otherwise (or non-finite)."""
    try:
        array = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name} must be numbers, got {value!r}') from error
    if array.size not in sizes:
        raise ValueError(f'{name} must have {" or ".join(map(str, sizes))} elements, got {array.size}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be finite, got {array.tolist()}')
    return array


def measured_forward_speed(state: Any) -> float | None:
    """Signed speed along the heading [m/s] of a CarState-like object (``forward_speed``, or ``vx``, ``vy``
    and ``yaw`` in the world frame, as the ROS message has them); None for a plain sequence."""
    speed = getattr(state, 'forward_speed', None)
    if speed is None and all(hasattr(state, name) for name in ('vx', 'vy', 'yaw')):
        speed = state.vx * math.cos(state.yaw) + state.vy * math.sin(state.yaw)
    return None if speed is None else float(speed)


#: Positions beyond this [m] are refused: they are no car's odometry, and far outside it the NLP's numbers
#: lose the precision the solver needs (found by fuzzing: x = 1e8 m made fatrop iterate without end).
MAX_COORDINATE_M = 1e6
#: Angles beyond this [rad] are refused for the same reason (odometry yaw is wrapped to [-pi, pi]).
MAX_ANGLE_RAD = 1e3
#: A goal farther than this [m] is planned for as the point this far away in its direction: within a
#: horizon of a few metres the plan is the same, and the terminal cost stays well scaled.
MAX_PLANNING_DISTANCE_M = 1e3


def _check_plannable(q0: np.ndarray, goal: np.ndarray) -> None:
    for name, value in (('x', q0[X]), ('y', q0[Y]), ('goal x', goal[0]), ('goal y', goal[1])):
        if abs(value) > MAX_COORDINATE_M:
            raise ValueError(f'{name} = {value:g} m is outside the plannable range (|value| <= {MAX_COORDINATE_M:g} m)')
    # The steering angle is not checked: a measurement beyond the bound is clamped to what one step can undo.
    for name, value in (('yaw', q0[THETA]),) + ((('goal heading', goal[2]),) if goal.shape[0] == 3 else ()):
        if abs(value) > MAX_ANGLE_RAD:
            raise ValueError(f'{name} = {value:g} rad is outside the plannable range (|value| <= {MAX_ANGLE_RAD:g} rad)')


def _within_planning_distance(q0: np.ndarray, goal: np.ndarray) -> np.ndarray:
    offset = goal[:2] - q0[[X, Y]]
    distance = float(np.hypot(*offset))
    if distance <= MAX_PLANNING_DISTANCE_M:
        return goal
    goal = goal.copy()
    goal[:2] = q0[[X, Y]] + offset * (MAX_PLANNING_DISTANCE_M / distance)
    return goal


def _state_vector(state: Any) -> np.ndarray:
    """[x, y, yaw, steering] from a CarState-like object or a sequence of 4 numbers."""
    if hasattr(state, 'x') and hasattr(state, 'yaw') and hasattr(state, 'steering_angle'):
        state = (state.x, state.y, state.yaw, state.steering_angle)
    return as_finite_vector(state, (STATE_SIZE,), 'state [x, y, yaw, steering]')


def plan_inputs(state: Any, goal: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """The validated ``q0 = [x, y, yaw, steering]`` and goal vector a solve plans with (the goal pulled in
    to ``MAX_PLANNING_DISTANCE_M``). Raises ``ValueError`` for what :meth:`TrajectoryOptimizer.solve`
    refuses: wrong sizes, NaN or inf, a pose or goal outside the plannable range."""
    q0 = _state_vector(state)
    goal_vector = as_finite_vector(goal, (2, 3), 'goal [gx, gy(, heading)]')
    _check_plannable(q0, goal_vector)
    return q0, _within_planning_distance(q0, goal_vector)


def plan_time_to_goal(config: PlannerConfig, states: np.ndarray, goal: Sequence[float],
                      controls: np.ndarray | None = None, speed: float = 0.0) -> float:
    """Upper bound on the time to reach ``goal`` following ``states`` (see ``time_to_goal``).

    With the acceleration limit the manoeuvres start by braking from the plan's last speed (from
    ``controls``) or from the measured ``speed``."""
    c = config
    manoeuvre = dict(wheelbase=c.wheelbase_m, rear_axle_to_com=c.rear_axle_to_com_m,
                     max_velocity=c.max_velocity_mps, max_steering=c.max_steering_rad,
                     max_steering_rate=c.max_steering_rate_radps, goal_radius=c.goal_radius_m)
    goal_xy = (float(goal[0]), float(goal[1]))
    arrival = plan_arrival_time(states, goal_xy, c.step_s, c.goal_radius_m)
    if arrival is not None:
        return arrival
    if not c.acceleration_limited:
        after_plan = c.horizon_s + turn_then_straight_time(states[-1], goal_xy, **manoeuvre)
        from_now = turn_then_straight_time(states[0], goal_xy, **manoeuvre)
        return min(after_plan, from_now)
    braking = dict(max_acceleration=c.max_acceleration_mps2, step_s=c.step_s, wheelbase=c.wheelbase_m,
                   rear_axle_to_com=c.rear_axle_to_com_m)
    last_speed = float(controls[-1, VELOCITY]) if controls is not None else 0.0
    bounds = []
    for start, start_speed, offset in ((states[-1], last_speed, c.horizon_s), (states[0], speed, 0.0)):
        at_rest, stopping = stop_under_acceleration_limit(start, start_speed, **braking)
        bounds.append(offset + stopping + turn_then_straight_time(
            at_rest, goal_xy, max_acceleration=c.max_acceleration_mps2, **manoeuvre))
    return min(bounds)


def shifted_plan(config: PlannerConfig, previous: PlanResult | None, q0: np.ndarray, goal: np.ndarray, *,
                 solve_time: float, iterations: int, reason: str, cold_start: bool, converged: bool,
                 attempts: int, speed: float = 0.0, abandoned: bool = False) -> PlanResult:
    """The degraded answer: ``previous`` shifted by one step; with no previous plan, a stop command."""
    c = config
    if previous is not None:
        states = np.vstack([previous.states[1:], backward_euler_step_numpy(
            previous.states[-1], previous.controls[-1], c.step_s, c.wheelbase_m, c.rear_axle_to_com_m)])
        controls = np.vstack([previous.controls[1:], previous.controls[-1:]])
        action = np.array([controls[0, VELOCITY], states[1, DELTA]])
        status = f'{reason}; previous plan shifted by one step'
    else:
        # Nothing to fall back on: stand still, keep the steering (the safe command for a car).
        states = np.tile(q0, (c.horizon_steps + 1, 1))
        controls = np.zeros((c.horizon_steps, CONTROL_SIZE))
        action = np.array([0.0, float(np.clip(q0[DELTA], -c.max_steering_rad, c.max_steering_rad))])
        status = f'{reason}; no previous plan, stopping'
    cost = float(c.weight_x * (states[-1, X] - goal[0]) ** 2 + c.weight_y * (states[-1, Y] - goal[1]) ** 2)
    return PlanResult(action=action, states=states, controls=controls, cost=cost, solve_time_s=solve_time,
                      success=False, degraded=True, iterations=iterations, status=status,
                      time_to_goal_s=plan_time_to_goal(c, states, goal, controls, speed), cold_start=cold_start,
                      converged=converged, attempts=attempts, step_s=c.step_s, abandoned=abandoned)

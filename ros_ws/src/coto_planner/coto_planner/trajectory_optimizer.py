"""The trajectory optimizer of CoTO-PPO: a parametric, warm-started direct-collocation NLP.

Problem (paper section IV, SPEC section 2), for measured state ``q0`` and goal ``g``::

    minimise    alpha (x_N - g_x)^2 + beta (y_N - g_y)^2 + gamma (theta_N - g_theta)^2
                + sum_k  r_v v_k^2 + r_w omega_k^2
    over        q_0..q_N (q = [x, y, theta, delta]),  u_0..u_{N-1} (u = [v, omega])
    subject to  q_0 = q0                                   (initial state pinned)
                q_{k+1} = q_k + h f(q_{k+1}, u_k)           (backward-Euler collocation, no slip/no skid)
                |v_k| <= v_max, |omega_k| <= omega_max, |delta_k| <= delta_max (k >= 1)

The NLP is built ONCE with ``q0`` and ``g`` as parameters; each control step only re-solves it. The
decision vector is stage-ordered ``[q_0, u_0, q_1, u_1, ..., q_N]`` and each collocation constraint is
written in its explicit form ``q_{k+1} - F(q_k, u_k) = 0`` (see ``car_model``), which is exactly the
layout fatrop's Riccati-based linear algebra needs (its structure is given to it, not guessed). IPOPT
solves the identical NLP.

Warm start: after a solve, the solution is shifted by one stage (stage k+1 becomes stage k, the last
stage is extrapolated with the last input held) for primal variables, constraint multipliers and bound
multipliers, and the next solve starts from it with warm-start options (small initial barrier, small
bound push). IPOPT uses all of it (measured on one warm step: 6 iterations with the shifted multipliers,
9 with zero ones). CasADi's fatrop interface reads the primal initial guess only (its
``get_initial_xk/uk`` callbacks; fatrop initialises the multipliers itself), so for fatrop the dual part
is passed but has no effect - measured: bit-identical iterates with shifted, zero or random multipliers.

Cold starts (episode start, ``reset()``, and by default a new flag in the TO controller) begin from
standing still at the measured state with the cold options (solver-default barrier and bound push).
Standstill is a stationary point of the terminal cost when the goal is abeam, and a warm start can stay
in such a saddle or a poor local minimum (measured: the car creeping at 0.1 m/s, 1.9 m beside a flag).
So a solve whose plan closes less than half of the distance the horizon could close, or that fails, is
retried cold from the best ``escape_attempts`` constant-input rollouts (full speed forward/reverse x
steering full left/straight/right, ranked by how close they end to the goal), keeping the cheapest plan.

A solve that fails, or finishes later than ``time_budget_s``, does not leave the caller without an
action: the previous plan shifted by one step is returned, flagged ``degraded``. The late or failed
solution is not used for the action; a converged-but-late one still seeds the next warm start.

The cost is the paper's. ``stage_distance_weight > 0`` adds a running cost on the squared distance
(not in the paper, off by default); measured on 50 CarFlagRun evaluation episodes it raises the TO-only
return from 13.1 to 18.7 (weight 1), because the terminal-only cost plans a reachable goal for the end of
the horizon, so the car approaches every flag at a speed that decays with the remaining distance.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import casadi as ca
import numpy as np

from coto_planner.car_model import (CONTROL_SIZE, DELTA, STATE_SIZE, STEERING_RATE, THETA, VELOCITY, X, Y,
                                    backward_euler_step, backward_euler_step_numpy)
from coto_planner.config import PlannerConfig
from coto_planner.time_to_goal import plan_arrival_time, turn_then_straight_time

STAGE_SIZE = STATE_SIZE + CONTROL_SIZE
GOAL_SIZE = 3  # [g_x, g_y, g_theta]; g_theta only matters when weight_heading > 0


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
    step_s: float = field(repr=False, default=0.05)

    @property
    def path_xy(self) -> np.ndarray:
        """Planned centre-of-mass positions, shape (N+1, 2)."""
        return self.states[:, :2]


@dataclass
class _Attempt:
    """One solver call's outcome."""

    ok: bool
    primal: np.ndarray
    constraint_duals: np.ndarray | None  # None when the solver does not take initial multipliers
    bound_duals: np.ndarray | None
    cost: float
    solve_time_s: float
    iterations: int
    status: str


def _as_finite_vector(value: Sequence[float], sizes: tuple[int, ...], name: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name} must be numbers, got {value!r}') from error
    if array.size not in sizes:
        raise ValueError(f'{name} must have {" or ".join(map(str, sizes))} elements, got {array.size}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be finite, got {array.tolist()}')
    return array


def _state_vector(state: Any) -> np.ndarray:
    """[x, y, yaw, steering] from a CarState-like object or a sequence of 4 numbers."""
    if hasattr(state, 'x') and hasattr(state, 'yaw') and hasattr(state, 'steering_angle'):
        state = (state.x, state.y, state.yaw, state.steering_angle)
    return _as_finite_vector(state, (STATE_SIZE,), 'state [x, y, yaw, steering]')


class TrajectoryOptimizer:
    """Kinematic-bicycle trajectory optimizer, built once, solved every control step::

        optimizer = TrajectoryOptimizer(PlannerConfig())      # builds the NLP and its solvers (~40 ms)
        plan = optimizer.solve([x, y, yaw, steering], [gx, gy])  # ~0.6 ms warm with fatrop
        plan.action, plan.states, plan.time_to_goal_s
        optimizer.reset()                                     # next solve starts cold
    """

    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.config = config if config is not None else PlannerConfig()
        self.config.validate()
        self._layout()
        self._nlp = self._build_nlp()
        self._cold_solver = self._make_solver(warm=False)
        self._warm_solver = self._make_solver(warm=True) if self.config.warm_start else None
        # fatrop ignores initial multipliers (see the module doc), so only IPOPT gets them shifted.
        self._warm_starts_duals = self.config.solver == 'ipopt'
        self._lbw, self._ubw = self._variable_bounds()
        self._lbg = np.zeros(self._constraint_count)
        self._ubg = np.zeros(self._constraint_count)
        self.reset()

    # ------------------------------------------------------------------ layout and NLP construction
    def _layout(self) -> None:
        n = self.config.horizon_steps
        self._variable_count = STAGE_SIZE * n + STATE_SIZE
        self._state_index = np.array([[STAGE_SIZE * k + i for i in range(STATE_SIZE)] for k in range(n + 1)])
        self._control_index = np.array([[STAGE_SIZE * k + STATE_SIZE + i for i in range(CONTROL_SIZE)]
                                        for k in range(n)])
        # Constraint rows, stage-ordered as fatrop needs them: stage 0 = [dynamics_0 (4), pin (4)],
        # stage k >= 1 = [dynamics_k (4)]. The pin q_0 - q0 = 0 is stage 0's path constraint.
        self._dynamics_rows = np.array([[STATE_SIZE * k + (STATE_SIZE if k > 0 else 0) + i
                                         for i in range(STATE_SIZE)] for k in range(n)])
        self._pin_rows = np.arange(STATE_SIZE, 2 * STATE_SIZE)
        self._constraint_count = STATE_SIZE * n + STATE_SIZE

    def _build_nlp(self) -> dict[str, ca.SX]:
        """The NLP in CasADi's dict form, variables and constraints stage-ordered (see module doc)."""
        c = self.config
        n = c.horizon_steps
        w = ca.SX.sym('w', self._variable_count)
        p = ca.SX.sym('p', STATE_SIZE + GOAL_SIZE)
        initial_state, goal = p[:STATE_SIZE], p[STATE_SIZE:]
        states = [w[self._state_index[k].tolist()] for k in range(n + 1)]
        controls = [w[self._control_index[k].tolist()] for k in range(n)]
        constraints = []
        regulariser = 0
        for k in range(n):
            q_next = backward_euler_step(states[k], controls[k], c.step_s, c.wheelbase_m, c.rear_axle_to_com_m)
            constraints.append(states[k + 1] - q_next)  # fatrop's gap-closing form: x_{k+1} - F(x_k, u_k)
            if k == 0:
                constraints.append(states[0] - initial_state)
            regulariser += (c.velocity_regularisation * controls[k][VELOCITY] ** 2
                            + c.steering_rate_regularisation * controls[k][STEERING_RATE] ** 2)
        terminal = states[n]
        cost = (c.weight_x * (terminal[X] - goal[0]) ** 2 + c.weight_y * (terminal[Y] - goal[1]) ** 2
                + c.weight_heading * (terminal[THETA] - goal[2]) ** 2 + regulariser)
        if c.stage_distance_weight > 0:
            # Optional running cost (not in the paper): the time integral of the squared distance, which
            # rewards arriving early instead of exactly at the end of the horizon.
            cost += c.stage_distance_weight * c.step_s * sum(
                (states[k][X] - goal[0]) ** 2 + (states[k][Y] - goal[1]) ** 2 for k in range(1, n + 1))
        return {'x': w, 'p': p, 'f': cost, 'g': ca.vertcat(*constraints)}

    def _solver_options(self, warm: bool) -> dict[str, Any]:
        c = self.config
        max_iterations = c.max_iterations_warm if warm else c.max_iterations_cold
        barrier = c.barrier_init_warm if warm else c.barrier_init_cold
        common: dict[str, Any] = {'print_time': False, 'error_on_fail': False}
        if c.solver == 'fatrop':
            n = c.horizon_steps
            fatrop = {'print_level': 0, 'max_iter': max_iterations, 'tolerance': c.tolerance,
                      'constr_viol_tol': c.tolerance, 'mu_init': barrier}
            if warm:
                fatrop.update({'bound_push': c.bound_push_warm, 'bound_frac': c.bound_push_warm})
            return {**common, 'expand': True, 'structure_detection': 'manual', 'N': n,
                    'nx': [STATE_SIZE] * (n + 1), 'nu': [CONTROL_SIZE] * n + [0],
                    'ng': [STATE_SIZE] + [0] * n, 'fatrop': fatrop}
        ipopt: dict[str, Any] = {
            'print_level': 0, 'sb': 'yes', 'max_iter': max_iterations, 'tol': c.tolerance,
            # IPOPT's default allows 1e-4 of unscaled violation; the collocation must hold as tightly as the KKT.
            'constr_viol_tol': c.tolerance, 'mu_init': barrier,
            # Stop by itself at the budget instead of being discarded late (IPOPT can; fatrop cannot).
            'max_wall_time': c.time_budget_s,
        }
        if warm:
            ipopt.update({'warm_start_init_point': 'yes', 'mu_strategy': 'monotone',
                          'warm_start_bound_push': c.bound_push_warm,
                          'warm_start_bound_frac': c.bound_push_warm,
                          'warm_start_slack_bound_push': c.bound_push_warm,
                          'warm_start_slack_bound_frac': c.bound_push_warm,
                          'warm_start_mult_bound_push': c.bound_push_warm})
        return {**common, 'ipopt': ipopt}

    def _make_solver(self, warm: bool) -> ca.Function:
        name = f'coto_to_{self.config.solver}_{"warm" if warm else "cold"}'
        return ca.nlpsol(name, self.config.solver, self._nlp, self._solver_options(warm))

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        lbw = np.full(self._variable_count, -np.inf)
        ubw = np.full(self._variable_count, np.inf)
        # q_0 is free here: the pin constraint fixes it, and a measured steering slightly past the limit
        # (actuator overshoot) must not make the problem infeasible.
        for k in range(1, c.horizon_steps + 1):
            lbw[self._state_index[k][DELTA]] = -c.max_steering_rad
            ubw[self._state_index[k][DELTA]] = c.max_steering_rad
        lbw[self._control_index[:, VELOCITY]] = -c.max_velocity_mps
        ubw[self._control_index[:, VELOCITY]] = c.max_velocity_mps
        lbw[self._control_index[:, STEERING_RATE]] = -c.max_steering_rate_radps
        ubw[self._control_index[:, STEERING_RATE]] = c.max_steering_rate_radps
        return lbw, ubw

    # ------------------------------------------------------------------ public API
    def reset(self) -> None:
        """Forget the previous solution: the next solve starts cold (new episode, teleported car)."""
        self._previous: PlanResult | None = None
        self._warm_primal: np.ndarray | None = None
        self._warm_constraint_duals: np.ndarray | None = None
        self._warm_bound_duals: np.ndarray | None = None

    @property
    def has_warm_start(self) -> bool:
        return self._warm_primal is not None and self._warm_solver is not None

    @property
    def previous_plan(self) -> PlanResult | None:
        return self._previous

    def solve(self, state: Any, goal: Sequence[float], *, cold_start: bool = False) -> PlanResult:
        """Plan from ``state`` ([x, y, yaw, steering] or a CarState) to ``goal`` ([gx, gy] or
        [gx, gy, g_theta]). Never raises for solver trouble: see :class:`PlanResult.degraded`.

        Raises ``ValueError`` for malformed input (wrong size, NaN or inf).
        """
        c = self.config
        q0 = _state_vector(state)
        goal_vector = _as_finite_vector(goal, (2, 3), 'goal [gx, gy(, heading)]')
        if cold_start:
            self.reset()
        # The steering bound holds from stage 1 on; a stage-0 steering beyond what one step of maximum
        # steering rate can bring back would make the NLP infeasible, so clamp the measurement there.
        reachable = c.max_steering_rad + c.step_s * c.max_steering_rate_radps
        q0[DELTA] = float(np.clip(q0[DELTA], -reachable, reachable))
        goal_heading = goal_vector[2] if goal_vector.size == 3 else q0[THETA]
        # Squared heading error needs the goal heading on the branch nearest to the current yaw.
        goal_heading = q0[THETA] + math.remainder(goal_heading - q0[THETA], 2.0 * math.pi)
        parameters = np.concatenate([q0, [goal_vector[0], goal_vector[1], goal_heading]])

        warm = self.has_warm_start
        if warm:
            initial_guess = self._warm_primal.copy()
            # Yaw is measured in [-pi, pi]; keep the guess on the branch of the measurement so a wrap
            # between two steps does not look like a 2*pi jump to the solver.
            theta_columns = self._state_index[:, THETA]
            offset = 2.0 * math.pi * round((q0[THETA] - initial_guess[theta_columns[0]]) / (2.0 * math.pi))
            initial_guess[theta_columns] += offset
            initial_guess[self._state_index[0]] = q0
            guess = {'x0': initial_guess}
            if self._warm_starts_duals:
                guess.update(lam_g0=self._warm_constraint_duals, lam_x0=self._warm_bound_duals)
            best = self._attempt(self._warm_solver, parameters, guess)
        else:
            # Cold: standing still at the measured state. Measured on recorded CarFlagRun states, this
            # converges in fewer iterations (median 6 vs 17) to plans no worse on average than starting
            # from the closest constant-input rollout; the rollouts serve as escape starts below.
            best = self._attempt(self._cold_solver, parameters, {'x0': self._standstill_guess(q0)})
        solve_time, iterations, attempts = best.solve_time_s, best.iterations, 1
        # A failed solve, or a plan that gives up most of the progress the horizon allows (a saddle or
        # poor local minimum: e.g. creeping with the goal abeam), is retried cold from other rollouts.
        if c.escape_attempts > 0 and (not best.ok or self._stalled(q0, goal_vector, best.primal)):
            for guess in self._rollout_guesses(q0, goal_vector)[:c.escape_attempts]:
                candidate = self._attempt(self._cold_solver, parameters, {'x0': guess})
                solve_time += candidate.solve_time_s
                iterations += max(candidate.iterations, 0)
                attempts += 1
                if candidate.ok and (not best.ok or candidate.cost < best.cost):
                    best = candidate
        status = best.status if attempts == 1 else f'{best.status} (best of {attempts} starts)'

        if best.ok:
            # Even a late solution is a good guess for the next step.
            self._store_warm_start(best.primal, best.constraint_duals, best.bound_duals)
        else:
            # A failed solve's iterate is no better guess than the shifted previous plan.
            self._shift_warm_start_in_place()
            return self._degraded(q0, goal_vector, solve_time, iterations, f'solver failed: {status}',
                                  cold_start=not warm, converged=False, attempts=attempts)
        if solve_time > c.time_budget_s:
            return self._degraded(q0, goal_vector, solve_time, iterations,
                                  f'over time budget ({solve_time * 1e3:.2f} ms > {c.time_budget_s * 1e3:.2f} ms)',
                                  cold_start=not warm, converged=True, attempts=attempts)

        states = best.primal[self._state_index]
        controls = best.primal[self._control_index]
        result = PlanResult(
            action=np.array([controls[0, VELOCITY], states[1, DELTA]]),
            states=states, controls=controls, cost=best.cost, solve_time_s=solve_time,
            success=True, degraded=False, iterations=iterations, status=status,
            time_to_goal_s=self.time_to_goal(states, goal_vector), cold_start=not warm, attempts=attempts,
            step_s=c.step_s)
        self._previous = result
        return result

    def _attempt(self, solver: ca.Function, parameters: np.ndarray, guess: dict[str, Any]) -> '_Attempt':
        """One solver call, timed; converged and finite is ``ok``."""
        start = time.perf_counter()
        solution = solver(p=parameters, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg, **guess)
        elapsed = time.perf_counter() - start
        stats = solver.stats()
        primal = np.asarray(solution['x']).reshape(-1)
        cost = float(solution['f'])
        ok = bool(stats.get('success', False)) and bool(np.all(np.isfinite(primal))) and math.isfinite(cost)
        duals = self._warm_starts_duals
        return _Attempt(ok=ok, primal=primal, cost=cost, solve_time_s=elapsed,
                        constraint_duals=np.asarray(solution['lam_g']).reshape(-1) if duals else None,
                        bound_duals=np.asarray(solution['lam_x']).reshape(-1) if duals else None,
                        iterations=int(stats.get('iter_count', -1)), status=str(stats.get('return_status', 'unknown')))

    def _standstill_guess(self, q0: np.ndarray) -> np.ndarray:
        """Every state at the measured one, inputs zero: feasible (with the steering clamped to its bound)."""
        guess = np.zeros(self._variable_count)
        guess[self._state_index] = q0
        guess[self._state_index[1:, DELTA]] = np.clip(q0[DELTA], -self.config.max_steering_rad,
                                                      self.config.max_steering_rad)
        return guess

    def _stalled(self, q0: np.ndarray, goal: np.ndarray, primal: np.ndarray) -> bool:
        """The plan closes less than ``stall_progress_ratio`` of the distance the horizon could close."""
        c = self.config
        distance = math.hypot(goal[0] - q0[X], goal[1] - q0[Y])
        possible = min(distance - c.goal_radius_m, c.max_velocity_mps * c.horizon_s)
        if possible <= 0.0:
            return False
        terminal = primal[self._state_index[-1]]
        progress = distance - math.hypot(goal[0] - terminal[X], goal[1] - terminal[Y])
        return progress < c.stall_progress_ratio * possible

    def _rollout_guesses(self, q0: np.ndarray, goal: np.ndarray) -> list[np.ndarray]:
        """Primal guesses from the model driven with constant inputs: full speed forward or reverse, the
        wheels steered (at the rate limit) to full left, straight or full right. Feasible by construction;
        sorted by how close each ends to the goal."""
        c = self.config
        n, h = c.horizon_steps, c.step_s
        velocities = np.repeat([c.max_velocity_mps, -c.max_velocity_mps], 3)
        targets = np.tile([c.max_steering_rad, 0.0, -c.max_steering_rad], 2)
        count = velocities.size
        states = np.zeros((count, n + 1, STATE_SIZE))
        controls = np.zeros((count, n, CONTROL_SIZE))
        states[:, 0] = q0
        a = c.rear_axle_to_com_m
        for k in range(n):
            q = states[:, k]
            omega = np.clip((targets - q[:, DELTA]) / h, -c.max_steering_rate_radps, c.max_steering_rate_radps)
            delta = np.clip(q[:, DELTA] + h * omega, -c.max_steering_rad, c.max_steering_rad)
            omega = (delta - q[:, DELTA]) / h
            theta_dot = velocities * np.tan(delta) / c.wheelbase_m
            theta = q[:, THETA] + h * theta_dot
            states[:, k + 1, X] = q[:, X] + h * (velocities * np.cos(theta) - a * theta_dot * np.sin(theta))
            states[:, k + 1, Y] = q[:, Y] + h * (velocities * np.sin(theta) + a * theta_dot * np.cos(theta))
            states[:, k + 1, THETA] = theta
            states[:, k + 1, DELTA] = delta
            controls[:, k, VELOCITY] = velocities
            controls[:, k, STEERING_RATE] = omega
        miss = np.hypot(states[:, -1, X] - goal[0], states[:, -1, Y] - goal[1])
        guesses = []
        for index in np.argsort(miss, kind='stable'):
            guess = np.zeros(self._variable_count)
            guess[self._state_index] = states[index]
            guess[self._control_index] = controls[index]
            guesses.append(guess)
        return guesses

    # ------------------------------------------------------------------ helpers
    def time_to_goal(self, states: np.ndarray, goal: Sequence[float]) -> float:
        """Upper bound on the time to reach ``goal`` following ``states`` (see ``time_to_goal``)."""
        c = self.config
        manoeuvre = dict(wheelbase=c.wheelbase_m, rear_axle_to_com=c.rear_axle_to_com_m,
                         max_velocity=c.max_velocity_mps, max_steering=c.max_steering_rad,
                         max_steering_rate=c.max_steering_rate_radps, goal_radius=c.goal_radius_m)
        goal_xy = (float(goal[0]), float(goal[1]))
        arrival = plan_arrival_time(states, goal_xy, c.step_s, c.goal_radius_m)
        if arrival is not None:
            return arrival
        after_plan = c.horizon_s + turn_then_straight_time(states[-1], goal_xy, **manoeuvre)
        from_now = turn_then_straight_time(states[0], goal_xy, **manoeuvre)
        return min(after_plan, from_now)

    def _shift_stages(self, vector: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Move the blocks ``rows[k+1] -> rows[k]``; the last block keeps its value."""
        shifted = vector.copy()
        shifted[rows[:-1].reshape(-1)] = vector[rows[1:].reshape(-1)]
        return shifted

    def _shift_primal(self, primal: np.ndarray) -> np.ndarray:
        c = self.config
        shifted = self._shift_stages(primal, self._state_index)
        shifted = self._shift_stages(shifted, self._control_index)
        # New last state: the old last state advanced by the last input, held.
        last_state = primal[self._state_index[-1]]
        last_control = primal[self._control_index[-1]]
        shifted[self._state_index[-1]] = backward_euler_step_numpy(
            last_state, last_control, c.step_s, c.wheelbase_m, c.rear_axle_to_com_m)
        return shifted

    def _store_warm_start(self, primal: np.ndarray, constraint_duals: np.ndarray | None,
                          bound_duals: np.ndarray | None) -> None:
        self._warm_primal = self._shift_primal(primal)
        if constraint_duals is None or bound_duals is None:
            return
        shifted_duals = self._shift_stages(constraint_duals, self._dynamics_rows)
        # The pin's multiplier equals the costate of q_0, i.e. the old dynamics_0 multiplier after shift.
        shifted_duals[self._pin_rows] = constraint_duals[self._dynamics_rows[0]]
        self._warm_constraint_duals = shifted_duals
        bounds = self._shift_stages(bound_duals, self._state_index)
        self._warm_bound_duals = self._shift_stages(bounds, self._control_index)

    def _shift_warm_start_in_place(self) -> None:
        if self._warm_primal is not None:
            self._warm_primal = self._shift_primal(self._warm_primal)
        if self._warm_constraint_duals is not None and self._warm_bound_duals is not None:
            self._warm_constraint_duals = self._shift_stages(self._warm_constraint_duals, self._dynamics_rows)
            bounds = self._shift_stages(self._warm_bound_duals, self._state_index)
            self._warm_bound_duals = self._shift_stages(bounds, self._control_index)

    def _degraded(self, q0: np.ndarray, goal: np.ndarray, solve_time: float, iterations: int,
                  reason: str, cold_start: bool, converged: bool, attempts: int) -> PlanResult:
        """The previous plan shifted by one step; with no previous plan, a stop command."""
        c = self.config
        previous = self._previous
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
        result = PlanResult(action=action, states=states, controls=controls, cost=cost, solve_time_s=solve_time,
                            success=False, degraded=True, iterations=iterations, status=status,
                            time_to_goal_s=self.time_to_goal(states, goal), cold_start=cold_start,
                            converged=converged, attempts=attempts, step_s=c.step_s)
        self._previous = result
        return result

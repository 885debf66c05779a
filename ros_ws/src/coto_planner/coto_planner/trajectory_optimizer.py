"""The trajectory optimizer of CoTO-PPO: a parametric, warm-started direct-collocation NLP.

Problem (paper section IV, design.md §2), for measured state ``q0`` and goal ``g``::

    minimise    alpha (x_N - g_x)^2 + beta (y_N - g_y)^2 + gamma (theta_N - g_theta)^2
                + sum_k  r_v v_k^2 + r_w omega_k^2
    over        q_0..q_N (q = [x, y, theta, delta]),  u_0..u_{N-1} (u = [v, omega])
    subject to  q_0 = q0                                   (initial state pinned)
                q_{k+1} = q_k + h f(q_{k+1}, u_k)           (backward-Euler collocation, no slip/no skid)
                |v_k| <= v_max, |omega_k| <= omega_max, |delta_k| <= delta_max (k >= 1)
    optional    |v_0 - v_meas| <= a_max h, |v_{k+1} - v_k| <= a_max h   (max_acceleration_mps2 > 0)

The NLP is built ONCE with ``q0`` and ``g`` as parameters; each control step only re-solves it. The
decision vector is stage-ordered ``[q_0, u_0, q_1, u_1, ..., q_N]`` and each collocation constraint is
written in its explicit form ``q_{k+1} - F(q_k, u_k) = 0`` (see ``car_model``), which is exactly the
layout fatrop's Riccati-based linear algebra needs (its structure is given to it, not guessed). IPOPT
solves the identical NLP.

Acceleration limit (optional, off by default; not in design.md §2's list of bounds): the kinematic model
changes speed instantly, so without it the plan ignores that the car is already moving forwards or
backwards, and nearly-equal forward and reverse plans can swap from one step to the next when the state
is perturbed. With ``max_acceleration_mps2 = a_max > 0`` the measured signed forward speed ``v_meas``
(from the CarState) becomes a parameter and the planned speed changes by at most ``a_max*h`` per stage.
Since ``v_{k+1} - v_k`` couples two stages, which fatrop's stage-wise path constraints cannot, each stage
carries the previous speed as a fifth state ``s_k`` (``s_0 = v_meas`` pinned, ``s_{k+1} = v_k`` in the
gap-closing dynamics) and bounds ``v_k - s_k`` within stage k: the problem keeps its OCP structure (nx = 5,
one extra path constraint per stage) and the warm start shifts ``s`` with the rest. Off, the NLP is
exactly the one above (bit-identical solutions). Cold guesses and escape rollouts then ramp the speed
from ``v_meas`` at ``a_max``, and the time-to-goal manoeuvres brake to a stop first. What it does to the
TO-only and CoTO returns (bench/planner_coto_study.py) is tabled in ``coto_planner.to_controller``.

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

A warm start is only a guess for a car near where the previous plan left it: when the measured position
is more than ``warm_start_max_offset_m`` from the warm start's first stage (a teleported car, a request
for another car, a hostile client), the solve starts cold, as after ``reset()``. A shifted plan a
megametre away is no guess, and from such a start fatrop can iterate without end (found by fuzzing: a
warm plan from the ``reset(seed=1)`` state, then the same state at x = 1e6 m; cold solves of the same
state converge). Ordinary steps move the car by centimetres, far below the offset, so their solves are
untouched.

Hard bound: IPOPT stops itself at ``time_budget_s`` (``max_wall_time``, restoration phase included).
fatrop has no wall-time option, and its iteration limit does not bound every loop: the inertia
correction inside one iteration (``IpSearchDirImpl::compute_search_dir``) retries with a growing
regularisation until the linear solve succeeds, with no cap, which is where the hang above spun. A solve
is C code that returns to the interpreter only when it ends: no signal handler runs meanwhile (Python's
run in the main thread, between bytecodes), and no other thread can stop it. Callers that must answer
whatever the input (the planner node) run it in a worker process that is abandoned and replaced past
``solve_timeout_s`` (:mod:`coto_planner.solver_worker`).

The cost is the paper's. ``stage_distance_weight > 0`` adds a running cost on the squared distance
(not in the paper, off by default); measured on 50 CarFlagRun evaluation episodes it raises the TO-only
return from 13.1 to 18.7 (weight 1), because the terminal-only cost plans a reachable goal for the end of
the horizon, so the car approaches every flag at a speed that decays with the remaining distance.

This module is the NLP and its solves (:class:`TrajectoryOptimizer`). What a solve returns (:class:`PlanResult`),
the checks of its inputs (:func:`plan_inputs`), the time-to-goal bound of a plan and the degraded answer
(:func:`shifted_plan`) need no NLP: they are :mod:`coto_planner.plan_result`, re-exported here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Sequence

import casadi as ca
import numpy as np

from coto_planner.car_model import (CONTROL_SIZE, DELTA, STATE_SIZE, STEERING_RATE, THETA, VELOCITY, X, Y,
                                    backward_euler_step, backward_euler_step_numpy)
from coto_planner.config import PlannerConfig
# Re-exported: the plan and its checks have always been importable from here (tests, the node, solver_worker).
from coto_planner.plan_result import (MAX_ANGLE_RAD, MAX_COORDINATE_M, MAX_PLANNING_DISTANCE_M,  # noqa: F401
                                      PlanResult, as_finite_vector, measured_forward_speed, plan_inputs,
                                      plan_time_to_goal, shifted_plan)

STAGE_SIZE = STATE_SIZE + CONTROL_SIZE  # variables per stage without the acceleration limit (+1 with it)
GOAL_SIZE = 3  # [g_x, g_y, g_theta]; g_theta only matters when weight_heading > 0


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


class TrajectoryOptimizer:
    """Kinematic-bicycle trajectory optimizer, built once, solved every control step::

        optimizer = TrajectoryOptimizer(PlannerConfig())      # builds the NLP and its solvers: once
        plan = optimizer.solve([x, y, yaw, steering], [gx, gy])  # each step; warm-started (bench/planner.py)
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
        if self._limited:
            self._lbg[self._acceleration_rows] = -self.config.max_acceleration_mps2 * self.config.step_s
            self._ubg[self._acceleration_rows] = self.config.max_acceleration_mps2 * self.config.step_s
        self.reset()

    # ------------------------------------------------------------------ layout and NLP construction
    def _layout(self) -> None:
        """Indices of the stage-ordered variables and constraints.

        Variables: stage k = [q_k (4), s_k (1, acceleration limit only), u_k (2)], then q_N (, s_N). The
        acceleration limit couples u_k and u_{k+1}, which no stage-wise (fatrop) constraint may do, so it
        carries the previous speed as a state ``s_k = v_{k-1}`` (``s_0`` = the measured speed) and bounds
        ``v_k - s_k`` within stage k.
        Constraints, stage k < N: [dynamics_k (nx), pin (nx, k = 0 only), acceleration_k (1, if limited)];
        the dynamics rows close the gap to stage k+1, the rest are stage k's path constraints.
        """
        n = self.config.horizon_steps
        self._limited = self.config.acceleration_limited
        nx = STATE_SIZE + (1 if self._limited else 0)
        stage = nx + CONTROL_SIZE
        self._nx = nx
        self._variable_count = stage * n + nx
        self._state_index = np.array([[stage * k + i for i in range(STATE_SIZE)] for k in range(n + 1)])
        # Every state of a stage: the four of q_k and, with the acceleration limit, s_k (index STATE_SIZE).
        self._stage_state_index = np.array([[stage * k + i for i in range(nx)] for k in range(n + 1)])
        self._previous_speed_index = (self._stage_state_index[:, STATE_SIZE] if self._limited
                                      else np.zeros(0, dtype=int))
        self._control_index = np.array([[stage * k + nx + i for i in range(CONTROL_SIZE)] for k in range(n)])
        dynamics, acceleration = [], []
        row = 0
        for k in range(n):
            dynamics.append(np.arange(row, row + nx))
            row += nx
            if k == 0:
                self._pin_rows = np.arange(row, row + nx)
                row += nx
            if self._limited:
                acceleration.append(row)
                row += 1
        self._dynamics_rows = np.array(dynamics)
        self._acceleration_rows = np.array(acceleration, dtype=int)
        self._constraint_count = row

    def _build_nlp(self) -> dict[str, ca.SX]:
        """The NLP in CasADi's dict form, variables and constraints stage-ordered (see module doc)."""
        c = self.config
        n = c.horizon_steps
        w = ca.SX.sym('w', self._variable_count)
        # p = [q0 (4), goal (3)] (, measured speed with the acceleration limit)
        p = ca.SX.sym('p', STATE_SIZE + GOAL_SIZE + (1 if self._limited else 0))
        initial_state, goal = p[:STATE_SIZE], p[STATE_SIZE:STATE_SIZE + GOAL_SIZE]
        states = [w[self._state_index[k].tolist()] for k in range(n + 1)]
        controls = [w[self._control_index[k].tolist()] for k in range(n)]
        previous_speeds = [w[int(i)] for i in self._previous_speed_index]
        constraints = []
        regulariser = 0
        for k in range(n):
            q_next = backward_euler_step(states[k], controls[k], c.step_s, c.wheelbase_m, c.rear_axle_to_com_m)
            gap = states[k + 1] - q_next  # fatrop's gap-closing form: x_{k+1} - F(x_k, u_k)
            if self._limited:
                gap = ca.vertcat(gap, previous_speeds[k + 1] - controls[k][VELOCITY])
            constraints.append(gap)
            if k == 0:
                pin = states[0] - initial_state
                if self._limited:
                    pin = ca.vertcat(pin, previous_speeds[0] - p[STATE_SIZE + GOAL_SIZE])
                constraints.append(pin)
            if self._limited:
                # v_k - v_{k-1} (v_{-1} = measured speed), bounded to +-a_max*dt by lbg/ubg.
                constraints.append(controls[k][VELOCITY] - previous_speeds[k])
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
            path = 1 if self._limited else 0  # acceleration rows per stage
            return {**common, 'expand': True, 'structure_detection': 'manual', 'N': n,
                    'nx': [self._nx] * (n + 1), 'nu': [CONTROL_SIZE] * n + [0],
                    'ng': [self._nx + path] + [path] * (n - 1) + [0], 'fatrop': fatrop}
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

    def warm_start_memory(self) -> tuple:
        """What the next solve starts from (the previous plan and its shifted solution), as an opaque value
        for :meth:`restore_warm_start_memory`: a caller may solve from a hypothetical state (the arbiter's
        look-ahead from a shadow state) and then put the optimizer back exactly as it was."""
        return (self._previous, self._warm_primal, self._warm_constraint_duals, self._warm_bound_duals)

    def restore_warm_start_memory(self, memory: tuple) -> None:
        """Undo every solve since ``memory = warm_start_memory()`` was taken (the arrays are never mutated
        in place once stored, so keeping references is enough)."""
        self._previous, self._warm_primal, self._warm_constraint_duals, self._warm_bound_duals = memory

    @property
    def has_warm_start(self) -> bool:
        return self._warm_primal is not None and self._warm_solver is not None

    @property
    def previous_plan(self) -> PlanResult | None:
        return self._previous

    def solve(self, state: Any, goal: Sequence[float], *, cold_start: bool = False,
              speed: float | None = None) -> PlanResult:
        """Plan from ``state`` ([x, y, yaw, steering] or a CarState) to ``goal`` ([gx, gy] or
        [gx, gy, g_theta]). Never raises for solver trouble: see :class:`PlanResult.degraded`.

        ``speed`` is the car's signed forward speed [m/s]; by default it is read from a CarState-like
        ``state`` (``forward_speed``, or ``vx``, ``vy``, ``yaw``). Only the acceleration limit uses it.

        Raises ``ValueError`` for malformed input (wrong size, NaN or inf; no speed for an acceleration-
        limited plan).
        """
        c = self.config
        q0, goal_vector = plan_inputs(state, goal)
        measured_speed = 0.0
        if self._limited:
            measured_speed = measured_forward_speed(state) if speed is None else speed
            if measured_speed is None:
                raise ValueError('an acceleration-limited plan (max_acceleration_mps2 > 0) needs the measured '
                                 'speed: pass a CarState or speed=')
            measured_speed = float(as_finite_vector([measured_speed], (1,), 'speed')[0])
            # v_0 must stay within a_max*dt of the measurement and within |v| <= v_max: clamp a measured
            # overspeed (wheel spin, slip) to what one step of braking can bring back, as for the steering.
            reachable_speed = c.max_velocity_mps + c.step_s * c.max_acceleration_mps2
            measured_speed = float(np.clip(measured_speed, -reachable_speed, reachable_speed))
        if cold_start:
            self.reset()
        far_note = ''
        if self._warm_primal is not None:
            offset = float(np.hypot(*(self._warm_primal[self._state_index[0, [X, Y]]] - q0[[X, Y]])))
            if not offset <= c.warm_start_max_offset_m:
                # Not where the previous plan left the car: that plan is neither a guess nor a fallback.
                self.reset()
                far_note = f' (cold: {offset:.3g} m from the warm start)'
        # The steering bound holds from stage 1 on; a stage-0 steering beyond what one step of maximum
        # steering rate can bring back would make the NLP infeasible, so clamp the measurement there.
        reachable = c.max_steering_rad + c.step_s * c.max_steering_rate_radps
        q0[DELTA] = float(np.clip(q0[DELTA], -reachable, reachable))
        goal_heading = goal_vector[2] if goal_vector.size == 3 else q0[THETA]
        # Squared heading error needs the goal heading on the branch nearest to the current yaw.
        goal_heading = q0[THETA] + math.remainder(goal_heading - q0[THETA], 2.0 * math.pi)
        parameters = np.concatenate([q0, [goal_vector[0], goal_vector[1], goal_heading]])
        if self._limited:
            parameters = np.append(parameters, measured_speed)

        warm = self.has_warm_start
        if warm:
            initial_guess = self._warm_primal.copy()
            # Yaw is measured in [-pi, pi]; keep the guess on the branch of the measurement so a wrap
            # between two steps does not look like a 2*pi jump to the solver.
            theta_columns = self._state_index[:, THETA]
            offset = 2.0 * math.pi * round((q0[THETA] - initial_guess[theta_columns[0]]) / (2.0 * math.pi))
            initial_guess[theta_columns] += offset
            initial_guess[self._state_index[0]] = q0
            initial_guess[self._previous_speed_index[:1]] = measured_speed
            guess = {'x0': initial_guess}
            if self._warm_starts_duals:
                guess.update(lam_g0=self._warm_constraint_duals, lam_x0=self._warm_bound_duals)
            best = self._attempt(self._warm_solver, parameters, guess)
        else:
            # Cold: standing still at the measured state. Measured on recorded CarFlagRun states, this
            # converges in fewer iterations (median 6 vs 17) to plans no worse on average than starting
            # from the closest constant-input rollout; the rollouts serve as escape starts below.
            best = self._attempt(self._cold_solver, parameters,
                                 {'x0': self._standstill_guess(q0, measured_speed)})
        solve_time, iterations, attempts = best.solve_time_s, best.iterations, 1
        # A failed solve, or a plan that gives up most of the progress the horizon allows (a saddle or
        # poor local minimum: e.g. creeping with the goal abeam), is retried cold from other rollouts.
        if c.escape_attempts > 0 and (not best.ok or self._stalled(q0, goal_vector, best.primal, measured_speed)):
            for guess in self._rollout_guesses(q0, goal_vector, measured_speed)[:c.escape_attempts]:
                candidate = self._attempt(self._cold_solver, parameters, {'x0': guess})
                solve_time += candidate.solve_time_s
                iterations += max(candidate.iterations, 0)
                attempts += 1
                if candidate.ok and (not best.ok or candidate.cost < best.cost):
                    best = candidate
        status = best.status if attempts == 1 else f'{best.status} (best of {attempts} starts)'
        status += far_note

        if best.ok:
            # Even a late solution is a good guess for the next step.
            self._store_warm_start(best.primal, best.constraint_duals, best.bound_duals)
        else:
            # A failed solve's iterate is no better guess than the shifted previous plan.
            self._shift_warm_start_in_place()
            return self._degraded(q0, goal_vector, solve_time, iterations, f'solver failed: {status}',
                                  cold_start=not warm, converged=False, attempts=attempts, speed=measured_speed)
        if solve_time > c.time_budget_s:
            return self._degraded(q0, goal_vector, solve_time, iterations,
                                  f'over time budget ({solve_time * 1e3:.2f} ms > {c.time_budget_s * 1e3:.2f} ms)'
                                  + far_note,
                                  cold_start=not warm, converged=True, attempts=attempts, speed=measured_speed)

        states = best.primal[self._state_index]
        controls = best.primal[self._control_index]
        result = PlanResult(
            action=np.array([controls[0, VELOCITY], states[1, DELTA]]),
            states=states, controls=controls, cost=best.cost, solve_time_s=solve_time,
            success=True, degraded=False, iterations=iterations, status=status,
            time_to_goal_s=self.time_to_goal(states, goal_vector, controls, measured_speed),
            cold_start=not warm, attempts=attempts,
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

    def _standstill_guess(self, q0: np.ndarray, speed: float = 0.0) -> np.ndarray:
        """Every state at the measured one, inputs zero: feasible (with the steering clamped to its bound).
        With the acceleration limit, braking from the measured ``speed`` to a stop, steering held."""
        if self._limited:
            held = float(np.clip(q0[DELTA], -self.config.max_steering_rad, self.config.max_steering_rad))
            return self._rollouts(q0, speed, np.zeros(1), np.array([held]))[0]
        guess = np.zeros(self._variable_count)
        guess[self._state_index] = q0
        guess[self._state_index[1:, DELTA]] = np.clip(q0[DELTA], -self.config.max_steering_rad,
                                                      self.config.max_steering_rad)
        return guess

    def _reachable_distance(self, speed: float) -> float:
        """Longest path the horizon allows [m]: v_max*N*dt, or with the acceleration limit the speed
        growing from |speed| by a_max*dt per stage up to v_max."""
        c = self.config
        if not self._limited:
            return c.max_velocity_mps * c.horizon_s
        stages = np.arange(1, c.horizon_steps + 1)
        speeds = np.minimum(c.max_velocity_mps, abs(speed) + c.max_acceleration_mps2 * c.step_s * stages)
        return float(c.step_s * speeds.sum())

    def _stalled(self, q0: np.ndarray, goal: np.ndarray, primal: np.ndarray, speed: float = 0.0) -> bool:
        """The plan closes less than ``stall_progress_ratio`` of the distance the horizon could close."""
        c = self.config
        distance = math.hypot(goal[0] - q0[X], goal[1] - q0[Y])
        possible = min(distance - c.goal_radius_m, self._reachable_distance(speed))
        if possible <= 0.0:
            return False
        terminal = primal[self._state_index[-1]]
        progress = distance - math.hypot(goal[0] - terminal[X], goal[1] - terminal[Y])
        return progress < c.stall_progress_ratio * possible

    def _rollout_guesses(self, q0: np.ndarray, goal: np.ndarray, speed: float = 0.0) -> list[np.ndarray]:
        """Primal guesses from the model driven with constant inputs: full speed forward or reverse, the
        wheels steered (at the rate limit) to full left, straight or full right. Feasible by construction
        (with the acceleration limit the speed ramps from the measured one); sorted by how close each
        ends to the goal."""
        c = self.config
        velocities = np.repeat([c.max_velocity_mps, -c.max_velocity_mps], 3)
        targets = np.tile([c.max_steering_rad, 0.0, -c.max_steering_rad], 2)
        guesses = self._rollouts(q0, speed, velocities, targets)
        terminal = np.array([guess[self._state_index[-1]] for guess in guesses])
        miss = np.hypot(terminal[:, X] - goal[0], terminal[:, Y] - goal[1])
        return [guesses[index] for index in np.argsort(miss, kind='stable')]

    def _rollouts(self, q0: np.ndarray, speed: float, velocities: np.ndarray,
                  targets: np.ndarray) -> list[np.ndarray]:
        """One primal vector per (speed target, steering target) pair: the model driven towards both at
        the rate limits (the speed jumps to its target unless acceleration-limited)."""
        c = self.config
        n, h = c.horizon_steps, c.step_s
        count = velocities.size
        states = np.zeros((count, n + 1, STATE_SIZE))
        controls = np.zeros((count, n, CONTROL_SIZE))
        previous_speeds = np.zeros((count, n + 1))
        states[:, 0] = q0
        previous_speeds[:, 0] = speed
        a = c.rear_axle_to_com_m
        for k in range(n):
            q = states[:, k]
            if self._limited:
                change = c.max_acceleration_mps2 * h
                v = np.clip(velocities, previous_speeds[:, k] - change, previous_speeds[:, k] + change)
            else:
                v = velocities
            omega = np.clip((targets - q[:, DELTA]) / h, -c.max_steering_rate_radps, c.max_steering_rate_radps)
            delta = np.clip(q[:, DELTA] + h * omega, -c.max_steering_rad, c.max_steering_rad)
            omega = (delta - q[:, DELTA]) / h
            theta_dot = v * np.tan(delta) / c.wheelbase_m
            theta = q[:, THETA] + h * theta_dot
            states[:, k + 1, X] = q[:, X] + h * (v * np.cos(theta) - a * theta_dot * np.sin(theta))
            states[:, k + 1, Y] = q[:, Y] + h * (v * np.sin(theta) + a * theta_dot * np.cos(theta))
            states[:, k + 1, THETA] = theta
            states[:, k + 1, DELTA] = delta
            controls[:, k, VELOCITY] = v
            controls[:, k, STEERING_RATE] = omega
            previous_speeds[:, k + 1] = v
        guesses = []
        for index in range(count):
            guess = np.zeros(self._variable_count)
            guess[self._state_index] = states[index]
            guess[self._control_index] = controls[index]
            guess[self._previous_speed_index] = previous_speeds[index, :self._previous_speed_index.size]
            guesses.append(guess)
        return guesses

    # ------------------------------------------------------------------ helpers
    def time_to_goal(self, states: np.ndarray, goal: Sequence[float], controls: np.ndarray | None = None,
                     speed: float = 0.0) -> float:
        """Upper bound on the time to reach ``goal`` following ``states`` (see :func:`plan_time_to_goal`)."""
        return plan_time_to_goal(self.config, states, goal, controls, speed)

    def _shift_stages(self, vector: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Move the blocks ``rows[k+1] -> rows[k]``; the last block keeps its value."""
        shifted = vector.copy()
        shifted[rows[:-1].reshape(-1)] = vector[rows[1:].reshape(-1)]
        return shifted

    def _shift_primal(self, primal: np.ndarray) -> np.ndarray:
        c = self.config
        shifted = self._shift_stages(primal, self._stage_state_index)
        shifted = self._shift_stages(shifted, self._control_index)
        # New last state: the old last state advanced by the last input, held (s_N = that input's speed).
        last_state = primal[self._state_index[-1]]
        last_control = primal[self._control_index[-1]]
        shifted[self._state_index[-1]] = backward_euler_step_numpy(
            last_state, last_control, c.step_s, c.wheelbase_m, c.rear_axle_to_com_m)
        shifted[self._previous_speed_index[-1:]] = last_control[VELOCITY]
        return shifted

    def _shift_constraint_duals(self, duals: np.ndarray) -> np.ndarray:
        shifted = self._shift_stages(duals, self._dynamics_rows)
        if self._acceleration_rows.size:
            shifted = self._shift_stages(shifted, self._acceleration_rows[:, None])
        return shifted

    def _shift_bound_duals(self, duals: np.ndarray) -> np.ndarray:
        return self._shift_stages(self._shift_stages(duals, self._stage_state_index), self._control_index)

    def _store_warm_start(self, primal: np.ndarray, constraint_duals: np.ndarray | None,
                          bound_duals: np.ndarray | None) -> None:
        self._warm_primal = self._shift_primal(primal)
        if constraint_duals is None or bound_duals is None:
            return
        shifted_duals = self._shift_constraint_duals(constraint_duals)
        # The pin's multiplier equals the costate of q_0, i.e. the old dynamics_0 multiplier after shift.
        shifted_duals[self._pin_rows] = constraint_duals[self._dynamics_rows[0]]
        self._warm_constraint_duals = shifted_duals
        self._warm_bound_duals = self._shift_bound_duals(bound_duals)

    def _shift_warm_start_in_place(self) -> None:
        if self._warm_primal is not None:
            self._warm_primal = self._shift_primal(self._warm_primal)
        if self._warm_constraint_duals is not None and self._warm_bound_duals is not None:
            self._warm_constraint_duals = self._shift_constraint_duals(self._warm_constraint_duals)
            self._warm_bound_duals = self._shift_bound_duals(self._warm_bound_duals)

    def _degraded(self, q0: np.ndarray, goal: np.ndarray, solve_time: float, iterations: int,
                  reason: str, cold_start: bool, converged: bool, attempts: int, speed: float = 0.0) -> PlanResult:
        """The previous plan shifted by one step; with no previous plan, a stop command."""
        result = shifted_plan(self.config, self._previous, q0, goal, solve_time=solve_time, iterations=iterations,
                              reason=reason, cold_start=cold_start, converged=converged, attempts=attempts,
                              speed=speed)
        self._previous = result
        return result

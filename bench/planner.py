"""Closed-loop solve times of the trajectory optimizer, side by side on one recorded sequence of states.

    .venv/bin/python bench/planner.py [--episodes 3] [--horizon 20]

1. Record: the TO controller (fatrop, default settings) drives CarFlagRun for ``--episodes`` evaluation
   episodes; every control step's car state and goal are recorded, with a mark where the TO controller
   starts cold (episode start, new flag).
2. Replay the same sequence through each approach, in order, cold where marked and warm otherwise:

   * ``naive``: what a first implementation does - build a CasADi Opti problem for the current state and
     goal every step (implicit backward Euler, numbers baked in) and solve it with IPOPT's defaults;
   * ``ipopt_once_warm``: the NLP built once with state and goal as parameters, IPOPT warm-started with
     the shifted primal and dual solution (tuned warm-start options);
   * ``fatrop_once_warm``: the same NLP, stage-ordered with the explicit backward-Euler step, solved by
     fatrop with its Riccati-based structure exploitation (the planner's default);
   * ``fatrop_once_cold``: fatrop built once but cold every step, to show what the warm start buys;
   * ``fatrop_accel_once_warm`` (with ``--max-acceleration A > 0``, default 5 m/s^2): the default solver on
     the same states with the optional acceleration limit (``max_acceleration_mps2``, fed the recorded
     forward speeds): what its fifth stage state and extra path constraint cost. A different problem, so
     its actions are not compared with IPOPT's.

For each: median, p90, p99 and max wall time per solve, CPU time median (robust to the other processes on
a shared machine), iterations, success rate (solver converged), solves over the production time budget,
and agreement of the action with IPOPT's on the same state. Timings are wall-clock ``perf_counter``
around the solver call (plus the build for ``naive``). The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from to_recording import BENCH_BUDGET_S, record_to_steps  # before coto_*: it puts them on sys.path

from coto_planner.car_model import state_derivative
from coto_planner.config import PlannerConfig
from coto_planner.trajectory_optimizer import TrajectoryOptimizer


@dataclass
class Recording:
    states: np.ndarray   # (T, 4) [x, y, yaw, steering]
    speeds: np.ndarray   # (T,) signed forward speed [m/s] (used by the acceleration-limited row only)
    goals: np.ndarray    # (T, 2)
    cold: np.ndarray     # (T,) bool: the TO controller started cold here


def record(episodes: int, config: PlannerConfig) -> Recording:
    steps = record_to_steps(episodes, config)
    return Recording(np.array([[s.state.x, s.state.y, s.state.yaw, s.state.steering_angle] for s in steps]),
                     np.array([s.state.forward_speed for s in steps]), np.array([s.goal for s in steps]),
                     np.array([s.cold for s in steps], dtype=bool))


class NaiveRebuildEveryStep:
    """Builds and solves a fresh Opti problem per step, IPOPT with default options (the 25 ms baseline)."""

    def __init__(self, config: PlannerConfig) -> None:
        self.config = config

    def solve(self, state: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, float, bool, int]:
        c = self.config
        n = c.horizon_steps
        opti = ca.Opti()
        x = opti.variable(4, n + 1)
        u = opti.variable(2, n)
        opti.subject_to(x[:, 0] == state)
        for k in range(n):
            # Implicit backward Euler, as written in the paper.
            derivative = state_derivative(x[:, k + 1], u[:, k], c.wheelbase_m, c.rear_axle_to_com_m)
            opti.subject_to(x[:, k + 1] == x[:, k] + c.step_s * derivative)
        opti.subject_to(opti.bounded(-c.max_velocity_mps, u[0, :], c.max_velocity_mps))
        opti.subject_to(opti.bounded(-c.max_steering_rate_radps, u[1, :], c.max_steering_rate_radps))
        opti.subject_to(opti.bounded(-c.max_steering_rad, x[3, 1:], c.max_steering_rad))
        cost = (c.weight_x * (x[0, n] - goal[0]) ** 2 + c.weight_y * (x[1, n] - goal[1]) ** 2
                + c.velocity_regularisation * ca.sumsqr(u[0, :]) + c.steering_rate_regularisation * ca.sumsqr(u[1, :]))
        opti.minimize(cost)
        opti.set_initial(x, np.tile(np.asarray(state).reshape(4, 1), (1, n + 1)))
        opti.solver('ipopt', {'print_time': False}, {'print_level': 0, 'sb': 'yes'})
        try:
            solution = opti.solve()
            action = np.array([solution.value(u[0, 0]), solution.value(x[3, 1])])
            return action, float(solution.value(cost)), True, int(solution.stats()['iter_count'])
        except RuntimeError:
            debug = opti.debug
            action = np.array([debug.value(u[0, 0]), debug.value(x[3, 1])])
            return action, float(debug.value(cost)), False, int(opti.stats()['iter_count'])


def replay(name: str, recording: Recording, config: PlannerConfig, reference: tuple | None = None,
           passes: int = 1):
    """Solve every recorded step in order with one approach; returns its figures and (actions, costs).

    Wall and CPU time are taken around the whole per-step call (the optimizer's ``solve`` with its Python
    work, or build + solve for ``naive``): what a controller waits for each step. With ``passes > 1`` the
    sequence is replayed again with a fresh optimizer (solves are deterministic: same iterations, same
    plans) and the per-step minimum wall time over the passes is reported too: on a shared machine it
    filters out the time this process spent descheduled.
    """
    steps = len(recording.states)
    wall = np.zeros((passes, steps))
    cpu = np.zeros((passes, steps))
    iterations = np.zeros(steps, dtype=int)
    success = np.zeros(steps, dtype=bool)
    actions = np.zeros((steps, 2))
    costs = np.zeros(steps)
    solver_call = np.full(steps, np.nan)
    for run in range(passes):
        if name == 'naive':
            naive = NaiveRebuildEveryStep(config)
            for t in range(steps):
                start_wall, start_cpu = time.perf_counter(), time.process_time()
                actions[t], costs[t], success[t], iterations[t] = naive.solve(recording.states[t],
                                                                              recording.goals[t])
                wall[run, t], cpu[run, t] = time.perf_counter() - start_wall, time.process_time() - start_cpu
            continue
        solver, mode = name.split('_')[0], name.split('_')[-1]
        optimizer = TrajectoryOptimizer(config.replace(solver=solver, warm_start=(mode == 'warm'),
                                                       time_budget_s=BENCH_BUDGET_S))
        for t in range(steps):
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            plan = optimizer.solve(recording.states[t], recording.goals[t], cold_start=bool(recording.cold[t]),
                                   speed=recording.speeds[t])
            wall[run, t], cpu[run, t] = time.perf_counter() - start_wall, time.process_time() - start_cpu
            if run == 0:
                solver_call[t] = plan.solve_time_s
                iterations[t], success[t], costs[t] = plan.iterations, plan.success, plan.cost
                actions[t] = [plan.controls[0, 0], plan.states[1, 3]]
            elif plan.iterations != iterations[t] or plan.cost != costs[t]:
                raise RuntimeError(f'{name}: pass {run} differs from pass 0 at step {t} (not deterministic)')
    first, best = wall[0], wall.min(axis=0)
    figures = {
        'solves': steps,
        'median_ms': 1e3 * float(np.median(first)),
        'p90_ms': 1e3 * float(np.percentile(first, 90)),
        'p99_ms': 1e3 * float(np.percentile(first, 99)),
        'max_ms': 1e3 * float(first.max()),
        'cpu_median_ms': 1e3 * float(np.median(cpu[0])),
        'cpu_p99_ms': 1e3 * float(np.percentile(cpu[0], 99)),
        'solver_call_median_ms': 1e3 * float(np.median(solver_call)) if name != 'naive' else math.nan,
        'iterations_median': float(np.median(iterations)),
        'iterations_max': int(iterations.max()),
        'success_rate': float(success.mean()),
        'over_budget': int(np.sum(first > config.time_budget_s)),
        'passes': passes,
    }
    if passes > 1:
        figures.update({'min_of_passes_median_ms': 1e3 * float(np.median(best)),
                        'min_of_passes_p99_ms': 1e3 * float(np.percentile(best, 99)),
                        'min_of_passes_max_ms': 1e3 * float(best.max())})
    if reference is not None:
        reference_actions, reference_costs = reference
        same_action = np.abs(actions - reference_actions).max(axis=1) < 1e-2
        # Where the action differs the two found different local minima (e.g. reversing vs turning):
        # correct means a cost no worse than IPOPT's on that state.
        not_worse = costs <= reference_costs + 1e-4 * (1.0 + np.abs(reference_costs))
        figures['same_action_as_ipopt_share'] = float(np.mean(same_action))
        figures['cost_not_worse_than_ipopt_share'] = float(np.mean(not_worse))
    return figures, (actions, costs)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--episodes', type=int, default=3, help='CarFlagRun episodes to record (200 steps each)')
    parser.add_argument('--horizon', type=int, default=20, help='N (default 20)')
    parser.add_argument('--skip-naive', action='store_true', help='leave out the slow rebuild-every-step row')
    parser.add_argument('--passes', type=int, default=3,
                        help='replays of the sequence per built-once approach (default 3; naive: 1)')
    parser.add_argument('--max-acceleration', type=float, default=5.0, metavar='M_PER_S2',
                        help='a_max of the fatrop_accel_once_warm row (default 5.0; 0 leaves the row out)')
    args = parser.parse_args(argv)
    config = PlannerConfig(horizon_steps=args.horizon)

    print(f'recording {args.episodes} TO-driven CarFlagRun episodes (N={config.horizon_steps}, '
          f'dt={config.step_s} s) ...', flush=True)
    recording = record(args.episodes, config)
    print(f'{len(recording.states)} states, {int(recording.cold.sum())} cold starts '
          f'(episode starts and new flags); load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs',
          flush=True)

    passes = max(args.passes, 1)
    ipopt, ipopt_solutions = replay('ipopt_once_warm', recording, config, passes=passes)
    rows = {'ipopt_once_warm': ipopt}
    rows['fatrop_once_warm'], _ = replay('fatrop_once_warm', recording, config, reference=ipopt_solutions,
                                         passes=passes)
    rows['fatrop_once_cold'], _ = replay('fatrop_once_cold', recording, config, reference=ipopt_solutions,
                                         passes=passes)
    if args.max_acceleration > 0:
        rows['fatrop_accel_once_warm'], _ = replay(
            'fatrop_accel_once_warm', recording, config.replace(max_acceleration_mps2=args.max_acceleration),
            passes=passes)
    if not args.skip_naive:
        rows['naive'], _ = replay('naive', recording, config, reference=ipopt_solutions)
    order = [name for name in ('naive', 'ipopt_once_warm', 'fatrop_once_warm', 'fatrop_once_cold',
                               'fatrop_accel_once_warm') if name in rows]

    print()
    print(f'{"approach":22s} {"median":>8s} {"p90":>8s} {"p99":>8s} {"max":>8s} {"cpu med":>8s} {"cpu p99":>8s} '
          f'{"min p99":>8s} {"iter med":>8s} {"iter max":>8s} {"success":>8s} {">budget":>7s} {"same a":>7s} '
          f'{"cost<=":>7s}')
    for name in order:
        r = rows[name]

        def share(key, r=r):
            return '-' if key not in r else f'{100 * r[key]:5.1f}%'

        min_p99 = f'{r["min_of_passes_p99_ms"]:6.2f}ms' if 'min_of_passes_p99_ms' in r else '-'
        print(f'{name:22s} {r["median_ms"]:6.2f}ms {r["p90_ms"]:6.2f}ms {r["p99_ms"]:6.2f}ms {r["max_ms"]:6.2f}ms '
              f'{r["cpu_median_ms"]:6.2f}ms {r["cpu_p99_ms"]:6.2f}ms {min_p99:>8s} '
              f'{r["iterations_median"]:8.0f} {r["iterations_max"]:8d} '
              f'{100 * r["success_rate"]:7.2f}% {r["over_budget"]:7d} {share("same_action_as_ipopt_share"):>7s} '
              f'{share("cost_not_worse_than_ipopt_share"):>7s}')
    print('(wall times per control step, first pass; "min p99": p99 of the per-step minimum over the passes; '
          '"same a": action within 0.01 of IPOPT\'s; "cost<=": cost no worse than IPOPT\'s on that state)')
    fastest = min((name for name in order if rows[name]['success_rate'] == 1.0 and 'accel' not in name),
                  key=lambda name: rows[name]['median_ms'], default=None)
    print()
    if 'naive' in rows:
        naive_median = rows['naive']['median_ms']
        print(f'speed-up of the median vs naive: ipopt_once_warm x{naive_median / ipopt["median_ms"]:.1f}, '
              f'fatrop_once_warm x{naive_median / rows["fatrop_once_warm"]["median_ms"]:.1f}')
    best = rows['fatrop_once_warm']
    met = best['median_ms'] <= 1.0 and best['p99_ms'] <= 5.0 and best['success_rate'] >= 1.0
    load = os.getloadavg()[0]
    print(f'targets (N=20, closed loop: median <= 1 ms, p99 <= 5 ms, 100% success) for fatrop_once_warm, '
          f'first pass: {"met" if met else "NOT met"} (load average {load:.2f} on {os.cpu_count()} CPUs); '
          f'production time budget {config.time_budget_s * 1e3:.0f} ms (">budget" column)')
    summary = {'benchmark': 'planner', 'horizon_steps': config.horizon_steps, 'step_s': config.step_s,
               'states': int(len(recording.states)), 'cold_starts': int(recording.cold.sum()),
               'episodes': args.episodes, 'passes': passes, 'load_average_1min': round(load, 2),
               'fastest_correct': fastest, 'targets_met_by_fatrop_once_warm': bool(met),
               'results': {name: {k: (round(v, 4) if isinstance(v, float) and math.isfinite(v) else v)
                                  for k, v in rows[name].items()} for name in order}}
    if 'naive' in rows:
        summary['speedup_median_vs_naive'] = {name: round(rows['naive']['median_ms'] / rows[name]['median_ms'], 1)
                                             for name in order if name != 'naive'}
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())

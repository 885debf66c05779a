"""What the planner node's hard bound costs per plan: the solve in a worker process against the same solve in
process, side by side on one recorded sequence of states.

    .venv/bin/python bench/planner_worker.py [--episodes 2] [--rounds 3]

The planner node never calls the optimizer itself: every plan goes to a worker process
(``coto_planner.solver_worker.BoundedPlanner``) that can be killed when a solve runs past the hard bound
(``solve_timeout_s``), because a fatrop solve cannot be stopped from inside the process. The in-process loop
(``coto evaluate``, ``coto train``) calls ``TOController`` directly. This measures the difference on the very
same plans:

1. Record: the TO controller drives CarFlagRun for ``--episodes`` evaluation episodes; every control step's car
   state and goal are kept, with a mark where the controller started cold (episode start, new flag).
2. Replay each recorded step through both, one right after the other (which goes first alternates from step
   to step), cold where marked and warm otherwise: ``worker`` = ``BoundedPlanner.plan`` (pickle the request,
   wake the worker, solve, pickle the plan back, wake the caller), ``in process`` = ``TOController.plan``.
   Both with a time budget of 1 s: a solve late by the production budget would otherwise be replaced by the
   shifted previous plan, and the two replays would part on timing alone.

Printed: median and p90 wall time per plan of each, the paired per-plan difference (median, bootstrap 95 %
interval), and whether every worker plan equals the in-process one bit for bit (it must: same code, same
inputs). Wall times depend on the CPU and on what else runs; compare the two columns of one run, never numbers
of two machines. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time

import numpy as np
from to_recording import BENCH_BUDGET_S, record_to_steps  # before coto_*: it puts them on sys.path

from coto_planner.config import PlannerConfig
from coto_planner.solver_worker import BoundedPlanner
from coto_planner.to_controller import TOController


def bootstrap_median(values: np.ndarray, rng: np.random.Generator, resamples: int = 2000) -> tuple[float, float]:
    medians = np.median(rng.choice(values, size=(resamples, len(values)), replace=True), axis=1)
    return float(np.percentile(medians, 2.5)), float(np.percentile(medians, 97.5))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--episodes', type=int, default=2, help='TO-driven episodes recorded (default 2)')
    parser.add_argument('--rounds', type=int, default=3, help='replays of the whole recording (default 3)')
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.rounds < 1:
        parser.error('--episodes and --rounds must be at least 1')

    print(f'recording {args.episodes} TO-driven episodes ...', flush=True)
    steps = record_to_steps(args.episodes, PlannerConfig())
    config = dataclasses.replace(PlannerConfig(), time_budget_s=BENCH_BUDGET_S)
    worker, direct = BoundedPlanner(config), TOController(config)
    times = {'worker': [], 'in process': []}
    identical = True
    try:
        for round_ in range(args.rounds):
            for index, (state, goal, cold) in enumerate(steps):
                def via_worker(state=state, goal=goal, cold=cold):
                    return worker.plan(state, goal, cold_start=cold)

                def in_process(state=state, goal=goal, cold=cold):
                    if cold:
                        direct.optimizer.reset()
                    return direct.plan(state, goal)
                order = [('worker', via_worker), ('in process', in_process)]
                if index % 2:
                    order.reverse()
                plans = {}
                for name, plan in order:
                    started = time.perf_counter()
                    plans[name] = plan()
                    times[name].append(time.perf_counter() - started)
                identical &= bool(np.array_equal(plans['worker'].action, plans['in process'].action)
                                  and np.array_equal(plans['worker'].states, plans['in process'].states))
            print(f'  round {round_ + 1}/{args.rounds}: {len(steps)} plans each', flush=True)
    finally:
        worker.close()

    worker_s, direct_s = np.array(times['worker']), np.array(times['in process'])
    difference = worker_s - direct_s
    low, high = bootstrap_median(difference, np.random.default_rng(0))
    print(f'\n{len(steps)} recorded states x {args.rounds} rounds, {os.cpu_count()} cores; wall time per plan [ms]:')
    for name, values in times.items():
        print(f'  {name:10s}  median {1e3 * statistics.median(values):6.3f}   p90 {1e3 * np.percentile(values, 90):6.3f}')
    print(f'  worker - in process, paired: median {1e3 * np.median(difference):+.3f} ms '
          f'(bootstrap 95 % [{1e3 * low:+.3f}, {1e3 * high:+.3f}])')
    print(f'  every worker plan bit-identical to the in-process one: {identical}')
    print(json.dumps({'bench': 'planner_worker', 'plans': len(difference),
                      'worker_ms_median': 1e3 * float(np.median(worker_s)),
                      'in_process_ms_median': 1e3 * float(np.median(direct_s)),
                      'difference_ms_median': 1e3 * float(np.median(difference)),
                      'difference_ms_ci95': [1e3 * low, 1e3 * high], 'identical': identical,
                      'load_average_end': os.getloadavg()[0]}))
    return 0 if identical else 1


if __name__ == '__main__':
    sys.exit(main())

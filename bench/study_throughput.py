"""Where a CoTO-PPO training step's time goes, and how `coto study` trials should share this machine's cores.

    .venv/bin/python bench/study_throughput.py [--steps 2048] [--n-steps 512] [--skip-sharing]

1. Breakdown: one in-process CoTO-PPO run (`coto_learner.train_ppo.train` with the arbitrated environment,
   one environment, planner preset paper) of ``--steps`` steps, with timers wrapped around the pieces of a
   step: the TO solve (TOController.act), the policy's forward pass (BetaPolicy.act), the shadow simulation
   of both candidates (coto_arbiter.coto_env.simulate_pair_outcomes), the commit of the winner
   (CarFlagRunEnv.step), and per update the PPO update (PPOAlgorithm.update_ppo) and the BC update
   (update_bc), and the episode resets (CarFlagRunEnv.reset) and checkpoints (Checkpointer.save) that a
   step pays for on average. "other" is the rest of the wall time (routing, buffers, logs). Wall and CPU
   (thread) seconds are both kept: on a loaded machine the CPU shares are the ones to trust.
2. Sharing (unless --skip-sharing): the same training as `coto train` subprocesses, in three layouts of a
   2-core machine: one trial with one environment, two trials of one environment each at once, one trial with
   two environment workers. Steps/s of each from progress.csv (training time only, start-up excluded); the
   machine's CoTO-PPO steps/s is their sum. CPU seconds per step of the steady state (each training's process
   tree, workers included, between its first and last logged update) do not depend on how much of a shared
   machine the layout got: the layout that uses every core at the least CPU per step is the one to give each
   trial (coto_cli.study_spec.DEFAULT_NUM_ENVS / DEFAULT_CPUS_PER_TRIAL).

The machine may be shared with other work: the load average before and after is printed and kept in the JSON
line, and the figures are "measured under that load". The last line is one JSON object.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


class Timers:
    """Accumulated wall and thread-CPU seconds and call counts per named piece."""

    def __init__(self) -> None:
        self.wall = defaultdict(float)
        self.cpu = defaultdict(float)
        self.calls = defaultdict(int)

    def wrap(self, owner, attribute: str, name: str) -> None:
        original = getattr(owner, attribute)
        timers = self

        def timed(*args, **kwargs):
            w, c = time.perf_counter(), time.thread_time()
            try:
                return original(*args, **kwargs)
            finally:
                timers.wall[name] += time.perf_counter() - w
                timers.cpu[name] += time.thread_time() - c
                timers.calls[name] += 1

        setattr(owner, attribute, timed)


def breakdown(steps: int, n_steps: int) -> dict:
    import coto_arbiter.coto_env as coto_env
    from coto_learner.algorithm import PPOAlgorithm
    from coto_learner.checkpoint import Checkpointer
    from coto_learner.config import PPOConfig
    from coto_learner.policy import BetaPolicy
    from coto_learner.train_ppo import train
    from coto_planner.to_controller import TOController
    from coto_sim.car_flag_run import CarFlagRunEnv

    timers = Timers()
    timers.wrap(TOController, 'act', 'to_solve')
    timers.wrap(BetaPolicy, 'act', 'policy_act')
    timers.wrap(coto_env, 'simulate_pair_outcomes', 'shadow_simulation')
    timers.wrap(CarFlagRunEnv, 'step', 'commit')
    timers.wrap(PPOAlgorithm, 'update_ppo', 'ppo_update')
    timers.wrap(PPOAlgorithm, 'update_bc', 'bc_update')
    timers.wrap(CarFlagRunEnv, 'reset', 'episode_reset')
    timers.wrap(Checkpointer, 'save', 'checkpoint')
    with tempfile.TemporaryDirectory(prefix='coto-bench-study-') as tmp:
        from coto_cli.study_spec import resolve_planner
        planner = resolve_planner('bench', 'paper', {})
        wall0, cpu0 = time.perf_counter(), time.process_time()
        summary = train(PPOConfig(n_steps=n_steps), Path(tmp) / 'run', steps=steps, seed=0,
                        env_factory=coto_env.make_coto_carflagrun, env_kwargs={'planner': planner, 'rl_margin': 0.0},
                        algo_name='coto-ppo', progress=False, tensorboard=False, plot=False)
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    env_steps = summary['env_steps']
    pieces = ('to_solve', 'policy_act', 'shadow_simulation', 'commit', 'ppo_update', 'bc_update', 'episode_reset',
              'checkpoint')
    result = {'env_steps': env_steps, 'wall_s': round(wall, 2), 'cpu_s': round(cpu, 2),
              'steps_per_s': round(env_steps / wall, 1)}
    for name in pieces:
        result[name] = {'wall_ms_per_step': round(1e3 * timers.wall[name] / env_steps, 3),
                        'cpu_ms_per_step': round(1e3 * timers.cpu[name] / env_steps, 3),
                        'wall_share': round(timers.wall[name] / wall, 3), 'calls': timers.calls[name]}
    other = wall - sum(timers.wall[name] for name in pieces)
    result['other'] = {'wall_ms_per_step': round(1e3 * other / env_steps, 3), 'wall_share': round(other / wall, 3)}
    return result


def _train_command(out: Path, steps: int, n_steps: int, num_envs: int, seed: int) -> list[str]:
    return [sys.executable, '-m', 'coto_cli.main', 'train', '--algo', 'coto-ppo', '--steps', str(steps),
            '--seed', str(seed), '--out', str(out), '--planner-preset', 'paper', '--set', f'n_steps={n_steps}',
            '--num-envs', str(num_envs), '--snapshot-every', '0', '--no-progress', '--no-tensorboard']


def _rows(run_dir: Path) -> list[dict]:
    try:
        with (run_dir / 'progress.csv').open(newline='') as handle:
            return list(csv.DictReader(handle))
    except FileNotFoundError:
        return []


def _tree_cpu_s(root: int) -> float:
    """User + system CPU seconds of a process and all its descendants now (from /proc/<pid>/stat)."""
    tick = os.sysconf('SC_CLK_TCK')
    stats = {}
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / 'stat').read_text().rsplit(')', 1)[1].split()
            except (OSError, IndexError):
                continue
            stats[int(entry.name)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    total, todo, seen = 0.0, [root], set()
    while todo:
        pid = todo.pop()
        if pid in seen or pid not in stats:
            continue
        seen.add(pid)
        total += stats[pid][1]
        todo += [child for child, (ppid, _) in stats.items() if ppid == pid]
    return total


def layout(name: str, trials: list[int], steps: int, n_steps: int) -> dict:
    """Run ``len(trials)`` trainings at once (``trials[i]`` environments each).

    Steps/s of each from progress.csv (training only), and the CPU seconds per step of the steady state: the
    CPU of each training's process tree between its first and its last logged update (start-up, imports and
    the first update excluded), sampled from /proc as the updates are logged.
    """
    with tempfile.TemporaryDirectory(prefix=f'coto-bench-{name}-') as tmp:
        dirs = [Path(tmp) / f'trial{i}' for i in range(len(trials))]
        started = time.perf_counter()
        procs = [subprocess.Popen(_train_command(d, steps, n_steps, envs, seed=i), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, cwd=REPO) for i, (d, envs) in enumerate(zip(dirs, trials))]
        samples: list[dict[int, tuple[float, float]]] = [{} for _ in procs]  # rows -> (env steps, CPU s)
        while any(proc.poll() is None for proc in procs):
            for proc, run_dir, sample in zip(procs, dirs, samples):
                rows = _rows(run_dir)
                if proc.poll() is None and rows and len(rows) not in sample:
                    sample[len(rows)] = (float(rows[-1]['env_steps']), _tree_cpu_s(proc.pid))
            if time.perf_counter() - started > 1800:
                raise SystemExit(f'{name}: still running after 30 minutes')
            time.sleep(0.05)
        for proc in procs:
            if proc.returncode != 0:
                raise SystemExit(f'{name}: coto train failed (exit {proc.returncode})')
        each = []
        for run_dir in dirs:
            last = _rows(run_dir)[-1]
            each.append(round(float(last['env_steps']) / float(last['time_elapsed']), 1))
    cpu_per_step = []
    for sample in samples:
        first, last = min(sample), max(sample)
        if last > first:
            (steps0, cpu0), (steps1, cpu1) = sample[first], sample[last]
            cpu_per_step.append(1e3 * (cpu1 - cpu0) / (steps1 - steps0))
    return {'layout': name, 'environments_per_trial': trials, 'steps_per_s_each': each,
            'machine_steps_per_s': round(sum(each), 1), 'wall_s': round(time.perf_counter() - started, 1),
            'cpu_ms_per_step': round(sum(cpu_per_step) / len(cpu_per_step), 2) if cpu_per_step else float('nan')}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--steps', type=int, default=2048, help='CoTO-PPO steps per measured run (default 2048)')
    parser.add_argument('--n-steps', type=int, default=512, help='steps per PPO update (default 512)')
    parser.add_argument('--skip-sharing', action='store_true', help='the breakdown only')
    args = parser.parse_args(argv)
    load_before = os.getloadavg()
    result = {'bench': 'study_throughput', 'cores': os.cpu_count(), 'steps': args.steps, 'n_steps': args.n_steps,
              'load_average_before': [round(x, 2) for x in load_before]}
    result['breakdown'] = breakdown(args.steps, args.n_steps)
    print('breakdown (ms per step, wall / CPU):', file=sys.stderr)
    for name, piece in result['breakdown'].items():
        if isinstance(piece, dict):
            print(f"  {name:<18} {piece['wall_ms_per_step']:8.2f} / {piece.get('cpu_ms_per_step', float('nan')):8.2f}"
                  f"  ({100 * piece['wall_share']:.0f} % of wall)", file=sys.stderr)
    if not args.skip_sharing:
        layouts = [layout('one trial, 1 env', [1], args.steps, args.n_steps),
                   layout('two trials, 1 env each', [1, 1], args.steps, args.n_steps),
                   layout('one trial, 2 envs', [2], args.steps, args.n_steps)]
        for item in layouts:
            print(f"  {item['layout']:<26} {item['machine_steps_per_s']:7.1f} steps/s on the machine "
                  f"(each: {item['steps_per_s_each']}), {item['cpu_ms_per_step']:.2f} ms CPU per step", file=sys.stderr)
        result['sharing'] = layouts
        # Wall-clock steps/s measure the layout's share of a loaded machine as much as the layout (more
        # processes get more of it); CPU per step does not. Of the layouts that occupy every core, the one that
        # spends the least CPU per step gives the most steps once the cores are the limit (a study's normal case).
        full = [item for item in layouts if sum(item['environments_per_trial']) >= (os.cpu_count() or 1)]
        cheapest = min(full or layouts, key=lambda item: item['cpu_ms_per_step'])
        result['cheapest_layout_using_every_core'] = cheapest['layout']
        cores = os.cpu_count() or 1
        result['machine_steps_per_s_if_cpu_bound'] = round(1e3 * cores / cheapest['cpu_ms_per_step'], 1)
        result['minutes_for_300k_steps_if_cpu_bound'] = round(
            300_000 / result['machine_steps_per_s_if_cpu_bound'] / 60, 1)
        print(f"  cheapest layout using every core: {cheapest['layout']} "
              f"({result['machine_steps_per_s_if_cpu_bound']} steps/s if the {cores} cores were ours)", file=sys.stderr)
    result['load_average_after'] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())

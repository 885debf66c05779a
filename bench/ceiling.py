"""The ceiling: the exact-simulator search controller (``coto_arbiter.search``) over given episodes, resumable,
and its convergence check.

    scripts/in-env.sh nice -n 19 python bench/ceiling.py run --episode-set test --count 30 \
        --out results/ceiling/test.csv [--set samples=32 --set horizon_steps=40 ...]
    scripts/in-env.sh nice -n 19 python bench/ceiling.py convergence --count 10 --out-dir results/ceiling/convergence
    scripts/in-env.sh nice -n 19 python bench/ceiling.py reference --episode-set test --count 30 \
        --out results/ceiling/reference/to-progress.csv -- --mode to --planner-preset progress
    scripts/in-env.sh python bench/ceiling.py compare results/ceiling/test.csv OTHER.csv ... [--names ...]

``run`` drives one search configuration (``--set FIELD=VALUE``, fields of ``SearchConfig``) over the episodes
``--first .. --first + --count - 1`` of the development set (seeds ``1_000_000_000 + i``, the evaluation seeds every
tuning used) or of the test set (seeds ``1_500_000_000 + i``, kept for claims). The warm starts use the ``progress``
TO (``--planner-preset``) and the pure-PPO policy (``--policy``, deterministic). Each finished episode appends one
row to ``--out`` (seed, return, flags, wall and CPU time per step, rollouts and simulated control steps per step,
which warm start won how often); a restart skips the seeds already there, and refuses a CSV written with another
configuration (its ``.json`` beside it holds the configuration and the command).

``convergence`` runs the base configuration, the same with twice the ``samples`` and the same with twice the
``horizon_steps`` on the same ``--count`` development episodes (each its own resumable CSV in ``--out-dir``, named
by samples and horizon, so a check based at twice the samples reuses the runs of the previous one), then
prints the paired differences (2x - base) with 95 % t intervals. The base is converged at its compute when both
mean differences are below ``--tolerance`` (0.2 m).

``reference`` runs a ``coto evaluate`` controller (its arguments after ``--``, built by ``coto evaluate``'s own code)
on the same episodes, resumable, episode by episode, for paired baselines (``coto evaluate --episode-set`` gives
the same episodes, all at once).

``compare`` pairs per-episode CSVs (this script's or ``coto evaluate``'s ``episodes.csv``: columns ``seed`` and
``episode_return``) on their common seeds: the first against each other one.

Every command prints progress and ends with one JSON line. Run long ones niced, in the background.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import shlex
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

sys.path.insert(0, str(REPO / 'ros_ws' / 'src' / 'coto_sim'))
#: Development episodes (every tuning) and test episodes (claims only): seed = base + index.
from coto_sim.rollout import EPISODE_SETS  # noqa: E402
DEFAULT_POLICY = REPO / 'results' / 'ppo' / 'policy.pt'
COLUMNS = ('seed', 'episode_return', 'goals_reached', 'steps', 'wall_s_per_step', 'cpu_s_per_step',
           'search_cpu_s_per_step', 'rollouts_per_step', 'sim_steps_per_step', 'won_previous', 'won_to',
           'won_policy', 'won_perturbed')


def search_config(overrides):
    from coto_arbiter.search import SearchConfig
    from coto_config.loading import load_dataclass
    return load_dataclass(SearchConfig, None, overrides)


def seeds_of(episode_set: str, first: int, count: int) -> list[int]:
    return [EPISODE_SETS[episode_set] + i for i in range(first, first + count)]


def make_controller(config, policy_path: Path | None, planner_preset: str):
    from coto_arbiter.evaluation import IN_PROCESS_TIME_BUDGET_S
    from coto_arbiter.search import SearchController
    from coto_planner.config import PlannerConfig
    from coto_planner.evaluation import load_preset
    from coto_planner.to_controller import TOController

    planner = TOController(PlannerConfig.from_dict(load_preset(planner_preset))
                           .replace(time_budget_s=IN_PROCESS_TIME_BUDGET_S))
    policy = None
    if policy_path is not None:
        from coto_learner.checkpoint import load_policy
        policy, _ = load_policy(policy_path)
    return SearchController(config, planner, policy)


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline='') as handle:
        return list(csv.DictReader(handle))


def returns_by_seed(path: Path) -> dict[int, float]:
    return {int(row['seed']): float(row['episode_return']) for row in read_rows(path)}


def run_config(config, seeds: list[int], out: Path, policy: Path | None, planner_preset: str,
               command: str) -> dict:
    """Run ``config`` on every seed of ``seeds`` not yet in ``out``; append a row per episode. Returns a summary."""
    import numpy as np
    import torch

    from coto_sim.car_flag_run import CarFlagRunEnv
    from coto_sim.rollout import run_episodes

    torch.set_num_threads(1)
    meta = {'search_config': dataclasses.asdict(config), 'policy': str(policy) if policy else None,
            'planner_preset': planner_preset}
    meta_path = out.with_suffix('.json')
    if meta_path.exists():
        before = json.loads(meta_path.read_text())
        if {k: before.get(k) for k in meta} != meta:
            raise SystemExit(f'{out} was written with another configuration ({meta_path}); use another --out')
    out.parent.mkdir(parents=True, exist_ok=True)
    meta_path.write_text(json.dumps({**meta, 'command': command}, indent=2) + '\n')
    done = returns_by_seed(out)
    todo = [seed for seed in seeds if seed not in done]
    print(f'{out}: {len(seeds) - len(todo)} of {len(seeds)} episodes done, {len(todo)} to run', flush=True)
    if todo:
        controller = make_controller(config, policy, planner_preset)
        env = CarFlagRunEnv()
        new_file = not out.exists()
        try:
            with out.open('a', newline='') as handle:
                writer = csv.writer(handle)
                if new_file:
                    writer.writerow(COLUMNS)
                for seed in todo:
                    wall, cpu = time.perf_counter(), time.process_time()
                    (result,) = run_episodes(env, controller, [seed], progress=False)
                    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
                    info = result.info
                    writer.writerow([seed, f'{result.episode_return:.6f}', result.goals_reached, result.steps,
                                     f'{wall / result.steps:.4f}', f'{cpu / result.steps:.4f}',
                                     f"{info['search_cpu_s_per_step']:.4f}", f"{info['search_rollouts_per_step']:.2f}",
                                     f"{info['search_sim_steps_per_step']:.1f}",
                                     *(f"{info[f'search_won_{s}']:.3f}" for s in ('previous', 'to', 'policy',
                                                                                   'perturbed'))])
                    handle.flush()
                    done[seed] = result.episode_return
                    so_far = [done[s] for s in seeds if s in done]
                    print(f'  seed {seed}: {result.episode_return:.3f} m, {result.goals_reached} flags, '
                          f'{cpu / result.steps:.3f} s CPU per step; mean of {len(so_far)}: {np.mean(so_far):.3f}',
                          flush=True)
        finally:
            env.close()
    return summarise(out, seeds)


def summarise(out: Path, seeds: list[int]) -> dict:
    from coto_cli.study_stats import mean_interval

    rows = {int(row['seed']): row for row in read_rows(out)}
    rows = [rows[s] for s in seeds if s in rows]
    returns = mean_interval(float(r['episode_return']) for r in rows)
    summary = {'csv': str(out), 'episodes': len(rows), 'return_mean': returns.mean, 'return_ci95': returns.half_width}
    for column in ('goals_reached', 'cpu_s_per_step', 'search_cpu_s_per_step', 'wall_s_per_step', 'rollouts_per_step',
                   'sim_steps_per_step', 'won_previous', 'won_to', 'won_policy', 'won_perturbed'):
        values = [float(r[column]) for r in rows]
        summary[f'{column}_mean'] = sum(values) / len(values) if values else math.nan
    return summary


def paired(a: dict[int, float], b: dict[int, float]) -> dict:
    """Mean of a - b on the common seeds, its 95 % t interval, and how many episodes a wins."""
    from coto_cli.study_stats import paired_difference

    common = sorted(set(a) & set(b))
    diff = paired_difference({s: a[s] for s in common}, {s: b[s] for s in common})
    return {'episodes': len(common), 'mean': diff.mean, 'ci95': diff.half_width, 'low': diff.low, 'high': diff.high,
            'wins': sum(a[s] > b[s] for s in common)}


def command_line() -> str:
    return ' '.join(shlex.quote(a) for a in ['python', 'bench/ceiling.py', *sys.argv[1:]])


def cmd_run(args) -> dict:
    config = search_config(args.set)
    summary = run_config(config, seeds_of(args.episode_set, args.first, args.count), args.out, args.policy,
                         args.planner_preset, command_line())
    summary.update({'episode_set': args.episode_set, 'first': args.first})
    return summary


def variant_csv(out_dir: Path, config) -> Path:
    """One CSV per (samples, horizon) in ``out_dir``: a check whose base is converged at twice the samples of an
    earlier one reuses that one's runs (the other fields must match: ``run_config`` refuses otherwise)."""
    return out_dir / f'samples{config.samples}-horizon{config.horizon_steps}.csv'


def cmd_convergence(args) -> dict:
    base = search_config(args.set)
    variants = {'base': base, 'samples_x2': dataclasses.replace(base, samples=2 * base.samples),
                'horizon_x2': dataclasses.replace(base, horizon_steps=2 * base.horizon_steps)}
    only = set(args.only or variants)
    seeds = seeds_of('dev', args.first, args.count)
    summaries = {}
    for name, config in variants.items():
        if name in only:
            print(f'== {name}: samples {config.samples}, horizon {config.horizon_steps} steps', flush=True)
            summaries[name] = run_config(config, seeds, variant_csv(args.out_dir, config), args.policy,
                                         args.planner_preset, command_line())
    result = {'base_config': dataclasses.asdict(base), 'tolerance_m': args.tolerance, 'variants': summaries}
    base_returns = returns_by_seed(variant_csv(args.out_dir, base))
    for name in ('samples_x2', 'horizon_x2'):
        other = returns_by_seed(variant_csv(args.out_dir, variants[name]))
        if set(seeds) <= set(other) and set(seeds) <= set(base_returns):
            diff = paired({s: other[s] for s in seeds}, {s: base_returns[s] for s in seeds})
            diff['converged'] = abs(diff['mean']) < args.tolerance
            result[f'{name}_minus_base'] = diff
            print(f'{name} - base: {diff["mean"]:+.3f} m, 95 % [{diff["low"]:+.3f}, {diff["high"]:+.3f}] over '
                  f'{diff["episodes"]} episodes ({diff["wins"]} won); |mean| < {args.tolerance}: {diff["converged"]}',
                  flush=True)
    done = [k for k in ('samples_x2_minus_base', 'horizon_x2_minus_base') if k in result]
    result['converged'] = len(done) == 2 and all(result[k]['converged'] for k in done)
    name = variant_csv(args.out_dir, base).stem
    (args.out_dir / f'convergence-{name}.json').write_text(json.dumps({**result, 'command': command_line()},
                                                                      indent=2) + '\n')
    return result


def cmd_reference(args) -> dict:
    """A ``coto evaluate`` controller (built from its own arguments, so exactly what that command runs) on the
    same episodes as the ceiling, resumable: the paired baselines."""
    import numpy as np
    import torch

    from coto_arbiter.evaluation import make_controller
    from coto_cli.evaluate import add_arguments, config_from_arguments
    from coto_sim.car_flag_run import CarFlagRunEnv
    from coto_sim.rollout import run_episodes

    torch.set_num_threads(1)
    evaluate_parser = argparse.ArgumentParser(prog='coto evaluate')
    add_arguments(evaluate_parser)
    evaluate_args = evaluate_parser.parse_args(args.evaluate_args)
    seeds = seeds_of(args.episode_set, args.first, args.count)
    out = args.out
    meta = {'coto_evaluate': args.evaluate_args}
    meta_path = out.with_suffix('.json')
    if meta_path.exists() and json.loads(meta_path.read_text()).get('coto_evaluate') != args.evaluate_args:
        raise SystemExit(f'{out} was written with other coto evaluate arguments ({meta_path}); use another --out')
    out.parent.mkdir(parents=True, exist_ok=True)
    meta_path.write_text(json.dumps({**meta, 'command': command_line()}, indent=2) + '\n')
    done = returns_by_seed(out)
    todo = [seed for seed in seeds if seed not in done]
    print(f'{out}: {len(seeds) - len(todo)} of {len(seeds)} episodes done, {len(todo)} to run', flush=True)
    if todo:
        config = config_from_arguments(evaluate_args)
        controller = make_controller(config)
        env = CarFlagRunEnv(config.env)
        new_file = not out.exists()
        try:
            with out.open('a', newline='') as handle:
                writer = csv.writer(handle)
                if new_file:
                    writer.writerow(('seed', 'episode_return', 'goals_reached', 'steps', 'cpu_s_per_step'))
                for seed in todo:
                    cpu = time.process_time()
                    (result,) = run_episodes(env, controller, [seed], progress=False)
                    cpu = time.process_time() - cpu
                    writer.writerow([seed, f'{result.episode_return:.6f}', result.goals_reached, result.steps,
                                     f'{cpu / result.steps:.4f}'])
                    handle.flush()
                    done[seed] = result.episode_return
        finally:
            env.close()
    returns = [done[s] for s in seeds if s in done]
    return {'csv': str(out), 'episodes': len(returns), 'return_mean': float(np.mean(returns)) if returns else math.nan,
            'coto_evaluate': args.evaluate_args}


def cmd_compare(args) -> dict:
    names = args.names or [p.stem for p in args.csvs]
    tables = [returns_by_seed(p) for p in args.csvs]
    reference = tables[0]
    result = {'reference': names[0], 'comparisons': {}}
    for name, table in zip(names[1:], tables[1:]):
        diff = paired(reference, table)
        result['comparisons'][name] = diff
        print(f'{names[0]} - {name}: {diff["mean"]:+.3f} m, 95 % [{diff["low"]:+.3f}, {diff["high"]:+.3f}], '
              f'{diff["wins"]} of {diff["episodes"]} episodes won', flush=True)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest='command', required=True)

    def common(p):
        p.add_argument('--set', action='append', default=[], metavar='FIELD=VALUE', help='SearchConfig field')
        p.add_argument('--policy', type=Path, default=DEFAULT_POLICY, help='policy of the policy warm start')
        p.add_argument('--planner-preset', default='progress', help='TO preset of the TO warm start')
        p.add_argument('--first', type=int, default=0, help='index of the first episode of the set')
        p.add_argument('--count', type=int, default=10, help='number of episodes')

    run = sub.add_parser('run', help='one configuration over episodes of a set, resumable')
    common(run)
    run.add_argument('--episode-set', choices=sorted(EPISODE_SETS), default='dev')
    run.add_argument('--out', type=Path, required=True, help='per-episode CSV (appended, resumable)')
    conv = sub.add_parser('convergence', help='base vs 2x samples vs 2x horizon on development episodes')
    common(conv)
    conv.add_argument('--out-dir', type=Path, required=True)
    conv.add_argument('--tolerance', type=float, default=0.2, help='converged when |2x - base| < this [m]')
    conv.add_argument('--only', action='append', choices=('base', 'samples_x2', 'horizon_x2'),
                      help='run only these variants (the comparison uses whatever CSVs are complete)')
    ref = sub.add_parser('reference', help="a coto evaluate controller on the same episodes, resumable")
    ref.add_argument('--episode-set', choices=sorted(EPISODE_SETS), default='test')
    ref.add_argument('--first', type=int, default=0, help='index of the first episode of the set')
    ref.add_argument('--count', type=int, default=30, help='number of episodes')
    ref.add_argument('--out', type=Path, required=True, help='per-episode CSV (appended, resumable)')
    ref.add_argument('evaluate_args', nargs=argparse.REMAINDER, help="after '--': coto evaluate's arguments")
    comp = sub.add_parser('compare', help='paired differences of per-episode CSVs on their common seeds')
    comp.add_argument('csvs', type=Path, nargs='+')
    comp.add_argument('--names', nargs='+')
    args = parser.parse_args(argv)
    if args.command == 'reference':
        args.evaluate_args = [a for a in args.evaluate_args if a != '--'] if args.evaluate_args[:1] == ['--'] \
            else args.evaluate_args
    if args.command == 'compare' and args.names and len(args.names) != len(args.csvs):
        parser.error('--names needs one name per CSV')
    handler = {'run': cmd_run, 'convergence': cmd_convergence, 'reference': cmd_reference,
               'compare': cmd_compare}[args.command]
    print(json.dumps(handler(args)), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

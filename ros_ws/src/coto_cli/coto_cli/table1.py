"""`coto table1`: the paper's Table 1 from our own runs, resumable across interruptions.

  coto table1 [--seed 0] [--steps 1000000] [--trials 100] [--runs-dir runs/table1] [--out results]

1. Trains pure PPO and CoTO-PPO for ``--steps`` each into ``RUNS_DIR/{ppo,coto-ppo}-s{SEED}``: a run that
   exists is resumed where it stopped (its checkpoint is written after every update), a finished one is
   left alone. ``--max-train-minutes`` bounds the training time of one invocation; run the command again to
   go on. ``--skip-training`` evaluates whatever the runs hold now (a preliminary table).
2. Evaluates the paper's five rows, stochastic and deterministic, over ``--trials`` episodes on the
   evaluation seeds (disjoint from every training seed): pure PPO, TO, CoTO-PPO, CoTO-PPO policy only,
   CoTO-(pure PPO). Each evaluation is cached under ``RUNS_DIR/eval`` keyed by the policy file's SHA-256, the
   trial count, the settings and the numerics (``coto_cli.eval_cache``), so an interrupted command redoes only
   what is missing and nothing computed with other floating-point kernels is reused.
3. Writes ``OUT/table1.md`` and ``OUT/table1.csv`` with the paper's numbers beside ours.

``--policy ALGO=FILE@STEPS`` (``ppo`` or ``coto-ppo``) evaluates FILE, trained for STEPS environment steps, as
that algorithm's policy instead of training or reading ``RUNS_DIR/ALGO-sSEED``: how the shipped table is
re-evaluated from ``results/{ppo,coto-ppo}/policy.pt`` without the training runs' directories.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

#: Table 1 of the paper: (stochastic, deterministic) reward mean and percent of PPO actions.
PAPER = {
    'pure PPO': ((12.9, 13.8), None),
    'Trajectory Optimization': ((None, 12.1), None),
    'CoTO-PPO': ((15.1, 15.7), (75, 81)),
    'CoTO-PPO, policy only': ((14.1, 14.7), None),
    'CoTO-(pure PPO)': ((14.5, 14.5), (44, 57)),
}


@dataclass(frozen=True)
class Row:
    name: str
    mode: str                # coto evaluate --mode
    policy_run: Optional[str]  # 'ppo' or 'coto-ppo': whose policy.pt; None for the TO


ROWS = (
    Row('pure PPO', 'ppo', 'ppo'),
    Row('Trajectory Optimization', 'to', None),
    Row('CoTO-PPO', 'coto', 'coto-ppo'),
    Row('CoTO-PPO, policy only', 'policy-only', 'coto-ppo'),
    Row('CoTO-(pure PPO)', 'coto', 'ppo'),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--seed', type=int, default=0, help='training seed of both runs (default 0)')
    parser.add_argument('--steps', type=int, default=1_000_000, help='training steps per algorithm (default 1M)')
    parser.add_argument('--trials', type=int, default=100, help='evaluation episodes per cell (default 100)')
    parser.add_argument('--runs-dir', type=Path, default=Path('runs/table1'), help='training runs and cached '
                        'evaluations (default runs/table1)')
    parser.add_argument('--out', type=Path, default=Path('results'), help='where table1.md/.csv go')
    parser.add_argument('--num-envs', type=int, default=2, help='environment worker processes per training run')
    parser.add_argument('--max-train-minutes', type=float, default=None,
                        help='stop training after this long (resumable); the table then waits for the next run')
    parser.add_argument('--skip-training', action='store_true',
                        help='evaluate the runs as they are now (a preliminary table)')
    parser.add_argument('--policy', action='append', default=[], metavar='ALGO=FILE@STEPS',
                        help='evaluate FILE (trained for STEPS steps) as the ppo or coto-ppo policy instead of its '
                             'training run (repeatable; that algorithm is not trained)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')


def parse_policy(text: str) -> tuple[str, Path, int]:
    """``ALGO=FILE@STEPS`` -> (algo, file, steps); ValueError with a message otherwise."""
    from coto_cli.policy_at_steps import parse_file_at_steps

    expected = 'ppo=FILE@STEPS or coto-ppo=FILE@STEPS'
    algo, sep, rest = text.partition('=')
    if not sep or algo not in ('ppo', 'coto-ppo'):
        raise ValueError(f'--policy {text!r}: expected {expected}')
    file, env_steps = parse_file_at_steps(rest, f'--policy {text!r}', expected)
    return algo, file, env_steps


def _train(algo: str, args: argparse.Namespace, run_dir: Path, deadline: Optional[float]) -> bool:
    """Train (or resume) one run; True when it has reached ``--steps``."""
    from coto_learner.checkpoint import Checkpointer
    from coto_learner.config import PPOConfig
    from coto_learner.train_ppo import train

    checkpointer = Checkpointer(run_dir)
    if checkpointer.exists():
        state = checkpointer.load()
        if state['algorithm']['env_steps'] >= args.steps:
            return True
    kwargs = {}
    if algo == 'coto-ppo':
        import dataclasses

        from coto_arbiter.coto_env import make_coto_carflagrun
        from coto_planner.evaluation import in_process_planner_config
        # The planner defaults of design.md §2, as `coto train --algo coto-ppo` uses them.
        kwargs = {'env_factory': make_coto_carflagrun,
                  'env_kwargs': {'planner': dataclasses.asdict(in_process_planner_config())}}
    minutes_left = None if deadline is None else max(0.0, (deadline - time.monotonic()) / 60.0)
    if minutes_left is not None and minutes_left <= 0.0:
        return False
    summary = train(PPOConfig(), run_dir, steps=args.steps, seed=args.seed, resume=checkpointer.exists(),
                    num_envs=args.num_envs, progress=not args.no_progress, algo_name=algo,
                    stop_after_seconds=None if minutes_left is None else 60.0 * minutes_left, **kwargs)
    return bool(summary['finished'])


def _evaluate(row: Row, deterministic: bool, args: argparse.Namespace, policy: Optional[Path]) -> dict:
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.evaluation import EvaluationConfig
    from coto_sim.rollout import EvaluationEpisodes

    from coto_cli.eval_cache import cached_evaluate

    evaluation = EvaluationConfig(ArbitrationConfig(mode=row.mode), EvaluationEpisodes(trials=args.trials),
                                  str(policy) if policy is not None else None, deterministic)
    # The run's name in the label keeps the cache file names this command has always written.
    label = f"{row.mode}-{row.policy_run or 'none'}-{'det' if deterministic else 'sto'}"
    return cached_evaluate(args.runs_dir / 'eval', evaluation, label=label, progress=not args.no_progress)


def _fmt(value: Optional[float], digits: int = 1) -> str:
    return '-' if value is None else f'{value:.{digits}f}'


def write_table(cells: dict, training: dict, args: argparse.Namespace) -> tuple[Path, Path]:
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = args.out / 'table1.csv', args.out / 'table1.md'
    with csv_path.open('w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['algorithm', 'evaluation', 'reward_mean', 'reward_std', 'goals_mean', 'policy_share',
                         'trials', 'paper_reward_mean', 'paper_ppo_percent'])
        for row in ROWS:
            (paper_rewards, paper_shares) = PAPER[row.name]
            for index, deterministic in enumerate((False, True)):
                summary = cells.get((row.name, deterministic))
                if summary is None:
                    continue
                writer.writerow([row.name, 'deterministic' if deterministic else 'stochastic',
                                 f"{summary['reward_mean']:.4f}", f"{summary['reward_std']:.4f}",
                                 f"{summary['goals_mean']:.4f}", summary.get('policy_share', ''),
                                 summary['trials'], paper_rewards[index] if paper_rewards[index] is not None else '',
                                 paper_shares[index] if paper_shares else ''])
    lines = ['# Table 1: ours beside the paper\'s', '',
             f'Episode reward mean (± std) over {args.trials} evaluation episodes (seeds 1,000,000,000 + i, never '
             'used in training), and the percent of executed actions that came from the policy where both act. '
             'The TO is deterministic. Paper values in brackets.', '',
             '| Algorithm | Stochastic | Deterministic | % PPO, stochastic | % PPO, deterministic |',
             '|---|---|---|---|---|']
    for row in ROWS:
        paper_rewards, paper_shares = PAPER[row.name]
        out = [row.name]
        for index, deterministic in enumerate((False, True)):
            summary = cells.get((row.name, deterministic))
            ours = '-' if summary is None else f"{summary['reward_mean']:.2f} ± {summary['reward_std']:.2f}"
            out.append(f'{ours} [{_fmt(paper_rewards[index])}]')
        for index, deterministic in enumerate((False, True)):
            summary = cells.get((row.name, deterministic))
            share = None if summary is None or 'policy_share' not in summary else 100 * summary['policy_share']
            paper = '-' if not paper_shares else str(paper_shares[index])
            out.append(f'{_fmt(share, 0)} [{paper}]' if paper_shares else '-')
        lines.append('| ' + ' | '.join(out) + ' |')
    lines += ['', 'Training runs (seed, steps reached, policy file SHA-256):', '']
    for algo, info in training.items():
        lines.append(f"- {algo}: seed {args.seed}, {info['env_steps']:,} of {args.steps:,} steps"
                     f"{'' if info['finished'] else ' (unfinished: preliminary)'}, `{info['policy']}` "
                     f"sha256 {info['sha256'][:16]}")
    md_path.write_text('\n'.join(lines) + '\n')
    return md_path, csv_path


def run(args: argparse.Namespace) -> int:
    from coto_cli.eval_cache import sha256_of
    from coto_learner.checkpoint import CheckpointError, Checkpointer

    if args.trials < 1 or args.steps < 1:
        print('coto table1: --trials and --steps must be >= 1', file=sys.stderr)
        return 2
    deadline = None if args.max_train_minutes is None else time.monotonic() + 60.0 * args.max_train_minutes
    training = {}
    try:
        given = {}
        for text in args.policy:
            algo, file, env_steps = parse_policy(text)
            given[algo] = {'finished': env_steps >= args.steps, 'env_steps': env_steps, 'policy': str(file),
                           'sha256': sha256_of(file)}
        for algo in ('ppo', 'coto-ppo'):
            if algo in given:
                training[algo] = given[algo]
                continue
            run_dir = args.runs_dir / f'{algo}-s{args.seed}'
            finished = False if args.skip_training else _train(algo, args, run_dir, deadline)
            policy = run_dir / 'policy.pt'
            if not policy.is_file():
                print(f'coto table1: {policy} does not exist yet: train first (without --skip-training)',
                      file=sys.stderr)
                return 2
            steps = int(Checkpointer(run_dir).load()['algorithm']['env_steps'])
            finished = steps >= args.steps
            training[algo] = {'finished': finished, 'env_steps': steps, 'policy': str(policy),
                              'sha256': sha256_of(policy)}
        cells = {}
        for row in ROWS:
            policy = Path(training[row.policy_run]['policy']) if row.policy_run else None
            for deterministic in ((True,) if row.mode == 'to' else (False, True)):
                cells[(row.name, deterministic)] = _evaluate(row, deterministic, args, policy)
    except (ValueError, CheckpointError) as error:
        print(f'coto table1: {error}', file=sys.stderr)
        return 2
    md_path, csv_path = write_table(cells, training, args)
    print(md_path.read_text())
    print(json.dumps({'table': str(md_path), 'csv': str(csv_path),
                      'finished': all(info['finished'] for info in training.values()),
                      'rows': {f"{name}|{'det' if det else 'sto'}": round(s['reward_mean'], 3)
                               for (name, det), s in cells.items()}}))
    return 0

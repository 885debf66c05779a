"""`coto train`: in-process training (no middleware), resumable.

  coto train --algo ppo      --steps 1000000 --seed 0 --out runs/ppo-s0
  coto train --algo coto-ppo --steps 1000000 --seed 0 --out runs/coto-s0
  coto train --resume runs/coto-s0          # continues exactly where the run stopped

A CoTO-PPO run's learning_curve.png carries the TO alone's return as a reference line on the same footing: the
TO with the run's own planner settings and environment config, on the seeds of the run's first N training
episodes (``--to-reference-episodes N``, default 20; 0: none), evaluated once after training and cached in
RUN/to_reference.json (evaluated again only when N or the run's settings differ from the cached ones).

The training loop of each algorithm lives with its core: pure PPO in coto_learner, CoTO-PPO (which adds
the planner and the arbitration of Algorithm 1) in coto_arbiter.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ALGORITHMS = ('ppo', 'coto-ppo')
TO_REFERENCE_FILE = 'to_reference.json'
DEFAULT_TO_REFERENCE_EPISODES = 20       # ~0.5 s per 200-step TO episode in process


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from coto_learner.cli import add_train_arguments
    from coto_planner.evaluation import add_planner_arguments

    parser.add_argument('--algo', choices=ALGORITHMS, default=None,
                        help='ppo: pure PPO with a Beta policy; coto-ppo: Algorithm 1 (PPO + TO + BC). '
                             'Default ppo; with --resume, the algorithm of the resumed run')
    add_train_arguments(parser)
    from coto_cli.evaluate import add_arbitration_arguments
    add_arbitration_arguments(parser.add_argument_group('arbitration (coto-ppo only)'))
    planner = parser.add_argument_group('trajectory optimizer (coto-ppo only)')
    add_planner_arguments(planner)
    planner.add_argument('--to-reference-episodes', type=int, default=None, metavar='N',
                         help='after training, run the TO alone (this run\'s planner settings and environment) on '
                              'the seeds of the run\'s first N training episodes and draw its mean return in '
                              f'learning_curve.png; cached in RUN/{TO_REFERENCE_FILE} '
                              f'(default {DEFAULT_TO_REFERENCE_EPISODES}; 0: no reference line)')


def _algorithm_of_run(run_dir) -> str:
    from coto_learner.checkpoint import CheckpointError, Checkpointer

    try:
        return Checkpointer(run_dir).load().get('metadata', {}).get('algo', 'ppo')
    except CheckpointError:
        return 'ppo'  # the trainer reports the unreadable checkpoint with its own message


def to_reference(run_dir: Path, episodes: int, progress: bool = False) -> dict[str, Any]:
    """The TO alone on the same footing as the CoTO-PPO run in ``run_dir``: its planner settings and environment
    config (from the run's checkpoint), on the seeds of its first ``episodes`` training episodes. Cached in
    ``run_dir/to_reference.json``; evaluated again when the episodes or the settings differ."""
    from coto_learner.checkpoint import Checkpointer
    from coto_planner.config import PlannerConfig
    from coto_planner.to_controller import TOController
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv
    from coto_config.loading import load_dataclass
    from coto_sim.rollout import run_episodes, training_episode_seed

    from coto_planner.evaluation import in_process_planner_config

    trainer = Checkpointer(run_dir).load()['trainer']
    env_config = dict(trainer.get('env_kwargs') or {})
    planner = env_config.pop('planner', None)
    for arbitration_only in ('rl_margin', 'comparison'):      # make_coto_carflagrun's, not the environment's
        env_config.pop(arbitration_only, None)
    seed = int(trainer['seed'])
    # What decides the numbers, as JSON holds it (tuples become lists), so a cached file compares equal.
    key = json.loads(json.dumps({'episodes': episodes, 'train_seed': seed,
                                 'seeds': [training_episode_seed(seed, i) for i in range(episodes)],
                                 'planner': planner, 'env_config': env_config}))
    cache = Path(run_dir) / TO_REFERENCE_FILE
    if cache.exists():
        try:
            cached = json.loads(cache.read_text())
        except ValueError:
            cached = {}
        if {name: cached.get(name) for name in key} == key:
            return cached
    # The planner exactly as the run's environments built it (coto_arbiter.coto_env.make_coto_carflagrun).
    config = load_dataclass(PlannerConfig, dict(planner)) if planner else in_process_planner_config()
    env = CarFlagRunEnv(load_dataclass(CarFlagRunConfig, dict(env_config)))
    try:
        results = run_episodes(env, TOController(config), key['seeds'], progress=progress,
                               description='TO alone (reference line)')
    finally:
        env.close()
    returns = [float(result.episode_return) for result in results]
    reference = {**key, 'returns': returns, 'mean_return': sum(returns) / len(returns),
                 'what': 'episode return [m] of the TO alone (deterministic) with this run\'s planner settings and '
                         'environment config, on the seeds of its first training episodes',
                 'command': f'coto train --resume {run_dir} --to-reference-episodes {episodes}'}
    partial = cache.with_suffix('.json.partial')           # a kill while writing leaves no half a cache
    partial.write_text(json.dumps(reference, indent=2) + '\n')
    partial.replace(cache)
    return reference


def reference_label(reference: dict[str, Any]) -> str:
    n = reference['episodes']
    return (f"TO alone: {reference['mean_return']:.2f} m, mean of {n} episode{'s' if n != 1 else ''}\n"
            f"(this run's first {n} training seeds and planner settings)")


def draw_learning_curve(run_dir: Path, reference: dict[str, Any]) -> Path:
    """Draw ``run_dir``'s learning_curve.png again, with the TO alone's reference line."""
    from coto_learner.training_log import PNG_NAME, learning_curve_figure

    png = Path(run_dir) / PNG_NAME
    figure = learning_curve_figure(Path(run_dir) / 'progress.csv', 'CoTO-PPO on CarFlagRun',
                                   references=[(reference_label(reference), reference['mean_return'])])
    figure.savefig(png, dpi=100)
    return png


def coto_request(args: argparse.Namespace):
    """The TrainRequest of ``--algo coto-ppo``: the planner and the arbitration built from their flags, once; on a
    resume, only a flag that differs from the run's own value is refused."""
    from coto_arbiter.cli import coto_env_kwargs
    from coto_learner.cli import request_from_arguments
    from coto_planner.evaluation import planner_config_from_args, planner_flags_given

    from coto_cli.evaluate import arbitration_from_arguments

    arbitration = arbitration_from_arguments(args)
    planner = planner_config_from_args(args, in_process=True)
    extra = coto_env_kwargs(arbitration, planner)
    if args.resume is None:
        return request_from_arguments(args, extra_env_kwargs=extra)
    checks = {}
    if planner_flags_given(args):
        checks['planner'] = (' '.join(planner_flags_given(args)), extra['planner'], None)
    if args.rl_margin is not None:
        checks['rl_margin'] = ('--rl-margin', arbitration.rl_margin, 0.0)
    if args.comparison is not None:
        checks['comparison'] = ('--comparison', arbitration.comparison, 'one-step')
    return request_from_arguments(args, saved_env_kwargs=checks)


def run(args: argparse.Namespace) -> int:
    from coto_learner.checkpoint import CheckpointError

    if args.algo is None:
        args.algo = _algorithm_of_run(args.resume) if args.resume is not None else 'ppo'
    episodes = getattr(args, 'to_reference_episodes', None)
    if args.algo == 'ppo':
        from coto_planner.evaluation import planner_flags_given

        coto_only = planner_flags_given(args) + [flag for flag, dest in (
            ('--comparison', 'comparison'), ('--rl-margin', 'rl_margin'), ('--horizon-replan-steps',
                                                                           'horizon_replan_steps'),
            ('--to-reference-episodes', 'to_reference_episodes')) if getattr(args, dest, None) is not None]
        if coto_only:
            print(f'coto train: {", ".join(coto_only)} apply to --algo coto-ppo only (a pure-PPO run has no planner '
                  'or arbitration)', file=sys.stderr)
            return 2
        from coto_learner.cli import train_from_arguments
        return train_from_arguments(args)
    episodes = DEFAULT_TO_REFERENCE_EPISODES if episodes is None else episodes
    if episodes < 0:
        print(f'coto train: --to-reference-episodes must be >= 0 (0: no reference line), got {episodes}',
              file=sys.stderr)
        return 2
    try:
        request = coto_request(args)
    except (ValueError, CheckpointError) as error:
        print(f'coto train: {error}', file=sys.stderr)
        return 2
    from coto_arbiter.cli import run_train as run_coto_train
    code = run_coto_train(request)
    run_dir = request.out_dir
    from coto_learner.training_log import PNG_NAME
    if code != 0 or episodes == 0 or not (run_dir / PNG_NAME).exists():
        return code                   # no curve was drawn (no update yet), or no reference asked for
    try:
        draw_learning_curve(run_dir, to_reference(run_dir, episodes, progress=request.progress))
    except (CheckpointError, ValueError, OSError) as error:
        print(f'coto train: learning_curve.png keeps no TO reference line: {error}', file=sys.stderr)
        return 1
    return code

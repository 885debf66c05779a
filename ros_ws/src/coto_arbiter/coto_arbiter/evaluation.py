"""What `coto evaluate` runs, as one typed configuration, and the run: a controller on evaluation episodes.

:class:`EvaluationConfig` is built once at the top (``coto evaluate``'s flags, a study's variant, ``coto table1``,
``coto never-worse``) and handed down; the cache of evaluations (``coto_cli.eval_cache``) keys on it::

    config = EvaluationConfig(ArbitrationConfig(mode='coto', comparison='horizon'),
                              EvaluationEpisodes(episode_set='test', trials=100), policy='results/ppo/policy.pt',
                              deterministic=True, planner=in_process_planner_config(progress))
    summary = evaluate(config, out_dir)

Episodes use ``coto_sim.rollout.evaluation_seeds``, which no training run ever draws, so an evaluation never
replays a training episode; the development set (``dev``) is for screening and tuning, the test set (``test``) for
claims.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from coto_planner.config import PlannerConfig
from coto_planner.evaluation import in_process_planner_config
from coto_sim.car_flag_run import CarFlagRunConfig
from coto_sim.rollout import EvaluationEpisodes

from coto_arbiter.arbitration import Mode
from coto_arbiter.arbitration_config import ArbitrationConfig


@dataclass(frozen=True)
class EvaluationConfig:
    """One evaluation: who drives and how they are compared, on which episodes, with which policy, planner and
    environment (the planner's and the environment's settings as resolved, for in-process use)."""

    arbitration: ArbitrationConfig = field(default_factory=ArbitrationConfig)
    episodes: EvaluationEpisodes = field(default_factory=EvaluationEpisodes)
    policy: Optional[str] = None                 # policy or checkpoint file (modes coto and policy)
    deterministic: bool = False                  # the policy's candidate is its distribution's mode
    planner: PlannerConfig = field(default_factory=in_process_planner_config)
    env: CarFlagRunConfig = field(default_factory=CarFlagRunConfig)

    def __post_init__(self) -> None:
        mode = self.arbitration.arbiter_mode
        if mode.needs_policy and self.policy is None:
            raise ValueError(f'mode {self.arbitration.mode} needs a policy file')
        if not mode.needs_policy and self.policy is not None:
            raise ValueError(f'mode {self.arbitration.mode} runs no policy: the policy file would be recorded '
                             f'but never used')

    @property
    def mode(self) -> Mode:
        return self.arbitration.arbiter_mode

    @property
    def is_deterministic(self) -> bool:
        """The TO has no distribution to sample: it is always evaluated deterministically (paper, Table 1)."""
        return self.deterministic or not self.mode.needs_policy

    def replace(self, **changes: Any) -> 'EvaluationConfig':
        return dataclasses.replace(self, **changes)


def make_controller(config: EvaluationConfig) -> Any:
    """The ``coto_sim.rollout.Controller`` of an evaluation: the TO, the policy, or both arbitrated."""
    from coto_planner.to_controller import TOController

    mode = config.mode
    if mode is Mode.TO:
        return TOController(config.planner)
    from coto_learner.checkpoint import load_policy

    if mode is Mode.POLICY:
        from coto_learner.cli import make_policy_controller
        return make_policy_controller(Path(config.policy), deterministic=config.deterministic)
    from coto_arbiter.in_process import CoTOController

    policy, _metadata = load_policy(Path(config.policy))
    return CoTOController(TOController(config.planner), policy, config.arbitration, deterministic=config.deterministic)


def summarise(config: EvaluationConfig, results) -> dict:
    returns = np.array([r.episode_return for r in results], dtype=float)
    goals = np.array([r.goals_reached for r in results], dtype=float)
    summary = {
        'mode': config.arbitration.mode,
        'deterministic': config.is_deterministic,
        'trials': len(results),
        'reward_mean': float(returns.mean()) if len(returns) else math.nan,
        'reward_std': float(returns.std()) if len(returns) else math.nan,
        'goals_mean': float(goals.mean()) if len(goals) else math.nan,
    }
    if config.mode is Mode.COTO:
        summary['comparison'] = config.arbitration.comparison
    shares = [r.info['policy_share'] for r in results if 'policy_share' in r.info]
    if shares:
        # Pooled over every step of every episode, as the paper's "percent PPO actions".
        steps = np.array([r.steps for r in results if 'policy_share' in r.info], dtype=float)
        summary['policy_share'] = float(np.dot(shares, steps) / steps.sum())
    return summary


def write_csv(path: Path, results) -> None:
    extra_keys = sorted({key for r in results for key, value in r.info.items() if np.isscalar(value)})
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['episode', 'seed', 'episode_return', 'goals_reached', 'steps', *extra_keys])
        for index, r in enumerate(results):
            writer.writerow([index, r.seed, f'{r.episode_return:.6f}', r.goals_reached, r.steps,
                             *[r.info.get(key, '') for key in extra_keys]])


def evaluate(config: EvaluationConfig, out_dir: Path, progress: bool = True) -> dict:
    """Run ``config`` and write ``out_dir/episodes.csv`` and ``summary.json``; returns the summary (which names the
    episode set and its seeds)."""
    from coto_sim.car_flag_run import CarFlagRunEnv
    from coto_sim.rollout import run_episodes

    controller = make_controller(config)
    seeds = config.episodes.seeds()
    env = CarFlagRunEnv(config.env)
    started = time.perf_counter()
    try:
        results = run_episodes(env, controller, seeds, progress=progress,
                               description=f'{config.arbitration.mode} on {config.episodes.episode_set}')
    finally:
        env.close()
    summary = summarise(config, results)
    csv_path = Path(out_dir) / 'episodes.csv'
    write_csv(csv_path, results)
    summary.update({'policy': str(config.policy) if config.policy else None, 'first_seed': int(seeds[0]),
                    'episode_set': config.episodes.episode_set, 'seeds': config.episodes.describe(),
                    'csv': str(csv_path), 'wall_time_s': round(time.perf_counter() - started, 2)})
    (Path(out_dir) / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary

"""Pure-PPO trainer (the paper's baseline) on CarFlagRun, resumable bit for bit.

    train(PPOConfig(), 'runs/ppo-s0', steps=1_000_000, seed=0)
    train(PPOConfig(), 'runs/ppo-s0', steps=1_000_000, seed=0, resume=True)   # continues where it stopped

Per update: ``n_steps`` environment steps (split over ``num_envs`` environments stepped in lock step), PPO on
them, a CSV row + TensorBoard scalars, then a checkpoint (``checkpoint.pt``) and a policy file (``policy.pt``).
At the end, ``learning_curve.png``.

Exact resume. The checkpoint holds the weights, normaliser, optimiser, counters and RNG states, and for each
environment the seed of its current episode and the actions taken in it so far. Resuming resets each
environment with that seed and replays those actions: since an episode is a deterministic function of its seed
and actions, the environment is back in the very state it was in (checked against the saved observation), so
the resumed run produces the same numbers as an uninterrupted one.

Pieces the CoTO-PPO trainer reuses: :class:`~coto_learner.envs.EnvRunner` (lock-step environments with replayable episodes),
:class:`EpisodeTracker`, :class:`~coto_learner.training_log.TrainingLogger`,
:class:`~coto_learner.checkpoint.Checkpointer`.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from .algorithm import PPOAlgorithm
from .buffer import BCDataset, RolloutBuffer, route_step
from .checkpoint import CheckpointError, Checkpointer, restore_rng
from .config import PPOConfig
from .envs import ARBITRATION_KEY, EnvFactory, EnvRunner, EnvSlot, make_carflagrun  # noqa: F401 (re-exported for the CoTO trainer)
from .policy import BetaPolicy
from .training_log import PNG_NAME, EpisodeTracker, TrainingLogger, plot_learning_curve  # noqa: F401 (EpisodeTracker re-exported)

log = logging.getLogger(__name__)


def episode_seed(train_seed: int, episode_index: int) -> int:
    from coto_sim.rollout import training_episode_seed
    return training_episode_seed(train_seed, episode_index)


# --- the trainer ---------------------------------------------------------------------------------------------
def train(config: PPOConfig, out_dir: str | Path, steps: int, seed: int = 0, resume: bool = False,
          num_envs: int = 1, env_factory: EnvFactory = make_carflagrun, env_kwargs: dict[str, Any] | None = None,
          seed_fn: Callable[[int, int], int] = episode_seed, progress: bool = True, tensorboard: bool = True,
          plot: bool = True, stop_after_updates: int | None = None, algo_name: str = 'ppo',
          stop_after_seconds: float | None = None, snapshot_every: int = 0,
          stop_at_steps: int | None = None) -> dict[str, Any]:
    """Train pure PPO for ``steps`` environment steps in total (rounded up to whole updates) into ``out_dir``.

    ``resume=True`` continues the run saved in ``out_dir``; its seed, config, number of environments and
    environment settings come from the checkpoint (``steps`` may extend it; the lr schedule then follows
    the new total, which makes the continuation differ from a run started with that total).
    ``stop_after_updates`` stops early after that many updates of this call (tests; interrupted runs);
    ``stop_after_seconds`` after the first update that ends later than that (a bounded share of a session).
    ``stop_at_steps`` stops once the run has that many steps, resumable, its schedule still that of ``steps``
    (the first 300k steps of a 1M-step run, say, to compare seeds at a budget and extend them later).
    ``snapshot_every`` > 0 also keeps the untrained policy and the policy each time training passes a multiple
    of that many steps, as ``snapshots/policy-<steps>.pt`` (to evaluate the run along its way; ``policy.pt`` is always the latest).
    Returns a summary (steps, updates, last statistics, paths).

    CoTO-PPO (Algorithm 1) runs through this same loop: its environment (``coto_arbiter.coto_env``) reports
    in ``info['arbitration']`` whether the policy's action was executed. Policy-chosen steps go to the PPO
    buffer; a taken-over step cuts the policy's stretch (bootstrapped with the value of the state after the
    cut) and becomes a BC pair ``(s, a_TO)``; each update is PPO on the buffer, then BC on those pairs.
    """
    out_dir = Path(out_dir)
    checkpointer = Checkpointer(out_dir)
    state = None
    if resume:
        if not checkpointer.exists():
            raise CheckpointError(f'{checkpointer.checkpoint_path}: no such file (nothing to resume)')
        state = checkpointer.load()
        trainer_state = state['trainer']
        config = PPOConfig.from_dict(state['config'])
        seed = int(trainer_state['seed'])
        num_envs = int(trainer_state['num_envs'])
        env_kwargs = dict(trainer_state['env_kwargs'])
        if int(steps) != config.total_steps:
            log.warning('resuming with --steps %d instead of %d: the lr schedule changes', steps, config.total_steps)
    elif checkpointer.exists():
        raise ValueError(f'{out_dir} already holds a run (checkpoint.pt): resume it (coto train --resume '
                         f'{out_dir}) or choose another output directory')
    if steps < 1:
        raise ValueError(f'steps must be >= 1, got {steps}')
    if snapshot_every < 0:
        raise ValueError(f'snapshot_every must be >= 0 (0: no snapshots), got {snapshot_every}')
    if config.n_steps % num_envs:
        raise ValueError(f'n_steps={config.n_steps} is not divisible by num_envs={num_envs}')
    config = config.replace(total_steps=int(steps))
    env_kwargs = dict(env_kwargs or {})
    torch.set_num_threads(config.torch_threads)

    runner = EnvRunner(env_factory, env_kwargs, num_envs, lambda k: seed_fn(seed, k))
    try:
        obs_space, act_space = runner.observation_space, runner.action_space
        if state is None:
            torch.manual_seed(seed)
            policy = BetaPolicy(int(np.prod(obs_space.shape)), act_space.low, act_space.high,
                                hidden_sizes=config.hidden_sizes, obs_clip=config.obs_clip,
                                action_eps=config.action_eps, normalize_observation=config.normalize_observation)
            algo = PPOAlgorithm(policy, config, seed=seed)
            tracker = EpisodeTracker()
            runner.start()
            wall_before = 0.0
        else:
            policy = BetaPolicy.from_spec(state['policy_spec'])
            policy.load_state_dict(state['policy_state'])
            algo = PPOAlgorithm(policy, config, seed=seed)
            algo.load_state_dict(state['algorithm'])
            tracker = EpisodeTracker()
            tracker.load_state(state['trainer']['episodes'])
            runner.restore(state['trainer']['envs'])
            wall_before = float(state['trainer']['wall_time'])
            restore_rng(state['rng'])  # last: building the policy above consumed random numbers
        policy.eval()
        logger = TrainingLogger(out_dir, resume_update=algo.ppo_updates if state is not None else None,
                                tensorboard=tensorboard)
        steps_per_env = config.n_steps // num_envs
        total_updates = -(-int(steps) // config.n_steps)
        metadata = {'algo': algo_name, 'env': getattr(env_factory, '__qualname__', str(env_factory)),
                    'env_kwargs': env_kwargs, 'seed': seed}
        if state is None and snapshot_every:
            # The untrained policy too: "never worse than the TO" is claimed from step 0.
            checkpointer.save_snapshot(policy, 0, policy_version=0, metadata=metadata)
        started = time.perf_counter()
        done_now = 0
        stats: dict[str, float] = {}
        from tqdm.auto import tqdm
        with tqdm(total=total_updates * config.n_steps, initial=algo.env_steps, disable=not progress,
                  unit='step', desc=algo_name, smoothing=0.05) as bar:
            while algo.ppo_updates < total_updates:
                if stop_after_updates is not None and done_now >= stop_after_updates:
                    break
                if stop_after_seconds is not None and time.perf_counter() - started >= stop_after_seconds:
                    break
                if stop_at_steps is not None and algo.env_steps >= stop_at_steps:
                    break
                t0 = time.perf_counter()
                buffer = RolloutBuffer()
                bc_pairs = BCDataset()
                policy_steps = arbitrated_steps = 0
                # ppo_samples 'all': every state is in the buffer, and in the BC pairs too; the normaliser
                # absorbs each observed state once.
                rollout_obs: list[np.ndarray] | None = [] if config.ppo_samples == 'all' else None
                for _ in range(steps_per_env):
                    obs = runner.observations
                    if rollout_obs is not None:
                        rollout_obs.append(np.asarray(obs, dtype=np.float64))
                    res = policy.act(obs)
                    for i, (next_obs, reward, terminated, truncated, info) in enumerate(runner.step(res.action)):
                        arbitration = info.get(ARBITRATION_KEY) or {}
                        route_step(buffer, bc_pairs, i, arbitration.get('chose_policy', True), obs[i],
                                   res.action[i], reward, next_obs, terminated, truncated,
                                   log_prob=res.log_prob[i], value=res.value[i],
                                   to_action=arbitration.get('other_action'),
                                   to_reward=arbitration.get('to_reward', float('nan')),
                                   rl_reward=arbitration.get('rl_reward', float('nan')),
                                   to_next_obs=arbitration.get('to_next_obs'),
                                   rl_next_obs=arbitration.get('rl_next_obs'), bc_min_gap_m=config.bc_min_gap_m,
                                   ppo_samples=config.ppo_samples)
                        if arbitration:
                            arbitrated_steps += 1
                            policy_steps += bool(arbitration['chose_policy'])
                        if 'episode' in info:
                            tracker.add(info['episode'])
                    bar.update(num_envs)
                t1 = time.perf_counter()
                stats = algo.update(buffer, bc_pairs if arbitrated_steps else None,
                                    env_steps=steps_per_env * num_envs,
                                    observations=np.concatenate(rollout_obs) if rollout_obs else None,
                                    policy_share=policy_steps / arbitrated_steps if arbitrated_steps else float('nan'))
                t2 = time.perf_counter()
                done_now += 1
                wall = wall_before + (t2 - started)
                row = {'update': algo.ppo_updates, 'env_steps': algo.env_steps, **tracker.row()}
                # A rollout the TO took over entirely has no PPO statistics: NaN, not a crash.
                row.update({k: stats.get(k, float('nan')) for k in ('policy_loss', 'value_loss', 'entropy',
                                                                     'approx_kl', 'clip_fraction',
                                                                     'explained_variance', 'learning_rate')})
                if arbitrated_steps:
                    row.update({'policy_share': policy_steps / arbitrated_steps, 'ppo_samples': len(buffer),
                                'bc_samples': len(bc_pairs), 'bc_loss': stats.get('bc_loss', float('nan'))})
                row.update({'time_elapsed': wall, 'fps': config.n_steps / (t2 - t0),
                            'rollout_seconds': t1 - t0, 'update_seconds': t2 - t1})
                logger.log(algo.env_steps, row)
                # The snapshot first: a kill between the two files must not skip it for good (a resumed run is
                # already past its step).
                if snapshot_every and algo.env_steps // snapshot_every > (algo.env_steps - config.n_steps) // snapshot_every:
                    checkpointer.save_snapshot(policy, algo.env_steps, policy_version=algo.ppo_updates,
                                               metadata=metadata)
                checkpointer.save(policy, algo, config, trainer={
                    'seed': seed, 'num_envs': num_envs, 'env_kwargs': env_kwargs, 'wall_time': wall,
                    'stop_at_steps': stop_at_steps, 'snapshot_every': snapshot_every,
                    'envs': runner.state(), 'episodes': tracker.state()}, policy_version=algo.ppo_updates,
                    metadata=metadata)
                postfix = {'ep_rew_100': f"{row['ep_reward_mean_100']:.2f}", 'kl': f"{row['approx_kl']:.4f}"}
                if 'policy_share' in row:
                    postfix['policy'] = f"{row['policy_share']:.0%}"
                bar.set_postfix(postfix)
        logger.close()
    finally:
        runner.close()
    png = None
    if plot and (out_dir / 'progress.csv').exists() and algo.ppo_updates > 0:
        title = 'pure PPO on CarFlagRun' if algo_name == 'ppo' else f'{algo_name.upper().replace("COTO", "CoTO")} on CarFlagRun'
        png = plot_learning_curve(out_dir / 'progress.csv', out_dir / PNG_NAME, title=title)
    return {'env_steps': algo.env_steps, 'updates': algo.ppo_updates, 'finished': algo.ppo_updates >= total_updates,
            'last': stats, 'checkpoint': str(checkpointer.checkpoint_path), 'policy': str(checkpointer.policy_path),
            'learning_curve': str(png) if png else None, 'episodes': tracker.episodes}

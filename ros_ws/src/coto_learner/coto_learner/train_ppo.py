"""Pure-PPO trainer (the paper's baseline) on CarFlagRun, resumable bit for bit.

    train(PPOConfig(), 'runs/ppo-s0', steps=1_000_000, seed=0)
    train(PPOConfig(), 'runs/ppo-s0', steps=1_000_000, seed=0, resume=True)   # continues where it stopped

Per update: ``n_steps`` environment steps (split over ``num_envs`` environments stepped in lock step), PPO on
them, a CSV row + TensorBoard scalars, then a checkpoint (``checkpoint.pt``) and a policy file (``policy.pt``).
At the end, ``learning_curve.png``.

The loop is split the way stable-baselines3 splits it: :func:`collect_rollout` steps the environments and
routes each step (a :class:`Rollout`), :meth:`~coto_learner.algorithm.PPOAlgorithm.update` learns from it,
:func:`progress_row` builds the update's log row; :class:`RunControl` holds what only decides when a call
stops and what it writes besides the checkpoint, none of which changes the numbers of the run.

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple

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

#: The PPO statistics of each log row; a rollout the TO took over entirely has none of them (NaN in the row).
PPO_COLUMNS = ('policy_loss', 'value_loss', 'entropy', 'approx_kl', 'clip_fraction', 'explained_variance',
               'learning_rate')


def episode_seed(train_seed: int, episode_index: int) -> int:
    from coto_sim.rollout import training_episode_seed
    return training_episode_seed(train_seed, episode_index)


# --- one update's experience ---------------------------------------------------------------------------------
@dataclass
class Rollout:
    """What one update learns from: the PPO buffer and BC pairs that :func:`route_step` filled, and its counts.

    ``arbitrated_steps`` counts the steps whose environment arbitrated (CoTO-PPO; 0 for pure PPO) and
    ``policy_steps`` those of them the policy's action won. ``observations`` holds every observed state, one
    array per lock step, when ``ppo_samples == 'all'`` (the normaliser then absorbs each state once, although
    it is in the buffer and in the BC pairs); otherwise None and the normaliser sees the buffer's states.
    ``episodes`` are the finished episodes' ``info['episode']`` records, in the order they ended.
    """

    buffer: RolloutBuffer = field(default_factory=RolloutBuffer)
    bc_pairs: BCDataset = field(default_factory=BCDataset)
    policy_steps: int = 0
    arbitrated_steps: int = 0
    observations: list[np.ndarray] | None = None
    episodes: list[dict[str, Any]] = field(default_factory=list)

    @property
    def policy_share(self) -> float:
        """The share of arbitrated steps the policy's action won; NaN when nothing was arbitrated."""
        return self.policy_steps / self.arbitrated_steps if self.arbitrated_steps else float('nan')

    def stacked_observations(self) -> np.ndarray | None:
        return np.concatenate(self.observations) if self.observations else None


def collect_rollout(runner: EnvRunner, policy: BetaPolicy, config: PPOConfig,
                    on_lock_step: Callable[[], None] | None = None) -> Rollout:
    """Step ``runner``'s environments ``config.n_steps // runner.num_envs`` times with ``policy``'s actions.

    Each environment's step is routed by :func:`~coto_learner.buffer.route_step`, the rule the learner node
    (:mod:`coto_learner.online`) applies too: an environment that arbitrates (``info['arbitration']``) says
    whether the policy's action was executed; one that does not executes it always. ``on_lock_step`` is
    called after each lock step (the progress bar).
    """
    rollout = Rollout(observations=[] if config.ppo_samples == 'all' else None)
    for _ in range(config.n_steps // runner.num_envs):
        obs = runner.observations
        if rollout.observations is not None:
            rollout.observations.append(np.asarray(obs, dtype=np.float64))
        res = policy.act(obs)
        for i, (next_obs, reward, terminated, truncated, info) in enumerate(runner.step(res.action)):
            arbitration = info.get(ARBITRATION_KEY) or {}
            route_step(rollout.buffer, rollout.bc_pairs, i, arbitration.get('chose_policy', True), obs[i],
                       res.action[i], reward, next_obs, terminated, truncated,
                       log_prob=res.log_prob[i], value=res.value[i],
                       to_action=arbitration.get('other_action'),
                       to_reward=arbitration.get('to_reward', float('nan')),
                       rl_reward=arbitration.get('rl_reward', float('nan')),
                       to_next_obs=arbitration.get('to_next_obs'),
                       rl_next_obs=arbitration.get('rl_next_obs'), bc_min_gap_m=config.bc_min_gap_m,
                       ppo_samples=config.ppo_samples, bc_pairs=config.bc_pairs)
            if arbitration:
                rollout.arbitrated_steps += 1
                rollout.policy_steps += bool(arbitration['chose_policy'])
            if 'episode' in info:
                rollout.episodes.append(info['episode'])
        if on_lock_step is not None:
            on_lock_step()
    return rollout


def learn_from(algo: PPOAlgorithm, rollout: Rollout, env_steps: int) -> dict[str, float]:
    """PPO on the rollout's buffer, then (when its environment arbitrated) BC on its pairs."""
    return algo.update(rollout.buffer, rollout.bc_pairs if rollout.arbitrated_steps else None,
                       env_steps=env_steps, observations=rollout.stacked_observations(),
                       policy_share=rollout.policy_share)


# --- one update's log row ------------------------------------------------------------------------------------
class UpdateClock(NamedTuple):
    """``time.perf_counter()`` when an update's rollout began, when it ended and when the update ended."""

    started: float
    collected: float
    updated: float


def progress_row(algo: PPOAlgorithm, tracker: EpisodeTracker, stats: dict[str, float], rollout: Rollout,
                 clock: UpdateClock, time_elapsed: float) -> dict[str, Any]:
    """The progress.csv row of the update just made (its columns in the order they are written).

    The CoTO columns (``policy_share``, sample counts, ``bc_loss``) only for a rollout that was arbitrated:
    a pure PPO log has none. ``time_elapsed`` is the run's wall time, over all its calls of :func:`train`.
    Starts the tracker's next update (:meth:`EpisodeTracker.row`).
    """
    row: dict[str, Any] = {'update': algo.ppo_updates, 'env_steps': algo.env_steps, **tracker.row()}
    row.update({k: stats.get(k, float('nan')) for k in PPO_COLUMNS})
    if rollout.arbitrated_steps:
        row.update({'policy_share': rollout.policy_share, 'ppo_samples': len(rollout.buffer),
                    'bc_samples': len(rollout.bc_pairs), 'bc_loss': stats.get('bc_loss', float('nan'))})
    row.update({'time_elapsed': time_elapsed, 'fps': algo.config.n_steps / (clock.updated - clock.started),
                'rollout_seconds': clock.collected - clock.started, 'update_seconds': clock.updated - clock.collected})
    return row


def progress_postfix(row: dict[str, Any]) -> dict[str, str]:
    """The progress bar's summary of a log row."""
    postfix = {'ep_rew_100': f"{row['ep_reward_mean_100']:.2f}", 'kl': f"{row['approx_kl']:.4f}"}
    if 'policy_share' in row:
        postfix['policy'] = f"{row['policy_share']:.0%}"
    return postfix


# --- when a call stops, and what it writes besides the checkpoint ---------------------------------------------
@dataclass(frozen=True)
class RunControl:
    """The options of :func:`train` that never change a run's numbers (see its docstring for each)."""

    stop_after_updates: int | None = None
    stop_after_seconds: float | None = None
    stop_at_steps: int | None = None
    snapshot_every: int = 0
    progress: bool = True
    tensorboard: bool = True
    plot: bool = True

    def __post_init__(self) -> None:
        if self.snapshot_every < 0:
            raise ValueError(f'snapshot_every must be >= 0 (0: no snapshots), got {self.snapshot_every}')

    def should_stop(self, updates_this_call: int, seconds_this_call: float, env_steps: int) -> bool:
        """Whether this call stops before its next update (the run stays resumable)."""
        return ((self.stop_after_updates is not None and updates_this_call >= self.stop_after_updates)
                or (self.stop_after_seconds is not None and seconds_this_call >= self.stop_after_seconds)
                or (self.stop_at_steps is not None and env_steps >= self.stop_at_steps))

    def snapshot_due(self, env_steps: int, steps_per_update: int) -> bool:
        """Whether the update that brought the run to ``env_steps`` passed a multiple of ``snapshot_every``."""
        every = self.snapshot_every
        return bool(every) and env_steps // every > (env_steps - steps_per_update) // every


# --- the trainer ---------------------------------------------------------------------------------------------
@dataclass
class _RunSettings:
    """What fixes a run's numbers: given for a new run, taken from its checkpoint on resume."""

    config: PPOConfig
    seed: int
    num_envs: int
    env_kwargs: dict[str, Any]


def _run_settings(checkpointer: Checkpointer, state: dict[str, Any] | None, requested: _RunSettings,
              steps: int) -> _RunSettings:
    """The run's settings, checked: ``requested``'s for a new run, the checkpoint's (``state``) on resume;
    either way with ``total_steps`` set to ``steps``."""
    if state is not None:
        trainer_state = state['trainer']
        settings = _RunSettings(PPOConfig.from_dict(state['config']), int(trainer_state['seed']),
                                int(trainer_state['num_envs']), dict(trainer_state['env_kwargs']))
        if int(steps) != settings.config.total_steps:
            log.warning('resuming with --steps %d instead of %d: the lr schedule changes', steps,
                        settings.config.total_steps)
    elif checkpointer.exists():
        raise ValueError(f'{checkpointer.run_dir} already holds a run (checkpoint.pt): resume it (coto train '
                         f'--resume {checkpointer.run_dir}) or choose another output directory')
    else:
        settings = requested
    if steps < 1:
        raise ValueError(f'steps must be >= 1, got {steps}')
    if settings.config.n_steps % settings.num_envs:
        raise ValueError(f'n_steps={settings.config.n_steps} is not divisible by num_envs={settings.num_envs}')
    return _RunSettings(settings.config.replace(total_steps=int(steps)), settings.seed, settings.num_envs,
                        dict(settings.env_kwargs or {}))


def _start_or_restore(runner: EnvRunner, settings: _RunSettings,
           state: dict[str, Any] | None) -> tuple[BetaPolicy, PPOAlgorithm, EpisodeTracker, float]:
    """A new run's learner and environments, or the saved ones of ``state``, and the wall time already spent.

    The order matters for resume: a new run seeds torch before building the policy; a resumed one restores
    the RNG states last, since building its policy consumed random numbers.
    """
    config, seed = settings.config, settings.seed
    tracker = EpisodeTracker()
    if state is None:
        obs_space, act_space = runner.observation_space, runner.action_space
        torch.manual_seed(seed)
        policy = BetaPolicy.from_config(int(np.prod(obs_space.shape)), act_space.low, act_space.high, config)
        algo = PPOAlgorithm(policy, config, seed=seed)
        runner.start()
        wall_before = 0.0
    else:
        policy = BetaPolicy.from_spec(state['policy_spec'])
        policy.load_state_dict(state['policy_state'])
        algo = PPOAlgorithm(policy, config, seed=seed)
        algo.load_state_dict(state['algorithm'])
        tracker.load_state(state['trainer']['episodes'])
        runner.restore(state['trainer']['envs'])
        wall_before = float(state['trainer']['wall_time'])
        restore_rng(state['rng'])
    policy.eval()
    return policy, algo, tracker, wall_before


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
    ``progress``: a progress bar; ``tensorboard``: TensorBoard scalars beside progress.csv; ``plot``: the
    learning curve at the end. Returns a summary (steps, updates, last statistics, paths).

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
    settings = _run_settings(checkpointer, state, _RunSettings(config, seed, num_envs, env_kwargs or {}), steps)
    config, seed, num_envs, env_kwargs = settings.config, settings.seed, settings.num_envs, settings.env_kwargs
    control = RunControl(stop_after_updates=stop_after_updates, stop_after_seconds=stop_after_seconds,
                         stop_at_steps=stop_at_steps, snapshot_every=snapshot_every, progress=progress,
                         tensorboard=tensorboard, plot=plot)
    torch.set_num_threads(config.torch_threads)

    runner = EnvRunner(env_factory, env_kwargs, num_envs, lambda k: seed_fn(seed, k))
    try:
        policy, algo, tracker, wall_before = _start_or_restore(runner, settings, state)
        logger = TrainingLogger(out_dir, resume_update=algo.ppo_updates if state is not None else None,
                                tensorboard=control.tensorboard)
        total_updates = -(-int(steps) // config.n_steps)
        metadata = {'algo': algo_name, 'env': getattr(env_factory, '__qualname__', str(env_factory)),
                    'env_kwargs': env_kwargs, 'seed': seed}
        if state is None and control.snapshot_every:
            # The untrained policy too: "never worse than the TO" is claimed from step 0.
            checkpointer.save_snapshot(policy, 0, policy_version=0, metadata=metadata)
        started = time.perf_counter()
        updates_this_call = 0
        stats: dict[str, float] = {}
        from tqdm.auto import tqdm
        with tqdm(total=total_updates * config.n_steps, initial=algo.env_steps, disable=not control.progress,
                  unit='step', desc=algo_name, smoothing=0.05) as bar:
            while algo.ppo_updates < total_updates and not control.should_stop(
                    updates_this_call, time.perf_counter() - started, algo.env_steps):
                rollout_started = time.perf_counter()
                rollout = collect_rollout(runner, policy, config, on_lock_step=lambda: bar.update(num_envs))
                for episode in rollout.episodes:
                    tracker.add(episode)
                collected = time.perf_counter()
                stats = learn_from(algo, rollout, env_steps=config.n_steps)
                clock = UpdateClock(rollout_started, collected, time.perf_counter())
                updates_this_call += 1
                wall = wall_before + (clock.updated - started)
                row = progress_row(algo, tracker, stats, rollout, clock, time_elapsed=wall)
                logger.log(algo.env_steps, row)
                # The snapshot first: a kill between the two files must not skip it for good (a resumed run is
                # already past its step).
                if control.snapshot_due(algo.env_steps, config.n_steps):
                    checkpointer.save_snapshot(policy, algo.env_steps, policy_version=algo.ppo_updates,
                                               metadata=metadata)
                checkpointer.save(policy, algo, config, trainer={
                    'seed': seed, 'num_envs': num_envs, 'env_kwargs': env_kwargs, 'wall_time': wall,
                    'stop_at_steps': control.stop_at_steps, 'snapshot_every': control.snapshot_every,
                    'envs': runner.state(), 'episodes': tracker.state()}, policy_version=algo.ppo_updates,
                    metadata=metadata)
                bar.set_postfix(progress_postfix(row))
        logger.close()
    finally:
        runner.close()
    png = None
    if control.plot and (out_dir / 'progress.csv').exists() and algo.ppo_updates > 0:
        title = 'pure PPO on CarFlagRun' if algo_name == 'ppo' else f'{algo_name.upper().replace("COTO", "CoTO")} on CarFlagRun'
        png = plot_learning_curve(out_dir / 'progress.csv', out_dir / PNG_NAME, title=title)
    return {'env_steps': algo.env_steps, 'updates': algo.ppo_updates, 'finished': algo.ppo_updates >= total_updates,
            'last': stats, 'checkpoint': str(checkpointer.checkpoint_path), 'policy': str(checkpointer.policy_path),
            'learning_curve': str(png) if png else None, 'episodes': tracker.episodes}

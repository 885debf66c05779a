"""Online learner: the training-mode core of the ``learner`` node (no rclpy).

It serves ``act`` from an immutable snapshot (:class:`PolicyServer`) while updates run in a background thread
on the training copy, and routes executed transitions (from one or several arbiters, keyed by stream id):

* policy-chosen (RL) -> PPO buffer, in the stream's stretch;
* TO-chosen -> BC dataset as (observation, TO action), and the stream's stretch is cut there.

A stretch is also cut when a stream's transitions are not consecutive steps of one episode (a lost or
reordered message, or a new episode). After ``update_every`` transitions (RL + TO) the buffers are swapped
for empty ones and one update (PPO, then BC, then the normaliser) runs in the background; a checkpoint of the
new weights is written, then they are served atomically with ``policy_version + 1``: a version that was ever
served is on disk.

With a checkpointer the learner also keeps the in-process trainer's logs in its run directory: one row per
update in ``progress.csv`` (and TensorBoard under ``tb/``; the same columns as ``coto train`` where they mean
the same, plus ``policy_version`` and ``stale_ppo_samples``, the policy-won samples an older version than the
one being updated produced while the previous update ran), and a policy snapshot every ``snapshot_every``
transitions in ``snapshots/``. A restarted learner continues both from its checkpoint.

Bounded memory whatever the senders do: a stream id is at most ``MAX_STREAM_ID_LENGTH`` characters and
has no NUL (checked before anything is stored), and per-stream state (the last step seen, the running
episode return) is kept for at most ``max_streams`` streams. A transition of a new stream beyond that
evicts the stream heard from least recently: its stretch is cut (bootstrapped, as for a lost message) and
its unfinished episode return is dropped from ``episode_return_mean``; should it come back, it starts
afresh. The rollout and BC data themselves are bounded by ``update_every`` (and ``bc_capacity``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Hashable, Sequence

import numpy as np

from .algorithm import PPOAlgorithm
from .buffer import BCDataset, RolloutBuffer, route_step
from .checkpoint import Checkpointer, save_policy_file
from .config import PPOConfig
from .policy import ActResult, BetaPolicy, PolicyServer
from .training_log import EpisodeTracker, TrainingLogger

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Compared:
    """What the arbitration compared at a step (coto_interfaces/Transition's fields of the same names): each
    candidate's action and simulated outcome, and the policy's log-prob and value of its own. Empty and NaN: not
    known (a transition from before these fields existed, or a step without a candidate or a simulation); the
    step is then routed on what the transition itself carries."""

    to_action: Sequence[float] = ()
    to_reward: float = math.nan
    to_next_observation: Sequence[float] = ()
    rl_action: Sequence[float] = ()
    rl_reward: float = math.nan
    rl_next_observation: Sequence[float] = ()
    rl_log_prob: float = math.nan
    rl_value: float = math.nan


#: Largest absolute value a learned-from transition may carry (observation, reward, log-prob, value).
MAX_TRANSITION_MAGNITUDE = 1e6
#: Longest stream id accepted [characters]: an arbiter's name, with room to spare.
MAX_STREAM_ID_LENGTH = 256
#: The learner's final status in its run directory, written when it stops (OnlineLearner.close).
STATUS_NAME = 'status.json'
#: Default cap on the streams whose per-stream state is kept (several arbiters per learner, not thousands).
DEFAULT_MAX_STREAMS = 64


def check_stream_id(stream: Hashable) -> None:
    """Raise ``ValueError`` for a string stream id that is too long or holds a NUL (other hashables pass:
    in-process callers key streams by environment index)."""
    if isinstance(stream, (str, bytes)):
        if len(stream) > MAX_STREAM_ID_LENGTH:
            raise ValueError(f'stream id is {len(stream)} characters, more than {MAX_STREAM_ID_LENGTH}')
        if ('\x00' if isinstance(stream, str) else b'\x00') in stream:
            raise ValueError('stream id contains a NUL character')


@dataclass
class LearnerStatusData:
    policy_version: int
    training: bool
    transitions_received: int
    ppo_buffer_size: int
    bc_buffer_size: int
    updates: int
    last_update_duration: float
    policy_share: float
    episode_return_mean: float
    checkpoint_path: str
    update_running: bool
    last_stats: dict[str, float]
    transitions_rejected: int = 0
    streams_active: int = 0
    streams_evicted: int = 0


class OnlineLearner:
    def __init__(self, policy: BetaPolicy, config: PPOConfig, *, training: bool = False, update_every: int = 2048,
                 checkpointer: Checkpointer | None = None, seed: int = 0, bc_capacity: int = 0,
                 policy_version: int = 0, algorithm_state: dict[str, Any] | None = None,
                 on_update: Callable[[int, dict[str, float]], None] | None = None,
                 max_streams: int = DEFAULT_MAX_STREAMS, trainer_state: dict[str, Any] | None = None,
                 snapshot_every: int = 0, tensorboard: bool = True) -> None:
        if update_every < 1:
            raise ValueError(f'update_every must be >= 1, got {update_every}')
        if bc_capacity < 0:
            raise ValueError(f'bc_capacity must be >= 0 (0: cleared after every update), got {bc_capacity}')
        if max_streams < 1:
            raise ValueError(f'max_streams must be >= 1, got {max_streams}')
        if snapshot_every < 0:
            raise ValueError(f'snapshot_every must be >= 0 (0: no snapshots), got {snapshot_every}')
        self.max_streams = int(max_streams)
        self.policy = policy.eval()
        self.config = config
        self.training = bool(training)
        self.update_every = int(update_every)
        self.checkpointer = checkpointer
        self.bc_capacity = int(bc_capacity)
        self.algorithm = PPOAlgorithm(policy, config, seed=seed)
        if algorithm_state is not None:
            self.algorithm.load_state_dict(algorithm_state)
        self.server = PolicyServer(policy, version=policy_version)
        self.on_update = on_update
        self._lock = threading.Lock()
        self._buffer = RolloutBuffer()
        self._dataset = BCDataset(capacity=bc_capacity or None)
        self._new_obs: list[np.ndarray] = []         # observations of this rollout (for the normaliser)
        self._pending = 0                            # transitions since the last update started
        self._policy_pending = 0
        self._last_step: dict[Hashable, tuple[int, int]] = {}
        self._episode_returns: dict[Hashable, float] = {}
        self._streams: OrderedDict[Hashable, None] = OrderedDict()   # per-stream state's keys, least recent first
        self.streams_evicted = 0
        self._thread: threading.Thread | None = None
        self.transitions_received = 0
        self.rejected = 0
        self.last_update_duration = math.nan
        self.last_policy_share = math.nan
        self.last_episode_return_mean = math.nan
        self.last_stats: dict[str, float] = {}
        self.last_error = ''
        self.checkpoint_path = ''
        # The run's log, as the in-process trainer keeps it (only with a checkpointer: it names the directory).
        trainer_state = dict(trainer_state or {})
        self.snapshot_every = int(snapshot_every)
        self._tracker = EpisodeTracker(goals=False)
        if 'episodes' in trainer_state:
            self._tracker.load_state(trainer_state['episodes'])
        self.transitions_received = int(trainer_state.get('transitions_received', 0))
        self._policy_versions: Counter[int] = Counter()  # this rollout's policy-won samples, by drawing version
        self.updates_logged = int(trainer_state.get('updates_logged', 0))    # rows of progress.csv
        self._wall_before = float(trainer_state.get('wall_time', 0.0))
        self._started = time.perf_counter()
        self._rollout_started = self._started
        self._logger = None
        if checkpointer is not None and training:
            self._logger = TrainingLogger(checkpointer.run_dir, tensorboard=tensorboard,
                                          resume_update=self.updates_logged if trainer_state else None)

    # --- acting ----------------------------------------------------------------------------------------------
    def act(self, observation: Any, deterministic: bool = False) -> tuple[ActResult, int]:
        """Thread-safe; raises ValueError for a malformed observation. Never waits for an update."""
        return self.server.act(observation, deterministic)

    @property
    def policy_version(self) -> int:
        return self.server.version

    def save_served_policy(self, path: str | Path, metadata: dict[str, Any] | None = None) -> int:
        """Write the policy ``act`` serves now to ``path`` (a policy file, as ``coto train`` writes them) while
        training goes on; returns its version. ValueError, with what is wrong, for a path that cannot be one."""
        path = Path(path)
        if path.suffix != '.pt':
            raise ValueError(f'{path}: a policy file ends in .pt')
        if path.is_dir():
            raise ValueError(f'{path} is a directory, expected a .pt file to write')
        policy, version = self.server.snapshot()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            save_policy_file(path, policy, version, metadata={'saved_by': 'learner node', **(metadata or {})})
        except OSError as error:
            raise ValueError(f'cannot write {path}: {error.strerror or error}') from None
        return version

    # --- transitions -----------------------------------------------------------------------------------------
    def add_transition(self, stream: Hashable, chose_policy: bool, observation: Any, action: Any, reward: float,
                       next_observation: Any, terminated: bool, truncated: bool, log_prob: float = math.nan,
                       value: float = math.nan, episode: int | None = None, step: int | None = None,
                       policy_version: int | None = None, compared: Compared | None = None) -> bool:
        """Route one executed transition. Returns True when it started an update. Raises ValueError on a
        malformed transition (a stream id too long or with a NUL, wrong sizes, non-finite numbers, an RL
        step without log-prob/value); a rejected transition changes nothing but ``rejected``.
        ``policy_version``: the version that produced an RL step's log-prob and value (counted as stale
        when older than the version the update that learns from it starts from). ``compared``: what the
        arbitration compared, which the learner options need (the TO-baselined advantage, BC only where the TO
        won clearly, every proposal as a PPO sample): with it a step is routed exactly as the in-process trainer
        routes it (:func:`coto_learner.buffer.route_step` with the policy's proposal and the TO's outcome)."""
        try:
            return self._add_transition(stream, chose_policy, observation, action, reward, next_observation,
                                        terminated, truncated, log_prob, value, episode, step, policy_version,
                                        compared or Compared())
        except ValueError:
            with self._lock:
                self.rejected += 1
            raise

    def _compared(self, compared: Compared) -> dict[str, Any]:
        """``compared`` checked as a transition's own fields are: each given vector of the right size and finite,
        no number beyond MAX_TRANSITION_MAGNITUDE; what is empty or NaN is None or NaN (not known)."""
        known: dict[str, Any] = {}
        sizes = {'to_action': self.policy.act_dim, 'rl_action': self.policy.act_dim,
                 'to_next_observation': self.policy.obs_dim, 'rl_next_observation': self.policy.obs_dim}
        for name, size in sizes.items():
            vector = np.asarray(getattr(compared, name), dtype=np.float64).reshape(-1)
            if vector.size == 0:
                known[name] = None
                continue
            if vector.size != size or not np.all(np.isfinite(vector)):
                raise ValueError(f'{name} must be empty or {size} finite numbers, got {vector.tolist()[:8]}')
            if np.max(np.abs(vector)) > MAX_TRANSITION_MAGNITUDE:
                raise ValueError(f'{name} has a magnitude beyond the {MAX_TRANSITION_MAGNITUDE:g} a transition may '
                                 'carry to be learned from')
            known[name] = vector
        for name in ('to_reward', 'rl_reward', 'rl_log_prob', 'rl_value'):
            number = float(getattr(compared, name))
            if math.isinf(number) or (math.isfinite(number) and abs(number) > MAX_TRANSITION_MAGNITUDE):
                raise ValueError(f'{name} must be finite and within {MAX_TRANSITION_MAGNITUDE:g} (or NaN: not known), '
                                 f'got {number}')
            known[name] = number
        return known

    def _add_transition(self, stream: Hashable, chose_policy: bool, observation: Any, action: Any, reward: float,
                        next_observation: Any, terminated: bool, truncated: bool, log_prob: float, value: float,
                        episode: int | None, step: int | None, policy_version: int | None,
                        compared: Compared) -> bool:
        check_stream_id(stream)     # first: nothing of an oversized id is kept, not even in a message
        if not self.training:
            raise ValueError('the learner is not in training mode (parameter training:=true)')
        obs = self.policy.check_observation(observation)
        next_obs = self.policy.check_observation(next_observation)
        act = np.asarray(action, dtype=np.float64).reshape(-1)
        if obs.ndim != 1 or next_obs.ndim != 1:
            raise ValueError('a transition carries one observation, not a batch')
        if act.shape != (self.policy.act_dim,):
            raise ValueError(f'action must be {self.policy.act_dim} finite numbers, got {act.size}')
        if not np.all(np.isfinite(act)):
            raise ValueError(f'action must be {self.policy.act_dim} finite numbers, got {act.tolist()}')
        if not math.isfinite(reward):
            raise ValueError(f'reward is not finite: {reward}')
        if chose_policy and not (math.isfinite(log_prob) and math.isfinite(value)):
            raise ValueError('a policy-chosen transition needs the finite log_prob and value of its policy')
        # Finite is not enough to learn from: one reward of 1e300 overflows the advantages and the observation
        # normaliser, and every later action would be NaN (found by fuzzing). No real step comes near this.
        magnitudes = {'observation': np.max(np.abs(obs)), 'next_observation': np.max(np.abs(next_obs)),
                      'reward': abs(reward)}
        if chose_policy:
            magnitudes.update({'log_prob': abs(log_prob), 'value': abs(value)})
        for name, magnitude in magnitudes.items():
            if magnitude > MAX_TRANSITION_MAGNITUDE:
                raise ValueError(f'{name} has a magnitude of {magnitude:g}, beyond the {MAX_TRANSITION_MAGNITUDE:g} '
                                 'a transition may carry to be learned from')
        known = self._compared(compared)
        started = False
        with self._lock:
            self._track_stream_locked(stream)
            if episode is not None and step is not None:
                prev = self._last_step.get(stream)
                if prev is None or prev != (episode, step - 1):
                    self._buffer.cut(stream)       # not the next step of the same episode: the stretch ended
                    if prev is None or prev[0] != episode:
                        self._episode_returns[stream] = 0.0
                self._last_step[stream] = (episode, step)
            if known['rl_action'] is not None and math.isfinite(known['rl_log_prob']) \
                    and math.isfinite(known['rl_value']):
                # The policy's proposal, as the in-process trainer hands it (it executed it if it won).
                act, log_prob, value = known['rl_action'], known['rl_log_prob'], known['rl_value']
            route_step(self._buffer, self._dataset, stream, chose_policy, obs, act, reward, next_obs, terminated,
                       truncated, log_prob=log_prob, value=value, to_action=known['to_action'],
                       to_reward=known['to_reward'], rl_reward=known['rl_reward'],
                       to_next_obs=known['to_next_observation'], rl_next_obs=known['rl_next_observation'],
                       bc_min_gap_m=self.config.bc_min_gap_m, ppo_samples=self.config.ppo_samples,
                       bc_pairs=self.config.bc_pairs)
            self._policy_pending += bool(chose_policy)
            if chose_policy and policy_version is not None:
                self._policy_versions[int(policy_version)] += 1
            self._new_obs.append(obs)
            self._episode_returns[stream] = self._episode_returns.get(stream, 0.0) + float(reward)
            if terminated or truncated:
                self._tracker.add({'return': self._episode_returns.pop(stream)})
                self._last_step.pop(stream, None)
                self._streams.pop(stream, None)
            self._pending += 1
            self.transitions_received += 1
            if self._pending >= self.update_every and self._thread is None:
                self._start_update_locked()
                started = True
        return started

    def _track_stream_locked(self, stream: Hashable) -> None:
        """Mark ``stream`` as heard from now; beyond ``max_streams``, forget the least recent one (lock held)."""
        if stream in self._streams:
            self._streams.move_to_end(stream)
            return
        self._streams[stream] = None
        while len(self._streams) > self.max_streams:
            idle, _ = self._streams.popitem(last=False)
            self._last_step.pop(idle, None)
            self._episode_returns.pop(idle, None)
            self._buffer.cut(idle)     # its stretch ends here, as for a lost message
            self.streams_evicted += 1

    @property
    def update_running(self) -> bool:
        return self._thread is not None

    def _start_update_locked(self) -> None:
        """Swap the collected data for empty containers and start one update thread (lock held)."""
        buffer, self._buffer = self._buffer, RolloutBuffer()
        if self.bc_capacity:
            dataset = BCDataset()                 # the persistent dataset keeps growing: train on a copy
            for o, a in zip(self._dataset.obs, self._dataset.actions):
                dataset.add(o, a)
        else:
            dataset, self._dataset = self._dataset, BCDataset()
        new_obs, self._new_obs = self._new_obs, []
        n, policy_chosen = self._pending, self._policy_pending
        self._pending = self._policy_pending = 0
        # Stale: drawn by an older version than the one this update starts from (the latest published).
        stale = sum(count for version, count in self._policy_versions.items() if version < self.server.version)
        self._policy_versions = Counter()
        self.last_policy_share = policy_chosen / n if n else math.nan
        episodes = self._tracker.row()        # the episodes finished in this rollout, and the running window
        self.last_episode_return_mean = episodes['ep_reward_mean']
        now = time.perf_counter()
        row = {**episodes, 'transitions': n, 'policy_share': self.last_policy_share, 'ppo_samples': len(buffer),
               'bc_samples': len(dataset), 'stale_ppo_samples': stale, 'rollout_seconds': now - self._rollout_started,
               'fps': n / (now - self._rollout_started) if now > self._rollout_started else math.nan}
        self._rollout_started = now
        self._thread = threading.Thread(target=self._run_update,
                                        args=(buffer, dataset, np.stack(new_obs), n, row),
                                        name='learner-update', daemon=True)
        self._thread.start()

    def _run_update(self, buffer: RolloutBuffer, dataset: BCDataset, new_obs: np.ndarray, n: int,
                    row: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        done: tuple[int, dict[str, float]] | None = None
        try:
            stats = self.algorithm.update(buffer, dataset if len(dataset) else None, env_steps=n,
                                          observations=new_obs, policy_share=self.last_policy_share)
            version = self.server.version + 1
            stats['policy_share'] = self.last_policy_share
            self.last_stats = stats
            checkpoint_path = self.checkpoint_path
            if self.checkpointer is not None:
                # On disk before it is served: every version an arbiter drove with is one a restarted learner
                # resumes from (served first, a kill before the checkpoint would give a second, different
                # policy the same version number after the restart).
                self._log_update(version, stats, row, time.perf_counter() - t0)
                checkpoint_path = str(self.checkpointer.checkpoint_path)
            with self._lock:      # status() reports the served version and its checkpoint together
                self.checkpoint_path = checkpoint_path
                self.server.publish(self.policy, version)   # atomic swap: act() sees old or new weights, never a mix
            self.last_error = ''
            done = (version, stats)
        except Exception as exc:  # an update must never take the node down; it is reported in the status
            log.exception('learner update failed')
            self.last_error = f'{type(exc).__name__}: {exc}'
        finally:
            self.last_update_duration = time.perf_counter() - t0
            try:
                if done is not None and self.on_update is not None:
                    self.on_update(*done)
            except Exception:   # e.g. the node's context already shut down: the learner must not stay "updating"
                log.exception('learner on_update callback failed')
            finally:
                with self._lock:  # transitions kept arriving meanwhile: the next update may be due already
                    self._thread = None
                    if self._pending >= self.update_every:
                        self._start_update_locked()

    def _log_update(self, version: int, stats: dict[str, float], row: dict[str, Any], update_seconds: float) -> None:
        """The update's log row, its snapshot when one is due, then the checkpoint (update thread; in this order,
        as the in-process trainer: a kill between two files never skips a row or a snapshot for good)."""
        steps = self.algorithm.env_steps
        self.updates_logged += 1      # every update, also one without PPO samples (ppo_updates counts those not)
        log_row = {'update': self.updates_logged, 'env_steps': steps, 'policy_version': version,
                   **{k: row[k] for k in ('episodes', 'ep_reward_mean', 'ep_reward_mean_100')}}
        log_row.update({k: stats.get(k, math.nan) for k in ('policy_loss', 'value_loss', 'entropy', 'approx_kl',
                                                             'clip_fraction', 'explained_variance', 'learning_rate')})
        log_row.update({k: row[k] for k in ('policy_share', 'ppo_samples', 'bc_samples')})
        log_row['bc_loss'] = stats.get('bc_loss', math.nan)
        log_row['stale_ppo_samples'] = row['stale_ppo_samples']
        log_row.update({'time_elapsed': self._wall_before + time.perf_counter() - self._started, 'fps': row['fps'],
                        'rollout_seconds': row['rollout_seconds'], 'update_seconds': update_seconds})
        if self._logger is not None:
            self._logger.log(steps, log_row)
        metadata = {'algo': 'online', 'node': 'learner'}
        if self.snapshot_every and steps // self.snapshot_every > (steps - row['transitions']) // self.snapshot_every:
            self.checkpointer.save_snapshot(self.policy, steps, policy_version=version, metadata=metadata)
        with self._lock:
            trainer = {'transitions_received': self.transitions_received, 'episodes': self._tracker.state(),
                       'wall_time': log_row['time_elapsed'], 'updates_logged': self.updates_logged}
        self.checkpointer.save(self.policy, self.algorithm, self.config, trainer=trainer,
                               policy_version=version, metadata=metadata)

    def close(self, timeout: float | None = None) -> bool:
        """Wait for a running update (at most ``timeout`` s), close the log (TensorBoard files) and, with a
        checkpointer, write the final status to ``status.json`` beside it: what the learner received and served
        up to its very end, which a recording's last ``learner_status`` (up to a status period earlier) may not
        hold. Returns False when the update was still running."""
        finished = self.wait_for_update(timeout)
        if self._logger is not None:
            self._logger.close()
        if self.checkpointer is not None and self.training:
            status = dataclasses.asdict(self.status())
            path = self.checkpointer.run_dir / STATUS_NAME
            tmp = path.with_suffix('.json.tmp')
            tmp.write_text(json.dumps(status, indent=1, default=float) + '\n')
            os.replace(tmp, path)
        return finished

    def wait_for_update(self, timeout: float | None = None) -> bool:
        """Block until no update is running (tests, shutdown). Returns False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            thread = self._thread
            if thread is None:
                return True
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            thread.join(remaining)
            if deadline is not None and time.monotonic() >= deadline and thread.is_alive():
                return False

    def status(self) -> LearnerStatusData:
        with self._lock:
            return LearnerStatusData(
                policy_version=self.server.version, training=self.training,
                transitions_received=self.transitions_received, ppo_buffer_size=len(self._buffer),
                bc_buffer_size=len(self._dataset), updates=self.algorithm.ppo_updates,
                last_update_duration=self.last_update_duration, policy_share=self.last_policy_share,
                episode_return_mean=self.last_episode_return_mean, checkpoint_path=self.checkpoint_path,
                update_running=self.update_running, last_stats=dict(self.last_stats),
                transitions_rejected=self.rejected, streams_active=len(self._streams),
                streams_evicted=self.streams_evicted)

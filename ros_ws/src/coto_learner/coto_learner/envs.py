"""Environments stepped in lock step for the trainers, with replayable episodes (exact resume).

Kept free of torch at import time: ``spawn`` workers import this module only, so they start fast.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

log = logging.getLogger(__name__)

EnvFactory = Callable[..., Any]

#: An environment whose steps another controller may take over (CoTO-PPO's arbitration, design.md §4) reports each
#: step in ``info[ARBITRATION_KEY]``: ``{'chose_policy': bool, 'other_action': array, ...}``. The trainer puts
#: policy-chosen steps in the PPO buffer and turns taken-over steps into cuts plus BC pairs (s, other_action).
ARBITRATION_KEY = 'arbitration'


def make_carflagrun(**env_config: Any):
    """CarFlagRun with ``CarFlagRunConfig`` fields from ``env_config`` (module-level: picklable for workers)."""
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv
    from coto_config.loading import load_dataclass
    return CarFlagRunEnv(load_dataclass(CarFlagRunConfig, dict(env_config)))


def _env_worker(conn, factory: EnvFactory, env_kwargs: dict[str, Any]) -> None:
    env = factory(**env_kwargs)
    prepare = getattr(env, 'prepare_next_step', None)
    try:
        while True:
            cmd, args = conn.recv()
            if cmd == 'close':
                break
            try:
                conn.send(('ok', _env_command(env, cmd, args)))
            except Exception as exc:  # reported to the trainer, which raises it
                conn.send(('error', f'{type(exc).__name__}: {exc}'))
                continue
            if cmd in ('reset', 'step', 'replay') and prepare is not None:
                # While the trainer evaluates the policy, do the part of the next step that does not need
                # its action (CoTO: the trajectory optimizer's solve). Same result, just earlier.
                prepare()
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        env.close()
        conn.close()


def _env_command(env: Any, cmd: str, args: tuple) -> Any:
    if cmd == 'reset':
        obs, _ = env.reset(seed=int(args[0]))
        return np.asarray(obs, dtype=np.float64)
    if cmd == 'step':
        obs, reward, terminated, truncated, info = env.step(args[0])
        return (np.asarray(obs, dtype=np.float64), float(reward), bool(terminated), bool(truncated),
                int(info.get('goals_reached', 0)), info.get(ARBITRATION_KEY))
    if cmd == 'replay':
        obs, _ = env.reset(seed=int(args[0]))
        for a in args[1]:
            obs, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                raise RuntimeError('replayed actions end the episode early')
        return np.asarray(obs, dtype=np.float64)
    if cmd == 'spaces':
        return env.observation_space, env.action_space
    if cmd == 'call':
        return getattr(env, args[0])(*args[1])
    raise ValueError(f'unknown env command {cmd!r}')


@dataclass
class EnvSlot:
    """The episode an environment is in: enough to rebuild it exactly (seed + actions so far)."""

    episode_index: int
    seed: int
    obs: np.ndarray
    actions: list[np.ndarray] = field(default_factory=list)
    episode_return: float = 0.0

    def state(self) -> dict[str, Any]:
        import torch  # checkpoints hold tensors (weights-only loadable), not numpy arrays
        acts = np.stack(self.actions) if self.actions else np.zeros((0, 0))
        return {'episode_index': self.episode_index, 'seed': self.seed, 'obs': torch.from_numpy(self.obs.copy()),
                'actions': torch.from_numpy(acts), 'episode_return': self.episode_return}


class EnvRunner:
    """``num_envs`` environments stepped in lock step: in this process (1) or one worker process each (>1).

    Episode ``k`` of the run (counted over all environments, assigned in environment order as episodes end)
    uses seed ``seed_fn(k)``, so the sequence of episodes does not depend on process timing.
    """

    def __init__(self, factory: EnvFactory, env_kwargs: dict[str, Any] | None, num_envs: int,
                 seed_fn: Callable[[int], int]) -> None:
        if num_envs < 1:
            raise ValueError(f'num_envs must be >= 1, got {num_envs}')
        self.num_envs = num_envs
        self.seed_fn = seed_fn
        self._env_kwargs = dict(env_kwargs or {})
        self._local = None
        self._conns: list[Any] = []
        self._procs: list[Any] = []
        if num_envs == 1:
            self._local = factory(**self._env_kwargs)
        else:
            ctx = mp.get_context('spawn')  # no fork of a process holding torch threads and PyBullet
            for _ in range(num_envs):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_env_worker, args=(child, factory, self._env_kwargs), daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
        self.observation_space, self.action_space = self._call_one(0, 'spaces')
        self.slots: list[EnvSlot] = []
        self.next_episode = 0

    # -- plumbing
    def _call_one(self, i: int, cmd: str, *args: Any) -> Any:
        if self._local is not None:
            return _env_command(self._local, cmd, args)
        self._send(i, (cmd, args))
        return self._recv(i)

    def _call_all(self, cmd: str, per_env_args: Sequence[tuple]) -> list[Any]:
        if self._local is not None:
            return [_env_command(self._local, cmd, per_env_args[0])]
        for i, args in enumerate(per_env_args):
            self._send(i, (cmd, args))
        return [self._recv(i) for i in range(self.num_envs)]

    def _send(self, i: int, message: tuple) -> None:
        try:
            self._conns[i].send(message)
        except (BrokenPipeError, ConnectionError, EOFError):
            self._worker_died(i)

    def _recv(self, i: int) -> Any:
        try:
            status, value = self._conns[i].recv()
        except (BrokenPipeError, ConnectionError, EOFError):
            self._worker_died(i)
        if status == 'error':
            raise RuntimeError(f'environment worker {i}: {value}')
        return value

    def _worker_died(self, i: int) -> None:
        proc = self._procs[i]
        proc.join(timeout=1)
        raise RuntimeError(f'environment worker {i} died (exit code {proc.exitcode}); when a script starts '
                           "workers, its main code must be under `if __name__ == '__main__':`")

    def call(self, method: str, per_env_args: Sequence[tuple]) -> list[Any]:
        """``env.<method>(*args)`` in every environment (in parallel across workers), e.g. CarFlagRun's
        ``simulate`` for the CoTO trainer. The method must not change the real episode state: ``step`` keeps
        the replay log that exact resume relies on."""
        if len(per_env_args) != self.num_envs:
            raise ValueError(f'need one argument tuple per environment ({self.num_envs}), got {len(per_env_args)}')
        return self._call_all('call', [(method, tuple(args)) for args in per_env_args])

    # -- episodes
    def start(self) -> None:
        """Fresh run: environment i starts episode i."""
        self.slots = []
        for i in range(self.num_envs):
            seed = self.seed_fn(i)
            self.slots.append(EnvSlot(i, seed, self._call_one(i, 'reset', seed)))
        self.next_episode = self.num_envs

    def restore(self, state: dict[str, Any]) -> None:
        """Rebuild every environment's current episode by replaying its actions from its seed."""
        slots = state['slots']
        if len(slots) != self.num_envs:
            raise ValueError(f'checkpoint has {len(slots)} environments, this run {self.num_envs}')
        results = self._call_all('replay', [(s['seed'], [a for a in s['actions'].numpy()]) for s in slots])
        self.slots = []
        for s, obs in zip(slots, results):
            saved = s['obs'].numpy()
            if not np.array_equal(obs, saved):
                log.warning('environment replay of episode %d differs from the checkpoint (max |diff| %.3g): '
                            'the environment is not deterministic, so this resume is not exact',
                            s['episode_index'], float(np.max(np.abs(obs - saved))))
            self.slots.append(EnvSlot(int(s['episode_index']), int(s['seed']), obs,
                                      [a for a in s['actions'].numpy()], float(s['episode_return'])))
        self.next_episode = int(state['next_episode'])

    def state(self) -> dict[str, Any]:
        return {'slots': [s.state() for s in self.slots], 'next_episode': self.next_episode}

    @property
    def observations(self) -> np.ndarray:
        return np.stack([s.obs for s in self.slots])

    def step(self, actions: np.ndarray) -> list[tuple[np.ndarray, float, bool, bool, dict[str, Any]]]:
        """Step every environment; finished episodes are reset (next seeds). Returns per environment
        (next_obs, reward, terminated, truncated, info) where next_obs is the step's own observation (the last
        one of the episode if it ended) and info has 'episode' = {'return', 'goals', 'length'} when it ended, and
        ARBITRATION_KEY when the environment reports one."""
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        results = self._call_all('step', [(a,) for a in actions])
        out = []
        for i, (slot, a, (obs, reward, terminated, truncated, goals, arbitration)) in enumerate(
                zip(self.slots, actions, results)):
            slot.actions.append(a.copy())
            slot.episode_return += reward
            info: dict[str, Any] = {} if arbitration is None else {ARBITRATION_KEY: arbitration}
            if terminated or truncated:
                info['episode'] = {'return': slot.episode_return, 'goals': goals, 'length': len(slot.actions),
                                   'index': slot.episode_index}
                k = self.next_episode
                self.next_episode += 1
                seed = self.seed_fn(k)
                self.slots[i] = EnvSlot(k, seed, self._call_one(i, 'reset', seed))
            else:
                slot.obs = obs
            out.append((obs, reward, terminated, truncated, info))
        return out

    def close(self) -> None:
        if self._local is not None:
            self._local.close()
            self._local = None
        for conn in self._conns:
            try:
                conn.send(('close', ()))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []

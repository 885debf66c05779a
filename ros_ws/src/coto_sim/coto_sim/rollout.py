"""Running controllers on CarFlagRun: the ``Controller`` protocol, episode results and seeds.

API (small and stable: the TO controller, the PPO controller and the CoTO arbiter build on it)::

    class Controller(Protocol):
        def reset(self, env: CarFlagRunEnv) -> None            # once per episode, after env.reset()
        def act(self, env: CarFlagRunEnv, observation) -> tuple[np.ndarray, dict]
            # -> (action [v, delta], per-step info); may call env.simulate(...) before returning
        # optional: def episode_info(self) -> dict              # merged into EpisodeResult.info

    run_episodes(env, controller, seeds, progress=True, on_step=None) -> list[EpisodeResult]
    EpisodeResult(seed, episode_return, goals_reached, steps, info)
    StepRecord(seed, step, observation, action, reward, next_observation, terminated, truncated,
               env_info, controller_info)                       # what on_step receives

Seeds: evaluation episodes come in two sets (:data:`EPISODE_SETS`). The development set ``dev`` (episode i has
seed ``1_000_000_000 + i``) is where variants are screened, traced and tuned; the test set ``test`` (seed
``1_500_000_000 + i``) is where claims are made, and nothing is tuned on it. ``evaluation_seeds(n, start,
episode_set)`` gives either. Training episodes use ``training_episode_seed(train_seed, episode_index)``, which is
always in ``[0, EVALUATION_SEED_BASE)``, so no training episode ever replays an evaluation episode; a graph group g
evaluates from ``first_seed + 100000 g`` (``coto_bringup.graph``), so development episodes of up to 5000 groups
stay below the test set.

``EpisodeResult.info`` holds, for every key whose per-step controller-info values are numbers or
booleans, their mean over the episode (e.g. an arbiter reporting ``{'chose_policy': bool}`` each step gets
the policy's share of the steps as ``info['chose_policy']``), then whatever ``controller.episode_info()`` returns.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Iterable, Optional, Protocol, runtime_checkable

import numpy as np
from tqdm.auto import tqdm

from coto_config.options import check_options, option

if TYPE_CHECKING:
    from .car_flag_run import CarFlagRunEnv

__all__ = ['Controller', 'EpisodeResult', 'StepRecord', 'run_episodes', 'EVALUATION_SEED_BASE', 'EPISODE_SETS',
           'EvaluationEpisodes',
           'TEST_SEED_BASE', 'evaluation_seeds', 'episode_set_of', 'seed_range', 'training_episode_seed']

#: Development episode i uses seed EVALUATION_SEED_BASE + i; training seeds are all below it.
EVALUATION_SEED_BASE = 1_000_000_000
#: Test episode i uses seed TEST_SEED_BASE + i: claims are made there, nothing is tuned there.
TEST_SEED_BASE = 1_500_000_000
#: The evaluation episode sets: name -> the seed of its episode 0. ``dev``: screen, trace and tune here;
#: ``test``: report here, once per configuration.
EPISODE_SETS = {'dev': EVALUATION_SEED_BASE, 'test': TEST_SEED_BASE}
#: Episodes a set can hold before it would reach the next one (the seeds are disjoint).
EPISODE_SET_SIZE = TEST_SEED_BASE - EVALUATION_SEED_BASE


@runtime_checkable
class Controller(Protocol):
    """Chooses an action each control step. ``act`` may shadow-simulate with ``env.simulate``."""

    def reset(self, env: 'CarFlagRunEnv') -> None:
        """Prepare for a new episode (called after ``env.reset``)."""

    def act(self, env: 'CarFlagRunEnv', observation: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Return the action ``[v, delta]`` for ``observation`` and a per-step info dict."""


@dataclass
class EpisodeResult:
    """Summary of one episode."""

    seed: int
    episode_return: float        # sum of rewards (metres of progress towards the flags with gamma_s = 1)
    goals_reached: int
    steps: int
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class StepRecord:
    """One transition, as passed to ``on_step``."""

    seed: int
    step: int                    # index of this step in its episode, from 0
    observation: np.ndarray
    action: np.ndarray
    reward: float
    next_observation: np.ndarray
    terminated: bool
    truncated: bool
    env_info: dict[str, Any]
    controller_info: dict[str, Any]


def evaluation_seeds(n: int, start: int = 0, episode_set: str = 'dev') -> list[int]:
    """Seeds of the evaluation episodes ``start .. start + n - 1`` of ``episode_set`` (``dev`` or ``test``)."""
    if episode_set not in EPISODE_SETS:
        raise ValueError(f"unknown episode set {episode_set!r}; expected one of {', '.join(map(repr, EPISODE_SETS))}")
    if n < 0 or start < 0 or start + n > EPISODE_SET_SIZE:
        raise ValueError(f'evaluation_seeds needs n >= 0, start >= 0 and start + n <= {EPISODE_SET_SIZE}, got n={n}, '
                         f'start={start}')
    first = EPISODE_SETS[episode_set]
    return [first + i for i in range(start, start + n)]


@dataclass(frozen=True)
class EvaluationEpisodes:
    """Which evaluation episodes a controller is run on (``coto evaluate --episode-set --trials --first-trial``)."""

    episode_set: str = option('dev', "which evaluation episodes: 'dev', the development set (seeds 1_000_000_000 + i): "
                                     "screen, trace and tune there; 'test', the test set (seeds 1_500_000_000 + i): "
                                     "claims are made there, once per configuration, and nothing is tuned there",
                              choices=tuple(EPISODE_SETS))
    trials: int = option(100, 'number of episodes', low=1, high=EPISODE_SET_SIZE)
    first_trial: int = option(0, 'index of the first episode in the set (to split a long evaluation)', low=0,
                              high=EPISODE_SET_SIZE - 1)

    def __post_init__(self) -> None:
        check_options(self)
        if self.first_trial + self.trials > EPISODE_SET_SIZE:
            raise ValueError(f'the {self.episode_set} set has {EPISODE_SET_SIZE} episodes: first_trial + trials must '
                             f'not pass it, got {self.first_trial} + {self.trials}')

    def seeds(self) -> list[int]:
        return evaluation_seeds(self.trials, self.first_trial, self.episode_set)

    def describe(self) -> str:
        """``test 1500000000..1500000099``: the set and its seeds, as every output names them."""
        return seed_range(self.seeds())


def episode_set_of(seed: int) -> str | None:
    """The evaluation episode set ``seed`` belongs to (None: a training or other seed)."""
    for name, first in EPISODE_SETS.items():
        if first <= seed < first + EPISODE_SET_SIZE:
            return name
    return None


def seed_range(seeds: Iterable[int]) -> str:
    """The seeds as people read them in every output: ``test 1500000000..1500000099`` (``+`` joins ranges that
    are not one run of consecutive seeds)."""
    seeds = sorted(int(seed) for seed in seeds)
    if not seeds:
        return 'no episodes'
    runs, start = [], seeds[0]
    for before, after in zip(seeds, seeds[1:] + [None]):
        if after != before + 1:
            runs.append(f'{start}' if start == before else f'{start}..{before}')
            start = after
    sets = {episode_set_of(seed) for seed in seeds}
    label = next(iter(sets)) if len(sets) == 1 and None not in sets else None
    return f"{label} {' + '.join(runs)}" if label else ' + '.join(runs)


def training_episode_seed(train_seed: int, episode_index: int) -> int:
    """Seed of training episode ``episode_index`` of the run seeded ``train_seed``.

    A hash (NumPy ``SeedSequence``) of both numbers, reduced modulo ``EVALUATION_SEED_BASE``: always
    in ``[0, EVALUATION_SEED_BASE)``, so disjoint from evaluation seeds, and different runs do not share
    their episode sequences (collisions between two given episodes have probability 1e-9).
    """
    for name, value in (('train_seed', train_seed), ('episode_index', episode_index)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
            raise ValueError(f'{name} must be a non-negative integer, got {value!r}')
    state = np.random.SeedSequence([int(train_seed), int(episode_index)]).generate_state(1, np.uint64)[0]
    return int(state % np.uint64(EVALUATION_SEED_BASE))


def run_episodes(env: 'CarFlagRunEnv', controller: Controller, seeds: Iterable[int], progress: bool = True,
                 on_step: Optional[Callable[[StepRecord], None]] = None,
                 description: str = 'episodes') -> list[EpisodeResult]:
    """Run one episode per seed with ``controller`` and return their results, in order.

    ``progress`` shows a tqdm bar labelled ``description`` (one tick per episode, mean return so far).
    ``on_step`` is called after every step with its :class:`StepRecord`, e.g. to record transitions.
    """
    seeds = [int(seed) for seed in seeds]
    results: list[EpisodeResult] = []
    with tqdm(total=len(seeds), disable=not progress, unit='episode', desc=description) as bar:
        for seed in seeds:
            results.append(_run_episode(env, controller, seed, on_step))
            bar.update(1)
            bar.set_postfix(mean_return=f'{np.mean([r.episode_return for r in results]):.2f}')
    return results


def _run_episode(env: 'CarFlagRunEnv', controller: Controller, seed: int,
                 on_step: Optional[Callable[[StepRecord], None]]) -> EpisodeResult:
    observation, _ = env.reset(seed=seed)
    controller.reset(env)
    episode_return = 0.0
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    steps = 0
    goals_reached = 0
    terminated = truncated = False
    while not (terminated or truncated):
        action, controller_info = controller.act(env, observation)
        action = np.asarray(action, dtype=np.float64)
        next_observation, reward, terminated, truncated, env_info = env.step(action)
        episode_return += float(reward)
        goals_reached = int(env_info['goals_reached'])
        for key, value in controller_info.items():
            if isinstance(value, (numbers.Real, np.bool_)):
                sums[key] = sums.get(key, 0.0) + float(value)
                counts[key] = counts.get(key, 0) + 1
        if on_step is not None:
            on_step(StepRecord(seed=seed, step=steps, observation=observation, action=action, reward=float(reward),
                               next_observation=next_observation, terminated=bool(terminated),
                               truncated=bool(truncated), env_info=env_info, controller_info=controller_info))
        observation = next_observation
        steps += 1
    info: dict[str, Any] = {key: sums[key] / counts[key] for key in sums}
    episode_info = getattr(controller, 'episode_info', None)
    if callable(episode_info):
        info.update(episode_info())
    return EpisodeResult(seed=seed, episode_return=episode_return, goals_reached=goals_reached, steps=steps,
                         info=info)

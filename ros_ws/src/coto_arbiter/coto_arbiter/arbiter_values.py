"""The plain values ``coto_arbiter.arbiter_core`` takes and gives: what the graph answered, what to ask it, what was
decided and what to record. No ROS, no behaviour beyond a value's own small helpers (``coto_arbiter.arbiter_messages``
turns them into messages and back).

* Inputs: a car state (:class:`CarStateValues`), the answer to a request (:class:`Answer`: the reply, or why there
  is none) and the replies of ``plan``, ``act`` and ``simulate``; what was wrong with a step's input
  (:class:`Problem`).
* Outputs: the goal in force (:class:`GoalGate`), the requests of a step (:class:`Questions`), the next step as
  predicted (:class:`Prediction`), both candidates (:class:`Proposal`), the decided step (:class:`Arbitration`),
  and the records the node publishes (:class:`DecisionRecord`, :class:`TransitionRecord`: the fields of
  ``coto_interfaces`` Decision and Transition, same names).
* Lock-step episodes: an episode's totals for its summary (:class:`EpisodeTally`) and its seed
  (:func:`episode_seed`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Generic, Optional, TypeVar

import numpy as np

from coto_arbiter.arbitration import Candidate, Degradation, Mode, Source, Verdict
from coto_arbiter.comparisons import WorldAnswer

GoalXY = tuple[float, float]
Step = tuple[int, int]            # (episode, step)
Reply = TypeVar('Reply')


# ---------------------------------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class CarStateValues:
    """A car state of the sim (coto_interfaces/CarState): SI units, odom frame; with its stamp, so a request
    for a predicted state carries the stamp the sim gave it."""

    x: float = 0.0                  # [m]
    y: float = 0.0                  # [m]
    yaw: float = 0.0                # [rad]
    steering_angle: float = 0.0     # [rad]
    vx: float = 0.0                 # [m/s]
    vy: float = 0.0                 # [m/s]
    yaw_rate: float = 0.0           # [rad/s]
    steering_rate: float = 0.0      # [rad/s]
    stamp: tuple[int, int] = (0, 0)   # (sec, nanosec)
    frame_id: str = ''


STATE_FIELDS = ('x', 'y', 'yaw', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')


def same_state(a: CarStateValues, b: CarStateValues) -> bool:
    """Bit-for-bit equal planar states (stamp and frame are not compared)."""
    return all(getattr(a, name) == getattr(b, name) for name in STATE_FIELDS)


@dataclass(frozen=True)
class Answer(Generic[Reply]):
    """What came back for one request: the reply, or (``reply`` None) why not."""

    reply: Optional[Reply] = None
    latency_s: float = math.nan     # request -> answer delivered (or -> given up)
    problem: str = ''               # why there is no reply (service absent, no answer in time, an error)
    late: bool = False              # the problem is that no answer came in time (else: absent or failed)


@dataclass(frozen=True)
class PlanReply:
    """A ``plan`` response: ``action`` is this step's [v, delta], ``planned_actions[k]`` the one k steps on."""

    success: bool
    message: str = ''
    action: tuple[float, float] = (0.0, 0.0)
    planned_actions: tuple[tuple[float, float], ...] = ()
    degraded: bool = False
    solver_success: bool = False
    solve_time_s: float = math.nan
    time_to_goal_s: float = math.inf


@dataclass(frozen=True)
class ActReply:
    """An ``act`` response."""

    success: bool
    message: str = ''
    action: tuple[float, ...] = ()
    log_prob: float = math.nan
    value: float = math.nan
    policy_version: int = 0


@dataclass(frozen=True)
class ShadowOutcome:
    """One candidate's simulated step (coto_interfaces/SimulatedOutcome)."""

    reward: float
    goal_reached: bool
    observation: tuple[float, ...]
    state: CarStateValues


@dataclass(frozen=True)
class SimulateReply:
    """A ``simulate`` response: ``outcomes`` in the order the candidates were sent."""

    success: bool
    message: str = ''
    episode: int = 0
    step: int = 0
    outcomes: tuple[ShadowOutcome, ...] = ()


@dataclass(frozen=True)
class Problem:
    """What was wrong with a step's input, in words and as flags (``bool`` is whether anything was)."""

    text: str = ''
    flags: Degradation = Degradation.NONE

    def __bool__(self) -> bool:
        return bool(self.text)


NO_PROBLEM = Problem()


# ---------------------------------------------------------------------------------------------------- outputs
@dataclass(frozen=True)
class GoalGate:
    """The goal in force for a step, and why it is not the sim's (``problem``; ``refusal`` for the log)."""

    goal_xy: Optional[GoalXY]
    problem: Problem = NO_PROBLEM
    refusal: str = ''


@dataclass(frozen=True)
class PlanQuestion:
    state: CarStateValues
    goal_xy: GoalXY
    cold_start: bool


@dataclass(frozen=True)
class ActQuestion:
    observation: tuple[float, ...]
    deterministic: bool


@dataclass(frozen=True)
class Questions:
    """The requests of one control step (None: not asked)."""

    plan: Optional[PlanQuestion]
    act: Optional[ActQuestion]


@dataclass(frozen=True)
class Prediction:
    """The next control step as the executed candidate's shadow outcome predicts it."""

    observation: tuple[float, ...]
    state: CarStateValues
    goal_xy: Optional[GoalXY]


@dataclass(frozen=True)
class PlannerAnswer:
    candidate: Optional[Candidate]
    success: bool = False
    solve_time_s: float = math.nan
    time_to_goal_s: float = math.inf
    latency_s: float = math.nan
    problem: str = ''
    flags: Degradation = Degradation.NONE


@dataclass(frozen=True)
class PolicyAnswer:
    candidate: Optional[Candidate]
    version: int = 0
    latency_s: float = math.nan
    problem: str = ''
    flags: Degradation = Degradation.NONE


@dataclass(frozen=True)
class Proposal:
    """Both candidates of a step, and the order to shadow-simulate them in (None: no simulation needed)."""

    planner: PlannerAnswer
    policy: PolicyAnswer
    input_problem: Problem
    simulation_order: Optional[tuple[Source, Source]]

    def action_of(self, source: Source) -> np.ndarray:
        answer = self.planner if source is Source.TO else self.policy
        return answer.candidate.action


@dataclass(frozen=True)
class Arbitration:
    """One decided control step, before its command is executed."""

    verdict: Verdict
    planner: PlannerAnswer
    policy: PolicyAnswer
    outcomes: Optional[tuple[ShadowOutcome, ShadowOutcome]]   # [TO's, RL's], None when not simulated
    simulate_latency_s: float = math.nan
    simulated_from: Optional[Step] = None     # (episode, step) the sim answered simulate from
    comparison: Optional[WorldAnswer] = None  # what the world answered the comparison's question (None: not asked)

    def executed_outcome(self) -> Optional[ShadowOutcome]:
        """The shadow outcome of the executed candidate (None when not simulated or a fallback won)."""
        if self.outcomes is None or self.verdict.winner not in (Source.TO, Source.RL):
            return None
        return self.outcomes[0] if self.verdict.winner is Source.TO else self.outcomes[1]


@dataclass(frozen=True)
class DecisionRecord:
    """A decision record's fields (coto_interfaces/Decision, same names) but its header, stream and commands:
    ``to_action``, ``rl_action`` and ``executed_action`` are [v, delta] (None: no such command)."""

    episode: int
    step: int
    mode: int
    deterministic: bool
    rl_margin: float
    winner: int
    to_action: Optional[np.ndarray] = None
    rl_action: Optional[np.ndarray] = None
    executed_action: Optional[np.ndarray] = None
    to_available: bool = False
    rl_available: bool = False
    to_reward: float = math.nan
    rl_reward: float = math.nan
    rl_log_prob: float = math.nan
    rl_value: float = math.nan
    planner_success: bool = False
    planner_degraded: bool = False
    planner_solve_time: float = math.nan      # [s]
    time_to_goal: float = math.inf            # [s]
    policy_version: int = 0
    planner_latency: float = math.nan         # [s]
    learner_latency: float = math.nan         # [s]
    simulate_latency: float = math.nan        # [s]
    decision_latency: float = math.nan        # [s]
    comparison: str = 'one-step'
    to_ahead_value: float = math.nan          # [m] what the comparison added to each reward
    rl_ahead_value: float = math.nan
    comparison_latency: float = math.nan      # [s]
    continuation_policy_version: int = 0
    to_continuation_xy: tuple[float, ...] = ()
    rl_continuation_xy: tuple[float, ...] = ()
    degraded_reason: str = ''
    degraded_flags: int = 0


@dataclass(frozen=True)
class TransitionRecord:
    """A transition's fields (coto_interfaces/Transition, same names) but its header and stream."""

    episode: int
    step: int
    source: int
    observation: tuple[float, ...]
    action: tuple[float, ...]
    reward: float
    next_observation: tuple[float, ...]
    terminated: bool
    truncated: bool
    log_prob: float
    value: float
    policy_version: int
    # What the arbitration compared (coto_interfaces/Transition): () and NaN where not known.
    to_action: tuple[float, ...] = ()
    to_reward: float = math.nan
    to_next_observation: tuple[float, ...] = ()
    rl_action: tuple[float, ...] = ()
    rl_reward: float = math.nan
    rl_next_observation: tuple[float, ...] = ()
    rl_log_prob: float = math.nan
    rl_value: float = math.nan


# ----------------------------------------------------------------------------------------- lock-step episodes
@dataclass
class EpisodeTally:
    """A lock-step episode's totals, for its summary (coto_interfaces/EpisodeSummary, same names)."""

    episode: int
    seed: int
    episode_return: float = 0.0
    goals_reached: int = 0
    steps: int = 0
    policy_steps: int = 0

    def add(self, reward: float, goals_reached: int, winner: Source) -> None:
        self.episode_return += float(reward)
        self.goals_reached = int(goals_reached)
        self.steps += 1
        self.policy_steps += winner is Source.RL

    def policy_share(self, mode: Mode) -> float:
        """The share of steps the policy drove (NaN outside CoTO, where it is not a choice)."""
        return self.policy_steps / self.steps if mode is Mode.COTO and self.steps else math.nan


def episode_seed(first_seed: int, episode_index: int) -> int:
    """Lock-step: the seed of the ``episode_index``-th episode (-1, unseeded, stays unseeded)."""
    return -1 if first_seed < 0 else first_seed + episode_index


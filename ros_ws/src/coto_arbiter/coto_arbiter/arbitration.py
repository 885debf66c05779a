"""The decision of Algorithm 1, shared by the in-process trainer and the arbiter node.

At each control step the trajectory optimizer (TO) proposes ``a_TO`` and the policy proposes ``a_RL``; both
are simulated one control step ahead from the same state, and the one with the larger one-step reward is
executed. Ties go to the TO: it is the side whose behaviour we can bound (the paper's time-to-goal bound).

This module knows nothing of environments, planners, torch or ROS: it turns what was proposed and what the
shadow simulation returned into who wins, and says why when a part was missing. Every degraded path
(planner late or failed, learner absent, simulation unavailable) is decided here, once, so the node and the
trainer cannot disagree about it.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

# The look-ahead's value of a plan is the planner's to compute (its plan_values service), so the rule lives there.
from coto_planner.plan_value import lookahead_value  # noqa: F401 (also this module's: the decision's values)


class Source(enum.IntEnum):
    """Who produced an executed command (values equal coto_interfaces/CarCommand SOURCE_*)."""

    UNKNOWN = 0
    RL = 1
    TO = 2
    FALLBACK = 3
    EXTERNAL = 4


class Mode(enum.IntEnum):
    """Who drives (values equal coto_interfaces/Decision MODE_*; names: ``ArbitrationConfig.mode``)."""

    COTO = 0          # both candidates simulated, the better one executed
    TO = 1            # the trajectory optimizer alone (the paper's "Trajectory Optimization" row)
    POLICY = 2        # the policy alone ("pure PPO" and "CoTO-PPO, policy only" rows)

    @classmethod
    def parse(cls, text: str) -> 'Mode':
        """A mode from its name or an old one (``to-only``, ``policy-only``, ``ppo``)."""
        from coto_arbiter.arbitration_config import MODE_ALIASES

        name = str(text).strip().lower()
        name = MODE_ALIASES.get(name, name)
        for mode in cls:
            if mode.label == name:
                return mode
        raise ValueError(f"unknown arbiter mode {text!r}; expected one of 'coto', 'to', 'policy'")

    @property
    def label(self) -> str:
        return {Mode.COTO: 'coto', Mode.TO: 'to', Mode.POLICY: 'policy'}[self]

    @property
    def needs_planner(self) -> bool:
        return self is not Mode.POLICY

    @property
    def needs_policy(self) -> bool:
        return self is not Mode.TO


@dataclass(frozen=True)
class Candidate:
    """One proposed action and what is known about it."""

    action: np.ndarray          # [v, delta], physical units
    source: Source
    degraded: bool = False      # e.g. the planner's previous plan shifted by one step
    log_prob: float = math.nan  # policy candidates only
    value: float = math.nan


class Degradation(enum.IntFlag):
    """Why a step was degraded, as flags: what programs read (``Decision.degraded_flags`` carries the same bits,
    ``Decision.DEGRADED_*``); the verdict's ``reasons`` say it in words for people."""

    NONE = 0
    GOAL_REFUSED = 1 << 0          # the sim's goal was stamped in another frame: the episode's previous one used
    NO_GOAL = 1 << 1               # ... and there was none yet: nothing to plan toward
    PLANNER_LATE = 1 << 2          # no plan within planner_timeout_s
    PLANNER_FAILED = 1 << 3        # the planner is absent, refused the request or failed
    PLANNER_SHIFTED = 1 << 4       # the previous plan, shifted by one step, stands in for this step's
    NO_TO_ACTION = 1 << 5          # no TO candidate at all (no plan and none left to shift)
    LEARNER_LATE = 1 << 6          # no action within learner_timeout_s
    LEARNER_FAILED = 1 << 7        # the learner is absent, refused the request or failed
    NO_POLICY_ACTION = 1 << 8      # no policy candidate where one was wanted
    SIMULATE_LATE = 1 << 9         # no shadow simulation within simulate_timeout_s: the TO executed
    SIMULATE_FAILED = 1 << 10      # the sim refused or failed the shadow simulation: the TO executed
    SIMULATE_STALE = 1 << 11       # the shadow simulation answered from another step: the TO executed
    LOOKAHEAD_UNAVAILABLE = 1 << 12  # a look-ahead solve failed: compared on the one-step reward
    SIM_ABSENT = 1 << 13           # no step could be run: the sim is absent or did not answer
    BRAKING = 1 << 14              # nothing usable was proposed: v = 0 executed
    CONTINUATION_UNAVAILABLE = 1 << 15   # the horizon's continuations did not come in time: one-step comparison

    def names(self) -> list[str]:
        """The set flags' names, lowest bit first (``[]`` for NONE)."""
        return [member.name.lower() for member in Degradation if member and member in self]


@dataclass(frozen=True)
class Verdict:
    """What to execute, and why."""

    winner: Source                       # RL, TO, or FALLBACK when nothing usable was proposed
    action: np.ndarray                   # the command to execute
    to_reward: float = math.nan          # simulated one-step rewards (NaN: not simulated)
    rl_reward: float = math.nan
    reasons: tuple[str, ...] = field(default_factory=tuple)
    to_value: float = math.nan           # look-ahead values added to the rewards (NaN: one-step comparison)
    rl_value: float = math.nan
    flags: Degradation = Degradation.NONE   # why the step was degraded, for programs (reasons: for people)

    @property
    def degraded_reason(self) -> str:
        return '; '.join(self.reasons)


BRAKE = np.zeros(2)  # v = 0 with the wheels straight: the car's own motors hold it


def rl_wins(to_reward: float, rl_reward: float, rl_margin: float = 0.0) -> bool:
    """Strictly larger simulated reward wins; ties, and any non-finite reward on the RL side, go to the TO.

    ``rl_margin`` [m of progress] > 0 makes the policy win only by more than that (design.md §4 and the paper:
    0). Why one might want it: in one 0.05 s step the car's speed changes by at most ~0.25 m/s, so two
    actions' one-step rewards often differ by millimetres and an untrained policy wins such near-ties at
    random, which can stall the TO's manoeuvre (measured in bench/planner_coto_study.py).

    ``rl_margin`` < 0 is a *tie band*: the policy also wins when it is at most ``-rl_margin`` worse. Why one
    might want that: a manoeuvre that pays later (a forward U-turn instead of the TO's reversal) first gives up
    millimetres per step and never wins a strict comparison. The price is the guarantee: each executed step
    may be up to ``-rl_margin`` metres of one-step reward worse than the TO's, so the band is bounded by
    :data:`MAX_TIE_BAND_M`.
    """
    if not math.isfinite(rl_reward):
        return False
    if not math.isfinite(to_reward):
        return True
    return rl_reward > to_reward + rl_margin


#: The widest tie band (negative ``rl_margin``) allowed [m of one-step reward]: 1 cm per 0.05 s step, the
#: progress of 0.2 m/s, so at most 2 m of a 200-step episode's return can be given up to the policy.
MAX_TIE_BAND_M = 0.01


def check_rl_margin(rl_margin: float) -> float:
    """``rl_margin`` if it is a finite number >= -MAX_TIE_BAND_M; ValueError naming the bound otherwise."""
    if not (math.isfinite(rl_margin) and rl_margin >= -MAX_TIE_BAND_M):
        raise ValueError(f'rl_margin must be a finite number >= -{MAX_TIE_BAND_M} m (a tie band of at most '
                         f'{MAX_TIE_BAND_M} m), got {rl_margin}')
    return float(rl_margin)


def horizon_value(path_xy: np.ndarray, goal_xy: Sequence[float], distance_to_go_m: float, *, goal_radius_m: float,
                  step_s: float, arrival_credit_mps: float) -> float:
    """:func:`lookahead_value` of a continuation, with what is left after its horizon counted too [m].

    A path that reaches the goal is valued as :func:`lookahead_value` values it. One that does not is charged
    ``distance_to_go_m`` from its end, the length of the shortest way to the goal the car could still drive
    from there (``coto_planner.time_to_goal.turn_then_straight_time`` times the top speed): the value is the
    distance given up to the goal's edge minus what remains, ``d_0 - r - distance_to_go``. For a car that
    ends pointing at the goal that is exactly the progress ``d_0 - d_N``; one that ends beside the goal inside
    its turning circle, or facing away, is charged the turn it still needs. So a controller cannot win by
    parking where the manoeuvre that pays starts after the horizon (standing still makes no progress, but
    neither does it shorten the way left), and arriving sooner is still worth more.
    """
    path_xy = np.asarray(path_xy, dtype=float)
    distances = np.hypot(path_xy[:, 0] - float(goal_xy[0]), path_xy[:, 1] - float(goal_xy[1]))
    if np.any(distances <= goal_radius_m):
        return lookahead_value(path_xy, goal_xy, goal_radius_m=goal_radius_m, step_s=step_s,
                               arrival_credit_mps=arrival_credit_mps)
    return float(distances[0] - goal_radius_m - distance_to_go_m)


def simulation_order(likely_winner: Source) -> tuple[Source, Source]:
    """The order the two candidates are shadow-simulated in: the likely winner (the previous step's) last.

    CarFlagRun's world is left holding the last simulated candidate's end state, so executing that one costs
    nothing more; winners come in runs (the TO early in training, the policy later). The in-process step
    (``coto_arbiter.in_process.simulate_pair_outcomes``) and the graph's arbiter (``arbiter_core``) both order
    by this rule.
    """
    return (Source.TO, Source.RL) if likely_winner is Source.RL else (Source.RL, Source.TO)


def head_start_pays(likely_winner: Source) -> bool:
    """Whether to shadow-simulate the policy's candidate alone while the plan is awaited: only when
    :func:`simulation_order` lists it first anyway (the previous winner was the TO). After a policy win the policy
    is simulated last, so that the world holds the likely winner; simulated ahead it would be first, and
    committing it would cost a return to the real state and one more control step."""
    return simulation_order(likely_winner)[0] is Source.RL


def needs_simulation(mode: Mode, to: Optional[Candidate], rl: Optional[Candidate]) -> bool:
    """Shadow simulation only pays when there is a choice to make."""
    return mode is Mode.COTO and to is not None and rl is not None


def decide(mode: Mode, to: Optional[Candidate], rl: Optional[Candidate],
           simulated_rewards: Optional[Sequence[float]] = None,
           missing_reasons: Sequence[str] = (), rl_margin: float = 0.0,
           lookahead_values: Optional[Sequence[float]] = None,
           missing_flags: Degradation = Degradation.NONE) -> Verdict:
    """Pick the command to execute.

    ``simulated_rewards`` are the one-step rewards of ``[to, rl]`` (in that order) when both were simulated,
    ``None`` when the simulation was not run or failed (then the TO, the bounded side, is executed).
    ``missing_reasons`` are carried into the verdict (e.g. "planner: no answer within 0.02 s"), and
    ``missing_flags`` into its ``flags`` (:class:`Degradation`), to which ``decide`` adds its own.
    ``rl_margin``: see :func:`rl_wins` (default 0, Algorithm 1 as published).
    ``lookahead_values``: ``[V_TO, V_RL]``, what a comparison that looks beyond the step (``coto_arbiter.comparisons``)
    got from the world: the candidates are compared on reward + value. A non-finite value (the look-ahead solve
    failed) falls back to the one-step comparison, and the verdict says so.
    """
    check_rl_margin(rl_margin)
    reasons = list(missing_reasons)
    flags = Degradation(missing_flags)
    if to is not None and to.degraded:
        reasons.append('planner degraded: previous plan shifted by one step')
        flags |= Degradation.PLANNER_SHIFTED

    def verdict(winner: Source, action: np.ndarray, why: str = '', flag: Degradation = Degradation.NONE) -> Verdict:
        return Verdict(winner, action, reasons=tuple(reasons + ([why] if why else [])), flags=flags | flag)

    brake = Degradation.BRAKING
    if mode is Mode.TO:
        if to is None:
            return verdict(Source.FALLBACK, BRAKE.copy(), 'no TO action: braking', Degradation.NO_TO_ACTION | brake)
        return verdict(Source.TO, to.action)

    if mode is Mode.POLICY:
        if rl is None:
            if to is not None:
                return verdict(Source.TO, to.action, 'no policy action: TO instead', Degradation.NO_POLICY_ACTION)
            return verdict(Source.FALLBACK, BRAKE.copy(), 'no policy action: braking',
                           Degradation.NO_POLICY_ACTION | brake)
        return verdict(Source.RL, rl.action)

    # CoTO
    if to is None and rl is None:
        return verdict(Source.FALLBACK, BRAKE.copy(), 'no candidate: braking',
                       Degradation.NO_TO_ACTION | Degradation.NO_POLICY_ACTION | brake)
    if rl is None:
        return verdict(Source.TO, to.action, 'no policy action: TO only', Degradation.NO_POLICY_ACTION)
    if to is None:
        # Without the planner there is nothing to bound the policy against; it still drives (its own mode
        # is what the user asked to learn), and the record says so.
        return verdict(Source.RL, rl.action, 'no TO action: policy only', Degradation.NO_TO_ACTION)
    if simulated_rewards is None:
        simulation = Degradation.SIMULATE_LATE | Degradation.SIMULATE_FAILED | Degradation.SIMULATE_STALE
        return verdict(Source.TO, to.action, 'shadow simulation unavailable: TO',
                       Degradation.NONE if flags & simulation else Degradation.SIMULATE_FAILED)
    if len(simulated_rewards) != 2:
        raise ValueError(f'expected the simulated rewards of [TO, RL], got {len(simulated_rewards)} values')
    to_reward, rl_reward = (float(r) for r in simulated_rewards)
    to_score, rl_score = to_reward, rl_reward
    to_value = rl_value = math.nan
    if lookahead_values is not None:
        if len(lookahead_values) != 2:
            raise ValueError(f'expected the look-ahead values of [TO, RL], got {len(lookahead_values)} values')
        to_value, rl_value = (float(v) for v in lookahead_values)
        if math.isfinite(to_value) and math.isfinite(rl_value):
            to_score, rl_score = to_reward + to_value, rl_reward + rl_value
        else:
            reasons.append('look-ahead unavailable: one-step comparison')
            flags |= Degradation.LOOKAHEAD_UNAVAILABLE
    winner = Source.RL if rl_wins(to_score, rl_score, rl_margin) else Source.TO
    return Verdict(winner, rl.action if winner is Source.RL else to.action, to_reward, rl_reward, tuple(reasons),
                   to_value, rl_value, flags)

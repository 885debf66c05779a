"""What the two simulated candidates are compared on: one strategy per comparison, for trainer and node alike.

A comparison needs something from the world beyond the candidates' one-step shadow outcomes, or nothing. It says
what in a *question* (:meth:`ComparisonRule.question`); the world answers with the two values ``[V_TO, V_RL]``
that :func:`coto_arbiter.arbitration.decide` adds to the one-step rewards. Who answers differs, the rule does not:

* in process, :class:`coto_arbiter.in_process.InProcessWorld` (the env, the TO controller, the policy);
* in the graph, the arbiter node sends the question to a service (``plan_values`` of the planner,
  ``continuation`` of the continuation node) under a deadline; no answer in time degrades the step to the
  one-step rule, with the rule's flag and the reason in the decision record.

The comparisons:

``one-step`` (:class:`OneStep`, the paper's Algorithm 1): the one-step reward alone; asks nothing.

``lookahead`` (:class:`Lookahead`): plus the progress the TO predicts it would make over its horizon if it took
over from each candidate's end state (:func:`coto_arbiter.arbitration.lookahead_value`). One solve per candidate,
made without disturbing the TO's warm start; the winner's plan is the next step's (the world keeps both plans and
the next step takes the one made from the state the car is in).

``horizon`` (:class:`Horizon`): each candidate continued by its own controller in the exact simulator for the rest
of the TO's horizon - the TO's by the TO replanning, the policy's by the policy's mode (the version that proposed
it) - and valued by the progress made minus the way still to drive
(:func:`coto_arbiter.arbitration.horizon_value`). A continuation sees only the current flag.

A new comparison is one class here, registered in :data:`RULES`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Optional, Sequence

import numpy as np

from coto_arbiter.arbitration import Degradation, Source

GoalXY = tuple[float, float]


@dataclass(frozen=True)
class PlanValuesQuestion:
    """The value of the TO's plan from each candidate's end state, ``[TO's, RL's]``; a candidate that reached the
    flag in its step needs no plan (credited arrival at once)."""

    states: tuple[Any, Any]          # end states (CarState-like: x, y, yaw, steering_angle, vx, vy, ...)
    reached: tuple[bool, bool]
    goal_xy: GoalXY


@dataclass(frozen=True)
class ContinuationQuestion:
    """The value of each candidate continued by its own controller from the current state, ``[TO's, RL's]``."""

    actions: tuple[tuple[float, float], tuple[float, float]]   # [a_TO, a_RL], physical units
    reached: tuple[bool, bool]       # the candidate reached the flag in its step: credited, not continued
    order: tuple[Source, Source]     # the order the candidates were shadow-simulated in (the last one is held)
    goal_xy: GoalXY
    replan_steps: int                # the TO's continuation solves again every this many steps
    policy_version: int = 0          # the policy that proposed a_RL (the graph's continuation must drive with it)


@dataclass(frozen=True)
class WorldAnswer:
    """What came back for a question: the two values, or why not; and what the records show of it."""

    values: Optional[tuple[float, float]] = None
    problem: str = ''
    late: bool = False
    latency_s: float = math.nan                  # question asked -> answer (the graph's)
    policy_version: int = 0                      # the version a continuation drove the policy's candidate with
    to_path_xy: tuple[float, ...] = ()           # continued paths, x0, y0, x1, y1, ... [m] (horizon)
    rl_path_xy: tuple[float, ...] = ()


class ComparisonRule:
    """A comparison: what it asks the world, and how an answer (or its absence) enters the decision."""

    name: ClassVar[str]
    #: the flag of a step whose question found no answer (compared on the one-step reward instead)
    unavailable: ClassVar[Degradation] = Degradation.NONE
    #: the world must drive the policy (the in-process trainer's environment does not hold it)
    needs_policy: ClassVar[bool] = False

    def question(self, actions: Sequence[np.ndarray], outcomes: Sequence[Any], order: tuple[Source, Source],
                 goal_xy: GoalXY, policy_version: int = 0) -> Optional[Any]:
        """The question for a step whose two candidates (``actions``: [TO's, RL's]) were shadow-simulated to
        ``outcomes`` (same order; each with ``goal_reached`` and ``state``) in ``order``; None: nothing to ask."""
        return None

    def compared_values(self, answer: Optional[WorldAnswer]) -> tuple[Optional[tuple[float, float]], list[str],
                                                                      Degradation]:
        """``(values, reasons, flags)`` for :func:`coto_arbiter.arbitration.decide`: the values to add to the
        rewards (None: the one-step comparison), and why the step is degraded when the world did not answer."""
        if answer is None:
            return None, [], Degradation.NONE
        if answer.values is None:
            return None, [f'{self.name} unavailable ({answer.problem or "no answer"}): one-step comparison'], \
                self.unavailable
        return answer.values, [], Degradation.NONE


class OneStep(ComparisonRule):
    """Algorithm 1 as published: the candidates' one-step rewards."""

    name = 'one-step'


class Lookahead(ComparisonRule):
    """Plus the TO's promised progress from each candidate's end state (one solve per candidate)."""

    name = 'lookahead'
    unavailable = Degradation.LOOKAHEAD_UNAVAILABLE

    def question(self, actions, outcomes, order, goal_xy, policy_version=0):
        return PlanValuesQuestion((outcomes[0].state, outcomes[1].state),
                                  (bool(outcomes[0].goal_reached), bool(outcomes[1].goal_reached)),
                                  (float(goal_xy[0]), float(goal_xy[1])))


class Horizon(ComparisonRule):
    """Each candidate continued by its own controller in the exact simulator over the TO's horizon."""

    name = 'horizon'
    unavailable = Degradation.CONTINUATION_UNAVAILABLE
    needs_policy = True

    def __init__(self, replan_steps: int = 1) -> None:
        if replan_steps < 1:
            raise ValueError(f'horizon: replan_steps must be >= 1, got {replan_steps}')
        self.replan_steps = int(replan_steps)

    def question(self, actions, outcomes, order, goal_xy, policy_version=0):
        return ContinuationQuestion(tuple(tuple(float(a) for a in action) for action in actions),
                                    (bool(outcomes[0].goal_reached), bool(outcomes[1].goal_reached)),
                                    tuple(order), (float(goal_xy[0]), float(goal_xy[1])), self.replan_steps,
                                    int(policy_version))


#: name -> rule class: the comparisons there are (ArbitrationConfig.comparison takes these names).
RULES: dict[str, type[ComparisonRule]] = {rule.name: rule for rule in (OneStep, Lookahead, Horizon)}


def comparison_rule(name: str, config: Any = None) -> ComparisonRule:
    """The rule called ``name``, with its settings from ``config`` (an ArbitrationConfig; None: defaults)."""
    try:
        rule = RULES[name]
    except KeyError:
        raise ValueError(f"unknown comparison {name!r}; expected one of {', '.join(map(repr, RULES))}") from None
    if rule is Horizon:
        return Horizon(getattr(config, 'horizon_replan_steps', 1))
    return rule()

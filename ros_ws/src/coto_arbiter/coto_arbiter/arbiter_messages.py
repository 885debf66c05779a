"""The arbiter node's messages and the core's values, both ways (messages only, no rclpy): what the sim, planner
and learner answer becomes ``coto_arbiter.arbiter_core`` input, and the core's records become the messages the
node publishes. Numbers are copied, never rounded: the look-ahead compares states bit for bit.
"""
from __future__ import annotations

from dataclasses import fields
from typing import Any, Sequence

from builtin_interfaces.msg import Time
from coto_interfaces.msg import CarCommand, CarState, Decision, EpisodeSummary, Observation, Transition
from coto_interfaces.srv import Act, Plan, Simulate

from coto_arbiter.arbiter_core import (STATE_FIELDS, ActReply, Answer, CarStateValues, DecisionRecord, EpisodeTally,
                                       PlanReply, ShadowOutcome, SimulateReply, TransitionRecord)
from coto_arbiter.arbitration import Source
from coto_arbiter.comparisons import WorldAnswer

OBSERVATION_FIELDS = ('distance_to_goal', 'heading_error', 'steering_angle', 'vx', 'vy', 'yaw_rate',
                      'steering_rate')
#: The decision record's commands: core field -> (Decision field, source; None: the record's winner).
RECORD_COMMANDS = {'to_action': ('to_command', Source.TO), 'rl_action': ('rl_command', Source.RL),
                   'executed_action': ('executed', None)}


# ------------------------------------------------------------------ messages -> the core's values
def observation_vector(msg: Observation) -> tuple[float, ...]:
    """The paper's 7 numbers, in the order the learner expects."""
    return tuple(float(getattr(msg, name)) for name in OBSERVATION_FIELDS)


def state_values(msg: CarState) -> CarStateValues:
    return CarStateValues(*(getattr(msg, name) for name in STATE_FIELDS),
                          stamp=(msg.header.stamp.sec, msg.header.stamp.nanosec), frame_id=msg.header.frame_id)


def _action(command: CarCommand) -> tuple[float, float]:
    return command.velocity, command.steering_angle


def plan_reply(response: Plan.Response) -> PlanReply:
    # Stage k is (planned_velocities[k], planned_steering_angles[k]); arrays of unequal length (not the planner's)
    # give the stages both have: fewer to fall back on when an answer is late, never a crash of the loop.
    planned = tuple(zip(response.planned_velocities, response.planned_steering_angles))
    return PlanReply(response.success, response.message, _action(response.command), planned, response.degraded,
                     response.solver_success, response.solve_time, response.time_to_goal)


def act_reply(response: Act.Response) -> ActReply:
    return ActReply(response.success, response.message, tuple(response.action), response.log_prob,
                    response.value, response.policy_version)


def world_answer(answer: Answer, question: Any) -> WorldAnswer:
    """The comparison's answer from the service's (``plan_values`` or ``continuation``): the two values, or why
    not (late, absent, refused, or not two finite numbers)."""
    name = type(question).__name__.replace('Question', '')
    response = answer.reply
    if response is None:
        return WorldAnswer(problem=answer.problem or f'{name}: no answer', late=answer.late, latency_s=answer.latency_s)
    if not response.success:
        return WorldAnswer(problem=f'{name} refused: {response.message}', latency_s=answer.latency_s)
    values = tuple(float(v) for v in response.values)
    if len(values) != 2:
        return WorldAnswer(problem=f'{name} answered {len(values)} values, not 2', latency_s=answer.latency_s)
    return WorldAnswer(values, latency_s=answer.latency_s, policy_version=int(getattr(response, 'policy_version', 0)),
                       to_path_xy=tuple(getattr(response, 'to_path_xy', ())),
                       rl_path_xy=tuple(getattr(response, 'rl_path_xy', ())))


def simulate_reply(response: Simulate.Response) -> SimulateReply:
    outcomes = tuple(ShadowOutcome(o.reward, o.goal_reached, observation_vector(o.observation),
                                   state_values(o.state)) for o in response.outcomes)
    return SimulateReply(response.success, response.message, response.episode, response.step, outcomes)


# ------------------------------------------------------------------ the core's values -> messages
def state_msg(values: CarStateValues) -> CarState:
    msg = CarState(**{name: getattr(values, name) for name in STATE_FIELDS})
    msg.header.stamp.sec, msg.header.stamp.nanosec = values.stamp
    msg.header.frame_id = values.frame_id
    return msg


def command_msg(action: Sequence[float], source: Source, stamp: Time) -> CarCommand:
    command = CarCommand(velocity=float(action[0]), steering_angle=float(action[1]), source=int(source))
    command.header.stamp, command.header.frame_id = stamp, 'base_link'
    return command


def decision_msg(record: DecisionRecord, stamp: Time, frame_id: str, stream_id: str) -> Decision:
    """The record as published: its commands (absent: left empty) stamped like the record."""
    msg = Decision(stream_id=stream_id)
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    for item in fields(record):
        value = getattr(record, item.name)
        if item.name not in RECORD_COMMANDS:
            setattr(msg, item.name, value)
        elif value is not None:
            name, source = RECORD_COMMANDS[item.name]
            setattr(msg, name, command_msg(value, source or Source(record.winner), stamp))
    return msg


def transition_msg(record: TransitionRecord, stamp: Time, stream_id: str) -> Transition:
    msg = Transition(stream_id=stream_id, **{item.name: getattr(record, item.name) for item in fields(record)})
    msg.header.stamp = stamp
    return msg


def summary_msg(tally: EpisodeTally, policy_share: float, stamp: Time, stream_id: str) -> EpisodeSummary:
    msg = EpisodeSummary(stream_id=stream_id, episode=tally.episode, seed=tally.seed,
                         episode_return=tally.episode_return, goals_reached=tally.goals_reached, steps=tally.steps,
                         policy_share=policy_share)
    msg.header.stamp = stamp
    return msg

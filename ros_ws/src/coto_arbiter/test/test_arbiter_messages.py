"""The arbiter's messages <-> the core's values (coto_arbiter.arbiter_messages): exact copies, every field."""
import math

import numpy as np

from builtin_interfaces.msg import Time
from coto_interfaces.msg import CarCommand, CarState, Decision, Observation, SimulatedOutcome
from coto_interfaces.srv import Plan, Simulate

from coto_arbiter.arbiter_core import ArbiterConfig, ArbiterCore, CarStateValues, DecisionRecord, EpisodeTally
from coto_arbiter.arbiter_messages import (decision_msg, observation_vector, plan_reply, simulate_reply, state_msg,
                                           state_values, summary_msg)
from coto_arbiter.arbitration import Degradation, Source

STAMP = Time(sec=12, nanosec=345)


def test_a_state_goes_to_the_core_and_back_bit_for_bit_with_its_stamp():
    msg = CarState(x=0.1 + 0.2, y=-1e-300, yaw=math.pi, steering_angle=np.nextafter(0.3, 1.0), vx=1.5, vy=-0.0,
                   yaw_rate=2.0 ** -40, steering_rate=7.0)
    msg.header.stamp, msg.header.frame_id = STAMP, 'odom'
    values = state_values(msg)
    assert values.stamp == (12, 345) and values.frame_id == 'odom'
    assert state_msg(values) == msg


def test_a_simulate_response_becomes_outcomes_with_observations_in_the_learners_order():
    outcome = SimulatedOutcome(reward=0.25, goal_reached=True,
                               observation=Observation(distance_to_goal=1.0, heading_error=2.0, steering_angle=3.0,
                                                       vx=4.0, vy=5.0, yaw_rate=6.0, steering_rate=7.0),
                               state=CarState(x=1.0))
    reply = simulate_reply(Simulate.Response(success=True, episode=3, step=9, outcomes=[outcome, outcome]))
    assert (reply.success, reply.episode, reply.step, len(reply.outcomes)) == (True, 3, 9, 2)
    assert reply.outcomes[0].observation == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0) == observation_vector(outcome.observation)
    assert reply.outcomes[0].reward == 0.25 and reply.outcomes[0].goal_reached
    assert reply.outcomes[0].state == CarStateValues(x=1.0)


def test_a_plan_response_carries_every_stage():
    reply = plan_reply(Plan.Response(success=True, command=CarCommand(velocity=1.0, steering_angle=0.1),
                                     planned_velocities=[1.0, 1.1], planned_steering_angles=[0.1, 0.2],
                                     solve_time=0.004, solver_success=True, time_to_goal=2.5))
    assert reply.action == (1.0, 0.1) and reply.planned_actions == ((1.0, 0.1), (1.1, 0.2))
    assert (reply.solve_time_s, reply.time_to_goal_s, reply.solver_success, reply.degraded) == (0.004, 2.5, True,
                                                                                                 False)
    # Arrays of unequal length (not what the planner sends): the stages both have, and no exception.
    short = plan_reply(Plan.Response(success=True, planned_velocities=[1.0, 1.1, 1.2], planned_steering_angles=[0.1]))
    assert short.planned_actions == ((1.0, 0.1),)


def test_the_decision_message_has_every_field_of_the_record_and_its_commands():
    record = DecisionRecord(4, 17, 0, True, -0.005, int(Source.RL), to_action=np.array([1.0, 0.1]),
                            rl_action=np.array([2.0, -0.2]), executed_action=np.array([2.0, -0.2]),
                            to_available=True, rl_available=True, to_reward=0.1, rl_reward=0.2, rl_log_prob=-1.0,
                            rl_value=0.5, planner_success=True, planner_solve_time=0.003, time_to_goal=4.0,
                            policy_version=9, planner_latency=0.01, learner_latency=0.02, simulate_latency=0.03,
                            decision_latency=0.04, degraded_reason='why', degraded_flags=int(Degradation.GOAL_REFUSED))
    msg = decision_msg(record, STAMP, 'odom', '/g0')
    assert (msg.header.stamp, msg.header.frame_id, msg.stream_id) == (STAMP, 'odom', '/g0')
    for name in ('episode', 'step', 'mode', 'deterministic', 'rl_margin', 'winner', 'to_available', 'rl_available',
                 'to_reward', 'rl_reward', 'rl_log_prob', 'rl_value', 'planner_success', 'planner_degraded',
                 'planner_solve_time', 'time_to_goal', 'policy_version', 'planner_latency', 'learner_latency',
                 'simulate_latency', 'decision_latency', 'degraded_reason', 'degraded_flags'):
        assert getattr(msg, name) == getattr(record, name), name
    assert (msg.to_command.velocity, msg.to_command.source) == (1.0, CarCommand.SOURCE_TO)
    assert (msg.rl_command.steering_angle, msg.rl_command.source) == (-0.2, CarCommand.SOURCE_RL)
    assert (msg.executed.velocity, msg.executed.source, msg.executed.header.stamp) == (2.0, CarCommand.SOURCE_RL,
                                                                                       STAMP)


def test_a_sim_absent_record_leaves_the_commands_empty():
    record = ArbiterCore(ArbiterConfig()).sim_absent_record(2, 0, 'sim absent')
    msg = decision_msg(record, STAMP, 'odom', '/g0')
    assert msg.winner == CarCommand.SOURCE_UNKNOWN and msg.degraded_flags == Decision.DEGRADED_SIM_ABSENT
    assert msg.executed == CarCommand() and msg.to_command == CarCommand() and math.isinf(msg.time_to_goal)


def test_the_summary():
    tally = EpisodeTally(5, -1, episode_return=1.5, goals_reached=2, steps=200, policy_steps=50)
    msg = summary_msg(tally, 0.25, STAMP, '/g0')
    assert (msg.episode, msg.seed, msg.episode_return, msg.goals_reached, msg.steps, msg.policy_share) == (
        5, -1, 1.5, 2, 200, 0.25)

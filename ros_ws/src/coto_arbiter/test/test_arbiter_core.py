"""The arbiter's per-step decisions (coto_arbiter.arbiter_core), without DDS: every degraded path and the normal
one, asserted on values and Degradation flags."""
import math

import numpy as np
import pytest

from coto_arbiter.arbiter_core import (NO_PROBLEM, ActReply, Answer, ArbiterConfig, ArbiterCore, CarStateValues,
                                       ControlStepInputs, EpisodeTally, PlanReply, ShadowOutcome, SimulateReply,
                                       answer_deadline, episode_seed)
from coto_arbiter.arbitration import Degradation as D, Mode, Source, simulation_order
from coto_arbiter.in_process import simulate_pair_outcomes

GOAL = (3.0, 1.0)
STATE = CarStateValues(0.5, -0.25, 0.1, 0.02, 1.5, 0.01, 0.2, 0.0, stamp=(4, 500), frame_id='odom')
OBSERVATION = (2.5, 0.3, 0.02, 1.5, 0.01, 0.2, 0.0)
PLAN = (1.0, 0.1)
PLANNED = ((1.0, 0.1), (1.1, 0.2), (1.2, 0.3))
POLICY = (2.5, -0.3)
SIM_FLAGS = D.SIMULATE_LATE | D.SIMULATE_FAILED | D.SIMULATE_STALE


def plan_ok(action=PLAN, planned=PLANNED, **kw) -> Answer:
    return Answer(PlanReply(True, action=action, planned_actions=planned, solver_success=True, solve_time_s=0.004,
                            time_to_goal_s=2.5, **kw), latency_s=0.006)


def act_ok(action=POLICY) -> Answer:
    return Answer(ActReply(True, action=action, log_prob=-1.2, value=0.4, policy_version=7), latency_s=0.003)


LATE = Answer(latency_s=0.05, problem='no answer within 50.0 ms', late=True)
ABSENT = Answer(problem='service absent')


def outcome(reward: float, x: float = 1.0, goal_reached: bool = False) -> ShadowOutcome:
    return ShadowOutcome(reward, goal_reached, (2.4, 0.2, 0.03, 1.6, 0.0, 0.1, 0.0),
                         CarStateValues(x, 0.0, 0.0, 0.03, 1.6, 0.0, 0.1, 0.0, stamp=(4, 550_000_000),
                                        frame_id='odom'))


def simulated(proposal, to_reward: float, rl_reward: float, episode: int = 1, step: int = 3,
              to: ShadowOutcome = None, rl: ShadowOutcome = None) -> Answer:
    """The sim's answer: outcomes in the order the proposal sent the candidates."""
    by_source = {Source.TO: to or outcome(to_reward, x=1.0), Source.RL: rl or outcome(rl_reward, x=2.0)}
    return Answer(SimulateReply(True, episode=episode, step=step,
                                outcomes=tuple(by_source[s] for s in proposal.simulation_order)), latency_s=0.002)


def core(mode: Mode = Mode.COTO, rl_margin: float = 0.0, look_ahead: bool = True, comparison: str = 'one-step',
         **kw) -> ArbiterCore:
    from coto_arbiter.arbitration_config import ArbitrationConfig

    arbitration = ArbitrationConfig(mode=mode.label, comparison=comparison, rl_margin=rl_margin)
    arbiter = ArbiterCore(ArbiterConfig(arbitration, pipeline_requests=look_ahead, **kw))
    arbiter.start_episode()
    return arbiter


def step(arbiter: ArbiterCore, plan=None, act=None, rewards=(0.10, 0.12), simulation=None, expected=None,
         goal=None, ask=None):
    """One control step through the core; ``simulation`` overrides the simulated answer (rewards [TO, RL]);
    ``ask`` answers the comparison's question."""
    proposal = arbiter.propose(plan, act, goal.problem if goal is not None else NO_PROBLEM)
    if proposal.simulation_order is not None and simulation is None:
        simulation = simulated(proposal, *rewards)
    return arbiter.decide(proposal, simulation, expected, GOAL, ask)


# ------------------------------------------------------------------ the normal path
def test_both_answer_the_better_simulated_candidate_wins_and_the_record_says_how():
    arbiter = core(deterministic=True, rl_margin=0.0)
    arbitration = step(arbiter, plan_ok(), act_ok(), rewards=(0.10, 0.12))
    verdict = arbitration.verdict
    assert verdict.winner is Source.RL and verdict.flags == D.NONE and verdict.degraded_reason == ''
    np.testing.assert_array_equal(verdict.action, POLICY)
    assert (verdict.to_reward, verdict.rl_reward) == (0.10, 0.12)
    assert [o.reward for o in arbitration.outcomes] == [0.10, 0.12]       # [TO's, RL's] whatever the order sent
    assert arbitration.executed_outcome() is arbitration.outcomes[1]

    record = arbiter.decision_record(1, 3, arbitration, decision_latency_s=0.011)
    assert (record.episode, record.step, record.mode, record.deterministic) == (1, 3, int(Mode.COTO), True)
    assert record.winner == int(Source.RL) and record.degraded_flags == 0
    assert record.to_available and record.rl_available and record.planner_success and not record.planner_degraded
    np.testing.assert_array_equal(record.to_action, PLAN)
    np.testing.assert_array_equal(record.rl_action, POLICY)
    np.testing.assert_array_equal(record.executed_action, POLICY)
    assert (record.rl_log_prob, record.rl_value, record.policy_version) == (-1.2, 0.4, 7)
    assert (record.planner_solve_time, record.time_to_goal) == (0.004, 2.5)
    assert (record.planner_latency, record.learner_latency, record.simulate_latency,
            record.decision_latency) == (0.006, 0.003, 0.002, 0.011)


def test_ties_go_to_the_to_and_rl_margin_is_applied():
    assert step(core(), plan_ok(), act_ok(), rewards=(0.10, 0.10)).verdict.winner is Source.TO
    assert step(core(rl_margin=0.05), plan_ok(), act_ok(), rewards=(0.10, 0.12)).verdict.winner is Source.TO
    assert step(core(rl_margin=-0.01), plan_ok(), act_ok(), rewards=(0.10, 0.095)).verdict.winner is Source.RL


def test_the_transition_is_the_executed_candidates():
    arbiter = core()
    arbitration = step(arbiter, plan_ok(), act_ok(), rewards=(0.10, 0.12))
    executed = arbitration.executed_outcome()
    transition = arbiter.transition(1, 3, OBSERVATION, arbitration, executed.reward, executed.observation)
    assert (transition.source, transition.action, transition.reward) == (int(Source.RL), POLICY, 0.12)
    assert (transition.log_prob, transition.value, transition.policy_version) == (-1.2, 0.4, 7)
    assert transition.next_observation == executed.observation and not transition.terminated

    to_won = step(arbiter, plan_ok(), act_ok(), rewards=(0.2, 0.1))
    transition = arbiter.transition(1, 4, OBSERVATION, to_won, 0.2, OBSERVATION, terminated=True)
    assert transition.source == int(Source.TO) and transition.terminated
    assert math.isnan(transition.log_prob) and math.isnan(transition.value)     # not the policy's action


# ------------------------------------------------------------------ candidate ordering
@pytest.mark.parametrize('likely_winner', [Source.TO, Source.RL])
def test_the_likely_winner_is_simulated_last_the_in_process_rule(likely_winner):
    class Recorder:
        def simulate(self, actions):
            self.sent = [tuple(a) for a in actions]
            return [None, None]
    env = Recorder()
    simulate_pair_outcomes(env, np.array(PLAN), np.array(POLICY), likely_winner)
    by_action = {PLAN: Source.TO, POLICY: Source.RL}
    assert tuple(by_action[a] for a in env.sent) == simulation_order(likely_winner)
    assert simulation_order(likely_winner)[-1] is likely_winner


def test_the_previous_winner_goes_last_and_a_new_episode_starts_with_the_to():
    arbiter = core()
    assert arbiter.propose(plan_ok(), act_ok()).simulation_order == (Source.RL, Source.TO)
    step(arbiter, plan_ok(), act_ok(), rewards=(0.1, 0.2))              # the policy wins
    assert arbiter.propose(plan_ok(), act_ok()).simulation_order == (Source.TO, Source.RL)
    step(arbiter, None, act_ok())                                       # CoTO without a plan: no simulation
    assert arbiter.propose(plan_ok(), act_ok()).simulation_order == (Source.TO, Source.RL)
    arbiter.start_episode()
    assert arbiter.propose(plan_ok(), act_ok()).simulation_order == (Source.RL, Source.TO)


def test_no_simulation_outside_coto_or_without_a_choice():
    assert core(Mode.TO).propose(plan_ok(), None).simulation_order is None
    assert core(Mode.POLICY).propose(None, act_ok()).simulation_order is None
    assert core().propose(plan_ok(), ABSENT).simulation_order is None


def test_the_head_start_is_the_policys_candidate_in_coto_only_and_changes_nothing_decided():
    arbiter = core()
    assert tuple(arbiter.head_start(act_ok())) == POLICY
    for act in (LATE, ABSENT, Answer(ActReply(False, message='bad observation'))):
        assert arbiter.head_start(act) is None
    assert core(Mode.POLICY).head_start(act_ok()) is None and core(Mode.TO).head_start(act_ok()) is None
    # Only while the policy's candidate is simulated first: after a policy win it is simulated last (the sim's
    # world then holds the likely winner), and a head start would make its commit cost a control step more.
    step(arbiter, plan_ok(), act_ok(), rewards=(0.10, 0.12))
    assert arbiter.propose(plan_ok(), act_ok()).simulation_order == (Source.TO, Source.RL)
    assert arbiter.head_start(act_ok()) is None
    step(arbiter, plan_ok(), act_ok(), rewards=(0.12, 0.10))
    assert tuple(arbiter.head_start(act_ok())) == POLICY
    # Asking for it leaves the core as it was: the same proposal, the same verdict as without it.
    with_head_start, without = core(), core()
    with_head_start.head_start(act_ok())
    verdicts = [step(arbiter, plan_ok(), act_ok(), rewards=(0.10, 0.12)).verdict for arbiter in (with_head_start, without)]
    assert [(v.winner, tuple(v.action), v.flags) for v in verdicts] == [(Source.RL, POLICY, D.NONE)] * 2


# ------------------------------------------------------------------ planner late or failed
def test_a_late_planner_means_the_previous_plan_shifted_then_no_to_candidate():
    arbiter = core()
    step(arbiter, plan_ok(), act_ok())
    for shift in (1, 2):
        arbitration = step(arbiter, LATE, act_ok(), rewards=(0.3, 0.1))
        to = arbitration.planner.candidate
        assert to.degraded
        np.testing.assert_array_equal(to.action, PLANNED[shift])
        assert arbitration.verdict.winner is Source.TO
        assert arbitration.verdict.flags == D.PLANNER_LATE | D.PLANNER_SHIFTED
        record = arbiter.decision_record(1, shift, arbitration, 0.0)
        assert record.planner_degraded and record.to_available and not record.planner_success
    arbitration = step(arbiter, LATE, act_ok())                        # PLANNED has no third shift
    assert arbitration.planner.candidate is None
    assert arbitration.verdict.winner is Source.RL                      # CoTO: the policy's, and it says so
    assert arbitration.verdict.flags == D.PLANNER_LATE | D.NO_TO_ACTION
    assert not arbiter.decision_record(1, 3, arbitration, 0.0).to_available


def test_a_new_plan_restarts_the_shift_and_a_failed_one_is_flagged_failed():
    arbiter = core(Mode.TO)
    step(arbiter, plan_ok(), None)
    step(arbiter, LATE, None)
    step(arbiter, plan_ok(action=(0.5, 0.0), planned=((0.5, 0.0), (0.6, 0.05))), None)
    arbitration = step(arbiter, Answer(PlanReply(False, message='state has non-finite x'), latency_s=0.001), None)
    np.testing.assert_array_equal(arbitration.verdict.action, (0.6, 0.05))
    assert arbitration.verdict.flags == D.PLANNER_FAILED | D.PLANNER_SHIFTED
    assert 'non-finite x' in arbitration.planner.problem


def test_a_plan_without_its_stages_stands_for_one_step_only():
    arbiter = core(Mode.TO)
    step(arbiter, plan_ok(planned=()), None)
    arbitration = step(arbiter, ABSENT, None)
    assert arbitration.verdict.winner is Source.FALLBACK
    np.testing.assert_array_equal(arbitration.verdict.action, (0.0, 0.0))
    assert arbitration.verdict.flags == D.PLANNER_FAILED | D.NO_TO_ACTION | D.BRAKING


def test_the_planners_own_shifted_plan_is_flagged_shifted():
    arbitration = step(core(Mode.TO), plan_ok(degraded=True), None)
    assert arbitration.verdict.winner is Source.TO and arbitration.verdict.flags == D.PLANNER_SHIFTED
    assert arbitration.planner.success                       # answered in time, shifted by the planner itself


# ------------------------------------------------------------------ learner absent or late
@pytest.mark.parametrize('act, flag', [(ABSENT, D.LEARNER_FAILED), (LATE, D.LEARNER_LATE),
                                       (Answer(ActReply(True, action=(1.0,))), D.LEARNER_FAILED),
                                       (Answer(ActReply(False, message='bad observation')), D.LEARNER_FAILED)])
def test_an_absent_late_or_refusing_learner_means_to_only(act, flag):
    arbiter = core()
    arbitration = step(arbiter, plan_ok(), act)
    assert arbitration.verdict.winner is Source.TO and arbitration.outcomes is None
    assert arbitration.verdict.flags == flag | D.NO_POLICY_ACTION
    record = arbiter.decision_record(1, 0, arbitration, 0.0)
    assert not record.rl_available and record.rl_action is None and math.isnan(record.rl_log_prob)
    assert record.degraded_flags == int(flag | D.NO_POLICY_ACTION)


# ------------------------------------------------------------------ the shadow simulation
@pytest.mark.parametrize('simulation, flag', [
    (Answer(latency_s=0.1, problem='no answer', late=True), D.SIMULATE_LATE),
    (Answer(problem='simulate: service absent'), D.SIMULATE_FAILED),
    (Answer(SimulateReply(False, message='max_candidates')), D.SIMULATE_FAILED),
    (Answer(SimulateReply(True, outcomes=(outcome(0.1),))), D.SIMULATE_FAILED),
])
def test_a_late_failed_or_absent_simulation_means_the_to(simulation, flag):
    arbitration = step(core(), plan_ok(), act_ok(), simulation=simulation)
    assert arbitration.verdict.winner is Source.TO and arbitration.outcomes is None
    np.testing.assert_array_equal(arbitration.verdict.action, PLAN)
    assert arbitration.verdict.flags == flag
    assert arbitration.executed_outcome() is None


def test_a_simulation_answered_from_another_step_is_stale_in_real_time():
    arbiter = core()
    proposal = arbiter.propose(plan_ok(), act_ok())
    arbitration = arbiter.decide(proposal, simulated(proposal, 0.1, 0.5, episode=1, step=2), expected_step=(1, 3))
    assert arbitration.verdict.winner is Source.TO and arbitration.verdict.flags == D.SIMULATE_STALE
    assert arbitration.simulated_from == (1, 2) and arbitration.outcomes is None
    proposal = arbiter.propose(plan_ok(), act_ok())
    fresh = arbiter.decide(proposal, simulated(proposal, 0.1, 0.5, episode=1, step=3), expected_step=(1, 3))
    assert fresh.verdict.winner is Source.RL and fresh.verdict.flags == D.NONE


# ------------------------------------------------------------------ sim absent
def test_the_sim_absent_record_has_no_winner_and_no_numbers():
    record = core().sim_absent_record(2, 0, 'sim absent: reset: no answer within 1000.0 ms; no command')
    assert record.winner == int(Source.UNKNOWN) and record.degraded_flags == int(D.SIM_ABSENT)
    assert record.executed_action is None and record.to_action is None and record.rl_action is None
    assert not (record.to_available or record.rl_available or record.planner_success)
    assert all(math.isnan(v) for v in (record.to_reward, record.rl_reward, record.rl_log_prob, record.rl_value,
                                       record.planner_solve_time, record.planner_latency, record.learner_latency,
                                       record.simulate_latency, record.decision_latency))
    assert record.time_to_goal == math.inf


# ------------------------------------------------------------------ goals and their frame
@pytest.mark.parametrize('frame', ['map', ''])
def test_a_goal_in_another_frame_or_none_is_refused_and_the_previous_one_stays(frame):
    arbiter = core()
    first = arbiter.gate_goal(frame, (9.0, 9.0))
    assert first.goal_xy is None and first.problem.flags == D.GOAL_REFUSED | D.NO_GOAL and first.refusal
    assert arbiter.questions_for(OBSERVATION, STATE, first.goal_xy).plan is None     # nothing to plan toward
    accepted = arbiter.gate_goal('odom', GOAL)
    assert accepted.goal_xy == GOAL and not accepted.problem and accepted.refusal == ''
    refused = arbiter.gate_goal(frame, (9.0, 9.0))
    assert refused.goal_xy == GOAL and refused.problem.flags == D.GOAL_REFUSED
    assert arbiter.goals_refused == 2

    arbitration = step(arbiter, plan_ok(), act_ok(), rewards=(0.2, 0.1), goal=refused)
    assert arbitration.verdict.winner is Source.TO and arbitration.verdict.flags == D.GOAL_REFUSED
    arbiter.start_episode()                      # a valid goal of the last episode is not this one's
    assert arbiter.gate_goal(frame, GOAL).goal_xy is None


def test_no_goal_in_the_episode_means_no_to_candidate():
    arbiter = core()
    gate = arbiter.gate_goal('base_link', GOAL)
    questions = arbiter.questions_for(OBSERVATION, STATE, gate.goal_xy)
    assert questions.plan is None and questions.act is not None
    arbitration = step(arbiter, None, act_ok(), goal=gate)
    assert arbitration.verdict.winner is Source.RL
    assert arbitration.verdict.flags == D.GOAL_REFUSED | D.NO_GOAL | D.NO_TO_ACTION


def test_a_new_goal_or_episode_plans_cold_the_same_goal_warm():
    arbiter = core(deterministic=True)
    first = arbiter.questions_for(OBSERVATION, STATE, GOAL)
    assert first.plan.cold_start and first.plan.state == STATE and first.plan.goal_xy == GOAL
    assert first.act.observation == OBSERVATION and first.act.deterministic
    assert not arbiter.questions_for(OBSERVATION, STATE, GOAL).plan.cold_start
    assert arbiter.questions_for(OBSERVATION, STATE, (4.0, 0.0)).plan.cold_start
    arbiter.start_episode()
    assert arbiter.questions_for(OBSERVATION, STATE, (4.0, 0.0)).plan.cold_start
    assert core(Mode.TO).questions_for(OBSERVATION, STATE, GOAL).act is None
    assert core(Mode.POLICY).questions_for(OBSERVATION, STATE, GOAL).plan is None


# ------------------------------------------------------------------ look-ahead
def test_the_lookahead_is_used_only_for_exactly_the_predicted_step():
    arbiter = core()
    arbitration = step(arbiter, plan_ok(), act_ok(), rewards=(0.1, 0.2))
    prediction = arbiter.prediction(arbitration, GOAL)
    executed = arbitration.executed_outcome()
    assert (prediction.observation, prediction.state, prediction.goal_xy) == (executed.observation, executed.state,
                                                                             GOAL)
    arbiter.hold_early(prediction, 'calls sent ahead')
    real_state = CarStateValues(*(getattr(executed.state, n) for n in ('x', 'y', 'yaw', 'steering_angle', 'vx',
                                                                        'vy', 'yaw_rate', 'steering_rate')),
                                stamp=(99, 0), frame_id='odom')       # another stamp: only the state counts
    assert arbiter.take_early(executed.observation, real_state, GOAL) == ('calls sent ahead', None)
    assert (arbiter.early_hits, arbiter.early_misses) == (1, 0)
    assert arbiter.take_early(executed.observation, real_state, GOAL) == (None, None)     # used once


@pytest.mark.parametrize('change', ['observation', 'state', 'goal'])
def test_a_lookahead_that_predicted_anything_else_is_abandoned(change):
    arbiter = core()
    arbitration = step(arbiter, plan_ok(), act_ok(), rewards=(0.1, 0.2))
    executed = arbitration.executed_outcome()
    arbiter.hold_early(arbiter.prediction(arbitration, GOAL), 'calls sent ahead')
    observation, state, goal = executed.observation, executed.state, GOAL
    if change == 'observation':
        observation = observation[:-1] + (np.nextafter(observation[-1], 1.0),)      # one bit off
    elif change == 'state':
        state = CarStateValues(np.nextafter(state.x, 9.0), *(getattr(state, n) for n in (
            'y', 'yaw', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')))
    else:
        goal = (3.0, 1.5)
    assert arbiter.take_early(observation, state, goal) == (None, 'calls sent ahead')
    assert (arbiter.early_hits, arbiter.early_misses) == (0, 1)


def test_no_lookahead_when_the_flag_moves_nothing_was_simulated_or_it_is_off():
    arbiter = core()
    reached = outcome(0.9, goal_reached=True)
    proposal = arbiter.propose(plan_ok(), act_ok())
    arbitration = arbiter.decide(proposal, simulated(proposal, 0.1, 0.9, rl=reached))
    assert arbitration.executed_outcome() is reached and arbiter.prediction(arbitration, GOAL) is None
    assert arbiter.prediction(step(arbiter, plan_ok(), ABSENT), GOAL) is None           # not simulated
    off = core(look_ahead=False)
    assert off.prediction(step(off, plan_ok(), act_ok()), GOAL) is None


def test_a_new_episode_or_a_dropped_step_hands_the_lookahead_back():
    arbiter = core()
    arbiter.hold_early(arbiter.prediction(step(arbiter, plan_ok(), act_ok()), GOAL), 'ahead')
    assert arbiter.start_episode() == 'ahead' and arbiter.drop_early() is None
    arbiter.hold_early(arbiter.prediction(step(arbiter, plan_ok(), act_ok()), GOAL), 'ahead')
    assert arbiter.drop_step() == 'ahead' and arbiter.stale_steps_dropped == 1


def test_a_lookahead_answer_is_due_from_its_steps_observation():
    assert answer_deadline(sent_s=10.0, step_began_s=10.5, timeout_s=0.02) == 10.52      # asked ahead
    assert answer_deadline(sent_s=10.5, step_began_s=10.0, timeout_s=0.02) == 10.52      # asked in the step
    assert answer_deadline(sent_s=10.5, step_began_s=-math.inf, timeout_s=1.0) == 11.5


# ------------------------------------------------------------------ real time: complete steps
def test_a_step_is_complete_when_observation_state_and_goal_carry_one_stamp_and_is_taken_once():
    inputs = ControlStepInputs()
    assert not inputs.hear('state', (1, 0), 's1') and not inputs.hear('observation', (1, 0), 'o1')
    assert not inputs.hear('goal', (0, 9), 'g0')                   # another step's goal
    assert inputs.take() is None
    assert inputs.hear('goal', (1, 0), 'g1')
    assert inputs.take() == ('o1', 's1', 'g1') and inputs.take() is None
    assert not inputs.hear('goal', (1, 0), 'g1 again')             # decided once: its observation is gone
    assert not inputs.hear('state', (2, 0), 's2') and not inputs.hear('goal', (2, 0), 'g2')
    assert inputs.hear('observation', (2, 0), 'o2')
    assert not inputs.hear('state', (3, 0), 's3') and not inputs.hear('goal', (3, 0), 'g3')
    assert inputs.hear('observation', (3, 0), 'o3')                # not taken in time: the latest step wins
    assert inputs.take() == ('o3', 's3', 'g3')
    with pytest.raises(ValueError):
        inputs.hear('odom', (3, 0), 'x')


# ------------------------------------------------------------------ real time: stale steps
def test_a_step_of_an_episode_that_is_over_is_dropped_before_and_after_deciding():
    arbiter = core()
    arbiter.hear_observation(1)
    assert arbiter.take_up(1, 4) == (None, None)
    arbiter.hear_observation(2)                           # the sim reset meanwhile
    why, _ = arbiter.stale_after_deciding(1, step(arbiter, plan_ok(), act_ok()))
    assert why is not None and arbiter.stale_steps_dropped == 1
    why, _ = arbiter.take_up(1, 5)
    assert why is not None and arbiter.stale_steps_dropped == 2
    assert arbiter.take_up(2, 0) == (None, None)
    proposal = arbiter.propose(plan_ok(), act_ok())
    arbitration = arbiter.decide(proposal, simulated(proposal, 0.1, 0.2, episode=2, step=0), expected_step=(2, 0))
    assert arbiter.stale_after_deciding(2, arbitration) == (None, None) and arbiter.stale_steps_dropped == 2


def test_a_simulation_answered_from_another_episode_drops_the_step():
    arbiter = core()
    arbiter.hear_observation(2)
    arbiter.take_up(2, 0)
    proposal = arbiter.propose(plan_ok(), act_ok())
    arbitration = arbiter.decide(proposal, simulated(proposal, 0.1, 0.2, episode=1, step=0), expected_step=(2, 0))
    assert arbitration.verdict.flags == D.SIMULATE_STALE
    arbiter.hold_early(arbiter.prediction(step(arbiter, plan_ok(), act_ok()), GOAL), 'ahead')
    why, abandoned = arbiter.stale_after_deciding(2, arbitration)
    assert why is not None and abandoned == 'ahead' and arbiter.stale_steps_dropped == 1


def test_a_new_episode_in_real_time_starts_the_memory_afresh():
    arbiter = core(Mode.TO)
    arbiter.hear_observation(1)
    arbiter.take_up(1, 0)
    arbiter.gate_goal('odom', GOAL)
    step(arbiter, plan_ok(), None)
    arbiter.take_up(1, 1)                                 # same episode: the plan is still there to shift
    assert step(arbiter, LATE, None).planner.candidate is not None
    arbiter.hear_observation(3)
    arbiter.take_up(3, 7)                                 # another episode (a restarted sim need not start at 0)
    assert step(arbiter, LATE, None).planner.candidate is None
    assert arbiter.gate_goal('map', GOAL).goal_xy is None


# ------------------------------------------------------------------ episodes and the flags
def test_the_episode_tally_and_seeds():
    tally = EpisodeTally(episode=3, seed=1000)
    for reward, goals, winner in ((0.5, 0, Source.TO), (0.25, 1, Source.RL), (-0.125, 1, Source.RL)):
        tally.add(reward, goals, winner)
    assert (tally.episode_return, tally.goals_reached, tally.steps, tally.policy_steps) == (0.625, 1, 3, 2)
    assert tally.policy_share(Mode.COTO) == 2 / 3 and math.isnan(tally.policy_share(Mode.POLICY))
    assert math.isnan(EpisodeTally(0, 0).policy_share(Mode.COTO))
    assert (episode_seed(100, 2), episode_seed(-1, 2)) == (102, -1)


def test_reached_flags_are_remembered_for_the_episode():
    arbiter = core()
    arbiter.note_flag(GOAL, True)
    arbiter.note_flag((4.0, 4.0), False)
    arbiter.note_flag(None, True)
    assert arbiter.reached_flags == [GOAL]
    arbiter.start_episode()
    assert arbiter.reached_flags == []


def test_an_empty_odom_frame_is_refused():
    with pytest.raises(ValueError, match='odom_frame'):
        ArbiterCore(ArbiterConfig(odom_frame=''))


# ------------------------------------------------------------------ the comparisons that ask the world
def test_the_lookahead_asks_for_the_plans_values_from_both_end_states_and_adds_them():
    from coto_arbiter.comparisons import PlanValuesQuestion, WorldAnswer

    asked = []

    def ask(question):
        asked.append(question)
        return WorldAnswer((0.5, 0.0), latency_s=0.004)

    arbitration = step(core(comparison='lookahead'), plan_ok(), act_ok(), rewards=(0.10, 0.12), ask=ask)
    (question,) = asked
    assert isinstance(question, PlanValuesQuestion) and question.goal_xy == GOAL
    assert [s.x for s in question.states] == [1.0, 2.0] and question.reached == (False, False)   # [TO's, RL's]
    verdict = arbitration.verdict
    assert verdict.winner is Source.TO and (verdict.to_value, verdict.rl_value) == (0.5, 0.0)   # 0.6 beats 0.12
    assert verdict.flags == D.NONE
    record = core(comparison='lookahead').decision_record(0, 3, arbitration, 0.01)
    assert (record.comparison, record.to_ahead_value, record.comparison_latency) == ('lookahead', 0.5, 0.004)


@pytest.mark.parametrize('comparison, flag', [('lookahead', D.LOOKAHEAD_UNAVAILABLE),
                                               ('horizon', D.CONTINUATION_UNAVAILABLE)])
def test_a_comparison_the_world_does_not_answer_in_time_falls_back_to_one_step_with_its_flag(comparison, flag):
    from coto_arbiter.comparisons import WorldAnswer

    late = step(core(comparison=comparison), plan_ok(), act_ok(), rewards=(0.10, 0.12),
                ask=lambda question: WorldAnswer(problem='no answer within 50.0 ms', late=True))
    assert late.verdict.winner is Source.RL and late.verdict.flags == flag      # the one-step rewards decided
    assert f'{comparison} unavailable (no answer within 50.0 ms): one-step comparison' in late.verdict.degraded_reason
    nobody = step(core(comparison=comparison), plan_ok(), act_ok(), rewards=(0.10, 0.12))
    assert nobody.verdict.flags == flag and 'nobody to ask' in nobody.verdict.degraded_reason


def test_the_horizon_asks_with_the_candidates_their_order_and_the_version_that_proposed_the_policys():
    from coto_arbiter.comparisons import ContinuationQuestion, WorldAnswer

    asked = []
    arbiter = core(comparison='horizon')
    arbitration = step(arbiter, plan_ok(), act_ok(), ask=lambda q: asked.append(q) or WorldAnswer(
        (0.0, 1.0), policy_version=7, to_path_xy=(1.0, 0.0), rl_path_xy=(2.0, 0.0)))
    (question,) = asked
    assert isinstance(question, ContinuationQuestion)
    assert question.actions == (PLAN, POLICY) and question.policy_version == 7 and question.replan_steps == 1
    assert question.order == simulation_order(Source.TO)
    record = arbiter.decision_record(0, 3, arbitration, 0.01)
    assert (record.continuation_policy_version, record.to_continuation_xy, record.rl_continuation_xy) == \
        (7, (1.0, 0.0), (2.0, 0.0))


def test_the_one_step_rule_asks_nothing():
    arbitration = step(core(), plan_ok(), act_ok(), ask=lambda question: pytest.fail('asked'))
    assert arbitration.comparison is None and arbitration.verdict.winner is Source.RL


def test_the_transition_carries_what_was_compared():
    arbiter = core()
    arbitration = step(arbiter, plan_ok(), act_ok(), rewards=(0.10, 0.12))
    record = arbiter.transition(1, 3, OBSERVATION, arbitration, 0.12, (1.0,) * 7)
    assert (record.to_action, record.rl_action) == (PLAN, POLICY)
    assert (record.to_reward, record.rl_reward, record.rl_log_prob, record.rl_value) == (0.10, 0.12, -1.2, 0.4)
    assert record.to_next_observation == record.rl_next_observation == (2.4, 0.2, 0.03, 1.6, 0.0, 0.1, 0.0)

"""The decision of Algorithm 1 and its degraded paths (pure logic, no environment)."""
import math

import numpy as np
import pytest

from coto_arbiter.arbitration import (MAX_TIE_BAND_M, BRAKE, Candidate, Mode, Source, decide, head_start_pays,
                                      needs_simulation, rl_wins, simulation_order)

TO = Candidate(np.array([1.0, 0.1]), Source.TO)
RL = Candidate(np.array([2.5, -0.3]), Source.RL, log_prob=-1.2, value=0.4)


@pytest.mark.parametrize('to_reward, rl_reward, expected', [
    (0.10, 0.11, Source.RL),     # strictly better policy wins
    (0.10, 0.10, Source.TO),     # ties go to the TO
    (0.10, 0.09, Source.TO),
    (0.10, math.nan, Source.TO),  # a broken simulation of the policy action never wins
    (math.nan, 0.05, Source.RL),
    (-0.2, -0.1, Source.RL),
])
def test_larger_one_step_reward_wins_ties_to_to(to_reward, rl_reward, expected):
    verdict = decide(Mode.COTO, TO, RL, [to_reward, rl_reward])
    assert verdict.winner is expected
    np.testing.assert_array_equal(verdict.action, TO.action if expected is Source.TO else RL.action)
    assert rl_wins(to_reward, rl_reward) == (expected is Source.RL)


def test_simulation_only_when_there_is_a_choice():
    assert needs_simulation(Mode.COTO, TO, RL)
    assert not needs_simulation(Mode.COTO, None, RL)
    assert not needs_simulation(Mode.COTO, TO, None)
    assert not needs_simulation(Mode.TO, TO, RL)
    assert not needs_simulation(Mode.POLICY, TO, RL)


def test_the_likely_winner_is_simulated_last_and_the_policy_gets_a_head_start_only_when_it_is_first():
    assert simulation_order(Source.TO) == (Source.RL, Source.TO) and head_start_pays(Source.TO)
    assert simulation_order(Source.RL) == (Source.TO, Source.RL) and not head_start_pays(Source.RL)


def test_absent_learner_means_to_only_and_says_so():
    verdict = decide(Mode.COTO, TO, None, None, ['act: service absent'])
    assert verdict.winner is Source.TO
    assert 'act: service absent' in verdict.degraded_reason
    assert 'TO only' in verdict.degraded_reason


def test_unavailable_simulation_falls_back_to_the_bounded_side():
    verdict = decide(Mode.COTO, TO, RL, None, ['simulate: no answer within 30.0 ms'])
    assert verdict.winner is Source.TO
    assert 'simulate' in verdict.degraded_reason


def test_degraded_planner_is_reported():
    shifted = Candidate(np.array([1.0, 0.0]), Source.TO, degraded=True)
    verdict = decide(Mode.COTO, shifted, RL, [0.2, 0.1])
    assert verdict.winner is Source.TO
    assert 'previous plan shifted' in verdict.degraded_reason


def test_nothing_proposed_brakes():
    for mode in Mode:
        verdict = decide(mode, None, None)
        assert verdict.winner is Source.FALLBACK
        np.testing.assert_array_equal(verdict.action, BRAKE)
        assert verdict.degraded_reason


def test_single_modes_ignore_the_other_side():
    assert decide(Mode.TO, TO, RL).winner is Source.TO
    assert decide(Mode.POLICY, TO, RL).winner is Source.RL
    assert decide(Mode.POLICY, TO, None).winner is Source.TO


def test_wrong_number_of_rewards_is_an_error():
    with pytest.raises(ValueError, match='simulated rewards'):
        decide(Mode.COTO, TO, RL, [0.1])


def test_mode_parsing():
    assert Mode.parse('coto') is Mode.COTO
    assert Mode.parse('TO-only') is Mode.TO
    assert Mode.parse('policy-only') is Mode.POLICY
    with pytest.raises(ValueError, match="unknown arbiter mode 'greedy'"):
        Mode.parse('greedy')


def test_a_margin_makes_the_policy_win_only_by_more_than_it():
    assert decide(Mode.COTO, TO, RL, [0.100, 0.1005]).winner is Source.RL          # Algorithm 1: any gain
    assert decide(Mode.COTO, TO, RL, [0.100, 0.1005], rl_margin=0.001).winner is Source.TO
    assert decide(Mode.COTO, TO, RL, [0.100, 0.102], rl_margin=0.001).winner is Source.RL
    with pytest.raises(ValueError, match='rl_margin'):
        decide(Mode.COTO, TO, RL, [0.1, 0.2], rl_margin=-0.011)


def test_a_tie_band_lets_the_policy_win_near_ties_and_no_more():
    """rl_margin < 0: the policy wins when at most -rl_margin worse; never beyond MAX_TIE_BAND_M."""
    assert decide(Mode.COTO, TO, RL, [0.100, 0.100], rl_margin=-0.002).winner is Source.RL
    assert decide(Mode.COTO, TO, RL, [0.100, 0.0985], rl_margin=-0.002).winner is Source.RL
    assert decide(Mode.COTO, TO, RL, [0.100, 0.0975], rl_margin=-0.002).winner is Source.TO
    assert decide(Mode.COTO, TO, RL, [0.100, 0.0], rl_margin=-MAX_TIE_BAND_M).winner is Source.TO
    with pytest.raises(ValueError, match='tie band of at most 0.01 m'):
        decide(Mode.COTO, TO, RL, [0.1, 0.2], rl_margin=-MAX_TIE_BAND_M - 1e-9)


# --- the look-ahead comparison's value --------------------------------------------------------------------------
from coto_arbiter.arbitration import lookahead_value  # noqa: E402

VALUE = dict(goal_radius_m=0.2, step_s=0.05, arrival_credit_mps=3.0)


def test_lookahead_value_is_the_distance_given_up_when_the_plan_does_not_arrive():
    path = np.array([[0.0, 0.0], [0.1, 0.0], [0.3, 0.0]])   # towards a goal 2 m ahead
    assert lookahead_value(path, [2.0, 0.0], **VALUE) == pytest.approx(0.3)
    assert lookahead_value(path[::-1], [2.0, 0.0], **VALUE) == pytest.approx(-0.3)  # driving away: negative


def test_lookahead_value_credits_the_time_an_earlier_arrival_saves():
    goal = [1.0, 0.0]
    early = np.array([[0.0, 0.0], [0.9, 0.0], [0.9, 0.0]])    # inside the radius at t = 0.5 * 0.05 * (0.8/0.9)
    late = np.array([[0.0, 0.0], [0.5, 0.0], [0.85, 0.0]])
    assert lookahead_value(early, goal, **VALUE) > lookahead_value(late, goal, **VALUE) > 0.8
    crossing = (0.8 / 0.9) * 0.05
    assert lookahead_value(early, goal, **VALUE) == pytest.approx(0.8 + 3.0 * (0.1 - crossing))
    # Continuous at arrival on the horizon's end: just outside vs just inside at the last stage.
    outside = np.array([[0.0, 0.0], [0.4, 0.0], [0.8 - 1e-9, 0.0]])
    inside = np.array([[0.0, 0.0], [0.4, 0.0], [0.8, 0.0]])
    assert lookahead_value(outside, goal, **VALUE) == pytest.approx(lookahead_value(inside, goal, **VALUE), abs=1e-6)


def test_lookahead_decides_on_reward_plus_value_and_keeps_the_rewards_in_the_verdict():
    # The TO gives up 2 mm now for a manoeuvre worth 0.5 m; the policy wins the step and leaves the TO 0.1 m.
    verdict = decide(Mode.COTO, TO, RL, [-0.002, 0.0], lookahead_values=[0.5, 0.1])
    assert verdict.winner is Source.TO
    assert (verdict.to_reward, verdict.rl_reward, verdict.to_value, verdict.rl_value) == (-0.002, 0.0, 0.5, 0.1)
    assert decide(Mode.COTO, TO, RL, [-0.002, 0.0]).winner is Source.RL           # the one-step veto
    assert decide(Mode.COTO, TO, RL, [0.0, 0.0], lookahead_values=[0.3, 0.3]).winner is Source.TO  # ties: TO


def test_a_missing_lookahead_value_falls_back_to_the_one_step_comparison_and_says_so():
    verdict = decide(Mode.COTO, TO, RL, [0.0, 0.001], lookahead_values=[0.5, math.nan])
    assert verdict.winner is Source.RL
    assert 'look-ahead unavailable' in verdict.degraded_reason
    with pytest.raises(ValueError, match='look-ahead values of \\[TO, RL\\]'):
        decide(Mode.COTO, TO, RL, [0.0, 0.0], lookahead_values=[0.5])


def test_the_arbitration_config_has_one_vocabulary_and_takes_the_old_names():
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.comparisons import RULES, Horizon, Lookahead, OneStep

    assert [ArbitrationConfig(mode=name).mode for name in ('coto', 'to', 'to-only', 'policy', 'policy-only', 'ppo')] \
        == ['coto', 'to', 'to', 'policy', 'policy', 'policy']
    assert [ArbitrationConfig(mode=name).arbiter_mode for name in ('coto', 'to', 'policy')] == list(Mode)
    assert Mode.parse(' To-Only ') is Mode.TO and Mode.parse('ppo') is Mode.POLICY
    assert [type(ArbitrationConfig(comparison=name).rule()) for name in RULES] == [OneStep, Lookahead, Horizon]
    assert ArbitrationConfig(comparison='horizon', horizon_replan_steps=3).rule().replan_steps == 3
    with pytest.raises(ValueError, match="ArbitrationConfig.comparison must be one of one-step, lookahead, horizon, "
                                         "got 'look-ahead' \\(did you mean 'lookahead'\\?\\)"):
        ArbitrationConfig(comparison='look-ahead')
    with pytest.raises(ValueError, match='ArbitrationConfig.rl_margin must be in'):
        ArbitrationConfig(rl_margin=-0.02)
    with pytest.raises(ValueError, match="unknown arbiter mode 'too'"):
        Mode.parse('too')


# --- structured degradation (Degradation flags, Decision.degraded_flags) ------------------------------------
def test_each_degraded_path_has_its_flags():
    from coto_arbiter.arbitration import Degradation as D
    to = Candidate(np.array([1.0, 0.0]), Source.TO)
    shifted = Candidate(np.array([1.0, 0.0]), Source.TO, degraded=True)
    rl = Candidate(np.array([2.0, 0.1]), Source.RL)
    assert decide(Mode.COTO, to, rl, [0.1, 0.2]).flags == D.NONE
    assert decide(Mode.COTO, shifted, rl, [0.1, 0.2], missing_flags=D.PLANNER_LATE).flags == \
        D.PLANNER_LATE | D.PLANNER_SHIFTED
    assert decide(Mode.COTO, to, None, missing_flags=D.LEARNER_LATE).flags == D.LEARNER_LATE | D.NO_POLICY_ACTION
    assert decide(Mode.COTO, None, rl).flags == D.NO_TO_ACTION
    braked = decide(Mode.COTO, None, None)
    assert braked.winner is Source.FALLBACK and braked.flags == D.NO_TO_ACTION | D.NO_POLICY_ACTION | D.BRAKING
    # A simulation the caller knew was late keeps its flag; one that is just missing is a failure.
    assert decide(Mode.COTO, to, rl, None, missing_flags=D.SIMULATE_LATE).flags == D.SIMULATE_LATE
    assert decide(Mode.COTO, to, rl, None).flags == D.SIMULATE_FAILED
    assert decide(Mode.COTO, to, rl, [0.1, 0.2], lookahead_values=[math.nan, 1.0]).flags == D.LOOKAHEAD_UNAVAILABLE
    assert decide(Mode.TO, None, None).flags == D.NO_TO_ACTION | D.BRAKING
    assert decide(Mode.TO, to, None).flags == D.NONE          # no policy in TO-only mode is no degradation
    assert decide(Mode.POLICY, to, None).flags == D.NO_POLICY_ACTION
    assert (D.PLANNER_LATE | D.NO_TO_ACTION).names() == ['planner_late', 'no_to_action'] and D.NONE.names() == []


def test_the_decision_message_carries_the_same_bits():
    from coto_arbiter.arbitration import Degradation
    Decision = pytest.importorskip('coto_interfaces.msg').Decision
    constants = {name[len('DEGRADED_'):]: getattr(Decision, name) for name in dir(Decision)
                 if name.startswith('DEGRADED_')}
    assert constants == {member.name: member.value for member in Degradation if member}


# --- the horizon comparison's value ------------------------------------------------------------------------
def _distance_to_go(yaw, position=(0.3, 0.0), goal=(2.0, 0.0)):
    from coto_planner.config import PlannerConfig
    from coto_planner.time_to_goal import turn_then_straight_time

    c = PlannerConfig()
    return c.max_velocity_mps * turn_then_straight_time(
        (position[0], position[1], yaw, 0.0), goal, wheelbase=c.wheelbase_m, rear_axle_to_com=c.rear_axle_to_com_m,
        max_velocity=c.max_velocity_mps, max_steering=c.max_steering_rad, max_steering_rate=math.inf,
        goal_radius=0.2)


def test_horizon_value_is_the_progress_for_a_car_that_ends_on_the_line_to_the_goal():
    from coto_arbiter.arbitration import horizon_value

    path = np.array([[0.0, 0.0], [0.1, 0.0], [0.3, 0.0]])
    assert _distance_to_go(0.0) == pytest.approx(2.0 - 0.3 - 0.2)            # straight on: the line, no arc
    assert _distance_to_go(math.pi) == pytest.approx(2.0 - 0.3 - 0.2)        # straight back: reversing is free
    assert horizon_value(path, [2.0, 0.0], _distance_to_go(0.0), **VALUE) == pytest.approx(
        lookahead_value(path, [2.0, 0.0], **VALUE))


def test_horizon_value_charges_the_turn_still_needed_and_leaves_arrivals_as_lookahead_values_them():
    from coto_arbiter.arbitration import horizon_value

    path = np.array([[0.0, 0.0], [0.1, 0.0], [0.3, 0.0]])
    across = horizon_value(path, [2.0, 0.0], _distance_to_go(math.pi / 2), **VALUE)
    assert across < 0.3 - 0.02, across                                     # the same progress, a quarter turn left
    # Parked: the same position at both ends, the goal abeam inside the turning circle.
    parked = np.array([[0.0, 0.0], [0.0, 0.0]])
    beside = _distance_to_go(0.0, position=(0.0, 0.0), goal=(0.0, 0.4))
    assert horizon_value(parked, [0.0, 0.4], beside, **VALUE) < -0.3       # standing still is charged the loop
    arriving = np.array([[0.0, 0.0], [0.9, 0.0], [0.9, 0.0]])
    assert horizon_value(arriving, [1.0, 0.0], 123.0, **VALUE) == lookahead_value(arriving, [1.0, 0.0], **VALUE)

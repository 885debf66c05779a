"""Algorithm 1's inner step on an in-process environment, planner and policy (no middleware).

``CoTOController`` follows ``coto_sim.rollout.Controller``, so the evaluation loop, the trainer and the
benchmarks run the same code. One step:

1. the planner (a TO ``Controller``) proposes ``a_TO`` from the real state;
2. the policy proposes ``a_RL ~ pi(.|s)`` (or its mode when deterministic);
3. ``env.simulate([a_TO, a_RL])`` gives both one-step rewards from the same state, leaving it untouched;
4. the comparison (``coto_arbiter.comparisons``, chosen by :class:`~coto_arbiter.arbitration_config.ArbitrationConfig`)
   asks this module's :class:`InProcessWorld` what it needs beyond the rewards, and
   :func:`coto_arbiter.arbitration.decide` picks the larger reward plus value (ties to the TO).

The caller then executes the returned action with ``env.step``; since it is bitwise one of the simulated
candidates, CarFlagRun commits the shadow result instead of simulating it a third time, so a CoTO step costs
two control-step simulations, one solve and one policy forward: the floor of design.md §6.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from coto_arbiter.arbitration import (Candidate, Mode, Source, Verdict, decide, horizon_value, needs_simulation,
                                      simulation_order)
from coto_arbiter.arbitration_config import ArbitrationConfig
from coto_arbiter.comparisons import ContinuationQuestion, PlanValuesQuestion


@dataclass
class StepTimings:
    """Wall time of each part of the last step [s]; NaN for a part that did not run."""

    planner_s: float = float('nan')
    policy_s: float = float('nan')
    simulate_s: float = float('nan')   # the shadow simulation, and with a look-ahead its plans from both end states


@dataclass
class CoTOStep:
    """Everything one arbitrated step produced, for the trainer (datasets) and the records."""

    verdict: Verdict
    to: Optional[Candidate]
    rl: Optional[Candidate]
    planner_info: dict[str, Any] = field(default_factory=dict)
    timings: StepTimings = field(default_factory=StepTimings)

    @property
    def chose_policy(self) -> bool:
        return self.verdict.winner is Source.RL


def simulate_pair_outcomes(env: Any, to_action: np.ndarray, rl_action: np.ndarray, likely_winner: Source) -> list[Any]:
    """The shadow outcomes ``[TO's, RL's]`` (reward, observation, ...) of both candidates from the current state.

    CarFlagRun leaves the world holding the last simulated candidate's end state, so executing that one
    afterwards costs nothing, while executing the other one re-simulates it. Winners come in runs (the TO
    early in training, the policy later), so the side that won the previous step is simulated last.
    """
    order = simulation_order(likely_winner)
    actions = {Source.TO: to_action, Source.RL: rl_action}
    by_source = dict(zip(order, env.simulate([actions[source] for source in order])))
    return [by_source[Source.TO], by_source[Source.RL]]


def mode_actions(policy: Any, observations: np.ndarray) -> np.ndarray:
    """The policy's deterministic actions for a batch of observations, shape (n, 2): ``mode_actions`` where the
    policy has it (``coto_learner.policy.BetaPolicy``, without the log-prob and the critic), else the ``action``
    of ``act(..., deterministic=True)``."""
    observations = np.asarray(observations, dtype=float).reshape(-1, np.shape(observations)[-1])
    if hasattr(policy, 'mode_actions'):
        actions = policy.mode_actions(observations)
    else:
        actions = policy.act(observations, deterministic=True).action
    return np.asarray(actions, dtype=float).reshape(len(observations), 2)


def horizon_values(env: Any, planner: Any, policy: Any, question: ContinuationQuestion,
                   paths: Optional[dict[int, np.ndarray]] = None) -> list[float]:
    """``[V_TO, V_RL]`` for the horizon comparison: each candidate continued by its own controller in the
    simulator (``env.shadow_continuation``) and valued as :func:`coto_arbiter.arbitration.lookahead_value`
    values a plan, over the same time: the rest of the TO's horizon after the candidate's step.

    The TO's action is continued by the TO, re-solving from the simulated car every ``question.replan_steps`` steps
    (in between: the commands of its last plan, :func:`coto_planner.to_controller.plan_to_actions`); the
    policy's by the policy's mode. So the candidates compete as the paper's do, simulated and then compared,
    only over the plan's horizon instead of one step: a manoeuvre that gives up millimetres now and pays within
    the horizon is no longer vetoed, and each controller is judged by what it would itself do next, in the car,
    not by the TO's model. The TO's warm start is left as it was. A continuation that reaches the flag is
    credited as a plan that does (``arrival_credit_mps`` for the rest of the horizon). ``paths``, when given, gets
    each continued candidate's path (index 0: the TO's, 1: the policy's), for the records.

    Replanning every step (the default) is what makes the TO's continuation honest: its plans are kinematic with
    velocity as an input, so executed open loop they can be far off (a plan that reverses for one stage and then
    drives forward at full lock promised +2.4 m over 1 s and made -0.4 m in the car; results/beyond-the-paper.md,
    section 10).
    """
    from coto_planner.time_to_goal import turn_then_straight_time
    from coto_planner.to_controller import plan_to_actions

    config = planner.config
    plan = planner.last_plan
    if plan is None:
        raise ValueError("arbitration 'horizon' needs the TO's plan of this step (planner.last_plan)")
    optimizer = planner.optimizer
    goal = np.asarray(question.goal_xy, dtype=float)
    replan_steps = question.replan_steps
    steps = config.horizon_steps - 1
    value_args = dict(goal_radius_m=config.goal_radius_m, step_s=config.step_s,
                      arrival_credit_mps=config.max_velocity_mps)
    # The TO's commands being followed, and the row of the next one (row 0 of this step's plan is a_TO).
    rows, row = plan_to_actions(plan, env.car_state().steering_angle, config), 1

    def arrived(state: Any) -> bool:
        return math.hypot(state.x - goal[0], state.y - goal[1]) <= config.goal_radius_m

    def follow_to(k: int, state: Any, observation: np.ndarray) -> Optional[np.ndarray]:
        nonlocal rows, row
        if arrived(state):
            return None
        if (k + 1) % replan_steps == 0:
            rows, row = plan_to_actions(optimizer.solve(state, goal), state.steering_angle, config), 0
        command = rows[min(row, len(rows) - 1)]
        row += 1
        return command

    def follow_policy(k: int, state: Any, observation: np.ndarray) -> Optional[np.ndarray]:
        return None if arrived(state) else mode_actions(policy, observation)[0]

    def distance_to_go_m(state: Any) -> float:
        # The turn-then-straight way from the end state, steering taken as instant: a geometric length, with
        # no term that depends on where the hinge happens to be (that would rank end states by it).
        q = (state.x, state.y, state.yaw, state.steering_angle)
        return config.max_velocity_mps * turn_then_straight_time(
            q, goal, wheelbase=config.wheelbase_m, rear_axle_to_com=config.rear_axle_to_com_m,
            max_velocity=config.max_velocity_mps, max_steering=config.max_steering_rad,
            max_steering_rate=math.inf, goal_radius=config.goal_radius_m)

    values = [math.nan, math.nan]
    memory = optimizer.warm_start_memory()
    try:
        # The world holds the end state of the candidate simulated last (simulation_order): continue it first.
        for source in reversed(question.order):
            i = 0 if source is Source.TO else 1
            if question.reached[i]:
                values[i] = config.max_velocity_mps * steps * config.step_s   # lookahead_value of arriving at 0
                continue
            path, last = env.shadow_continuation(np.array(question.actions[i]),
                                                 follow_to if source is Source.TO else follow_policy, steps)
            values[i] = horizon_value(path, goal, distance_to_go_m(last), **value_args)
            if paths is not None:
                paths[i] = path
    finally:
        optimizer.restore_warm_start_memory(memory)
    return values


class InProcessWorld:
    """The world a comparison asks (``coto_arbiter.comparisons``), in process: the env's exact shadow simulation,
    the TO controller and the policy. The graph's arbiter asks the same questions of the planner's ``plan_values``
    and the continuation node's ``continuation`` services."""

    def __init__(self, env: Any, planner: Any = None, policy: Any = None) -> None:
        self.env, self.planner, self.policy = env, planner, policy

    def answer(self, question: Any) -> list[float]:
        """``[V_TO, V_RL]`` for ``question``. Plans made from the end states are offered to the TO controller:
        the next step takes the one made from the state the car lands in (the winner's)."""
        if isinstance(question, PlanValuesQuestion):
            return self.planner.plan_values(question.states, question.reached, question.goal_xy)
        if isinstance(question, ContinuationQuestion):
            if self.policy is None:
                raise ValueError("arbitration 'horizon' needs the policy, to continue its candidate")
            return horizon_values(self.env, self.planner, self.policy, question)
        raise TypeError(f'no world answer for {type(question).__name__}')


def arbitrate(env: Any, arbitration: ArbitrationConfig, to: Optional[Candidate], rl: Optional[Candidate], *,
              planner: Any = None, likely_winner: Source = Source.TO,
              policy: Any = None) -> tuple[Verdict, Optional[list[Any]]]:
    """Algorithm 1's choice on an in-process environment, written once for the controller and the trainer's env.

    Shadow-simulates both candidates when there is a choice (:func:`needs_simulation`), asks the world what the
    comparison needs beyond the one-step rewards (:class:`InProcessWorld`), and lets
    :func:`coto_arbiter.arbitration.decide` pick. Returns the verdict and the shadow outcomes ``[TO's, RL's]``
    (``None`` when nothing was simulated); the real environment is left as it was.
    """
    mode = arbitration.arbiter_mode
    if not needs_simulation(mode, to, rl):
        return decide(mode, to, rl, None, rl_margin=arbitration.rl_margin), None
    order = simulation_order(likely_winner)
    outcomes = simulate_pair_outcomes(env, to.action, rl.action, likely_winner)
    question = arbitration.rule().question([to.action, rl.action], outcomes, order, env.goal)
    values = None if question is None else InProcessWorld(env, planner, policy).answer(question)
    verdict = decide(mode, to, rl, [outcome.reward for outcome in outcomes], rl_margin=arbitration.rl_margin,
                     lookahead_values=values)
    return verdict, outcomes


class CoTOController:
    """CoTO-PPO's per-step arbitration between a TO controller and a policy, as a rollout ``Controller``.

    ``arbitration`` says who drives and how the candidates are compared (the mode, the comparison, the margin).
    ``policy`` is anything with ``act(observation, deterministic) -> result`` where ``result`` has
    ``action``, ``log_prob`` and ``value`` (``coto_learner.policy.BetaPolicy``). ``planner`` is a rollout
    ``Controller`` whose per-step info may carry ``to_degraded`` and ``to_solve_time_s``
    (``coto_planner.to_controller.TOController``).
    """

    def __init__(self, planner: Any, policy: Any, arbitration: Optional[ArbitrationConfig] = None,
                 deterministic: bool = False, seed: int = 0) -> None:
        self.arbitration = arbitration if arbitration is not None else ArbitrationConfig()
        mode = self.arbitration.arbiter_mode
        if mode.needs_planner and planner is None:
            raise ValueError(f'mode {mode.label} needs a planner')
        if mode.needs_policy and policy is None:
            raise ValueError(f'mode {mode.label} needs a policy')
        self.planner = planner
        self.policy = policy
        self.mode = mode
        self.deterministic = deterministic
        self.last_step: Optional[CoTOStep] = None
        self._last_winner = Source.TO
        # Samples come from the controller's own stream (seeded by ``seed``), as coto_learner's
        # PolicyController: a stochastic evaluation is reproducible and leaves the global RNG alone.
        self._rng_state = None
        if not deterministic and policy is not None:
            import torch
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(seed))
                self._rng_state = torch.get_rng_state()

    def reset(self, env: Any) -> None:
        check_spaces = getattr(self.policy, 'check_spaces', None)
        if check_spaces is not None and getattr(env, 'action_space', None) is not None:
            check_spaces(env.observation_space, env.action_space)  # a policy made for another car: one line
        if self.planner is not None:
            self.planner.reset(env)
        self.last_step = None
        self._last_winner = Source.TO

    def decide(self, env: Any, observation: np.ndarray) -> CoTOStep:
        """Propose, shadow-simulate and choose; the real environment is left as it was."""
        timings = StepTimings()
        to = rl = None
        planner_info: dict[str, Any] = {}
        if self.mode.needs_planner:
            started = time.perf_counter()
            to_action, planner_info = self.planner.act(env, observation)
            timings.planner_s = time.perf_counter() - started
            to = Candidate(np.asarray(to_action, dtype=np.float64), Source.TO,
                           degraded=bool(planner_info.get('to_degraded', False)))
        if self.mode.needs_policy:
            started = time.perf_counter()
            result = self._policy_act(observation)
            timings.policy_s = time.perf_counter() - started
            rl = Candidate(np.asarray(result.action, dtype=np.float64), Source.RL,
                           log_prob=float(result.log_prob), value=float(result.value))
        started = time.perf_counter()
        verdict, outcomes = arbitrate(env, self.arbitration, to, rl, planner=self.planner,
                                      likely_winner=self._last_winner, policy=self.policy)
        if outcomes is not None:
            timings.simulate_s = time.perf_counter() - started
        self._last_winner = verdict.winner
        step = CoTOStep(verdict, to, rl, planner_info, timings)
        self.last_step = step
        return step

    def _policy_act(self, observation: np.ndarray) -> Any:
        if self._rng_state is None:
            return self.policy.act(observation, deterministic=self.deterministic)
        import torch
        with torch.random.fork_rng(devices=[]):
            torch.set_rng_state(self._rng_state)
            result = self.policy.act(observation, deterministic=False)
            self._rng_state = torch.get_rng_state()
        return result

    def act(self, env: Any, observation: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        step = self.decide(env, observation)
        info: dict[str, Any] = {'to_reward': step.verdict.to_reward, 'rl_reward': step.verdict.rl_reward}
        if self.mode is Mode.COTO:
            # Averaged per episode by run_episodes: the share of executed actions that came from the policy.
            info['policy_share'] = step.chose_policy
        if 'to_solve_time_s' in step.planner_info:
            info['planner_solve_time_s'] = float(step.planner_info['to_solve_time_s'])
        if step.to is not None:
            info['planner_degraded'] = step.to.degraded
        return step.verdict.action, info

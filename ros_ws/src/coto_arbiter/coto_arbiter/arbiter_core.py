"""Everything the `arbiter` node decides per control step, without ROS: Algorithm 1 over the graph's answers.

The node (``arbiter_node``) moves messages and keeps time; this core takes plain values (the answers that
came, whether one came late, the episode and step it heard) and says what to ask, what to execute and what
to record. It never reads a clock: when a request is due is :func:`answer_deadline` of times the node passes.

Per control step the planner (``plan``) and the learner (``act``) are asked concurrently, both candidates are
shadow-simulated in one ``simulate`` request, the comparison (``coto_arbiter.comparisons``, chosen by the
:class:`~coto_arbiter.arbitration_config.ArbitrationConfig`) asks the world what it needs beyond the rewards (the
node answers through ``plan_values`` or ``continuation``, under a deadline), and
:func:`coto_arbiter.arbitration.decide` - the rule the in-process trainer uses - picks the better one (ties to the
TO). Degraded paths:

* planner late or failed -> the previous plan's next command (shifted by one step), flagged degraded;
  with no previous plan left, no TO candidate (CoTO then executes the policy's and says so);
* learner absent or late -> TO only;
* simulation late, failed or stale (real time: answered from another step) -> TO (the bounded side);
* the comparison's question not answered in time -> compared on the one-step rewards, with the comparison's flag;
* sim absent -> no command, and a decision record (winner UNKNOWN) says so (:meth:`ArbiterCore.sim_absent_record`).

Candidate ordering: the shadow simulation lists the previous step's winner last (:func:`simulation_order`, the
rule of the in-process ``simulate_pair_outcomes``): the sim's world then already holds that candidate's end
state and commits it without simulating it again when it wins again (winners come in runs).

Early requests (``pipeline_requests``): the executed candidate's shadow outcome is exactly the state the sim commits
(CarFlagRun's shadow simulation is bit-exact), so as soon as a command is sent the next step's plan and act
requests may leave for that predicted state (:meth:`ArbiterCore.prediction`). They are used only if the real
next observation, state and goal equal the prediction bit for bit (otherwise they are dropped and asked
again); never when the flag was reached (the new flag is not known before the step). The deadline of a
request sent ahead runs from the moment its step's observation arrives.

Goals: a goal is used only in the frame the car state is in, ``odom_frame`` (REP 105: ``odom``). A goal
stamped in another frame - or in none: an empty frame_id says nothing about where the point is, and the sim
always stamps its own - is refused (counted in ``goals_refused``): the previous valid goal of the episode
stays in force and is planned for, and the decision record says so; with no valid goal yet in the episode the
planner is not asked (no TO candidate).

Real time, stale steps: a step of an episode that is over is dropped - no command, decision record or
transition for a state that no longer exists (counted in ``stale_steps_dropped``): the observation heard last
is of another episode (at an automatic reset the sim publishes the old episode's last observation and the new
one's first back to back; a restarted sim starts over), checked before the step is decided and again before
its command goes out, or its shadow simulation was answered from another episode. Arrival order, not stamps:
a clock that jumps, or one observation stamped far ahead, cannot make every later step look stale.

Requests in flight are the node's (``calls``): the core keeps the early ones without looking into them and
hands back those whose answers are no longer wanted, for the node to abandon.

This module is the core's behaviour: its configuration, the real-time input gate (:class:`ControlStepInputs`) and
:class:`ArbiterCore`. The plain values it takes and gives are :mod:`coto_arbiter.arbiter_values`, re-exported here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Sequence

import numpy as np

from coto_arbiter.arbiter_values import (NO_PROBLEM, STATE_FIELDS, ActQuestion, ActReply, Answer,  # noqa: F401
                                         Arbitration, CarStateValues, DecisionRecord, EpisodeTally, GoalGate, GoalXY,
                                         PlannerAnswer, PlanQuestion, PlanReply, PolicyAnswer, Prediction, Problem,
                                         Proposal, Questions, ShadowOutcome, SimulateReply, Step, TransitionRecord,
                                         episode_seed, same_state)
from coto_arbiter.arbitration import (Candidate, Degradation, Mode, Source, decide, head_start_pays,
                                      needs_simulation, simulation_order)
from coto_arbiter.arbitration_config import ArbitrationConfig
from coto_arbiter.comparisons import WorldAnswer

#: Real time: without a complete observation for this many control periods the sim counts as absent.
SIM_ABSENT_PERIODS = 3.0


def answer_deadline(sent_s: float, step_began_s: float, timeout_s: float) -> float:
    """When an answer is due: ``timeout_s`` after its request left, or after its step began when that is later
    (an early request is sent ahead; its answer is due ``timeout_s`` after its step's observation arrived)."""
    return max(sent_s, step_began_s) + timeout_s


@dataclass(frozen=True)
class ArbiterConfig:
    """What the core is told once: the node's parameters of the same names."""

    arbitration: ArbitrationConfig = field(default_factory=ArbitrationConfig)   # mode, comparison, margin
    deterministic: bool = False       # the policy's candidate is its distribution's mode
    odom_frame: str = 'odom'          # the frame of car states and valid goals
    pipeline_requests: bool = True    # send the next step's requests early (see the module doc)

    @property
    def mode(self) -> Mode:
        return self.arbitration.arbiter_mode

    @property
    def rl_margin(self) -> float:
        return self.arbitration.rl_margin


# ---------------------------------------------------------------------------------------------------- real time
class ControlStepInputs:
    """Real time: the latest observation, car state and goal heard. A control step is complete when all three
    carry one stamp; the latest complete step is handed over (:meth:`take`) once - its observation is then
    forgotten, so a state or goal heard again does not make it complete a second time."""

    PARTS = ('observation', 'state', 'goal')

    def __init__(self) -> None:
        self._latest: dict[str, tuple[tuple[int, int], Any]] = {}      # part -> (stamp, what was heard)
        self.complete: Optional[tuple[Any, Any, Any]] = None           # (observation, state, goal) heard

    def hear(self, part: str, stamp: tuple[int, int], heard: Any) -> bool:
        """Note the latest ``part`` (one of PARTS), stamped ``stamp``; True when that completed a step."""
        if part not in self.PARTS:
            raise ValueError(f'{part!r} is not one of {self.PARTS}')
        self._latest[part] = (stamp, heard)
        if len(self._latest) < len(self.PARTS) or len({stamp for stamp, _ in self._latest.values()}) != 1:
            return False
        self.complete = tuple(self._latest[name][1] for name in self.PARTS)
        del self._latest['observation']         # each control step is decided once
        return True

    def take(self) -> Optional[tuple[Any, Any, Any]]:
        """The latest complete step, once (None: none since the last take)."""
        complete, self.complete = self.complete, None
        return complete


# ---------------------------------------------------------------------------------------------------- the core
@dataclass
class _EarlyRequests:
    """Requests sent ahead (the node's ``calls``) and the step they were sent for."""

    prediction: Prediction
    calls: Any


@dataclass
class _EpisodeMemory:
    """What the core remembers within one episode."""

    plan_actions: tuple[tuple[float, float], ...] = ()   # the last plan: [k] is its command k steps on
    plan_index: int = 0
    asked_goal_xy: Optional[GoalXY] = None               # the goal of the last plan request (warm start)
    goal_xy: Optional[GoalXY] = None                     # the valid goal in force
    last_winner: Source = Source.TO
    reached_flags: list[GoalXY] = field(default_factory=list)


class ArbiterCore:
    """The arbiter's decisions and memory (see the module docstring); one per node, driven by its worker thread
    (the node calls :meth:`hear_observation` from its subscription, under the lock it takes for :meth:`take_up`
    and :meth:`stale_after_deciding`)."""

    def __init__(self, config: ArbiterConfig) -> None:
        if not config.odom_frame:
            raise ValueError('odom_frame must not be empty (the frame of the car state and goals, REP 105: odom)')
        self.config = config
        self._rule = config.arbitration.rule()
        self._memory = _EpisodeMemory()
        self._ahead: Optional[_EarlyRequests] = None
        self._heard_episode: Optional[int] = None     # real time: the episode of the observation heard last
        self._memory_episode: Optional[int] = None    # real time: the episode the memory belongs to
        self.goals_refused = 0
        self.early_hits = 0
        self.early_misses = 0
        self.stale_steps_dropped = 0

    # ------------------------------------------------------------------ episode memory
    def start_episode(self) -> Any:
        """Forget the previous episode; returns the early calls to abandon (None: none)."""
        self._memory = _EpisodeMemory()
        return self.drop_early()

    @property
    def reached_flags(self) -> list[GoalXY]:
        """The flags reached so far in this episode (for the markers)."""
        return self._memory.reached_flags

    def note_flag(self, step_goal: Optional[GoalXY], goal_reached: bool) -> None:
        if goal_reached and step_goal is not None:
            self._memory.reached_flags.append(step_goal)

    # ------------------------------------------------------------------ goals
    def gate_goal(self, frame_id: str, goal_xy: GoalXY) -> GoalGate:
        """The goal in force for a step whose sim goal is ``goal_xy`` stamped in ``frame_id``: that one only in
        ``odom_frame``, else the episode's previous valid goal (None when there is none yet)."""
        odom_frame = self.config.odom_frame
        if frame_id == odom_frame:
            self._memory.goal_xy = (float(goal_xy[0]), float(goal_xy[1]))
            return GoalGate(self._memory.goal_xy)
        self.goals_refused += 1
        stamped = f'stamped in frame {frame_id!r}' if frame_id else 'without a frame_id'
        refusal = f'goal {stamped} refused: the car state is in {odom_frame!r}'
        if self._memory.goal_xy is None:
            return GoalGate(None, Problem(refusal + '; no valid goal in this episode yet: no plan',
                                          Degradation.GOAL_REFUSED | Degradation.NO_GOAL), refusal)
        return GoalGate(self._memory.goal_xy, Problem(refusal + '; planning toward the previous goal',
                                                      Degradation.GOAL_REFUSED), refusal)

    # ------------------------------------------------------------------ requests, sent early or not
    def questions_for(self, observation: Sequence[float], state: CarStateValues,
                      goal_xy: Optional[GoalXY]) -> Questions:
        """The plan and act requests of one control step; no plan request without a valid goal. A plan for a
        goal other than the last one asked about starts cold."""
        plan = act = None
        if self.config.mode.needs_planner and goal_xy is not None:
            plan = PlanQuestion(state, goal_xy, cold_start=self._memory.asked_goal_xy != goal_xy)
            self._memory.asked_goal_xy = goal_xy
        if self.config.mode.needs_policy:
            act = ActQuestion(tuple(observation), self.config.deterministic)
        return Questions(plan, act)

    def prediction(self, arbitration: Arbitration, goal_xy: Optional[GoalXY]) -> Optional[Prediction]:
        """The next step to ask about early (None: early requests off, nothing simulated, or the flag moves)."""
        outcome = arbitration.executed_outcome() if self.config.pipeline_requests else None
        if outcome is None or outcome.goal_reached:
            return None
        return Prediction(outcome.observation, outcome.state, goal_xy)

    def hold_early(self, prediction: Prediction, calls: Any) -> None:
        """Keep the requests sent for ``prediction`` until the real step is known."""
        self._ahead = _EarlyRequests(prediction, calls)

    def take_early(self, observation: Sequence[float], state: CarStateValues,
                       goal_xy: Optional[GoalXY]) -> tuple[Any, Any]:
        """(calls to use, calls to abandon) for this step: the early ones if they predicted exactly this."""
        ahead, self._ahead = self._ahead, None
        if ahead is None:
            return None, None
        predicted = ahead.prediction
        if (predicted.observation == tuple(observation) and predicted.goal_xy == goal_xy
                and same_state(predicted.state, state)):
            self.early_hits += 1
            return ahead.calls, None
        self.early_misses += 1
        return None, ahead.calls

    def drop_early(self) -> Any:
        """Forget the early requests; returns their calls to abandon (None: none)."""
        ahead, self._ahead = self._ahead, None
        return None if ahead is None else ahead.calls

    # ------------------------------------------------------------------ one decision
    def planner_answer(self, answer: Answer[PlanReply]) -> PlannerAnswer:
        """This step's TO candidate from the planner's answer; late or failed: the previous plan shifted by one
        more step, while one is left."""
        reply = answer.reply
        memory = self._memory
        if reply is not None and reply.success:
            memory.plan_actions = tuple(reply.planned_actions) or (reply.action,)
            memory.plan_index = 0
            candidate = Candidate(np.array(reply.action), Source.TO, degraded=bool(reply.degraded))
            return PlannerAnswer(candidate, bool(reply.solver_success), float(reply.solve_time_s),
                                 float(reply.time_to_goal_s), answer.latency_s)
        problem = answer.problem or f'planner rejected the request: {reply.message}'
        flags = Degradation.PLANNER_LATE if answer.late else Degradation.PLANNER_FAILED
        memory.plan_index += 1
        if memory.plan_index < len(memory.plan_actions):
            candidate = Candidate(np.array(memory.plan_actions[memory.plan_index]), Source.TO, degraded=True)
            return PlannerAnswer(candidate, latency_s=answer.latency_s, problem=problem, flags=flags)
        return PlannerAnswer(None, latency_s=answer.latency_s, problem=problem + '; no previous plan left',
                             flags=flags)

    @staticmethod
    def policy_answer(answer: Answer[ActReply]) -> PolicyAnswer:
        reply = answer.reply
        if reply is not None and reply.success and len(reply.action) == 2:
            candidate = Candidate(np.array(reply.action, dtype=np.float64), Source.RL,
                                  log_prob=float(reply.log_prob), value=float(reply.value))
            return PolicyAnswer(candidate, int(reply.policy_version), answer.latency_s)
        problem = answer.problem or f'learner rejected the request: {getattr(reply, "message", "")}'
        return PolicyAnswer(None, latency_s=answer.latency_s, problem=problem,
                            flags=Degradation.LEARNER_LATE if answer.late else Degradation.LEARNER_FAILED)

    def head_start(self, act: Answer[ActReply]) -> Optional[np.ndarray]:
        """The policy's candidate of a step, to shadow-simulate while the plan is still awaited (None: nothing
        to simulate ahead). Only a head start, never a decision: the sim keeps the outcome of every candidate it
        simulated from its current state, so the proposal's simulation, asked for as before, then simulates the
        TO's candidate alone and answers the same outcomes; when no simulation follows (no plan), the physics
        was spent for nothing, and that is all.

        Only when the policy's candidate is simulated first anyway (:func:`head_start_pays`: the previous
        step's winner was the TO). After a policy win the policy is the likely winner and is simulated last, so
        that the sim's world holds it and commits it for free; simulated ahead it would be first, the TO's
        candidate would move the world on, and committing the policy's would cost one more control step and a
        return to the real state: the same physics on the critical path as without a head start, one control
        step more in all (measured: most of the sim's time is physics)."""
        if self.config.mode is not Mode.COTO or not head_start_pays(self._memory.last_winner):
            return None
        candidate = self.policy_answer(act).candidate
        return None if candidate is None else candidate.action

    def propose(self, plan: Optional[Answer[PlanReply]], act: Optional[Answer[ActReply]],
                input_problem: Problem = NO_PROBLEM) -> Proposal:
        """Both candidates of a step from the answers (None: not asked) and whether, in which order, to
        shadow-simulate them. ``input_problem``: what was wrong with the step's inputs (a refused goal)."""
        planner = PlannerAnswer(None) if plan is None else self.planner_answer(plan)
        policy = PolicyAnswer(None) if act is None else self.policy_answer(act)
        simulate = needs_simulation(self.config.mode, planner.candidate, policy.candidate)
        return Proposal(planner, policy, input_problem,
                        simulation_order(self._memory.last_winner) if simulate else None)

    def decide(self, proposal: Proposal, simulation: Optional[Answer[SimulateReply]] = None,
               expected_step: Optional[Step] = None, goal_xy: Optional[GoalXY] = None,
               ask: Optional[Callable[[Any], WorldAnswer]] = None) -> Arbitration:
        """The verdict of a step. ``simulation``: the answer to the shadow simulation the proposal asked for.
        ``expected_step`` (real time only): the step the candidates are for; a simulation answered from
        another step is stale and not used. ``ask``: the node's way to put the comparison's question (for the
        two simulated candidates, toward ``goal_xy``) to the world and wait for its answer, within a deadline."""
        planner, policy, input_problem = proposal.planner, proposal.policy, proposal.input_problem
        reasons = [problem for problem in (input_problem.text, planner.problem, policy.problem) if problem]
        flags = input_problem.flags | planner.flags | policy.flags
        outcomes = None
        simulate_latency_s = math.nan
        simulated_from = None
        if proposal.simulation_order is not None:
            simulation = simulation if simulation is not None else Answer(problem='simulate: not asked')
            simulate_latency_s = simulation.latency_s
            reply = simulation.reply
            if reply is not None and reply.success:
                simulated_from = (int(reply.episode), int(reply.step))
            if reply is None or not reply.success or len(reply.outcomes) != 2:
                reasons.append(simulation.problem or f'simulate failed: {reply.message}')
                flags |= Degradation.SIMULATE_LATE if simulation.late else Degradation.SIMULATE_FAILED
            elif expected_step is not None and simulated_from != tuple(expected_step):
                reasons.append(f'simulate answered from episode {reply.episode} step {reply.step}, not '
                               f'{expected_step[0]} step {expected_step[1]} (stale)')
                flags |= Degradation.SIMULATE_STALE
            else:
                by_source = dict(zip(proposal.simulation_order, reply.outcomes))
                outcomes = (by_source[Source.TO], by_source[Source.RL])
        rewards = None if outcomes is None else [outcomes[0].reward, outcomes[1].reward]
        values, answer = None, None
        question = None if outcomes is None or goal_xy is None else self._rule.question(
            [planner.candidate.action, policy.candidate.action], outcomes, proposal.simulation_order, goal_xy,
            policy.version)
        if question is not None:
            answer = ask(question) if ask is not None else WorldAnswer(problem='nobody to ask')
            values, why, rule_flags = self._rule.compared_values(answer)
            reasons, flags = reasons + why, flags | rule_flags
        verdict = decide(self.config.mode, planner.candidate, policy.candidate, rewards, reasons,
                         self.config.rl_margin, lookahead_values=values, missing_flags=flags)
        if verdict.winner in (Source.TO, Source.RL):
            self._memory.last_winner = verdict.winner
        return Arbitration(verdict, planner, policy, outcomes, simulate_latency_s, simulated_from, answer)

    # ------------------------------------------------------------------ records
    def decision_record(self, episode: int, step: int, arbitration: Arbitration,
                        decision_latency_s: float) -> DecisionRecord:
        verdict, planner, policy = arbitration.verdict, arbitration.planner, arbitration.policy
        to, rl = planner.candidate, policy.candidate
        answer = arbitration.comparison or WorldAnswer()
        return DecisionRecord(
            episode, step, int(self.config.mode), self.config.deterministic, float(self.config.rl_margin),
            int(verdict.winner),
            to_action=None if to is None else to.action, rl_action=None if rl is None else rl.action,
            executed_action=verdict.action, to_available=to is not None, rl_available=rl is not None,
            to_reward=float(verdict.to_reward), rl_reward=float(verdict.rl_reward),
            rl_log_prob=math.nan if rl is None else rl.log_prob, rl_value=math.nan if rl is None else rl.value,
            planner_success=planner.success, planner_degraded=to is not None and to.degraded,
            planner_solve_time=float(planner.solve_time_s), time_to_goal=float(planner.time_to_goal_s),
            policy_version=policy.version, planner_latency=float(planner.latency_s),
            learner_latency=float(policy.latency_s), simulate_latency=float(arbitration.simulate_latency_s),
            decision_latency=float(decision_latency_s), comparison=self.config.arbitration.comparison,
            to_ahead_value=float(verdict.to_value), rl_ahead_value=float(verdict.rl_value),
            comparison_latency=float(answer.latency_s), continuation_policy_version=int(answer.policy_version),
            to_continuation_xy=tuple(answer.to_path_xy), rl_continuation_xy=tuple(answer.rl_path_xy),
            degraded_reason=verdict.degraded_reason, degraded_flags=int(verdict.flags))

    def sim_absent_record(self, episode: int, step: int, reason: str) -> DecisionRecord:
        """The record of a step no command could be given for: the sim is absent."""
        return DecisionRecord(episode, step, int(self.config.mode), self.config.deterministic,
                              float(self.config.rl_margin), int(Source.UNKNOWN),
                              comparison=self.config.arbitration.comparison, degraded_reason=reason,
                              degraded_flags=int(Degradation.SIM_ABSENT))

    @staticmethod
    def transition(episode: int, step: int, observation: Sequence[float], arbitration: Arbitration,
                   reward: float, next_observation: Sequence[float], terminated: bool = False,
                   truncated: bool = False) -> TransitionRecord:
        verdict, policy, to = arbitration.verdict, arbitration.policy, arbitration.planner.candidate
        rl = policy.candidate
        by_policy = verdict.winner is Source.RL and rl is not None
        outcomes = arbitration.outcomes

        def floats(values: Any) -> tuple[float, ...]:
            return () if values is None else tuple(float(v) for v in values)

        return TransitionRecord(
            episode, step, int(verdict.winner), tuple(observation), floats(verdict.action), float(reward),
            tuple(next_observation), bool(terminated), bool(truncated), rl.log_prob if by_policy else math.nan,
            rl.value if by_policy else math.nan, policy.version,
            to_action=floats(None if to is None else to.action), to_reward=float(verdict.to_reward),
            to_next_observation=floats(None if outcomes is None else outcomes[0].observation),
            rl_action=floats(None if rl is None else rl.action), rl_reward=float(verdict.rl_reward),
            rl_next_observation=floats(None if outcomes is None else outcomes[1].observation),
            rl_log_prob=math.nan if rl is None else float(rl.log_prob),
            rl_value=math.nan if rl is None else float(rl.value))

    # ------------------------------------------------------------------ real time: steps of an episode that is over
    def hear_observation(self, episode: int) -> None:
        """Real time: an observation of ``episode`` was heard (any step, decided or not)."""
        self._heard_episode = int(episode)

    def episode_over(self, episode: int) -> bool:
        """Whether an observation of another episode was heard since one of ``episode``: its state is gone."""
        return self._heard_episode is not None and self._heard_episode != episode

    def take_up(self, episode: int, step: int) -> tuple[Optional[str], Any]:
        """Real time, before a step is decided: (why it is dropped or None, early calls to abandon). A
        step of a new episode starts the episode's memory: nothing planned or asked for the old one is used."""
        if self.episode_over(episode):
            return 'the sim has moved on to another episode', self.drop_step()
        if step == 0 or episode != self._memory_episode:
            self._memory_episode = episode
            return None, self.start_episode()
        return None, None

    def stale_after_deciding(self, episode: int, arbitration: Arbitration) -> tuple[Optional[str], Any]:
        """Real time, before a decided step's command goes out: (why it is dropped or None, early calls to
        abandon)."""
        simulated = arbitration.simulated_from
        if simulated is not None and simulated[0] != episode:
            return f'the sim answered the shadow simulation from episode {simulated[0]}', self.drop_step()
        if self.episode_over(episode):
            return 'the sim moved on to another episode while it was decided', self.drop_step()
        return None, None

    def drop_step(self) -> Any:
        """Count a dropped step; returns the early calls to abandon."""
        self.stale_steps_dropped += 1
        return self.drop_early()

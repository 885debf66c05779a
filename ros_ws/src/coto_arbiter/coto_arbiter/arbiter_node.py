"""The `arbiter` node: Algorithm 1 over the ROS graph. What it decides is ``coto_arbiter.arbiter_core``'s (whose
docstring has every rule: degraded paths, goal frames, early requests, stale steps; its start in lock-step is
``coto_arbiter.start_up``'s); the node holds the parameters,
clients and publishers, converts messages, keeps time (``coto_arbiter.service_calls``) and runs one of two drivers.

Every step it publishes the executed command (`cmd`), a decision record (`decision`), markers (`markers`) and,
where a reward is known, the transition for the learner (`transition`).

Lock-step: an episode starts with `reset(first_seed + i)`; a command is executed through the sim's `step`, whose
response carries the next observation, state and goal; this step's records are published while the next step's
questions are answered (once its head start has left, before its plan is awaited; the last step's at once), and
stamped with the observation they answer (the sim's time: one time base); an
`episode_summary` follows every complete episode. Sim absent (a reset or step without an answer): the episode
in progress is abandoned (the sim's state is unknown) and restarted with the same seed once the sim is back.

Real time: a decision starts when the sim's `observation`, `car_state` and `goal` of one control step (equal
header stamps) have all arrived, each step is decided once, and its command is published on `cmd`. Sim absent:
no complete observation for `SIM_ABSENT_PERIODS` control periods.

Threads: the decision loop runs on a worker thread; the executor (the C++ `EventsExecutor` of
`rclpy.experimental` when available, parameter `executor`) delivers responses and subscriptions on the main
thread. Shutdown (Ctrl-C, SIGTERM: rclpy shuts the context down) wakes every wait at once.
"""
from __future__ import annotations

import functools
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from coto_interfaces.msg import CarCommand, CarState, Decision, EpisodeSummary, Observation, Transition
from coto_interfaces.srv import Act, Continue, Plan, PlanValues, RecordingReady, Reset, Simulate, Step
from geometry_msgs.msg import Point, PointStamped
from visualization_msgs.msg import MarkerArray

from coto_arbiter.arbiter_core import (NO_PROBLEM, SIM_ABSENT_PERIODS, ArbiterConfig, ArbiterCore, Arbitration,
                                       CarStateValues, ControlStepInputs, DecisionRecord, EpisodeTally, Problem,
                                       TransitionRecord, episode_seed)
from coto_arbiter.arbiter_messages import (act_reply, command_msg, decision_msg, observation_vector, plan_reply,
                                           simulate_reply, state_msg, state_values, summary_msg, transition_msg,
                                           world_answer)
from coto_arbiter.arbitration import Mode, Source
from coto_arbiter.arbitration_config import ArbitrationConfig
from coto_arbiter.comparisons import ContinuationQuestion, PlanValuesQuestion, WorldAnswer
from coto_arbiter.markers import step_markers
from coto_arbiter.service_calls import ServiceCalls
from coto_arbiter.start_up import LockStepStartUp
from coto_config.options import check_options, option
from coto_ros.executors import executor_option, node_executor
from coto_ros.node_main import run_node
from coto_ros.parameters import declare_config
from coto_ros.publishing import reaches_anyone

@dataclass(frozen=True)
class ArbiterNodeConfig:
    """The arbiter's parameters. All read-only: the node reads them once, at start-up, so a change at run time
    is refused (set_parameters answers successful=False) instead of being accepted and ignored."""

    deterministic: bool = option(False, "policy candidate is the Beta distribution's mode, not a sample")
    lock_step: bool = option(True, 'drive the sim through its reset/step services (true) or react to its '
                                   'observations at its own rate (false, real-time)')
    episodes: int = option(0, 'lock-step: complete episodes to run before the node exits (0: run forever)',
                           low=0, high=1_000_000_000)
    first_seed: int = option(0, 'lock-step: seed of the first episode, episode i uses first_seed + i '
                                '(-1: unseeded)', low=-1, high=2**62)
    planner_timeout_s: float = option(0.02, 'deadline for a plan answer [s]; later -> previous plan shifted',
                                      unit='s', low=0.0005, high=10.0)
    cold_plan_timeout_s: float = option(
        0.0, 'lock-step: deadline for a plan that starts cold (an episode\'s first, a new flag) [s]: a cold solve '
             'can take several times a warm one, and in lock-step the sim waits, so the graph then gets the answer '
             'the in-process loop gets (0: planner_timeout_s, as for every plan; real time always uses that)',
        unit='s', low=0.0, high=10.0)
    learner_timeout_s: float = option(0.02, 'deadline for an act answer [s]; later -> TO only',
                                      unit='s', low=0.0005, high=10.0)
    simulate_timeout_s: float = option(0.03, 'deadline for the shadow simulation [s]; later -> TO',
                                       unit='s', low=0.0005, high=10.0)
    step_timeout_s: float = option(1.0, 'lock-step: deadline for a step or reset answer [s]; later -> sim '
                                        'absent', unit='s', low=0.001, high=60.0)
    startup_timeout_s: float = option(30.0, 'lock-step: how long to wait for the sim at start (and for planner '
                                            'and learner, per mode, which may also join later) [s]',
                                      unit='s', low=0.0, high=3600.0)
    control_period_s: float = option(0.05, 'real-time: the sim\'s control period [s]; three periods without '
                                           'an observation count as "sim absent"', unit='s', low=0.001, high=10.0)
    stream_id: str = option('', 'name of this arbiter\'s transition stream (default: its namespace)')
    odom_frame: str = option('odom', 'frame of the sim\'s car state and goals (REP 105); a goal stamped in '
                                     'another frame, or in none, is refused and the previous valid goal of '
                                     'the episode stays in force')
    comparison_timeout_s: float = option(
        0.05, "deadline for the answer to the comparison's question (lookahead: the planner's plan_values; horizon: "
              "the continuation node's continuation) [s]; later -> the one-step comparison, flagged", unit='s',
        low=0.0005, high=10.0)
    pipeline_requests: bool = option(True, 'send the next control step\'s plan and act requests as soon as the '
                                           'executed candidate\'s shadow outcome predicts that step (used only '
                                           'when the real next state equals the prediction bit for bit)')
    recorder_node: str = option('', "lock-step: the recorder (full node name) that must record this group from "
                                    "its first message: before the first reset, wait (within startup_timeout_s) "
                                    "until its ~/ready says it records every topic of the group ('': start "
                                    "without; the launcher sets /recorder when it records)")
    executor: str = executor_option('auto')

    def __post_init__(self) -> None:
        check_options(self)


class ArbiterNode(Node):
    """Arbitrates between the planner and the learner each control step (see the module docstring)."""

    #: Parameters that have another name now: a params file or ``-p`` with the old one is refused with the new.
    renamed_parameters = {'look_ahead': 'pipeline_requests'}

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('arbiter', **kwargs)
        # Who drives and how the candidates are compared: the ArbitrationConfig fields, parameters of their own
        # names (mode, comparison, rl_margin, horizon_replan_steps), as the in-process trainer and `coto` take them.
        self.arbitration = declare_config(self, ArbitrationConfig)
        self.config = config = declare_config(self, ArbiterNodeConfig)
        self.mode = self.arbitration.arbiter_mode
        self.stream_id = config.stream_id or self.get_namespace()
        self.recorder_node = config.recorder_node.rstrip('/')
        self.core = ArbiterCore(ArbiterConfig(self.arbitration, config.deterministic, config.odom_frame,
                                              config.pipeline_requests))
        self.executor_kind = config.executor
        self.executor_name = ''        # the executor actually used ('events' or 'single'), set by main()

        group = ReentrantCallbackGroup()
        self._plan = self.create_client(Plan, 'plan', callback_group=group)
        self._act = self.create_client(Act, 'act', callback_group=group)
        self._simulate = self.create_client(Simulate, 'simulate', callback_group=group)
        self._step = self.create_client(Step, 'step', callback_group=group)
        self._reset = self.create_client(Reset, 'reset', callback_group=group)
        self._plan_values = self.create_client(PlanValues, 'plan_values', callback_group=group)
        self._continuation = self.create_client(Continue, 'continuation', callback_group=group)
        self._episode_seed = -1                        # lock-step: the seed of the episode being run
        self._executed: list[CarCommand] = []          # lock-step: the commands the sim executed since its reset
        self._recorder_ready = (self.create_client(RecordingReady, f'{self.recorder_node}/ready',
                                                   callback_group=group)
                                if self.config.lock_step and self.recorder_node else None)

        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self._cmd_pub = self.create_publisher(CarCommand, 'cmd', 10)
        self._decision_pub = self.create_publisher(Decision, 'decision', reliable)
        self._transition_pub = self.create_publisher(Transition, 'transition', reliable)
        self._episode_pub = self.create_publisher(EpisodeSummary, 'episode_summary', reliable)
        self._markers_pub = self.create_publisher(MarkerArray, 'markers', 10)

        # Real-time inputs, heard on the executor's thread, taken up by the worker's.
        self._inputs = threading.Condition()
        self._step_inputs = ControlStepInputs()
        if not self.config.lock_step:
            self.create_subscription(CarState, 'car_state', self._on_state, 10, callback_group=group)
            self.create_subscription(PointStamped, 'goal', self._on_goal, 10, callback_group=group)
            self.create_subscription(Observation, 'observation', self._on_observation, 10, callback_group=group)

        self._stop = threading.Event()
        self._calls = ServiceCalls(self._stop)
        self._start_up = LockStepStartUp(
            self, self._calls, self._stop, self.config.startup_timeout_s, self.mode,
            sim=[self._simulate, self._step, self._reset], planner=self._plan, learner=self._act,
            recorder=self._recorder_ready, world=self._world_services(),
            publishers=[self._cmd_pub, self._decision_pub, self._transition_pub, self._episode_pub,
                        self._markers_pub])
        self.finished = threading.Event()
        self.failed = False            # the loop could not run (sim never appeared) or crashed
        self.episodes_done = 0
        self._worker = threading.Thread(target=self._run, name='arbiter-worker', daemon=True)
        self.get_logger().info(
            f"mode={self.mode.label} comparison={self.arbitration.comparison} "
            f"deterministic={self.config.deterministic} "
            f"{'lock-step' if self.config.lock_step else 'real-time'} stream_id={self.stream_id!r}")

    def _world_services(self) -> list:
        """The services the comparison asks each step (none for the one-step rule, or outside CoTO)."""
        if self.mode is not Mode.COTO:
            return []
        return {'lookahead': [self._plan_values], 'horizon': [self._continuation]}.get(self.arbitration.comparison, [])

    goals_refused = property(lambda self: self.core.goals_refused)
    stale_steps_dropped = property(lambda self: self.core.stale_steps_dropped)
    early_hits = property(lambda self: self.core.early_hits)
    early_misses = property(lambda self: self.core.early_misses)

    # ------------------------------------------------------------------ life cycle
    def start(self) -> None:
        self._worker.start()

    def stop(self) -> None:
        """Ask the loop to stop, wake every wait, and join it."""
        self._stop.set()
        self._calls.wake_all()
        with self._inputs:
            self._inputs.notify_all()
        if self._worker.is_alive():
            self._worker.join(timeout=5.0)

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait (bounded) until every subscriber acknowledged what this node published, e.g. before exiting:
        a process that ends right after its last episode_summary must not take it with it."""
        duration = Duration(seconds=timeout_s)
        return all([publisher.wait_for_all_acked(duration) for publisher in
                    (self._cmd_pub, self._decision_pub, self._transition_pub, self._episode_pub)])

    def _run(self) -> None:
        try:
            if self.config.lock_step:
                if self._start_up.wait():
                    self._run_lock_step()
                elif not self._stop.is_set():
                    self.failed = True
            else:
                self._run_real_time()
        except Exception as error:  # noqa: BLE001 - a crash of the loop must be reported, not silent
            if not self._stop.is_set() and self.context.ok():
                self.failed = True
                self.get_logger().fatal(f'arbiter loop failed: {error!r}')
                raise
        finally:
            self.finished.set()

    # ------------------------------------------------------------------ one decision
    def _call(self, client, request, timeout_s: float, reply=lambda response: response):
        return self._calls.answer(self._calls.send(client, request), timeout_s, reply=reply)

    def _request_candidates(self, observation, state: CarStateValues, goal_xy) -> tuple:
        """Send the plan and act requests the core asks for (both in flight at once)."""
        questions = self.core.questions_for(observation, state, goal_xy)
        plan_call = act_call = None
        if questions.plan is not None:
            x, y = questions.plan.goal_xy
            plan_call = self._calls.send(self._plan, Plan.Request(state=state_msg(questions.plan.state),
                                                                  goal=Point(x=x, y=y, z=0.0),
                                                                  cold_start=questions.plan.cold_start,
                                                                  omit_path=True))   # never read here
            if questions.plan.cold_start and self.config.lock_step and self.config.cold_plan_timeout_s > 0.0:
                plan_call.timeout_s = self.config.cold_plan_timeout_s
        if questions.act is not None:
            act_call = self._calls.send(self._act, Act.Request(observation=list(questions.act.observation),
                                                               deterministic=questions.act.deterministic))
        return plan_call, act_call

    def _ask_early(self, arbitration: Arbitration, goal_xy) -> None:
        prediction = self.core.prediction(arbitration, goal_xy)
        if prediction is not None:
            self.core.hold_early(prediction, self._request_candidates(prediction.observation,
                                                                          prediction.state, goal_xy))

    def _candidates_for(self, observation, state: CarState, goal_xy) -> tuple:
        """The plan and act requests for this control step: the look-ahead's if it predicted exactly this."""
        values = state_values(state)
        calls, abandoned = self.core.take_early(observation, values, goal_xy)
        self._calls.abandon(abandoned)
        return calls if calls is not None else self._request_candidates(observation, values, goal_xy)

    def _goal_of(self, goal: PointStamped) -> tuple[Optional[tuple[float, float]], Problem]:
        gate = self.core.gate_goal(goal.header.frame_id, (goal.point.x, goal.point.y))
        if gate.refusal:
            self.get_logger().warning(f'{gate.refusal} ({self.core.goals_refused} refused so far)',
                                      throttle_duration_sec=2.0)
        return gate.goal_xy, gate.problem

    def _arbitrate(self, calls: tuple, available: float, expected_step: Optional[tuple[int, int]] = None,
                   input_problem: Problem = NO_PROBLEM, while_waiting: Optional[Callable[[], None]] = None,
                   goal_xy=None) -> Arbitration:
        """Collect both candidates (due from ``available``, when the step's observation arrived), shadow-simulate
        them, choose (``expected_step``: real time, the step the simulation must be answered from).
        ``while_waiting``: work that must not delay the head start (the previous step's records), run once it
        has left and before the plan is awaited, the longest wait of a step."""
        plan_call, act_call = calls
        answer = self._calls.answer
        # The policy usually answers first. In lock-step its candidate is simulated while the plan is awaited
        # (the sim keeps that outcome: the simulation below then costs the TO's candidate only); each answer's
        # deadline counts from ``available`` whatever the order they are waited for in.
        act = None if act_call is None else answer(act_call, self.config.learner_timeout_s, available, act_reply)
        head_start = self.core.head_start(act) if act is not None and self.config.lock_step else None
        early = (None if head_start is None else
                 self._calls.send(self._simulate, Simulate.Request(candidates=[self._command(head_start, Source.RL)])))
        if while_waiting is not None:
            while_waiting()
        plan = None if plan_call is None else answer(plan_call, self.config.planner_timeout_s, available, plan_reply)
        proposal = self.core.propose(plan, act, input_problem)
        simulation = None
        if proposal.simulation_order is not None:
            pair = [self._command(proposal.action_of(source), source) for source in proposal.simulation_order]
            simulation = self._call(self._simulate, Simulate.Request(candidates=pair), self.config.simulate_timeout_s,
                                    simulate_reply)
        self._calls.abandon([early])     # never read: the simulation above answered for both (or none was due)
        return self.core.decide(proposal, simulation, expected_step, goal_xy, self._ask_world)

    # ------------------------------------------------------------------ the comparison's questions
    def _ask_world(self, question: Any) -> WorldAnswer:
        """Put the comparison's question to the service that answers it and wait (``comparison_timeout_s``):
        plans from the candidates' end states (the planner's ``plan_values``) or their continuations (the
        continuation node's ``continuation``)."""
        if isinstance(question, PlanValuesQuestion):
            request = PlanValues.Request(states=[state_msg(state) for state in question.states],
                                         reached=list(question.reached),
                                         goal=Point(x=question.goal_xy[0], y=question.goal_xy[1], z=0.0))
            answer = self._call(self._plan_values, request, self.config.comparison_timeout_s)
        elif isinstance(question, ContinuationQuestion):
            if self._episode_seed < 0:
                return WorldAnswer(problem='continuation: the episode\'s seed is not known (real time, or '
                                           'unseeded), so no world can be put in step with the sim')
            request = Continue.Request(
                episode=0, seed=self._episode_seed, executed=list(self._executed),
                candidates=[self._command(action, source) for action, source in
                            zip(question.actions, (Source.TO, Source.RL))],
                reached=list(question.reached), order=[int(source) for source in question.order],
                goal=Point(x=question.goal_xy[0], y=question.goal_xy[1], z=0.0),
                replan_steps=question.replan_steps, policy_version=question.policy_version)
            answer = self._call(self._continuation, request, self.config.comparison_timeout_s)
        else:
            return WorldAnswer(problem=f'no service answers {type(question).__name__}')
        return world_answer(answer, question)

    # ------------------------------------------------------------------ what is published
    def _command(self, action: np.ndarray, source: Source, stamp=None) -> CarCommand:
        return command_msg(action, source, self.get_clock().now().to_msg() if stamp is None else stamp)

    def _publish_decision(self, record: DecisionRecord, stamp) -> None:
        self._decision_pub.publish(decision_msg(record, stamp, self.config.odom_frame, self.stream_id))

    def _publish_transition(self, record: TransitionRecord, stamp) -> None:
        self._transition_pub.publish(transition_msg(record, stamp, self.stream_id))

    def _publish_markers(self, command: CarCommand, arbitration: Arbitration, step_goal, goal_reached: bool,
                         next_goal) -> None:
        """The step for people to watch (coto_arbiter.markers): ``step_goal`` is the flag this step drove to,
        ``next_goal`` the one in force after it (None: not known yet)."""
        self.core.note_flag(step_goal, goal_reached)
        if not reaches_anyone(self._markers_pub):
            return      # nobody watches (coto_ros.publishing): skip building them
        outcomes = arbitration.outcomes
        outcomes_xy = None if outcomes is None else [(o.state.x, o.state.y) for o in outcomes]
        answer = arbitration.comparison
        continued = ((), ()) if answer is None else (answer.to_path_xy, answer.rl_path_xy)
        self._markers_pub.publish(step_markers(command.header.stamp, arbitration.verdict.winner, next_goal,
                                               self.core.reached_flags, outcomes_xy, self.config.odom_frame,
                                               continuations_xy=continued))

    def _publish_sim_absent(self, episode: int, step: int, reason: str) -> None:
        self._publish_decision(self.core.sim_absent_record(episode, step, reason), self.get_clock().now().to_msg())
        self.get_logger().warning(reason, throttle_duration_sec=2.0)

    # ------------------------------------------------------------------ lock-step
    def _run_lock_step(self) -> None:
        episode_index = 0
        last_episode = 0
        while not self._stop.is_set() and (self.config.episodes == 0 or episode_index < self.config.episodes):
            seed = episode_seed(self.config.first_seed, episode_index)
            reset = self._call(self._reset, Reset.Request(seed=seed), self.config.step_timeout_s)
            if reset.reply is None or not reset.reply.success:
                problem = reset.problem or f'reset refused: {reset.reply.message}'
                if self._stop.is_set():
                    break
                self._publish_sim_absent(last_episode, 0, f'sim absent: {problem}; no command')
                self._wait_for_service(self._reset)
                continue
            # Records carry the sim's episode number, so the sim's and the arbiter's topics agree in a log.
            last_episode = int(reset.reply.observation.episode)
            self._episode_seed, self._executed = seed, []
            if self._run_episode(EpisodeTally(last_episode, seed), reset.reply):
                episode_index += 1
                self.episodes_done = episode_index
        if self.config.episodes and episode_index >= self.config.episodes:
            self.get_logger().info(f'{episode_index} episodes done')

    def _wait_for_service(self, client) -> None:
        while not self._stop.is_set() and not client.service_is_ready():
            self._stop.wait(0.05)

    def _run_episode(self, tally: EpisodeTally, reset: Reset.Response) -> bool:
        """One lock-step episode; False when it was abandoned (sim absent or refusing, or stopping)."""
        self._calls.abandon(self.core.start_episode())
        episode, observation_msg = tally.episode, reset.observation
        observation = observation_vector(observation_msg)
        goal_xy, goal_problem = self._goal_of(reset.goal)
        available = time.perf_counter()                  # this step's observation is known from here on
        calls = self._candidates_for(observation, reset.state, goal_xy)
        truncated = terminated = False
        records = None      # the previous step's records: published while this step's plan is awaited
        while not (truncated or terminated):
            if self._stop.is_set():
                if records is not None:
                    records()
                self._calls.abandon(calls)
                return False
            arbitration = self._arbitrate(calls, available, input_problem=goal_problem, while_waiting=records,
                                          goal_xy=goal_xy)
            records = None
            verdict = arbitration.verdict
            step = int(observation_msg.step)
            # One time base, the sim's: the command (and its records) is stamped with the observation it answers.
            command = self._command(verdict.action, verdict.winner, stamp=observation_msg.header.stamp)
            step_call = self._calls.send(self._step, Step.Request(command=command))
            latency = time.perf_counter() - available
            # While the sim commits, planner and learner already answer for the state it will commit.
            self._ask_early(arbitration, goal_xy)
            result = self._calls.answer(step_call, self.config.step_timeout_s)
            response = result.reply
            if response is None or not response.success:
                self._calls.abandon(self.core.drop_early())
                if self._stop.is_set():
                    return False
                problem = result.problem or f'step refused: {response.message}'
                self._publish_sim_absent(episode, step, f'sim absent: {problem}; no command executed, '
                                                        'episode abandoned')
                if response is None:
                    self._wait_for_service(self._step)
                return False
            available = time.perf_counter()
            feedback = response.feedback
            self._executed.append(feedback.command)      # where the sim's world is: its seed and these
            terminated, truncated = bool(feedback.terminated), bool(feedback.truncated)
            next_observation = observation_vector(response.observation)
            step_goal = goal_xy
            if terminated or truncated:
                self._calls.abandon(self.core.drop_early())
            else:
                # The next step's questions leave (or have left) before this step's records are published.
                goal_xy, goal_problem = self._goal_of(response.goal)
                calls = self._candidates_for(next_observation, response.state, goal_xy)
            records = functools.partial(self._publish_step, command, self.core.decision_record(
                episode, step, arbitration, latency), arbitration, step_goal, bool(feedback.goal_reached), goal_xy,
                self.core.transition(episode, step, observation, arbitration, feedback.reward, next_observation,
                                     terminated, truncated))
            if terminated or truncated:
                records()        # before the episode's summary
            tally.add(feedback.reward, feedback.goals_reached, verdict.winner)
            observation_msg, observation = response.observation, next_observation
        self._publish_summary(tally, observation_msg.header.stamp)   # the episode's last observation, sim time
        return True

    def _publish_step(self, command: CarCommand, decision: DecisionRecord, arbitration: Arbitration, step_goal,
                      goal_reached: bool, next_goal, transition: TransitionRecord) -> None:
        """A lock-step step's records: the executed command, its decision, markers and transition."""
        self._cmd_pub.publish(command)
        self._publish_decision(decision, command.header.stamp)
        self._publish_markers(command, arbitration, step_goal, goal_reached, next_goal)
        self._publish_transition(transition, command.header.stamp)

    def _publish_summary(self, tally: EpisodeTally, stamp) -> None:
        self._episode_pub.publish(summary_msg(tally, tally.policy_share(self.mode), stamp, self.stream_id))
        self.get_logger().info(f'episode {tally.episode} (seed {tally.seed}): return {tally.episode_return:.2f}, '
                               f'{tally.goals_reached} flags, '
                               f'{100.0 * tally.policy_steps / max(tally.steps, 1):.0f}% policy actions; '
                               f'early requests used {self.early_hits}, missed {self.early_misses} so far')

    # ------------------------------------------------------------------ real-time
    def _on_state(self, msg: CarState) -> None:
        self._heard_input('state', msg, msg)

    def _on_goal(self, msg: PointStamped) -> None:
        self._heard_input('goal', msg, msg)

    def _on_observation(self, msg: Observation) -> None:
        self._heard_input('observation', msg, (msg, time.perf_counter()))

    def _heard_input(self, part: str, msg: Any, item: Any) -> None:
        with self._inputs:
            if part == 'observation':
                self.core.hear_observation(int(msg.episode))
            if self._step_inputs.hear(part, (msg.header.stamp.sec, msg.header.stamp.nanosec), item):
                self._inputs.notify()

    def _next_inputs(self, timeout: float) -> Optional[tuple[Observation, float, CarState, PointStamped]]:
        """The next complete control step (observation, its arrival time, state, goal); None after ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._inputs:
            while self._step_inputs.complete is None and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return None
                self._inputs.wait(remaining)
            complete = self._step_inputs.take()
        return None if complete is None else (*complete[0], complete[1], complete[2])

    def _dropped(self, episode: int, step: int, why: Optional[str], abandoned) -> bool:
        """Abandon the calls the core handed back; True (and logged) when the core dropped the step, ``why``."""
        self._calls.abandon(abandoned)
        if why:
            self.get_logger().info(f'episode {episode} step {step} dropped, no command: {why} '
                                   f'({self.stale_steps_dropped} dropped so far)', throttle_duration_sec=2.0)
        return bool(why)

    def _run_real_time(self) -> None:
        absent_after = SIM_ABSENT_PERIODS * self.config.control_period_s
        last_episode = 0
        while not self._stop.is_set():
            inputs = self._next_inputs(absent_after)
            if self._stop.is_set():
                return
            if inputs is None:
                self._calls.abandon(self.core.drop_early())
                self._publish_sim_absent(last_episode, 0, f'sim absent: no observation for '
                                                          f'{absent_after * 1e3:.0f} ms; no command published')
                continue
            observation_msg, received, state, goal = inputs
            episode, step = int(observation_msg.episode), int(observation_msg.step)
            with self._inputs:                       # the episode heard last is the subscriptions'
                why, abandoned = self.core.take_up(episode, step)
            if self._dropped(episode, step, why, abandoned):
                continue
            last_episode = episode
            observation = observation_vector(observation_msg)
            goal_xy, goal_problem = self._goal_of(goal)
            arbitration = self._arbitrate(self._candidates_for(observation, state, goal_xy), received,
                                          (episode, step), goal_problem, goal_xy=goal_xy)
            with self._inputs:
                why, abandoned = self.core.stale_after_deciding(episode, arbitration)
            if self._dropped(episode, step, why, abandoned):
                continue
            verdict = arbitration.verdict
            command = self._command(verdict.action, verdict.winner)
            self._cmd_pub.publish(command)
            latency = time.perf_counter() - received
            # The next observation is known now unless the command comes late: plan and act for it during the
            # period instead of after it arrives.
            self._ask_early(arbitration, goal_xy)
            self._publish_decision(self.core.decision_record(episode, step, arbitration, latency),
                                   command.header.stamp)
            executed = arbitration.executed_outcome()
            reached = executed is not None and executed.goal_reached
            self._publish_markers(command, arbitration, goal_xy, reached, None if reached else goal_xy)
            # The executed candidate's shadow outcome is what the sim does with it from this state.
            if executed is not None:
                self._publish_transition(self.core.transition(episode, step, observation, arbitration,
                                                              executed.reward, executed.observation),
                                         self.get_clock().now().to_msg())


def main(args: Optional[list[str]] = None) -> int:
    def start(node: ArbiterNode, executor: Any) -> None:
        node.start()

    def stop(node: ArbiterNode, executor: Any) -> None:
        node.stop()
        if rclpy.ok() and not node.flush():
            node.get_logger().warning('some subscribers did not acknowledge the last messages within 2 s')
        executor.remove_node(node)
        executor.shutdown()

    return run_node('arbiter', ArbiterNode, args=args, make_executor=node_executor, on_start=start,
                    finished=lambda node: node.finished.is_set(), on_stop=stop,
                    exit_code=lambda node: 1 if node.failed else 0)


if __name__ == '__main__':
    sys.exit(main())

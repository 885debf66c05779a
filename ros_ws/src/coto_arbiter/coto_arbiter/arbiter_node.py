"""The `arbiter` node: Algorithm 1 over the ROS graph.

Per control step it asks the planner (`plan`) and the learner (`act`) concurrently, sends both candidates in
one `simulate` request to the sim, and executes the better one (ties to the TO) — through the sim's `step`
service in lock-step mode, or by publishing `cmd` in real-time mode. Every step it publishes the executed
command (`cmd`), a decision record (`decision`) and, where a reward is known, the transition for the learner
(`transition`); once per episode an `episode_summary`.

The choice itself is `coto_arbiter.arbitration.decide`, the same function the in-process trainer uses. This
node only moves messages and enforces deadlines:

* planner late or failed -> the previous plan's next command (shifted by one step), flagged degraded;
* learner absent or late -> TO only;
* simulation unavailable -> TO (the bounded side);
* sim absent (no observation / step service) -> no command; the record says so.

Calls run on a worker thread that waits on futures the executor completes, so a slow peer never blocks the
executor, and shutdown (Ctrl-C, SIGTERM) stays prompt.
"""
from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy

from coto_interfaces.msg import (CarCommand, CarState, Decision, EpisodeSummary, Observation, Transition)
from coto_interfaces.srv import Act, Plan, Reset, Simulate, Step
from geometry_msgs.msg import Point, PointStamped

from coto_arbiter.arbitration import Candidate, Mode, Source, Verdict, decide, needs_simulation

OBSERVATION_FIELDS = ('distance_to_goal', 'heading_error', 'steering_angle', 'vx', 'vy', 'yaw_rate',
                      'steering_rate')


def observation_vector(msg: Observation) -> list[float]:
    """The paper's 7 numbers, in the order the learner expects."""
    return [float(getattr(msg, name)) for name in OBSERVATION_FIELDS]


@dataclass
class CallResult:
    response: Any = None
    latency_s: float = math.nan
    problem: str = ''          # empty when a response arrived in time


@dataclass
class PlannerAnswer:
    candidate: Optional[Candidate]
    success: bool = False
    solve_time_s: float = math.nan
    time_to_goal_s: float = math.inf
    latency_s: float = math.nan
    problem: str = ''


@dataclass
class PolicyAnswer:
    candidate: Optional[Candidate]
    version: int = 0
    latency_s: float = math.nan
    problem: str = ''


def _descriptor(description: str, floating: Optional[tuple[float, float]] = None,
                integer: Optional[tuple[int, int]] = None, read_only: bool = False) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if floating is not None:
        descriptor.floating_point_range = [FloatingPointRange(from_value=floating[0], to_value=floating[1])]
    if integer is not None:
        descriptor.integer_range = [IntegerRange(from_value=integer[0], to_value=integer[1], step=1)]
    return descriptor


class ArbiterNode(Node):
    """Arbitrates between the planner and the learner each control step (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('arbiter', **kwargs)
        self._declare_parameters()
        p = self.get_parameter
        self.mode = Mode.parse(p('mode').value)
        self.deterministic = bool(p('deterministic').value)
        self.lock_step = bool(p('lock_step').value)
        self.episodes = int(p('episodes').value)
        self.first_seed = int(p('first_seed').value)
        self.planner_timeout = float(p('planner_timeout').value)
        self.learner_timeout = float(p('learner_timeout').value)
        self.simulate_timeout = float(p('simulate_timeout').value)
        self.step_timeout = float(p('step_timeout').value)
        self.startup_timeout = float(p('startup_timeout').value)
        self.control_period = float(p('control_period').value)
        self.stream_id = str(p('stream_id').value) or self.get_namespace()

        group = ReentrantCallbackGroup()
        self._plan = self.create_client(Plan, 'plan', callback_group=group)
        self._act = self.create_client(Act, 'act', callback_group=group)
        self._simulate = self.create_client(Simulate, 'simulate', callback_group=group)
        self._step = self.create_client(Step, 'step', callback_group=group)
        self._reset = self.create_client(Reset, 'reset', callback_group=group)

        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self._cmd_pub = self.create_publisher(CarCommand, 'cmd', 10)
        self._decision_pub = self.create_publisher(Decision, 'decision', reliable)
        self._transition_pub = self.create_publisher(Transition, 'transition', reliable)
        self._episode_pub = self.create_publisher(EpisodeSummary, 'episode_summary', reliable)

        # Real-time inputs: the latest of each; an observation triggers a decision.
        self._latest_lock = threading.Lock()
        self._latest_state: Optional[CarState] = None
        self._latest_goal: Optional[PointStamped] = None
        self._latest_observation: Optional[tuple[Observation, float]] = None
        self._observation_ready = threading.Event()
        if not self.lock_step:
            self.create_subscription(CarState, 'car_state', self._on_state, 10, callback_group=group)
            self.create_subscription(PointStamped, 'goal', self._on_goal, 10, callback_group=group)
            self.create_subscription(Observation, 'observation', self._on_observation, 10, callback_group=group)

        # Previous plan, for the degraded path: commands[k] is the planned command k steps after it was made.
        self._plan_commands: list[CarCommand] = []
        self._plan_index = 0
        self._last_goal_xy: Optional[tuple[float, float]] = None

        self._stop = threading.Event()
        self.finished = threading.Event()
        self.episodes_done = 0
        self._worker = threading.Thread(target=self._run, name='arbiter-worker', daemon=True)
        self.get_logger().info(
            f"mode={self.mode.label} deterministic={self.deterministic} "
            f"{'lock-step' if self.lock_step else 'real-time'} stream_id={self.stream_id!r}")

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        d = self.declare_parameter
        d('mode', 'coto', _descriptor("'coto' (Algorithm 1), 'to-only' or 'policy-only'"))
        d('deterministic', False, _descriptor("policy candidate is the Beta distribution's mode, not a sample"))
        d('lock_step', True, _descriptor('drive the sim through its reset/step services (true) or react to its '
                                         'observations at its own rate (false, real-time)'))
        d('episodes', 0, _descriptor('lock-step: episodes to run before the node exits (0: run forever)',
                                     integer=(0, 1_000_000_000)))
        d('first_seed', 0, _descriptor('lock-step: seed of the first episode, episode i uses first_seed + i '
                                       '(-1: unseeded)', integer=(-1, 2**62)))
        d('planner_timeout', 0.02, _descriptor('deadline for a plan answer [s]; later -> previous plan shifted',
                                               floating=(0.0005, 10.0)))
        d('learner_timeout', 0.02, _descriptor('deadline for an act answer [s]; later -> TO only',
                                               floating=(0.0005, 10.0)))
        d('simulate_timeout', 0.03, _descriptor('deadline for the shadow simulation [s]; later -> TO',
                                                floating=(0.0005, 10.0)))
        d('step_timeout', 1.0, _descriptor('lock-step: deadline for a step or reset answer [s]',
                                           floating=(0.001, 60.0)))
        d('startup_timeout', 30.0, _descriptor('how long to wait for the sim (and, per mode, planner and '
                                               'learner) at start [s]', floating=(0.0, 3600.0)))
        d('control_period', 0.05, _descriptor('real-time: the sim\'s control period [s]; three periods without '
                                              'an observation count as "sim absent"', floating=(0.001, 10.0)))
        d('stream_id', '', _descriptor('name of this arbiter\'s transition stream (default: its namespace)'))

    # ------------------------------------------------------------------ life cycle
    def start(self) -> None:
        self._worker.start()

    def stop(self) -> None:
        self._stop.set()
        self._observation_ready.set()
        if self._worker.is_alive():
            self._worker.join(timeout=5.0)

    def _run(self) -> None:
        try:
            if not self._wait_for_peers():
                return
            if self.lock_step:
                self._run_lock_step()
            else:
                self._run_real_time()
        except Exception as error:  # noqa: BLE001 - a crash of the loop must be reported, not silent
            if not self._stop.is_set() and self.context.ok():
                self.get_logger().fatal(f'arbiter loop failed: {error!r}')
                raise
        finally:
            self.finished.set()

    def _wait_for_peers(self) -> bool:
        """Wait (bounded) for the sim; planner and learner are optional at run time (degraded paths)."""
        required = [self._simulate] + ([self._step, self._reset] if self.lock_step else [])
        deadline = time.monotonic() + self.startup_timeout
        while not self._stop.is_set():
            if all(client.service_is_ready() for client in required):
                break
            if time.monotonic() > deadline:
                self.get_logger().error(f'sim services not available after {self.startup_timeout:.1f} s')
                return False
            time.sleep(0.05)
        # Give planner and learner the same chance to appear, without insisting.
        optional = ([self._plan] if self.mode.needs_planner else []) + ([self._act] if self.mode.needs_policy else [])
        while not self._stop.is_set() and time.monotonic() < deadline:
            if all(client.service_is_ready() for client in optional):
                break
            time.sleep(0.05)
        missing = [c.srv_name for c in optional if not c.service_is_ready()]
        if missing:
            self.get_logger().warning(f'starting without {missing}: degraded until they appear')
        return not self._stop.is_set()

    # ------------------------------------------------------------------ calls with deadlines
    def _send(self, client, request) -> tuple[Any, float, str]:
        """Start a call; returns (future or None, start time, problem)."""
        if not client.service_is_ready():
            return None, time.perf_counter(), f'{client.srv_name}: service absent'
        return client.call_async(request), time.perf_counter(), ''

    def _await(self, client, future, started: float, problem: str, timeout: float) -> CallResult:
        if future is None:
            return CallResult(problem=problem)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        remaining = timeout - (time.perf_counter() - started)
        if not done.wait(max(remaining, 0.0)) and not future.done():
            client.remove_pending_request(future)
            return CallResult(latency_s=time.perf_counter() - started,
                              problem=f'{client.srv_name}: no answer within {timeout * 1e3:.1f} ms')
        latency = time.perf_counter() - started
        if future.exception() is not None:
            return CallResult(latency_s=latency, problem=f'{client.srv_name}: {future.exception()!r}')
        return CallResult(future.result(), latency)

    def _call(self, client, request, timeout: float) -> CallResult:
        future, started, problem = self._send(client, request)
        return self._await(client, future, started, problem, timeout)

    # ------------------------------------------------------------------ one decision
    def _plan_request(self, state: CarState, goal_xy: tuple[float, float]) -> Plan.Request:
        request = Plan.Request()
        request.state = state
        request.goal = Point(x=goal_xy[0], y=goal_xy[1], z=0.0)
        request.cold_start = self._last_goal_xy != goal_xy
        return request

    def _planner_answer(self, result: CallResult) -> PlannerAnswer:
        response = result.response
        if response is not None and response.success:
            self._plan_commands = list(response.commands) or [response.command]
            self._plan_index = 0
            command = response.command
            candidate = Candidate(np.array([command.velocity, command.steering_angle]), Source.TO,
                                  degraded=bool(response.degraded))
            return PlannerAnswer(candidate, bool(response.solver_success), float(response.solve_time),
                                 float(response.time_to_goal), result.latency_s)
        problem = result.problem or f'planner rejected the request: {response.message}'
        # Late or failed: the previous plan, shifted by one more step.
        self._plan_index += 1
        if self._plan_index < len(self._plan_commands):
            command = self._plan_commands[self._plan_index]
            candidate = Candidate(np.array([command.velocity, command.steering_angle]), Source.TO, degraded=True)
            return PlannerAnswer(candidate, latency_s=result.latency_s, problem=problem)
        return PlannerAnswer(None, latency_s=result.latency_s, problem=problem + '; no previous plan left')

    @staticmethod
    def _policy_answer(result: CallResult) -> PolicyAnswer:
        response = result.response
        if response is not None and response.success and len(response.action) == 2:
            candidate = Candidate(np.array(response.action, dtype=np.float64), Source.RL,
                                  log_prob=float(response.log_prob), value=float(response.value))
            return PolicyAnswer(candidate, int(response.policy_version), result.latency_s)
        problem = result.problem or f'learner rejected the request: {getattr(response, "message", "")}'
        return PolicyAnswer(None, latency_s=result.latency_s, problem=problem)

    def _command(self, action: np.ndarray, source: Source) -> CarCommand:
        command = CarCommand()
        command.header.stamp = self.get_clock().now().to_msg()
        command.header.frame_id = 'base_link'
        command.velocity = float(action[0])
        command.steering_angle = float(action[1])
        command.source = int(source)
        return command

    def _decide(self, observation: list[float], state: CarState, goal_xy: tuple[float, float]):
        """Ask, simulate, choose. Returns (verdict, planner answer, policy answer, outcomes, simulate latency)."""
        plan_call = act_call = None
        if self.mode.needs_planner:
            plan_call = self._send(self._plan, self._plan_request(state, goal_xy))
        if self.mode.needs_policy:
            act_request = Act.Request(observation=observation, deterministic=self.deterministic)
            act_call = self._send(self._act, act_request)

        planner = PlannerAnswer(None)
        policy = PolicyAnswer(None)
        if plan_call is not None:
            planner = self._planner_answer(self._await(self._plan, *plan_call, self.planner_timeout))
            self._last_goal_xy = goal_xy
        if act_call is not None:
            policy = self._policy_answer(self._await(self._act, *act_call, self.learner_timeout))

        reasons = [answer.problem for answer in (planner, policy) if answer.problem]
        outcomes = None
        simulate_latency = math.nan
        if needs_simulation(self.mode, planner.candidate, policy.candidate):
            request = Simulate.Request(candidates=[self._command(planner.candidate.action, Source.TO),
                                                   self._command(policy.candidate.action, Source.RL)])
            result = self._call(self._simulate, request, self.simulate_timeout)
            simulate_latency = result.latency_s
            if result.response is not None and result.response.success and len(result.response.outcomes) == 2:
                outcomes = list(result.response.outcomes)
            else:
                reasons.append(result.problem or f'simulate failed: {result.response.message}')
        rewards = None if outcomes is None else [outcomes[0].reward, outcomes[1].reward]
        verdict = decide(self.mode, planner.candidate, policy.candidate, rewards, reasons)
        return verdict, planner, policy, outcomes, simulate_latency

    def _decision_record(self, episode: int, step: int, verdict: Verdict, planner: PlannerAnswer,
                         policy: PolicyAnswer, simulate_latency: float, executed: CarCommand,
                         started: float) -> Decision:
        record = Decision()
        record.header.stamp = executed.header.stamp
        record.header.frame_id = 'odom'
        record.stream_id = self.stream_id
        record.episode = episode
        record.step = step
        record.mode = int(self.mode)
        record.deterministic = self.deterministic
        if planner.candidate is not None:
            record.to_command = self._command(planner.candidate.action, Source.TO)
        if policy.candidate is not None:
            record.rl_command = self._command(policy.candidate.action, Source.RL)
            record.rl_log_prob = policy.candidate.log_prob
            record.rl_value = policy.candidate.value
        record.to_available = planner.candidate is not None
        record.rl_available = policy.candidate is not None
        record.to_reward = float(verdict.to_reward)
        record.rl_reward = float(verdict.rl_reward)
        record.executed = executed
        record.winner = int(verdict.winner)
        record.planner_success = planner.success
        record.planner_degraded = planner.candidate is not None and planner.candidate.degraded
        record.planner_solve_time = float(planner.solve_time_s)
        record.time_to_goal = float(planner.time_to_goal_s)
        record.policy_version = policy.version
        record.planner_latency = float(planner.latency_s)
        record.learner_latency = float(policy.latency_s)
        record.simulate_latency = float(simulate_latency)
        record.decision_latency = time.perf_counter() - started
        record.degraded_reason = verdict.degraded_reason
        return record

    def _transition(self, episode: int, step: int, observation: list[float], verdict: Verdict,
                    policy: PolicyAnswer, reward: float, next_observation: list[float],
                    terminated: bool, truncated: bool) -> Transition:
        msg = Transition()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.stream_id = self.stream_id
        msg.episode = episode
        msg.step = step
        msg.source = int(verdict.winner)
        msg.observation = observation
        msg.action = [float(a) for a in verdict.action]
        msg.reward = float(reward)
        msg.next_observation = next_observation
        msg.terminated = terminated
        msg.truncated = truncated
        if verdict.winner is Source.RL and policy.candidate is not None:
            msg.log_prob = policy.candidate.log_prob
            msg.value = policy.candidate.value
        else:
            msg.log_prob = math.nan
            msg.value = math.nan
        msg.policy_version = policy.version
        return msg

    # ------------------------------------------------------------------ lock-step
    def _run_lock_step(self) -> None:
        episode = 0
        while not self._stop.is_set() and (self.episodes == 0 or episode < self.episodes):
            seed = -1 if self.first_seed < 0 else self.first_seed + episode
            reset = self._call(self._reset, Reset.Request(seed=seed), self.step_timeout)
            if reset.response is None or not reset.response.success:
                self.get_logger().warning(
                    f'reset failed ({reset.problem or reset.response.message}); sim absent: no command, retrying',
                    throttle_duration_sec=5.0)
                self._wait_for_service(self._reset)
                continue
            # Records carry the sim's episode number, so the sim's and the arbiter's topics agree in a log.
            self._run_episode(int(reset.response.observation.episode), seed, reset.response)
            episode += 1
            self.episodes_done = episode
        if self.episodes and episode >= self.episodes:
            self.get_logger().info(f'{episode} episodes done')

    def _wait_for_service(self, client) -> None:
        while not self._stop.is_set() and not client.wait_for_service(timeout_sec=0.5):
            pass

    def _run_episode(self, episode: int, seed: int, reset: Reset.Response) -> None:
        observation_msg, state, goal = reset.observation, reset.state, reset.goal
        episode_return, rl_steps, steps, goals = 0.0, 0, 0, 0
        self._plan_commands, self._plan_index, self._last_goal_xy = [], 0, None
        truncated = terminated = False
        while not (truncated or terminated) and not self._stop.is_set():
            started = time.perf_counter()
            observation = observation_vector(observation_msg)
            goal_xy = (float(goal.point.x), float(goal.point.y))
            verdict, planner, policy, _outcomes, simulate_latency = self._decide(observation, state, goal_xy)
            command = self._command(verdict.action, verdict.winner)
            step_index = int(observation_msg.step)
            result = self._call(self._step, Step.Request(command=command), self.step_timeout)
            if result.response is None or not result.response.success:
                problem = result.problem or result.response.message
                self._publish_sim_absent(episode, step_index, f'step failed: {problem}; no command executed')
                if result.response is None:
                    self._wait_for_service(self._step)
                continue
            self._cmd_pub.publish(command)
            self._decision_pub.publish(self._decision_record(episode, step_index, verdict, planner, policy,
                                                             simulate_latency, command, started))
            response = result.response
            feedback = response.feedback
            next_observation = observation_vector(response.observation)
            terminated, truncated = bool(feedback.terminated), bool(feedback.truncated)
            self._transition_pub.publish(self._transition(episode, step_index, observation, verdict, policy,
                                                          feedback.reward, next_observation, terminated, truncated))
            episode_return += float(feedback.reward)
            goals = int(feedback.goals_reached)
            steps += 1
            rl_steps += verdict.winner is Source.RL
            observation_msg, state, goal = response.observation, response.state, response.goal
        if steps:
            summary = EpisodeSummary()
            summary.header.stamp = self.get_clock().now().to_msg()
            summary.stream_id = self.stream_id
            summary.episode = episode
            summary.seed = seed
            summary.episode_return = episode_return
            summary.goals_reached = goals
            summary.steps = steps
            summary.rl_share = rl_steps / steps if self.mode is Mode.COTO else math.nan
            self._episode_pub.publish(summary)
            self.get_logger().info(f'episode {episode} (seed {seed}): return {episode_return:.2f}, '
                                   f'{goals} flags, {100.0 * rl_steps / steps:.0f}% policy actions')

    def _publish_sim_absent(self, episode: int, step: int, reason: str) -> None:
        record = Decision()
        record.header.stamp = self.get_clock().now().to_msg()
        record.header.frame_id = 'odom'
        record.stream_id = self.stream_id
        record.episode = episode
        record.step = step
        record.mode = int(self.mode)
        record.winner = int(Source.UNKNOWN)
        record.to_reward = record.rl_reward = math.nan
        record.degraded_reason = reason
        self._decision_pub.publish(record)
        self.get_logger().warning(reason, throttle_duration_sec=2.0)

    # ------------------------------------------------------------------ real-time
    def _on_state(self, msg: CarState) -> None:
        with self._latest_lock:
            self._latest_state = msg

    def _on_goal(self, msg: PointStamped) -> None:
        with self._latest_lock:
            self._latest_goal = msg

    def _on_observation(self, msg: Observation) -> None:
        with self._latest_lock:
            self._latest_observation = (msg, time.perf_counter())
        self._observation_ready.set()

    def _run_real_time(self) -> None:
        absent_after = 3.0 * self.control_period
        while not self._stop.is_set():
            if not self._observation_ready.wait(timeout=absent_after):
                self._publish_sim_absent(0, 0, f'sim absent: no observation for {absent_after * 1e3:.0f} ms; '
                                               'no command published')
                continue
            self._observation_ready.clear()
            with self._latest_lock:
                if self._latest_observation is None or self._latest_state is None or self._latest_goal is None:
                    continue
                observation_msg, received = self._latest_observation
                state, goal = self._latest_state, self._latest_goal
            observation = observation_vector(observation_msg)
            goal_xy = (float(goal.point.x), float(goal.point.y))
            if int(observation_msg.step) == 0:
                self._plan_commands, self._plan_index, self._last_goal_xy = [], 0, None
            verdict, planner, policy, outcomes, simulate_latency = self._decide(observation, state, goal_xy)
            command = self._command(verdict.action, verdict.winner)
            self._cmd_pub.publish(command)
            self._decision_pub.publish(self._decision_record(
                int(observation_msg.episode), int(observation_msg.step), verdict, planner, policy,
                simulate_latency, command, received))
            # The executed candidate's shadow outcome is what the sim will do with it from this state.
            if outcomes is not None and verdict.winner in (Source.TO, Source.RL):
                outcome = outcomes[0] if verdict.winner is Source.TO else outcomes[1]
                self._transition_pub.publish(self._transition(
                    int(observation_msg.episode), int(observation_msg.step), observation, verdict, policy,
                    outcome.reward, observation_vector(outcome.observation), False, False))


def main(args: Optional[list[str]] = None) -> None:
    rclpy.init(args=args)
    node = ArbiterNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # SIGTERM (launchers, docker stop) takes the same clean path as Ctrl-C.
    signal.signal(signal.SIGTERM, lambda *_: node._stop.set())
    node.start()
    try:
        while rclpy.ok() and not node.finished.is_set() and not node._stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.stop()
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()

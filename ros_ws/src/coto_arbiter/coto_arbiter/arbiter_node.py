"""The `arbiter` node: Algorithm 1 over the ROS graph.

Per control step it asks the planner (`plan`) and the learner (`act`) concurrently, sends both candidates in
one `simulate` request to the sim, and executes the better one (ties to the TO) — through the sim's `step`
service in lock-step mode, or by publishing `cmd` in real-time mode. Every step it publishes the executed
command (`cmd`), a decision record (`decision`) and, where a reward is known, the transition for the learner
(`transition`); in lock-step mode an `episode_summary` after every complete episode.

The choice itself is `coto_arbiter.arbitration.decide` (with parameter `rl_margin`, default 0), the same
function the in-process trainer uses. This node only moves messages and enforces deadlines (each from its
request, or from its step's observation when the request was sent ahead):

* planner late or failed -> the previous plan's next command (shifted by one step), flagged degraded;
  with no previous plan left, no TO candidate (CoTO then executes the policy's and says so);
* learner absent or late -> TO only;
* simulation late, failed or stale (real time: answered from another step) -> TO (the bounded side);
* sim absent -> no command, and a decision record (winner UNKNOWN) says so. Real time: no complete
  observation for three control periods. Lock-step: a reset or step without an answer; the episode in
  progress is abandoned (the sim's state is unknown) and restarted with the same seed once the sim is back.

Look-ahead (parameter `look_ahead`, default on): the executed candidate's shadow outcome is exactly the
state the sim commits (CarFlagRun's shadow simulation is bit-exact), so as soon as a command is sent the next
step's plan and act requests leave for that predicted state — in lock-step while the sim executes `step`, in
real time during the rest of the control period. They are used only if the real next observation, state and
goal equal the prediction bit for bit (otherwise they are dropped and asked again); never when the flag was
reached (the new flag is not known before the step). The deadline of a request sent ahead runs from the moment
its step's observation arrives.

Lock-step: an episode starts with `reset(first_seed + i)`; each step's response carries the next observation,
state and goal, and this step's records are published while the next step's questions are answered. The
shadow simulation lists the previous step's winner last: the sim's world then already holds that candidate's
end state and commits it without simulating it again when it wins again (winners come in runs), the same
ordering as the in-process `CoTOController`.

Real time: a decision starts when the sim's `observation`, `car_state` and `goal` of one control step (equal
header stamps) have all arrived; each step is decided once. A step of an episode that is over is dropped - no
command, decision record or transition for a state that no longer exists (counted in `stale_steps_dropped`):
the observation heard last is of another episode (at an automatic reset the sim publishes the old episode's last
observation and the new one's first back to back; a restarted sim starts over), checked before the step is
decided and again before its command goes out, or its shadow simulation was answered from another episode.
Arrival order, not stamps: a clock that jumps, or one observation stamped far ahead, cannot make every later
step look stale.

Goals (both modes): a goal is used only in the frame the car state is in, parameter `odom_frame` (REP 105:
`odom`). A goal stamped in another frame - or in none: an empty frame_id says nothing about where the point is,
and the sim always stamps its own - is refused with a throttled warning naming both frames (counted in
`goals_refused`): the previous valid goal of the episode stays in force and is planned for, and the decision
record says so; with no valid goal yet in the episode the planner is not asked (no TO candidate).

Threads: the decision loop runs on a worker thread that sends requests with `call_async` and blocks on a
`threading.Event` set by each future's done callback; the executor (the C++ `EventsExecutor` of
`rclpy.experimental` when available, parameter `executor`) delivers responses and subscriptions on the main
thread; waiting for an answer never polls. Shutdown (Ctrl-C, SIGTERM: rclpy shuts the context down) wakes every wait at once.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from coto_interfaces.msg import CarCommand, CarState, Decision, EpisodeSummary, Observation, Transition
from coto_interfaces.srv import Act, Plan, Reset, Simulate, Step
from geometry_msgs.msg import Point, PointStamped

from visualization_msgs.msg import MarkerArray

from coto_arbiter.markers import step_markers
from coto_arbiter.arbitration import (MAX_TIE_BAND_M, Candidate, Degradation, Mode, Source, Verdict, decide,
                                      needs_simulation)
from coto_ros.node_main import run_node

OBSERVATION_FIELDS = ('distance_to_goal', 'heading_error', 'steering_angle', 'vx', 'vy', 'yaw_rate',
                      'steering_rate')
EXECUTORS = ('auto', 'events', 'single')


def observation_vector(msg: Observation) -> list[float]:
    """The paper's 7 numbers, in the order the learner expects."""
    return [float(getattr(msg, name)) for name in OBSERVATION_FIELDS]


def _stamp_key(msg: Any) -> tuple[int, int]:
    return msg.header.stamp.sec, msg.header.stamp.nanosec


@dataclass
class CallResult:
    response: Any = None
    latency_s: float = math.nan
    problem: str = ''          # empty when a response arrived in time
    late: bool = False         # the problem is that no answer came in time (else: absent, refused, failed)


@dataclass(frozen=True)
class Problem:
    """What was wrong with a step's input, in words and as flags (``bool`` is whether anything was)."""

    text: str = ''
    flags: Degradation = Degradation.NONE

    def __bool__(self) -> bool:
        return bool(self.text)


@dataclass
class PendingCall:
    """A request in flight: its future, when it left, and the event its done callback sets."""

    client: Any
    future: Any
    started: float
    event: Optional[threading.Event]
    problem: str = ''          # why nothing was sent (service absent)
    answered: float = math.nan  # perf_counter() when the answer was delivered


@dataclass
class PlannerAnswer:
    candidate: Optional[Candidate]
    success: bool = False
    solve_time_s: float = math.nan
    time_to_goal_s: float = math.inf
    latency_s: float = math.nan
    problem: str = ''
    flags: Degradation = Degradation.NONE


@dataclass
class PolicyAnswer:
    candidate: Optional[Candidate]
    version: int = 0
    latency_s: float = math.nan
    problem: str = ''
    flags: Degradation = Degradation.NONE


@dataclass
class Arbitration:
    """One decided control step, before its command is executed."""

    verdict: Verdict
    planner: PlannerAnswer
    policy: PolicyAnswer
    outcomes: Optional[list]          # SimulatedOutcome of [TO, RL], None when not simulated
    simulate_latency_s: float
    simulated_from: Optional[tuple[int, int]] = None   # (episode, step) the sim answered simulate from

    def executed_outcome(self):
        """The shadow outcome of the executed candidate (None when not simulated or a fallback won)."""
        if self.outcomes is None or self.verdict.winner not in (Source.TO, Source.RL):
            return None
        return self.outcomes[0] if self.verdict.winner is Source.TO else self.outcomes[1]


@dataclass
class Lookahead:
    """Plan and act requests already sent for the predicted next control step."""

    observation: list[float]
    state: CarState
    goal_xy: Optional[tuple[float, float]]
    calls: tuple[Optional[PendingCall], Optional[PendingCall]]


STATE_FIELDS = ('x', 'y', 'yaw', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')


def same_state(a: CarState, b: CarState) -> bool:
    """Bit-for-bit equal planar states (the header is not compared)."""
    return all(getattr(a, name) == getattr(b, name) for name in STATE_FIELDS)


def _descriptor(description: str, floating: Optional[tuple[float, float]] = None,
                integer: Optional[tuple[int, int]] = None) -> ParameterDescriptor:
    # Read-only: the node reads its parameters once, at start-up, so a change at run time is refused
    # (set_parameters answers successful=False) instead of being accepted and ignored.
    descriptor = ParameterDescriptor(description=description, read_only=True)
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
        self.planner_timeout_s = float(p('planner_timeout_s').value)
        self.learner_timeout_s = float(p('learner_timeout_s').value)
        self.simulate_timeout_s = float(p('simulate_timeout_s').value)
        self.step_timeout_s = float(p('step_timeout_s').value)
        self.startup_timeout_s = float(p('startup_timeout_s').value)
        self.control_period_s = float(p('control_period_s').value)
        self.stream_id = str(p('stream_id').value) or self.get_namespace()
        self.look_ahead = bool(p('look_ahead').value)
        self.rl_margin = float(p('rl_margin').value)
        self.odom_frame = str(p('odom_frame').value)
        if not self.odom_frame:
            raise ValueError('odom_frame must not be empty (the frame of the car state and goals, REP 105: odom)')
        self.executor_kind = str(p('executor').value).strip().lower()
        self.executor_name = ''        # the executor actually used ('events' or 'single'), set by main()
        if self.executor_kind not in EXECUTORS:
            raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {self.executor_kind!r}")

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
        self._markers_pub = self.create_publisher(MarkerArray, 'markers', 10)
        self._reached_flags: list[tuple[float, float]] = []     # this episode's, for the markers

        # Real-time inputs: the latest of each, and the latest complete control step (equal stamps).
        self._inputs = threading.Condition()
        self._latest_state: Optional[CarState] = None
        self._latest_goal: Optional[PointStamped] = None
        self._latest_observation: Optional[tuple[Observation, float]] = None   # (message, arrival time)
        self._complete: Optional[tuple[Observation, float, CarState, PointStamped]] = None
        self._heard_episode: Optional[int] = None       # real time: the episode of the observation heard last
        self._memory_episode: Optional[int] = None      # real time: the episode the plan memory belongs to
        self.stale_steps_dropped = 0                     # real time: steps of an episode that was over
        if not self.lock_step:
            self.create_subscription(CarState, 'car_state', self._on_state, 10, callback_group=group)
            self.create_subscription(PointStamped, 'goal', self._on_goal, 10, callback_group=group)
            self.create_subscription(Observation, 'observation', self._on_observation, 10, callback_group=group)

        # Previous plan, for the degraded path: commands[k] is the planned command k steps after it was made.
        self._plan_commands: list[CarCommand] = []
        self._plan_index = 0
        self._last_goal_xy: Optional[tuple[float, float]] = None
        self._goal_xy: Optional[tuple[float, float]] = None     # the valid goal in force in this episode
        self.goals_refused = 0                                   # goals stamped in another frame than odom_frame
        self._last_winner = Source.TO
        self._ahead: Optional[Lookahead] = None
        self.lookahead_hits = 0
        self.lookahead_misses = 0

        self._stop = threading.Event()
        self._waits_lock = threading.Lock()
        self._waits: set[threading.Event] = set()
        self.finished = threading.Event()
        self.failed = False            # the loop could not run (sim never appeared) or crashed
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
        d('episodes', 0, _descriptor('lock-step: complete episodes to run before the node exits (0: run forever)',
                                     integer=(0, 1_000_000_000)))
        d('first_seed', 0, _descriptor('lock-step: seed of the first episode, episode i uses first_seed + i '
                                       '(-1: unseeded)', integer=(-1, 2**62)))
        d('planner_timeout_s', 0.02, _descriptor('deadline for a plan answer [s]; later -> previous plan shifted',
                                               floating=(0.0005, 10.0)))
        d('learner_timeout_s', 0.02, _descriptor('deadline for an act answer [s]; later -> TO only',
                                               floating=(0.0005, 10.0)))
        d('simulate_timeout_s', 0.03, _descriptor('deadline for the shadow simulation [s]; later -> TO',
                                                floating=(0.0005, 10.0)))
        d('step_timeout_s', 1.0, _descriptor('lock-step: deadline for a step or reset answer [s]; later -> sim '
                                           'absent', floating=(0.001, 60.0)))
        d('startup_timeout_s', 30.0, _descriptor('lock-step: how long to wait for the sim at start (and for planner '
                                               'and learner, per mode, which may also join later) [s]',
                                               floating=(0.0, 3600.0)))
        d('control_period_s', 0.05, _descriptor('real-time: the sim\'s control period [s]; three periods without '
                                              'an observation count as "sim absent"', floating=(0.001, 10.0)))
        d('stream_id', '', _descriptor('name of this arbiter\'s transition stream (default: its namespace)'))
        d('odom_frame', 'odom', _descriptor('frame of the sim\'s car state and goals (REP 105); a goal stamped in '
                                            'another frame, or in none, is refused and the previous valid goal of '
                                            'the episode stays in force'))
        d('rl_margin', 0.0, _descriptor('the policy wins only by more than this simulated reward [m] (0: Algorithm 1; '
                                        'negative: a tie band that weakens "never worse than the TO" by up to '
                                        'that much per step; the in-process trainer\'s --rl-margin)',
                                        floating=(-MAX_TIE_BAND_M, 1.0)))
        d('look_ahead', True, _descriptor('ask planner and learner about the next control step as soon as the '
                                          'executed candidate\'s shadow outcome predicts it (used only when the '
                                          'real next state equals the prediction bit for bit)'))
        d('executor', 'auto', _descriptor("executor of the node: 'events' (rclpy.experimental.EventsExecutor, "
                                          "lowest latency), 'single' (SingleThreadedExecutor) or 'auto' (events "
                                          "when this rclpy has it)"))

    # ------------------------------------------------------------------ life cycle
    def start(self) -> None:
        self._worker.start()

    def stop(self) -> None:
        """Ask the loop to stop, wake every wait, and join it."""
        self._stop.set()
        with self._waits_lock:
            for event in self._waits:
                event.set()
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
            if self.lock_step:
                if self._wait_for_peers():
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

    def _sleep(self, seconds: float) -> bool:
        """Wait ``seconds`` unless stopped first; True when stopped."""
        return self._stop.wait(seconds)

    def _wait_for_peers(self) -> bool:
        """Lock-step start: wait (bounded) for the sim, then give planner and learner the same deadline."""
        required = [self._simulate, self._step, self._reset]
        deadline = time.monotonic() + self.startup_timeout_s
        while not all(client.service_is_ready() for client in required):
            if time.monotonic() > deadline:
                missing = [c.service_name for c in required if not c.service_is_ready()]
                self.get_logger().error(f'sim services {missing} not available after {self.startup_timeout_s:.1f} s')
                return False
            if self._sleep(0.02):
                return False
        optional = ([self._plan] if self.mode.needs_planner else []) + ([self._act] if self.mode.needs_policy else [])
        while not all(client.service_is_ready() for client in optional) and time.monotonic() < deadline:
            if self._sleep(0.02):
                return False
        missing = [c.service_name for c in optional if not c.service_is_ready()]
        if missing:
            self.get_logger().warning(f'starting without {missing}: degraded until they appear')
        elif self.mode.needs_policy:
            self._warm_up_learner(deadline)
        return not self._stop.is_set()

    def _warm_up_learner(self, deadline: float) -> None:
        """One answered act before the first step. A learner's first answer is slow (torch's first forward, the
        first response of a service) and Fast DDS can drop it outright while the server has not yet matched our
        response reader: either way step 1 would be decided without the policy. A deterministic act is pure (no
        random draw, no state), so asking it again until answered changes nothing the episode sees."""
        request = Act.Request(observation=[0.0] * len(OBSERVATION_FIELDS), deterministic=True)
        deadline = min(deadline, time.monotonic() + 5.0)     # a learner that is just slow costs at most this
        while time.monotonic() < deadline and not self._stop.is_set():
            answered = threading.Event()
            future = self._act.call_async(request)
            # Bound now: an answer to an earlier attempt, arriving late, must not count as this one's.
            future.add_done_callback(lambda _f, answered=answered: answered.set())
            if answered.wait(min(1.0, max(0.0, deadline - time.monotonic()))) or self._stop.is_set():
                return
            self._act.remove_pending_request(future)      # a late answer to it is dropped, never taken for a step
        self.get_logger().warning(f'{self._act.service_name} never answered a first act: step 1 may be TO only')

    # ------------------------------------------------------------------ calls with deadlines
    def _send(self, client, request) -> PendingCall:
        """Start a call (never blocks)."""
        started = time.perf_counter()
        if not client.service_is_ready():
            return PendingCall(client, None, started, None, f'{client.service_name}: service absent')
        call = PendingCall(client, client.call_async(request), started, threading.Event())

        def answered(_future) -> None:
            call.answered = time.perf_counter()
            call.event.set()
        call.future.add_done_callback(answered)
        return call

    def _await(self, call: PendingCall, timeout: float, needed_from: float = -math.inf) -> CallResult:
        """The call's response if it arrives within ``timeout`` of its start, or of ``needed_from`` when that is
        later (a look-ahead request is early, its answer is due ``timeout`` after its step began); else why not."""
        if call.future is None:
            return CallResult(problem=call.problem)
        deadline = max(call.started, needed_from) + timeout
        with self._waits_lock:
            self._waits.add(call.event)
        try:
            if not self._stop.is_set():
                call.event.wait(max(deadline - time.perf_counter(), 0.0))
        finally:
            with self._waits_lock:
                self._waits.discard(call.event)
        future = call.future
        if not future.done():
            latency = time.perf_counter() - call.started
            call.client.remove_pending_request(future)   # a late answer is dropped, never mistaken for the next
            if self._stop.is_set():
                return CallResult(latency_s=latency, problem=f'{call.client.service_name}: arbiter stopping')
            return CallResult(latency_s=latency, late=True,
                              problem=f'{call.client.service_name}: no answer within {timeout * 1e3:.1f} ms')
        # Request -> answer delivered (a look-ahead answer may have waited for its step since).
        latency = (call.answered if math.isfinite(call.answered) else time.perf_counter()) - call.started
        if future.exception() is not None:
            return CallResult(latency_s=latency, problem=f'{call.client.service_name}: {future.exception()!r}')
        return CallResult(future.result(), latency)

    def _call(self, client, request, timeout: float) -> CallResult:
        return self._await(self._send(client, request), timeout)

    # ------------------------------------------------------------------ one decision
    def _request_candidates(self, observation: list[float], state: CarState, goal_xy: Optional[tuple[float, float]]
                            ) -> tuple[Optional[PendingCall], Optional[PendingCall]]:
        """Send the plan and act requests of one control step (both in flight at once); no plan request without a
        valid goal (``goal_xy`` None)."""
        plan_call = act_call = None
        if self.mode.needs_planner and goal_xy is not None:
            request = Plan.Request(state=state, goal=Point(x=goal_xy[0], y=goal_xy[1], z=0.0),
                                   cold_start=self._last_goal_xy != goal_xy)
            self._last_goal_xy = goal_xy
            plan_call = self._send(self._plan, request)
        if self.mode.needs_policy:
            act_call = self._send(self._act, Act.Request(observation=observation, deterministic=self.deterministic))
        return plan_call, act_call

    def _abandon(self, calls) -> None:
        """Forget requests whose answers are no longer wanted (a late answer is then dropped on arrival)."""
        for call in calls:
            if call is not None and call.future is not None and not call.future.done():
                call.client.remove_pending_request(call.future)

    def _drop_lookahead(self) -> None:
        if self._ahead is not None:
            self._abandon(self._ahead.calls)
            self._ahead = None

    def _look_ahead(self, arbitration: Arbitration, goal_xy: Optional[tuple[float, float]]) -> None:
        """Send the next step's plan and act requests for the state the executed candidate's shadow outcome
        predicts (exact: the sim commits that very outcome), unless the flag moves (the new one is unknown)."""
        outcome = arbitration.executed_outcome() if self.look_ahead else None
        if outcome is None or outcome.goal_reached:
            return
        observation = observation_vector(outcome.observation)
        self._ahead = Lookahead(observation, outcome.state, goal_xy,
                                self._request_candidates(observation, outcome.state, goal_xy))

    def _candidates_for(self, observation: list[float], state: CarState, goal_xy: Optional[tuple[float, float]]):
        """The plan and act requests for this control step: the look-ahead's if it predicted exactly this."""
        ahead, self._ahead = self._ahead, None
        if ahead is not None:
            if ahead.observation == observation and ahead.goal_xy == goal_xy and same_state(ahead.state, state):
                self.lookahead_hits += 1
                return ahead.calls
            self._abandon(ahead.calls)
            self.lookahead_misses += 1
        return self._request_candidates(observation, state, goal_xy)

    def _goal_of(self, goal: PointStamped) -> tuple[Optional[tuple[float, float]], Problem]:
        """The goal in force for a control step whose sim goal message is ``goal``, and, when that is not
        ``goal``, why (for the decision record). Only a goal in ``odom_frame`` is taken; a refused one leaves the
        previous valid goal of the episode in force (None when there is none yet)."""
        frame = goal.header.frame_id
        if frame == self.odom_frame:
            self._goal_xy = (float(goal.point.x), float(goal.point.y))
            return self._goal_xy, Problem()
        self.goals_refused += 1
        stamped = f'stamped in frame {frame!r}' if frame else 'without a frame_id'
        problem = f'goal {stamped} refused: the car state is in {self.odom_frame!r}'
        self.get_logger().warning(f'{problem} ({self.goals_refused} refused so far)', throttle_duration_sec=2.0)
        if self._goal_xy is None:
            return None, Problem(problem + '; no valid goal in this episode yet: no plan',
                                 Degradation.GOAL_REFUSED | Degradation.NO_GOAL)
        return self._goal_xy, Problem(problem + '; planning toward the previous goal', Degradation.GOAL_REFUSED)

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
        flags = Degradation.PLANNER_LATE if result.late else Degradation.PLANNER_FAILED
        # Late or failed: the previous plan, shifted by one more step.
        self._plan_index += 1
        if self._plan_index < len(self._plan_commands):
            command = self._plan_commands[self._plan_index]
            candidate = Candidate(np.array([command.velocity, command.steering_angle]), Source.TO, degraded=True)
            return PlannerAnswer(candidate, latency_s=result.latency_s, problem=problem, flags=flags)
        return PlannerAnswer(None, latency_s=result.latency_s, problem=problem + '; no previous plan left',
                             flags=flags)

    @staticmethod
    def _policy_answer(result: CallResult) -> PolicyAnswer:
        response = result.response
        if response is not None and response.success and len(response.action) == 2:
            candidate = Candidate(np.array(response.action, dtype=np.float64), Source.RL,
                                  log_prob=float(response.log_prob), value=float(response.value))
            return PolicyAnswer(candidate, int(response.policy_version), result.latency_s)
        problem = result.problem or f'learner rejected the request: {getattr(response, "message", "")}'
        return PolicyAnswer(None, latency_s=result.latency_s, problem=problem,
                            flags=Degradation.LEARNER_LATE if result.late else Degradation.LEARNER_FAILED)

    def _command(self, action: np.ndarray, source: Source, stamp=None) -> CarCommand:
        command = CarCommand()
        command.header.stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
        command.header.frame_id = 'base_link'
        command.velocity = float(action[0])
        command.steering_angle = float(action[1])
        command.source = int(source)
        return command

    def _arbitrate(self, calls: tuple[Optional[PendingCall], Optional[PendingCall]], available: float,
                   expected_step: Optional[tuple[int, int]] = None, input_problem: Problem = Problem()
                   ) -> Arbitration:
        """Collect both candidates, shadow-simulate them, choose.

        ``available``: perf_counter() when this step's observation arrived. ``expected_step`` (episode, step):
        real time only, the control step the candidates are for; a simulation answered from another step is
        stale and not used. ``input_problem``: what was wrong with this step's inputs (a refused goal), for the
        record.
        """
        plan_call, act_call = calls
        planner = PlannerAnswer(None)
        policy = PolicyAnswer(None)
        if plan_call is not None:
            planner = self._planner_answer(self._await(plan_call, self.planner_timeout_s, available))
        if act_call is not None:
            policy = self._policy_answer(self._await(act_call, self.learner_timeout_s, available))

        reasons = [problem for problem in (input_problem.text, planner.problem, policy.problem) if problem]
        flags = input_problem.flags | planner.flags | policy.flags
        outcomes = None
        simulate_latency = math.nan
        simulated_from = None
        if needs_simulation(self.mode, planner.candidate, policy.candidate):
            # The likely winner goes last: the sim's world then holds its end state and commits it for free.
            rl_last = self._last_winner is Source.RL
            pair = [self._command(planner.candidate.action, Source.TO),
                    self._command(policy.candidate.action, Source.RL)]
            result = self._call(self._simulate, Simulate.Request(candidates=pair if rl_last else pair[::-1]),
                                self.simulate_timeout_s)
            simulate_latency = result.latency_s
            response = result.response
            if response is not None and response.success:
                simulated_from = (int(response.episode), int(response.step))
            if response is None or not response.success or len(response.outcomes) != 2:
                reasons.append(result.problem or f'simulate failed: {response.message}')
                flags |= Degradation.SIMULATE_LATE if result.late else Degradation.SIMULATE_FAILED
            elif expected_step is not None and (response.episode, response.step) != expected_step:
                reasons.append(f'simulate answered from episode {response.episode} step {response.step}, not '
                               f'{expected_step[0]} step {expected_step[1]} (stale)')
                flags |= Degradation.SIMULATE_STALE
            else:
                outcomes = list(response.outcomes) if rl_last else list(response.outcomes)[::-1]
        rewards = None if outcomes is None else [outcomes[0].reward, outcomes[1].reward]
        verdict = decide(self.mode, planner.candidate, policy.candidate, rewards, reasons, self.rl_margin,
                         missing_flags=flags)
        if verdict.winner in (Source.TO, Source.RL):
            self._last_winner = verdict.winner
        return Arbitration(verdict, planner, policy, outcomes, simulate_latency, simulated_from)

    def _decision_record(self, episode: int, step: int, arbitration: Arbitration, executed: CarCommand,
                         latency_s: float) -> Decision:
        verdict, planner, policy = arbitration.verdict, arbitration.planner, arbitration.policy
        stamp = executed.header.stamp
        record = self._new_record(stamp, episode, step)
        if planner.candidate is not None:
            record.to_command = self._command(planner.candidate.action, Source.TO, stamp)
        if policy.candidate is not None:
            record.rl_command = self._command(policy.candidate.action, Source.RL, stamp)
            record.rl_log_prob = policy.candidate.log_prob
            record.rl_value = policy.candidate.value
        else:
            record.rl_log_prob = record.rl_value = math.nan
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
        record.simulate_latency = float(arbitration.simulate_latency_s)
        record.decision_latency = float(latency_s)
        record.degraded_reason = verdict.degraded_reason
        record.degraded_flags = int(verdict.flags)
        return record

    def _transition(self, episode: int, step: int, observation: list[float], arbitration: Arbitration,
                    reward: float, next_observation: list[float], terminated: bool, truncated: bool,
                    stamp=None) -> Transition:
        verdict, policy = arbitration.verdict, arbitration.policy
        msg = Transition()
        msg.header.stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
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

    def _publish_markers(self, command: CarCommand, arbitration: Arbitration,
                         step_goal: Optional[tuple[float, float]], goal_reached: bool,
                         next_goal: Optional[tuple[float, float]]) -> None:
        """The step for people to watch (coto_arbiter.markers), on ``markers``: ``step_goal`` is the flag this step
        drove to, ``next_goal`` the one in force after it (None: not known yet)."""
        if goal_reached and step_goal is not None:
            self._reached_flags.append(step_goal)
        outcomes = arbitration.outcomes
        outcomes_xy = None if outcomes is None else [(o.state.x, o.state.y) for o in outcomes]
        self._markers_pub.publish(step_markers(command.header.stamp, arbitration.verdict.winner, next_goal,
                                               self._reached_flags, outcomes_xy, self.odom_frame))

    def _start_episode_memory(self) -> None:
        self._drop_lookahead()
        self._plan_commands, self._plan_index, self._last_goal_xy, self._goal_xy = [], 0, None, None
        self._reached_flags = []
        self._last_winner = Source.TO

    def _new_record(self, stamp, episode: int, step: int) -> Decision:
        """A decision record with what every record says: when, in which frame, whose, which step, how decided."""
        record = Decision()
        record.header.stamp = stamp
        record.header.frame_id = self.odom_frame
        record.stream_id = self.stream_id
        record.episode = episode
        record.step = step
        record.mode = int(self.mode)
        record.deterministic = self.deterministic
        record.rl_margin = float(self.rl_margin)   # so a reader can re-check the choice with the same rule
        return record

    def _publish_sim_absent(self, episode: int, step: int, reason: str) -> None:
        record = self._new_record(self.get_clock().now().to_msg(), episode, step)
        record.winner = int(Source.UNKNOWN)
        record.to_reward = record.rl_reward = math.nan
        record.rl_log_prob = record.rl_value = math.nan
        record.planner_solve_time = record.planner_latency = record.learner_latency = math.nan
        record.simulate_latency = record.decision_latency = math.nan
        record.time_to_goal = math.inf
        record.degraded_reason = reason
        record.degraded_flags = int(Degradation.SIM_ABSENT)
        self._decision_pub.publish(record)
        self.get_logger().warning(reason, throttle_duration_sec=2.0)

    # ------------------------------------------------------------------ lock-step
    def _run_lock_step(self) -> None:
        episode_index = 0
        last_episode = 0
        while not self._stop.is_set() and (self.episodes == 0 or episode_index < self.episodes):
            seed = -1 if self.first_seed < 0 else self.first_seed + episode_index
            reset = self._call(self._reset, Reset.Request(seed=seed), self.step_timeout_s)
            if reset.response is None or not reset.response.success:
                problem = reset.problem or f'reset refused: {reset.response.message}'
                if self._stop.is_set():
                    break
                self._publish_sim_absent(last_episode, 0, f'sim absent: {problem}; no command')
                self._wait_for_service(self._reset)
                continue
            # Records carry the sim's episode number, so the sim's and the arbiter's topics agree in a log.
            last_episode = int(reset.response.observation.episode)
            if self._run_episode(last_episode, seed, reset.response):
                episode_index += 1
                self.episodes_done = episode_index
        if self.episodes and episode_index >= self.episodes:
            self.get_logger().info(f'{episode_index} episodes done')

    def _wait_for_service(self, client) -> None:
        while not self._stop.is_set() and not client.service_is_ready():
            self._sleep(0.05)

    def _run_episode(self, episode: int, seed: int, reset: Reset.Response) -> bool:
        """One lock-step episode; False when it was abandoned (sim absent or refusing, or stopping)."""
        self._start_episode_memory()
        observation_msg = reset.observation
        observation = observation_vector(observation_msg)
        goal_xy, goal_problem = self._goal_of(reset.goal)
        episode_return, rl_steps, steps, goals = 0.0, 0, 0, 0
        available = time.perf_counter()                  # this step's observation is known from here on
        calls = self._candidates_for(observation, reset.state, goal_xy)
        truncated = terminated = False
        while not (truncated or terminated):
            if self._stop.is_set():
                self._abandon(calls)
                return False
            arbitration = self._arbitrate(calls, available, input_problem=goal_problem)
            verdict = arbitration.verdict
            step_index = int(observation_msg.step)
            # Lock-step: one time base, the sim's. The command (and with it the decision and the transition) is
            # stamped with the observation it answers, in the sim's time, not with this process's wall clock.
            command = self._command(verdict.action, verdict.winner, stamp=observation_msg.header.stamp)
            step_call = self._send(self._step, Step.Request(command=command))
            latency = time.perf_counter() - available
            # While the sim commits, planner and learner already answer for the state it will commit.
            self._look_ahead(arbitration, goal_xy)
            result = self._await(step_call, self.step_timeout_s)
            if result.response is None or not result.response.success:
                self._drop_lookahead()
                if self._stop.is_set():
                    return False
                problem = result.problem or f'step refused: {result.response.message}'
                self._publish_sim_absent(episode, step_index, f'sim absent: {problem}; no command executed, '
                                                              'episode abandoned')
                if result.response is None:
                    self._wait_for_service(self._step)
                return False
            response = result.response
            available = time.perf_counter()
            feedback = response.feedback
            terminated, truncated = bool(feedback.terminated), bool(feedback.truncated)
            next_observation = observation_vector(response.observation)
            step_goal = goal_xy
            if terminated or truncated:
                self._drop_lookahead()
            else:
                # The next step's questions leave (or have left) before this step's records are published.
                goal_xy, goal_problem = self._goal_of(response.goal)
                calls = self._candidates_for(next_observation, response.state, goal_xy)
            self._cmd_pub.publish(command)
            self._decision_pub.publish(self._decision_record(episode, step_index, arbitration, command, latency))
            self._publish_markers(command, arbitration, step_goal, bool(feedback.goal_reached),
                                  goal_xy if not (terminated or truncated) else step_goal)
            self._transition_pub.publish(self._transition(episode, step_index, observation, arbitration,
                                                          feedback.reward, next_observation, terminated, truncated,
                                                          stamp=command.header.stamp))
            episode_return += float(feedback.reward)
            goals = int(feedback.goals_reached)
            steps += 1
            rl_steps += verdict.winner is Source.RL
            observation_msg, observation = response.observation, next_observation
        summary = EpisodeSummary()
        summary.header.stamp = observation_msg.header.stamp       # the episode's last observation, in sim time
        summary.stream_id = self.stream_id
        summary.episode = episode
        summary.seed = seed
        summary.episode_return = episode_return
        summary.goals_reached = goals
        summary.steps = steps
        summary.rl_share = rl_steps / steps if self.mode is Mode.COTO and steps else math.nan
        self._episode_pub.publish(summary)
        self.get_logger().info(f'episode {episode} (seed {seed}): return {episode_return:.2f}, '
                               f'{goals} flags, {100.0 * rl_steps / max(steps, 1):.0f}% policy actions; '
                               f'look-ahead used {self.lookahead_hits}, missed {self.lookahead_misses} so far')
        return True

    # ------------------------------------------------------------------ real-time
    def _on_state(self, msg: CarState) -> None:
        with self._inputs:
            self._latest_state = msg
            self._match_inputs()

    def _on_goal(self, msg: PointStamped) -> None:
        with self._inputs:
            self._latest_goal = msg
            self._match_inputs()

    def _on_observation(self, msg: Observation) -> None:
        with self._inputs:
            self._latest_observation = (msg, time.perf_counter())
            self._heard_episode = int(msg.episode)
            self._match_inputs()

    def _episode_over(self, msg: Observation) -> bool:
        """Whether an observation of another episode has been heard since ``msg`` (the sim reset, or a new sim
        started): then ``msg``'s state no longer exists."""
        with self._inputs:
            return self._heard_episode is not None and self._heard_episode != msg.episode

    def _drop_stale_step(self, episode: int, step: int, why: str) -> None:
        self._drop_lookahead()
        self.stale_steps_dropped += 1
        self.get_logger().info(f'episode {episode} step {step} dropped, no command: {why} '
                               f'({self.stale_steps_dropped} dropped so far)', throttle_duration_sec=2.0)

    def _match_inputs(self) -> None:
        """(Under the lock.) When the latest observation, state and goal are of one control step, hand them over."""
        if self._latest_observation is None or self._latest_state is None or self._latest_goal is None:
            return
        observation, received = self._latest_observation
        key = _stamp_key(observation)
        if _stamp_key(self._latest_state) == key and _stamp_key(self._latest_goal) == key:
            self._complete = (observation, received, self._latest_state, self._latest_goal)
            self._latest_observation = None       # each control step is decided once
            self._inputs.notify()

    def _next_inputs(self, timeout: float) -> Optional[tuple[Observation, float, CarState, PointStamped]]:
        deadline = time.monotonic() + timeout
        with self._inputs:
            while self._complete is None and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return None
                self._inputs.wait(remaining)
            complete, self._complete = self._complete, None
            return complete

    def _run_real_time(self) -> None:
        absent_after = 3.0 * self.control_period_s
        last_episode = 0
        while not self._stop.is_set():
            inputs = self._next_inputs(absent_after)
            if self._stop.is_set():
                return
            if inputs is None:
                self._drop_lookahead()
                self._publish_sim_absent(last_episode, 0, f'sim absent: no observation for '
                                                          f'{absent_after * 1e3:.0f} ms; no command published')
                continue
            observation_msg, received, state, goal = inputs
            episode, step = int(observation_msg.episode), int(observation_msg.step)
            if self._episode_over(observation_msg):
                self._drop_stale_step(episode, step, 'the sim has moved on to another episode')
                continue
            last_episode = episode
            if step == 0 or episode != self._memory_episode:
                self._start_episode_memory()         # nothing planned or asked ahead for the old episode is used
                self._memory_episode = episode
            observation = observation_vector(observation_msg)
            goal_xy, goal_problem = self._goal_of(goal)
            arbitration = self._arbitrate(self._candidates_for(observation, state, goal_xy), received,
                                          (episode, step), goal_problem)
            simulated = arbitration.simulated_from
            if simulated is not None and simulated[0] != episode:
                self._drop_stale_step(episode, step, f'the sim answered the shadow simulation from episode '
                                                     f'{simulated[0]}')
                continue
            if self._episode_over(observation_msg):
                self._drop_stale_step(episode, step, 'the sim moved on to another episode while it was decided')
                continue
            verdict = arbitration.verdict
            command = self._command(verdict.action, verdict.winner)
            self._cmd_pub.publish(command)
            latency = time.perf_counter() - received
            # The next observation is known now unless the command comes late: plan and act for it during the
            # period instead of after it arrives.
            self._look_ahead(arbitration, goal_xy)
            self._decision_pub.publish(self._decision_record(episode, step, arbitration, command, latency))
            executed = arbitration.executed_outcome()
            reached = bool(executed is not None and executed.goal_reached)
            self._publish_markers(command, arbitration, goal_xy, reached, None if reached else goal_xy)
            # The executed candidate's shadow outcome is what the sim does with it from this state.
            outcome = arbitration.executed_outcome()
            if outcome is not None:
                self._transition_pub.publish(self._transition(
                    episode, step, observation, arbitration, outcome.reward,
                    observation_vector(outcome.observation), False, False))


def make_executor(kind: str, context=None):
    """The executor ``kind`` names ('auto', 'events', 'single'); returns (executor, name actually used)."""
    if kind in ('auto', 'events'):
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            if kind == 'events':
                raise ValueError('executor=events: this rclpy has no rclpy.experimental.EventsExecutor') from None
        else:
            return EventsExecutor(context=context), 'events'
    return SingleThreadedExecutor(context=context), 'single'


def main(args: Optional[list[str]] = None) -> int:
    def start(node: ArbiterNode, executor: Any) -> None:
        node.get_logger().info(f'executor: {node.executor_name}')
        node.start()

    def stop(node: ArbiterNode, executor: Any) -> None:
        node.stop()
        if rclpy.ok() and not node.flush():
            node.get_logger().warning('some subscribers did not acknowledge the last messages within 2 s')
        executor.remove_node(node)
        executor.shutdown()

    def executor_of(node: ArbiterNode) -> Any:
        executor, node.executor_name = make_executor(node.executor_kind)
        return executor

    return run_node('arbiter', ArbiterNode, args=args, make_executor=executor_of, on_start=start,
                    finished=lambda node: node.finished.is_set(), on_stop=stop,
                    exit_code=lambda node: 1 if node.failed else 0)


if __name__ == '__main__':
    sys.exit(main())

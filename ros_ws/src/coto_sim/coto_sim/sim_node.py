"""The ``sim`` node: CarFlagRun on the ROS 2 graph (design.md §5). A thin layer over :mod:`coto_sim.car_flag_run`.

Modes (parameter ``real_time``, read-only):

* lock-step (default): the simulation advances only through the ``step`` service, one control step
  (0.05 s) per call; ``/clock`` carries the simulated time (monotonic across episodes) and every stamp
  the node writes is simulated time.
* real-time: a timer steps the simulation every control period (20 Hz) with the latest ``cmd``;
  when no command has arrived for ``watchdog_timeout_s`` seconds (default 0.2) it brakes (v = 0, steering
  held) and reports the command as ``SOURCE_FALLBACK``. Silence is measured on the steady clock from when
  the sim received the last valid command (never from the command's stamp, which may be another host's or
  simulated time), and judged at each control tick after taking every command already delivered: the brake
  comes at the first tick after the timeout, never before it, and a stall of the sim itself is not
  mistaken for a silent commander. Finished episodes restart automatically (``auto_reset``). The ``step``
  service answers with an error in this mode.

Interface (names relative, so a namespace groups one sim with its planner and arbiter):

* publishes ``odom`` (nav_msgs/Odometry, ``odom`` -> ``base_link``; twist in ``base_link``), the same pose as
  the transform ``odom`` -> ``base_link`` on ``tf`` (tf2_msgs/TFMessage: ``/tf`` without a namespace, so RViz
  and Foxglove's 3D panel place the car),
  ``goal`` (geometry_msgs/PointStamped, transient local), ``observation``, ``car_state``,
  ``step_feedback`` (reward, return, goals, flags, executed command), ``/clock`` (lock-step only);
* subscribes ``cmd`` (coto_interfaces/CarCommand, real-time mode);
* serves ``reset`` (Reset), ``step`` (Step), ``simulate`` (Simulate; shadow simulation from the current
  state, whose result ``step`` reuses for a bitwise-equal command). What a ``reset`` or ``step`` publishes
  (the messages of the state it reached, built before it answers) leaves once its answer has been sent
  (:mod:`coto_ros.after_answer`): the caller's next request waits on the answer alone. A volatile topic
  nobody subscribes to is not published (nor its message built): a message published to nobody is lost
  anyway, and in lock-step those publications cost the CPU the other nodes of the step need. ``goal`` (transient
  local: a later subscriber gets the last one) is always published.

A bad request (NaN, a command in another frame than ``base_frame``, more than ``max_candidates``
candidates, wrong episode state, ...) gets ``success=False`` and a message; a bad ``cmd`` message is dropped
with a (throttled) warning and does not feed the watchdog. The node never dies of a request. Parameters are declared with descriptions and ranges and load from YAML
(``config/sim.yaml``): ``ros2 run coto_sim sim --ros-args --params-file config/sim.yaml``.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from coto_interfaces.msg import CarCommand, CarState as CarStateMsg, Observation, SimulatedOutcome, StepFeedback
from coto_interfaces.srv import Reset, Simulate, Step
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
from tf2_msgs.msg import TFMessage
from geometry_msgs.msg import TransformStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

from coto_ros.after_answer import AfterAnswer
from coto_config.options import check_options, option
from coto_ros.executors import executor_option, node_executor
from coto_ros.node_main import run_node
from coto_ros.parameters import declare_config
from coto_ros.publishing import reaches_anyone
from coto_ros.rejection_log import MAX_FRAME_ID_LENGTH, RejectionLog, quote, shorten
from .car_flag_run import CarFlagRunConfig, CarFlagRunEnv, CarState, ShadowOutcome

__all__ = ['SimNode', 'SimNodeConfig', 'main']

#: (publisher, message) pairs, published in this order.
Publications = list[tuple[Any, Any]]


@dataclass(frozen=True)
class SimNodeConfig:
    """The sim node's own parameters; every :class:`CarFlagRunConfig` field is parameter ``env.<field>`` beside
    them (read-only: a new value needs a new world). The three runtime ones apply to the next step."""

    real_time: bool = option(False, 'step at the control rate on a timer with the latest cmd (true) or only '
                                    'through the step service')
    watchdog_timeout_s: float = option(0.2, 'real-time mode: brake (v = 0) when no cmd arrived for this long '
                                            '[s]', unit='s', low=0.01, high=10.0, runtime=True)
    auto_reset: bool = option(True, 'real-time mode: start a new (unseeded) episode when one is truncated',
                              runtime=True)
    max_candidates: int = option(
        16, 'simulate: refuse requests with more candidates (each costs one control step of physics while the '
            'world is locked, which would stall the real-time loop)', low=1, high=10_000, runtime=True)
    service_queue_depth: int = option(
        10, 'reset/step/simulate requests the middleware keeps waiting while one is served (KEEP_LAST): beyond '
            'it the oldest waiting request is dropped without an answer', low=1, high=10_000)
    seed: int = option(0, 'seed of the first episode, reset at start-up (-1: unseeded)', low=-1, high=2**62)
    odom_frame: str = option('odom', 'frame of odometry poses and goals')
    base_frame: str = option('base_link', 'child frame of the odometry')
    executor: str = executor_option('single')   # the launcher's lock-step graphs: events

    def __post_init__(self) -> None:
        check_options(self)


def _stamp(seconds: float) -> TimeMsg:
    sec, nanosec = divmod(round(seconds * 1e9), 1_000_000_000)
    return TimeMsg(sec=int(sec), nanosec=int(nanosec))


# ---------------------------------------------------------------------- message conversions
def car_state_msg(state: CarState, header: Header) -> CarStateMsg:
    return CarStateMsg(header=header, x=state.x, y=state.y, yaw=state.yaw, steering_angle=state.steering_angle,
                       vx=state.vx, vy=state.vy, yaw_rate=state.yaw_rate, steering_rate=state.steering_rate)


def observation_msg(observation: np.ndarray, header: Header, episode: int, step: int) -> Observation:
    values = [float(v) for v in observation]
    return Observation(header=header, episode=episode, step=step, distance_to_goal=values[0],
                       heading_error=values[1], steering_angle=values[2], vx=values[3], vy=values[4],
                       yaw_rate=values[5], steering_rate=values[6])


def odometry_msg(state: CarState, header: Header, child_frame: str) -> Odometry:
    """Ground-truth odometry: planar pose in ``odom``, twist in the car's frame (REP 105)."""
    odometry = Odometry(header=header, child_frame_id=child_frame)
    odometry.pose.pose.position.x = state.x
    odometry.pose.pose.position.y = state.y
    odometry.pose.pose.orientation.z = math.sin(0.5 * state.yaw)
    odometry.pose.pose.orientation.w = math.cos(0.5 * state.yaw)
    odometry.twist.twist.linear.x = state.forward_speed
    odometry.twist.twist.linear.y = state.lateral_speed
    odometry.twist.twist.angular.z = state.yaw_rate
    return odometry


#: The CarCommand.source values a command may carry (SOURCE_UNKNOWN .. SOURCE_EXTERNAL).
COMMAND_SOURCES = frozenset((CarCommand.SOURCE_UNKNOWN, CarCommand.SOURCE_RL, CarCommand.SOURCE_TO,
                             CarCommand.SOURCE_FALLBACK, CarCommand.SOURCE_EXTERNAL))


def transform_msg(odometry: Odometry) -> TFMessage:
    """The odometry's pose as the transform ``header.frame_id`` -> ``child_frame_id`` (REP 105: odom -> base_link)."""
    transform = TransformStamped(header=odometry.header, child_frame_id=odometry.child_frame_id)
    position, orientation = odometry.pose.pose.position, odometry.pose.pose.orientation
    transform.transform.translation.x, transform.transform.translation.y = position.x, position.y
    transform.transform.rotation.z, transform.transform.rotation.w = orientation.z, orientation.w
    return TFMessage(transforms=[transform])


def goal_msg(goal: np.ndarray, header: Header) -> PointStamped:
    point = PointStamped(header=header)
    point.point.x, point.point.y = float(goal[0]), float(goal[1])
    return point


class SimNode(Node):
    """Owns one :class:`CarFlagRunEnv` and maps its API onto topics and services."""

    def __init__(self, node_name: str = 'sim', **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        config = declare_config(self, SimNodeConfig, on_change=self._on_config_change)
        self.real_time: bool = config.real_time
        self.odom_frame: str = config.odom_frame
        self.base_frame: str = config.base_frame
        self.executor_kind, self.executor_name = config.executor, ''   # the one used: set by main()
        self.watchdog_timeout_s: float = config.watchdog_timeout_s
        self.auto_reset: bool = config.auto_reset
        self.max_candidates: int = config.max_candidates
        self.commands_dropped = 0  # real-time cmd messages that failed validation
        # Rejected requests and dropped commands: one short line per period whatever their size and rate.
        self._rejections = RejectionLog(self.get_logger().warning)

        self._env_lock = threading.Lock()
        self._closing = False
        try:
            env_config = declare_config(self, CarFlagRunConfig, prefix='env.', description_prefix='CarFlagRun: ',
                                        build=CarFlagRunConfig.from_dict)
        except ValueError as error:
            raise ValueError(f'invalid env.* parameters: {error}') from error
        self.env = CarFlagRunEnv(env_config)
        self.control_period = env_config.control_dt

        # One exclusive group: services, timer and command callbacks never touch the env concurrently,
        # even under a MultiThreadedExecutor.
        self._group = MutuallyExclusiveCallbackGroup()
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.odom_pub = self.create_publisher(Odometry, 'odom', 10)
        # tf2's own QoS for /tf (reliable, volatile, depth 100), so every tf listener matches.
        self.tf_pub = self.create_publisher(TFMessage, 'tf',
                                            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.goal_pub = self.create_publisher(PointStamped, 'goal', latched)
        self.observation_pub = self.create_publisher(Observation, 'observation', 10)
        self.state_pub = self.create_publisher(CarStateMsg, 'car_state', 10)
        self.feedback_pub = self.create_publisher(StepFeedback, 'step_feedback', 10)
        self.clock_pub = None if self.real_time else self.create_publisher(Clock, '/clock', 10)
        # What a reset or step request publishes leaves after its answer (the caller waits on the answer only).
        self._after_answer = AfterAnswer(self, callback_group=self._group)

        # Requests the middleware keeps waiting while one is served (KEEP_LAST): beyond it the oldest is dropped.
        queue = QoSProfile(depth=config.service_queue_depth)
        self.create_service(Reset, 'reset', self._handle_reset, callback_group=self._group, qos_profile=queue)
        self.create_service(Step, 'step', self._handle_step, callback_group=self._group, qos_profile=queue)
        self.create_service(Simulate, 'simulate', self._handle_simulate, callback_group=self._group,
                            qos_profile=queue)

        self.episode = -1  # the start-up reset makes episode 0; the first requested episode is 1
        self.episode_return = 0.0
        self.control_steps_taken = 0  # over all episodes: simulated time never runs backwards at a reset
        self._latest_command: Optional[CarCommand] = None
        # Steady-clock seconds (time.monotonic) of its arrival: the node clock is the system (or simulated)
        # clock, which can jump, and a watchdog must measure elapsed time.
        self._latest_command_time: Optional[float] = None
        self._watchdog_tripped = False  # set when commands stopped after having flowed
        self._command_sub = None
        if self.real_time:
            self._command_sub = self.create_subscription(CarCommand, 'cmd', self._on_command, 10,
                                                         callback_group=self._group)
            self.timer = self.create_timer(self.control_period, self._on_timer, callback_group=self._group)

        self._reset(config.seed if config.seed >= 0 else None)
        self.get_logger().info(
            f'CarFlagRun ready ({"real-time 20 Hz" if self.real_time else "lock-step"} mode, '
            f'control period {self.control_period:.3f} s, goals in a {env_config.goal_region})')

    # ------------------------------------------------------------------ parameters
    def _on_config_change(self, config: SimNodeConfig, changed: frozenset[str]) -> None:
        """The runtime parameters, taken by the next step (the others are read-only)."""
        self.watchdog_timeout_s = config.watchdog_timeout_s
        self.auto_reset = config.auto_reset
        self.max_candidates = config.max_candidates

    # ------------------------------------------------------------------ stamps and publishing
    @property
    def sim_time(self) -> float:
        """Simulated seconds since the node started (an integer count of steps: no drift)."""
        return self.control_steps_taken * self.control_period

    def _now_stamp(self) -> TimeMsg:
        if self.real_time:
            return self.get_clock().now().to_msg()
        return _stamp(self.sim_time)

    def _header(self, frame: Optional[str] = None) -> Header:
        return Header(stamp=self._now_stamp(), frame_id=frame if frame is not None else self.odom_frame)

    def _state_messages(self, observation: np.ndarray) -> tuple[tuple[Observation, CarStateMsg, PointStamped],
                                                                Publications]:
        """The messages of the state just reached: (observation, car state, goal), and its publications: those
        whose topic someone hears."""
        header = self._header()
        state = self.env.car_state()
        observation_message = observation_msg(observation, header, self.episode, self.env.episode_step)
        state_message = car_state_msg(state, header)
        goal_message = goal_msg(self.env.goal, header)
        # Each publisher asked once, each message built only for a topic someone hears (coto_ros.publishing).
        publications = []
        odometry_heard, tf_heard = reaches_anyone(self.odom_pub), reaches_anyone(self.tf_pub)
        if odometry_heard or tf_heard:
            odometry = odometry_msg(state, header, self.base_frame)
            if odometry_heard:
                publications.append((self.odom_pub, odometry))
            if tf_heard:
                publications.append((self.tf_pub, transform_msg(odometry)))
        publications += [(publisher, message) for publisher, message in (
            (self.state_pub, state_message), (self.observation_pub, observation_message),
            (self.goal_pub, goal_message)) if reaches_anyone(publisher)]
        if self.clock_pub is not None and reaches_anyone(self.clock_pub):
            publications.append((self.clock_pub, Clock(clock=header.stamp)))
        return (observation_message, state_message, goal_message), publications

    def _publish(self, publications: Publications, after_answer: bool) -> None:
        """Publish in order: now, or (a service's work) once its answer has been sent (coto_ros.after_answer:
        in lock-step the caller's next request waits on the answer, not on these)."""

        def publish() -> None:
            for publisher, message in publications:
                publisher.publish(message)
        if after_answer:
            self._after_answer.defer(publish)
        else:
            publish()

    # ------------------------------------------------------------------ core operations
    def _command_action(self, command: CarCommand) -> np.ndarray:
        """The action of ``command``, validated (raises ValueError): finite numbers, clipped or rejected per
        ``env.action_out_of_range``, and a header frame that is empty or ``base_frame`` (v and delta are
        quantities of the car's own frame; a command stamped in another frame was meant for something else)."""
        frame = command.header.frame_id
        if len(frame) > MAX_FRAME_ID_LENGTH:       # first: a 16 MB string is never compared, echoed or logged
            raise ValueError(f'command frame_id is {len(frame)} characters, more than {MAX_FRAME_ID_LENGTH}')
        if frame and frame != self.base_frame:
            raise ValueError(f'command frame {quote(frame)} is not {self.base_frame!r} (velocity and steering are '
                             'body-frame quantities)')
        if command.source not in COMMAND_SOURCES:
            raise ValueError(f'command source {command.source} is not one of CarCommand.SOURCE_* '
                             f'({min(COMMAND_SOURCES)}-{max(COMMAND_SOURCES)})')
        return self.env.validate_action([command.velocity, command.steering_angle])

    def _reset(self, seed: Optional[int], after_answer: bool = False):
        """Start an episode; its state is published now, or after the answer of the service that asked."""
        observation, _ = self.env.reset(seed=seed)
        self.episode += 1
        self.episode_return = 0.0
        messages, publications = self._state_messages(observation)
        self._publish(publications, after_answer)
        return messages

    def _step(self, command: CarCommand, after_answer: bool = False
              ) -> tuple[StepFeedback, tuple[Observation, CarStateMsg, PointStamped]]:
        """Execute one control step (raises ValueError / RuntimeError from the core on bad input); its state and
        feedback are published now, or after the answer of the service that asked."""
        action = self._command_action(command)
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.control_steps_taken += 1
        self.episode_return += reward
        messages, publications = self._state_messages(observation)
        executed = CarCommand(header=command.header, velocity=float(action[0]), steering_angle=float(action[1]),
                              source=command.source)
        feedback = StepFeedback(header=messages[0].header, episode=self.episode, step=info['step'],
                                reward=float(reward), episode_return=float(self.episode_return),
                                goals_reached=info['goals_reached'], goal_reached=bool(info['goal_reached']),
                                terminated=bool(terminated), truncated=bool(truncated), command=executed)
        if reaches_anyone(self.feedback_pub):
            publications.append((self.feedback_pub, feedback))
        self._publish(publications, after_answer)
        return feedback, messages

    # ------------------------------------------------------------------ services
    def _guarded(self, response, operation: Callable[[], None], what: str):
        """Run ``operation`` filling ``response``; any failure becomes success=False, never a crash."""
        with self._env_lock:
            if self._closing:
                response.success = False
                response.message = f'{what} rejected: the sim node is shutting down'
                return response
            return self._run_guarded(response, operation, what)

    def _run_guarded(self, response, operation: Callable[[], None], what: str):
        try:
            operation()
            response.success = True
        except (ValueError, RuntimeError) as error:
            response.success = False
            response.message = shorten(f'{what} rejected: {error}')
            self._rejections(response.message)
        except Exception as error:  # noqa: BLE001 - a request must never kill the simulator
            response.success = False
            response.message = f'{what} failed: {type(error).__name__}: {error}'
            self.get_logger().error(response.message)
        return response

    def _handle_reset(self, request: Reset.Request, response: Reset.Response) -> Reset.Response:
        def operation():
            observation, state, goal = self._reset(request.seed if request.seed >= 0 else None, after_answer=True)
            response.observation, response.state, response.goal = observation, state, goal
            response.message = f'episode {self.episode} started' + (
                f' with seed {request.seed}' if request.seed >= 0 else ' (unseeded)')
        return self._guarded(response, operation, 'reset')

    def _handle_step(self, request: Step.Request, response: Step.Response) -> Step.Response:
        def operation():
            if self.real_time:
                raise RuntimeError('the step service is served in lock-step mode only (real_time is true); '
                                   'publish on cmd instead')
            feedback, (observation, state, goal) = self._step(request.command, after_answer=True)
            response.feedback, response.observation, response.state, response.goal = feedback, observation, state, goal
        return self._guarded(response, operation, 'step')

    def _handle_simulate(self, request: Simulate.Request, response: Simulate.Response) -> Simulate.Response:
        def operation():
            if len(request.candidates) > self.max_candidates:
                raise ValueError(f'{len(request.candidates)} candidates, more than max_candidates='
                                 f'{self.max_candidates}')
            actions = [self._command_action(c) for c in request.candidates]
            outcomes = self.env.simulate(actions)
            response.episode = self.episode
            response.step = self.env.episode_step
            header = Header(stamp=_stamp((self.control_steps_taken + 1) * self.control_period) if not self.real_time
                            else self._now_stamp(), frame_id=self.odom_frame)
            response.outcomes = [self._outcome_msg(outcome, header) for outcome in outcomes]
        return self._guarded(response, operation, 'simulate')

    def _outcome_msg(self, outcome: ShadowOutcome, header: Header) -> SimulatedOutcome:
        return SimulatedOutcome(reward=outcome.reward, goal_reached=outcome.goal_reached,
                                observation=observation_msg(outcome.observation, header, self.episode,
                                                            self.env.episode_step + 1),
                                state=car_state_msg(outcome.state, header))

    # ------------------------------------------------------------------ real-time mode
    def _on_command(self, command: CarCommand) -> None:
        # Validated on arrival: a malformed command is dropped (the previous one stays in force until the
        # watchdog) and never counts as a sign of life of the commander.
        try:
            self._command_action(command)
        except ValueError as error:
            self.commands_dropped += 1
            self._rejections(f'cmd dropped ({self.commands_dropped} so far): {error}')
            return
        self._latest_command = command
        self._latest_command_time = time.monotonic()

    def _take_delivered_commands(self) -> None:
        """Handle every ``cmd`` message the middleware has delivered and the executor has not dispatched yet.

        The timer and the subscription share one exclusive callback group, and rclpy's executors dispatch a
        ready timer before a ready subscription. So when this process was starved for a while (its timer is
        then overdue when commands are queued too), or when steps run back to back under a multi-threaded
        executor (the group is never free when the subscription is polled), the tick would judge the
        commander's silence by the last command *dispatched* while newer ones wait in the queue, and brake a
        car whose commander is alive. Taking them here (the executor's own take, under the same group) makes
        the watchdog see everything that has arrived.
        """
        subscription = self._command_sub
        with subscription.handle:
            while True:
                taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
                if taken is None:
                    return
                self._on_command(taken[0])

    def _on_timer(self) -> None:
        with self._env_lock:
            if not self._closing:
                self._real_time_step()

    def _real_time_step(self) -> None:
        if not self.env.episode_active:
            return  # truncated with auto_reset off: the car stays where it stopped until a reset request
        self._take_delivered_commands()
        # Judged at the tick: the brake comes at the first tick after watchdog_timeout_s of silence.
        fresh = (self._latest_command is not None and self._latest_command_time is not None
                 and time.monotonic() - self._latest_command_time <= self.watchdog_timeout_s)
        if fresh:
            command = self._latest_command
            if self._watchdog_tripped:
                self.get_logger().info('cmd is back: watchdog released')
            self._watchdog_tripped = False
        else:
            # Brake; hold the last steering angle (snapping the wheels straight would be a new command).
            held_steering = self._latest_command.steering_angle if self._latest_command is not None else 0.0
            command = CarCommand(header=Header(stamp=self._now_stamp(), frame_id=self.base_frame), velocity=0.0,
                                 steering_angle=held_steering, source=CarCommand.SOURCE_FALLBACK)
            if not self._watchdog_tripped and self._latest_command is not None:
                self.get_logger().warning(f'no cmd for {self.watchdog_timeout_s:.2f} s: braking')
                self._watchdog_tripped = True
        try:
            feedback, _ = self._step(command)
        except (ValueError, RuntimeError) as error:
            # A bad command (e.g. NaN) must not stop the car's clock: brake this period instead.
            self.get_logger().warning(f'cmd rejected ({error}); braking', throttle_duration_sec=1.0)
            self._latest_command = None
            feedback, _ = self._step(CarCommand(velocity=0.0, steering_angle=0.0, source=CarCommand.SOURCE_FALLBACK))
        if feedback.truncated and self.auto_reset:
            self._reset(None)

    def destroy_node(self) -> None:
        # Under a multi-threaded executor a callback may still be running: let it finish, refuse the
        # rest, and only then close the physics client.
        with self._env_lock:
            self._closing = True
            # What was answered is published too: a step answered just before the shutdown keeps its odometry,
            # tf and feedback in the log.
            self._after_answer.finish()
        super().destroy_node()
        with self._env_lock:
            self.env.close()


def main(args: Optional[list[str]] = None) -> int:
    return run_node('sim', SimNode, args=args, make_executor=node_executor)


if __name__ == '__main__':
    sys.exit(main())

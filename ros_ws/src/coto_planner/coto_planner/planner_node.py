"""ROS 2 node ``planner``: serves ``plan`` (coto_interfaces/srv/Plan) and publishes ``planned_path``.

    ros2 run coto_planner planner --ros-args \
        --params-file $(ros2 pkg prefix coto_planner)/share/coto_planner/config/planner.yaml

* service ``plan``: car state + goal (+ cold_start) -> the command for this control step (source TO, the
  same plan -> command mapping as the in-process TO controller), the planned command of every stage
  (``planned_velocities`` [m/s] and ``planned_steering_angles`` [rad], stage k at index k, index 0 is
  ``command``'s: a caller whose next answer is late executes stage 1, then stage 2, ...; two float64 arrays,
  which cost a small fraction of N CarCommand messages to build, send and read), the planned path (nav_msgs/Path in
  ``frame_id``, one pose per stage, stamped state time + k*dt), cost, solve time [s], solver success,
  degraded flag, time-to-goal upper bound [s], iterations and solver status.
  A malformed request (NaN/inf in the state or goal, a state in another frame) gets ``success=false`` and
  a message saying what was wrong; the node keeps serving.
* topic ``planned_path`` (nav_msgs/Path): every plan, for viewers (RViz/Foxglove). Published after the
  answer is sent (a one-shot timer of the node's executor), never before it: a caller's control step waits
  on the answer, and building, converting and sending a path of N + 1 poses costs more than the
  answer without it. Only while someone subscribes (the topic is volatile: a path published to nobody is
  lost anyway), so a graph nobody watches or records builds no paths.
* parameters: every :class:`~coto_planner.config.PlannerConfig` field (N = ``horizon_steps``, dt =
  ``step_s``, weights, ``solver``, ``time_budget_s``, ``solve_timeout_s``, ...) declared with its description
  and range, plus ``frame_id`` and ``service_queue_depth``. Loadable from ``config/planner.yaml``; changing
  a PlannerConfig field at run time rebuilds the optimizer (a new worker process, about a second) or is
  rejected with the reason if the combination is invalid.

Hostile input. Every plan has a hard bound: the optimizer runs in a worker process
(:class:`~coto_planner.solver_worker.BoundedPlanner`) that is killed and replaced when a solve runs past
``max(solve_timeout_s, time_budget_s)``; that request is answered with the previous plan shifted (degraded)
and the next one is served, and a node asked to stop (SIGINT, SIGTERM) stops mid-solve within a poll of
``solver_worker.POLL_S``. Requests that cost solver CPU for nothing are limited: once ``failed_solve_limit``
solves within ``failed_solve_window_s`` were abandoned at the hard bound, requests are answered at once with the previous
plan shifted (``degraded``, ``status`` "solver paused: ..."), without solving, until the window holds fewer
(:mod:`coto_planner.admission`; a global limit: rclpy does not tell a callback which client asked). Every
request field is validated, before any solver work and without counting towards that limit, or ignored by
design:

* ``state.header.frame_id``: at most ``MAX_FRAME_ID_LENGTH`` characters (checked first, before the string
  is compared, stored or logged), then empty or ``frame_id``. An embedded NUL cannot be seen here: rclpy
  ends a string at its first NUL when it serialises it (so a client's ``'odom\x00evil'`` is sent as
  ``'odom'``) and again when it deserialises one, so the node only ever receives the part before it.
* ``state.header.stamp``: any value. The path's pose k is stamped stamp + k*dt in 64-bit arithmetic,
  saturated to builtin_interfaces/Time's range (sec is int32). The path is in the state's time, a zero
  stamp included (the lock-step sim's time starts at 0: its first state is stamped 0, not "unstamped").
* ``state.x, y, yaw, steering_angle, vx, vy, yaw_rate, steering_rate``: finite; the pose and goal within
  the optimizer's plannable range. yaw_rate and steering_rate are not used by the planning model.
* ``goal.x, goal.y``: finite, plannable; ``goal.z``: finite, otherwise ignored (the goal is a point on the
  ground plane).
* ``cold_start``: any.

A rejection is answered with a one-line message and logged as a warning, at most one line per
``REJECTION_LOG_PERIOD_S`` (with the count of those not logged) and at most ``MAX_LOG_CHARS`` characters;
strings from the request appear in messages cut to ``QUOTE_CHARS`` characters, so no input is echoed
at its own size. Requests arriving while ``service_queue_depth`` are already waiting are dropped by the
middleware without an answer (the client sees its own timeout).

Memory: the node keeps nothing per request (the previous plan and at most ``failed_solve_limit`` timestamps);
a replaced worker leaves no descriptor, thread or child behind. Requests carrying megabytes (a 1 MiB frame id)
raise the process's RSS once, by about what was in flight at once (buffers below rclpy, reused afterwards),
and no further.

All the work is in the rclpy-free core (:mod:`coto_planner.trajectory_optimizer`,
:mod:`coto_planner.to_controller`, :mod:`coto_planner.solver_worker`); this module maps messages and
parameters onto it.
"""

from __future__ import annotations

import array
import math
import time
from dataclasses import dataclass
import sys
from typing import Any, Callable, Optional

import numpy as np
from builtin_interfaces.msg import Time
from coto_interfaces.msg import CarCommand
from coto_interfaces.srv import Plan, PlanValues
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos import QoSProfile
from coto_ros.after_answer import AfterAnswer
from coto_config.options import check_options, option
from coto_ros.executors import executor_option, node_executor
from coto_ros.node_main import run_node
from coto_ros.parameters import declare_config
from coto_ros.publishing import reaches_anyone
from coto_ros.rejection_log import (MAX_FRAME_ID_LENGTH, MAX_LOG_CHARS, QUOTE_CHARS,  # noqa: F401
                                    REJECTION_LOG_PERIOD_S, RejectionLog, quote, shorten)

from coto_planner.config import PlannerConfig
from coto_planner.solver_worker import BoundedPlanner
from coto_planner.to_controller import plan_to_actions
from coto_planner.trajectory_optimizer import PlanResult

#: CarState fields that must be finite for a request to be planned.
_STATE_FIELDS = ('x', 'y', 'yaw', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')
#: The most end states one plan_values request may ask about (the two candidates; one solve each).
MAX_VALUE_STATES = 4
#: PlannerConfig fields a running planner takes without a new solver (BoundedPlanner.set_failure_limit).
_LIMIT_FIELDS = ('failed_solve_limit', 'failed_solve_window_s')
#: builtin_interfaces/Time: sec is int32, nanosec < 1e9.
_STAMP_MIN_NS = -(2 ** 31) * 1_000_000_000
_STAMP_MAX_NS = (2 ** 31 - 1) * 1_000_000_000 + 999_999_999


@dataclass(frozen=True)
class PlannerNodeConfig:
    """The planner node's own parameters, beside every :class:`~coto_planner.config.PlannerConfig` field."""

    frame_id: str = option('odom', f'fixed frame of states, goals and planned paths (REP 105: odom); at most '
                                   f'{MAX_FRAME_ID_LENGTH} characters', runtime=True)
    service_queue_depth: int = option(
        10, 'plan requests the middleware keeps waiting while one is served (KEEP_LAST): beyond it the oldest '
            'waiting request is dropped without an answer', low=1, high=10000)
    executor: str = executor_option('single')   # the launcher's lock-step graphs: events

    def __post_init__(self) -> None:
        check_options(self)
        if not self.frame_id or len(self.frame_id) > MAX_FRAME_ID_LENGTH:
            raise ValueError(f'frame_id must be 1 to {MAX_FRAME_ID_LENGTH} characters, got {quote(self.frame_id)}')


def _yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def _add_seconds(stamp: Time, seconds: float) -> Time:
    """``stamp + seconds`` in Python integers (no int32 overflow), saturated to the range of Time."""
    nanoseconds = stamp.sec * 1_000_000_000 + stamp.nanosec + round(seconds * 1e9)
    nanoseconds = min(max(nanoseconds, _STAMP_MIN_NS), _STAMP_MAX_NS)
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class PlannerNode(Node):
    """The plan service around one :class:`~coto_planner.to_controller.TOController`."""

    def __init__(self, node_name: str = 'planner', **node_options: Any) -> None:
        super().__init__(node_name, **node_options)
        # The node's own parameters first: a bad frame is refused before a solver is built.
        node_config = declare_config(self, PlannerNodeConfig, on_change=self._on_node_config_change)
        self._frame_id = node_config.frame_id
        self.executor_kind, self.executor_name = node_config.executor, ''   # the one used: set by main()
        try:
            config = declare_config(self, PlannerConfig, on_change=self._on_planner_config_change)
        except ValueError as error:
            # Each parameter passed its range check at declaration; this is a cross-field error.
            raise ValueError(f'planner parameters are inconsistent: {error}') from error
        try:
            self._planner = BoundedPlanner(config)
        except RuntimeError as error:   # the worker could not build this configuration's NLP
            raise ValueError(f'planner cannot start its solver: {error}') from error
        self._rejections = RejectionLog(self.get_logger().warning)
        self._path_publisher = self.create_publisher(Path, 'planned_path', QoSProfile(depth=10))
        # Each plan's path is published once its answer has been sent (coto_ros.after_answer).
        self._after_answer = AfterAnswer(self)
        depth = node_config.service_queue_depth
        self._service = self.create_service(Plan, 'plan', self._on_plan, qos_profile=QoSProfile(depth=depth))
        # The look-ahead comparison's question (coto_arbiter.comparisons): the value of a plan from each candidate's
        # end state; the plans are kept, and a following plan request from one of these states takes its own.
        self._values_service = self.create_service(PlanValues, 'plan_values', self._on_plan_values,
                                                   qos_profile=QoSProfile(depth=depth))
        self.get_logger().info(
            f'planner ready: solver {config.solver}, N={config.horizon_steps}, dt={config.step_s} s, '
            f'time budget {config.time_budget_s * 1e3:.1f} ms, hard bound {self._planner.bound_s:g} s, '
            f'failure limit {config.failed_solve_limit} per {config.failed_solve_window_s:g} s, '
            f'frame {self._frame_id}, queue {depth}')

    @property
    def config(self) -> PlannerConfig:
        return self._planner.config

    @property
    def restarts(self) -> int:
        """Solver workers abandoned (past the hard bound) and replaced so far."""
        return self._planner.restarts

    @property
    def paused_answers(self) -> int:
        """Plan requests answered without solving because of the failure limit so far."""
        return self._planner.paused_answers

    @property
    def rejected(self) -> int:
        """Plan requests refused so far."""
        return self._rejections.total

    # ------------------------------------------------------------------ parameters
    def _on_node_config_change(self, config: PlannerNodeConfig, changed: frozenset[str]) -> None:
        self._frame_id = config.frame_id

    def _on_planner_config_change(self, config: PlannerConfig, changed: frozenset[str]) -> None:
        """Apply a validated PlannerConfig change: the failure limit in place, anything else by a new solver
        (built before the old one is dropped, so a configuration it cannot build is refused, ValueError)."""
        if changed <= set(_LIMIT_FIELDS):   # no new solver needed
            self._planner.set_failure_limit(config)
            self.get_logger().info(f'failure limit changed: {sorted(changed)}')
            return
        try:
            planner = BoundedPlanner(config)  # builds the solver; the old one serves until this succeeds
        except (ValueError, RuntimeError) as error:
            raise ValueError(str(error)) from error
        old, self._planner = self._planner, planner
        old.close()
        self.get_logger().info(f'planner rebuilt after parameter change: {sorted(changed)}')

    # ------------------------------------------------------------------ service
    def _reject(self, response: Plan.Response, message: str) -> Plan.Response:
        message = shorten(message)
        self._rejections(f'plan request rejected: {message}')
        response.success = False
        response.message = message
        return response

    def _refusal(self, state, goal_point) -> str:
        """Why a request's state or goal cannot be planned for ('' when it can)."""
        frame = state.header.frame_id
        if len(frame) > MAX_FRAME_ID_LENGTH:
            return f'state frame_id is {len(frame)} characters, more than {MAX_FRAME_ID_LENGTH}'
        bad = [name for name in _STATE_FIELDS if not math.isfinite(getattr(state, name))]
        if bad:
            return f'state has non-finite {", ".join(bad)}'
        if not (math.isfinite(goal_point.x) and math.isfinite(goal_point.y) and math.isfinite(goal_point.z)):
            return f'goal must be finite, got ({goal_point.x}, {goal_point.y}, {goal_point.z})'
        if frame and frame != self._frame_id:
            return f'state is in frame {quote(frame)}, the planner plans in {quote(self._frame_id)}'
        return ''

    def _on_plan_values(self, request: PlanValues.Request, response: PlanValues.Response) -> PlanValues.Response:
        states, reached = list(request.states), list(request.reached)
        if not states or len(states) > MAX_VALUE_STATES or len(reached) != len(states):
            return self._reject(response, f'plan_values needs 1 to {MAX_VALUE_STATES} states and one reached flag '
                                          f'each, got {len(states)} states and {len(reached)} flags')
        for index, state in enumerate(states):
            problem = self._refusal(state, request.goal)
            if problem:
                return self._reject(response, f'states[{index}]: {problem}')
        started = time.perf_counter()
        try:
            values, why = self._planner.plan_values(states, reached, np.array([request.goal.x, request.goal.y]),
                                                    should_stop=lambda: not self.context.ok())
        except ValueError as error:
            return self._reject(response, str(error))
        except RuntimeError as error:     # a fault of the optimizer, not of the request: say so, serve on
            self.get_logger().error(shorten(f'plan_values failed: {error}'),
                                    throttle_duration_sec=REJECTION_LOG_PERIOD_S)
            response.success, response.message = False, shorten(f'planner error: {error}')
            return response
        response.success = True
        response.message = shorten(why)
        response.values = [float(value) for value in values]
        response.solve_time = time.perf_counter() - started
        return response

    def _on_plan(self, request: Plan.Request, response: Plan.Response) -> Plan.Response:
        state = request.state
        problem = self._refusal(state, request.goal)
        if problem:
            return self._reject(response, problem)
        goal_point = request.goal
        goal = np.array([goal_point.x, goal_point.y])
        planner = self._planner
        try:
            plan = planner.plan(state, goal, cold_start=request.cold_start, should_stop=lambda: not self.context.ok())
        except ValueError as error:
            return self._reject(response, str(error))
        except RuntimeError as error:     # a fault of the optimizer, not of the request: say so, serve on
            self.get_logger().error(shorten(f'plan failed: {error}'), throttle_duration_sec=REJECTION_LOG_PERIOD_S)
            response.success = False
            response.message = shorten(f'planner error: {error}')
            return response
        if not self.context.ok():     # stopped mid-solve: nothing can be published or answered any more
            response.success, response.message = False, 'the planner is shutting down'
            return response
        if plan.abandoned:
            self.get_logger().warning(shorten(f'plan: {plan.status}'), throttle_duration_sec=REJECTION_LOG_PERIOD_S)
        actions = plan_to_actions(plan, state.steering_angle, planner.config)

        # Normalised (a nanosec field of 1e9 or more carries into sec) and saturated like the poses' stamps.
        stamp = _add_seconds(state.header.stamp, 0.0)
        response.success = True
        response.message = '' if not plan.degraded else plan.status
        response.planned_velocities = array.array('d', np.ascontiguousarray(actions[:, 0]).tobytes())
        response.planned_steering_angles = array.array('d', np.ascontiguousarray(actions[:, 1]).tobytes())
        response.command = self._command(stamp, actions[0, 0], actions[0, 1])
        if not request.omit_path:
            response.path = self._path_message(plan, stamp)
        response.cost = float(plan.cost)
        response.solve_time = float(plan.solve_time_s)
        response.solver_success = bool(plan.success)
        response.degraded = bool(plan.degraded)
        response.time_to_goal = float(plan.time_to_goal_s)
        response.iterations = max(int(plan.iterations), 0)
        response.status = plan.status
        if reaches_anyone(self._path_publisher):     # else nobody would get it (coto_ros.publishing)
            self._after_answer.defer(self._path_publication(plan, stamp, None if request.omit_path else response.path))
        return response

    def _path_publication(self, plan: PlanResult, stamp: Time, path: Optional[Path]) -> Callable[[], None]:
        """Publishing ``plan``'s path: the one its answer carries, else built then."""
        return lambda: self._path_publisher.publish(path if path is not None else self._path_message(plan, stamp))

    @staticmethod
    def _command(stamp: Time, velocity: float, steering: float) -> CarCommand:
        command = CarCommand()
        command.header.stamp = stamp
        command.header.frame_id = 'base_link'
        command.velocity = float(velocity)
        command.steering_angle = float(steering)
        command.source = CarCommand.SOURCE_TO
        return command

    def _path_message(self, plan: PlanResult, stamp: Time) -> Path:
        path = Path()
        path.header.stamp = stamp
        path.header.frame_id = self._frame_id
        for k, (x, y, yaw, _) in enumerate(plan.states):
            pose = PoseStamped()
            pose.header.frame_id = self._frame_id
            pose.header.stamp = _add_seconds(stamp, k * plan.step_s)
            pose.pose.position.x = float(x)
            pose.pose.position.y = float(y)
            qx, qy, qz, qw = _yaw_quaternion(float(yaw))
            pose.pose.orientation.x, pose.pose.orientation.y = qx, qy
            pose.pose.orientation.z, pose.pose.orientation.w = qz, qw
            path.poses.append(pose)
        return path


    def destroy_node(self) -> None:
        self._after_answer.finish()  # the paths of plans already answered
        self._planner.close()
        super().destroy_node()


def main(args: Optional[list[str]] = None) -> int:
    return run_node('planner', PlannerNode, args=args, make_executor=node_executor)


if __name__ == '__main__':
    sys.exit(main())

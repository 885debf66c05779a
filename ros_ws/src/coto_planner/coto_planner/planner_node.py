"""ROS 2 node ``planner``: serves ``plan`` (coto_interfaces/srv/Plan) and publishes ``planned_path``.

    ros2 run coto_planner planner --ros-args \
        --params-file $(ros2 pkg prefix coto_planner)/share/coto_planner/config/planner.yaml

* service ``plan``: car state + goal (+ cold_start) -> the command for this control step (source TO, the
  same plan -> command mapping as the in-process TO controller), the planned command of every stage
  (``commands``, ``commands[0] == command``: a caller whose next answer is late executes ``commands[1]``,
  then ``commands[2]``, ...), the planned path (nav_msgs/Path in
  ``frame_id``, one pose per stage, stamped state time + k*dt), cost, solve time [s], solver success,
  degraded flag, time-to-goal upper bound [s], iterations and solver status.
  A malformed request (NaN/inf in the state or goal, a state in another frame) gets ``success=false`` and
  a message saying what was wrong; the node keeps serving.
* topic ``planned_path`` (nav_msgs/Path): every plan, for viewers (RViz/Foxglove).
* parameters: every :class:`~coto_planner.config.PlannerConfig` field (N = ``horizon_steps``, dt =
  ``step_s``, weights, ``solver``, ``time_budget_s``, ...) declared with its description and range, plus
  ``frame_id``. Loadable from ``config/planner.yaml``; changing one at run time rebuilds the optimizer
  (tens of milliseconds) or is rejected with the reason if the combination is invalid.

All the work is in the rclpy-free core (:mod:`coto_planner.trajectory_optimizer`,
:mod:`coto_planner.to_controller`); this module maps messages and parameters onto it.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any, Optional

import numpy as np
from builtin_interfaces.msg import Time
from coto_interfaces.msg import CarCommand
from coto_interfaces.srv import Plan
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile
from coto_sim.node_main import run_node

from coto_planner.config import PlannerConfig, option_specs
from coto_planner.to_controller import TOController, plan_to_actions
from coto_planner.trajectory_optimizer import PlanResult

#: CarState fields that must be finite for a request to be planned.
_STATE_FIELDS = ('x', 'y', 'yaw', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')


def _descriptor(spec: dataclasses.Field) -> ParameterDescriptor:
    """The ROS parameter descriptor of a PlannerConfig field: description, type and range."""
    default = spec.default
    descriptor = ParameterDescriptor(name=spec.name, description=spec.metadata['description'])
    low, high = spec.metadata['range']
    if isinstance(default, bool):
        descriptor.type = ParameterType.PARAMETER_BOOL
    elif isinstance(default, int):
        descriptor.type = ParameterType.PARAMETER_INTEGER
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
    elif isinstance(default, float):
        descriptor.type = ParameterType.PARAMETER_DOUBLE
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    else:
        descriptor.type = ParameterType.PARAMETER_STRING
        if spec.metadata['choices'] is not None:
            descriptor.additional_constraints = 'one of: ' + ', '.join(spec.metadata['choices'])
    return descriptor


def _yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def _add_seconds(stamp: Time, seconds: float) -> Time:
    nanoseconds = stamp.sec * 1_000_000_000 + stamp.nanosec + round(seconds * 1e9)
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class PlannerNode(Node):
    """The plan service around one :class:`~coto_planner.to_controller.TOController`."""

    def __init__(self, node_name: str = 'planner', **node_options: Any) -> None:
        super().__init__(node_name, **node_options)
        self._specs = {spec.name: spec for spec in option_specs()}
        for spec in self._specs.values():
            self.declare_parameter(spec.name, spec.default, _descriptor(spec))
        self.declare_parameter('frame_id', 'odom', ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING,
            description='fixed frame of states, goals and planned paths (REP 105: odom)'))
        self._frame_id = self.get_parameter('frame_id').value
        try:
            config = PlannerConfig.from_dict({name: self.get_parameter(name).value for name in self._specs})
        except ValueError as error:
            # Each parameter passed its range check at declaration; this is a cross-field error.
            raise ValueError(f'planner parameters are inconsistent: {error}') from error
        self._controller = TOController(config)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._path_publisher = self.create_publisher(Path, 'planned_path', QoSProfile(depth=10))
        self._service = self.create_service(Plan, 'plan', self._on_plan)
        self.get_logger().info(
            f'planner ready: solver {config.solver}, N={config.horizon_steps}, dt={config.step_s} s, '
            f'time budget {config.time_budget_s * 1e3:.1f} ms, frame {self._frame_id}')

    @property
    def config(self) -> PlannerConfig:
        return self._controller.config

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, parameters: list) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in self._specs}
        frame = next((p.value for p in parameters if p.name == 'frame_id'), None)
        if frame is not None and not frame:
            return SetParametersResult(successful=False, reason='frame_id must not be empty')
        if changes:
            try:
                config = PlannerConfig.from_dict({**self.config.to_dict(), **changes})
                controller = TOController(config)  # builds the solver; the old one serves until this succeeds
            except (ValueError, RuntimeError) as error:
                return SetParametersResult(successful=False, reason=str(error))
            self._controller = controller
            self.get_logger().info(f'planner rebuilt after parameter change: {sorted(changes)}')
        if frame is not None:
            self._frame_id = frame
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ service
    def _reject(self, response: Plan.Response, message: str) -> Plan.Response:
        self.get_logger().warning(f'plan request rejected: {message}')
        response.success = False
        response.message = message
        return response

    def _on_plan(self, request: Plan.Request, response: Plan.Response) -> Plan.Response:
        state = request.state
        bad = [name for name in _STATE_FIELDS if not math.isfinite(getattr(state, name))]
        if bad:
            return self._reject(response, f'state has non-finite {", ".join(bad)}')
        if not (math.isfinite(request.goal.x) and math.isfinite(request.goal.y)):
            return self._reject(response, f'goal must be finite, got ({request.goal.x}, {request.goal.y})')
        if state.header.frame_id and state.header.frame_id != self._frame_id:
            return self._reject(response, f'state is in frame {state.header.frame_id!r}, the planner plans in '
                                          f'{self._frame_id!r}')
        goal = np.array([request.goal.x, request.goal.y])
        controller = self._controller
        try:
            if request.cold_start:
                controller.optimizer.reset()
            plan = controller.plan(state, goal)
        except ValueError as error:
            return self._reject(response, str(error))
        actions = plan_to_actions(plan, state.steering_angle, controller.config)

        now = self.get_clock().now().to_msg()
        stamp = state.header.stamp if (state.header.stamp.sec or state.header.stamp.nanosec) else now
        response.success = True
        response.message = '' if not plan.degraded else plan.status
        response.commands = [self._command(now, velocity, steering) for velocity, steering in actions]
        response.command = response.commands[0]
        response.path = self._path_message(plan, stamp)
        response.cost = float(plan.cost)
        response.solve_time = float(plan.solve_time_s)
        response.solver_success = bool(plan.success)
        response.degraded = bool(plan.degraded)
        response.time_to_goal = float(plan.time_to_goal_s)
        response.iterations = max(int(plan.iterations), 0)
        response.status = plan.status
        self._path_publisher.publish(response.path)
        return response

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


def main(args: Optional[list[str]] = None) -> int:
    return run_node('planner', PlannerNode, args=args)


if __name__ == '__main__':
    sys.exit(main())

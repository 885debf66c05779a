"""coto_planner: the trajectory optimizer of CoTO-PPO.

Core (no rclpy): :mod:`coto_planner.car_model`, :mod:`coto_planner.config`,
:mod:`coto_planner.trajectory_optimizer`, :mod:`coto_planner.time_to_goal`,
:mod:`coto_planner.to_controller`, :mod:`coto_planner.evaluation`, :mod:`coto_planner.solver_worker` (the
controller in a worker process, for a hard bound on every plan). ROS 2 node: :mod:`coto_planner.planner_node`.
"""

from coto_planner.config import PlannerConfig
from coto_planner.trajectory_optimizer import PlanResult, TrajectoryOptimizer

__all__ = ['PlannerConfig', 'PlanResult', 'TrajectoryOptimizer']

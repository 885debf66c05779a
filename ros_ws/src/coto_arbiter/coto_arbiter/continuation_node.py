"""ROS 2 node ``continuation``: the horizon comparison's world (:mod:`coto_arbiter.continuation`) as a service.

    ros2 run coto_arbiter continuation --ros-args -p policy_file:=results/ppo/policy.pt \\
        --params-file <the planner's params file> --params-file <the sim's params file>

* service ``continuation`` (coto_interfaces/srv/Continue): the episode's seed, every command executed since its
  reset, the two candidates, whether each reached the flag, the order they were simulated in, the goal, the
  replanning interval and the policy version that proposed the policy's candidate -> ``[V_TO, V_RL]`` and both
  continued paths. The node holds a CarFlagRun, a TO controller and the policy of its own, brought to the real
  episode's step by the request (exactly: same seed, same commands), so its answer is the in-process horizon
  comparison's, bit for bit.
* parameters: the planner's (every :class:`~coto_planner.config.PlannerConfig` field, as the planner node has them:
  give it the planner's params file) and the environment's (``env.*``, every CarFlagRunConfig field, as the sim
  has them: the sim's params file), ``policy_file`` (the learner's: the candidates' policy; its version is the
  file's), ``service_queue_depth``, ``executor``.

Bad input gets ``success=false`` and one line saying what was wrong (wrong lengths, non-finite numbers, more
commands than an episode has, a policy version this node does not hold, a goal that is not the episode's); the
node serves on. One request at a time: the world is one episode.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from rclpy.node import Node
from rclpy.qos import QoSProfile

from coto_interfaces.srv import Continue
from coto_config.options import check_options, option
from coto_ros.executors import executor_option, node_executor
from coto_ros.node_main import run_node
from coto_ros.parameters import declare_config
from coto_ros.rejection_log import RejectionLog, shorten

from coto_arbiter.arbitration import Source
from coto_arbiter.comparisons import ContinuationQuestion
from coto_arbiter.continuation import ContinuationWorld



@dataclass(frozen=True)
class ContinuationNodeConfig:
    """The continuation node's own parameters, beside the planner's and the environment's."""

    policy_file: str = option('', 'policy or checkpoint file whose policy continues the policy\'s candidates (the '
                                  'learner\'s policy_file); its version is the file\'s')
    service_queue_depth: int = option(
        2, 'continuation requests the middleware keeps waiting while one is served (KEEP_LAST): beyond it the '
           'oldest is dropped without an answer', low=1, high=1000)
    executor: str = executor_option('single')

    def __post_init__(self) -> None:
        check_options(self)


class ContinuationNode(Node):
    """Serves ``continuation`` from a world of its own (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('continuation', **kwargs)
        from coto_learner.checkpoint import read_archive, policy_from_archive
        from coto_planner.config import PlannerConfig
        from coto_sim.car_flag_run import CarFlagRunConfig

        self.config = config = declare_config(self, ContinuationNodeConfig)
        planner = declare_config(self, PlannerConfig, on_change=lambda changed, _names: self.world.set_planner(changed))
        env = declare_config(self, CarFlagRunConfig, prefix='env.', description_prefix='CarFlagRun: ')
        self.executor_kind, self.executor_name = config.executor, ''
        if not config.policy_file:
            raise ValueError('policy_file is required: the policy that proposes the candidates continues them')
        archive = read_archive(Path(config.policy_file))
        policy = policy_from_archive(archive, config.policy_file)
        self.world = ContinuationWorld(env, planner, policy, int(archive.get('policy_version', 0)))
        self._rejections = RejectionLog(self.get_logger().warning)
        self.answered = 0
        self._service = self.create_service(Continue, 'continuation', self._on_continue,
                                            qos_profile=QoSProfile(depth=config.service_queue_depth))
        self.get_logger().info(f'continuation ready: policy version {self.world.policy_version} of '
                               f'{config.policy_file}, TO horizon {planner.horizon_steps} x {planner.step_s} s')

    @property
    def rejected(self) -> int:
        return self._rejections.total

    def _reject(self, response: Continue.Response, message: str) -> Continue.Response:
        message = shorten(message)
        self._rejections(f'continuation request rejected: {message}')
        response.success, response.message = False, message
        return response

    def _on_continue(self, request: Continue.Request, response: Continue.Response) -> Continue.Response:
        problem = _refusal(request, self.world.env.config.episode_steps)
        if problem:
            return self._reject(response, problem)
        question = ContinuationQuestion(
            tuple((float(c.velocity), float(c.steering_angle)) for c in request.candidates),
            (bool(request.reached[0]), bool(request.reached[1])), tuple(Source(s) for s in request.order),
            (float(request.goal.x), float(request.goal.y)), int(request.replan_steps), int(request.policy_version))
        executed = [(float(c.velocity), float(c.steering_angle)) for c in request.executed]
        try:
            answer = self.world.answer(int(request.seed), executed, question)
        except ValueError as error:
            return self._reject(response, str(error))
        response.success = True
        response.message = '' if answer.to_matches else \
            "the TO's candidate is not this world's plan (a late or shifted plan): continued from this world's"
        response.values = list(answer.values)
        response.to_path_xy = list(answer.to_path_xy)
        response.rl_path_xy = list(answer.rl_path_xy)
        response.policy_version = answer.policy_version
        response.compute_time = answer.compute_time_s
        self.answered += 1
        return response

    def destroy_node(self) -> None:
        self.world.close()
        super().destroy_node()


def _refusal(request: Continue.Request, episode_steps: int) -> str:
    """Why a request cannot be answered ('' when it can): lengths, finiteness, sources, sizes (an episode has
    ``episode_steps`` steps: a history that long has no step left to decide)."""
    if len(request.candidates) != 2 or len(request.reached) != 2 or len(request.order) != 2:
        return (f'a continuation needs 2 candidates, 2 reached flags and 2 sources in order, got '
                f'{len(request.candidates)}, {len(request.reached)} and {len(request.order)}')
    if sorted(request.order) != sorted((int(Source.TO), int(Source.RL))):
        return f'order must name the TO ({int(Source.TO)}) and the policy ({int(Source.RL)}) once each, got ' \
               f'{list(request.order)}'
    if len(request.executed) >= episode_steps:
        return (f'{len(request.executed)} executed commands: an episode has {episode_steps} steps, the last '
                f'decided after {episode_steps - 1}')
    numbers = [request.goal.x, request.goal.y] + [value for command in [*request.candidates, *request.executed]
                                                  for value in (command.velocity, command.steering_angle)]
    if not all(math.isfinite(value) for value in numbers):
        return 'goal, candidates and executed commands must be finite'
    if request.seed < 0:
        return f'seed must be >= 0 (an episode to replay), got {request.seed}'
    if request.replan_steps < 1:
        return f'replan_steps must be >= 1, got {request.replan_steps}'
    return ''


def main(args: Optional[list[str]] = None) -> int:
    return run_node('continuation', ContinuationNode, args=args, make_executor=node_executor)


if __name__ == '__main__':
    sys.exit(main())

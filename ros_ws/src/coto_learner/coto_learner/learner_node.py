"""The ``learner`` node: serves the policy (``act``) and, in training mode, learns from executed transitions.

    ros2 run coto_learner learner --ros-args -p policy_file:=results/ppo/policy.pt
    ros2 run coto_learner learner --ros-args --params-file config/learner.yaml -p training:=true

Interface (relative names, see CONTRIBUTING.md):

* serves ``act`` (coto_interfaces/Act): observation (the 7 raw numbers), deterministic -> action (physical
  units), log-prob (of the unit-box action), value, policy_version. A malformed observation gets
  ``success=False`` and a message.
* subscribes ``transition`` (coto_interfaces/Transition, training mode): ``SOURCE_RL`` steps go to the PPO
  buffer, ``SOURCE_TO`` steps to the BC dataset, per ``stream_id`` (several arbiters can feed one learner).
  Every ``update_every`` transitions, one PPO + BC update runs in a background thread; ``act`` keeps being
  served meanwhile and the new weights are swapped in atomically.
* publishes ``learner_status`` (coto_interfaces/LearnerStatus, transient local): on every policy change and
  every ``status_period_s`` seconds; and ``diagnostics`` (diagnostic_msgs/DiagnosticArray, one status
  ``learner: input``) every ``status_period_s``: transitions received, rejected (invalid content), malformed
  (raw data that is no Transition, or larger than one can be: dropped unread), ignored (other sources),
  active and evicted streams, and (one consistent snapshot) buffers, updates, version, update running. WARN until ``REJECTION_LOG_PERIOD_S`` after the last one dropped.

Parameters are declared with descriptions and ranges (``ppo.*`` mirrors :class:`PPOConfig`) and load from
YAML (``config/learner.yaml``). The core is :class:`coto_learner.online.OnlineLearner`.

Hostile input. Transitions are taken as raw CDR: a message longer than ``max_transition_bytes()`` (every
string at its limit, every vector at the policy's size, and room to spare) is dropped before it is
deserialised, and the two strings at its head (``header.frame_id``, ``stream_id``) are read in place and
must be at most ``MAX_STRING_LENGTH`` (frame id) or ``MAX_STREAM_ID_LENGTH`` (stream id) characters
without a NUL; a NUL would otherwise be cut there by rclpy, making ``'a\x00evil'`` the stream ``'a'``.
Then deserialisation (a failure is counted as malformed, never raised) and the core's checks. Fields:
``header`` (stamp and frame id) and ``policy_version`` are not used; ``source`` other than RL and TO is
ignored (counted); ``episode`` and ``step`` are any uint32 (they only decide where stretches are cut).
Rejections are logged at most once per ``REJECTION_LOG_PERIOD_S`` with the count of those not logged,
each line at most ``MAX_LOG_CHARS`` characters, quoting request strings to ``QUOTE_CHARS``. Queue depths
are parameters (``transition_queue_depth``, ``service_queue_depth``): what arrives beyond them is dropped
by the middleware (KEEP_LAST), unanswered for ``act``.
"""

from __future__ import annotations

import math
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from coto_interfaces.msg import CarCommand, LearnerStatus, Transition
from coto_interfaces.srv import Act, SavePolicy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from coto_config.options import check_options, option
from coto_ros.executors import executor_option, node_executor
from coto_ros.node_main import run_node
from coto_ros.parameters import declare_config
from coto_ros.rejection_log import MAX_FRAME_ID_LENGTH, QUOTE_CHARS, REJECTION_LOG_PERIOD_S, RejectionLog, quote, shorten  # noqa: F401

from .checkpoint import CheckpointError, Checkpointer, read_archive, policy_from_archive
from .config import PPOConfig
from .online import DEFAULT_MAX_STREAMS, MAX_STREAM_ID_LENGTH, Compared, OnlineLearner
from .policy import BetaPolicy

__all__ = ['LearnerNode', 'LearnerNodeConfig', 'main', 'max_transition_bytes', 'check_transition_head']

#: Longest header.frame_id of a transition [characters]: every node's limit.
MAX_STRING_LENGTH = MAX_FRAME_ID_LENGTH


def max_transition_bytes(obs_dim: int, act_dim: int) -> int:
    """Upper bound on the CDR size of a valid Transition [bytes]: both strings at their limits, the four
    observations (the step's, the next, each candidate's simulated next) and the three actions (executed, each
    candidate) at the policy's sizes, with alignment, and 1 KiB to spare."""
    strings = (4 + MAX_STRING_LENGTH + 1 + 3) + (4 + MAX_STREAM_ID_LENGTH + 1 + 3)
    vectors = 7 * (4 + 4) + 8 * (4 * obs_dim + 3 * act_dim)
    return 4 + 8 + strings + 4 + 4 + 4 + vectors + 8 * 7 + 4 + 4 + 1024


def _cdr_string(data: bytes, offset: int, little: bool, limit: int, name: str
                ) -> tuple[Optional[tuple[str, bool]], int]:
    """Check the CDR string at ``offset`` (relative to the payload after the 4-byte encapsulation).
    Returns ((problem, malformed) or None, the offset after it): malformed when the bytes are no string
    (cut short, unterminated), not malformed when it is one but too long or with a NUL inside."""
    offset += -offset % 4
    start = 4 + offset
    if start + 4 > len(data):
        return (f'{name} runs past the end of the message', True), offset
    (size,) = struct.unpack_from('<I' if little else '>I', data, start)   # counts the terminating NUL
    if size == 0 or start + 4 + size > len(data) or data[start + 3 + size] != 0:
        return (f'{name} is no terminated string within the message', True), offset
    if size - 1 > limit:
        return (f'{name} is {size - 1} characters, more than {limit}', False), offset
    if 0 in data[start + 4:start + 3 + size]:
        return (f'{name} contains a NUL character', False), offset
    return None, offset + 4 + size


def check_transition_head(data: bytes) -> Optional[tuple[str, bool]]:
    """Why the raw Transition ``data`` must be dropped before it is deserialised, and whether it is
    malformed (no Transition at all) rather than invalid, or None: the frame id and the stream id are read
    in place (plain CDR, either byte order; other encodings are left to deserialisation)."""
    if len(data) < 4:
        return 'shorter than a CDR header', True
    if data[0] != 0 or data[1] not in (0, 1):
        return None
    little = data[1] == 1
    problem, offset = _cdr_string(data, 8, little, MAX_STRING_LENGTH, 'header.frame_id')
    if problem is None:
        problem, _ = _cdr_string(data, offset, little, MAX_STREAM_ID_LENGTH, 'stream_id')
    return problem


@dataclass(frozen=True)
class LearnerNodeConfig:
    """The learner node's own parameters; every :class:`PPOConfig` field is parameter ``ppo.<field>`` beside
    them. All read-only: the node reads them once, at start-up."""

    policy_file: str = option('', 'policy file or checkpoint to serve (empty: a freshly initialised policy, '
                                  'from seed)')
    training: bool = option(False, 'collect transitions and update the policy (PPO on RL steps, BC on TO steps)')
    out_dir: str = option('runs/learner', 'training mode: directory of checkpoint.pt and policy.pt (written '
                                          'after every update)')
    resume: bool = option(True, 'training mode: continue from out_dir/checkpoint.pt when it exists (instead of '
                                'policy_file)')
    update_every: int = option(2048, 'training mode: transitions (RL + TO) between updates', low=1, high=10**8)
    bc_capacity: int = option(0, 'training mode: BC pairs kept across updates (0: the dataset is cleared after '
                                 'every update)', low=0, high=10**8)
    snapshot_every: int = option(0, 'training mode: also keep the policy every this many transitions in '
                                    'out_dir/snapshots/ (0: none), as coto train --snapshot-every', low=0,
                                 high=10**12)
    tensorboard: bool = option(True, 'training mode: TensorBoard events in out_dir/tb/ beside progress.csv (one '
                                     'row per update)')
    seed: int = option(0, 'seed of a fresh policy and of minibatch shuffling', low=0, high=2**62)
    status_period_s: float = option(1.0, 'period of learner_status [s]', unit='s', low=0.01, high=3600.0)
    max_streams: int = option(
        DEFAULT_MAX_STREAMS, 'training mode: streams (arbiters) whose per-stream state is kept; a new stream '
                             'beyond this evicts the one heard from least recently (its stretch is cut, its '
                             'unfinished episode return dropped)', low=1, high=10**6)
    transition_queue_depth: int = option(
        10000, 'training mode: transitions the middleware keeps waiting (KEEP_LAST, reliable); beyond it the '
               'oldest waiting one is dropped', low=1, high=10**6)
    service_queue_depth: int = option(
        10, 'act requests the middleware keeps waiting while one is served (KEEP_LAST): beyond it the oldest '
            'waiting request is dropped without an answer', low=1, high=10000)
    obs_dim: int = option(7, 'fresh policy: observation size', low=1, high=10**6)
    action_low: list = option([-3.0, -0.7], 'fresh policy: lower action bounds (CarFlagRun: v [m/s], steering '
                                            '[rad])')
    action_high: list = option([3.0, 0.7], 'fresh policy: upper action bounds')
    executor: str = executor_option('single')   # the launcher's lock-step graphs: events

    def __post_init__(self) -> None:
        check_options(self)


class LearnerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__('learner', **kwargs)
        self.node_config = node_config = declare_config(self, LearnerNodeConfig)
        self.executor_kind, self.executor_name = node_config.executor, ''   # the one used: set by main()
        config = declare_config(self, PPOConfig, prefix='ppo.', build=PPOConfig.from_dict)
        torch.set_num_threads(config.torch_threads)
        training = node_config.training
        out_dir = node_config.out_dir
        checkpointer = Checkpointer(out_dir) if training and out_dir else None
        policy, algo_state, trainer_state, version = self._initial_policy(config, checkpointer)
        self.core = OnlineLearner(policy, config, training=training, update_every=node_config.update_every,
                                  checkpointer=checkpointer, seed=node_config.seed,
                                  bc_capacity=node_config.bc_capacity, policy_version=version,
                                  algorithm_state=algo_state, trainer_state=trainer_state,
                                  on_update=self._on_update, max_streams=node_config.max_streams,
                                  snapshot_every=node_config.snapshot_every,
                                  tensorboard=node_config.tensorboard)
        self._max_bytes = max_transition_bytes(policy.obs_dim, policy.act_dim)
        self._rejected = RejectionLog(self.get_logger().warning)      # valid CDR, invalid content
        self._malformed = RejectionLog(self.get_logger().warning)     # not a Transition, or too large
        self._ignored = 0
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        # Transient local: a late joiner (a recorder, `ros2 topic echo`) gets the latest statuses. 10 deep, not 1:
        # with depth 1 a status not yet acknowledged by a busy reader (the recorder in a lock-step run) is
        # replaced by the next one, and that reader reports it lost (seen in CI: counts.json messages_lost).
        latched = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._status_pub = self.create_publisher(LearnerStatus, 'learner_status', latched)
        self._act_srv = self.create_service(Act, 'act', self._on_act,
                                            qos_profile=QoSProfile(depth=node_config.service_queue_depth))
        # Deployment at any point of training: the served policy, written to a file on request.
        self._save_srv = self.create_service(SavePolicy, '~/save_policy', self._on_save_policy)
        if training:
            # Deep reliable queue: an arbiter publishes one transition per control step, bursts must not drop.
            qos = QoSProfile(depth=node_config.transition_queue_depth, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE)
            # Raw: the size and the strings are checked before anything is deserialised.
            self._transition_sub = self.create_subscription(Transition, 'transition', self._on_raw_transition,
                                                            qos, raw=True)
        self._timer = self.create_timer(node_config.status_period_s, self.publish_status)
        self.publish_status()
        self.get_logger().info(
            f'serving policy version {version} ({policy.obs_dim} observations, {policy.act_dim} actions)'
            + (f'; training, update every {self.core.update_every} transitions, checkpoints in {out_dir}'
               if training else ''))

    def _initial_policy(self, config: PPOConfig, checkpointer: Optional[Checkpointer]
                        ) -> tuple[BetaPolicy, Optional[dict[str, Any]], Optional[dict[str, Any]], int]:
        """The policy to serve, the algorithm's and the trainer's state to continue from (a checkpoint's, or
        None), and its version."""
        node_config = self.node_config
        path = node_config.policy_file
        if checkpointer is not None and node_config.resume and checkpointer.exists():
            path = str(checkpointer.checkpoint_path)
        if path:
            data = read_archive(Path(path))
            policy = policy_from_archive(data, path)
            self._check_policy_fits_the_car(policy, path)
            checkpoint = data['kind'] == 'checkpoint'
            algo_state = data.get('algorithm') if checkpoint else None
            trainer_state = data.get('trainer') if checkpoint else None
            self.get_logger().info(f'loaded {data["kind"]} {path}')
            return policy, algo_state, trainer_state, int(data.get('policy_version', 0))
        torch.manual_seed(node_config.seed)
        policy = BetaPolicy.from_config(node_config.obs_dim, list(node_config.action_low),
                                        list(node_config.action_high), config)
        return policy, None, None, 0

    def _check_policy_fits_the_car(self, policy: BetaPolicy, path: str) -> None:
        """A loaded policy must be made for the car the parameters describe (obs_dim, action_low/high; the
        CarFlagRun racecar by default): one made for other bounds would be rescaled silently and act wrongly."""
        from types import SimpleNamespace

        node_config = self.node_config
        low, high = np.asarray(node_config.action_low, float), np.asarray(node_config.action_high, float)
        try:
            policy.check_spaces(SimpleNamespace(shape=(node_config.obs_dim,)),
                                SimpleNamespace(low=low, high=high))
        except ValueError as error:
            raise ValueError(f'policy_file {path}: {error} (parameters obs_dim, action_low, action_high describe the '
                             'car this node serves)') from None

    # --- callbacks -------------------------------------------------------------------------------------------
    def _on_act(self, request: Act.Request, response: Act.Response) -> Act.Response:
        try:
            result, version = self.core.act(list(request.observation), bool(request.deterministic))
        except ValueError as exc:
            response.success = False
            response.message = f'rejected: {exc}'
            response.policy_version = self.core.policy_version
            return response
        response.success = True
        response.message = ''
        response.action = [float(a) for a in result.action]
        response.log_prob = float(result.log_prob)
        response.value = float(result.value)
        response.policy_version = int(version)
        return response

    def _on_save_policy(self, request: SavePolicy.Request, response: SavePolicy.Response) -> SavePolicy.Response:
        if len(request.path) > 4096:
            response.success, response.message = False, f'path is {len(request.path)} characters, more than 4096'
            return response
        try:
            version = self.core.save_served_policy(request.path, metadata={'node': self.get_fully_qualified_name()})
        except ValueError as error:
            response.success, response.message = False, shorten(f'not saved: {error}')
            self._rejected(response.message)
            return response
        response.success, response.policy_version = True, int(version)
        response.message = f'policy version {version} written to {request.path}'
        self.get_logger().info(response.message)
        return response

    def _on_raw_transition(self, data: bytes) -> None:
        """Size and head strings first, then deserialisation: nothing oversized is ever built or logged."""
        if len(data) > self._max_bytes:
            self._malformed(f'transition dropped unread: {len(data)} bytes, more than the {self._max_bytes} '
                            f'a valid one can have')
            return
        problem = check_transition_head(data)
        if problem is not None:
            reason, malformed = problem
            if malformed:
                self._malformed(f'transition dropped: {len(data)} bytes that are no Transition ({reason})')
            else:
                self._rejected(f'transition rejected: {reason}')
            return
        try:
            msg = deserialize_message(data, Transition)
        except Exception as exc:     # whatever deserialisation raises (rclpy: RCLError), the node serves on
            self._malformed(f'transition dropped: {len(data)} bytes that are no Transition ({exc})')
            return
        self._on_transition(msg)

    def _on_transition(self, msg: Transition) -> None:
        if msg.source not in (CarCommand.SOURCE_RL, CarCommand.SOURCE_TO):
            self._ignored += 1  # fallback / external commands are not learned from
            return
        try:
            self.core.add_transition(
                stream=msg.stream_id, chose_policy=msg.source == CarCommand.SOURCE_RL,
                observation=list(msg.observation), action=list(msg.action), reward=float(msg.reward),
                next_observation=list(msg.next_observation), terminated=bool(msg.terminated),
                truncated=bool(msg.truncated), log_prob=float(msg.log_prob), value=float(msg.value),
                episode=int(msg.episode), step=int(msg.step), policy_version=int(msg.policy_version),
                compared=Compared(list(msg.to_action), float(msg.to_reward), list(msg.to_next_observation),
                                  list(msg.rl_action), float(msg.rl_reward), list(msg.rl_next_observation),
                                  float(msg.rl_log_prob), float(msg.rl_value)))
        except ValueError as exc:
            self._rejected(f'transition from stream {quote(msg.stream_id)} rejected: {exc}')

    def _on_update(self, version: int, stats: dict[str, float]) -> None:
        if not self.context.ok():
            return      # shutting down (SIGINT mid-update): nothing to publish to; the checkpoint is written
        self.get_logger().info(
            f'policy version {version}: ppo {int(stats.get("ppo_samples", 0))} samples, '
            f'bc {int(stats.get("bc_samples", 0))} pairs, policy share {stats.get("policy_share", math.nan):.2f}, '
            f'approx_kl {stats.get("approx_kl", math.nan):.4f}, bc_loss {stats.get("bc_loss", math.nan):.4f}')
        self.publish_status()

    def publish_status(self) -> None:
        s = self.core.status()
        msg = LearnerStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.policy_version = s.policy_version
        msg.training = s.training
        msg.transitions_received = s.transitions_received
        msg.ppo_buffer_size = s.ppo_buffer_size
        msg.bc_buffer_size = s.bc_buffer_size
        msg.updates = s.updates
        msg.last_update_duration = float(s.last_update_duration)
        msg.policy_share = float(s.policy_share)
        msg.episode_return_mean = float(s.episode_return_mean)
        msg.checkpoint_path = s.checkpoint_path
        self._status_pub.publish(msg)
        self._publish_diagnostics(s)

    @property
    def dropped(self) -> dict[str, int]:
        """Transitions not learned from, by reason (also in ``diagnostics``)."""
        return {'rejected': self._rejected.total, 'malformed': self._malformed.total, 'ignored': self._ignored}

    def _publish_diagnostics(self, s: Any) -> None:
        dropped = self._rejected.total + self._malformed.total
        events = [log.last_event for log in (self._rejected, self._malformed) if log.last_event is not None]
        age = time.monotonic() - max(events) if events else math.inf
        status = DiagnosticStatus(name=f'{self.get_name()}: input', hardware_id=self.get_fully_qualified_name())
        # WARN for a whole period after the last drop, not one report: a reader that misses one still sees it.
        if age < REJECTION_LOG_PERIOD_S:
            status.level = DiagnosticStatus.WARN
            status.message = f'{dropped} transitions dropped, the last {age:.1f} s ago'
        else:
            status.level = DiagnosticStatus.OK
            status.message = (f'{dropped} transitions dropped, none in the last {REJECTION_LOG_PERIOD_S:g} s'
                              if dropped else 'no transitions dropped')
        # One snapshot of the core: with update_running, a reader can tell when the learner is quiet.
        values = {'transitions_received': s.transitions_received, 'transitions_rejected': self._rejected.total,
                  'transitions_malformed': self._malformed.total, 'transitions_ignored': self._ignored,
                  'streams_active': s.streams_active, 'streams_evicted': s.streams_evicted,
                  'max_streams': self.core.max_streams, 'max_transition_bytes': self._max_bytes,
                  'ppo_buffer_size': s.ppo_buffer_size, 'bc_buffer_size': s.bc_buffer_size,
                  'updates': s.updates, 'policy_version': s.policy_version, 'update_running': s.update_running}
        status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    def destroy_node(self) -> None:
        if not self.core.close(timeout=60.0):
            self.get_logger().warning('an update was still running at shutdown; its checkpoint may be missing')
        super().destroy_node()


def main(args: Optional[list[str]] = None) -> int:
    return run_node('learner', LearnerNode, (ValueError, CheckpointError, ParameterException), args=args,
                    make_executor=node_executor)


if __name__ == '__main__':
    sys.exit(main())

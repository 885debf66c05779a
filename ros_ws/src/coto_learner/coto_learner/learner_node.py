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

import dataclasses
import math
import struct
import sys
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from coto_interfaces.msg import CarCommand, LearnerStatus, Transition
from coto_interfaces.srv import Act, SavePolicy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from coto_ros.node_main import run_node
from coto_ros.rejection_log import MAX_FRAME_ID_LENGTH, QUOTE_CHARS, REJECTION_LOG_PERIOD_S, RejectionLog, quote, shorten  # noqa: F401

from .checkpoint import CheckpointError, Checkpointer, read_archive, policy_from_archive
from .config import PPOConfig
from .online import DEFAULT_MAX_STREAMS, MAX_STREAM_ID_LENGTH, OnlineLearner
from .policy import BetaPolicy

__all__ = ['LearnerNode', 'main', 'PPO_PARAMETERS', 'max_transition_bytes', 'check_transition_head']

#: Longest header.frame_id of a transition [characters]: every node's limit.
MAX_STRING_LENGTH = MAX_FRAME_ID_LENGTH


def max_transition_bytes(obs_dim: int, act_dim: int) -> int:
    """Upper bound on the CDR size of a valid Transition [bytes]: both strings at their limits, the two
    observations and the action at the policy's sizes, with alignment, and 1 KiB to spare."""
    strings = (4 + MAX_STRING_LENGTH + 1 + 3) + (4 + MAX_STREAM_ID_LENGTH + 1 + 3)
    vectors = 3 * (4 + 4) + 8 * (2 * obs_dim + act_dim)
    return 4 + 8 + strings + 4 + 4 + 4 + vectors + 8 * 3 + 4 + 4 + 1024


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


# name -> (description, low, high) for every PPOConfig field (exposed read-only as ``ppo.<name>``).
PPO_PARAMETERS: dict[str, tuple[str, Optional[float], Optional[float]]] = {
    'n_steps': ('environment steps per update in the in-process trainer (the node uses update_every)', 1, 10**8),
    'gamma': ('discount factor', 0.0, 1.0),
    'gae_lambda': ('GAE lambda', 0.0, 1.0),
    'n_epochs': ('PPO epochs per update', 0, 1000),
    'n_minibatches': ('PPO minibatches per epoch', 1, 10**6),
    'learning_rate': ('Adam learning rate of PPO (annealed linearly when anneal_lr)', 1e-8, 1.0),
    'anneal_lr': ('anneal both learning rates linearly to 0 over total_steps', None, None),
    'total_steps': ('environment steps of the annealing schedule', 1, 10**12),
    'adam_eps': ('Adam epsilon', 1e-12, 1.0),
    'max_grad_norm': ('global gradient-norm clip', 1e-6, 1e6),
    'clip_range': ('PPO ratio clip (and value clip) range', 1e-4, 0.999),
    'clip_value': ('clip the value prediction like Baselines PPO2', None, None),
    'ent_coef': ('entropy bonus coefficient', 0.0, 100.0),
    'vf_coef': ('value loss coefficient', 0.0, 100.0),
    'normalize_advantage': ('normalise advantages per minibatch', None, None),
    'minibatch_size': ('PPO minibatches of this many samples (0: n_minibatches equal parts)', 0, 10**8),
    'advantage_centering': ('subtract the mean when normalising advantages (false: root mean square only)',
                            None, None),
    'advantage_baseline': ('baseline of a policy-won step: value (V(s), the paper) or to (the TO counterfactual)',
                           None, None),
    'bc_min_gap_m': ('clone the TO only on steps it won by more than this one-step reward [m] (0: every one)',
                     0.0, 1e6),
    'bc_decay': ('BC learning rate: none (constant) or policy_share (times 1 - the rollout policy share)',
                 None, None),
    'bc_loss': ('behavioural cloning loss: mode_mse (the paper, eq. 3) or nll (log-likelihood of the TO action)',
                None, None),
    'ppo_samples': ('PPO samples: winners (the policy-won steps, the paper) or all (every proposal; needs the '
                    'TO counterfactual, which Transition messages do not carry)', None, None),
    'normalize_observation': ('running mean/std observation normalisation (fresh policies only)', None, None),
    'obs_clip': ('clip of normalised observations (fresh policies only)', 1e-3, 1e6),
    'hidden_sizes': ('hidden layer widths of both MLPs (fresh policies only)', None, None),
    'action_eps': ('Beta samples are clamped to [eps, 1 - eps] (fresh policies only)', 1e-9, 0.49),
    'bc_epochs': ('behavioural-cloning epochs per update', 0, 1000),
    'bc_minibatches': ('behavioural-cloning minibatches per epoch', 1, 10**6),
    'bc_learning_rate': ('Adam learning rate of behavioural cloning (actor only)', 1e-8, 1.0),
    'torch_threads': ('torch intra-op threads', 1, 256),
}


def _descriptor(description: str, low: Optional[float] = None, high: Optional[float] = None,
                integer: bool = False, read_only: bool = True) -> ParameterDescriptor:
    d = ParameterDescriptor(description=description, read_only=read_only)
    if low is not None and high is not None:
        if integer:
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    return d


class LearnerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__('learner', **kwargs)
        self._declare_parameters()
        p = self.get_parameter
        config = self._config_from_parameters()
        torch.set_num_threads(config.torch_threads)
        training = bool(p('training').value)
        out_dir = str(p('out_dir').value)
        checkpointer = Checkpointer(out_dir) if training and out_dir else None
        policy, algo_state, trainer_state, version = self._initial_policy(config, checkpointer)
        self.core = OnlineLearner(policy, config, training=training, update_every=int(p('update_every').value),
                                  checkpointer=checkpointer, seed=int(p('seed').value),
                                  bc_capacity=int(p('bc_capacity').value), policy_version=version,
                                  algorithm_state=algo_state, trainer_state=trainer_state,
                                  on_update=self._on_update, max_streams=int(p('max_streams').value),
                                  snapshot_every=int(p('snapshot_every').value),
                                  tensorboard=bool(p('tensorboard').value))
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
                                            qos_profile=QoSProfile(depth=int(p('service_queue_depth').value)))
        # Deployment at any point of training: the served policy, written to a file on request.
        self._save_srv = self.create_service(SavePolicy, '~/save_policy', self._on_save_policy)
        if training:
            # Deep reliable queue: an arbiter publishes one transition per control step, bursts must not drop.
            qos = QoSProfile(depth=int(p('transition_queue_depth').value), history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE)
            # Raw: the size and the strings are checked before anything is deserialised.
            self._transition_sub = self.create_subscription(Transition, 'transition', self._on_raw_transition,
                                                            qos, raw=True)
        self._timer = self.create_timer(float(p('status_period_s').value), self.publish_status)
        self.publish_status()
        self.get_logger().info(
            f'serving policy version {version} ({policy.obs_dim} observations, {policy.act_dim} actions)'
            + (f'; training, update every {self.core.update_every} transitions, checkpoints in {out_dir}'
               if training else ''))

    # --- parameters ------------------------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        self.declare_parameter('policy_file', '', _descriptor(
            'policy file or checkpoint to serve (empty: a freshly initialised policy, from seed)'))
        self.declare_parameter('training', False, _descriptor(
            'collect transitions and update the policy (PPO on RL steps, BC on TO steps)'))
        self.declare_parameter('out_dir', 'runs/learner', _descriptor(
            'training mode: directory of checkpoint.pt and policy.pt (written after every update)'))
        self.declare_parameter('resume', True, _descriptor(
            'training mode: continue from out_dir/checkpoint.pt when it exists (instead of policy_file)'))
        self.declare_parameter('update_every', 2048, _descriptor(
            'training mode: transitions (RL + TO) between updates', 1, 10**8, integer=True))
        self.declare_parameter('bc_capacity', 0, _descriptor(
            'training mode: BC pairs kept across updates (0: the dataset is cleared after every update)',
            0, 10**8, integer=True))
        self.declare_parameter('snapshot_every', 0, _descriptor(
            'training mode: also keep the policy every this many transitions in out_dir/snapshots/ (0: none), as '
            'coto train --snapshot-every', 0, 10**12, integer=True))
        self.declare_parameter('tensorboard', True, _descriptor(
            'training mode: TensorBoard events in out_dir/tb/ beside progress.csv (one row per update)'))
        self.declare_parameter('seed', 0, _descriptor(
            'seed of a fresh policy and of minibatch shuffling', 0, 2**62, integer=True))
        self.declare_parameter('status_period_s', 1.0, _descriptor(
            'period of learner_status [s]', 0.01, 3600.0))
        self.declare_parameter('max_streams', DEFAULT_MAX_STREAMS, _descriptor(
            'training mode: streams (arbiters) whose per-stream state is kept; a new stream beyond this evicts '
            'the one heard from least recently (its stretch is cut, its unfinished episode return dropped)',
            1, 10**6, integer=True))
        self.declare_parameter('transition_queue_depth', 10000, _descriptor(
            'training mode: transitions the middleware keeps waiting (KEEP_LAST, reliable); beyond it the '
            'oldest waiting one is dropped', 1, 10**6, integer=True))
        self.declare_parameter('service_queue_depth', 10, _descriptor(
            'act requests the middleware keeps waiting while one is served (KEEP_LAST): beyond it the oldest '
            'waiting request is dropped without an answer', 1, 10000, integer=True))
        self.declare_parameter('obs_dim', 7, _descriptor('fresh policy: observation size', 1, 10**6, integer=True))
        self.declare_parameter('action_low', [-3.0, -0.7], _descriptor(
            'fresh policy: lower action bounds (CarFlagRun: v [m/s], steering [rad])'))
        self.declare_parameter('action_high', [3.0, 0.7], _descriptor('fresh policy: upper action bounds'))
        defaults = PPOConfig()
        for name, (description, low, high) in PPO_PARAMETERS.items():
            default = getattr(defaults, name)
            if isinstance(default, tuple):
                default = list(default)
            integer = isinstance(default, int) and not isinstance(default, bool)
            self.declare_parameter(f'ppo.{name}', default, _descriptor(description, low, high, integer=integer))

    def _config_from_parameters(self) -> PPOConfig:
        values = {name: self.get_parameter(f'ppo.{name}').value for name in PPO_PARAMETERS}
        missing = {f.name for f in dataclasses.fields(PPOConfig)} - set(values)
        assert not missing, missing
        return PPOConfig.from_dict(values)

    def _initial_policy(self, config: PPOConfig, checkpointer: Optional[Checkpointer]
                        ) -> tuple[BetaPolicy, Optional[dict[str, Any]], Optional[dict[str, Any]], int]:
        """The policy to serve, the algorithm's and the trainer's state to continue from (a checkpoint's, or
        None), and its version."""
        p = self.get_parameter
        path = str(p('policy_file').value)
        if checkpointer is not None and bool(p('resume').value) and checkpointer.exists():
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
        torch.manual_seed(int(p('seed').value))
        policy = BetaPolicy(int(p('obs_dim').value), list(p('action_low').value), list(p('action_high').value),
                            hidden_sizes=config.hidden_sizes, obs_clip=config.obs_clip,
                            action_eps=config.action_eps, normalize_observation=config.normalize_observation)
        return policy, None, None, 0

    def _check_policy_fits_the_car(self, policy: BetaPolicy, path: str) -> None:
        """A loaded policy must be made for the car the parameters describe (obs_dim, action_low/high; the
        CarFlagRun racecar by default): one made for other bounds would be rescaled silently and act wrongly."""
        from types import SimpleNamespace

        p = self.get_parameter
        low, high = np.asarray(p('action_low').value, float), np.asarray(p('action_high').value, float)
        try:
            policy.check_spaces(SimpleNamespace(shape=(int(p('obs_dim').value),)),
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
                episode=int(msg.episode), step=int(msg.step), policy_version=int(msg.policy_version))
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
    return run_node('learner', LearnerNode, (ValueError, CheckpointError, ParameterException), args=args)


if __name__ == '__main__':
    sys.exit(main())

"""The learner node: act round trip against the policy file, rejection of malformed input, online training
from Transition messages (update, version, checkpoint), and the executable's clean exit on SIGINT."""

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from coto_interfaces.msg import CarCommand, LearnerStatus, Transition  # noqa: E402
from coto_interfaces.srv import Act, SavePolicy  # noqa: E402

import torch  # noqa: E402

from coto_learner.checkpoint import load_policy, read_archive, save_policy_file  # noqa: E402
from coto_learner.learner_node import LearnerNode  # noqa: E402
from coto_learner.policy import BetaPolicy  # noqa: E402
from graph_harness import call_idempotent, interrupt_and_read  # noqa: E402

pytestmark = pytest.mark.graph

REPO = Path(__file__).resolve().parents[1]
LEARNER_YAML = REPO / 'ros_ws' / 'src' / 'coto_learner' / 'config' / 'learner.yaml'
TIMEOUT_S = 20.0


@pytest.fixture
def policy_file(tmp_path):
    torch.manual_seed(0)
    policy = BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7])
    policy.obs_rms.update(np.random.default_rng(0).normal(size=(100, 7)) * 2.0)
    path = tmp_path / 'policy.pt'
    save_policy_file(path, policy, version=5)
    return path


def _graph(overrides):
    context = rclpy.Context()
    rclpy.init(context=context)
    learner = LearnerNode(context=context, parameter_overrides=overrides)
    client_node = rclpy.create_node('learner_test_client', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(learner)
    executor.add_node(client_node)
    return context, learner, client_node, executor


def _teardown(context, learner, client_node, executor):
    executor.shutdown()
    client_node.destroy_node()
    learner.destroy_node()
    rclpy.shutdown(context=context)


def _call(executor, client, observation, deterministic=True):
    assert client.wait_for_service(timeout_sec=TIMEOUT_S), 'act service did not appear'
    request = Act.Request()
    request.observation = [float(x) for x in observation]
    request.deterministic = deterministic
    response = call_idempotent(client, request, lambda future, seconds: executor.spin_until_future_complete(
        future, timeout_sec=seconds), timeout=3 * TIMEOUT_S)
    assert response is not None, f'act service did not answer in {3 * TIMEOUT_S:.0f} s'
    return response


def _spin_until(executor, predicate, timeout=TIMEOUT_S):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def test_act_round_trip_matches_the_policy_file_and_rejects_malformed_input(policy_file):
    graph = _graph([Parameter('policy_file', value=str(policy_file))])
    _, learner, client_node, executor = graph
    try:
        client = client_node.create_client(Act, 'act')
        policy, _ = load_policy(policy_file)
        obs = np.array([3.0, 0.5, 0.1, 1.0, -0.5, 0.2, 0.0])
        response = _call(executor, client, obs, deterministic=True)
        assert response.success, response.message
        assert response.policy_version == 5
        expected = policy.act(obs, deterministic=True)
        np.testing.assert_array_equal(response.action, expected.action)
        assert response.log_prob == expected.log_prob and response.value == expected.value
        sampled = _call(executor, client, obs, deterministic=False)
        assert sampled.success and -3.0 <= sampled.action[0] <= 3.0 and -0.7 <= sampled.action[1] <= 0.7
        for bad, complaint in (([1.0] * 6, '7 values'), ([1.0] * 8, '7 values'), ([], '7 values'),
                               ([math.nan] + [0.0] * 6, 'NaN'), ([math.inf] * 7, 'NaN or infinity')):
            rejected = _call(executor, client, bad)
            assert not rejected.success and complaint in rejected.message, rejected.message
            assert len(rejected.action) == 0
        assert _call(executor, client, obs).success  # still serving
    finally:
        _teardown(*graph)


def test_training_mode_learns_from_transitions_and_publishes_the_new_version(policy_file, tmp_path):
    out = tmp_path / 'learner'
    graph = _graph([Parameter('policy_file', value=str(policy_file)), Parameter('training', value=True),
                    Parameter('out_dir', value=str(out)), Parameter('update_every', value=64),
                    Parameter('ppo.n_epochs', value=2), Parameter('ppo.bc_epochs', value=2)])
    _, learner, client_node, executor = graph
    try:
        statuses = []
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        client_node.create_subscription(LearnerStatus, 'learner_status', statuses.append, latched)
        pub = client_node.create_publisher(Transition, 'transition',
                                           QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        assert _spin_until(executor, lambda: pub.get_subscription_count() > 0), 'learner did not subscribe'
        assert _spin_until(executor, lambda: statuses) and statuses[-1].policy_version == 5
        policy, _ = load_policy(policy_file)
        rng = np.random.default_rng(1)
        obs = rng.normal(size=7)
        for step in range(64):
            nxt = rng.normal(size=7)
            msg = Transition(stream_id='g0', episode=0, step=step, observation=obs.tolist(),
                             next_observation=nxt.tolist(), reward=float(rng.normal()))
            if step % 3:
                res = policy.act(obs)
                msg.source, msg.action = CarCommand.SOURCE_RL, res.action.tolist()
                msg.log_prob, msg.value, msg.policy_version = res.log_prob, res.value, 5
            else:
                msg.source, msg.action = CarCommand.SOURCE_TO, [1.5, 0.2]
            pub.publish(msg)
            obs = nxt
        bad = Transition(stream_id='g0', source=CarCommand.SOURCE_TO, observation=[0.0] * 3,
                         next_observation=[0.0] * 7, action=[0.0, 0.0])
        pub.publish(bad)  # rejected with a warning, never a crash
        assert _spin_until(executor, lambda: statuses and statuses[-1].policy_version == 6, timeout=60), \
            [s.policy_version for s in statuses]
        status = statuses[-1]
        assert status.updates == 1 and status.training
        assert status.policy_share == pytest.approx(42 / 64)
        assert status.checkpoint_path == str(out / 'checkpoint.pt')
        assert read_archive(out / 'checkpoint.pt')['policy_version'] == 6
        response = _call(executor, client_node.create_client(Act, 'act'), obs)
        assert response.success and response.policy_version == 6
        assert _spin_until(executor, lambda: learner.core.transitions_received == 64)

        # Deployment at any point: the served version, frozen to a file while training goes on.
        save = client_node.create_client(SavePolicy, '/learner/save_policy')
        assert save.wait_for_service(timeout_sec=TIMEOUT_S)

        def save_to(path: str) -> SavePolicy.Response:
            future = save.call_async(SavePolicy.Request(path=path))
            executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
            assert future.result() is not None, 'save_policy did not answer'
            return future.result()
        frozen = tmp_path / 'deploy' / 'frozen.pt'
        saved = save_to(str(frozen))
        assert saved.success and saved.policy_version == 6, saved.message
        assert saved.message == f'policy version 6 written to {frozen}'
        frozen_policy, meta = load_policy(frozen)
        assert meta['policy_version'] == 6
        np.testing.assert_array_equal(frozen_policy.act(obs, deterministic=True).action, response.action)
        for bad, complaint in ((str(tmp_path), 'a policy file ends in .pt'), (str(tmp_path / 'deploy'), '.pt'),
                               ('/proc/frozen.pt', 'cannot write')):
            refused = save_to(bad)
            assert not refused.success and complaint in refused.message and '\n' not in refused.message, \
                refused.message
        assert _call(executor, client_node.create_client(Act, 'act'), obs).success     # still serving
    finally:
        _teardown(*graph)


def _node_environment():
    env = dict(os.environ)
    src = REPO / 'ros_ws' / 'src'
    env['PYTHONPATH'] = os.pathsep.join([str(src / 'coto_learner'), str(src / 'coto_sim'),
                                         env.get('PYTHONPATH', '')])
    return env


def test_learner_executable_loads_yaml_serves_and_exits_cleanly_on_sigint(policy_file):
    process = subprocess.Popen(
        [sys.executable, '-m', 'coto_learner.learner_node', '--ros-args', '--params-file', str(LEARNER_YAML),
         '-p', f'policy_file:={policy_file}'],
        env=_node_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('learner_subprocess_client', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        response = _call(executor, node.create_client(Act, 'act'), [1.0] * 7)
        assert response.success and response.policy_version == 5
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        output = interrupt_and_read(process, 'learner', TIMEOUT_S)
    assert process.returncode == 0, output
    assert 'serving policy version 5' in output


def test_learner_executable_refuses_a_bad_policy_file(tmp_path):
    bad = tmp_path / 'bad.pt'
    bad.write_bytes(b'not a policy')
    completed = subprocess.run(
        [sys.executable, '-m', 'coto_learner.learner_node', '--ros-args', '-p', f'policy_file:={bad}'],
        env=_node_environment(), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert completed.returncode == 2
    assert 'bad.pt' in completed.stderr and 'Traceback' not in completed.stderr
    assert len(completed.stderr.strip().splitlines()) == 1, completed.stderr


def test_learner_executable_refuses_a_policy_made_for_another_car(tmp_path):
    """Bounds [-1, 1] x [-0.3, 0.3] (the racecar's: [-3, 3] x [-0.7, 0.7]) would be rescaled silently."""
    torch.manual_seed(0)
    other = tmp_path / 'other-car.pt'
    save_policy_file(other, BetaPolicy(7, [-1.0, -0.3], [1.0, 0.3]), version=1)
    completed = subprocess.run(
        [sys.executable, '-m', 'coto_learner.learner_node', '--ros-args', '-p', f'policy_file:={other}'],
        env=_node_environment(), capture_output=True, text=True, timeout=3 * TIMEOUT_S)
    assert completed.returncode == 2, completed.stderr
    assert 'other-car.pt' in completed.stderr and 'do not match' in completed.stderr, completed.stderr
    assert 'action_low' in completed.stderr and 'Traceback' not in completed.stderr
    assert len(completed.stderr.strip().splitlines()) == 1, completed.stderr
    # The same file is served when the parameters say it is that car's.
    graph = _graph([Parameter('policy_file', value=str(other)), Parameter('action_low', value=[-1.0, -0.3]),
                    Parameter('action_high', value=[1.0, 0.3])])
    try:
        response = _call(graph[3], graph[2].create_client(Act, 'act'), [1.0] * 7)
        assert response.success and abs(response.action[0]) <= 1.0
    finally:
        _teardown(*graph)

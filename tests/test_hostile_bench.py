"""bench/hostile.py: the hostile client runs bounded against a planner and a learner, which both survive it and
serve on; it refuses to run where discovery is not limited to this machine."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

rclpy = pytest.importorskip('rclpy')
from coto_interfaces.srv import Act, Plan  # noqa: E402

from graph_harness import REPO, NodeProcess, Probe, node_environment, write_fresh_policy  # noqa: E402
from test_hostile_planner_core import RESET_SEED_1_GOAL, RESET_SEED_1_STATE  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

HOSTILE = REPO / 'bench' / 'hostile.py'
SECONDS = 20.0
TIMEOUT_S = 240.0   # hostile.py's own bound is SECONDS + its answer timeout; the rest is a loaded machine's start-up


def test_the_hostile_client_is_bounded_and_the_nodes_serve_on(tmp_path):
    namespace = f'/hostile_bench_{os.getpid()}'
    env = node_environment(udp_only=True)
    planner = NodeProcess('planner', 'planner', ['-r', f'__ns:={namespace}', '-p', 'time_budget_s:=1.0'],
                          tmp_path / 'planner', env=env).start()
    policy = write_fresh_policy(tmp_path / 'policy.pt')
    learner = NodeProcess('learner', 'learner', ['-r', f'__ns:={namespace}', '-p', f'policy_file:={policy}',
                                                 '-p', 'training:=true', '-p', f'out_dir:={tmp_path / "run"}',
                                                 '-p', 'update_every:=1000000'], tmp_path / 'learner', env=env).start()
    probe = Probe('hostile_bench_probe', namespace)
    try:
        plan = probe.client(Plan, 'plan', timeout=120.0)
        act = probe.client(Act, 'act', timeout=120.0)
        done = subprocess.run([sys.executable, str(HOSTILE), '--seconds', str(SECONDS), '--count', '300',
                               '--rate', '30', '--max-string', str(256 * 1024), '--planner', f'{namespace}/plan',
                               '--learner-act', f'{namespace}/act', '--learner-transition', f'{namespace}/transition'],
                              env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
        assert done.returncode == 0, done.stderr[-3000:]
        summary = json.loads(done.stdout.strip().splitlines()[-1])
        assert 0 < summary['sent'] <= 300 and summary['seconds'] < SECONDS + 60.0, summary
        assert {'plan/warm_far_1e6', 'plan/long_frame_id', 'act/nan', 'transition/raw_garbage'} <= set(
            summary['sent_by_kind']), summary
        assert summary['services']['plan']['answered'] > 0 and summary['services']['act']['answered'] > 0, summary
        assert planner.alive and learner.alive, (planner.log()[-2000:], learner.log()[-2000:])
        request = Plan.Request(cold_start=True)
        request.state.header.frame_id = 'odom'
        for name, value in RESET_SEED_1_STATE.items():
            setattr(request.state, name, value)
        request.goal.x, request.goal.y = RESET_SEED_1_GOAL
        answer = probe.call(plan, request, timeout=60.0, idempotent=True)
        assert answer is not None and answer.success and answer.solver_success, answer
        acted = probe.call(act, Act.Request(observation=[0.1] * 7), timeout=60.0, idempotent=True)
        assert acted is not None and acted.success, acted
    finally:
        probe.close()
        for node in (planner, learner):
            if node.alive:
                assert node.interrupt() == 0, node.log()[-3000:]


def test_the_hostile_client_refuses_to_run_beyond_localhost():
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')
    done = subprocess.run([sys.executable, str(HOSTILE), '--seconds', '1'], env=env, capture_output=True, text=True,
                          timeout=120.0)
    assert done.returncode == 2 and 'LOCALHOST' in done.stderr, done.stderr
    done = subprocess.run([sys.executable, str(HOSTILE), '--count', '1000000'], capture_output=True, text=True,
                          timeout=120.0)
    assert done.returncode == 2 and '--count' in done.stderr, done.stderr

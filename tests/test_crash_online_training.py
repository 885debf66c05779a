"""Crash-safe online training: the learner of a lock-step training graph is SIGKILLed mid-run and started again.

While it is gone the arbiter keeps driving on the TO alone (its decision records say the policy is missing:
the gap); the learner started again continues from its last checkpoint, serves that checkpoint's version,
and its next update publishes the version after it; its progress.csv goes on with the next update, with no
row lost or written twice. (Transitions sent while no learner listens are lost: that is the gap, and the
learner's count says so.)
"""
from __future__ import annotations

import csv
import os
import time

import pytest

rclpy = pytest.importorskip('rclpy')
from coto_interfaces.msg import CarCommand, Decision, LearnerStatus  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from coto_learner.checkpoint import read_archive  # noqa: E402
from graph_harness import NodeProcess, Probe, wait_until  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

START_TIMEOUT = 120.0        # a node process from exec to answering (torch / CasADi imports on a loaded CI box)
UPDATE_EVERY = 200           # transitions per update: one episode
GAP_STEPS = 30               # lock-step decisions the arbiter must make on the TO alone while the learner is gone
RL, TO = CarCommand.SOURCE_RL, CarCommand.SOURCE_TO


def progress_rows(out_dir) -> list[dict]:
    path = out_dir / 'progress.csv'
    if not path.exists():
        return []
    with path.open(newline='') as f:
        return list(csv.DictReader(f))


@pytest.mark.timeout(600)
def test_learner_killed_mid_training_continues_from_its_checkpoint(tmp_path):
    ns = ['-r', f'__ns:=/crash_online_{os.getpid()}']
    logs, out = tmp_path / 'logs', tmp_path / 'learner'
    learner = NodeProcess('learner', 'learner', ns + [
        '-p', 'training:=true', '-p', f'out_dir:={out}', '-p', f'update_every:={UPDATE_EVERY}',
        '-p', 'status_period_s:=0.2', '-p', 'tensorboard:=false', '-p', 'ppo.n_epochs:=2'], logs)
    nodes = {
        'sim': NodeProcess('sim', 'sim', ns + ['-p', 'real_time:=false'], logs),
        'planner': NodeProcess('planner', 'planner', ns, logs),
        'learner': learner,
        'arbiter': NodeProcess('arbiter', 'arbiter', ns + [
            '-p', 'lock_step:=true', '-p', 'episodes:=0', '-p', 'first_seed:=0', '-p', 'deterministic:=false',
            '-p', 'learner_timeout_s:=0.05', '-p', 'planner_timeout_s:=0.2', '-p', 'simulate_timeout_s:=0.2'],
            logs),
    }
    probe = Probe('crash_online_probe', ns[1].split('=', 1)[1])
    reliable = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    decisions = probe.subscribe(Decision, 'decision', reliable)
    statuses = probe.subscribe(LearnerStatus, 'learner_status', 100)

    def logs_text() -> str:
        return '\n'.join(f'----- {name} (exit {node.returncode}) -----\n{node.log()[-3000:]}'
                         for name, node in nodes.items())

    def decided(since: float) -> list[Decision]:
        return [d for t, d in probe.snapshot(decisions) if t >= since]

    try:
        for node in nodes.values():
            node.start()
        # Three log rows: the second update's checkpoint is written (each row comes before its own update's
        # checkpoint, after the previous one's), then the kill: no chance to write anything more.
        assert wait_until(lambda: len(progress_rows(out)) >= 3 or not all(n.alive for n in nodes.values()),
                          4 * START_TIMEOUT, poll=0.1) and all(n.alive for n in nodes.values()), logs_text()
        killed_at = learner.kill()
        checkpoint = read_archive(out / 'checkpoint.pt', kinds=('checkpoint',))
        version = int(checkpoint['policy_version'])
        # A kill between an update's log row and its checkpoint leaves a row the restart drops: what counts
        # is the rows the checkpoint knows.
        logged = int(checkpoint['trainer']['updates_logged'])
        rows_before = progress_rows(out)[:logged]
        assert version >= 2 and int(rows_before[-1]['policy_version']) == version

        # The gap: the arbiter keeps stepping the sim on the TO alone, and says the policy is missing.
        assert wait_until(lambda: sum(not d.rl_available for d in decided(killed_at)) >= GAP_STEPS, START_TIMEOUT,
                          poll=0.05), logs_text()
        gap = [d for d in decided(killed_at) if not d.rl_available]
        assert all(d.winner == TO and d.executed.source == TO for d in gap), gap[:3]

        learner.start()
        restarted_at = time.monotonic()
        # Back: the checkpoint's version is served first, then the update after it publishes the next one.
        assert wait_until(lambda: any(d.rl_available for d in decided(restarted_at)), START_TIMEOUT, poll=0.05), \
            logs_text()
        first = next(d for d in decided(restarted_at) if d.rl_available)
        assert first.policy_version == version, (first.policy_version, version)
        assert wait_until(lambda: any(d.rl_available and d.policy_version == version + 1
                                      for d in decided(restarted_at)), 4 * START_TIMEOUT, poll=0.1), logs_text()
        served = [d.policy_version for d in decided(restarted_at) if d.rl_available]
        assert served == sorted(served), 'a version served after a newer one'
        assert 'loaded checkpoint' in learner.log()

        rows = progress_rows(out)
        assert [int(r['update']) for r in rows] == list(range(1, len(rows) + 1)), 'a log row lost or repeated'
        assert rows[:len(rows_before)] == rows_before
        assert int(rows[len(rows_before)]['policy_version']) == version + 1
        episodes = [int(r['episodes']) for r in rows]
        assert episodes == sorted(episodes)
        after = [s for t, s in probe.snapshot(statuses) if t >= restarted_at]
        assert after and max(s.transitions_received for s in after) > int(checkpoint['trainer']['transitions_received'])
    finally:
        for name in ('arbiter', 'learner', 'planner', 'sim'):
            if nodes[name].alive:
                nodes[name].interrupt()
        probe.close()

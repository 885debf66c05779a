"""Training crash safety: `coto train` SIGKILLed at random moments resumes (`coto train --resume`) to the very
numbers of an uninterrupted run with the same seed, for both algorithms.

Small budgets: 64-step rollouts, 50-step episodes (so kills and resumes fall inside episodes and across their
ends), 5 updates. Each interrupted run is killed twice, each time at a random moment of the stretch after a
checkpoint (rolling out, updating, or writing the next checkpoint; the second kill may also land in the
resumed run's replay of its episode), then resumed to the end. The random moments come from a seeded RNG
whose seed the failure message names. Compared: every algorithmic column of progress.csv (not the timing
ones), the final weights, optimiser step counts and RNG state of the checkpoint, the policy file.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from coto_learner.checkpoint import read_archive
from coto_learner.training_log import TIMING_COLUMNS, read_csv

from graph_harness import REPO, node_environment, wait_until

pytestmark = pytest.mark.slow

UPDATES = 5
N_STEPS = 64
KILLS = 2
RUN_TIMEOUT = 300.0


def train_command(algo: str, out: Path, env_config: Path) -> list[str]:
    return [sys.executable, '-m', 'coto_cli.main', 'train', '--algo', algo, '--steps', str(UPDATES * N_STEPS),
            '--seed', '3', '--set', f'n_steps={N_STEPS}', '--set', 'n_minibatches=4', '--set', 'n_epochs=3',
            '--train-env-config', str(env_config), '--out', str(out), '--no-progress', '--no-tensorboard']


def resume_command(out: Path) -> list[str]:
    return [sys.executable, '-m', 'coto_cli.main', 'train', '--resume', str(out), '--no-progress', '--no-tensorboard']


def start(argv: list[str], log: Path) -> subprocess.Popen:
    with open(log, 'a') as stream:
        return subprocess.Popen(argv, cwd=REPO, env=node_environment(), stdout=stream, stderr=subprocess.STDOUT)


def rows(out: Path) -> int:
    path = out / 'progress.csv'
    return len(read_csv(path)) if path.exists() else 0


def algorithmic(out: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in read_csv(out / 'progress.csv')]


def update_seconds(out: Path) -> float:
    """Wall time of one update (rollout + PPO + checkpoint) in the uninterrupted run."""
    elapsed = [float(row['time_elapsed']) for row in read_csv(out / 'progress.csv')]
    return max(elapsed[-1] - elapsed[0], 0.1) / max(len(elapsed) - 1, 1)


@pytest.mark.parametrize('algo', ['ppo', 'coto-ppo'])
def test_training_killed_at_random_moments_resumes_to_the_same_numbers(tmp_path, algo):
    env_config = tmp_path / 'env.yaml'
    env_config.write_text('episode_steps: 50\n')
    full, cut, log = tmp_path / 'full', tmp_path / 'cut', tmp_path / 'train.log'
    reference = start(train_command(algo, full, env_config), log)
    assert reference.wait(timeout=RUN_TIMEOUT) == 0, log.read_text()[-3000:]
    assert rows(full) == UPDATES
    period = update_seconds(full)

    seed = int.from_bytes(os.urandom(4), 'little')
    rng = random.Random(seed)
    moments = []
    process = start(train_command(algo, cut, env_config), log)
    try:
        for kill in range(KILLS):
            # After a checkpoint this run (or, resumed, its predecessor) wrote...
            checkpoints = rows(cut)
            assert wait_until(lambda checkpoints=checkpoints, process=process: rows(cut) > checkpoints or process.poll() is not None,
                              RUN_TIMEOUT, 0.02), \
                log.read_text()[-3000:]
            assert process.poll() is None, f'finished before kill {kill + 1} (seed {seed}):\n{log.read_text()[-3000:]}'
            # ... at a random moment of the next update's time.
            delay = rng.uniform(0.0, period)
            moments.append(f'{delay:.3f} s after checkpoint {rows(cut)}')
            if process.poll() is None and not wait_until(lambda process=process: process.poll() is not None, delay):
                process.send_signal(signal.SIGKILL)
            process.wait(timeout=30.0)
            assert process.returncode == -signal.SIGKILL, \
                f'the run ended before its kill (seed {seed}, {moments}):\n{log.read_text()[-3000:]}'
            assert rows(cut) < UPDATES, f'killed too late to matter (seed {seed}, {moments})'
            process = start(resume_command(cut), log)
        assert process.wait(timeout=RUN_TIMEOUT) == 0, f'seed {seed}, {moments}:\n{log.read_text()[-3000:]}'
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()

    context = f'{algo}, killed {moments} (seed {seed})'
    assert algorithmic(cut) == algorithmic(full), context
    a, b = read_archive(full / 'checkpoint.pt'), read_archive(cut / 'checkpoint.pt')
    assert a['policy_version'] == b['policy_version'] == UPDATES
    for key, value in a['policy_state'].items():
        assert torch.equal(value, b['policy_state'][key]), (key, context)
    assert a['algorithm']['env_steps'] == b['algorithm']['env_steps'] == UPDATES * N_STEPS
    assert torch.equal(a['rng']['torch'], b['rng']['torch']), context
    policy_a, policy_b = read_archive(full / 'policy.pt'), read_archive(cut / 'policy.pt')
    for key, value in policy_a['policy_state'].items():
        assert torch.equal(value, policy_b['policy_state'][key]), (key, context)

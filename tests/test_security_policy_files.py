"""Loading a policy or checkpoint can never run code: malicious files that would create a marker file when
unpickled are refused by every path that loads one - the library, the learner node (serving and training
mode, which resumes from its run directory), `coto evaluate --policy` and `coto train --resume`.

Three attacks: a plain pickle, a torch archive holding a code-running object, and the subtle one - a file in
coto_learner's own format whose outer archive is clean (a dict of tensors, with a correct SHA-256) but whose
payload is a torch archive holding a code-running object. Each is first shown to run code when loaded the
unsafe way, so the refusals below are not vacuous. (ros_ws/src/coto_learner/test/test_learner_checkpoint.py
checks the library on the first two, plus corrupt and foreign files.)
"""
from __future__ import annotations

import hashlib
import io
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from coto_learner.checkpoint import CheckpointError, Checkpointer, load_policy, read_archive

from graph_harness import REPO, node_environment

pytestmark = [pytest.mark.graph, pytest.mark.slow]

TIMEOUT = 120.0


class MakesAFile:
    """Unpickling this calls open(marker, 'w'): code execution, made visible."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, 'w')


def torch_bytes(obj) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


@pytest.fixture
def attacks(tmp_path):
    marker = tmp_path / 'code-ran'
    evil = MakesAFile(marker)
    payload = torch_bytes({'format': 'coto_learner', 'format_version': 1, 'kind': 'policy',
                           'policy_spec': evil, 'policy_state': {}, 'policy_version': 1})
    files = {
        'pickle': pickle.dumps({'policy': evil}),
        'torch_archive': torch_bytes({'format': 'coto_learner', 'policy_state': evil}),
        'coto_wrapper': torch_bytes({'format': 'coto_learner', 'format_version': 1, 'kind': 'policy',
                                     'sha256': hashlib.sha256(payload).hexdigest(),
                                     'payload': torch.frombuffer(bytearray(payload), dtype=torch.uint8)}),
    }
    paths = {}
    for name, content in files.items():
        paths[name] = tmp_path / f'{name}.pt'
        paths[name].write_bytes(content)
    # Not vacuous: each runs code when loaded without weights_only.
    for unsafe_load in (lambda: pickle.loads(files['pickle']),
                        lambda: torch.load(paths['torch_archive'], weights_only=False),
                        lambda: torch.load(io.BytesIO(payload), weights_only=False)):
        unsafe_load()
        assert marker.exists()
        marker.unlink()
    # The wrapper is clean on the outside: a weights-only load of it succeeds and finds the payload.
    outer = torch.load(paths['coto_wrapper'], weights_only=True)
    assert outer['format'] == 'coto_learner' and outer['payload'].dtype == torch.uint8
    return paths, marker


def test_the_library_refuses_them_all(attacks):
    paths, marker = attacks
    for name, path in paths.items():
        for load in (read_archive, load_policy):
            with pytest.raises(CheckpointError) as refused:
                load(path)
            message = str(refused.value)
            assert str(path) in message and '\n' not in message, (name, message)
        run_dir = path.parent / f'run-{name}'
        run_dir.mkdir()
        (run_dir / 'checkpoint.pt').write_bytes(path.read_bytes())
        with pytest.raises(CheckpointError):
            Checkpointer(run_dir).load()
    assert not marker.exists(), 'loading ran code'


def run(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=REPO, env=node_environment(), capture_output=True, text=True, timeout=TIMEOUT)


def assert_refused(completed: subprocess.CompletedProcess, path: Path, marker: Path) -> None:
    assert completed.returncode == 2, (completed.returncode, completed.stdout[-2000:], completed.stderr[-2000:])
    assert str(path) in completed.stderr and 'Traceback' not in completed.stderr, completed.stderr
    assert not marker.exists(), 'loading ran code'


def test_the_learner_node_refuses_a_malicious_policy_file(attacks):
    paths, marker = attacks
    path = paths['coto_wrapper']
    completed = run([sys.executable, '-m', 'coto_learner.learner_node', '--ros-args', '-p', f'policy_file:={path}'])
    assert_refused(completed, path, marker)


def test_the_training_learner_refuses_a_malicious_checkpoint_to_resume(attacks, tmp_path):
    paths, marker = attacks
    run_dir = tmp_path / 'learner-run'
    run_dir.mkdir()
    checkpoint = run_dir / 'checkpoint.pt'
    checkpoint.write_bytes(paths['pickle'].read_bytes())
    completed = run([sys.executable, '-m', 'coto_learner.learner_node', '--ros-args', '-p', 'training:=true',
                     '-p', f'out_dir:={run_dir}'])   # resume (default true) picks out_dir/checkpoint.pt
    assert_refused(completed, checkpoint, marker)


def test_coto_evaluate_and_resume_refuse_malicious_files(attacks, tmp_path):
    paths, marker = attacks
    evaluate = run([sys.executable, '-m', 'coto_cli.main', 'evaluate', '--mode', 'ppo', '--policy',
                    str(paths['torch_archive']), '--trials', '1'])
    assert_refused(evaluate, paths['torch_archive'], marker)
    run_dir = tmp_path / 'train-run'
    run_dir.mkdir()
    checkpoint = run_dir / 'checkpoint.pt'
    checkpoint.write_bytes(paths['coto_wrapper'].read_bytes())
    resume = run([sys.executable, '-m', 'coto_cli.main', 'train', '--resume', str(run_dir), '--no-progress'])
    assert_refused(resume, checkpoint, marker)

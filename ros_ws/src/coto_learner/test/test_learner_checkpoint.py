"""Checkpoints and policy files: exact round trip; every bad file is a one-line CheckpointError; no code runs."""
import io
import os
import pickle
import zipfile

import numpy as np
import pytest
import torch

from coto_learner.algorithm import PPOAlgorithm
from coto_learner.buffer import BCDataset, RolloutBuffer
from coto_learner.checkpoint import (CheckpointError, Checkpointer, atomic_torch_save, capture_rng, load_policy,
                                     read_archive, restore_rng, save_policy_file)
from coto_learner.config import PPOConfig
from coto_learner.policy import BetaPolicy


def trained(seed=0):
    torch.manual_seed(seed)
    policy = BetaPolicy(7, [-3, -0.7], [3, 0.7])
    cfg = PPOConfig(n_steps=32, n_minibatches=4, n_epochs=2, bc_epochs=2, bc_minibatches=4)
    algo = PPOAlgorithm(policy, cfg, seed=seed)
    rng = np.random.default_rng(seed)
    buf, data = RolloutBuffer(), BCDataset()
    o = rng.normal(size=7)
    for _ in range(32):
        r = policy.act(o)
        o2 = rng.normal(size=7)
        buf.add(o, r.action, r.log_prob, r.value, float(rng.normal()), o2)
        data.add(o, [1.0, 0.1])
        o = o2
    algo.update(buf, data)
    return policy, algo, cfg, buf, data


def test_round_trip_restores_everything_for_an_identical_next_update(tmp_path):
    policy, algo, cfg, buf, data = trained()
    ck = Checkpointer(tmp_path)
    torch.manual_seed(123)
    ck.save(policy, algo, cfg, trainer={'episode': 5, 'note': 'x'}, policy_version=7)
    expected = algo.update(buf, data)            # what the uninterrupted run computes next
    expected_sample = policy.act(np.ones(7)).action

    state = ck.load()
    policy2 = BetaPolicy.from_spec(state['policy_spec'])
    policy2.load_state_dict(state['policy_state'])
    cfg2 = PPOConfig.from_dict(state['config'])
    algo2 = PPOAlgorithm(policy2, cfg2)
    algo2.load_state_dict(state['algorithm'])
    restore_rng(state['rng'])
    assert state['trainer'] == {'episode': 5, 'note': 'x'} and state['policy_version'] == 7
    assert cfg2 == cfg
    got = algo2.update(buf, data)
    assert got == expected
    np.testing.assert_array_equal(policy2.act(np.ones(7)).action, expected_sample)
    for (k, a), (_, b) in zip(policy.state_dict().items(), policy2.state_dict().items()):
        assert torch.equal(a, b), k


def test_policy_file_is_small_and_loads(tmp_path):
    policy, *_ = trained()
    path = tmp_path / 'policy.pt'
    save_policy_file(path, policy, version=3, metadata={'env': 'CarFlagRun-v0'})
    assert path.stat().st_size < 100_000
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask   # not mkstemp's 0600
    loaded, info = load_policy(path)
    assert info['kind'] == 'policy' and info['policy_version'] == 3 and info['metadata']['env'] == 'CarFlagRun-v0'
    obs = np.random.default_rng(0).normal(size=(5, 7))
    np.testing.assert_array_equal(loaded.act(obs, True).action, policy.act(obs, True).action)
    np.testing.assert_array_equal(loaded.obs_rms.mean.numpy(), policy.obs_rms.mean.numpy())


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f'touch {self.marker}',))


def _bad_files(tmp_path):
    policy, algo, cfg, *_ = trained()
    Checkpointer(tmp_path / 'good').save(policy, algo, cfg, {}, 0)
    good = (tmp_path / 'good' / 'checkpoint.pt').read_bytes()
    marker = tmp_path / 'pwned'
    files = {
        'missing': None,
        'empty': b'',
        'truncated': good[: len(good) // 2],
        'garbage': os.urandom(4096),
        'text': b'hello, I am not a checkpoint\n',
    }
    buf = io.BytesIO()
    torch.save({'state_dict': policy.state_dict()}, buf)        # a torch file, but someone else's
    files['foreign_torch'] = buf.getvalue()
    buf = io.BytesIO()
    torch.save(torch.zeros(3), buf)
    files['bare_tensor'] = buf.getvalue()
    files['evil_pickle'] = pickle.dumps(_Evil(marker))          # legacy (non-zip) pickle
    buf = io.BytesIO()
    torch.save({'format': 'coto_learner', 'x': _Evil(marker)}, buf)  # zip archive with a code-running object
    files['evil_torch'] = buf.getvalue()
    corrupt = bytearray(good)                                   # flip bytes inside the zip payload
    for i in range(len(corrupt) // 3, len(corrupt) // 3 + 64):
        corrupt[i] ^= 0xFF
    files['corrupt'] = bytes(corrupt)
    zbuf = io.BytesIO()
    with zipfile.ZipFile(zbuf, 'w') as z:
        z.writestr('hello.txt', 'a zip, not a torch archive')
    files['zip'] = zbuf.getvalue()
    paths = {}
    for name, content in files.items():
        p = tmp_path / f'{name}.pt'
        if content is not None:
            p.write_bytes(content)
        paths[name] = p
    return paths, marker


def test_bad_files_give_one_line_errors_and_run_no_code(tmp_path):
    paths, marker = _bad_files(tmp_path)
    for name, path in paths.items():
        for loader in (read_archive, load_policy):
            with pytest.raises(CheckpointError) as info:
                loader(path)
            msg = str(info.value)
            assert '\n' not in msg and str(path) in msg and len(msg) < 400, (name, msg)
    assert not marker.exists(), 'a malicious pickle ran code'
    # Sanity: the same malicious bytes do run code with an unrestricted unpickler (the test is not vacuous).
    pickle.loads(paths['evil_pickle'].read_bytes())
    assert marker.exists()


def test_wrong_kind_mismatched_weights_and_unknown_version(tmp_path):
    policy, *_ = trained()
    save_policy_file(tmp_path / 'p.pt', policy)
    with pytest.raises(CheckpointError, match='expected checkpoint'):
        read_archive(tmp_path / 'p.pt', kinds=('checkpoint',))
    with pytest.raises(CheckpointError, match='no such file'):
        Checkpointer(tmp_path / 'nowhere').load()
    data = read_archive(tmp_path / 'p.pt')
    data['policy_spec']['obs_dim'] = 9                     # well-formed archive, weights of another shape
    atomic_torch_save(data, tmp_path / 'q.pt')
    with pytest.raises(CheckpointError, match='does not match'):
        load_policy(tmp_path / 'q.pt')
    outer = torch.load(tmp_path / 'p.pt', weights_only=True)
    outer['format_version'] = 99
    torch.save(outer, tmp_path / 'r.pt')
    with pytest.raises(CheckpointError, match='version 99'):
        load_policy(tmp_path / 'r.pt')


def test_rng_capture_restore():
    state = capture_rng()
    a = (torch.rand(3), np.random.rand(3))  # noqa: NPY002 - the legacy global generator is the one restored
    restore_rng(state)
    b = (torch.rand(3), np.random.rand(3))  # noqa: NPY002
    assert torch.equal(a[0], b[0]) and np.array_equal(a[1], b[1])

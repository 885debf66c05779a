"""Checkpoints (exact resume) and policy files (deployment), loaded with ``torch.load(weights_only=True)``.

Both are ``torch.save`` archives of plain containers and tensors only, so loading never runs code from the file.
The payload is itself a ``torch.save`` archive stored as a byte tensor next to its SHA-256, so corruption inside
tensor data (which the zip reader does not detect) is caught too.

* checkpoint (``kind='checkpoint'``): policy spec + weights + normaliser, optimisers, counters, RNG states,
  config and trainer state — everything needed to continue a run bit-for-bit.
* policy file (``kind='policy'``): policy spec + weights + normaliser + action bounds + policy version and
  metadata; a few tens of KB.

Anything that is not one of these (missing, truncated, corrupt, foreign, malicious) raises
:class:`CheckpointError` with a one-line message.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import random
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .policy import BetaPolicy

FORMAT = 'coto_learner'
FORMAT_VERSION = 1
CHECKPOINT_NAME = 'checkpoint.pt'
POLICY_NAME = 'policy.pt'


class CheckpointError(ValueError):
    """A file is not a usable coto_learner checkpoint or policy file. The message is one line.

    A ``ValueError``, so callers that report bad input (``except ValueError``) report it too."""


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    first = text[0] if text else type(exc).__name__
    return first if len(first) <= 200 else first[:197] + '...'


def _encode(obj: dict[str, Any]) -> dict[str, Any]:
    """Wrap a payload with its SHA-256, so that flipped bits inside tensor data (which the zip reader does not
    check) are detected on load."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    raw = buf.getvalue()
    return {'format': FORMAT, 'format_version': FORMAT_VERSION, 'kind': obj['kind'],
            'sha256': hashlib.sha256(raw).hexdigest(),
            'payload': torch.frombuffer(bytearray(raw), dtype=torch.uint8)}


def atomic_torch_save(obj: dict[str, Any], path: str | Path) -> None:
    """Save a coto_learner archive: to a temporary file in the same directory, fsync, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapped = _encode(obj)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; a policy file is meant to be shared
        with os.fdopen(fd, 'wb') as f:
            torch.save(wrapped, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _safe_load(source: Any, path: Path) -> Any:
    try:
        with warnings.catch_warnings():  # torch warns about foreign pickle protocols before refusing them
            warnings.simplefilter('ignore', UserWarning)
            return torch.load(source, map_location='cpu', weights_only=True)
    except pickle.UnpicklingError:
        reason = ('refused: not plain tensors and containers (the file is corrupt, or holds objects whose '
                  'loading could run code)')
    except EOFError:
        reason = 'empty or truncated file'
    except RuntimeError as exc:
        reason = ('corrupt or truncated archive' if 'zip' in str(exc) or 'archive' in str(exc)
                  else f'unreadable ({_one_line(exc)})')
    except Exception as exc:  # torch.load can raise KeyError, ValueError, ... on arbitrary bytes
        reason = f'unreadable ({type(exc).__name__}: {_one_line(exc)})'
    raise CheckpointError(f'{path}: not a coto_learner file: {reason}')


def read_archive(path: str | Path, kinds: tuple[str, ...] = ('checkpoint', 'policy')) -> dict[str, Any]:
    """Load and validate a coto_learner archive; raise :class:`CheckpointError` on anything else."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f'{path}: is a directory, expected a coto_learner policy or checkpoint file '
                              f'(e.g. {path / "policy.pt"})')
    if not path.is_file():
        raise CheckpointError(f'{path}: no such file')
    with open(path, 'rb') as stream:
        magic = stream.read(4)
    if magic != b'PK\x03\x04':  # torch.save writes a zip archive; anything else cannot be one of ours
        raise CheckpointError(f'{path}: not a coto_learner file (not a torch archive: expected a policy.pt or '
                              f'checkpoint.pt written by coto train or the learner node)')
    outer = _safe_load(path, path)
    if not isinstance(outer, dict) or outer.get('format') != FORMAT:
        raise CheckpointError(f'{path}: not a coto_learner file (foreign content)')
    if outer.get('format_version') != FORMAT_VERSION:
        raise CheckpointError(f'{path}: format version {outer.get("format_version")!r} is not supported '
                              f'(this code reads {FORMAT_VERSION})')
    payload = outer.get('payload')
    if not isinstance(payload, torch.Tensor) or payload.dtype != torch.uint8 or not isinstance(
            outer.get('sha256'), str):
        raise CheckpointError(f'{path}: incomplete coto_learner file (no payload)')
    raw = payload.numpy().tobytes()
    if hashlib.sha256(raw).hexdigest() != outer['sha256']:
        raise CheckpointError(f'{path}: corrupt file (checksum mismatch)')
    data = _safe_load(io.BytesIO(raw), path)
    if not isinstance(data, dict) or data.get('format') != FORMAT:
        raise CheckpointError(f'{path}: not a coto_learner file (foreign payload)')
    if data.get('kind') not in kinds:
        raise CheckpointError(f'{path}: is a {data.get("kind")!r} file, expected {" or ".join(kinds)}')
    for key in ('policy_spec', 'policy_state'):
        if key not in data:
            raise CheckpointError(f'{path}: incomplete file (no {key})')
    return data


def policy_from_archive(data: dict[str, Any], path: str | Path = '<memory>') -> BetaPolicy:
    try:
        with torch.random.fork_rng(devices=[]):  # the initialisation is overwritten: leave the global RNG alone
            policy = BetaPolicy.from_spec(data['policy_spec'])
        policy.load_state_dict(data['policy_state'])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f'{path}: policy does not match its description ({_one_line(exc)})') from None
    return policy.eval()


def load_policy(path: str | Path) -> tuple[BetaPolicy, dict[str, Any]]:
    """A policy (eval mode) from a policy file or a checkpoint, and the archive's other fields."""
    data = read_archive(path)
    return policy_from_archive(data, path), {k: v for k, v in data.items() if k != 'policy_state'}


def save_policy_file(path: str | Path, policy: BetaPolicy, version: int = 0,
                     metadata: dict[str, Any] | None = None) -> None:
    atomic_torch_save({
        'format': FORMAT, 'format_version': FORMAT_VERSION, 'kind': 'policy',
        'policy_spec': policy.spec(), 'policy_state': policy.state_dict(), 'policy_version': int(version),
        'metadata': dict(metadata or {}),
    }, path)


# --- RNG state ---------------------------------------------------------------------------------------------
def capture_rng() -> dict[str, Any]:
    """Global torch, numpy (legacy MT19937) and Python RNG states as weights-only-loadable containers."""
    # The legacy global generator is what third-party code (and old user code) draws from: resume restores it.
    _, key, pos, has_gauss, cached = np.random.get_state(legacy=True)  # noqa: NPY002
    return {'torch': torch.get_rng_state(),
            'numpy': {'key': torch.from_numpy(key.astype(np.int64)), 'pos': int(pos),
                      'has_gauss': int(has_gauss), 'cached_gaussian': float(cached)},
            'python': random.getstate()}


def restore_rng(state: dict[str, Any]) -> None:
    torch.set_rng_state(state['torch'])
    n = state['numpy']
    legacy = ('MT19937', n['key'].numpy().astype(np.uint32), n['pos'], n['has_gauss'], n['cached_gaussian'])
    np.random.set_state(legacy)  # noqa: NPY002
    py = state['python']
    random.setstate((py[0], tuple(py[1]), py[2]))


SNAPSHOT_DIR = 'snapshots'


class Checkpointer:
    """Writes ``checkpoint.pt`` (full state) and ``policy.pt`` (deployment) into a run directory, atomically.

    ``save`` takes the training objects and a free-form ``trainer`` dict (plain containers, numbers, arrays as
    lists or tensors); ``load`` returns the validated archive. The CoTO trainer reuses it unchanged.
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / CHECKPOINT_NAME

    @property
    def policy_path(self) -> Path:
        return self.run_dir / POLICY_NAME

    def exists(self) -> bool:
        return self.checkpoint_path.is_file()

    def save(self, policy: BetaPolicy, algorithm: Any, config: Any, trainer: dict[str, Any],
             policy_version: int, metadata: dict[str, Any] | None = None) -> None:
        atomic_torch_save({
            'format': FORMAT, 'format_version': FORMAT_VERSION, 'kind': 'checkpoint',
            'policy_spec': policy.spec(), 'policy_state': policy.state_dict(), 'policy_version': int(policy_version),
            'algorithm': algorithm.state_dict(), 'config': config.to_dict(), 'trainer': trainer,
            'rng': capture_rng(), 'metadata': dict(metadata or {}),
        }, self.checkpoint_path)
        save_policy_file(self.policy_path, policy, policy_version, metadata)

    def snapshot_path(self, env_steps: int) -> Path:
        return self.run_dir / SNAPSHOT_DIR / f'policy-{int(env_steps):08d}.pt'

    def snapshots(self) -> list[tuple[int, Path]]:
        """The run's policy snapshots as (env steps, path), in training order."""
        found = []
        for path in (self.run_dir / SNAPSHOT_DIR).glob('policy-*.pt'):
            try:
                found.append((int(path.stem.split('-', 1)[1]), path))
            except ValueError:
                continue  # not one of ours
        return sorted(found)

    def save_snapshot(self, policy: BetaPolicy, env_steps: int, policy_version: int,
                      metadata: dict[str, Any] | None = None) -> Path:
        path = self.snapshot_path(env_steps)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_policy_file(path, policy, policy_version, {**dict(metadata or {}), 'env_steps': int(env_steps)})
        return path

    def load(self) -> dict[str, Any]:
        data = read_archive(self.checkpoint_path, kinds=('checkpoint',))
        for key in ('algorithm', 'config', 'trainer', 'rng'):
            if key not in data:
                raise CheckpointError(f'{self.checkpoint_path}: incomplete checkpoint (no {key})')
        return data

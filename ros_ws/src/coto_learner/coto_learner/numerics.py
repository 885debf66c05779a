"""Portable floating point for everything torch computes in coto: the same numbers on every x86-64 CPU.

Why: torch's float32 matrix products run in Intel MKL, which picks a kernel for the CPU it runs on (SSE4.2,
AVX2, AVX-512, AMX, ...). The kernels sum in different orders, so the last bits of a policy's output differ
between CPUs, and 200 closed-loop control steps amplify that to decimetres of an episode's return. MKL's
Conditional Numerical Reproducibility (CNR) in its ``COMPATIBLE`` branch makes MKL use one code path on every
x86-64 CPU (Intel's or AMD's), so results are the same everywhere. Cost (``bench/policy_numerics.py``
measures it, ``results/bench/policy_numerics.json``): one observation's act about as fast as on MKL's own
kernel for the CPU, a batched forward and backward pass (a PPO update) slower (SSE2 products).

How: MKL reads ``MKL_CBWR`` when it is loaded, so :data:`ENV_VAR` is set to ``COMPATIBLE`` by
``coto_learner/__init__.py`` before any module of this package imports torch; :func:`ensure_portable` (called
by :mod:`coto_learner.policy` right after it imports torch, so by every path that acts or trains: evaluation,
the learner node, the in-process arbiter, training rollouts and updates) checks that MKL really is in that
branch, and switches it with ``mkl_cbwr_set`` when torch was imported by someone else first. That works only
before MKL's first computation in the process (oneMKL: "must be called only once, before any other oneMKL
function"; measured: it returns -8, MKL_CBWR_ERR_MODE_CHANGE_FAILURE, after one matrix product), and coto then
warns that its numbers are tied to this CPU. Set ``MKL_CBWR`` yourself (e.g. ``AUTO``: CNR with the CPU's
own kernels, reproducible on one machine only) to opt out: coto warns once and keeps it. :func:`fingerprint`
names the numerics a result was computed with (``coto_cli.eval_cache`` keys evaluations by it).

Measured on an AMD EPYC (AVX2, no AVX-512; oneMKL 2024.2 in torch 2.13): on a non-Intel CPU MKL has only the
``AUTO`` and ``COMPATIBLE`` branches (``mkl_cbwr_set`` returns -3, unsupported branch, for ``AVX2``, ``AVX``,
``SSE4_2``, ``SSE2``; ``MKL_CBWR=AVX2`` silently becomes ``AUTO``) and ignores ``MKL_ENABLE_INSTRUCTIONS``.
``AUTO`` and ``COMPATIBLE`` give the same bits for one observation's act but not for a batch of 2048.

What stays CPU-dependent even so:

* torch's own vectorised kernels (ATen, dispatched by ``ATEN_CPU_CAPABILITY``: ``default``, ``avx2``,
  ``avx512``), which are not MKL's. Measured between ``default`` and ``avx2``: ``softplus`` over 8 or more
  values, ``Beta.log_prob`` and torch's normal sampler (so a new policy's random initial weights) differ in
  the last bits, and so does a batched forward or backward pass (a PPO update, 2048 rows). What a policy
  *does* - one observation's action (the 4 outputs of the actor are fewer than a vector, so every level takes
  the scalar code) and value, deterministic or sampled - has the same bits at every level, and so has every
  evaluation tried (``scripts/check_portability.py``). Evaluations are therefore portable; training (its
  initial weights, log-probabilities and updates) is reproducible on one machine, not across CPUs.
* MKL's own condition: a fixed number of threads (its strict mode, independent of the thread count, exists
  for the AVX2 and AVX-512 branches only, not for ``COMPATIBLE``). coto trains and serves with
  ``torch_threads`` fixed by its config (1); `coto evaluate` keeps torch's default, but one observation's
  products are too small to be split (measured: the same bits with 1 and 2 threads, on 2 cores only).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import warnings
from pathlib import Path
from typing import Any

#: The environment variable MKL reads at load time.
ENV_VAR = 'MKL_CBWR'
#: The branch coto uses: one code path on every x86-64 CPU.
PORTABLE_BRANCH = 'COMPATIBLE'
#: Bump when a change of coto's numerics changes what a policy computes (cached evaluations are keyed by it).
#: 1: MKL in its COMPATIBLE CNR branch (before: whatever kernel MKL picked for the CPU).
NUMERICS_VERSION = 1

# mkl_cbwr.h
_MKL_CBWR_BRANCH = 1
_BRANCH_CODES = {'OFF': 0, 'BRANCH_OFF': 1, 'AUTO': 2, 'COMPATIBLE': 3, 'SSE2': 4, 'SSSE3': 6, 'SSE4_1': 7,
                 'SSE4_2': 8, 'AVX': 9, 'AVX2': 10, 'AVX512_MIC': 11, 'AVX512': 12, 'AVX512_MIC_E1': 13,
                 'AVX512_E1': 14}
_BRANCH_NAMES = {code: name for name, code in _BRANCH_CODES.items()}

_checked: dict[str, Any] = {}


def request_portable_branch() -> None:
    """Ask MKL for the portable branch before it loads (no effect on an MKL already loaded)."""
    os.environ.setdefault(ENV_VAR, PORTABLE_BRANCH)


def _mkl_library(torch_module: Any) -> ctypes.CDLL | None:
    """The library that holds torch's MKL (statically linked into libtorch_cpu), or None without MKL."""
    lib_dir = Path(torch_module.__file__).parent / 'lib'
    for name in ('libtorch_cpu.so', 'libmkl_rt.so', 'libmkl_rt.so.2'):
        path = lib_dir / name
        if path.exists():
            try:
                lib = ctypes.CDLL(str(path))
                lib.mkl_serv_cbwr_get  # noqa: B018 - raises AttributeError when this build has no MKL
                return lib
            except (OSError, AttributeError):
                continue
    return None


def current_branch(torch_module: Any | None = None) -> str | None:
    """MKL's CNR branch now (``'COMPATIBLE'``, ``'BRANCH_OFF'`` when CNR is off, ...), None without MKL."""
    if torch_module is None:
        import torch as torch_module
    lib = _mkl_library(torch_module)
    if lib is None:
        return None
    get = lib.mkl_serv_cbwr_get
    get.restype, get.argtypes = ctypes.c_int, [ctypes.c_int]
    code = int(get(_MKL_CBWR_BRANCH))
    return _BRANCH_NAMES.get(code, f'code {code}')


def ensure_portable(torch_module: Any) -> dict[str, Any]:
    """Make MKL compute in the portable branch (once per process); returns what was found and done.

    Respects a ``MKL_CBWR`` the user set to another value (with one warning). Raises nothing: a torch without
    MKL has no CPU-dependent MKL kernels to pin.
    """
    if _checked:
        return dict(_checked)
    requested = os.environ.get(ENV_VAR, '').strip().upper()
    lib = _mkl_library(torch_module)
    result: dict[str, Any] = {'mkl': lib is not None, 'requested': requested or None}
    if lib is None:
        result['branch'] = None
        _checked.update(result)
        return dict(result)
    branch = current_branch(torch_module)
    if requested and not requested.startswith(PORTABLE_BRANCH):
        warnings.warn(f'{ENV_VAR}={requested} was set by the caller: coto keeps it, so its numbers are '
                      f'reproducible on this CPU only (unset it for {PORTABLE_BRANCH}, the same on every CPU)',
                      RuntimeWarning, stacklevel=2)
    elif branch != PORTABLE_BRANCH:
        # torch (and so MKL) was loaded before coto_learner could set the variable: switch MKL now.
        setter = lib.mkl_serv_cbwr_set
        setter.restype, setter.argtypes = ctypes.c_int, [ctypes.c_int]
        status = int(setter(_BRANCH_CODES[PORTABLE_BRANCH]))
        branch = current_branch(torch_module)
        result['switched'] = status == 0
        if branch != PORTABLE_BRANCH:
            warnings.warn(f'MKL could not be put in its {PORTABLE_BRANCH} branch (mkl_cbwr_set returned '
                          f'{status}; branch {branch}): policy outputs may differ in the last bits on another CPU',
                          RuntimeWarning, stacklevel=2)
    result['branch'] = branch
    result['portable'] = branch == PORTABLE_BRANCH
    _checked.update(result)
    return dict(result)


def _cpu_id() -> str:
    """8 hex digits naming this CPU (model and feature flags), for results tied to it."""
    text = ''
    try:
        info = Path('/proc/cpuinfo').read_text()
        text = '\n'.join(line for line in info.split('\n\n', 1)[0].splitlines()
                         if line.split(':', 1)[0].strip() in ('vendor_id', 'model name', 'flags'))
    except OSError:
        pass
    if not text:
        import platform
        text = f'{platform.machine()} {platform.processor()}'
    return hashlib.sha256(text.encode()).hexdigest()[:8]


def fingerprint(torch_module: Any | None = None) -> str:
    """The numerics this process computes policies with, as a short tag for cache keys.

    ``'cnr1'`` (:data:`NUMERICS_VERSION` 1) when MKL is in the portable branch: the same numbers on every
    x86-64 CPU. Otherwise the branch and this CPU, e.g. ``'mkl-auto-1a2b3c4d'`` or ``'nomkl-1a2b3c4d'``: numbers
    tied to this machine. Calls :func:`ensure_portable` first (once per process), as acting would.
    """
    if torch_module is None:
        import torch as torch_module
    ensure_portable(torch_module)
    branch = current_branch(torch_module)
    if branch == PORTABLE_BRANCH:
        return f'cnr{NUMERICS_VERSION}'
    kind = 'nomkl' if branch is None else 'mkl-' + branch.lower().replace(' ', '')
    return f'{kind}-{_cpu_id()}'


__all__ = ['ENV_VAR', 'PORTABLE_BRANCH', 'NUMERICS_VERSION', 'request_portable_branch', 'current_branch',
           'ensure_portable', 'fingerprint']

"""coto_learner.numerics: MKL in its portable CNR branch, whoever imported torch first, and honest when it is not.

MKL's branch is fixed at its first computation, so every case runs in a fresh interpreter.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

_SRC = Path(__file__).resolve().parents[2]
_PATH = os.pathsep.join(str(_SRC / pkg) for pkg in ('coto_learner', 'coto_sim'))

# A policy with weights and statistics from numpy (torch's own random init is not portable: its normal sampler
# is vectorised per ATEN_CPU_CAPABILITY) acts on 64 observations, deterministically and sampled; the digest
# covers actions and values. (Not the log-probability: Beta.log_prob's last bits follow ATEN_CPU_CAPABILITY,
# measured; no decision depends on it, but a training run does.)
_ACT = """
import hashlib, numpy as np, torch
from coto_learner.policy import BetaPolicy
torch.set_num_threads(1)
policy = BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7])
rng = np.random.default_rng(1)
with torch.no_grad():
    for p in policy.parameters():
        p.copy_(torch.as_tensor(rng.normal(size=tuple(p.shape)) * (0.5 if p.ndim > 1 else 0.1)))
    policy.obs_rms.mean.copy_(torch.as_tensor(rng.normal(size=7)))
    policy.obs_rms.var.copy_(torch.as_tensor(rng.uniform(0.5, 4.0, size=7)))
torch.manual_seed(0)
digest = hashlib.sha256()
for obs in rng.normal(size=(64, 7)) * 3.0:
    for deterministic in (True, False):
        r = policy.act(obs, deterministic=deterministic)
        digest.update(np.asarray(r.action).tobytes() + np.float64(r.value).tobytes())
out['act'] = digest.hexdigest()
"""


def _run(code: str, **env: str) -> dict:
    """Run ``code`` in a fresh interpreter (``out`` is a dict it fills); returns ``out`` and the warnings."""
    prelude = 'import json, warnings\nout = {}\nwarnings.simplefilter("always")\n' \
              'with warnings.catch_warnings(record=True) as caught:\n'
    body = '\n'.join('    ' + line for line in code.strip().splitlines())
    epilogue = '\nout["warnings"] = [str(w.message) for w in caught]\nprint(json.dumps(out))\n'
    environment = {key: value for key, value in os.environ.items()
                   if key not in ('MKL_CBWR', 'MKL_ENABLE_INSTRUCTIONS', 'ATEN_CPU_CAPABILITY')}
    environment['PYTHONPATH'] = _PATH + os.pathsep + environment.get('PYTHONPATH', '')
    environment.update(env)
    done = subprocess.run([sys.executable, '-c', prelude + body + epilogue], env=environment, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _mkl_available() -> bool:
    import torch
    from coto_learner.numerics import current_branch
    return current_branch(torch) is not None


pytestmark = pytest.mark.skipif(not _mkl_available(), reason='this torch has no MKL')

_REPORT = """
import torch
from coto_learner import numerics
out['branch'] = numerics.current_branch(torch)
out['fingerprint'] = numerics.fingerprint(torch)
out['checked'] = numerics.ensure_portable(torch)
out['env'] = __import__('os').environ.get('MKL_CBWR')
"""


def test_importing_coto_learner_asks_mkl_for_the_portable_branch():
    out = _run('import coto_learner.policy' + _REPORT)
    assert out['env'] == 'COMPATIBLE' and out['branch'] == 'COMPATIBLE'
    assert out['fingerprint'] == 'cnr1' and out['checked']['portable'] is True
    assert out['warnings'] == []


def test_torch_imported_first_is_switched_before_its_first_computation():
    out = _run('import torch\nimport coto_learner.policy' + _REPORT)
    assert out['branch'] == 'COMPATIBLE' and out['fingerprint'] == 'cnr1'
    assert out['warnings'] == []


def test_after_mkls_first_computation_the_branch_is_fixed_and_coto_says_so():
    # oneMKL: mkl_cbwr_set "must be called only once, before any other oneMKL function" (it returns -8 here).
    out = _run('import torch\ntorch.ones(2, 2) @ torch.ones(2, 2)\nimport coto_learner.policy' + _REPORT)
    assert out['branch'] == 'BRANCH_OFF' and out['checked']['portable'] is False
    assert out['fingerprint'].startswith('mkl-branch_off-')  # tied to this CPU: never shares a cache entry
    assert any('could not be put in its COMPATIBLE branch' in message for message in out['warnings'])


def test_a_branch_the_caller_chose_is_kept_with_a_warning():
    out = _run('import coto_learner.policy' + _REPORT, MKL_CBWR='AUTO')
    assert out['env'] == 'AUTO' and out['branch'] == 'AUTO'
    assert out['fingerprint'].startswith('mkl-auto-') and out['checked']['portable'] is False
    assert any('MKL_CBWR=AUTO was set by the caller' in message for message in out['warnings'])


@pytest.mark.slow
def test_one_observations_act_gives_the_same_bits_on_every_kernel_path():
    # MKL_ENABLE_INSTRUCTIONS picks MKL's kernels on Intel CPUs (AMD ones ignore it), ATEN_CPU_CAPABILITY
    # torch's own vector kernels on every x86-64 CPU: neither may change what the policy does.
    as_is = _run('import coto_learner' + _ACT)['act']
    lowest = _run('import coto_learner' + _ACT, MKL_ENABLE_INSTRUCTIONS='SSE4_2', ATEN_CPU_CAPABILITY='default')['act']
    assert lowest == as_is

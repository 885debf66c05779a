#!/usr/bin/env python3
"""What portable numerics cost: the policy's act and update with MKL's CNR branch COMPATIBLE vs without.

Usage: ``.venv/bin/python bench/policy_numerics.py [--rounds 5] [--policy results/coto-ppo/policy.pt]``

**Run it on an idle machine**: the figures are times of a few microseconds (one act) to a few milliseconds
(one update-sized pass), which other processes on the cores inflate unevenly. Each variant runs in a fresh
subprocess (MKL's branch is fixed at its first computation, so it cannot change within one process), one
subprocess per variant per round, the variants in a new order every round; per round the ratio to ``off`` is
taken, and the median over rounds is reported, so slow drifts of the load cancel, spikes do not.

Variants (``coto_learner.numerics``):

* ``compatible``: coto's default, MKL in its ``COMPATIBLE`` branch (SSE2 code, the same bits on
  every x86-64 CPU);
* ``off``:        CNR off, MKL's own kernel for this CPU (how coto computed before its portable numerics): torch
  computes once before coto_learner is imported with ``MKL_CBWR`` unset, after which MKL's branch can no longer
  be changed;
* ``auto``:       ``MKL_CBWR=AUTO``, CNR with this CPU's kernels (reproducible on this machine only).

Per variant, with ``torch.set_num_threads(1)`` (``PPOConfig.torch_threads``) and the shipped policy:

* ``act_det_us`` / ``act_sto_us``: one ``BetaPolicy.act`` of a single observation, deterministic (the mode)
  and stochastic (a Beta sample) - what the arbiter and the learner node do every control step;
* ``update_ms``: one forward and backward pass of the PPO loss terms on a batch of 2048 (one rollout; an
  update runs 10 epochs of it in minibatches) - ``BetaPolicy.evaluate`` + ``backward``.

Every figure is the median over blocks of calls. Each subprocess also reports the MKL branch in effect and a
digest of its outputs, so the run shows the variants really computed differently (``compatible`` vs
``off`` differ in the last bits). The last line of the output is one JSON object.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VARIANTS = ('compatible', 'off', 'auto')
FIGURES = ('act_det_us', 'act_sto_us', 'update_ms')


def child(variant: str, policy_file: str, blocks: int) -> dict:
    """Measure one variant in this (fresh) process."""
    if variant == 'off':
        os.environ.pop('MKL_CBWR', None)
        import torch
        torch.ones(2, 2) @ torch.ones(2, 2)  # MKL's first computation, CNR off: its branch is now fixed
    elif variant == 'auto':
        os.environ['MKL_CBWR'] = 'AUTO'
    else:
        os.environ.pop('MKL_CBWR', None)  # coto_learner asks for COMPATIBLE itself
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)  # 'off' and 'auto' are warned about, on purpose
        import numpy as np
        import torch
        from coto_learner import numerics
        from coto_learner.checkpoint import load_policy
    torch.set_num_threads(1)
    policy, _ = load_policy(policy_file)
    policy.eval()
    rng = np.random.default_rng(0)
    observations = rng.normal(size=(2048, policy.obs_dim))
    unit_actions = torch.as_tensor(rng.uniform(0.05, 0.95, size=(2048, policy.act_dim)), dtype=torch.float32)
    obs_batch = torch.as_tensor(observations)
    digest = hashlib.sha256()

    def act(deterministic: bool, n: int) -> float:
        start = time.perf_counter()
        for i in range(n):
            result = policy.act(observations[i % 2048], deterministic=deterministic)
        elapsed = time.perf_counter() - start
        digest.update(np.asarray(result.action).tobytes())
        return elapsed / n

    def update(n: int) -> float:
        start = time.perf_counter()
        for _ in range(n):
            policy.zero_grad(set_to_none=True)
            log_prob, entropy, value = policy.evaluate(obs_batch, unit_actions)
            (-(log_prob.mean()) - 0.01 * entropy.mean() + 0.5 * value.pow(2).mean()).backward()
        elapsed = time.perf_counter() - start
        digest.update(b''.join(p.grad.numpy().tobytes() for p in policy.parameters() if p.grad is not None))
        return elapsed / n

    torch.manual_seed(0)
    act(True, 200), act(False, 200), update(3)  # warm-up
    figures = {name: [] for name in FIGURES}
    for _ in range(blocks):
        figures['act_det_us'].append(1e6 * act(True, 500))
        figures['act_sto_us'].append(1e6 * act(False, 500))
        figures['update_ms'].append(1e3 * update(5))
    return {'variant': variant, 'branch': numerics.current_branch(torch), 'digest': digest.hexdigest()[:16],
            **{name: statistics.median(values) for name, values in figures.items()}}


def run_child(variant: str, args: argparse.Namespace) -> dict:
    env = {key: value for key, value in os.environ.items() if key != 'MKL_CBWR'}
    command = [sys.executable, __file__, '--child', variant, '--policy', str(args.policy),
               '--blocks', str(args.blocks)]
    out = subprocess.run(command, env=env, capture_output=True, text=True, check=True, cwd=REPO).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rounds', type=int, default=5, help='subprocesses per variant (default 5)')
    parser.add_argument('--blocks', type=int, default=7, help='timed blocks per subprocess (default 7)')
    parser.add_argument('--policy', type=Path, default=REPO / 'results' / 'coto-ppo' / 'policy.pt')
    parser.add_argument('--child', choices=VARIANTS, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child, str(args.policy), args.blocks)))
        return

    load_before = os.getloadavg()
    order = random.Random(0)
    rounds = []
    for index in range(args.rounds):
        variants = list(VARIANTS)
        order.shuffle(variants)
        results = {variant: run_child(variant, args) for variant in variants}
        rounds.append(results)
        print(f"round {index + 1}/{args.rounds} ({', '.join(variants)}): " + '; '.join(
            f"{v} {results[v]['act_det_us']:.1f}/{results[v]['act_sto_us']:.1f} us, {results[v]['update_ms']:.2f} ms"
            for v in VARIANTS), flush=True)
    load_after = os.getloadavg()

    summary = {}
    for variant in VARIANTS:
        summary[variant] = {name: round(statistics.median(r[variant][name] for r in rounds), 3) for name in FIGURES}
        summary[variant]['branch'] = sorted({r[variant]['branch'] for r in rounds})
        summary[variant]['digest'] = sorted({r[variant]['digest'] for r in rounds})
    ratios = {variant: {name: round(statistics.median(r[variant][name] / r['off'][name] for r in rounds), 3)
                        for name in FIGURES} for variant in ('compatible', 'auto')}

    print(f'\nload average {load_before[0]:.2f} before, {load_after[0]:.2f} after ({os.cpu_count()} cores); '
          f'median of {args.rounds} rounds, torch 1 thread, {args.policy.relative_to(REPO) if args.policy.is_relative_to(REPO) else args.policy}')
    print(f"{'variant':<11} {'MKL branch':<12} {'act det (us)':>13} {'act sto (us)':>13} {'update 2048 (ms)':>17}"
          f"   ratio to off (det / sto / update)")
    for variant in VARIANTS:
        s = summary[variant]
        ratio = '' if variant == 'off' else ' / '.join(f'{ratios[variant][name]:.3f}' for name in FIGURES)
        print(f"{variant:<11} {','.join(s['branch']):<12} {s['act_det_us']:>13.1f} {s['act_sto_us']:>13.1f} "
              f"{s['update_ms']:>17.3f}   {ratio}")
    same = summary['compatible']['digest'] == summary['off']['digest']
    print(f"outputs of compatible and off {'identical (unexpected)' if same else 'differ in the last bits'}; "
          f"each variant gave {'one digest' if all(len(summary[v]['digest']) == 1 for v in VARIANTS) else 'several digests'} over its rounds")
    print(json.dumps({'bench': 'policy_numerics', 'rounds': args.rounds, 'load_average': [round(load_before[0], 2),
                      round(load_after[0], 2)], 'variants': summary, 'ratio_to_off': ratios}))


if __name__ == '__main__':
    main()

#!/usr/bin/env python3
"""Portability on one machine: the shipped policies' evaluations under every kernel path this CPU can take.

Usage: ``.venv/bin/python scripts/check_portability.py [--trials 3] [--stochastic] [--no-control]``
(exit status 0 when every run gave the same episodes, bit for bit, and they are Table 1's; 1 otherwise).

Another CPU computes the same program with other vector kernels; this script makes this CPU take each kernel
path it supports, in one subprocess per run, and compares. The runs:

* ``baseline``: no variable set (what `coto evaluate` does here);
* ``mkl-<LEVEL>``: ``MKL_ENABLE_INSTRUCTIONS`` = each level the CPU has, of SSE4_2, AVX, AVX2, AVX512 (read from
  /proc/cpuinfo). MKL honours it on Intel CPUs; on AMD ones it is measured to make no difference;
* ``aten-<LEVEL>``: ``ATEN_CPU_CAPABILITY`` = default, avx2, avx512 as the CPU has them: torch's own
  vectorised elementwise kernels, honoured on every x86-64 CPU;
* ``openblas-katmai``: ``OPENBLAS_CORETYPE=Prescott`` (numpy's and casadi's OpenBLAS on their lowest kernels:
  the TO's linear algebra);
* ``lowest``: all of these at their lowest level at once;
* ``control-cnr-off`` (not part of the verdict; ``--no-control`` skips it): torch computes before coto_learner
  is imported, so MKL stays on its CPU-specific kernels. On a CPU where that path differs from the portable
  one it must give other numbers than Table 1, which shows the comparison can fail.

Each run evaluates, deterministically, Table 1's policy cells ``ppo``/``ppo``, ``policy-only``/``coto-ppo``,
``coto``/``coto-ppo``, ``coto``/``ppo`` and the TO, over the first ``--trials`` evaluation seeds through
`coto evaluate`'s code (``--stochastic`` adds the stochastic ``ppo`` and ``policy-only`` cells; not the stochastic
``coto`` cells: ``CoTOController`` samples the policy from torch's global generator, which torch seeds at
random in every process, so those cells differ from run to run even on one machine - measured). Every
episode's return is compared in full (float64) across runs, and to the 1e-6 m that
``results/eval/<cell>/episodes.csv`` keeps (the committed cell, found by ``coto_cli.eval_cache.cache_path``).
The last line of the output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'results'
POLICIES = {'ppo': RESULTS / 'ppo' / 'policy.pt', 'coto-ppo': RESULTS / 'coto-ppo' / 'policy.pt'}
#: Table 1's cells: (mode, whose policy or None for the TO).
CELLS = (('ppo', 'ppo'), ('policy-only', 'coto-ppo'), ('coto', 'coto-ppo'), ('coto', 'ppo'), ('to', None))
#: The variables that pick a kernel path, and the one runs set here.
KNOBS = ('MKL_ENABLE_INSTRUCTIONS', 'ATEN_CPU_CAPABILITY', 'OPENBLAS_CORETYPE', 'MKL_CBWR')


def cpu_flags() -> set[str]:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('flags'):
                return set(line.split(':', 1)[1].split())
    except OSError:
        pass
    return set()


def runs_for(flags: set[str], control: bool) -> list[tuple[str, dict[str, str]]]:
    """(name, environment) of every run for a CPU with these /proc/cpuinfo flags."""
    mkl = [level for level, flag in (('SSE4_2', 'sse4_2'), ('AVX', 'avx'), ('AVX2', 'avx2'), ('AVX512', 'avx512f'))
           if flag in flags]
    aten = ['default'] + (['avx2'] if {'avx2', 'fma'} <= flags else []) + \
        (['avx512'] if {'avx512f', 'avx512bw', 'avx512vl', 'avx512dq'} <= flags else [])
    runs = [('baseline', {})]
    runs += [(f'mkl-{level.lower()}', {'MKL_ENABLE_INSTRUCTIONS': level}) for level in mkl]
    runs += [(f'aten-{level}', {'ATEN_CPU_CAPABILITY': level}) for level in aten]
    runs += [('openblas-katmai', {'OPENBLAS_CORETYPE': 'Prescott'})]
    runs += [('lowest', {'MKL_ENABLE_INSTRUCTIONS': mkl[0] if mkl else 'SSE4_2', 'ATEN_CPU_CAPABILITY': 'default',
                         'OPENBLAS_CORETYPE': 'Prescott'})]
    if control:
        runs += [('control-cnr-off', {'COTO_PORTABILITY_CNR_OFF': '1'})]
    return runs


def child(trials: int, stochastic: bool) -> dict:
    """Evaluate every cell in this process; returns episodes with full-precision returns."""
    if os.environ.get('COTO_PORTABILITY_CNR_OFF'):
        import torch
        torch.ones(2, 2) @ torch.ones(2, 2)  # MKL's first computation with CNR off fixes its branch
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)  # the control run is warned about, on purpose
        import torch
        from coto_learner import numerics
        import coto_learner.policy  # noqa: F401  (what every evaluation imports: puts MKL in its branch)
    from coto_cli.eval_cache import evaluation_args
    from coto_cli.evaluate import build_controller
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv
    from coto_sim.rollout import evaluation_seeds, run_episodes

    cells = {}
    for mode, algo in CELLS:
        # Stochastic coto is not seeded (module doc): only the policy modes, which sample from their own stream.
        for deterministic in (True, False) if stochastic and mode in ('ppo', 'policy-only') else (True,):
            args = evaluation_args(mode, policy=POLICIES[algo] if algo else None, trials=trials,
                                   deterministic=deterministic, no_progress=True)
            env = CarFlagRunEnv(CarFlagRunConfig())
            try:
                results = run_episodes(env, build_controller(args), evaluation_seeds(trials), progress=False)
            finally:
                env.close()
            cells[cell_label(mode, algo, deterministic)] = {
                'mode': mode, 'algo': algo, 'deterministic': deterministic or mode == 'to',
                'episodes': [{'seed': int(r.seed), 'episode_return': float(r.episode_return),
                              'goals_reached': int(r.goals_reached), 'steps': int(r.steps),
                              'policy_share': r.info.get('policy_share')} for r in results]}
    return {'mkl_branch': numerics.current_branch(torch), 'numerics': numerics.fingerprint(torch),
            'aten_capability': torch.backends.cpu.get_cpu_capability(), 'cells': cells}


def cell_label(mode: str, algo: str | None, deterministic: bool) -> str:
    """Table 1's cache label (coto_cli.table1): <mode>-<run or none>-<det|sto>."""
    return f"{mode}-{algo or 'none'}-{'det' if deterministic or mode == 'to' else 'sto'}"


def committed_cell(label: str, mode: str, algo: str | None, deterministic: bool) -> Path:
    from coto_cli.eval_cache import cache_path, evaluation_args

    args = evaluation_args(mode, policy=POLICIES[algo] if algo else None, trials=100, deterministic=deterministic)
    return cache_path(RESULTS / 'eval', args, label=label).with_suffix('') / 'episodes.csv'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--trials', type=int, default=3, help='episodes per cell (default 3)')
    parser.add_argument('--stochastic', action='store_true', help='also the stochastic cells')
    parser.add_argument('--no-control', action='store_true', help='skip the CNR-off control run')
    parser.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.trials, args.stochastic)))
        return 0

    from coto_cli.eval_cache import read_episodes

    flags = cpu_flags()
    runs = runs_for(flags, control=not args.no_control)
    model = next((line.split(':', 1)[1].strip() for line in Path('/proc/cpuinfo').read_text().splitlines()
                  if line.startswith('model name')), 'unknown CPU') if Path('/proc/cpuinfo').exists() else 'unknown CPU'
    print(f'{model}: {len(runs)} runs of {args.trials} episodes per cell', flush=True)
    outputs = {}
    for name, extra in runs:
        env = {key: value for key, value in os.environ.items() if key not in KNOBS}
        env.update(extra)
        with tempfile.TemporaryDirectory() as tmp:
            command = [sys.executable, __file__, '--child', '--trials', str(args.trials)]
            command += ['--stochastic'] if args.stochastic else []
            done = subprocess.run(command, env=env, capture_output=True, text=True, cwd=tmp)
        if done.returncode != 0:
            print(done.stderr, file=sys.stderr)
            raise SystemExit(f'run {name} failed (exit {done.returncode})')
        outputs[name] = json.loads(done.stdout.strip().splitlines()[-1])
        print(f"  {name:<16} {' '.join(f'{k}={v}' for k, v in extra.items()) or '(nothing set)':<70} "
              f"MKL {outputs[name]['mkl_branch']}, ATen {outputs[name]['aten_capability']}", flush=True)

    baseline = outputs['baseline']['cells']
    verdict, report = True, {}
    for label, cell in baseline.items():
        committed_path = committed_cell(label, cell['mode'], cell['algo'], cell['deterministic'])
        committed = read_episodes(committed_path)[:args.trials] if committed_path.is_file() else None
        row = {}
        for name in outputs:
            episodes = outputs[name]['cells'][label]['episodes']
            same_bits = episodes == cell['episodes']
            as_table = committed is not None and [(e['seed'], f"{e['episode_return']:.6f}") for e in episodes] == \
                [(e['seed'], f"{e['episode_return']:.6f}") for e in committed]
            row[name] = {'same_bits_as_baseline': same_bits, 'equals_table': as_table}
            if not name.startswith('control'):
                verdict &= same_bits and as_table
        report[label] = {'committed': str(committed_path.relative_to(REPO)) if committed is not None else None,
                         'returns': [round(e['episode_return'], 6) for e in cell['episodes']], 'runs': row}

    names = list(outputs)
    print(f"\n{'cell':<22} {'baseline returns (m)':<34} " + ' '.join(f'{n[:16]:>16}' for n in names))
    for label, info in report.items():
        marks = []
        for name in names:
            r = info['runs'][name]
            marks.append('bits differ' if not r['same_bits_as_baseline'] else
                         '= table' if r['equals_table'] else
                         'no table cell' if info['committed'] is None else 'table differs')
        print(f"{label:<22} {' '.join(f'{x:.6f}' for x in info['returns']):<34} " +
              ' '.join(f'{m:>16}' for m in marks))
    control = outputs.get('control-cnr-off')
    if control is not None:
        differ = [label for label in report if not report[label]['runs']['control-cnr-off']['equals_table']]
        print(f"\ncontrol (CNR off, MKL {control['mkl_branch']}): {len(differ)} of {len(report)} cells differ from "
              f"the table ({', '.join(differ) or 'none'}){'' if differ else ': on this CPU the comparison cannot fail'}")
    checked = [name for name in names if not name.startswith('control')]
    differing = sorted({name for info in report.values() for name in checked
                        if not info['runs'][name]['same_bits_as_baseline']})
    off_table = sorted(label for label, info in report.items() if not info['runs']['baseline']['equals_table'])
    if verdict:
        print(f'\nPORTABLE: all {len(checked)} runs gave the same episodes, bit for bit, and they are Table 1\'s')
    else:
        print(f"\nNOT PORTABLE: runs whose bits differ: {', '.join(differing) or 'none'}; cells unlike Table 1 "
              f"(or missing): {', '.join(off_table) or 'none'}")
    print(json.dumps({'cpu': model, 'portable': verdict, 'trials': args.trials, 'bits_differ': differing,
                      'unlike_table': off_table,
                      'runs': {name: {'env': extra, 'mkl_branch': outputs[name]['mkl_branch'],
                                      'aten_capability': outputs[name]['aten_capability']} for name, extra in runs},
                      'cells': {label: {'committed': info['committed'], 'returns': info['returns']}
                                for label, info in report.items()},
                      'control_differs_from_table': None if control is None else differ}))
    return 0 if verdict else 1


if __name__ == '__main__':
    sys.exit(main())

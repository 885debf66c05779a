#!/usr/bin/env python3
"""CPU time per control step of each process of a lock-step graph (sim, planner and its solver worker, learner,
arbiter): what a step costs the machine, as opposed to how long it takes.

Throughput of a lock-step graph on a shared 2-core machine is noisy (``bench/coto.py``: +-15 % between runs of
the same code); CPU time per step is much less so, and it is what K groups on one machine compete for. Method:
``scripts/launch_graph.sh --no-record`` runs the graph twice, for ``--short`` and ``--long`` episodes (200 steps
each), reading every node process's user + system CPU time (``/proc/PID/stat``) until it exits; the difference
of the two runs divided by the difference in steps removes start-up (imports, the solver's build, discovery).

    python bench/graph_cpu.py [--short 2] [--long 8] [--out FILE.json]

Every ROS process gets LOCALHOST discovery and this process's ``ROS_DOMAIN_ID`` (default 97). The last line of
the output is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STEPS_PER_EPISODE = 200
#: The command-line fragments that name a graph process (the solver worker is the planner's child).
ROLES = {'sim': 'coto_sim/sim', 'planner': 'coto_planner/planner', 'solver worker': 'coto_planner.solver_worker',
         'learner': 'coto_learner/learner', 'arbiter': 'coto_arbiter/arbiter'}
CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float | None:
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS    # utime, stime (fields 14 and 15 of stat)


def graph_processes() -> dict[int, str]:
    found = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            command = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
        except OSError:
            continue
        for role, fragment in ROLES.items():
            if fragment in command and 'graph_cpu' not in command:
                found[int(entry.name)] = role
    return found


def run_graph(episodes: int, timeout_s: float) -> dict[str, float]:
    """CPU seconds of each role over a lock-step graph run of ``episodes`` episodes."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=os.environ.get('ROS_DOMAIN_ID', '97'))
    launcher = subprocess.Popen(['bash', str(REPO / 'scripts' / 'launch_graph.sh'), '--episodes', str(episodes),
                                 '--no-record'], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
    last: dict[int, tuple[str, float]] = {}
    deadline = time.monotonic() + timeout_s
    while launcher.poll() is None:
        if time.monotonic() > deadline:
            launcher.terminate()
            raise RuntimeError(f'the graph did not finish {episodes} episodes within {timeout_s:.0f} s')
        for pid, role in graph_processes().items():
            seconds = cpu_seconds(pid)
            if seconds is not None:
                last[pid] = (role, seconds)
        time.sleep(0.2)
    output = launcher.stdout.read()
    if launcher.returncode != 0:
        raise RuntimeError(f'launch_graph exited with {launcher.returncode}:\n{output[-2000:]}')
    totals: dict[str, float] = {}
    for role, seconds in last.values():
        totals[role] = totals.get(role, 0.0) + seconds
    missing = set(ROLES) - set(totals)
    if missing:
        raise RuntimeError(f'no CPU time read for {sorted(missing)}')
    return totals


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--short', type=int, default=2, help='episodes of the short run (>= 1)')
    parser.add_argument('--long', type=int, default=8, help='episodes of the long run (> --short)')
    parser.add_argument('--out', help='also write the JSON here')
    args = parser.parse_args(argv)
    if not 1 <= args.short < args.long:
        parser.error('need 1 <= --short < --long')
    print(f'graph CPU per step: lock-step graph, {args.short} and {args.long} episodes, load average '
          f'{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores', flush=True)
    short = run_graph(args.short, timeout_s=120 + 30 * args.short)
    long = run_graph(args.long, timeout_s=120 + 30 * args.long)
    steps = (args.long - args.short) * STEPS_PER_EPISODE
    per_step_ms = {role: 1e3 * (long[role] - short[role]) / steps for role in ROLES}
    total = sum(per_step_ms.values())
    for role, ms in per_step_ms.items():
        print(f'  {role:14s} {ms:6.2f} ms CPU per step')
    print(f'  {"all":14s} {total:6.2f} ms CPU per step')
    result = {'bench': 'graph_cpu', 'short_episodes': args.short, 'long_episodes': args.long,
              'cpu_ms_per_step': {role: round(ms, 3) for role, ms in per_step_ms.items()},
              'cpu_ms_per_step_total': round(total, 3), 'load_average_end': round(os.getloadavg()[0], 2),
              'cores': os.cpu_count()}
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + '\n')
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""`coto study` end to end on a local Ray: the smoke study (studies/smoke.yaml, 2 variants x 2 seeds x 512 steps)
is SIGKILLed mid-way, run again to the end, and run a third time. Phase times are printed (pytest -s).

Checked: the resumed trial ends bit for bit where an uninterrupted run of it ends (so the table is the one an
uninterrupted study makes); the third run trains nothing, redoes only the one evaluation removed from the cache
(as a Ray task) and writes the same table; Ray and every trial listen on loopback only and connect to nothing
else; no process of any of the three Ray sessions outlives its study.
"""
import hashlib
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
STUDY = REPO / 'studies' / 'smoke.yaml'
LISTEN = '0A'
UNCONNECTED = ('0.0.0.0', '::')  # the remote address of a listening socket

pytestmark = pytest.mark.slow


def _address(text: str, v6: bool) -> tuple[str, int]:
    address, port = text.split(':')
    raw = bytes.fromhex(address)
    if v6:
        ip = socket.inet_ntop(socket.AF_INET6, b''.join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
    else:
        ip = socket.inet_ntoa(struct.pack('<I', int(address, 16)))
    return ip, int(port, 16)


def _tcp_sockets(path: str, v6: bool) -> dict[str, tuple[str, tuple[str, int], tuple[str, int]]]:
    """inode -> (state, local address, remote address) of the TCP sockets in /proc/net/tcp or tcp6."""
    found = {}
    try:
        lines = Path(path).read_text().splitlines()[1:]
    except OSError:
        return found
    for line in lines:
        fields = line.split()
        found[fields[9]] = (fields[3], _address(fields[1], v6), _address(fields[2], v6))
    return found


def descendants(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / 'stat').read_text().rsplit(')', 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = set(), [root]
    while todo:
        pid = todo.pop()
        for child in children.get(pid, []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found | {root}


def sockets_of(pids: set[int]) -> list[tuple[str, str, int, str, int]]:
    """(state, local address, local port, remote address, pid) of every TCP socket that one of ``pids`` holds."""
    sockets = {**_tcp_sockets('/proc/net/tcp', False), **_tcp_sockets('/proc/net/tcp6', True)}
    found = []
    for pid in pids:
        try:
            fds = os.listdir(f'/proc/{pid}/fd')
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f'/proc/{pid}/fd/{fd}')
            except OSError:
                continue
            if target.startswith('socket:[') and target[8:-1] in sockets:
                state, (ip, port), (remote, _) = sockets[target[8:-1]]
                found.append((state, ip, port, remote, pid))
    return found


def is_loopback(address: str) -> bool:
    return address.startswith('127.') or address in ('::1', '::ffff:127.0.0.1') or address.startswith('::ffff:127.')


def session_processes(session_dir: str) -> list[int]:
    """Processes of a Ray session (its directory in their command line or among their open files)."""
    from coto_cli.study_ray import uses_session

    return [int(e.name) for e in Path('/proc').iterdir()
            if e.name.isdigit() and int(e.name) != os.getpid() and uses_session(int(e.name), session_dir)]


def wait_gone(session_dir: str, seconds: float) -> list[int]:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and session_processes(session_dir):
        time.sleep(0.5)
    return session_processes(session_dir)


def progress_rows(run_dir: Path) -> int:
    try:
        return max(0, len((run_dir / 'progress.csv').read_text().splitlines()) - 1)
    except OSError:
        return 0


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def report_files(report: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(report.iterdir()) if p.suffix in ('.md', '.csv', '.json')}


def run_watching_sockets(command, cwd, log, stop_when=None, timeout=420.0):
    """Run the study, sampling its process tree's TCP sockets; SIGKILL it once ``stop_when()`` is true."""
    seen = []
    with open(log, 'w') as handle:
        proc = subprocess.Popen(command, cwd=cwd, stdout=handle, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + timeout
        try:
            while proc.poll() is None:
                assert time.monotonic() < deadline, (f'the study took longer than {timeout} s: '
                                                     f'{Path(log).read_text()[-2000:]}')
                seen += sockets_of(descendants(proc.pid))
                if stop_when is not None and stop_when():
                    proc.send_signal(signal.SIGKILL)
                    proc.wait()
                    return proc.returncode, seen, True
                time.sleep(0.3)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return proc.returncode, seen, False


@pytest.mark.timeout(600)
def test_smoke_study_killed_resumed_and_rerun(tmp_path):
    out = tmp_path / 'smoke'
    command = [sys.executable, '-m', 'coto_cli.main', 'study', str(STUDY), '--out', str(out), '--no-progress']
    sessions = []
    by_hand_run = None
    started = time.monotonic()

    def phase(name):
        print(f'{name}: {time.monotonic() - started:.0f} s after the start (load average {os.getloadavg()[0]:.1f})')

    try:
        # 1. Kill the study (SIGKILL, the driver only) once the CoTO-PPO trial of seed 0 is one update in.
        coto_s0 = out / 'coto-s0'
        code, seen, killed = run_watching_sockets(
            command, tmp_path, tmp_path / 'run1.log',
            stop_when=lambda: (coto_s0 / 'checkpoint.pt').is_file() and 1 <= progress_rows(coto_s0) < 4)
        assert killed, (f'the study ended (exit {code}) before it could be killed: '
                        f'{(tmp_path / "run1.log").read_text()[-2000:]}')
        sessions.append(json.loads((out / 'study' / 'ray-session.json').read_text())['session_dir'])
        killed_at = progress_rows(coto_s0)
        phase(f'killed at {killed_at} updates of coto-s0')
        time.sleep(2.0)
        left_by_the_kill = session_processes(sessions[0])  # Ray's agents outlive a SIGKILLed driver

        # The uninterrupted reference of the killed trial, made meanwhile by the `coto train` command the study
        # gives for it (study/trials.json), for step 3.
        reference = tmp_path / 'uninterrupted'
        trial = next(t for t in json.loads((out / 'study' / 'trials.json').read_text()) if t['trial'] == 'coto-s0')
        by_hand = trial['command'].split()
        by_hand[by_hand.index('--out') + 1] = str(reference)
        reference_log = (tmp_path / 'uninterrupted.log').open('w')
        by_hand_run = subprocess.Popen([sys.executable, '-m', 'coto_cli.main', *by_hand[1:], '--no-progress'],
                                       cwd=tmp_path, stdout=reference_log, stderr=subprocess.STDOUT)

        # 2. The same command again: resumes the unfinished trials and finishes the study.
        code, seen2, _ = run_watching_sockets(command, tmp_path, tmp_path / 'run2.log')
        log = (tmp_path / 'run2.log').read_text()
        assert code == 0, log[-3000:]
        phase('resumed study finished')
        sessions.append(json.loads((out / 'study' / 'ray-session.json').read_text())['session_dir'])
        assert sessions[0] != sessions[1]
        states = {t['trial']: t['state'] for t in json.loads((out / 'study' / 'trials.json').read_text())}
        assert states['coto-s0'] == 'resume', states
        summary = json.loads(log.strip().splitlines()[-1])
        assert summary['finished'] and summary['trials'] == 4

        # Ray and the trials listened on loopback only (and did listen: the check is not empty), and every
        # connection they made was to loopback.
        sockets = set(seen + seen2)
        listening = {s for s in sockets if s[0] == LISTEN}
        assert listening, 'no listening socket of the study was seen'
        assert all(is_loopback(ip) for _, ip, _, _, _ in listening), sorted(listening)
        assert all(is_loopback(remote) or remote in UNCONNECTED for _, _, _, remote, _ in sockets), sorted(sockets)
        # The killed run's leftovers were ended by the second run; the second run's Ray ended with it.
        assert wait_gone(sessions[0], 5) == [], f'left by the kill: {left_by_the_kill}'
        assert wait_gone(sessions[1], 30) == []

        # The report: a table per point (0, 384 and the final policy at 512 steps) with CSV and JSON, figures with data.
        report = out / 'report'
        for stem in ('table-000000000', 'table-000000384', 'table-000000512'):
            for suffix in ('.md', '.csv', '.json'):
                assert (report / (stem + suffix)).is_file(), stem + suffix
        for stem in ('training_reward', 'evaluated_return'):
            for suffix in ('.png', '.csv', '.json'):
                assert (report / (stem + suffix)).stat().st_size > 0
        final = json.loads((report / 'table-000000512.json').read_text())['rows']
        coto = next(row for row in final if row['variant'] == 'coto')
        assert coto['seeds'] == 2 and coto['det_return_n'] == 2 and coto['det_minus_ppo_n'] == 2
        assert coto['det_minus_to_n'] == 2 and coto['never_worse_snapshots'] == 6 and coto['steps_per_s'] > 0

        # 3. The resumed trial ended exactly where the uninterrupted run by hand ends: same policies.
        assert by_hand_run.wait(timeout=300) == 0, (tmp_path / 'uninterrupted.log').read_text()[-2000:]
        assert 1 <= killed_at < 4
        phase('uninterrupted reference trained')
        assert sha256(reference / 'policy.pt') == sha256(coto_s0 / 'policy.pt')
        assert sorted(p.name for p in (reference / 'snapshots').iterdir()) == sorted(
            p.name for p in (coto_s0 / 'snapshots').iterdir())
        for snapshot in (reference / 'snapshots').iterdir():
            assert sha256(snapshot) == sha256(coto_s0 / 'snapshots' / snapshot.name)

        # 4. Once more, with one cached evaluation removed: nothing to train, that one evaluation redone (a Ray
        # task), the same table.
        before = report_files(report)
        dropped = sorted((out / 'eval').glob('coto-det-*.json'))[0]
        dropped.unlink()
        shutil.rmtree(dropped.with_suffix(''))
        result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr[-3000:]
        again = json.loads(result.stdout.strip().splitlines()[-1])
        assert (again['trained_now'], again['evaluated_now']) == (0, 1)
        assert dropped.is_file()
        assert report_files(report) == before
        sessions.append(json.loads((out / 'study' / 'ray-session.json').read_text())['session_dir'])
        assert wait_gone(sessions[2], 30) == []
        phase('third run finished')
    finally:
        if by_hand_run is not None and by_hand_run.poll() is None:
            by_hand_run.kill()
            by_hand_run.wait()
        for session in sessions:  # never leave a Ray process behind, whatever failed above
            for pid in session_processes(session):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


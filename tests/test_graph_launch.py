"""``scripts/launch_graph.sh``: the whole graph from a YAML config, stopped by Ctrl-C with nothing left behind.

Two namespaced groups (sim + planner + arbiter each) feed one learner, the recorder records; once both
arbiters have finished an episode (their logs say so), SIGINT goes to the launcher's process group, as a
terminal's Ctrl-C does. Then every process it started must be gone, no process may still run with this
launch's parameter files, no new ``/dev/shm`` file may be left that no live process holds, and the recording
must be finalised. This process opens no DDS participant meanwhile, so every new shared-memory file is the
graph's - except two it makes itself: one it holds open, which the launcher must leave alone (another graph's
lock file), and an orphan, which it must remove.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from test_graph_support import REPO, START_TIMEOUT, make_policy_file

pytestmark = pytest.mark.graph

LAUNCH = REPO / 'scripts' / 'launch_graph.sh'
GROUPS = 2
STOP_TIMEOUT = 90.0          # the launcher gives each process up to 10 s before SIGKILL


def shm_files() -> set[str]:
    return set(os.listdir('/dev/shm'))


def held_shm_files() -> set[str]:
    """/dev/shm files some live process maps or has open."""
    held = set()
    for pid in filter(str.isdigit, os.listdir('/proc')):
        try:
            with open(f'/proc/{pid}/maps') as maps:
                held.update(m.group(1) for m in re.finditer(r'/dev/shm/(\S+)', maps.read()))
            for fd in os.listdir(f'/proc/{pid}/fd'):
                target = os.readlink(f'/proc/{pid}/fd/{fd}')
                if target.startswith('/dev/shm/'):
                    held.add(target[len('/dev/shm/'):])
        except OSError:          # the process ended meanwhile, or is not ours to read
            continue
    return held


def running(pid: int) -> bool:
    """Alive and not a zombie."""
    try:
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def processes_mentioning(text: str) -> list[str]:
    found = []
    for pid in filter(str.isdigit, os.listdir('/proc')):
        try:
            with open(f'/proc/{pid}/cmdline', 'rb') as cmdline:
                command = cmdline.read().replace(b'\0', b' ').decode(errors='replace')
        except OSError:
            continue
        if text in command and running(int(pid)):
            found.append(f'{pid}: {command}')
    return found


def test_ctrl_c_stops_the_whole_graph_and_leaves_nothing_behind(tmp_path):
    config = tmp_path / 'graph.yaml'
    config.write_text(yaml.safe_dump({
        'graph': {'groups': GROUPS, 'lock_step': True, 'episodes': 0, 'first_seed': 1_000_000_000,
                  'policy_file': str(make_policy_file(tmp_path / 'policy.pt')), 'record': True,
                  'record_dir': str(tmp_path / 'record')},
        'sim': {'ros__parameters': {'env': {'episode_steps': 20}}},
        'arbiter': {'ros__parameters': {'deterministic': True}},
    }))
    shm_before = shm_files()
    output = tmp_path / 'launch.log'
    with open(output, 'w') as log:
        launcher = subprocess.Popen(['bash', str(LAUNCH), str(config)], stdout=log, stderr=subprocess.STDOUT,
                                    start_new_session=True, cwd=REPO)
    try:
        started: dict[str, int] = {}
        expected = {'recorder', 'learner'} | {f'g{g}/{n}' for g in range(GROUPS) for n in ('sim', 'planner', 'arbiter')}
        deadline = time.monotonic() + START_TIMEOUT
        while len(started) < len(expected) and launcher.poll() is None and time.monotonic() < deadline:
            started = {m.group(1): int(m.group(2)) for m in
                       re.finditer(r'^\[launch\] (\S+) \(pid (\d+)\)', output.read_text(), re.M)}
            time.sleep(0.05)      # the launcher's output file: no event to wait on
        assert set(started) == expected, output.read_text()[-4000:]
        run_dir = Path(re.search(r'--params-file (\S+)/params/', output.read_text()).group(1))
        arbiter_logs = [run_dir / 'logs' / f'g{g}_arbiter.log' for g in range(GROUPS)]

        def episodes_done() -> bool:
            return all(log.exists() and 'episode 1 ' in log.read_text() for log in arbiter_logs)
        while not episodes_done() and launcher.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert episodes_done() and launcher.poll() is None, \
            f'the graph did not run:\n{output.read_text()[-4000:]}'
        assert all(running(pid) for pid in started.values())

        # Shared-memory files that appear meanwhile: one a live process keeps open (as Fast DDS keeps its *_el
        # lock files: open, not mapped) must survive the launcher's clean-up; an orphan must not.
        held_path = Path(f'/dev/shm/fastrtps_coto_launch_test_{os.getpid()}_el')
        orphan_path = Path(f'/dev/shm/fastrtps_coto_launch_test_{os.getpid()}_orphan')
        held_file = open(held_path, 'w')
        orphan_path.touch()

        os.killpg(launcher.pid, signal.SIGINT)        # Ctrl-C
        code = launcher.wait(timeout=STOP_TIMEOUT)
        assert held_path.exists(), 'the launcher deleted a shared-memory file a live process holds open'
        assert not orphan_path.exists(), 'the launcher left a new, unheld shared-memory file'
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
        for path in (Path(f'/dev/shm/fastrtps_coto_launch_test_{os.getpid()}_el'),
                     Path(f'/dev/shm/fastrtps_coto_launch_test_{os.getpid()}_orphan')):
            path.unlink(missing_ok=True)
        if 'held_file' in locals():
            held_file.close()
    text = output.read_text()
    assert code == 130, text[-4000:]
    assert 'ignored SIGINT' not in text, text[-4000:]          # nobody needed a SIGKILL
    assert [name for name, pid in started.items() if running(pid)] == []
    assert processes_mentioning(str(run_dir)) == []
    left = (shm_files() - shm_before) - held_shm_files()
    assert left == set(), f'/dev/shm files left behind: {sorted(left)}'
    # The recorder was stopped last and finalised its file.
    counts = json.loads((tmp_path / 'record' / 'counts.json').read_text())
    assert counts['finalized']
    assert all(counts['message_counts'].get(f'/g{g}/decision', 0) >= 20 for g in range(GROUPS))
    # One learner answered both groups (their act is remapped to /act).
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(counts['path'], 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        answered = {channel.topic for _, channel, _, decision in reader.iter_decoded_messages(
            topics=[f'/g{g}/decision' for g in range(GROUPS)]) if decision.rl_available}
    assert answered == {f'/g{g}/decision' for g in range(GROUPS)}

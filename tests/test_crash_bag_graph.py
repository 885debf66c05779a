"""MCAP crash safety in the launched real-time graph (`scripts/launch_graph.sh --real-time`).

Two recorders record the same running graph: the launcher's own, finalised by the launcher's Ctrl-C
handling (arbiters first, recorder last), and a second one SIGKILLed while messages flow. Then:

* the finalised file has its summary, statistics, chunk and message indexes, the rosbag2 metadata, a
  counts sidecar equal to what it holds, and every topic of the graph; and what it holds is what was
  published: the sim publishes odom, car_state, observation and goal together with one stamp per control
  step, and their stamps agree topic for topic over the recording, step_feedback counts the steps without a
  gap, and every command has its decision record (and every decision that commanded, its command);
* the killed file is readable up to its last complete chunk: every message that was readable on disk before
  the kill still is, the incomplete tail is skipped, `coto_bag.rosbag2_mcap.recover` turns the readable part
  into a finalised file, and each recovered message is byte for byte the one the other recorder holds.

(tests/test_bag_recorder.py covers a lone recorder with SIGINT, SIGTERM and SIGKILL; tests/test_graph_launch.py
the lock-step launcher's Ctrl-C with nothing left behind. This is the real-time graph under both.)
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
from collections import defaultdict
from pathlib import Path

import pytest
import yaml

pytest.importorskip('rclpy')
from mcap.reader import NonSeekingReader, make_reader  # noqa: E402

from coto_bag.rosbag2_mcap import Rosbag2McapReader, recover  # noqa: E402
from graph_harness import (REPO, NodeProcess, node_environment, stamp_seconds, wait_until,  # noqa: E402
                           write_fresh_policy)

pytestmark = [pytest.mark.graph, pytest.mark.slow]

LAUNCH = REPO / 'scripts' / 'launch_graph.sh'
START_TIMEOUT = 90.0
#: Control steps the finalised recording must hold in the window all its topics were recorded in.
MIN_STEPS = 40
#: Every topic of a one-group real-time graph (the learner, in the root namespace, serves the groups' remapped
#: act and takes their transitions on /transition).
GRAPH_TOPICS = {f'/g0/{name}' for name in ('odom', 'goal', 'observation', 'car_state', 'step_feedback', 'cmd',
                                          'decision', 'planned_path')} | {'/transition', '/learner_status'}
SIM_TOPICS = ('/g0/odom', '/g0/car_state', '/g0/observation', '/g0/goal')


def readable(path: Path) -> list:
    if not path.exists() or path.stat().st_size == 0:
        return []
    try:
        return list(Rosbag2McapReader(path).messages())
    except ValueError:   # not even a header yet
        return []


def decode(path: Path, topics) -> dict[str, list]:
    """Decoded messages per topic (mcap_ros2 from the schema text, as any MCAP tool would)."""
    reader = Rosbag2McapReader(path)
    decoded = defaultdict(list)
    for message, value in reader.decoded_messages(lambda topic: topic in topics):
        decoded[message.channel.topic].append(value)
    return decoded


def common_window(stamps: dict[str, list[float]]) -> dict[str, list[float]]:
    """Each series cut to the time all of them were being recorded.

    The recorder subscribes to each topic when it discovers that topic's publisher, so two topics published
    together start (and, with the publisher's shutdown, end) at slightly different messages in the file.
    """
    low, high = max(s[0] for s in stamps.values()), min(s[-1] for s in stamps.values())
    return {name: sorted(t for t in values if low <= t <= high) for name, values in stamps.items()}


def test_real_time_graph_recording_survives_ctrl_c_and_sigkill(tmp_path):
    record_dir = tmp_path / 'record'
    config = tmp_path / 'graph.yaml'
    config.write_text(yaml.safe_dump({
        'graph': {'groups': 1, 'lock_step': False, 'policy_file': str(write_fresh_policy(tmp_path / 'policy.pt')),
                  'record': True, 'record_dir': str(record_dir)},
        'arbiter': {'ros__parameters': {'deterministic': True}},
        # Small chunks, flushed often: a SIGKILL loses at most the open one.
        'recorder': {'ros__parameters': {'chunk_size': 16384, 'flush_interval': 0.25}},
    }))
    output = tmp_path / 'launch.log'
    with open(output, 'w') as log:
        launcher = subprocess.Popen(['bash', str(LAUNCH), str(config)], stdout=log, stderr=subprocess.STDOUT,
                                    start_new_session=True, cwd=REPO)
    killed_path = tmp_path / 'killed.mcap'
    # The recorder we kill, exactly as the launcher starts its own; UDP only, so SIGKILL leaves no /dev/shm files.
    victim = NodeProcess('killed_recorder', 'recorder', [
        '-r', '__node:=killed_recorder', '-p', f'output:={killed_path}', '-p', 'chunk_size:=16384',
        '-p', 'flush_interval:=0.25'], tmp_path, env=node_environment(udp_only=True))
    main_path = record_dir / 'graph.mcap'
    try:
        victim.start()

        def running_on_disk(path: Path) -> bool:
            """The whole graph is up (the learner answers: the arbiter simulates both candidates and publishes
            transitions) and the file shows it."""
            topics = [m.channel.topic for m in readable(path)]
            return topics.count('/transition') >= 20 and '/learner_status' in topics
        assert wait_until(lambda: running_on_disk(killed_path) and running_on_disk(main_path),
                          START_TIMEOUT, poll=0.25), output.read_text()[-4000:] + victim.log()[-2000:]
        assert launcher.poll() is None, output.read_text()[-4000:]
        # At a random moment within the next second (as long as it keeps recording): whatever was readable
        # then must survive the kill.
        assert not wait_until(lambda: not victim.alive, random.uniform(0.0, 1.0)), victim.log()[-2000:]
        before_kill = readable(killed_path)
        victim.kill()
        # The graph runs on (it must: a recorder dying is no reason to stop) until the launcher's recorder holds
        # enough steps to compare (counted, not timed: a slow machine takes longer), then Ctrl-C.
        def recorded_steps() -> int:
            topics = [m.channel.topic for m in readable(main_path)]
            return min(topics.count('/g0/cmd'), topics.count('/g0/observation'))
        assert wait_until(lambda: launcher.poll() is not None or recorded_steps() >= MIN_STEPS + 20,
                          START_TIMEOUT, poll=0.25), output.read_text()[-4000:]
        assert launcher.poll() is None, output.read_text()[-4000:]
        os.killpg(launcher.pid, signal.SIGINT)
        code = launcher.wait(timeout=90.0)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
        if victim.alive:
            victim.kill()
    text = output.read_text()
    assert code == 130 and 'ignored SIGINT' not in text, text[-4000:]

    # ---- the finalised recording
    with open(main_path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics is not None and summary.chunk_indexes
    assert all(index.message_index_offsets for index in summary.chunk_indexes), 'chunks without message index'
    assert main_path.read_bytes()[-8:] == b'\x89MCAP0\r\n'
    reader = Rosbag2McapReader(main_path)
    assert reader.finalized and reader.profile == 'ros2'
    counts = reader.message_counts()
    sidecar = json.loads((record_dir / 'counts.json').read_text())
    assert sidecar['finalized'] and sidecar['message_counts'] == counts
    assert reader.bag_metadata()['message_count'] == sum(counts.values())
    assert GRAPH_TOPICS <= set(counts), sorted(GRAPH_TOPICS - set(counts))
    assert all(counts[topic] > 0 for topic in GRAPH_TOPICS), counts

    decoded = decode(main_path, set(SIM_TOPICS) | {'/g0/step_feedback', '/g0/cmd', '/g0/decision'})
    window = common_window({topic: [stamp_seconds(m.header.stamp) for m in decoded[topic]] for topic in SIM_TOPICS})
    assert len(window['/g0/observation']) >= MIN_STEPS
    assert all(values == window['/g0/observation'] for values in window.values()), \
        {topic: len(values) for topic, values in window.items()}
    feedback = decoded['/g0/step_feedback']
    for previous, current in zip(feedback, feedback[1:]):
        same_episode = current.episode == previous.episode
        assert (same_episode and current.step == previous.step + 1) or (not same_episode and current.step == 1), \
            f'step_feedback gap: {previous.episode}/{previous.step} -> {current.episode}/{current.step}'
    commands = common_window({
        'cmd': [stamp_seconds(c.header.stamp) for c in decoded['/g0/cmd']],
        'decision': [stamp_seconds(d.executed.header.stamp) for d in decoded['/g0/decision'] if d.winner != 0]})
    assert len(commands['cmd']) >= MIN_STEPS
    assert commands['cmd'] == commands['decision'], (len(commands['cmd']), len(commands['decision']))

    # ---- the killed recording
    killed = Rosbag2McapReader(killed_path)
    assert not killed.finalized
    prefix = list(killed.messages())
    assert len(before_kill) >= 40 and len(prefix) >= len(before_kill)
    assert [(m.channel.topic, m.data) for m in prefix[:len(before_kill)]] == \
        [(m.channel.topic, m.data) for m in before_kill]
    with open(killed_path, 'rb') as stream:   # the MCAP library's own reader gets as far
        library = 0
        try:
            for _ in NonSeekingReader(stream).iter_messages(log_time_order=False):
                library += 1
        except Exception:  # noqa: BLE001 - it raises at the cut tail; what came before counts
            pass
    assert library >= len(prefix)
    recovered_path = tmp_path / 'recovered.mcap'
    recovered_counts = recover(killed_path, recovered_path)
    recovered = Rosbag2McapReader(recovered_path)
    assert recovered.finalized and recovered.message_counts() == recovered_counts
    assert sum(recovered_counts.values()) == len(prefix)
    # Both recorders heard the same publishers: each message the killed one kept is in the finalised file
    # (once that one had subscribed to its topic: each recorder discovers topics on its own).
    recorded = {(m.channel.topic, m.publish_time_ns, m.data) for m in reader.messages()}
    first = {}
    for topic, published, _ in recorded:
        first[topic] = min(first.get(topic, published), published)
    kept = [(m.channel.topic, m.publish_time_ns, m.data) for m in recovered.messages()
            if m.channel.topic in GRAPH_TOPICS and m.publish_time_ns >= first.get(m.channel.topic, 2**63)]
    missing = [k[:2] for k in kept if k not in recorded]
    assert kept and not missing, missing[:5]

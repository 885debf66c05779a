"""Soak: the real-time graph (sim at 20 Hz, planner, learner, arbiter) with the recorder, for N minutes.

    python bench/soak.py --minutes 30            # the long soak (on demand, not a CI test)
    python bench/soak.py --minutes 10            # the 10-minute recording: recorded == published per topic
    python bench/soak.py                         # 2 minutes (what `make bench` runs)
    python bench/soak.py --minutes 10 --hostile  # the same beside bench/hostile.py from the end of the warm-up

Started exactly as a user starts it (`scripts/launch_graph.sh --real-time`), stopped with Ctrl-C (SIGINT to the
launcher: arbiter first, recorder last). Meanwhile a census node of this process hears every topic of the graph
and notes each message's publisher sequence number and source timestamp. Figures:

* memory per node: RSS (from /proc) after the warm-up vs at the end, as growth in % (median of 3 samples
  each; the reliability bound: under 10 %);
* missed control periods: sim ticks that did not happen (gaps in the sim's 20 Hz observation stamps) plus
  control steps the arbiter left without a command; also commands later than one period, the watchdog's
  brakes, and the observation -> command latency percentiles;
* recorded == published per topic: published = the span of the publisher's sequence numbers from the first
  message both the recorder and the census heard (each discovers the writer on its own) to the last one
  (DDS numbers every message a writer sends, so this counts what the census did not hear too); recorded =
  what the finalised MCAP file holds from that message on; and which published messages (by source
  timestamp) the file lacks.

The machine's load average is printed too: on a shared 2-core machine other work stalls the graph, and the
missed periods then measure the machine as much as the graph. Ends with one JSON line.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
for package in sorted((REPO / 'ros_ws' / 'src').glob('*/setup.py')):
    sys.path.insert(0, str(package.parent))
sys.path.insert(0, str(REPO / 'tests'))

PERIOD = 0.05
EPISODE_STEPS = 200
NODES = ('recorder', 'learner', 'g0/sim', 'g0/planner', 'g0/arbiter')
#: Topic -> message type of a one-group graph (the learner serves the group's /act and takes /transition).
TOPICS = {
    '/g0/odom': 'nav_msgs/msg/Odometry', '/g0/goal': 'geometry_msgs/msg/PointStamped',
    '/g0/observation': 'coto_interfaces/msg/Observation', '/g0/car_state': 'coto_interfaces/msg/CarState',
    '/g0/step_feedback': 'coto_interfaces/msg/StepFeedback', '/g0/cmd': 'coto_interfaces/msg/CarCommand',
    '/g0/decision': 'coto_interfaces/msg/Decision', '/g0/planned_path': 'nav_msgs/msg/Path',
    '/transition': 'coto_interfaces/msg/Transition', '/learner_status': 'coto_interfaces/msg/LearnerStatus',
}


def rss_kib(pid: int) -> float:
    try:
        with open(f'/proc/{pid}/status') as status:
            for line in status:
                if line.startswith('VmRSS:'):
                    return float(line.split()[1])
    except OSError:
        pass
    return math.nan


def percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100.0 * (len(ordered) - 1))))]


class Census:
    """Hears every graph topic (raw, as the recorder does) and keeps per message only what the figures need."""

    def __init__(self) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message

        from coto_bag.rclpy_conversions import import_message_type
        from coto_ros.background_node import BackgroundNode

        self._deserialize = deserialize_message
        self._background = BackgroundNode('soak_census', executor='multi', num_threads=2)
        self.node = self._background.node
        self.lock = threading.Lock()
        self.heard: dict[str, list[tuple[int, int]]] = defaultdict(list)   # topic -> [(source ns, sequence)]
        self.observations: list[tuple[int, int, float]] = []                # (episode, step, stamp)
        self.decisions: list[tuple[int, int, int, float, float]] = []       # (episode, step, winner, latency, stamp)
        self.brakes: list[float] = []                                       # stamps of watchdog brakes
        self.last_arrival = time.monotonic()
        self._types = {topic: import_message_type(name) for topic, name in TOPICS.items()}
        for topic, message_type in self._types.items():
            durable = topic in ('/g0/goal', '/learner_status')
            qos = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE)
            self.node.create_subscription(message_type, topic, lambda data, info, t=topic: self._on(t, data, info),
                                          qos, raw=True)

    def _on(self, topic: str, data: bytes, info: dict) -> None:
        entry = (int(info.get('source_timestamp') or 0), int(info.get('publication_sequence_number') or 0))
        extra = None
        if topic in ('/g0/observation', '/g0/decision', '/g0/step_feedback'):
            message = self._deserialize(data, self._types[topic])
            stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
            if topic == '/g0/observation':
                extra = ('o', (message.episode, message.step, stamp))
            elif topic == '/g0/decision':
                extra = ('d', (message.episode, message.step, message.winner, message.decision_latency, stamp))
            elif message.command.source == 3:       # CarCommand.SOURCE_FALLBACK: the watchdog braked
                extra = ('b', stamp)
        with self.lock:
            self.heard[topic].append(entry)
            self.last_arrival = time.monotonic()
            if extra is not None:
                {'o': self.observations, 'd': self.decisions, 'b': self.brakes}[extra[0]].append(extra[1])

    def close(self) -> None:
        self._background.close()


def recorded_vs_published(census: Census, mcap_path: Path) -> dict[str, dict]:
    from coto_bag.rosbag2_mcap import Rosbag2McapReader

    reader = Rosbag2McapReader(mcap_path)
    recorded: dict[str, list[int]] = defaultdict(list)
    for message in reader.messages(lambda topic: topic in TOPICS):
        recorded[message.channel.topic].append(message.publish_time_ns)
    result = {}
    for topic in TOPICS:
        heard = census.heard.get(topic, [])
        kept = sorted(recorded.get(topic, []))
        row = {'recorded_total': len(kept), 'heard_by_census': len(heard)}
        sequence_of = {source: sequence for source, sequence in heard}
        sequences = [sequence for _, sequence in heard]
        single_writer = all(b > a for a, b in zip(sequences, sequences[1:]))
        # Each subscriber discovers the writer on its own: start at the first message both heard.
        common = sorted(set(kept) & set(sequence_of))
        if common and single_writer:
            first, last = sequence_of[common[0]], sequences[-1]
            in_window = {source for source, sequence in heard if sequence >= first}
            # Every message the writer sent meanwhile, plus any the recorder got after the census's last one
            # (a writer shutting down may deliver its last message to one subscriber only).
            after_census = sum(1 for source in kept if source > heard[-1][0])
            row['published'] = last - first + 1 + after_census
            row['recorded'] = sum(1 for source in kept if source >= common[0])
            row['missing_from_recording'] = len(in_window - set(kept))
            row['census_gaps'] = row['published'] - len(in_window)
            row['equal'] = row['published'] == row['recorded'] and row['missing_from_recording'] == 0
        else:   # nothing heard, or several writers (their sequence numbers interleave)
            row.update(published=None, recorded=len(kept), missing_from_recording=None, equal=False)
        result[topic] = row
    return result


def control_figures(census: Census, since: float, until: float) -> dict:
    """Missed periods, late commands, brakes and latency over sim stamps in [since, until]."""
    with census.lock:
        observations = [o for o in census.observations if since <= o[2] <= until]
        decisions = list(census.decisions)
        brakes = [b for b in census.brakes if since <= b <= until]
    stamps = sorted(o[2] for o in observations)
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    missed_ticks = sum(max(0, round(gap / PERIOD) - 1) for gap in gaps)
    decided = {(e, s): (w, latency) for e, s, w, latency, _ in decisions if w != 0}
    needs = [(e, s) for e, s, _ in observations if s < EPISODE_STEPS]
    undecided = [key for key in needs if key not in decided]
    latencies = [decided[key][1] for key in needs if key in decided]
    return {
        'control_steps': len(needs),
        'missed_sim_ticks': missed_ticks,
        'steps_without_command': len(undecided),
        'missed_control_periods': missed_ticks + len(undecided),
        'commands_later_than_a_period': sum(latency >= PERIOD for latency in latencies),
        'watchdog_brakes': len(brakes),
        'sim_absent_records': sum(1 for d in decisions if d[2] == 0 and since <= d[4] <= until),
        'latency_ms_p50': 1e3 * percentile(latencies, 50),
        'latency_ms_p99': 1e3 * percentile(latencies, 99),
        'latency_ms_max': 1e3 * max(latencies, default=math.nan),
        'max_tick_gap_ms': 1e3 * max(gaps, default=math.nan),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--minutes', type=float, default=2.0,
                        help='soak duration after start-up (default 2; the reliability soak is 30)')
    parser.add_argument('--warmup', type=float, default=None,
                        help='seconds after start-up before the first memory figure (default: 10%% of the run, '
                             'at most 120 s)')
    parser.add_argument('--sample', type=float, default=5.0, help='memory sampling period [s]')
    parser.add_argument('--policy-file', type=Path, default=REPO / 'results' / 'coto-ppo' / 'policy.pt')
    parser.add_argument('--out', type=Path, default=None, help='where the recording goes (default: a temp dir)')
    parser.add_argument('--control-nice', type=int, default=None, metavar='N',
                        help='launch the control loop at niceness N (launch_graph.sh --control-nice)')
    parser.add_argument('--control-rt', type=int, default=None, metavar='PRIORITY',
                        help='launch the control loop under SCHED_FIFO (launch_graph.sh --control-rt)')
    parser.add_argument('--hostile', action='store_true',
                        help='run bench/hostile.py against the graph\'s planner and learner from the end of the '
                             'warm-up to the end (the figures with and without it are the comparison)')
    parser.add_argument('--hostile-rate', type=float, default=50.0, help='its sends per second (default 50)')
    args = parser.parse_args(argv)
    duration = args.minutes * 60.0
    warmup = args.warmup if args.warmup is not None else min(120.0, 0.1 * duration)

    # DDS stays on this machine, in a domain of our own; rclpy needs a log directory.
    out = args.out or Path(tempfile.mkdtemp(prefix='coto-soak-'))
    out.mkdir(parents=True, exist_ok=True)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    os.environ.setdefault('ROS_LOG_DIR', str(out / 'roslog'))
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')

    import yaml
    policy = args.policy_file
    if not policy.is_file():
        from graph_harness import write_fresh_policy
        policy = write_fresh_policy(out / 'fresh-policy.pt')
        print(f'[soak] no {args.policy_file}: serving a fresh policy', flush=True)
    config = out / 'graph.yaml'
    config.write_text(yaml.safe_dump({
        'graph': {'groups': 1, 'lock_step': False, 'policy_file': str(policy.resolve()), 'record': True,
                  'record_dir': str(out / 'record')},
        'arbiter': {'ros__parameters': {'mode': 'coto', 'deterministic': True}},
    }))
    census = Census()
    launch_log = out / 'launch.log'
    with open(launch_log, 'w') as log:
        priority = [] if args.control_nice is None else ['--control-nice', str(args.control_nice)]
        priority += [] if args.control_rt is None else ['--control-rt', str(args.control_rt)]
        launcher = subprocess.Popen(['bash', str(REPO / 'scripts' / 'launch_graph.sh'), str(config), *priority],
                                    cwd=REPO,
                                    stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    load_start = os.getloadavg()
    samples: dict[str, list[tuple[float, float]]] = defaultdict(list)
    pids: dict[str, int] = {}
    hostile: subprocess.Popen | None = None
    hostile_log = out / 'hostile.log'
    try:
        # Start-up: every process launched and the arbiter deciding with both candidates.
        deadline = time.monotonic() + 180.0
        while time.monotonic() < deadline and launcher.poll() is None:
            pids = {m.group(1): int(m.group(2)) for m in
                    re.finditer(r'^\[launch\] (\S+) \(pid (\d+)\)', launch_log.read_text(), re.M)}
            with census.lock:
                ready = len([d for d in census.decisions[-20:] if d[2] in (1, 2)]) == 20
            if set(pids) == set(NODES) and ready:
                break
            time.sleep(0.2)     # polling a log file and counters: nothing to wait on
        else:
            raise SystemExit(f'the graph did not start:\n{launch_log.read_text()[-3000:]}')
        started_wall, started = time.time(), time.monotonic()
        print(f'[soak] graph up (pids {pids}); soaking {args.minutes:g} min, warm-up {warmup:.0f} s', flush=True)
        next_report = started + 60.0
        while time.monotonic() - started < duration:
            if args.hostile and hostile is None and time.monotonic() - started >= warmup:
                with open(hostile_log, 'w') as log:
                    hostile = subprocess.Popen(
                        [sys.executable, str(REPO / 'bench' / 'hostile.py'), '--seconds',
                         f'{max(1.0, duration - warmup):.0f}', '--count', '100000', '--rate', str(args.hostile_rate),
                         '--planner', '/g0/plan', '--learner-act', '/act', '--learner-transition', '/transition'],
                        cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
                print(f'[soak] hostile client started (pid {hostile.pid}, {args.hostile_rate:g} sends/s)', flush=True)
            if launcher.poll() is not None:
                raise SystemExit(f'the launcher stopped early:\n{launch_log.read_text()[-3000:]}')
            now = time.monotonic()
            for name, pid in pids.items():
                samples[name].append((now - started, rss_kib(pid)))
            if now >= next_report:
                figures = control_figures(census, started_wall, time.time())
                print(f'[soak] {(now - started) / 60:.0f} min: missed periods {figures["missed_control_periods"]}, '
                      f'latency p99 {figures["latency_ms_p99"]:.1f} ms, load {os.getloadavg()[0]:.2f}', flush=True)
                next_report += 60.0
            time.sleep(min(args.sample, max(0.0, duration - (time.monotonic() - started))))
        stopped_wall = time.time()
        load_end = os.getloadavg()
        if hostile is not None:
            try:
                hostile.wait(timeout=60.0)
            except subprocess.TimeoutExpired:
                hostile.send_signal(signal.SIGINT)
                hostile.wait(timeout=30.0)
        os.killpg(launcher.pid, signal.SIGINT)        # Ctrl-C: arbiter first, recorder last
        try:
            code = launcher.wait(timeout=120.0)
        except subprocess.TimeoutExpired:
            # Reported as launcher_exit null; what was measured until the stop is still worth printing.
            code = None
            print('[soak] the launcher did not stop within 120 s of Ctrl-C: killed; figures follow', flush=True)
        # Let the last messages reach the census.
        quiet_since = time.monotonic()
        while time.monotonic() - census.last_arrival < 1.0 and time.monotonic() - quiet_since < 10.0:
            time.sleep(0.1)
    finally:
        if hostile is not None and hostile.poll() is None:
            hostile.kill()
            hostile.wait()
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
            # A killed launcher stops nothing: each node has its own process group (set -m). Left running, an
            # orphaned graph would load the machine for the next soak.
            for pid in pids.values():
                try:
                    os.killpg(pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
        census.close()

    memory = {}
    for name, series in samples.items():
        after_warmup = [rss for t, rss in series if t >= warmup][:3]
        end = [rss for _, rss in series][-3:]
        if after_warmup and end:
            start_mib, end_mib = statistics.median(after_warmup) / 1024, statistics.median(end) / 1024
            memory[name] = {'rss_mib_after_warmup': round(start_mib, 1), 'rss_mib_end': round(end_mib, 1),
                            'growth_percent': round(100.0 * (end_mib - start_mib) / start_mib, 2)}
    control = control_figures(census, started_wall, stopped_wall)
    control_after_warmup = control_figures(census, started_wall + warmup, stopped_wall)
    topics = recorded_vs_published(census, out / 'record' / 'graph.mcap')

    print(f'\n== soak: {args.minutes:g} min real-time graph with the recorder (launcher exit {code}); load average '
          f'{load_start[0]:.2f} at start, {load_end[0]:.2f} at end, on {os.cpu_count()} cores')
    print('memory (RSS)          after warm-up      end     growth')
    for name, row in memory.items():
        print(f'  {name:18s} {row["rss_mib_after_warmup"]:9.1f} MiB {row["rss_mib_end"]:8.1f} MiB '
              f'{row["growth_percent"]:+8.2f} %')
    print(f'control: {control["control_steps"]} steps, missed periods {control["missed_control_periods"]} '
          f'({control["missed_sim_ticks"]} sim ticks, {control["steps_without_command"]} steps without a command; '
          f'after warm-up {control_after_warmup["missed_control_periods"]}), '
          f'{control["commands_later_than_a_period"]} commands later than a period, '
          f'{control["watchdog_brakes"]} watchdog brakes, {control["sim_absent_records"]} sim-absent records')
    print(f'latency observation -> command: p50 {control["latency_ms_p50"]:.2f} ms, p99 '
          f'{control["latency_ms_p99"]:.2f} ms, max {control["latency_ms_max"]:.2f} ms; '
          f'largest sim tick gap {control["max_tick_gap_ms"]:.0f} ms')
    print('topic                  published  recorded  missing  equal')
    for topic, row in topics.items():
        missing = str(row['missing_from_recording'])
        print(f'  {topic:20s} {str(row["published"]):>9s} {row["recorded"]:9d} {missing:>8s}  {row["equal"]}')
    summary = {
        'bench': 'soak', 'minutes': args.minutes, 'warmup_s': warmup, 'launcher_exit': code,
        'control_nice': args.control_nice, 'control_rt': args.control_rt,
        'load_average_start': round(load_start[0], 2), 'load_average_end': round(load_end[0], 2),
        'max_rss_growth_percent': max((row['growth_percent'] for row in memory.values()), default=None),
        'memory': memory, 'control': control, 'control_after_warmup': control_after_warmup,
        'recorded_equals_published': all(row['equal'] for row in topics.values()), 'topics': topics,
        'recording': str(out / 'record' / 'graph.mcap'),
    }
    if args.hostile:
        # Its summary is its last JSON line (rclpy may print shutdown noise after it).
        lines = [line for line in (hostile_log.read_text().splitlines() if hostile_log.exists() else [])
                 if line.startswith('{')]
        try:
            summary['hostile'] = json.loads(lines[-1]) if lines else None
        except json.JSONDecodeError:
            summary['hostile'] = {'error': lines[-1][:300]}
        # The hostile client writes /transition too: with two writers the census cannot count what was published
        # there, so the recorded == published check is over the other topics.
        summary['recorded_equals_published'] = all(row['equal'] for topic, row in topics.items()
                                                   if topic != '/transition')
        print(f"hostile client: {summary['hostile']}")
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())

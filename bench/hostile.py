"""A hostile client for a running graph: malformed, oversized and pathological requests and messages, bounded in
count and time.

    python bench/hostile.py --seconds 60 --count 5000                # planner and learner of a one-group graph
    python bench/hostile.py --planner /g0/plan --learner '' --rate 50
    python bench/soak.py --minutes 10 &  python bench/hostile.py --seconds 600   # beside a soak

What it sends, round-robin, at most ``--rate`` per second, until ``--count`` were sent or ``--seconds`` passed:

* plan (``--planner``): the warm sequence that hung the planner (a cold plan from the reset(seed=1) state, then
  x = 1e6 m, then x = 117126.87 m with yaw_rate = -6.35e5), frame ids up to ``--max-string`` bytes, with a NUL,
  NaN/inf in the state and goal.z, stamps at the ends of int32;
* transition (``--learner-transition``): valid transitions with a new stream id each (some ``--max-string``
  long), raw CDR that is no Transition, a stream id with a NUL, a source outside RL/TO;
* act (``--learner-act``): observations of the wrong length, NaN, huge values.

Loopback only: it refuses to start unless ROS_AUTOMATIC_DISCOVERY_RANGE is LOCALHOST (setup.bash sets it), and
the count, time and rate have hard caps. It never waits for an answer longer than ``--answer-timeout``; at the
end it prints per service how many requests were answered, how many timed out, and the answer latency
percentiles, then one JSON line. It measures the client's view only: run bench/soak.py beside it for the
graph's (missed periods, memory per node, recorded == published).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
for package in sorted((REPO / 'ros_ws' / 'src').glob('*/setup.py')):
    sys.path.insert(0, str(package.parent))

MAX_COUNT = 100_000
MAX_SECONDS = 3600.0
MAX_RATE = 2000.0
MAX_STRING = 16 * 1024 * 1024
#: The car at reset(seed=1) and that episode's flag (tests/test_hostile_planner_core.py checks them).
RESET_SEED_1_STATE = dict(x=6.216799985245096e-05, y=8.314026273737577e-08, yaw=-4.639813341023883e-07,
                          steering_angle=5.10380035479745e-07, vx=0.00038668733776294465, vy=-3.504452054219326e-07,
                          yaw_rate=-1.8099588368485303e-06, steering_rate=2.7528389840523925e-06)
RESET_SEED_1_GOAL = (0.11827842, 4.50463705)


def percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100.0 * (len(ordered) - 1))))]


def plan_requests(max_string: int, kinds: frozenset[str] | None = None):
    """Endless hostile plan requests (the warm sequence that hung the planner first, then the rest in turn); only ``kinds``
    (names of PLAN_KINDS) if given."""
    from coto_interfaces.srv import Plan

    def make(cold=False, frame='odom', stamp=None, goal_z=0.0, **changes):
        request = Plan.Request(cold_start=cold)
        request.state.header.frame_id = frame
        if stamp is not None:
            request.state.header.stamp.sec = stamp
        for name, value in dict(RESET_SEED_1_STATE, **changes).items():
            setattr(request.state, name, float(value))
        request.goal.x, request.goal.y = RESET_SEED_1_GOAL
        request.goal.z = goal_z
        return request
    variants = [
        ('warm_far_1e6', lambda: [make(cold=True), make(x=1e6)]),
        ('warm_far_117126', lambda: [make(cold=True), make(x=117126.87, yaw_rate=-6.35e5)]),
        ('long_frame_id', lambda: [make(frame='x' * max_string)]),
        ('frame_id_nul', lambda: [make(frame='odom\x00evil')]),
        ('non_finite', lambda: [make(x=math.nan), make(yaw_rate=math.inf)]),
        ('goal_z', lambda: [make(goal_z=math.nan), make(goal_z=-math.inf)]),
        ('stamp_extremes', lambda: [make(stamp=2 ** 31 - 1), make(stamp=-(2 ** 31))]),
        ('ordinary', lambda: [make()]),
    ]
    variants = [(kind, build) for kind, build in variants if kinds is None or kind in kinds]
    while True:
        for kind, build in variants:
            for request in build():
                yield kind, request


#: The kinds of plan request plan_requests makes, in its order.
PLAN_KINDS = ('warm_far_1e6', 'warm_far_117126', 'long_frame_id', 'frame_id_nul', 'non_finite', 'goal_z',
              'stamp_extremes', 'ordinary')


def act_requests():
    from coto_interfaces.srv import Act
    variants = [('wrong_length', [1.0] * 8), ('empty', []), ('nan', [math.nan] + [0.0] * 6),
                ('huge', [1e300] * 7), ('long', [0.0] * 100_000), ('ordinary', [0.1] * 7)]
    while True:
        for kind, observation in variants:
            yield kind, Act.Request(observation=observation, deterministic=True)


def transitions(max_string: int):
    """Endless hostile transitions: (kind, message or raw bytes)."""
    from rclpy.serialization import serialize_message

    from coto_interfaces.msg import CarCommand, Transition

    def make(stream, source=CarCommand.SOURCE_TO):
        return Transition(stream_id=stream, episode=1, step=0, source=source, observation=[0.1] * 7,
                          next_observation=[0.2] * 7, action=[1.0, 0.1], reward=0.5, log_prob=-1.0, value=0.3)
    index = 0
    while True:
        index += 1
        yield 'new_stream', make(f'hostile_{os.getpid()}_{index}')
        yield 'long_stream_id', make(f'{index:08d}' + 'x' * max_string)
        valid = serialize_message(make('hostile_raw'))
        yield 'raw_garbage', valid[:len(valid) // 2]
        yield 'stream_id_nul', serialize_message(make('hostXile')).replace(b'hostXile', b'host\x00ile')
        yield 'other_source', make('hostile_source', source=200)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=60.0, help=f'stop after this long (at most {MAX_SECONDS:g})')
    parser.add_argument('--count', type=int, default=5000, help=f'stop after this many sends (at most {MAX_COUNT})')
    parser.add_argument('--rate', type=float, default=200.0, help=f'sends per second, at most (cap {MAX_RATE:g})')
    parser.add_argument('--max-string', type=int, default=1024 * 1024,
                        help=f'longest string sent [bytes] (cap {MAX_STRING})')
    parser.add_argument('--answer-timeout', type=float, default=5.0, help='a request unanswered this long counts '
                                                                          'as timed out [s]')
    parser.add_argument('--planner', default='/g0/plan', help="plan service ('' to skip)")
    parser.add_argument('--plan-kinds', default=','.join(PLAN_KINDS),
                        help='comma-separated plan request kinds to send, of: ' + ', '.join(PLAN_KINDS))
    parser.add_argument('--learner-act', default='/g0/act', help="act service ('' to skip)")
    parser.add_argument('--learner-transition', default='/transition', help="transition topic ('' to skip)")
    args = parser.parse_args()
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        print('hostile.py: refusing to run unless ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (source setup.bash): '
              'it sends hostile traffic and must not reach another machine', file=sys.stderr)
        return 2
    for name, value, cap in (('--seconds', args.seconds, MAX_SECONDS), ('--count', args.count, MAX_COUNT),
                             ('--rate', args.rate, MAX_RATE), ('--max-string', args.max_string, MAX_STRING)):
        if not 0 < value <= cap:
            print(f'hostile.py: {name} must be in (0, {cap:g}], got {value:g}', file=sys.stderr)
            return 2
    plan_kinds = frozenset(kind for kind in args.plan_kinds.split(',') if kind)
    if not plan_kinds or not plan_kinds <= set(PLAN_KINDS):
        print(f'hostile.py: --plan-kinds must name some of {", ".join(PLAN_KINDS)}, got {args.plan_kinds!r}',
              file=sys.stderr)
        return 2

    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from coto_interfaces.msg import Transition
    from coto_interfaces.srv import Act, Plan
    from coto_ros.background_node import BackgroundNode

    background = BackgroundNode(f'hostile_client_{os.getpid()}', executor='multi', num_threads=2)
    node = background.node
    lock = threading.Lock()
    sent: dict[str, int] = defaultdict(int)
    answered: dict[str, list[float]] = defaultdict(list)
    refused: dict[str, int] = defaultdict(int)
    timed_out: dict[str, int] = defaultdict(int)
    pending: list[tuple[str, object, object, float]] = []
    sources = []
    if args.planner:
        sources.append(('plan', node.create_client(Plan, args.planner), plan_requests(args.max_string, plan_kinds)))
    if args.learner_act:
        sources.append(('act', node.create_client(Act, args.learner_act), act_requests()))
    publisher = None
    if args.learner_transition:
        publisher = node.create_publisher(Transition, args.learner_transition, QoSProfile(
            depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE))
        sources.append(('transition', None, transitions(args.max_string)))
    if not sources:
        print('hostile.py: nothing to send (every target is empty)', file=sys.stderr)
        return 2
    for _service, client, _ in sources:
        if client is not None and not client.wait_for_service(timeout_sec=30.0):
            print(f'hostile.py: {client.srv_name} did not appear within 30 s', file=sys.stderr)
            background.close()
            return 1

    def done_callback(service: str, kind: str, started: float):
        def record(future) -> None:
            with lock:
                answered[service].append(time.monotonic() - started)
                response = future.result()
                if response is not None and not getattr(response, 'success', True):
                    refused[f'{service}/{kind}'] += 1
        return record

    started = time.monotonic()
    deadline = started + args.seconds
    total = 0
    try:
        while total < args.count and time.monotonic() < deadline:
            for service, client, stream in sources:
                kind, message = next(stream)
                key = f'{service}/{kind}'
                if client is None:
                    publisher.publish(message)
                else:
                    future = client.call_async(message)
                    future.add_done_callback(done_callback(service, kind, time.monotonic()))
                    with lock:
                        pending.append((service, client, future, time.monotonic()))
                sent[key] += 1
                total += 1
                # Give up on requests unanswered too long (their late answers are dropped, never counted).
                now = time.monotonic()
                with lock:
                    for entry in [p for p in pending if p[2].done() or now - p[3] > args.answer_timeout]:
                        pending.remove(entry)
                        if not entry[2].done():
                            entry[1].remove_pending_request(entry[2])
                            timed_out[entry[0]] += 1
                pause = started + total / args.rate - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
                if total >= args.count or time.monotonic() >= deadline:
                    break
        final = time.monotonic() + args.answer_timeout
        while time.monotonic() < final:
            with lock:
                if all(entry[2].done() for entry in pending):
                    break
            time.sleep(0.05)
        with lock:
            for service, client, future, _ in pending:
                if not future.done():
                    client.remove_pending_request(future)
                    timed_out[service] += 1
    except KeyboardInterrupt:
        pass
    finally:
        if publisher is not None:
            publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
        background.close()
    elapsed = time.monotonic() - started
    summary = {
        'seconds': round(elapsed, 1), 'sent': total, 'sent_by_kind': dict(sent),
        'refused_by_kind': dict(refused),
        'services': {service: {'answered': len(latencies), 'timed_out': timed_out.get(service, 0),
                               'p50_s': round(percentile(latencies, 50), 4),
                               'p99_s': round(percentile(latencies, 99), 4),
                               'max_s': round(max(latencies), 4) if latencies else None}
                     for service, latencies in answered.items()},
        'load_average': os.getloadavg(),
    }
    print(f'sent {total} in {elapsed:.1f} s (load average {summary["load_average"][0]:.1f})')
    for service, row in summary['services'].items():
        print(f'  {service:10s} answered {row["answered"]:6d}  timed out {row["timed_out"]:5d}  '
              f'p50 {row["p50_s"]:.4f} s  p99 {row["p99_s"]:.4f} s')
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""One time base in a lock-step log: the graph of `make demo` (one group), launched as a user launches it, records
an episode in which every header stamp lies in the sim's clock range, the log's times are that clock too, and
every topic holds what was published from the very first step (the recorder used to wait for a nonzero /clock
and miss the start; the arbiter stamped its commands and decisions with wall time, ~1.8e9 s). With two lock-step
groups each group is a time base of its own: its sim's clock on /g<i>/clock, which only its nodes read (both sims
on one /clock gave every node on sim time two interleaved clocks); the shared recorder and learner keep the wall
clock."""
from __future__ import annotations

import json
import subprocess
import time

import pytest
import yaml

from test_graph_support import REPO, make_policy_file

pytestmark = pytest.mark.graph

pytest.importorskip('rclpy')
STEPS = 40
STEP_NS = 50_000_000         # the sim's control period, 0.05 s
ADD = 0                      # visualization_msgs/Marker.ADD


def launch(tmp_path, groups: int, episodes: int):
    """Launch a lock-step graph of ``groups`` groups as a user does; the path of its recording."""
    config = tmp_path / 'graph.yaml'
    config.write_text(yaml.safe_dump({
        'graph': {'groups': groups, 'lock_step': True, 'episodes': episodes, 'first_seed': 1_000_000_000,
                  'policy_file': str(make_policy_file(tmp_path / 'policy.pt')), 'record': True,
                  'record_dir': str(tmp_path / 'record')},
        'sim': {'ros__parameters': {'env': {'episode_steps': STEPS}}},
        # Deadlines no loaded machine misses: every step decided as on an idle one, so the episodes (and the flag
        # the first one reaches) do not depend on the machine's speed or load.
        'arbiter': {'ros__parameters': {'deterministic': True, 'planner_timeout_s': 5.0, 'learner_timeout_s': 5.0,
                                        'simulate_timeout_s': 5.0}},
    }))
    launched = subprocess.run(['bash', str(REPO / 'scripts' / 'launch_graph.sh'), str(config)], cwd=REPO,
                              capture_output=True, text=True, timeout=600)
    assert launched.returncode == 0, launched.stdout[-3000:] + launched.stderr[-3000:]
    return tmp_path / 'record' / 'graph.mcap'


def header_stamps(msg) -> list[int]:
    """The header stamps [ns] of a message: its header, its transforms', its added markers'."""
    headers = ([msg.header] if hasattr(msg, 'header') else []) + \
        [t.header for t in getattr(msg, 'transforms', [])] + \
        [m.header for m in getattr(msg, 'markers', []) if m.action == ADD]
    return [header.stamp.sec * 10 ** 9 + header.stamp.nanosec for header in headers]


def test_a_lock_step_log_has_one_time_base_and_misses_nothing(tmp_path):
    log = launch(tmp_path, groups=1, episodes=2)

    from mcap_ros2.reader import read_ros2_messages
    clock, stamps, log_times, counts, markers, summaries = [], {}, [], {}, [], []
    for message in read_ros2_messages(log):
        topic, msg = message.channel.topic, message.ros_msg
        counts[topic] = counts.get(topic, 0) + 1
        log_times.append(message.log_time_ns)
        if topic == '/clock':
            clock.append(msg.clock.sec * 10 ** 9 + msg.clock.nanosec)
            continue
        if topic == '/g0/markers':
            markers.append(msg)
        if topic == '/g0/episode_summary':
            summaries.append(msg)
        stamps.setdefault(topic, []).extend(header_stamps(msg))
    stamps = {topic: values for topic, values in stamps.items() if values}
    assert clock and min(clock) == 0 and max(clock) == 2 * STEPS * STEP_NS          # 2 episodes x 40 x 0.05 s
    outside = {topic: (min(values), max(values)) for topic, values in stamps.items()
               if min(values) < min(clock) or max(values) > max(clock)}
    assert outside == {}, f'stamps outside the sim clock [0, {max(clock)}] ns: {outside}'
    assert min(log_times) >= 0 and max(log_times) <= max(clock), (min(log_times), max(log_times))
    # Nothing lost from the start: a reset and STEPS steps per episode. The sim also publishes its state once when
    # it starts (its own start-up reset, before the arbiter's); whether the recorder has subscribed to a topic by
    # then depends on discovery order, topic by topic, so that one message may or may not be in the log.
    for topic in ('/g0/odom', '/g0/tf', '/g0/observation', '/g0/car_state'):
        assert counts[topic] in (2 * (STEPS + 1), 2 * (STEPS + 1) + 1), (topic, counts[topic])
    for topic in ('/g0/decision', '/g0/cmd', '/g0/step_feedback', '/transition'):
        assert counts[topic] == 2 * STEPS, (topic, counts[topic])
    assert counts['/g0/episode_summary'] == 2 and counts.get('/learner_status', 0) >= 1

    # The markers to watch: one array per step, the car in base_link, and at each episode's last step as many
    # reached flags as the episode summary counts.
    assert len(markers) == 2 * STEPS
    cars = [next(m for m in array.markers if m.id == 0) for array in markers]
    assert all(car.header.frame_id == 'base_link' and car.frame_locked for car in cars)
    last_of_episode = [markers[STEPS - 1], markers[2 * STEPS - 1]]
    reached = [len(next(m for m in array.markers if m.id == 2).points) for array in last_of_episode]
    assert reached == [summary.goals_reached for summary in summaries], (reached, [s.goals_reached for s in summaries])
    assert sum(reached) >= 1                 # seeds 1e9 and 1e9 + 1: the first episode reaches a flag (measured)


def test_the_foxglove_layout_shows_topics_the_demo_records():
    """docs/foxglove/coto-layout.json (Foxglove: Layout -> Import from file): valid JSON whose panels and 3D topics
    name topics and fields the one-group graph publishes."""
    import json
    layout = json.loads((REPO / 'docs' / 'foxglove' / 'coto-layout.json').read_text())
    panels = layout['configById']
    placed = json.dumps(layout['layout'])
    assert all(panel_id in placed for panel_id in panels)          # every configured panel is in the layout
    recorded = {'/g0/markers', '/g0/planned_path', '/g0/goal', '/g0/odom', '/g0/step_feedback', '/g0/decision'}
    three_d = next(config for panel_id, config in panels.items() if panel_id.startswith('3D!'))
    assert set(three_d['topics']) <= recorded and three_d['followTf'] == 'base_link'
    from coto_interfaces.msg import Decision, StepFeedback
    fields = {'/g0/decision': Decision.get_fields_and_field_types(),
              '/g0/step_feedback': StepFeedback.get_fields_and_field_types()}
    for panel_id, config in panels.items():
        for path in config.get('paths', []):
            topic, field = path['value'].split('.', 1)
            assert field in fields[topic], (panel_id, path['value'])
        if 'topicPath' in config:
            assert config['topicPath'] in recorded, (panel_id, config['topicPath'])


GROUPS = 2


def test_each_lock_step_group_is_a_time_base_of_its_own(tmp_path):
    """Two lock-step groups, one recording: group i's stamps lie in its own sim's clock (/g<i>/clock) range and
    never go back, per topic (per stream on the shared /transition); no node publishes on /clock; the shared
    learner stamps with the wall clock and the recorder logs wall-clock receive times; every topic holds what was
    published."""
    started_ns = time.time_ns()
    log = launch(tmp_path, groups=GROUPS, episodes=2)

    from mcap_ros2.reader import read_ros2_messages
    clocks = {g: [] for g in range(GROUPS)}
    stamps: dict[tuple[int, str], list[int]] = {}                  # (group, topic or topic#stream) -> stamps
    counts: dict[str, int] = {}
    status, log_times = [], []
    for message in read_ros2_messages(log):
        topic, msg = message.channel.topic, message.ros_msg
        counts[topic] = counts.get(topic, 0) + 1
        log_times.append(message.log_time_ns)
        group = next((g for g in range(GROUPS) if topic.startswith(f'/g{g}/')), None)
        if topic == '/transition':
            group = int(msg.stream_id.removeprefix('/g'))
            topic = f'/transition#{msg.stream_id}'
        if topic == '/learner_status':
            status.append((header_stamps(msg)[0], message.log_time_ns))
        if group is None:
            continue
        if topic == f'/g{group}/clock':
            clocks[group].append(msg.clock.sec * 10 ** 9 + msg.clock.nanosec)
        elif header_stamps(msg):
            stamps.setdefault((group, topic), []).extend(header_stamps(msg))

    assert '/clock' not in counts, counts                 # both sims on one /clock: two clocks interleaved
    for g in range(GROUPS):
        assert clocks[g] == sorted(clocks[g]), f'/g{g}/clock went back'
        assert min(clocks[g]) == 0 and max(clocks[g]) == 2 * STEPS * STEP_NS, (g, min(clocks[g]), max(clocks[g]))
    outside = {key: (min(values), max(values)) for key, values in stamps.items()
               if min(values) < min(clocks[key[0]]) or max(values) > max(clocks[key[0]])}
    assert outside == {}, f'stamps outside their group sim clock [0, {2 * STEPS * STEP_NS}] ns: {outside}'
    back = {key for key, values in stamps.items() if values != sorted(values)}
    assert back == set(), f'stamps that go back: {sorted(back)}'
    expected_topics = {f'/g{g}/{name}' for g in range(GROUPS) for name in
                       ('odom', 'tf', 'observation', 'car_state', 'goal', 'step_feedback', 'decision', 'cmd',
                        'markers', 'planned_path', 'episode_summary')} | {f'/transition#/g{g}' for g in range(GROUPS)}
    assert expected_topics <= {topic for _, topic in stamps}, expected_topics - {topic for _, topic in stamps}

    # The shared nodes: the learner's status in wall time, stamped before the recorder received it and after the
    # launch began; the recorder's log times are wall-clock receive times.
    assert status and all(started_ns <= stamp <= received for stamp, received in status), status[:3]
    assert started_ns <= min(log_times) and max(log_times) <= time.time_ns()

    # Nothing lost: per group a reset and STEPS steps per episode (the sim's own start-up state may or may not be
    # recorded, see the one-group test), and both groups' transitions on the one /transition.
    for g in range(GROUPS):
        for name in ('odom', 'tf', 'observation', 'car_state', 'goal', 'clock'):
            assert counts[f'/g{g}/{name}'] in (2 * (STEPS + 1), 2 * (STEPS + 1) + 1), (g, name, counts)
        for name in ('decision', 'cmd', 'step_feedback', 'markers'):
            assert counts[f'/g{g}/{name}'] == 2 * STEPS, (g, name, counts[f'/g{g}/{name}'])
        assert len(stamps[(g, f'/transition#/g{g}')]) == 2 * STEPS
        assert counts[f'/g{g}/episode_summary'] == 2
    assert counts['/transition'] == GROUPS * 2 * STEPS
    recorder = json.loads((log.parent / 'counts.json').read_text())     # what the recorder says it took
    # A topic the recorder subscribed to but got nothing on (/parameter_events, when it was discovered in time) is
    # in its counts with 0 and in the log as a channel without messages.
    taken = {topic: count for topic, count in recorder['message_counts'].items() if count}
    assert recorder['finalized'] and not recorder['messages_lost'] and taken == counts


def test_each_group_node_reads_its_group_clock_with_the_launchers_arguments(tmp_path):
    """The launcher's own command-line arguments of every group node, given to an rclpy node: with use_sim_time
    its clock (rclpy's TimeSource subscription, which the remap must redirect) follows its group's /g<i>/clock,
    never the /clock nobody should read."""
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from coto_bringup import graph

    config, node_parameters = graph.load(REPO / 'ros_ws' / 'src' / 'coto_bringup' / 'config' / 'graph.yaml',
                                         {'groups': GROUPS, 'record': False})
    processes = [p for p in graph.plan(config, node_parameters, tmp_path / 'params', REPO) if '/' in p.name]
    assert sorted(p.name for p in processes) == sorted(f'g{g}/{n}' for g in range(GROUPS)
                                                       for n in ('sim', 'planner', 'continuation', 'arbiter'))
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        probes = {}
        for process in processes:
            argv = process.command()
            probes[process.name] = Node(f'probe_{process.name.replace("/", "_")}', context=context,
                                        cli_args=argv[argv.index('--ros-args'):])
        publisher_node = Node('clocks', context=context)
        publishers = {topic: publisher_node.create_publisher(Clock, topic, 10)
                      for topic in ['/clock'] + [graph.group_clock_topic(g) for g in range(GROUPS)]}
        for node in [publisher_node, *probes.values()]:
            executor.add_node(node)
        seconds = {'/clock': 99} | {graph.group_clock_topic(g): 10 * (g + 1) for g in range(GROUPS)}
        expected = {name: 10 * (int(name[1]) + 1) * 10 ** 9 for name in probes}

        def now() -> dict[str, int]:
            return {name: node.get_clock().now().nanoseconds for name, node in probes.items()}
        deadline = time.monotonic() + 30.0
        while now() != expected and time.monotonic() < deadline:
            for topic, publisher in publishers.items():
                publisher.publish(Clock(clock=Time(sec=seconds[topic])))
            executor.spin_once(timeout_sec=0.05)
        assert now() == expected
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=context)

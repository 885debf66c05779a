"""One time base in a lock-step log: the graph of `make demo` (one group), launched as a user launches it, records
an episode in which every header stamp lies in the sim's clock range, the log's times are that clock too, and
every topic holds what was published from the very first step (the recorder used to wait for a nonzero /clock
and miss the start; the arbiter stamped its commands and decisions with wall time, ~1.8e9 s)."""
from __future__ import annotations

import subprocess

import pytest
import yaml

from test_graph_support import REPO, make_policy_file

pytest.importorskip('rclpy')
STEPS = 40


def test_a_lock_step_log_has_one_time_base_and_misses_nothing(tmp_path):
    config = tmp_path / 'graph.yaml'
    config.write_text(yaml.safe_dump({
        'graph': {'groups': 1, 'lock_step': True, 'episodes': 2, 'first_seed': 1_000_000_000,
                  'policy_file': str(make_policy_file(tmp_path / 'policy.pt')), 'record': True,
                  'record_dir': str(tmp_path / 'record')},
        'sim': {'ros__parameters': {'env': {'episode_steps': STEPS}}},
        'arbiter': {'ros__parameters': {'deterministic': True}},
    }))
    launched = subprocess.run(['bash', str(REPO / 'scripts' / 'launch_graph.sh'), str(config)], cwd=REPO,
                              capture_output=True, text=True, timeout=600)
    assert launched.returncode == 0, launched.stdout[-3000:] + launched.stderr[-3000:]

    from mcap_ros2.reader import read_ros2_messages
    clock, stamps, log_times, counts, markers, summaries = [], {}, [], {}, [], []
    for message in read_ros2_messages(tmp_path / 'record' / 'graph.mcap'):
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
        headers = ([msg.header] if hasattr(msg, 'header') else []) + \
            [t.header for t in getattr(msg, 'transforms', [])] + \
            [m.header for m in getattr(msg, 'markers', []) if m.action == 0]      # 0: ADD
        for header in headers:
            stamps.setdefault(topic, []).append(header.stamp.sec * 10 ** 9 + header.stamp.nanosec)
    assert clock and min(clock) == 0 and max(clock) == 2 * STEPS * 50_000_000        # 2 episodes x 40 x 0.05 s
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

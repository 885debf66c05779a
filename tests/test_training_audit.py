"""``coto training-audit`` (coto_bag.training_audit) on synthetic graph-training logs written with coto_bag's own
writer: a clean run passes every check; a lost, a duplicated and a reordered transition, a transition the
learner never counted, and a policy version no decision used are each found and named."""
from __future__ import annotations

import argparse
import csv
import json

import pytest

serialization = pytest.importorskip('rclpy.serialization')
from coto_interfaces.msg import CarCommand, Decision, LearnerStatus, Transition  # noqa: E402

from coto_bag.message_definitions import MessageDefinitionSource  # noqa: E402
from coto_bag.rosbag2_mcap import Rosbag2McapWriter, TopicMetadata  # noqa: E402
from coto_bag.training_audit import audit, run  # noqa: E402

STREAMS = ('/g0', '/g1')


def write_log(path, steps=(0, 1, 2, 3, 4, 5), versions=(0, 0, 1, 1, 2, 2), drop=(), duplicate=(), swap=None,
              received=None, published=(0, 1, 2)):
    """Two streams, one episode of ``steps``; step i's policy candidate from ``versions[i]``; transition ``drop``
    (stream, step) left out, ``duplicate`` ones sent twice, ``swap`` two steps of /g1 exchanged."""
    writer = Rosbag2McapWriter(path)
    definitions = MessageDefinitionSource()
    for name, type_name in (('/g0/decision', 'coto_interfaces/msg/Decision'),
                            ('/g1/decision', 'coto_interfaces/msg/Decision'),
                            ('/transition', 'coto_interfaces/msg/Transition'),
                            ('/learner_status', 'coto_interfaces/msg/LearnerStatus')):
        writer.create_topic(TopicMetadata(name, type_name), definitions.get(type_name))
    time_ns = [1_000]

    def write(topic, message):
        writer.write(topic, serialization.serialize_message(message), time_ns[0], time_ns[0])
        time_ns[0] += 1_000

    sent = 0
    for stream in STREAMS:
        order = list(steps)
        if swap is not None and stream == '/g1':
            i, j = swap
            order[i], order[j] = order[j], order[i]
        for step in steps:
            decision = Decision(stream_id=stream, episode=0, step=step, rl_available=True,
                                to_available=step != 0, policy_version=versions[step])
            decision.executed.source = CarCommand.SOURCE_RL if step % 2 else CarCommand.SOURCE_TO
            write(f'{stream}/decision', decision)
        for step in order:
            if (stream, step) in drop:
                continue
            for _ in range(2 if (stream, step) in duplicate else 1):
                write('/transition', Transition(stream_id=stream, episode=0, step=step,
                                                source=CarCommand.SOURCE_RL if step % 2 else CarCommand.SOURCE_TO,
                                                policy_version=versions[step]))
                sent += 1
    for version in published:
        write('/learner_status', LearnerStatus(policy_version=version, updates=version,
                                               transitions_received=sent if received is None else received))
    writer.close()
    return path


def test_a_clean_run_passes_every_check(tmp_path):
    result = audit(write_log(tmp_path / 'clean.mcap'))
    assert result['ok'], result['checks']
    assert result['streams']['/g0'] == {'decisions': 6, 'executed_rl_or_to': 6, 'transitions': 6,
                                        'decisions_without_policy': 0, 'decisions_without_plan': 1,
                                        'transitions_rl': 3, 'transitions_to': 3, 'executed_without_transition': 0,
                                        'transition_without_decision': 0, 'lost': 0, 'duplicated': 0, 'reordered': 0}
    assert result['versions']['not_served'] == [] and result['versions']['served_last'] == 2


@pytest.mark.parametrize('fault, check, field, value', [
    ({'drop': [('/g1', 3)]}, 'no transition lost, duplicated or reordered', 'lost', 1),
    ({'duplicate': [('/g0', 2)]}, 'no transition lost, duplicated or reordered', 'duplicated', 1),
    ({'swap': (2, 4)}, 'no transition lost, duplicated or reordered', 'reordered', 2),   # 3 and 2 after 4
])
def test_lost_duplicated_and_reordered_transitions_are_found(tmp_path, fault, check, field, value):
    result = audit(write_log(tmp_path / 'log.mcap', **fault))
    assert not result['checks'][check] and not result['ok']
    assert sum(s[field] for s in result['streams'].values()) == value


def test_a_lost_transition_also_shows_as_an_executed_step_without_one(tmp_path):
    result = audit(write_log(tmp_path / 'log.mcap', drop=[('/g0', 5)]))     # the last step: no gap to see
    assert result['streams']['/g0']['executed_without_transition'] == 1
    assert not result['checks']['every executed step has its transition']


def test_transitions_the_learner_did_not_count_fail(tmp_path):
    result = audit(write_log(tmp_path / 'log.mcap', received=11))
    assert not result['checks']['the learner received every transition']
    assert result['learner']['transitions_received'] == 11 and result['transitions_learnable'] == 12


def test_a_version_no_decision_used_and_one_never_published_fail(tmp_path):
    skipped = audit(write_log(tmp_path / 'skip.mcap', versions=(0, 0, 2, 2, 3, 3), published=(0, 1, 2, 3)))
    assert skipped['versions']['not_served'] == [1] and not skipped['ok']
    ahead = audit(write_log(tmp_path / 'ahead.mcap', published=(0, 1)))
    assert ahead['versions']['served_but_not_published'] == [2] and not ahead['ok']
    late = audit(write_log(tmp_path / 'late.mcap', published=(0, 1, 2, 3)))   # 3 came after the last decision
    assert late['ok'], late['checks']


def test_progress_csv_is_checked_against_the_log(tmp_path, capsys):
    log = write_log(tmp_path / 'log.mcap')
    learner = tmp_path / 'learner'
    learner.mkdir()
    with (learner / 'progress.csv').open('w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=['update', 'env_steps', 'ppo_samples', 'stale_ppo_samples'])
        w.writeheader()
        w.writerows([{'update': 1, 'env_steps': 6, 'ppo_samples': 3, 'stale_ppo_samples': 1},
                     {'update': 2, 'env_steps': 12, 'ppo_samples': 3, 'stale_ppo_samples': 0}])
    assert run(argparse.Namespace(log=str(log), learner_dir=str(learner), update_every=2048)) == 0
    out = capsys.readouterr().out
    result = json.loads(out.splitlines()[-1])
    assert result['progress'] == {'updates': 2, 'transitions_consumed': 12, 'stale_ppo_samples': 1,
                                  'ppo_samples': 6}
    assert '1 of 6 policy samples from an older version' in out


def test_an_unreadable_log_or_one_without_training_is_one_line_and_code_2(tmp_path, capsys):
    (tmp_path / 'text.mcap').write_text('not a log')
    assert run(argparse.Namespace(log=str(tmp_path / 'text.mcap'), learner_dir=None, update_every=2048)) == 2
    assert run(argparse.Namespace(log=str(tmp_path / 'absent.mcap'), learner_dir=None, update_every=2048)) == 2
    log = write_log(tmp_path / 'log.mcap')
    assert run(argparse.Namespace(log=str(log), learner_dir=str(tmp_path / 'nowhere'), update_every=2048)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith('training-audit: ') for line in err)


def test_stale_draws_count_samples_older_than_their_updates_version():
    from coto_bag.training_audit import stale_draws
    # blocks of 4: update 1 starts from version 0, update 2 from version 1; None is a TO-won step
    draws = [0, None, 0, 0,   0, 1, None, 0,   1]
    assert stale_draws(draws, 4) == {'stale': 2, 'policy_samples': 6}     # the two 0s of block 1; the tail is no rollout


def test_the_log_order_estimate_is_in_the_audit(tmp_path):
    result = audit(write_log(tmp_path / 'log.mcap'), update_every=4)
    # odd steps are the policy's (drawn by 0, 1, 2 at steps 1, 3, 5); /g0's six transitions, then /g1's:
    # blocks [TO, 0, TO, 1] [TO, 2, TO, 0] [TO, 1, TO, 2] start from versions 0, 1, 2: the 0 of block 1 and
    # the 1 of block 2 are stale
    assert result['stale_from_log'] == {'stale': 2, 'policy_samples': 6}


def test_the_learners_final_status_file_is_its_last_word(tmp_path):
    """The log's last learner_status may predate the end (the learner stops with the graph): with --learner-dir
    the audit takes the count the learner wrote as it stopped."""
    log = write_log(tmp_path / 'log.mcap', received=11, published=(0, 1))     # the last status came too early
    assert not audit(log)['checks']['the learner received every transition']
    learner = tmp_path / 'learner'
    learner.mkdir()
    (learner / 'status.json').write_text(json.dumps({'transitions_received': 12, 'updates': 2,
                                                     'policy_version': 2, 'training': True}))
    with (learner / 'progress.csv').open('w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=['update', 'env_steps', 'ppo_samples', 'stale_ppo_samples'])
        w.writeheader()
        w.writerows([{'update': 1, 'env_steps': 6, 'ppo_samples': 3, 'stale_ppo_samples': 0},
                     {'update': 2, 'env_steps': 12, 'ppo_samples': 3, 'stale_ppo_samples': 0}])
    result = audit(log, learner)
    assert result['ok'], result['checks']
    assert result['learner']['from'] == str(learner / 'status.json') and result['versions']['published_last'] == 2


def test_without_a_status_file_the_last_checkpoints_count_is_taken_when_later(tmp_path):
    """A learner that wrote no status.json (stopped before, or an older one): its last checkpoint also counts
    what it received, and is later than the log's last status when the run ended during its last update."""
    import torch

    from coto_learner.algorithm import PPOAlgorithm
    from coto_learner.checkpoint import Checkpointer
    from coto_learner.config import PPOConfig
    from coto_learner.policy import BetaPolicy

    log = write_log(tmp_path / 'log.mcap', received=11, published=(0, 1))
    learner = tmp_path / 'learner'
    torch.manual_seed(0)
    policy = BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7])
    Checkpointer(learner).save(policy, PPOAlgorithm(policy, PPOConfig()), PPOConfig(),
                               trainer={'transitions_received': 12}, policy_version=2)
    with (learner / 'progress.csv').open('w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=['update', 'env_steps', 'ppo_samples', 'stale_ppo_samples'])
        w.writeheader()
        w.writerows([{'update': u, 'env_steps': 6 * u, 'ppo_samples': 3, 'stale_ppo_samples': 0} for u in (1, 2)])
    result = audit(log, learner)
    assert result['learner']['transitions_received'] == 12 and result['learner']['policy_version'] == 2
    assert result['checks']['the learner received every transition']
    assert 'checkpoint.pt' in result['learner']['from']

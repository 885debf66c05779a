"""OnlineLearner (the node's core): routing RL/TO transitions per stream, background updates, atomic swaps."""
import math
import threading
import time

import numpy as np
import pytest
import torch

from coto_learner.checkpoint import Checkpointer, load_policy, read_archive
from coto_config.loading import load_dataclass
from coto_learner.config import PPOConfig
from coto_learner.online import OnlineLearner
from coto_learner.policy import BetaPolicy

CFG = PPOConfig(n_epochs=2, n_minibatches=4, bc_epochs=2, bc_minibatches=4)


def make(tmp_path=None, **kw):
    torch.manual_seed(0)
    policy = BetaPolicy(3, [-1.0, -1.0], [1.0, 1.0])
    ck = Checkpointer(tmp_path) if tmp_path is not None else None
    return OnlineLearner(policy, CFG, training=True, checkpointer=ck, **kw)


def feed(learner, stream, n, rl_every=2, episode=0, start=0, rng=None):
    """n consecutive steps of one episode; every rl_every-th step chosen by the policy, the others by 'TO'."""
    rng = rng or np.random.default_rng(0)
    obs = rng.normal(size=3)
    started = 0
    for t in range(start, start + n):
        nxt = rng.normal(size=3)
        if t % rl_every == 0:
            res, _ = learner.act(obs)
            started += learner.add_transition(stream, True, obs, res.action, float(rng.normal()), nxt, False, False,
                                              res.log_prob, res.value, episode=episode, step=t)
        else:
            started += learner.add_transition(stream, False, obs, [0.5, -0.5], float(rng.normal()), nxt, False,
                                              False, episode=episode, step=t)
        obs = nxt
    return started


def test_routing_cuts_and_update(tmp_path):
    learner = make(tmp_path, update_every=64)
    assert feed(learner, 'a', 30) == 0
    st = learner.status()
    assert (st.ppo_buffer_size, st.bc_buffer_size, st.policy_version) == (15, 15, 0)
    # Every RL step here is followed by a TO step: each stretch has length 1 and is cut.
    batch = learner._buffer.as_batch()
    assert batch.ends.all()
    before = learner.act(np.ones(3), deterministic=True)[0].action
    assert feed(learner, 'b', 34, rl_every=1) == 1    # the 64th transition starts an update
    assert learner.wait_for_update(timeout=60)
    st = learner.status()
    assert st.policy_version == 1 and st.updates == 1 and st.ppo_buffer_size == 0 and st.bc_buffer_size == 0
    assert st.policy_share == pytest.approx((15 + 34) / 64)
    assert st.last_stats['ppo_samples'] == 49 and st.last_stats['bc_samples'] == 15
    after, version = learner.act(np.ones(3), deterministic=True)
    assert version == 1 and not np.allclose(after.action, before)
    policy, info = load_policy(tmp_path / 'policy.pt')
    assert info['policy_version'] == 1
    np.testing.assert_allclose(policy.act(np.ones(3), True).action, after.action)
    assert Checkpointer(tmp_path).load()['algorithm']['env_steps'] == 64


def test_gap_in_steps_cuts_the_stretch():
    learner = make(update_every=10**6)
    rng = np.random.default_rng(1)
    obs = [rng.normal(size=3) for _ in range(6)]
    for t in (0, 1, 3, 4):   # step 2 lost: consecutive observations, but the stretch must end at step 1
        res, _ = learner.act(obs[t])
        learner.add_transition('s', True, obs[t], res.action, 1.0, obs[t + 1], False, False, res.log_prob,
                               res.value, episode=0, step=t)
    np.testing.assert_array_equal(learner._buffer.as_batch().ends, [False, True, False, True])


def test_act_is_served_during_an_update_and_never_sees_mixed_weights():
    learner = make(update_every=256)
    obs = np.ones(3)
    seen = {}
    stop = threading.Event()

    def hammer():
        while not stop.is_set():
            res, version = learner.act(obs, deterministic=True)
            seen.setdefault(version, set()).add(tuple(res.action))

    t = threading.Thread(target=hammer)
    t.start()
    try:
        feed(learner, 'a', 256, rl_every=1)
        assert learner.update_running or learner.policy_version == 1
        assert learner.wait_for_update(timeout=60)
        deadline = time.monotonic() + 30
        while 1 not in seen and time.monotonic() < deadline:
            time.sleep(0.001)  # let the hammer thread observe the new version
    finally:
        stop.set()
        t.join()
    # One action per version: the served weights were switched in one step.
    assert len(seen[0]) == 1 and len(seen[1]) == 1 and seen[0] != seen[1]


def test_rejects_malformed_transitions_and_training_off():
    learner = make(update_every=100)
    with pytest.raises(ValueError):
        learner.add_transition('a', True, [1.0, 2.0], [0.0, 0.0], 0.0, [1.0, 2.0, 3.0], False, False, 0.0, 0.0)
    with pytest.raises(ValueError):
        learner.add_transition('a', True, np.zeros(3), [0.0, 0.0], 0.0, np.zeros(3), False, False)  # no log-prob
    with pytest.raises(ValueError):
        learner.add_transition('a', False, np.zeros(3), [0.0], 0.0, np.zeros(3), False, False)
    with pytest.raises(ValueError):
        learner.add_transition('a', False, np.zeros(3), [0.0, 0.0], math.nan, np.zeros(3), False, False)
    assert learner.status().transitions_received == 0
    serving = OnlineLearner(BetaPolicy(3, [-1, -1], [1, 1]), CFG, training=False)
    with pytest.raises(ValueError, match='training'):
        serving.add_transition('a', False, np.zeros(3), [0.0, 0.0], 0.0, np.zeros(3), False, False)


def test_shipped_yaml_holds_the_defaults():
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / 'config' / 'learner.yaml'
    assert load_dataclass(PPOConfig, path, section='ppo') == PPOConfig()


def feed_episode(learner, stream, episode, steps, version=None, reward=0.5, rl_every=2):
    """One whole episode of ``steps`` transitions (each worth ``reward``), the last one truncated."""
    obs = np.zeros(3)
    for t in range(steps):
        last = t == steps - 1
        if t % rl_every == 0:
            res, served = learner.act(obs)
            learner.add_transition(stream, True, obs, res.action, reward, obs, False, last, res.log_prob, res.value,
                                   episode=episode, step=t, policy_version=served if version is None else version)
        else:
            learner.add_transition(stream, False, obs, [0.5, -0.5], reward, obs, False, last, episode=episode, step=t)
        if learner.update_running:
            assert learner.wait_for_update(timeout=60)


def test_training_log_snapshots_and_restart_continue_like_the_in_process_trainer(tmp_path):
    """progress.csv gets one row per update with the in-process trainer's columns (plus the version and the
    stale samples), snapshots fall where due, and a learner started again from the checkpoint goes on with the
    next row, the episode count and the version where the first one stopped."""
    from coto_learner.training_log import read_csv

    learner = make(tmp_path, update_every=40, snapshot_every=80, tensorboard=False)
    for episode in range(4):                       # 4 episodes x 20 steps = 80 transitions: 2 updates
        feed_episode(learner, 'a', episode, 20, reward=0.5 + episode)
    assert learner.wait_for_update(timeout=60)
    rows = read_csv(tmp_path / 'progress.csv')
    assert [int(r['update']) for r in rows] == [1, 2] and [int(r['env_steps']) for r in rows] == [40, 80]
    assert [int(r['policy_version']) for r in rows] == [1, 2]
    assert [int(r['episodes']) for r in rows] == [2, 4]
    assert [float(r['ep_reward_mean']) for r in rows] == pytest.approx([20 * 1.0, 20 * 3.0])   # mean of 10, 30; 50, 70
    assert float(rows[1]['ep_reward_mean_100']) == pytest.approx(20 * 2.0)
    assert [float(r['policy_share']) for r in rows] == [0.5, 0.5]
    assert [int(r['stale_ppo_samples']) for r in rows] == [0, 0]      # every update waited for here
    assert 'ep_goals_mean' not in rows[0]                              # transitions do not say which flags
    assert [steps for steps, _ in Checkpointer(tmp_path).snapshots()] == [80]
    assert learner.close()
    import json
    final = json.loads((tmp_path / 'status.json').read_text())       # the learner's last word, for an audit
    assert (final['transitions_received'], final['policy_version'], final['updates']) == (80, 2, 2)

    data = Checkpointer(tmp_path).load()
    again = make(tmp_path, update_every=40, snapshot_every=80, tensorboard=False, policy_version=data['policy_version'],
                 algorithm_state=data['algorithm'], trainer_state=data['trainer'])
    assert again.transitions_received == 80 and again.policy_version == 2
    feed_episode(again, 'a', 4, 20, version=0)                 # produced by a version older than the one served
    feed_episode(again, 'a', 5, 20)
    feed_episode(again, 'a', 6, 20)
    feed_episode(again, 'a', 7, 20)
    assert again.wait_for_update(timeout=60)
    rows = read_csv(tmp_path / 'progress.csv')
    assert [int(r['update']) for r in rows] == [1, 2, 3, 4]
    assert [int(r['episodes']) for r in rows] == [2, 4, 6, 8]
    assert [int(r['stale_ppo_samples']) for r in rows[2:]] == [10, 0]   # the 10 policy steps of episode 4
    assert [steps for steps, _ in Checkpointer(tmp_path).snapshots()] == [80, 160]
    again.close()


def test_a_negative_snapshot_interval_is_refused():
    with pytest.raises(ValueError, match='snapshot_every must be >= 0'):
        make(snapshot_every=-1)


def test_samples_drawn_during_an_update_are_stale_for_the_next_one(tmp_path):
    """The arbiters keep driving while an update runs: what version 0 drew meanwhile is learned from by the
    update of version 1, and counted as stale there (not when it arrived, while version 0 was still served)."""
    from coto_learner.training_log import read_csv

    learner = make(tmp_path, update_every=40, tensorboard=False)
    obs = np.zeros(3)

    def send(step, version, rl):
        if rl:
            res, _ = learner.act(obs)
            learner.add_transition('a', True, obs, res.action, 0.1, obs, False, False, res.log_prob, res.value,
                                   episode=0, step=step, policy_version=version)
        else:
            learner.add_transition('a', False, obs, [0.5, -0.5], 0.1, obs, False, False, episode=0, step=step)

    for step in range(40):
        send(step, 0, step % 2 == 0)                 # the 40th starts update 1 (version 0 -> 1)
    for step in range(40, 60):
        send(step, 0, step % 2 == 0)                 # drawn by version 0 (during the update, or just after it)
    assert learner.wait_for_update(timeout=60) and learner.policy_version == 1
    for step in range(60, 80):
        send(step, 1, step % 2 == 0)                 # update 2 (version 1 -> 2)
    assert learner.wait_for_update(timeout=60)
    rows = read_csv(tmp_path / 'progress.csv')
    assert [int(r['stale_ppo_samples']) for r in rows] == [0, 10]
    learner.close()


def test_a_failing_update_callback_does_not_leave_the_learner_updating_for_ever(tmp_path):
    """Found with a node stopped mid-update: publishing its status raised (context shut down), the update thread
    never cleared, shutdown waited its whole timeout and no update could ever start again."""
    def on_update(version, stats):
        raise RuntimeError('publisher context is invalid')

    learner = make(tmp_path, update_every=40, tensorboard=False, on_update=on_update)
    feed_episode(learner, 'a', 0, 40)
    assert learner.wait_for_update(timeout=60) and not learner.update_running
    feed_episode(learner, 'a', 1, 40)
    assert learner.wait_for_update(timeout=60) and learner.policy_version == 2
    learner.close()


def test_a_version_is_on_disk_before_it_is_served(tmp_path):
    """Found by a status that reported a new version with no checkpoint path: the weights were served first and
    written after. A learner killed in between would, restarted from the older checkpoint, serve a different
    policy under the same version number. Now every served version is already in the checkpoint, and a status
    never shows a version without it."""
    learner = make(tmp_path, update_every=40, tensorboard=False)
    served = []
    publish = learner.server.publish

    def spy(policy, version):
        on_disk = read_archive(Checkpointer(tmp_path).checkpoint_path)['policy_version']
        served.append((version, on_disk, learner.checkpoint_path))
        publish(policy, version)
    learner.server.publish = spy
    assert learner.status().checkpoint_path == ''
    for episode in range(2):
        feed_episode(learner, 'a', episode, 40)
        assert learner.wait_for_update(timeout=60)
    checkpoint = str(Checkpointer(tmp_path).checkpoint_path)
    assert served == [(1, 1, checkpoint), (2, 2, checkpoint)]
    status = learner.status()
    assert (status.policy_version, status.checkpoint_path) == (2, checkpoint)
    learner.close()

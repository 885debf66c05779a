"""The launcher's plan (coto_bringup.graph.plan): which node runs on which clock, and the recorder handshake."""
from __future__ import annotations

from pathlib import Path

from coto_bringup import graph

REPO = Path(__file__).resolve().parents[4]
GROUP_NODES = ('sim', 'planner', 'arbiter')


def planned(tmp_path, **overrides) -> dict[str, graph.Process]:
    config, node_parameters = graph.load(REPO / 'ros_ws' / 'src' / 'coto_bringup' / 'config' / 'graph.yaml',
                                         overrides)
    return {p.name: p for p in graph.plan(config, node_parameters, tmp_path / 'params', REPO)}


def test_lock_step_group_nodes_run_on_their_sims_clock_with_one_group_or_several(tmp_path):
    for groups in (1, 2):
        processes = planned(tmp_path, groups=groups, lock_step=True, record=True)
        for g in range(groups):
            for name in GROUP_NODES:
                process = processes[f'g{g}/{name}']
                assert process.parameters.get('use_sim_time') is True, process.name
                # One group: the sim's /clock, which the recorder and learner read too; several: one each.
                assert process.remaps.get('/clock') == (None if groups == 1 else f'/g{g}/clock'), process.name
        shared = {'use_sim_time': True} if groups == 1 else {}
        for name in ('recorder', 'learner'):
            assert {k: v for k, v in processes[name].parameters.items() if k == 'use_sim_time'} == shared


def test_real_time_nodes_keep_the_wall_clock(tmp_path):
    processes = planned(tmp_path, groups=2, lock_step=False, record=True)
    assert not any('use_sim_time' in p.parameters or p.remaps.get('/clock') for p in processes.values())


def test_a_recording_lock_step_arbiter_waits_for_the_recorder_and_only_then(tmp_path):
    for groups in (1, 2):
        processes = planned(tmp_path, groups=groups, lock_step=True, record=True)
        for g in range(groups):
            assert processes[f'g{g}/arbiter'].parameters['recorder_node'] == graph.RECORDER_NODE
    # The recorder node that serves it: 'recorder' in the root namespace.
    recorder = planned(tmp_path, record=True)['recorder']
    assert recorder.namespace == '/' and graph.RECORDER_NODE == '/recorder'
    # Nothing to wait for without a recorder, nor in real time (the sim does not wait for anyone).
    for overrides in ({'record': False, 'lock_step': True}, {'record': True, 'lock_step': False}):
        processes = planned(tmp_path, **overrides)
        assert 'recorder_node' not in processes['g0/arbiter'].parameters, overrides


def test_lock_step_servers_run_on_the_events_executor_unless_the_config_names_theirs(tmp_path):
    servers = ('g0/sim', 'g0/planner', 'learner')
    processes = planned(tmp_path, groups=1, lock_step=True)
    assert {name: processes[name].parameters.get('executor') for name in servers} == dict.fromkeys(servers, 'events')
    # Real time: each node's own default (the executor its 20 Hz loop was soaked with).
    processes = planned(tmp_path, groups=1, lock_step=False)
    assert not any('executor' in processes[name].parameters for name in servers)
    # A config that names a node's executor keeps it (its params file carries it; no override on top).
    config, node_parameters = graph.load(REPO / 'ros_ws' / 'src' / 'coto_bringup' / 'config' / 'graph.yaml',
                                         {'lock_step': True})
    node_parameters['planner']['executor'] = 'single'
    processes = {p.name: p for p in graph.plan(config, node_parameters, tmp_path / 'params', REPO)}
    assert 'executor' not in processes['g0/planner'].parameters
    assert 'executor: single' in processes['g0/planner'].params_file.read_text()
    assert processes['g0/sim'].parameters['executor'] == 'events'

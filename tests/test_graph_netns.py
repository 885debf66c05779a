"""The graph across hosts: a robot group and the learner in two network namespaces joined by a veth pair, DDS
discovery over that link (SUBNET, UDP only), nothing else reachable.

The test makes the namespaces itself and removes them afterwards. Each namespace has only its loopback and its
end of the veth pair (addresses of a private /30), so no traffic can leave the machine, and with shared-memory
transport off every byte between the robot's nodes and the learner crosses the link. Two checks, as a user runs
them on two machines:

* **lock-step evaluation**: the arbiter asks the learner for the policy's candidate over the link (decisions
  with the policy's candidate available, a policy share above zero);
* **online training**: the learner, on its own host, receives the robot's transitions and updates (its
  ``progress.csv``), and the robot's decisions then use the new version.

Skipped, with the reason, where namespaces cannot be made (not root, no ``ip``, no CAP_NET_ADMIN).
"""
from __future__ import annotations

import csv
import os
import re
import shutil
import subprocess

import pytest

from graph_harness import NodeProcess, node_environment, wait_until, write_fresh_policy

pytestmark = [pytest.mark.graph, pytest.mark.slow]

START_TIMEOUT = 120.0
PID = os.getpid()
ROBOT_NS, LEARNER_NS = f'coto-robot-{PID}', f'coto-learner-{PID}'
ROBOT_LINK, LEARNER_LINK = f'cotor{PID % 100000}', f'cotol{PID % 100000}'
# A /30 of the shared address space (RFC 6598), made unique per run: only these two addresses exist in the
# namespaces.
SUBNET = f'100.{64 + PID % 64}.{PID % 250}'
ROBOT_ADDRESS, LEARNER_ADDRESS = f'{SUBNET}.1', f'{SUBNET}.2'


def ip(*args: str) -> None:
    subprocess.run(['ip', *args], check=True, capture_output=True, text=True)


def make_namespaces() -> None:
    ip('netns', 'add', ROBOT_NS)
    ip('netns', 'add', LEARNER_NS)
    ip('link', 'add', ROBOT_LINK, 'type', 'veth', 'peer', 'name', LEARNER_LINK)
    for ns, link, address in ((ROBOT_NS, ROBOT_LINK, ROBOT_ADDRESS), (LEARNER_NS, LEARNER_LINK, LEARNER_ADDRESS)):
        ip('link', 'set', link, 'netns', ns)
        ip('-n', ns, 'addr', 'add', f'{address}/30', 'dev', link)
        ip('-n', ns, 'link', 'set', link, 'up')
        ip('-n', ns, 'link', 'set', 'lo', 'up')
        # DDS discovery multicasts (239.255.0.1): the link is the namespace's only route for it.
        ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', link)


def remove_namespaces() -> None:
    for ns in (ROBOT_NS, LEARNER_NS):      # deleting a namespace deletes its end of the veth pair, and the pair
        subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)


@pytest.fixture(scope='module')
def namespaces():
    if shutil.which('ip') is None:
        pytest.skip('no `ip` command (iproute2): cannot make network namespaces')
    if os.geteuid() != 0:
        pytest.skip('network namespaces need root (or CAP_NET_ADMIN); run as root to test the graph across hosts')
    try:
        make_namespaces()
    except subprocess.CalledProcessError as error:
        remove_namespaces()
        pytest.skip(f'cannot make network namespaces here: `{" ".join(error.cmd)}`: {error.stderr.strip()}')
    try:
        yield
    finally:
        remove_namespaces()


def node(name: str, executable: str, ns: str, ros_args: list[str], logs) -> NodeProcess:
    """A node process inside network namespace ``ns``, discovering over the link, UDP only."""
    env = node_environment(udp_only=True, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')
    process = NodeProcess(name, executable, ros_args, logs, env=env)
    process.argv = ['ip', 'netns', 'exec', ns, *process.argv]
    return process


def addresses_in(ns: str) -> set[str]:
    out = subprocess.run(['ip', '-n', ns, '-o', '-4', 'addr', 'show'], check=True, capture_output=True,
                         text=True).stdout
    return set(re.findall(r'inet (\d+\.\d+\.\d+\.\d+)', out))


def robot_group(logs, extra_arbiter: list[str]) -> dict[str, NodeProcess]:
    group = ['-r', '__ns:=/g0']
    return {
        'sim': node('sim', 'sim', ROBOT_NS, group + ['-p', 'real_time:=false'], logs),
        'planner': node('planner', 'planner', ROBOT_NS, group, logs),
        'arbiter': node('arbiter', 'arbiter', ROBOT_NS, group + [
            '-r', 'act:=/act', '-r', 'transition:=/transition', '-p', 'lock_step:=true', '-p', 'first_seed:=0',
            '-p', 'learner_timeout_s:=0.5', '-p', 'planner_timeout_s:=0.5', '-p', 'simulate_timeout_s:=0.5',
            *extra_arbiter], logs),
    }


def stop(nodes: dict[str, NodeProcess]) -> None:
    for name in ('arbiter', 'learner', 'planner', 'sim'):
        if name in nodes and nodes[name].alive:
            nodes[name].interrupt()


def logs_of(nodes: dict[str, NodeProcess]) -> str:
    return '\n'.join(f'----- {name} (exit {n.returncode}) -----\n{n.log()[-2500:]}' for name, n in nodes.items())


def policy_shares(arbiter_log: str) -> list[float]:
    return [float(share) for share in re.findall(r'(\d+)% policy actions', arbiter_log)]


def test_the_namespaces_hold_only_their_own_addresses(namespaces):
    assert addresses_in(ROBOT_NS) == {'127.0.0.1', ROBOT_ADDRESS}
    assert addresses_in(LEARNER_NS) == {'127.0.0.1', LEARNER_ADDRESS}


def test_lock_step_evaluation_asks_a_learner_on_another_host(namespaces, tmp_path):
    policy = write_fresh_policy(tmp_path / 'policy.pt')
    nodes = robot_group(tmp_path / 'logs', ['-p', 'episodes:=2', '-p', 'deterministic:=true'])
    nodes['learner'] = node('learner', 'learner', LEARNER_NS, ['-p', f'policy_file:={policy}'], tmp_path / 'logs')
    try:
        for process in nodes.values():
            process.start()
        assert wait_until(lambda: not nodes['arbiter'].alive, 4 * START_TIMEOUT, poll=0.2), logs_of(nodes)
        assert nodes['arbiter'].returncode == 0, logs_of(nodes)
        log = nodes['arbiter'].log()
        assert '2 episodes done' in log, logs_of(nodes)
        shares = policy_shares(log)
        assert len(shares) == 2 and all(share > 0 for share in shares), logs_of(nodes)   # act crossed the link
    finally:
        stop(nodes)


def test_online_training_with_the_learner_on_another_host(namespaces, tmp_path):
    out = tmp_path / 'learner'
    nodes = robot_group(tmp_path / 'logs', ['-p', 'episodes:=3', '-p', 'deterministic:=false'])
    nodes['learner'] = node('learner', 'learner', LEARNER_NS, [
        '-p', 'training:=true', '-p', f'out_dir:={out}', '-p', 'update_every:=200', '-p', 'tensorboard:=false',
        '-p', 'ppo.n_epochs:=2'], tmp_path / 'logs')
    try:
        for process in nodes.values():
            process.start()
        assert wait_until(lambda: not nodes['arbiter'].alive, 4 * START_TIMEOUT, poll=0.2), logs_of(nodes)
        assert nodes['arbiter'].returncode == 0 and '3 episodes done' in nodes['arbiter'].log(), logs_of(nodes)
        assert wait_until(lambda: (out / 'progress.csv').exists(), 60.0), logs_of(nodes)
        with (out / 'progress.csv').open(newline='') as f:
            rows = list(csv.DictReader(f))
        # 600 transitions crossed the link: updates after 200, 400 and 600 (the last may still be running).
        assert len(rows) >= 2, logs_of(nodes)
        assert all(int(float(r['ppo_samples'])) + int(float(r['bc_samples'])) > 0 for r in rows)
        assert all(share > 0 for share in policy_shares(nodes['arbiter'].log()))
    finally:
        stop(nodes)

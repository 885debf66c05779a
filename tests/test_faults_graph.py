"""Faults in a real-time graph: the planner, the learner and the sim are SIGKILLed and restarted while the
arbiter drives the car at 20 Hz; then the arbiter itself dies and the sim's watchdog must brake.

One graph (sim real-time + planner + learner + arbiter, each a `python -m <node module>` subprocess, exactly
what `ros2 run` starts) serves the whole module; each test first brings back whatever a previous test left
dead and waits until the graph is healthy again, so the tests do not depend on their order.

What "safe" means per fault (coto_arbiter/arbiter_node.py, design.md §4-5):

* planner dead -> the control steps still get a command (the previous plan shifted, then the policy's,
  which is bounded), the decision record says the planner did not answer;
* learner dead -> TO only, and the record says the policy is missing;

  in both, the arbiter keeps commanding the steps it observes (a degraded decision waits for the dead peer
  only until its deadline). How many steps a machine gets commanded within one control period, and how often
  its watchdog then brakes, depends on its load: bench/soak.py measures that, these tests do not;
* sim dead -> the arbiter publishes no command (there is nothing to command) and its records say
  "sim absent";
* arbiter dead -> the sim brakes (v = 0, SOURCE_FALLBACK) once its watchdog timeout has passed without a
  command, at its first control tick after it.

Each fault ends when the node is restarted and the decision records show it answering again.
"""
from __future__ import annotations

import math
import os
import time

import pytest

rclpy = pytest.importorskip('rclpy')
from coto_interfaces.msg import CarCommand, Decision, Observation, StepFeedback  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from graph_harness import NodeProcess, Probe, stamp_seconds, wait_until, write_fresh_policy  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

NAMESPACE = f'/faults_{os.getpid()}'
PERIOD = 0.05                 # the sim's control period [s]
EPISODE_STEPS = 200          # the sim's default episode length
HORIZON = 20                 # the planner's default horizon_steps
OUTAGE_STEPS = 40             # control steps (2 s) each outage lasts at least
MARGIN_STEPS = 3              # control steps after a kill that may still see the killed node's answers
WATCHDOG = 0.2                # the sim's default watchdog_timeout_s [s]
START_TIMEOUT = 120.0         # a node process from exec to answering (torch / CasADi imports on a loaded CI box)
RL, TO, FALLBACK, UNKNOWN = (CarCommand.SOURCE_RL, CarCommand.SOURCE_TO, CarCommand.SOURCE_FALLBACK,
                             CarCommand.SOURCE_UNKNOWN)


class RealTimeGraph:
    def __init__(self, tmp_path) -> None:
        policy = write_fresh_policy(tmp_path / 'policy.pt')
        ns = ['-r', f'__ns:={NAMESPACE}']
        logs = tmp_path / 'logs'
        self.nodes = {
            'sim': NodeProcess('sim', 'sim', ns + ['-p', 'real_time:=true', '-p', f'watchdog_timeout_s:={WATCHDOG}'],
                               logs),
            'planner': NodeProcess('planner', 'planner', ns, logs),
            'learner': NodeProcess('learner', 'learner', ns + ['-p', f'policy_file:={policy}'], logs),
            # The defaults (20 ms for plan and act, 30 ms for simulate): one decision fits in a control period.
            'arbiter': NodeProcess('arbiter', 'arbiter', ns + ['-p', 'lock_step:=false', '-p', 'mode:=coto',
                                                              '-p', 'deterministic:=true'], logs),
        }
        self.probe = Probe('faults_probe', NAMESPACE)
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self.decisions = self.probe.subscribe(Decision, 'decision', reliable)
        self.commands = self.probe.subscribe(CarCommand, 'cmd', 1000)
        self.feedback = self.probe.subscribe(StepFeedback, 'step_feedback', 1000)
        self.observations = self.probe.subscribe(Observation, 'observation', 1000)
        for node in self.nodes.values():
            node.start()

    def ensure_running(self) -> None:
        for node in self.nodes.values():
            if not node.alive:
                node.start()

    def logs(self) -> str:
        return '\n'.join(f'----- {name} (exit {node.returncode}) -----\n{node.log()[-3000:]}'
                         for name, node in self.nodes.items())

    def decisions_since(self, t: float) -> list[Decision]:
        return [d for arrived, d in self.probe.snapshot(self.decisions) if arrived >= t]

    def wait_healthy(self, timeout: float = START_TIMEOUT) -> float:
        """Until 10 consecutive decisions made from now on had both candidates simulated; returns the time it
        happened."""
        called = time.monotonic()

        def healthy() -> bool:
            recent = [d for t, d in self.probe.snapshot(self.decisions)[-10:] if t >= called]
            return len(recent) == 10 and all(d.to_available and d.rl_available and d.winner in (RL, TO)
                                             and math.isfinite(d.to_reward) and math.isfinite(d.rl_reward)
                                             for d in recent)
        assert wait_until(healthy, timeout, poll=0.05), f'the graph never became healthy\n{self.logs()}'
        return self.probe.snapshot(self.decisions)[-1][0]

    def close(self) -> None:
        for name in ('arbiter', 'planner', 'learner', 'sim'):
            if self.nodes[name].alive:
                self.nodes[name].interrupt()
        self.probe.close()


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    graph = RealTimeGraph(tmp_path_factory.mktemp('faults'))
    try:
        yield graph
    finally:
        graph.close()


def command_flow(graph: RealTimeGraph, since: float, until: float) -> dict:
    """How the control steps the sim took in [since, until] (wall-clock stamps of its observations) were
    commanded. Stamps, not our arrival times: this process is one of many on a loaded 2-core machine."""
    observations = [o for _, o in graph.probe.snapshot(graph.observations)
                    if since <= stamp_seconds(o.header.stamp) <= until
                    # The last observation of an episode (truncated) is followed at once by the next
                    # episode's first: it needs no command.
                    and o.step < EPISODE_STEPS]
    decided = {(d.episode, d.step): d for _, d in graph.probe.snapshot(graph.decisions) if d.winner != UNKNOWN}
    chosen = [decided[(o.episode, o.step)] for o in observations if (o.episode, o.step) in decided]
    for d in chosen:   # whatever degraded, the executed command is a bounded, finite one
        assert math.isfinite(d.executed.velocity) and abs(d.executed.velocity) <= 3.0, d
        assert math.isfinite(d.executed.steering_angle) and abs(d.executed.steering_angle) <= 0.7, d
    braked = [f for _, f in graph.probe.snapshot(graph.feedback)
              if since <= stamp_seconds(f.header.stamp) <= until and f.command.source == FALLBACK]
    latencies = sorted(d.decision_latency for d in chosen)
    return {'steps': len(observations), 'commanded': len(chosen),
            'in_time': sum(latency < PERIOD for latency in latencies),
            'max_latency_ms': 1e3 * latencies[-1] if latencies else math.nan,
            'watchdog_brakes': len(braked)}


def assert_commands_kept_flowing(graph: RealTimeGraph, since: float, until: float) -> dict:
    """The sim kept stepping and the arbiter kept commanding it: most observed steps got a decision with a
    command, and most steps were driven, not braked by the watchdog.

    Only what a fault could break is asserted, not what the machine's load decides: a process starved for a
    while makes the arbiter skip a step or answer late and the sim then rightly brake, whereas an arbiter
    that waited for its dead peer would command next to none. How many steps an idle machine commands within
    one period (all of them) is bench/soak.py's to count."""
    flow = command_flow(graph, since, until)
    assert flow['steps'] >= 10, f'the sim did not step through the window: {flow}'
    assert flow['commanded'] >= 0.5 * flow['steps'], f'the arbiter stopped commanding: {flow}'
    assert flow['watchdog_brakes'] <= 0.5 * flow['steps'], f'the sim braked on most steps: {flow}'
    return flow


def assert_recovered(graph: RealTimeGraph, healthy_at: float, seconds: float = 2.0) -> None:
    """After recovery, a steady stretch: the steps commanded, most of them with both candidates again
    (a peer that misses its deadline on a loaded machine makes a step single-candidate, and says so).

    (The rejoin itself is not held to this: a starting node spends seconds of CPU on imports, and on a
    loaded 2-core machine the other processes then stall; the sim's watchdog braking during such a stall is
    the designed safe reaction.)"""
    since = last_stamp(graph.probe.snapshot(graph.observations))
    assert wait_until(lambda: last_stamp(graph.probe.snapshot(graph.observations)) > since + seconds + PERIOD
                      and last_stamp(graph.probe.snapshot(graph.decisions)) > since + seconds, 60.0), \
        'the graph stopped stepping after the recovery'
    flow = assert_commands_kept_flowing(graph, since, since + seconds)
    decisions = [d for d in graph.decisions_since(healthy_at) if stamp_seconds(d.header.stamp) <= since + seconds]
    full = sum(d.to_available and d.rl_available for d in decisions)
    assert full >= 0.5 * len(decisions), f'{full} of {len(decisions)} steps with both candidates; {flow}'


def decided_after(graph: RealTimeGraph, killed_at: float, killed_wall: float) -> list[Decision]:
    """The decisions of the control steps after the kill, with a margin of MARGIN_STEPS periods: the step under
    way at the kill may still be answered, an answer to a request asked ahead for the next step may be used
    then, a late observation (loaded machine) moves that step a period or two later, and the killed process
    takes its time to die. "sim absent" records are left out: a process stalled on a loaded machine can make
    the arbiter miss observations for 150 ms, which it then (truly) records, and the flow check counts."""
    return [d for d in graph.decisions_since(killed_at)
            if d.winner != UNKNOWN
            and stamp_seconds(d.header.stamp) - d.decision_latency > killed_wall + MARGIN_STEPS * PERIOD]


def last_stamp(received: list) -> float:
    return stamp_seconds(received[-1][1].header.stamp)


def test_planner_killed_and_restarted(graph):
    graph.ensure_running()
    graph.wait_healthy()
    killed_wall = time.time()
    killed_at = graph.nodes['planner'].kill()
    # While the previous plan lasts (horizon_steps = 20 stages) its next command is used, flagged degraded;
    # then the policy drives alone.
    assert wait_until(lambda: sum('no previous plan left' in d.degraded_reason
                                  for d in graph.decisions_since(killed_at)) >= 20, 60.0), graph.logs()
    outage = decided_after(graph, killed_at, killed_wall)
    assert outage and all('plan: no answer within' in d.degraded_reason for d in outage), \
        [d.degraded_reason for d in outage[:5]]
    shifted = [i for i, d in enumerate(outage) if d.to_available]
    assert shifted and shifted == list(range(len(shifted))) and len(shifted) <= HORIZON - 1, \
        f'the previous plan must be used first, for at most {HORIZON - 1} steps: {shifted}'
    for d in outage[:len(shifted)]:
        assert d.planner_degraded and not d.planner_success and d.winner in (RL, TO) \
            and 'previous plan shifted' in d.degraded_reason, d
    for d in outage[len(shifted):]:
        assert not d.to_available and 'no previous plan left' in d.degraded_reason, d
        if d.rl_available:
            assert d.winner == RL and 'no TO action: policy only' in d.degraded_reason, d
        else:                # a stalled learner too (loaded machine): no candidate at all, so it brakes
            assert d.winner == FALLBACK and d.executed.velocity == 0.0 and 'no candidate' in d.degraded_reason, d
    restart_wall = time.time()
    assert_commands_kept_flowing(graph, killed_wall, restart_wall)

    graph.nodes['planner'].start()
    assert wait_until(lambda: any(d.planner_success and not d.planner_degraded and d.to_available
                                  for d in graph.decisions_since(killed_at)), START_TIMEOUT, poll=0.05), \
        graph.logs()
    recovered = graph.wait_healthy()
    assert_recovered(graph, recovered)


def test_learner_killed_and_restarted(graph):
    graph.ensure_running()
    graph.wait_healthy()
    killed_wall = time.time()
    killed_at = graph.nodes['learner'].kill()
    assert wait_until(lambda: len([d for d in graph.decisions_since(killed_at) if not d.rl_available])
                      >= OUTAGE_STEPS, 60.0), graph.logs()
    outage = decided_after(graph, killed_at, killed_wall)
    assert outage and all(not d.rl_available and 'act: no answer within' in d.degraded_reason
                          and math.isnan(d.rl_reward) for d in outage), [d.degraded_reason for d in outage[:3]]
    for d in outage:
        if d.to_available:
            assert d.winner == TO and 'no policy action: TO only' in d.degraded_reason, d
        else:                # a late planner too with no plan to shift (loaded machine): no candidate, it brakes
            assert d.winner == FALLBACK and d.executed.velocity == 0.0 and 'no candidate' in d.degraded_reason, d
    restart_wall = time.time()
    assert_commands_kept_flowing(graph, killed_wall, restart_wall)

    graph.nodes['learner'].start()
    recovered = graph.wait_healthy()
    assert_recovered(graph, recovered)


def test_sim_killed_and_restarted(graph):
    graph.ensure_running()
    graph.wait_healthy()
    killed_wall = time.time()
    killed_at = graph.nodes['sim'].kill()
    assert wait_until(lambda: any(d.winner == UNKNOWN and d.degraded_reason.startswith('sim absent')
                                  for d in graph.decisions_since(killed_at)), 30.0), graph.logs()
    graph.nodes['sim'].start()
    assert wait_until(lambda: any(d.winner in (RL, TO) and stamp_seconds(d.header.stamp) > killed_wall + PERIOD
                                  for d in graph.decisions_since(killed_at)), START_TIMEOUT, poll=0.05), \
        graph.logs()
    back_wall = min(stamp_seconds(d.header.stamp) for d in graph.decisions_since(killed_at)
                    if d.winner in (RL, TO) and stamp_seconds(d.header.stamp) > killed_wall + PERIOD)
    # While the sim was away: "sim absent" records, again and again (every 3 control periods on an idle
    # machine; a starved arbiter - the new sim's start-up costs seconds of CPU - writes one late now and then,
    # one that stopped reporting would leave seconds without any), and no command at all: the last observation
    # before the kill may still be decided just after.
    absent = [d for d in graph.decisions_since(killed_at)
              if killed_wall + PERIOD < stamp_seconds(d.header.stamp) < back_wall]
    assert len(absent) >= 3 and all(d.winner == UNKNOWN and 'no command' in d.degraded_reason for d in absent)
    stamps = [stamp_seconds(d.header.stamp) for d in absent]
    assert max((b - a for a, b in zip(stamps, stamps[1:])), default=0.0) < 3.0, stamps
    stray = [c for _, c in graph.probe.snapshot(graph.commands)
             if killed_wall + PERIOD < stamp_seconds(c.header.stamp) < back_wall]
    assert not stray, f'{len(stray)} commands published while the sim was dead'

    graph.wait_healthy()
    # The new sim is commanded at every step from then on. (Our probe discovers the new sim on its own
    # schedule: wait until it has heard 40 of its control steps.)
    assert wait_until(lambda: len([o for _, o in graph.probe.snapshot(graph.observations)
                                   if stamp_seconds(o.header.stamp) > back_wall]) >= 40, 60.0), \
        'the probe never heard the restarted sim'
    assert_recovered(graph, graph.probe.snapshot(graph.decisions)[-1][0])


def test_arbiter_killed_the_sim_watchdog_brakes(graph):
    graph.ensure_running()
    graph.wait_healthy()
    # Driving: the commands just before the kill are not already a stop.
    assert wait_until(lambda: any(abs(f.command.velocity) > 0.5
                                  for _, f in graph.probe.snapshot(graph.feedback)[-5:]), 10.0), \
        'the car is not being driven'
    killed_wall = time.time()
    graph.nodes['arbiter'].kill()
    # A second after the kill the last command is five timeouts old: from then on every step brakes. Wait
    # until such a step has been heard; every step before it is in the snapshot then (in order).
    assert wait_until(lambda: last_stamp(graph.probe.snapshot(graph.feedback)) > killed_wall + 1.0, 60.0), \
        graph.logs()
    steps = [f for _, f in graph.probe.snapshot(graph.feedback)]
    last_driven = max(i for i, f in enumerate(steps) if f.command.source in (RL, TO))
    first_brake = steps[last_driven + 1]
    braking = steps[last_driven + 1:]
    assert all(f.command.source == FALLBACK and f.command.velocity == 0.0 for f in braking)
    # Judged on stamps (this probe's arrival times say nothing about the sim's): the arbiter stamps a command
    # just before sending it, the sim stamps its decision to brake. Never before the timeout:
    silence = stamp_seconds(first_brake.command.header.stamp) - stamp_seconds(steps[last_driven].command.header.stamp)
    assert silence >= WATCHDOG - 0.001, f'braked {silence:.3f} s after the last command (watchdog {WATCHDOG} s)'
    # ... and at the first tick after it: within a timeout the sim's timer runs at most WATCHDOG / PERIOD + 3
    # ticks (late ticks are not caught up), so a watchdog that waited longer would repeat the command more.
    repeats = sum(f.command.header.stamp == steps[last_driven].command.header.stamp for f in steps)
    assert repeats <= round(WATCHDOG / PERIOD) + 3, f'the last command was executed {repeats} times'

    def speed() -> float:
        observation = graph.probe.snapshot(graph.observations)[-1][1]
        return math.hypot(observation.vx, observation.vy)
    assert wait_until(lambda: speed() < 0.05, 30.0, poll=0.05), f'still moving at {speed():.2f} m/s'

    graph.nodes['arbiter'].start()
    graph.wait_healthy()
    assert wait_until(lambda: graph.probe.snapshot(graph.feedback)[-1][1].command.source in (RL, TO), 30.0), \
        'the watchdog did not release when commands came back'

"""Hostile input for the sim: bounded log and memory whatever a client sends, every field validated.

A sim process in lock-step and one in real time, in namespaces of their own, each fed by a probe:

* ``step`` and ``simulate`` requests whose command frame_id is 16 MB, or 257 characters to 256 KiB: refused in
  one short line that gives the length, never the string; the log grows by one line per period; the node's RSS
  stays within a stated bound; valid steps in between are served;
* a command ``source`` that is none of CarCommand.SOURCE_* is refused (it used to be echoed in step_feedback);
* in real time, a flood of ``cmd`` messages with huge frame ids is dropped (counted), costs one line per period,
  and the car keeps its clock and the valid commander.
"""
from __future__ import annotations

import os

import pytest

rclpy = pytest.importorskip('rclpy')
from coto_interfaces.msg import CarCommand, StepFeedback  # noqa: E402
from coto_interfaces.srv import Reset, Simulate, Step  # noqa: E402

from graph_harness import NodeProcess, Probe, node_environment, rss_bytes, wait_until  # noqa: E402

pytestmark = pytest.mark.graph

MiB = 1024 * 1024
ANSWER_TIMEOUT_S = 60.0     # generous: a loaded 2-core machine; what is asserted is that an answer comes
HUGE_FRAME_IDS = 10
HUGE_FRAME_ID_LENGTH = 16 * MiB
LONG_FRAME_IDS = 150
#: Stated bounds: what a flood may add to the sim's RSS, and to its log.
RSS_GROWTH_BOUND = 128 * MiB
LOG_GROWTH_BOUND = 64 * 1024
#: The sim's cmd subscription depth (KEEP_LAST).
CMD_QUEUE_DEPTH = 10
FLOODS = 6


def command(frame: str = '', velocity: float = 1.0, source: int = CarCommand.SOURCE_EXTERNAL) -> CarCommand:
    message = CarCommand(velocity=velocity, steering_angle=0.1, source=source)
    message.header.frame_id = frame
    return message


class Sim:
    def __init__(self, tmp_path, *parameters: str) -> None:
        self.namespace = f'/hostile_sim_{os.getpid()}_{tmp_path.name}'
        args = ['-r', f'__ns:={self.namespace}']
        for parameter in parameters:
            args += ['-p', parameter]
        self.node = NodeProcess('sim', 'sim', args, tmp_path, env=node_environment(udp_only=True)).start()
        self.probe = Probe('hostile_sim_probe', self.namespace)

    def call(self, client, message):
        response = self.probe.call(client, message, timeout=ANSWER_TIMEOUT_S)
        assert response is not None, f'no answer within {ANSWER_TIMEOUT_S} s:\n{self.node.log()[-3000:]}'
        return response

    def close(self) -> None:
        self.probe.close()
        if self.node.alive:
            self.node.kill()


@pytest.fixture
def sim_factory(tmp_path):
    started = []

    def start(*parameters: str) -> Sim:
        sim = Sim(tmp_path / f'sim{len(started)}', *parameters)
        started.append(sim)
        return sim
    try:
        yield start
    finally:
        for sim in started:
            sim.close()


def test_long_frame_ids_and_foreign_sources_are_refused_in_short_lines(sim_factory):
    sim = sim_factory()
    reset, step = sim.probe.client(Reset, 'reset'), sim.probe.client(Step, 'step')
    simulate = sim.probe.client(Simulate, 'simulate')
    assert sim.call(reset, Reset.Request(seed=1)).success
    served = sim.call(step, Step.Request(command=command('base_link')))
    assert served.success and served.feedback.step == 1
    log_before, rss_before = len(sim.node.log()), rss_bytes(sim.node.pid)
    lengths = [HUGE_FRAME_ID_LENGTH] * HUGE_FRAME_IDS + [257 + 907 * k % (256 * 1024) for k in range(LONG_FRAME_IDS)]
    for index, length in enumerate(lengths):
        frame = 'x' * length
        request = (Step.Request(command=command(frame)) if index % 2 else
                   Simulate.Request(candidates=[command('base_link'), command(frame)]))
        refused = sim.call(step if index % 2 else simulate, request)
        assert not refused.success and f'frame_id is {length} characters, more than 256' in refused.message, \
            refused.message[:200]
        assert len(refused.message) <= 300, len(refused.message)
        if index % 40 == 0:
            assert sim.call(step, Step.Request(command=command())).success   # served in between
    growth = len(sim.node.log()) - log_before
    assert growth < LOG_GROWTH_BOUND, growth
    assert 'x' * 65 not in sim.node.log()
    rss_growth = rss_bytes(sim.node.pid) - rss_before
    assert rss_growth < RSS_GROWTH_BOUND, f'RSS grew by {rss_growth / MiB:.0f} MiB'

    feedback = sim.probe.subscribe(StepFeedback, 'step_feedback')
    for source in (5, 17, 255):
        refused = sim.call(step, Step.Request(command=command(source=source)))
        assert not refused.success and f'command source {source} is not one of CarCommand.SOURCE_*' in refused.message
    assert sim.call(step, Step.Request(command=command(source=CarCommand.SOURCE_TO))).success
    assert wait_until(lambda: sim.probe.snapshot(feedback), 30.0)
    assert {message.command.source for _, message in sim.probe.snapshot(feedback)} == {CarCommand.SOURCE_TO}
    assert sim.node.interrupt() == 0, sim.node.log()[-3000:]


def test_a_real_time_flood_of_huge_commands_is_dropped_and_the_commander_keeps_the_car(sim_factory):
    sim = sim_factory('real_time:=true', 'watchdog_timeout_s:=2.0')
    feedback = sim.probe.subscribe(StepFeedback, 'step_feedback')
    publisher = sim.probe.node.create_publisher(CarCommand, 'cmd', 10)
    assert wait_until(lambda: publisher.get_subscription_count() >= 1, ANSWER_TIMEOUT_S)
    assert wait_until(lambda: len(sim.probe.snapshot(feedback)) >= 5, ANSWER_TIMEOUT_S), sim.node.log()[-2000:]
    log_before, rss = len(sim.node.log()), [rss_bytes(sim.node.pid)]
    for _flood in range(FLOODS):
        for index in range(HUGE_FRAME_IDS + LONG_FRAME_IDS):
            publisher.publish(command('y' * (HUGE_FRAME_ID_LENGTH if index < HUGE_FRAME_IDS else 300 + index)))
            publisher.publish(command('base_link', velocity=1.5))     # the real commander, interleaved
        # The commander goes on at 20 Hz, as a commander does: once the flood is drained, it has the car (on a
        # loaded machine the sim may brake while it drains, after watchdog_timeout_s without a valid command:
        # the designed reaction, not a loss of the car).
        settled = len(sim.probe.snapshot(feedback))

        def commander_has_the_car(settled=settled) -> bool:
            publisher.publish(command('base_link', velocity=1.5))
            snapshot = sim.probe.snapshot(feedback)
            recent = [message for _, message in snapshot[-10:]]
            return len(snapshot) >= settled + 20 and all(
                m.command.source == CarCommand.SOURCE_EXTERNAL and m.command.velocity == 1.5 for m in recent)
        assert wait_until(commander_has_the_car, ANSWER_TIMEOUT_S, poll=0.05), \
            [(m.command.source, m.command.velocity) for _, m in sim.probe.snapshot(feedback)[-10:]]
        rss.append(rss_bytes(sim.node.pid))
    log = sim.node.log()
    assert len(log) - log_before < LOG_GROWTH_BOUND and 'y' * 65 not in log
    assert 'cmd dropped' in log
    # The middleware holds up to the subscription's depth of messages before the node sees any, and the allocator
    # keeps what it once held: six floods may cost that twice over (measured: 176 -> 321 MiB after the first,
    # 411 MiB from the fourth on, flat), never a share per flood (it used to grow by ~190 MB per pass).
    growth = rss[-1] - rss[0]
    assert growth < 2 * CMD_QUEUE_DEPTH * HUGE_FRAME_ID_LENGTH + RSS_GROWTH_BOUND, \
        f'RSS grew by {growth / MiB:.0f} MiB over {FLOODS} floods: {[round(r / MiB) for r in rss]} MiB'
    assert sim.node.interrupt() == 0, sim.node.log()[-3000:]

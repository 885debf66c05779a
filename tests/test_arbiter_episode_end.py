"""The real-time arbiter and a sim that moves on to the next episode while a step is still to be decided.

At an automatic reset the sim publishes the old episode's last observation and at once the new episode's first;
a restarted sim starts over. The old state no longer exists: no decision record and no command may be
published for it. The graph test (`test_graph_realtime.py`) sees the shadow simulation answered from the new
episode; here there is none (mode `policy-only`), so the arbiter has only the observations it heard, and the
timing is made certain instead of likely: the arbiter (in this process, its own context) asks a learner of this
test whose answers are held until the test has published what happens meanwhile.
"""
from __future__ import annotations

import threading

import pytest

from test_graph_support import START_TIMEOUT, Probe

import rclpy  # noqa: E402
from rclpy.callback_groups import ReentrantCallbackGroup  # noqa: E402
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from coto_arbiter.arbiter_node import ArbiterNode  # noqa: E402
from coto_ros.executors import make_executor  # noqa: E402
from coto_interfaces.msg import CarCommand, CarState, Decision, Observation  # noqa: E402
from coto_interfaces.srv import Act  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402

pytestmark = pytest.mark.graph

NS = '/tee'
WAIT = 20.0
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


def spin(executor, context, done: threading.Event) -> None:
    while context.ok() and not done.is_set():
        try:
            executor.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            return
        except Exception:  # noqa: BLE001 - shutdown races
            if not context.ok():
                return
            raise


class HeldLearner:
    """Serves ``act``; each answer waits until :meth:`release` (or close). The request's ``vx`` names the step."""

    def __init__(self, name: str) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('held_learner', namespace=NS, context=self.context)
        self.condition = threading.Condition()
        self.asked: list[float] = []
        self.released = 0
        self.closing = False
        self.node.create_service(Act, name, self._on_act, callback_group=ReentrantCallbackGroup())
        self.executor = MultiThreadedExecutor(num_threads=3, context=self.context)
        self.executor.add_node(self.node)
        self.done = threading.Event()
        self.thread = threading.Thread(target=spin, args=(self.executor, self.context, self.done), daemon=True)
        self.thread.start()

    def _on_act(self, request, response):
        with self.condition:
            self.asked.append(request.observation[3])
            number = len(self.asked)
            self.condition.notify_all()
            self.condition.wait_for(lambda: self.released >= number or self.closing, timeout=60.0)
        response.success = True
        response.action = [0.5, 0.0]
        response.policy_version = 1
        return response

    def wait_asked(self, count: int) -> bool:
        with self.condition:
            return self.condition.wait_for(lambda: len(self.asked) >= count, timeout=WAIT)

    def release(self, count: int = 1) -> None:
        with self.condition:
            self.released += count
            self.condition.notify_all()

    def close(self) -> None:
        with self.condition:
            self.closing = True
            self.condition.notify_all()
        self.executor.shutdown(timeout_sec=2.0)
        self.done.set()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


class FakeSim:
    """The sim's topics: one control step is an observation, a state and a goal of one stamp. The state's and
    the observation's ``vx`` name the step (100 x episode + step), so the learner's requests say what was asked."""

    def __init__(self, probe: Probe) -> None:
        self.node = probe.node
        self.observation = self.node.create_publisher(Observation, f'{NS}/observation', RELIABLE)
        self.state = self.node.create_publisher(CarState, f'{NS}/car_state', RELIABLE)
        self.goal = self.node.create_publisher(PointStamped, f'{NS}/goal', RELIABLE)

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in (self.observation, self.state, self.goal))

    def publish(self, episode: int, step: int, parts=('state', 'goal', 'observation')) -> tuple[int, int]:
        stamp = self.node.get_clock().now().to_msg()
        name = float(100 * episode + step)
        messages = {'state': CarState(vx=name), 'goal': PointStamped(),
                    'observation': Observation(episode=episode, step=step, distance_to_goal=3.0, vx=name)}
        messages['goal'].point.x, messages['goal'].point.y = 3.0, 1.0
        for part in parts:
            message = messages[part]
            message.header.stamp, message.header.frame_id = stamp, 'odom'
            getattr(self, part).publish(message)
        return stamp.sec, stamp.nanosec


class WatchedArbiter(ArbiterNode):
    """The arbiter node, telling the test what it has heard and which complete step its loop has taken up
    (nothing else changes: the real callbacks and loop run)."""

    def __init__(self, **kwargs) -> None:
        self.watch = threading.Condition()
        self.heard: set[tuple[str, int, int]] = set()       # (topic, stamp sec, nanosec)
        self.taken: list[tuple[int, int]] = []              # (episode, step) of each complete step taken up
        super().__init__(**kwargs)

    def _hear(self, topic: str, msg) -> None:
        with self.watch:
            self.heard.add((topic, msg.header.stamp.sec, msg.header.stamp.nanosec))
            self.watch.notify_all()

    def _on_state(self, msg) -> None:
        super()._on_state(msg)
        self._hear('state', msg)

    def _on_goal(self, msg) -> None:
        super()._on_goal(msg)
        self._hear('goal', msg)

    def _on_observation(self, msg) -> None:
        super()._on_observation(msg)
        self._hear('observation', msg)

    def _next_inputs(self, timeout: float):
        inputs = super()._next_inputs(timeout)
        if inputs is not None:
            with self.watch:
                self.taken.append((int(inputs[0].episode), int(inputs[0].step)))
                self.watch.notify_all()
        return inputs

    def wait_heard(self, stamp: tuple[int, int], parts=('state', 'goal', 'observation')) -> bool:
        with self.watch:
            return self.watch.wait_for(lambda: all((part, *stamp) in self.heard for part in parts), timeout=WAIT)

    def wait_taken(self, key: tuple[int, int]) -> bool:
        with self.watch:
            return self.watch.wait_for(lambda: key in self.taken, timeout=WAIT)


@pytest.fixture
def graph():
    learner = HeldLearner('act')
    probe = Probe('episode_end_probe')
    decisions = probe.subscribe(Decision, f'{NS}/decision')
    commands = probe.subscribe(CarCommand, f'{NS}/cmd')
    sim = FakeSim(probe)
    context = rclpy.Context()
    rclpy.init(context=context)
    # A long learner deadline (its answers are held on purpose) and control period (no 'sim absent' meanwhile).
    node = WatchedArbiter(namespace=NS, context=context, parameter_overrides=[
        Parameter('lock_step', value=False), Parameter('mode', value='policy-only'),
        Parameter('deterministic', value=True), Parameter('learner_timeout_s', value=10.0),
        Parameter('control_period_s', value=10.0)])
    executor, _ = make_executor(node.executor_kind, context)
    executor.add_node(node)
    done = threading.Event()
    thread = threading.Thread(target=spin, args=(executor, context, done), daemon=True)
    thread.start()
    try:
        assert probe.wait_until(lambda: sim.matched() and node._decision_pub.get_subscription_count() > 0
                                and node._cmd_pub.get_subscription_count() > 0 and node._act.service_is_ready(),
                                START_TIMEOUT), 'the arbiter, the probe and the learner never matched'
        node.start()
        yield node, learner, sim, probe, decisions, commands
    finally:
        learner.release(1000)
        node.stop()
        done.set()
        thread.join(timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        learner.close()
        probe.close()


def decided(probe: Probe, topic) -> list[tuple[int, int]]:
    with probe.condition:
        return [(d.episode, d.step) for d in topic.messages if d.winner != CarCommand.SOURCE_UNKNOWN]


def test_no_decision_or_command_for_a_step_of_an_episode_that_is_over(graph):
    node, learner, sim, probe, decisions, commands = graph

    def decide(episode: int, step: int, asked: int) -> None:
        assert node.wait_heard(sim.publish(episode, step))
        assert learner.wait_asked(asked), learner.asked
        learner.release()
        assert probe.wait_until(lambda: (episode, step) in decided(probe, decisions), WAIT), decided(probe, decisions)

    decide(1, 4, asked=1)                     # a normal step: decided and commanded

    # 1. The sim resets while step 5 is being decided: the learner is asked about it, the new episode's first
    #    observation is heard, then the answer comes.
    sim.publish(1, 5)
    assert learner.wait_asked(2)
    assert node.wait_heard(sim.publish(2, 0, parts=('state', 'observation')), parts=('state', 'observation'))
    learner.release()
    decide(2, 0, asked=3)                     # the new episode's first step, complete
    assert decided(probe, decisions) == [(1, 4), (2, 0)], 'decided step 5 of episode 1, which was over'

    # 2. A sim restarts (its first episode is 0) while the arbiter is busy with step 1, and step 2 of the old
    #    sim's episode, complete before, is still waiting: the loop must see that it is over before asking
    #    anyone about it.
    sim.publish(2, 1)
    assert learner.wait_asked(4)
    assert node.wait_heard(sim.publish(2, 2))
    assert node.wait_heard(sim.publish(0, 0, parts=('observation',)), parts=('observation',))
    learner.release()
    assert node.wait_taken((2, 2)), node.taken
    decide(0, 0, asked=5)
    assert learner.asked == [104.0, 105.0, 200.0, 201.0, 0.0], f'asked about {learner.asked}'
    assert decided(probe, decisions) == [(1, 4), (2, 0), (0, 0)], 'a decision for a step of an episode that was over'

    # Every command is one of those decisions'; three steps were dropped.
    assert probe.wait_until(lambda: len(commands) == 3, WAIT), len(commands)
    with probe.condition:
        executed = sorted((d.executed.header.stamp.sec, d.executed.header.stamp.nanosec) for d in decisions.messages)
        published = sorted((c.header.stamp.sec, c.header.stamp.nanosec) for c in commands.messages)
    assert published == executed
    assert node.stale_steps_dropped == 3

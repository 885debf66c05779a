"""The arbiter node's deadline paths in lock-step, each against real peers and one misbehaving one.

A sim, a planner and a learner run as ``ros2 run`` processes (shared by the tests of this module); the arbiter
node runs in this process (its own context, the executor its ``main`` uses) so a test can start it only once
the probe listens. The misbehaving peers are nodes of this process too:

* a *late planner* answers every fourth step's request at once (a plan of 3 commands whose values name the
  request) and holds the others until the arbiter has moved on (its next request proves that), so they are
  late by construction, never by timing -> the previous plan shifted, flagged degraded, then no TO at all;
* an *absent learner* (nothing serves ``act``) and a *late learner* (every answer held) -> TO only.

The decision records must say which path was taken and why. (The rl_margin rule is tested here too: it needs
the same peers.)
"""
from __future__ import annotations

import math
import threading
from typing import Any, Optional

import pytest

from test_graph_support import (EVALUATION_SEED, START_TIMEOUT, NodeProcess, Probe, make_policy_file, stop_all)

import rclpy  # noqa: E402
from rclpy.node import NodeNameNonExistentError  # noqa: E402
from rclpy.callback_groups import ReentrantCallbackGroup  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from coto_arbiter.arbiter_node import ArbiterNode  # noqa: E402
from coto_ros.executors import make_executor  # noqa: E402
from coto_ros.background_node import BackgroundNode  # noqa: E402
from coto_interfaces.msg import CarCommand, Decision, Observation, StepFeedback, Transition  # noqa: E402
from coto_interfaces.srv import Act, Plan, Reset, Simulate, Step  # noqa: E402

pytestmark = pytest.mark.graph

NS = '/tdl'
STEPS = 12
SOURCE_RL, SOURCE_TO = CarCommand.SOURCE_RL, CarCommand.SOURCE_TO
PROMPT_EVERY = 4
PLAN_LENGTH = 3                      # commands per fake plan: shifts 1 and 2 exist, shift 3 does not
# The late answers are late by construction whatever the deadline; the prompt ones must beat it on a loaded
# machine (a request and its answer cross two participants of this process and its scheduler): 1 s.
PLANNER_TIMEOUT = 1.0
RUN_TIMEOUT = 120.0


@pytest.fixture(scope='module')
def peers(tmp_path_factory):
    out = tmp_path_factory.mktemp('arbiter_deadlines')
    policy = make_policy_file(out / 'policy.pt')
    probe = Probe('deadline_probe')
    topics = {name: probe.subscribe(msg_type, f'{NS}/{name}') for name, msg_type in
              (('decision', Decision), ('observation', Observation), ('step_feedback', StepFeedback),
               ('transition', Transition))}
    processes = [NodeProcess('sim', 'coto_sim', 'sim', out, namespace=NS, parameters={'env.episode_steps': STEPS}),
                 # The planner's own time budget is not under test (a solve over it on a loaded machine answers
                 # 'previous plan shifted', which the records would then rightly show): as in test_graph_lockstep.
                 NodeProcess('planner', 'coto_planner', 'planner', out, namespace=NS,
                             parameters={'time_budget_s': 10.0}),
                 NodeProcess('learner', 'coto_learner', 'learner', out, namespace=NS,
                             parameters={'policy_file': str(policy)})]
    try:
        probe.wait_for_services({f'{NS}/{name}': srv for name, srv in
                                 (('reset', Reset), ('step', Step), ('simulate', Simulate), ('plan', Plan),
                                  ('act', Act))}, START_TIMEOUT, processes)
        assert probe.wait_until(lambda: topics['observation'].subscription.get_publisher_count() > 0
                                and topics['step_feedback'].subscription.get_publisher_count() > 0,
                                START_TIMEOUT, processes)
        yield {'probe': probe, 'topics': topics, 'processes': processes}
        stop_all(processes)
    finally:
        for process in processes:
            process.kill()
        probe.close()


class HeldAnswers(BackgroundNode):
    """A fake service whose answers ``prompt(request)`` says are late: each is held until the next request
    arrives (the arbiter asks again only after it gave up on the previous one) or the server closes."""

    def __init__(self, srv_type, name: str, answer, prompt) -> None:
        self.answer, self.prompt = answer, prompt
        self.lock = threading.Condition()
        self.held: list[threading.Event] = []
        self.in_flight = 0
        self.requests: list[tuple[Any, bool]] = []           # (request, answered at once?)
        # Held answers block their callback: enough threads to hold some and still take the next request.
        super().__init__('held_' + name.strip('/').replace('/', '_'), executor='multi', num_threads=4)
        self.service = self.node.create_service(srv_type, name, self._on_request,
                                                callback_group=ReentrantCallbackGroup())

    def knows_client_of(self, node: ArbiterNode) -> bool:
        """Whether this server has discovered ``node``'s client of it. Until then an answer could not be sent:
        Fast DDS drops a response whose client reader the server has not matched within 100 ms, and the
        client side's service_is_ready() says nothing about that."""
        try:
            clients = self.node.get_client_names_and_types_by_node(node.get_name(), node.get_namespace())
        except NodeNameNonExistentError:          # not even the node is known here yet
            return False
        return any(name == self.service.srv_name for name, _ in clients)

    def _on_request(self, request, response):
        prompt = self.prompt(request)
        release = threading.Event()
        with self.lock:
            self.in_flight += 1
            for event in self.held:
                event.set()                # the arbiter has moved on: those answers are late now
            self.held = [] if prompt else [release]
            self.requests.append((request, prompt))
        self.answer(request, response, len(self.requests) - 1)
        if not prompt:
            release.wait(timeout=60.0)
        with self.lock:
            self.in_flight -= 1
            self.lock.notify_all()
        return response

    def close(self) -> None:
        with self.lock:
            for event in self.held:
                event.set()
            # Let the released callbacks send their (late) answers before the node goes away.
            self.lock.wait_for(lambda: self.in_flight == 0, timeout=10.0)
        super().close()


def stamp_index(stamp) -> int:
    """The sim's control-step count at a lock-step stamp (simulated time, 0.05 s per step)."""
    return round((stamp.sec * 1_000_000_000 + stamp.nanosec) / 50_000_000)


def plan_commands(request_number: int) -> list[CarCommand]:
    """A plan whose commands say which request and which stage they are: v = 1 + 0.01 n + 0.3 k."""
    return [CarCommand(velocity=1.0 + 0.01 * (request_number % 50) + 0.3 * k, steering_angle=0.05 * k - 0.1,
                       source=SOURCE_TO) for k in range(PLAN_LENGTH)]


def fill_plan(request, response, request_number: int) -> None:
    response.success = True
    commands = plan_commands(request_number)
    response.planned_velocities = [c.velocity for c in commands]
    response.planned_steering_angles = [c.steering_angle for c in commands]
    response.command = commands[0]
    response.solver_success = True
    response.solve_time = 0.001
    response.time_to_goal = 1.0


def run_arbiter(probe: Probe, parameters: dict[str, Any], remaps: Optional[dict[str, str]] = None,
                processes=(), absent: tuple[str, ...] = (), fakes: tuple[HeldAnswers, ...] = ()) -> ArbiterNode:
    """Run an arbiter node in its own context until its episodes are done; it starts once the probe listens,
    once it has discovered every peer that is there (all but the services named in ``absent``) and once the
    fake servers of this process (``fakes``) have discovered it."""
    context = rclpy.Context()
    rclpy.init(context=context)
    cli_args = ['--ros-args'] + [arg for source, target in (remaps or {}).items() for arg in ('-r', f'{source}:={target}')]
    node = ArbiterNode(namespace=NS, context=context, cli_args=cli_args,
                       parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
    executor, _ = make_executor(node.executor_kind, context)
    executor.add_node(node)
    spinning = threading.Event()

    def spin() -> None:
        while context.ok() and not spinning.is_set():
            try:
                executor.spin_once(timeout_sec=0.05)
            except ExternalShutdownException:
                return
    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        assert probe.wait_until(lambda: node._decision_pub.get_subscription_count() > 0, START_TIMEOUT), \
            'the probe never matched the arbiter'
        # The node's own discovery of its peers is not under test: it starts once it sees every one that is
        # there, so a short startup_timeout_s only bounds its wait for a peer that is meant to be missing. (A
        # discovery takes seconds when a loaded machine drops the first announcements: started at once, the
        # first step would find a present planner 'service absent'.)
        clients = {'reset': node._reset, 'step': node._step, 'simulate': node._simulate, 'plan': node._plan,
                   'act': node._act}
        expected = {name: client for name, client in clients.items() if name not in absent}
        assert probe.wait_until(lambda: all(c.service_is_ready() for c in expected.values()), START_TIMEOUT,
                                processes), \
            f'the arbiter never saw {[c.srv_name for c in expected.values() if not c.service_is_ready()]}'
        assert probe.wait_until(lambda: all(fake.knows_client_of(node) for fake in fakes), START_TIMEOUT,
                                processes), 'a fake server never discovered the arbiter'
        node.start()
        assert probe.wait_until(node.finished.is_set, RUN_TIMEOUT, processes), 'the arbiter did not finish'
        assert not node.failed
        # Acknowledgements come with the writers' heartbeats (every 3 s by default in Fast DDS), not at once.
        assert node.flush(timeout_s=30.0), 'the probe never acknowledged what the arbiter published'
    finally:
        node.stop()
        spinning.set()
        thread.join(timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return node


def new_records(topic, start: int, probe: Probe, count: int) -> list:
    assert probe.wait_until(lambda: len(topic) >= start + count, 10.0), f'{len(topic) - start} of {count} arrived'
    with probe.condition:
        return list(topic.messages[start:])


def test_late_planner_means_the_previous_plan_shifted_then_no_plan(peers):
    probe, topics = peers['probe'], peers['topics']
    planner = HeldAnswers(Plan, f'{NS}/late_plan', fill_plan,
                          prompt=lambda request: stamp_index(request.state.header.stamp) % PROMPT_EVERY == 0)
    start = {name: len(topic) for name, topic in topics.items()}
    try:
        run_arbiter(probe, {'episodes': 2, 'first_seed': EVALUATION_SEED, 'deterministic': True,
                            'planner_timeout_s': PLANNER_TIMEOUT, 'learner_timeout_s': 5.0, 'simulate_timeout_s': 5.0,
                            'startup_timeout_s': 30.0}, remaps={'plan': 'late_plan'}, processes=peers['processes'],
                    fakes=(planner,))
    finally:
        planner.close()
    decisions = new_records(topics['decision'], start['decision'], probe, 2 * STEPS)
    observations = new_records(topics['observation'], start['observation'], probe, 2 * (STEPS + 1))
    index_of = {(o.episode, o.step): stamp_index(o.header.stamp) for o in observations}
    # The request made for a control step: the last one from that step's state (a look-ahead for the step after
    # an episode's end shares the next reset's stamp and comes first).
    request_of = {}
    for number, (request, prompt) in enumerate(planner.requests):
        request_of[stamp_index(request.state.header.stamp)] = (number, prompt)
    assert len(decisions) == 2 * STEPS
    paths = {'prompt': 0, 'shifted': 0, 'none left': 0}
    for d in decisions:
        where = f'episode {d.episode} step {d.step}: {d.degraded_reason!r}'
        index = index_of[(d.episode, d.step)]
        number, prompt = request_of[index]
        first_of_episode = index_of[(d.episode, 0)]
        if prompt:
            paths['prompt'] += 1
            assert d.degraded_reason == '' and d.degraded_flags == 0 and not d.planner_degraded and d.to_available, \
                where
            assert (d.to_command.velocity, d.to_command.steering_angle) == \
                (plan_commands(number)[0].velocity, plan_commands(number)[0].steering_angle), where
        else:
            assert f'no answer within {PLANNER_TIMEOUT * 1e3:.1f} ms' in d.degraded_reason, where
            assert d.degraded_flags & Decision.DEGRADED_PLANNER_LATE, where
            last_prompt = index - index % PROMPT_EVERY
            shift = index - last_prompt
            if last_prompt >= first_of_episode and shift < PLAN_LENGTH:
                paths['shifted'] += 1
                previous_number = request_of[last_prompt][0]
                expected = plan_commands(previous_number)[shift]
                assert d.to_available and d.planner_degraded, where
                assert d.degraded_flags == Decision.DEGRADED_PLANNER_LATE | Decision.DEGRADED_PLANNER_SHIFTED, where
                assert (d.to_command.velocity, d.to_command.steering_angle) == \
                    (expected.velocity, expected.steering_angle), where
            else:
                paths['none left'] += 1
                assert not d.to_available and not d.planner_degraded, where
                assert d.degraded_flags == Decision.DEGRADED_PLANNER_LATE | Decision.DEGRADED_NO_TO_ACTION, where
                assert 'no previous plan left' in d.degraded_reason, where
                assert d.winner == SOURCE_RL and math.isnan(d.to_reward), where
        if d.to_available:          # both candidates were simulated and the better one executed
            expected_winner = SOURCE_RL if d.rl_reward > d.to_reward else SOURCE_TO
            assert d.winner == expected_winner, where
        chosen = d.rl_command if d.winner == SOURCE_RL else d.to_command
        assert (d.executed.velocity, d.executed.steering_angle) == (chosen.velocity, chosen.steering_angle), where
    assert all(paths.values()), paths          # every path was taken at least once


class SlowColdPlanner(BackgroundNode):
    """A fake planner that answers a warm request at once and a cold one (``cold_start``) after ``delay_s``:
    a cold solve that takes longer than a warm plan's deadline."""

    def __init__(self, name: str, delay_s: float) -> None:
        super().__init__('slow_cold_' + name.strip('/').replace('/', '_'), executor='multi', num_threads=4)
        self.delay_s = delay_s
        self.lock = threading.Lock()
        self.requests: list[Any] = []
        self.closing = threading.Event()
        self.service = self.node.create_service(Plan, name, self._on_request, callback_group=ReentrantCallbackGroup())

    knows_client_of = HeldAnswers.knows_client_of

    def _on_request(self, request, response):
        with self.lock:
            number = len(self.requests)
            self.requests.append(request)
        fill_plan(request, response, number)
        if request.cold_start:
            self.closing.wait(self.delay_s)          # the slow solve (the server's behaviour under test)
        return response

    def close(self) -> None:
        self.closing.set()
        super().close()


@pytest.mark.parametrize('cold_plan_timeout_s', [0.0, 5.0])
def test_a_cold_plan_gets_its_own_deadline_in_lock_step(peers, cold_plan_timeout_s):
    """A cold solve (an episode's first plan) can take several times a warm one, and in lock-step the sim waits:
    with ``cold_plan_timeout_s`` the arbiter waits for it and the TO's candidate competes, as in process; without,
    the plan is late at ``planner_timeout_s`` and the policy drives alone, as the record says."""
    probe, topics = peers['probe'], peers['topics']
    cold_delay_s = 1.5 * PLANNER_TIMEOUT      # late for a warm plan's deadline by 0.5 s, well within 5 s
    planner = SlowColdPlanner(f'{NS}/slow_cold_plan', cold_delay_s)
    start = {name: len(topic) for name, topic in topics.items()}
    try:
        run_arbiter(probe, {'episodes': 1, 'first_seed': EVALUATION_SEED + 3, 'deterministic': True,
                            'planner_timeout_s': PLANNER_TIMEOUT, 'cold_plan_timeout_s': cold_plan_timeout_s,
                            'learner_timeout_s': 5.0, 'simulate_timeout_s': 5.0, 'startup_timeout_s': 30.0},
                    remaps={'plan': 'slow_cold_plan'}, processes=peers['processes'], fakes=(planner,))
    finally:
        planner.close()
    decisions = new_records(topics['decision'], start['decision'], probe, STEPS)
    observations = new_records(topics['observation'], start['observation'], probe, STEPS + 1)
    index_of = {(o.episode, o.step): stamp_index(o.header.stamp) for o in observations}
    request_of = {}        # control step -> (request number, cold?); the last request made for that state
    for number, request in enumerate(planner.requests):
        request_of[stamp_index(request.state.header.stamp)] = (number, request.cold_start)
    assert request_of[index_of[(decisions[0].episode, 0)]][1], 'the first plan of the episode was not cold'
    cold_steps = 0
    for d in decisions:
        where = f'step {d.step}: {d.degraded_reason!r}'
        number, cold = request_of[index_of[(d.episode, d.step)]]
        if cold and cold_plan_timeout_s == 0.0:
            cold_steps += 1
            assert f'no answer within {PLANNER_TIMEOUT * 1e3:.1f} ms' in d.degraded_reason, where
            assert d.degraded_flags == Decision.DEGRADED_PLANNER_LATE | Decision.DEGRADED_NO_TO_ACTION, where
            assert not d.to_available and d.winner == SOURCE_RL, where
        else:
            cold_steps += cold
            assert d.degraded_reason == '' and d.degraded_flags == 0 and d.to_available, where
            expected = plan_commands(number)[0]
            assert (d.to_command.velocity, d.to_command.steering_angle) == \
                (expected.velocity, expected.steering_angle), where
            if cold:
                assert d.planner_latency >= cold_delay_s, where
    assert cold_steps >= 1


@pytest.mark.parametrize('learner', ['absent', 'late'])
def test_absent_or_late_learner_means_to_only_and_the_record_says_so(peers, learner):
    probe, topics = peers['probe'], peers['topics']
    held = None
    if learner == 'late':
        def fill_act(request, response, _number):
            response.success = True
            response.action = [0.0, 0.0]
        held = HeldAnswers(Act, f'{NS}/late_act', fill_act, prompt=lambda request: False)
    start = {name: len(topic) for name, topic in topics.items()}
    try:
        node = run_arbiter(probe, {'episodes': 1, 'first_seed': EVALUATION_SEED + 7, 'learner_timeout_s': 0.05,
                                   'planner_timeout_s': 5.0, 'startup_timeout_s': 2.0},
                           remaps={'act': '/nobody/act' if learner == 'absent' else 'late_act'},
                           processes=peers['processes'], absent=('act',) if learner == 'absent' else (),
                           fakes=(held,) if held is not None else ())
    finally:
        if held is not None:
            held.close()
    decisions = new_records(topics['decision'], start['decision'], probe, STEPS)
    transitions = new_records(topics['transition'], start['transition'], probe, STEPS)
    feedback = {(f.episode, f.step): f for f in new_records(topics['step_feedback'], start['step_feedback'],
                                                            probe, STEPS)}
    expected_problem = '/nobody/act: service absent' if learner == 'absent' else \
        f'{NS}/late_act: no answer within 50.0 ms'
    assert len(decisions) == STEPS
    for d in decisions:
        where = f'step {d.step}: {d.degraded_reason!r}'
        assert d.winner == SOURCE_TO and d.to_available and not d.rl_available, where
        assert expected_problem in d.degraded_reason, where
        expected_flag = Decision.DEGRADED_LEARNER_FAILED if learner == 'absent' else Decision.DEGRADED_LEARNER_LATE
        assert d.degraded_flags == expected_flag | Decision.DEGRADED_NO_POLICY_ACTION, where
        assert math.isnan(d.simulate_latency) and math.isnan(d.to_reward), where    # nothing to compare: no shadow
        assert (d.executed.velocity, d.executed.steering_angle) == (d.to_command.velocity, d.to_command.steering_angle)
        assert feedback[(d.episode, d.step + 1)].command.velocity == d.executed.velocity, where
    assert {t.source for t in transitions} == {SOURCE_TO}
    if held is not None:
        assert len(held.requests) >= STEPS      # it was asked every step, and every answer was late
    assert node.episodes_done == 1


def test_the_policy_must_beat_the_trajectory_optimizer_by_rl_margin(peers):
    """Not a deadline path, but it needs the same real peers: rl_margin > 0 raises the bar for the policy."""
    probe, topics = peers['probe'], peers['topics']
    margin = 0.002
    start = len(topics['decision'])
    run_arbiter(probe, {'episodes': 2, 'first_seed': EVALUATION_SEED, 'deterministic': True, 'rl_margin': margin,
                        'planner_timeout_s': 5.0, 'learner_timeout_s': 5.0, 'simulate_timeout_s': 5.0},
                processes=peers['processes'])
    decisions = new_records(topics['decision'], start, probe, 2 * STEPS)
    near_ties = 0
    for d in decisions:
        assert d.degraded_reason == '' and d.degraded_flags == 0, d.degraded_reason
        assert d.winner == (SOURCE_RL if d.rl_reward > d.to_reward + margin else SOURCE_TO)
        near_ties += d.to_reward < d.rl_reward <= d.to_reward + margin
    assert near_ties > 0, 'no step where the margin decided: the test policy should produce some'


def test_lock_step_goals_in_another_frame_are_refused_and_the_episode_goes_on(peers):
    """Lock-step takes its goals from the sim's reset and step responses; they are checked like the real-time
    goal topic. The sim stamps everything in its odom frame, so an arbiter told the car state is in 'world'
    refuses every goal: with no valid goal in the episode the planner is never asked (policy only), every record
    says why naming both frames, and the episode is completed all the same."""
    probe, topics = peers['probe'], peers['topics']
    planner = HeldAnswers(Plan, f'{NS}/counted_plan', fill_plan, prompt=lambda request: True)
    start = len(topics['decision'])
    try:
        node = run_arbiter(probe, {'episodes': 1, 'first_seed': EVALUATION_SEED + 3, 'odom_frame': 'world',
                                   'planner_timeout_s': 5.0, 'learner_timeout_s': 5.0, 'simulate_timeout_s': 5.0},
                           remaps={'plan': 'counted_plan'}, processes=peers['processes'])
    finally:
        planner.close()
    decisions = new_records(topics['decision'], start, probe, STEPS)
    assert len(decisions) == STEPS and node.episodes_done == 1
    for d in decisions:
        where = f'step {d.step}: {d.degraded_reason!r}'
        assert ("goal stamped in frame 'odom' refused: the car state is in 'world'; no valid goal in this episode "
                "yet: no plan") in d.degraded_reason, where
        assert not d.to_available and d.winner == SOURCE_RL, where
        assert d.degraded_flags == (Decision.DEGRADED_GOAL_REFUSED | Decision.DEGRADED_NO_GOAL |
                                    Decision.DEGRADED_NO_TO_ACTION), where
    assert planner.requests == [], f'{len(planner.requests)} plans requested toward refused goals'
    assert node.goals_refused == STEPS          # the reset's goal and those of the steps before the last

"""A lock-step arbiter's start, before its first reset: its peers answer, and the recorder records its group.

A lock-step arbiter drives as fast as its peers answer, so what is not in place before the first reset is
missed: a step decided without the policy because the learner's first answer was slow, or the start of the
log because the recorder had not yet subscribed to a topic (a volatile publisher's messages reach only the
readers it has already matched). :class:`LockStepStartUp` waits, within one deadline
(``startup_timeout_s``), for

1. the sim's services (without them there is nothing to drive: the start fails);
2. the planner's and the learner's, as the mode needs them (without them: a warning, degraded steps until they
   appear), and one answered act (deterministic acts are pure: asking again changes nothing);
3. with a ``recorder_node``: its ``~/ready`` (``RecordingReady.srv``) for every topic of the group (this
   node's and every topic a node in its namespace publishes, ``/clock`` included), and this node's publishers
   matched with every subscription the graph shows (a DDS match is seen by each side on its own). A recorder
   that never gets there costs the deadline and a warning, never the run.
"""
from __future__ import annotations

import threading
import time
from typing import Any, Optional, Sequence

from coto_interfaces.srv import Act, RecordingReady

from coto_arbiter.arbiter_messages import OBSERVATION_FIELDS
from coto_arbiter.arbitration import Mode
from coto_arbiter.service_calls import ServiceCalls


class LockStepStartUp:
    """The start of a lock-step arbiter ``node``: :meth:`wait` before its first reset."""

    def __init__(self, node: Any, calls: ServiceCalls, stop: threading.Event, timeout_s: float, mode: Mode, *,
                 sim: Sequence[Any], planner: Any, learner: Any, recorder: Optional[Any],
                 publishers: Sequence[Any], world: Sequence[Any] = ()) -> None:
        self.node, self.calls, self.stop, self.timeout_s, self.mode = node, calls, stop, timeout_s, mode
        self.sim, self.planner, self.learner, self.recorder = list(sim), planner, learner, recorder
        self.world = list(world)       # what the comparison asks (plan_values, continuation): as the planner
        self.publishers = list(publishers)

    def wait(self) -> bool:
        """Wait (bounded) for the sim, then give planner, learner and recorder the same deadline; False when the
        sim never appeared or the node is stopping."""
        logger = self.node.get_logger()
        deadline = time.monotonic() + self.timeout_s
        missing = self.calls.wait_ready(self.sim, deadline)
        if missing and not self.stop.is_set():
            logger.error(f'sim services {missing} not available after {self.timeout_s:.1f} s')
        if missing or self.stop.is_set():
            return False
        optional = ([self.planner] if self.mode.needs_planner else []) + \
                   ([self.learner] if self.mode.needs_policy else []) + self.world
        missing = self.calls.wait_ready(optional, deadline)
        if self.stop.is_set():
            return False
        if missing:
            logger.warning(f'starting without {missing}: degraded until they appear')
        elif self.mode.needs_policy:
            self._warm_up_learner(deadline)
        if self.recorder is not None and not self.stop.is_set():
            self._wait_for_recorder(deadline)
        return not self.stop.is_set()

    def group_topics(self) -> list[str]:
        """The topics this group publishes: the node's own and those of every node in its namespace (the sim's,
        the planner's, /clock included), as the graph shows them now. The sim's clock is named whether or not
        discovery has shown its publisher yet: its first message (time 0, the first reset) is published right
        after this start-up, and a recorder not yet subscribed to it would lose it."""
        node = self.node
        namespace = node.get_namespace()
        topics = {publisher.topic_name for publisher in self.publishers} | {node.resolve_topic_name('/clock')}
        for name, _types in node.get_topic_names_and_types():
            if any(info.node_namespace == namespace for info in node.get_publishers_info_by_topic(name)):
                topics.add(name)
        return sorted(topics)

    def unmatched_publishers(self) -> list[str]:
        """The node's topics whose publisher has not yet matched every subscription the graph shows."""
        return [p.topic_name for p in self.publishers
                if p.get_subscription_count() < len(self.node.get_subscriptions_info_by_topic(p.topic_name))]

    def _wait_for_recorder(self, deadline: float) -> None:
        """Until the recorder records every topic of the group and the node's publishers have matched its
        subscriptions in turn, or the deadline (then a warning: driving is not held hostage to recording)."""
        client, message = self.recorder, 'not available'
        while time.monotonic() < deadline and not self.stop.is_set():
            if not client.service_is_ready():
                self.stop.wait(0.02)
                continue
            call = self.calls.answer(self.calls.send(client, RecordingReady.Request(topics=self.group_topics())),
                                     max(0.0, min(1.0, deadline - time.monotonic())))
            if call.reply is not None and call.reply.ready:
                unmatched = self.unmatched_publishers()
                if not unmatched:
                    self.node.get_logger().info(f'{client.service_name}: {call.reply.message}')
                    return
                message = f"recording, but not yet matched here: {', '.join(unmatched)}"
            else:
                message = call.reply.message if call.reply is not None else call.problem
            self.stop.wait(0.02)
        if not self.stop.is_set():
            self.node.get_logger().warning(f'{client.service_name}: {message} after {self.timeout_s:.1f} s; '
                                           f'starting anyway, the recording may miss the first steps')

    def _warm_up_learner(self, deadline: float) -> None:
        """One answered act before the first step. A learner's first answer is slow (torch's first forward, the
        first response of a service) and Fast DDS can drop it outright while the server has not yet matched the
        response reader: either way step 1 would be decided without the policy. A learner that is just slow
        costs at most 5 s."""
        request = Act.Request(observation=[0.0] * len(OBSERVATION_FIELDS), deterministic=True)
        if not self.calls.first_answer(self.learner, request, min(deadline, time.monotonic() + 5.0)):
            self.node.get_logger().warning(f'{self.learner.service_name} never answered a first act: step 1 may '
                                           f'be TO only')

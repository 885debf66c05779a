"""coto_ros.after_answer: work a callback defers runs after that callback has returned, in order, once."""
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from coto_ros.after_answer import AfterAnswer  # noqa: E402
from coto_ros.executors import make_executor  # noqa: E402

pytestmark = pytest.mark.graph


@pytest.mark.parametrize('kind', ['single', 'events'])
def test_deferred_work_runs_after_the_callback_in_order_and_once(kind):
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = None
    try:
        node = rclpy.create_node('after_answer_test', context=context)
        after_answer = AfterAnswer(node)
        log: list[str] = []

        def callback(round_: int) -> None:
            after_answer.defer(lambda: log.append(f'{round_}: first'))
            after_answer.defer(lambda: log.append(f'{round_}: second'))
            assert after_answer.pending == 2
            log.append(f'{round_}: callback returns')

        rounds = iter(range(3))

        def on_timer() -> None:
            round_ = next(rounds, None)
            if round_ is None:
                timer.cancel()
            else:
                callback(round_)
        timer = node.create_timer(0.01, on_timer)
        executor, _ = make_executor(kind, context)
        executor.add_node(node)
        deadline = time.monotonic() + 10.0
        while len(log) < 9 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(10):          # nothing runs twice, nothing more is left
            executor.spin_once(timeout_sec=0.02)
        assert log == [f'{r}: {what}' for r in range(3) for what in ('callback returns', 'first', 'second')]
        assert after_answer.pending == 0
    finally:
        if executor is not None:
            executor.shutdown()
        rclpy.shutdown(context=context)


def test_run_pending_flushes_now():
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('after_answer_flush', context=context)
        after_answer = AfterAnswer(node)
        published = []
        after_answer.defer(lambda: published.append('a'))
        after_answer.defer(lambda: published.append('b'))
        assert published == [] and after_answer.pending == 2
        after_answer.run_pending()
        assert published == ['a', 'b'] and after_answer.pending == 0
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_finish_runs_what_is_left_while_the_context_is_open_and_drops_it_after_a_shutdown():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('after_answer_finish', context=context)
    after_answer = AfterAnswer(node)
    done = []
    after_answer.defer(lambda: done.append('answered'))
    after_answer.finish()
    assert done == ['answered'] and after_answer.pending == 0
    after_answer.defer(lambda: done.append('too late'))
    rclpy.shutdown(context=context)        # as after a signal: nothing can be published any more
    after_answer.finish()
    assert done == ['answered'] and after_answer.pending == 0

"""Service calls with deadlines (coto_arbiter.service_calls) against a fake client: no DDS."""
import threading
import time

from coto_arbiter.service_calls import ServiceCalls


class FakeFuture:
    def __init__(self) -> None:
        self._callbacks, self._result, self._exception, self._done = [], None, None, False

    def add_done_callback(self, callback) -> None:
        self._callbacks.append(callback)

    def done(self) -> bool:
        return self._done

    def result(self):
        return self._result

    def exception(self):
        return self._exception

    def finish(self, result=None, exception=None) -> None:
        self._result, self._exception, self._done = result, exception, True
        for callback in self._callbacks:
            callback(self)


class FakeClient:
    service_name = '/g0/plan'

    def __init__(self, ready: bool = True) -> None:
        self.ready, self.futures, self.removed = ready, [], []

    def service_is_ready(self) -> bool:
        return self.ready

    def call_async(self, request) -> FakeFuture:
        self.futures.append(FakeFuture())
        return self.futures[-1]

    def remove_pending_request(self, future) -> None:
        self.removed.append(future)


def test_an_absent_service_is_not_asked():
    client, calls = FakeClient(ready=False), ServiceCalls(threading.Event())
    answer = calls.answer(calls.send(client, 'request'), 1.0)
    assert answer.reply is None and not answer.late and answer.problem and client.futures == []


def test_an_answer_in_time_is_taken_through_reply():
    client, calls = FakeClient(), ServiceCalls(threading.Event())
    call = calls.send(client, 'request')
    client.futures[0].finish('response')
    answer = calls.answer(call, 1.0, reply=str.upper)
    assert answer.reply == 'RESPONSE' and not answer.late and answer.problem == '' and answer.latency_s >= 0.0


def test_a_late_answer_is_given_up_and_removed_from_the_client():
    client, calls = FakeClient(), ServiceCalls(threading.Event())
    call = calls.send(client, 'request')
    answer = calls.answer(call, 0.01)
    assert answer.reply is None and answer.late and client.removed == [client.futures[0]]
    assert answer.latency_s >= 0.01


def test_a_call_with_a_deadline_of_its_own_is_waited_for_that_long_not_the_callers():
    client, calls = FakeClient(), ServiceCalls(threading.Event())
    call = calls.send(client, 'request')
    call.timeout_s = 1.0                          # e.g. a cold plan in lock-step
    threading.Timer(0.05, client.futures[0].finish, args=('response',)).start()
    assert calls.answer(call, 0.01).reply == 'response'    # the caller's 0.01 s would have given it up
    late = calls.send(client, 'request')
    late.timeout_s = 0.02
    answer = calls.answer(late, 1.0)
    assert answer.late and 'no answer within 20.0 ms' in answer.problem and answer.latency_s < 1.0


def test_a_failed_call_is_not_late():
    client, calls = FakeClient(), ServiceCalls(threading.Event())
    call = calls.send(client, 'request')
    client.futures[0].finish(exception=RuntimeError('boom'))
    answer = calls.answer(call, 1.0)
    assert answer.reply is None and not answer.late and 'boom' in answer.problem


def test_a_request_sent_ahead_is_due_from_its_steps_start():
    client, calls = FakeClient(), ServiceCalls(threading.Event())
    call = calls.send(client, 'request')
    time.sleep(0.05)                              # sent well before its step began
    threading.Timer(0.02, client.futures[0].finish, args=('response',)).start()
    answer = calls.answer(call, 0.04, step_began_s=time.perf_counter())
    assert answer.reply == 'response'             # in time for its step, though later than 0.04 s after sending


def test_stopping_wakes_every_wait_at_once():
    client, stop = FakeClient(), threading.Event()
    calls = ServiceCalls(stop)
    call = calls.send(client, 'request')
    threading.Timer(0.05, lambda: (stop.set(), calls.wake_all())).start()
    started = time.perf_counter()
    answer = calls.answer(call, 30.0)
    assert time.perf_counter() - started < 10.0
    assert answer.reply is None and not answer.late and client.removed == [client.futures[0]]


def test_abandoned_calls_are_removed_unless_answered():
    client, calls = FakeClient(), ServiceCalls(threading.Event())
    pending, answered = calls.send(client, 'a'), calls.send(client, 'b')
    client.futures[1].finish('response')
    calls.abandon((pending, None, answered))
    calls.abandon(None)
    assert client.removed == [client.futures[0]]


def test_waiting_for_services_returns_those_still_absent():
    calls = ServiceCalls(threading.Event())
    ready, absent = FakeClient(), FakeClient(ready=False)
    absent.service_name = '/g0/step'
    assert calls.wait_ready([ready], time.monotonic() + 10.0) == []
    threading.Timer(0.05, lambda: setattr(absent, 'ready', True)).start()
    assert calls.wait_ready([ready, absent], time.monotonic() + 10.0) == []          # it appeared in time
    assert calls.wait_ready([FakeClient(ready=False)], time.monotonic() + 0.05) == ['/g0/plan']


def test_a_first_answer_is_asked_again_until_one_comes():
    class ThirdTimeLucky(FakeClient):
        def call_async(self, request) -> FakeFuture:
            future = super().call_async(request)
            if len(self.futures) == 3:
                threading.Timer(0.01, future.finish, args=('answer',)).start()
            return future
    client, calls = ThirdTimeLucky(), ServiceCalls(threading.Event())
    assert calls.first_answer(client, 'request', time.monotonic() + 10.0, attempt_s=0.02)
    assert len(client.futures) == 3 and client.removed == client.futures[:2]         # earlier attempts dropped
    assert not calls.first_answer(FakeClient(), 'request', time.monotonic() + 0.05, attempt_s=0.02)

"""A TO controller in a worker process, so that every plan has a hard bound (no rclpy).

fatrop cannot be stopped from outside a solve: it has no wall-time option, one of its loops has no
iteration cap (see :mod:`coto_planner.trajectory_optimizer`), and a solve is C code that returns to the
interpreter only when it ends, so no signal handler of the calling process runs meanwhile and no thread
of it can end the solve. The planner node therefore does not call the optimizer itself:
:class:`BoundedPlanner` sends each request to a worker process that runs the very same :class:`~coto_planner.to_controller.TOController` (same inputs, same
numbers: a plan from the worker is bit-identical to one made in process) and waits for the answer at most
``max(solve_timeout_s, time_budget_s)``. A worker past that bound is killed (SIGKILL) and replaced by a
fresh one (cold, as after a reset); the late request gets the previous plan shifted by one step, flagged
degraded, like a late solve, and the next request is served by the replacement::

    planner = BoundedPlanner(PlannerConfig())       # starts the worker and waits until its NLP is built
    plan = planner.plan(car_state, goal)            # a PlanResult, within the bound whatever the input
    planner.close()

A worker is ``python -m coto_planner.solver_worker FD PARENT_PID``: a fresh interpreter (never a fork of a process
with DDS threads), talking pickles over a socket pair; it imports CasADi and this package, never rclpy. A
replacement is started as soon as its predecessor is killed, so it is usually ready by the next request; a
request that finds it still starting waits for it within the same bound. A worker ignores SIGINT (its parent
decides when it ends), exits when its parent closes the socket, and is killed by the kernel when its parent
dies (``PR_SET_PDEATHSIG``): no worker outlives its node, not even one spinning in the solver.
"""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from multiprocessing.connection import Connection
from types import SimpleNamespace
from typing import Any, Callable, Sequence

import numpy as np

from coto_planner.admission import FailureLimit
from coto_planner.config import PlannerConfig
from coto_planner.trajectory_optimizer import PlanResult, plan_inputs, shifted_plan

#: CarState fields a worker needs (what TrajectoryOptimizer.solve reads from a CarState-like object).
STATE_FIELDS = ('x', 'y', 'yaw', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')
#: How long a new worker may take to start, import CasADi and build its NLP before it counts as failed [s]
#: (generous: well under a second on an idle machine, and the machine may be anything but idle).
STARTUP_TIMEOUT_S = 60.0
#: Slice of a wait in which ``should_stop`` is polled [s]: a node asked to stop mid-solve stops this soon.
POLL_S = 0.05

_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    """Ask the kernel to SIGKILL this process when its parent exits (Linux; elsewhere a no-op)."""
    if not sys.platform.startswith('linux'):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:  # the parent was gone before the request took effect
        os._exit(0)


def _serve(connection: Connection) -> None:
    """The worker process: build the controller, then answer requests until the socket closes."""
    from coto_planner.to_controller import TOController

    try:
        config_values = connection.recv()
    except (EOFError, OSError):
        return
    try:
        controller = TOController(PlannerConfig.from_dict(config_values))
    except Exception as error:  # reported to the parent, which raises it where the config was given
        connection.send(('failed', f'{type(error).__name__}: {error}'))
        return
    connection.send(('ready', None))
    while True:
        try:
            kind, number, payload = connection.recv()
        except (EOFError, OSError):
            return
        if kind == 'close':
            return
        try:
            if kind == 'values':                     # the look-ahead: plans from the candidates' end states
                states, reached, goal = payload
                answer = ('values', number, controller.plan_values(states, reached, goal))
            else:
                state, goal, cold_start = payload
                if cold_start:
                    controller.optimizer.reset()
                    controller.offer(())             # a cold start takes no plan made ahead
                answer = ('plan', number, controller.plan(state, goal))
        except ValueError as error:
            answer = ('refused', number, str(error))
        except Exception as error:  # a bug, not the input's fault: the parent reports it, the worker serves on
            answer = ('error', number, f'{type(error).__name__}: {error}')
        try:
            connection.send(answer)
        except (BrokenPipeError, OSError):
            return


class _Worker:
    """One worker process and the parent's end of its socket."""

    def __init__(self, config: PlannerConfig) -> None:
        parent, child = socket.socketpair()
        # The parent's import path, whoever set it up (a venv, colcon's setup, a test's sys.path).
        environment = dict(os.environ, PYTHONPATH=os.pathsep.join(path for path in sys.path if path))
        try:
            self.process = subprocess.Popen(
                [sys.executable, '-m', 'coto_planner.solver_worker', str(child.fileno()), str(os.getpid())],
                pass_fds=(child.fileno(),), stdin=subprocess.DEVNULL, env=environment)
        except BaseException:
            parent.close()
            raise
        finally:
            child.close()
        self.connection = Connection(parent.detach())
        self.ready = False
        self.failure = ''
        try:
            self.connection.send(config.to_dict())
        except OSError:
            self.failure = 'the planner worker exited at once'

    def wait_ready(self, timeout: float, should_stop: Callable[[], bool]) -> bool:
        """True once the worker has built its NLP; False on timeout, a stop request or a failed build."""
        deadline = time.monotonic() + timeout
        while not self.ready and not self.failure:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or should_stop():
                return False
            try:
                if self.connection.poll(min(POLL_S, remaining)):
                    kind, detail = self.connection.recv()
                    if kind == 'ready':
                        self.ready = True
                    else:
                        self.failure = str(detail)
            except (EOFError, OSError):
                self.failure = f'the planner worker exited while starting (exit code {self.process.poll()})'
            if not self.ready and not self.failure and self.process.poll() is not None:
                self.failure = f'the planner worker exited while starting (exit code {self.process.returncode})'
        return self.ready

    def kill(self) -> None:
        try:
            self.connection.close()
        except OSError:
            pass
        if self.process.poll() is None:
            self.process.kill()
        try:
            self.process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            pass    # SIGKILLed and not reaped yet: the kernel finishes it

    def close(self) -> None:
        """Ask an idle worker to exit; kill it if it has not within half a second."""
        try:
            self.connection.send(('close', 0, None))
            self.process.wait(timeout=0.5)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            pass
        self.kill()


def _plain_state(state: Any) -> Any:
    """A picklable copy of a CarState-like object (the fields the optimizer reads), or the sequence itself."""
    if all(hasattr(state, name) for name in ('x', 'y', 'yaw', 'steering_angle')):
        return SimpleNamespace(**{name: float(getattr(state, name)) for name in STATE_FIELDS + ('forward_speed',)
                                  if hasattr(state, name)})
    return [float(value) for value in state]


class BoundedPlanner:
    """A :class:`~coto_planner.to_controller.TOController` whose plans return within a hard bound.

    ``plan(state, goal, cold_start=False)`` is ``TOController.plan`` (``ValueError`` for what the optimizer
    refuses) run in a worker process; past ``bound_s`` the worker is replaced and the answer is degraded.
    ``restarts`` counts the workers abandoned so far. Once ``failed_solve_limit`` workers were abandoned
    within ``failed_solve_window_s``, requests are answered at once with the
    previous plan shifted, without solving (:class:`~coto_planner.admission.FailureLimit`; counted in
    ``paused_answers``).
    Not thread-safe: one caller at a time (a node's service callback).
    """

    def __init__(self, config: PlannerConfig | None = None, *, startup_timeout_s: float = STARTUP_TIMEOUT_S) -> None:
        self.config = config if config is not None else PlannerConfig()
        self.config.validate()
        self.startup_timeout_s = float(startup_timeout_s)
        self.restarts = 0
        self.failures = FailureLimit(self.config.failed_solve_limit, self.config.failed_solve_window_s)
        self.paused_answers = 0
        self._number = 0
        self._outstanding = False     # a request was sent and its answer not read: the worker is busy
        self._previous: PlanResult | None = None
        self._start_failure = ''
        self._worker: _Worker | None = _Worker(self.config)
        if not self._ready(lambda: False):
            raise RuntimeError(self._start_failure)

    @property
    def bound_s(self) -> float:
        """The hard bound on one plan [s]: never below the time budget, which a solve may use in full."""
        return max(self.config.solve_timeout_s, self.config.time_budget_s)

    @property
    def worker_pid(self) -> int | None:
        return None if self._worker is None else self._worker.process.pid

    def _ready(self, should_stop: Callable[[], bool]) -> bool:
        """A worker is running and has built its NLP (started here if there is none, waited for if it is
        still starting); False with ``_start_failure`` saying why not."""
        if self._worker is None:
            try:
                self._worker = _Worker(self.config)
            except OSError as error:
                self._start_failure = f'cannot start a planner worker: {error}'
                return False
        worker = self._worker
        if worker.ready or worker.wait_ready(self.startup_timeout_s, should_stop):
            return True
        if not worker.failure and should_stop():
            self._start_failure = 'the planner worker is still starting'   # it keeps starting for the next one
            return False
        self._start_failure = worker.failure or f'the planner worker was not ready within {self.startup_timeout_s:g} s'
        self._worker = None     # a failed or hopelessly slow start: the next request tries a new one
        worker.kill()
        return False

    def set_failure_limit(self, config: PlannerConfig) -> None:
        """Take ``config``'s failed_solve_limit and failed_solve_window_s (a new, empty window) without
        replacing the worker; every other field must equal the current configuration's."""
        others = {name: value for name, value in config.to_dict().items() if not name.startswith('failed_solve_')}
        if others != {name: value for name, value in self.config.to_dict().items()
                      if not name.startswith('failed_solve_')}:
            raise ValueError('set_failure_limit changes the failure limit only: build a new BoundedPlanner')
        self.config = config
        self.failures = FailureLimit(config.failed_solve_limit, config.failed_solve_window_s)

    def plan(self, state: Any, goal: Sequence[float], cold_start: bool = False,
             should_stop: Callable[[], bool] = lambda: False) -> PlanResult:
        """Plan from ``state`` (a CarState-like object) to ``goal``, within :attr:`bound_s` of the solve's start.

        ``should_stop`` is polled while waiting: when it returns True (the node is shutting down) the solve
        is abandoned as if late. Raises ``ValueError`` for input the optimizer refuses (checked first, and
        never counted as a failure). Past the failure limit the answer is the previous plan shifted, at once.
        """
        started = time.perf_counter()
        q0, goal_vector = plan_inputs(state, goal)   # refused here, before any worker is involved
        if cold_start:
            self._previous = None
        if self.failures.reached():
            self.paused_answers += 1
            return self._fallback(q0, goal_vector, started, self.failures.pause_reason())
        restarts = self.restarts
        plan = self._solve(state, goal, q0, goal_vector, cold_start, should_stop, started)
        # What cost CPU for nothing: a worker killed (the hard bound of solver time, then a new interpreter and
        # NLP). Not a late solve (at most the time budget, and common on a loaded machine), nor a wait for a
        # worker still starting (no solver ran).
        if self.restarts > restarts:
            self.failures.record()
        return plan

    def _solve(self, state: Any, goal: Sequence[float], q0: np.ndarray, goal_vector: np.ndarray,
               cold_start: bool, should_stop: Callable[[], bool], started: float) -> PlanResult:
        """The solve of :meth:`plan`, in the worker (started or replaced as needed)."""
        kind, payload = self._ask('plan', (_plain_state(state), np.asarray(goal, dtype=float), bool(cold_start)),
                                  self.bound_s, should_stop, started)
        if kind == 'plan':
            self._previous = payload
            return payload
        if kind == 'not ready':
            return self._fallback(q0, goal_vector, started, payload)
        return self._abandon(q0, goal_vector, started, payload, replace=kind != 'stopped')

    def plan_values(self, states: Sequence[Any], reached: Sequence[bool], goal: Sequence[float],
                    should_stop: Callable[[], bool] = lambda: False) -> tuple[list[float], str]:
        """``TOController.plan_values`` in the worker (the look-ahead comparison: one solve per candidate end state
        that did not reach the flag, each within :attr:`bound_s`, the plans kept there for the next request).
        Returns the values and '' , or NaNs and why (late: the worker is replaced; refused: ValueError)."""
        started = time.perf_counter()
        for state in states:
            plan_inputs(state, goal)                  # refused here, before any worker is involved
        solves = max(1, sum(not arrived for arrived in reached))
        if self.failures.reached():
            return [float('nan')] * len(states), self.failures.pause_reason()
        restarts = self.restarts
        kind, payload = self._ask('values', ([_plain_state(state) for state in states], [bool(r) for r in reached],
                                             np.asarray(goal, dtype=float)), solves * self.bound_s, should_stop,
                                  started)
        if kind == 'values':
            return [float(value) for value in payload], ''
        if kind != 'not ready':
            self._replace(replace=kind != 'stopped')
        if self.restarts > restarts:
            self.failures.record()
        return [float('nan')] * len(states), payload

    def _ask(self, kind: str, payload: Any, bound_s: float, should_stop: Callable[[], bool],
             started: float) -> tuple[str, Any]:
        """Send one request to the worker and wait for its answer within ``bound_s`` of ``started``: (kind of the
        answer, its payload), or ('not ready' | 'late' | 'stopped' | 'gone', why). A refusal raises ValueError,
        a fault of the worker RuntimeError."""
        if not self._ready(lambda: should_stop() or time.perf_counter() - started > bound_s):
            return 'not ready', self._start_failure
        self._number += 1
        number = self._number
        worker = self._worker
        try:
            worker.connection.send((kind, number, payload))
        except (OSError, ValueError):
            return 'gone', 'the planner worker had exited'
        self._outstanding = True
        deadline = started + bound_s
        while True:
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                return 'late', f'solve abandoned after {bound_s:g} s (hard bound), worker replaced'
            if should_stop():
                return 'stopped', 'solve abandoned: shutting down'
            try:
                if not worker.connection.poll(min(POLL_S, remaining)):
                    continue
                answer, answered, result = worker.connection.recv()
            except (EOFError, OSError):
                return 'gone', 'the planner worker exited mid-solve'
            if answered != number:
                continue    # cannot happen with one caller; never mistake another request's answer
            self._outstanding = False
            if answer == 'refused':
                raise ValueError(result)
            if answer == 'error':
                raise RuntimeError(f'the planner worker failed: {result}')
            return answer, result

    def _replace(self, replace: bool = True) -> None:
        """Kill the worker (busy, or gone); a replacement starts building right away, so that it is likely ready
        for the next request."""
        worker, self._worker = self._worker, None
        self._outstanding = False
        if worker is not None:
            worker.kill()
            self.restarts += 1
        if replace:
            try:
                self._worker = _Worker(self.config)
            except OSError:
                self._worker = None     # no process to be had now: the next request tries again

    def _abandon(self, q0: np.ndarray, goal: np.ndarray, started: float, reason: str,
                 replace: bool = True) -> PlanResult:
        """Kill the worker (busy, or gone) and answer degraded (:meth:`_replace`)."""
        self._replace(replace)
        return self._fallback(q0, goal, started, reason)

    def _fallback(self, q0: np.ndarray, goal: np.ndarray, started: float, reason: str) -> PlanResult:
        """The previous plan shifted (a stop command when there is none, or when it was made for a car far
        from this one: the optimizer's warm-start rule)."""
        previous = self._previous
        if previous is not None and not (np.hypot(*(previous.states[1, :2] - q0[:2]))
                                         <= self.config.warm_start_max_offset_m):
            previous = None
        result = shifted_plan(self.config, previous, q0, goal, solve_time=time.perf_counter() - started,
                              iterations=-1, reason=reason, cold_start=previous is None, converged=False,
                              attempts=1, abandoned=True)
        self._previous = result
        return result

    def close(self) -> None:
        """End the worker: at once when it is busy (a solve is never waited for), politely when idle."""
        worker, self._worker = self._worker, None
        if worker is None:
            return
        if self._outstanding or not worker.ready:
            worker.kill()
        else:
            worker.close()

    def __enter__(self) -> 'BoundedPlanner':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        worker = getattr(self, '_worker', None)
        if worker is not None and worker.process.poll() is None:
            worker.process.kill()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m coto_planner.solver_worker FD PARENT_PID``: serve the parent on socket FD until it closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    arguments = list(sys.argv[1:] if argv is None else argv)
    if len(arguments) != 2 or not all(argument.isdigit() for argument in arguments):
        print('usage: python -m coto_planner.solver_worker FD PARENT_PID (started by BoundedPlanner)',
              file=sys.stderr)
        return 2
    _die_with_parent(int(arguments[1]))
    _serve(Connection(int(arguments[0])))
    return 0


if __name__ == '__main__':
    sys.exit(main())


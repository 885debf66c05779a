"""Node processes, started and stopped the one way every coto launcher does it: pure Python (no rclpy).

* :func:`ros_arguments` / :func:`ros2_run_command` - the argv of one node: ``ros2 run PACKAGE EXECUTABLE
  --ros-args`` with the namespace remap (``-r __ns:=NS``, none for ``/``), the remaps, the parameter file and
  the ``-p name:=value`` overrides (bools as ``true`` / ``false``, as ROS reads them). The graph's plan
  (coto_bringup.graph, read by scripts/launch_graph.sh), the tests and the benchmarks build it here.
* :class:`NodeProcess` - one such argv in a subprocess, its output in a log file: start, ``alive``, ``pid``,
  ``returncode``, ``interrupt`` (SIGINT as Ctrl-C or a launcher sends it, SIGKILL after a timeout), ``kill``,
  the log's tail, restart. :func:`interrupt_all` stops several at once (every signal first, then the waits).
"""
from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Optional, Union

#: How long a killed process may take to be reaped [s].
REAP_TIMEOUT_S = 10.0


def ros_value(value: Any) -> str:
    """``value`` as a ``-p name:=value`` override writes it (bools as ROS's ``true`` / ``false``)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return str(value)


def ros_arguments(namespace: Optional[str] = None, remaps: Optional[Mapping[str, str]] = None,
                  params_file: Union[str, Path, None] = None,
                  parameters: Optional[Mapping[str, Any]] = None) -> list[str]:
    """``--ros-args`` and the node's namespace remap (none for ``None``, ``''`` or ``/``), remaps, parameter
    file and parameter overrides, in that order."""
    argv = ['--ros-args']
    if namespace and namespace != '/':
        argv += ['-r', f'__ns:={namespace}']
    for source, target in (remaps or {}).items():
        argv += ['-r', f'{source}:={target}']
    if params_file is not None:
        argv += ['--params-file', str(params_file)]
    for key, value in (parameters or {}).items():
        argv += ['-p', f'{key}:={ros_value(value)}']
    return argv


def ros2_run_command(package: str, executable: str, *, namespace: Optional[str] = None,
                     remaps: Optional[Mapping[str, str]] = None, params_file: Union[str, Path, None] = None,
                     parameters: Optional[Mapping[str, Any]] = None, ros2: str = 'ros2',
                     extra_args: Sequence[str] = ()) -> list[str]:
    """The ``ros2 run`` argv of one node (``extra_args`` go before ``--ros-args``)."""
    return [ros2, 'run', package, executable, *extra_args,
            *ros_arguments(namespace, remaps, params_file, parameters)]


class IgnoredSignal(RuntimeError):
    """A process that did not exit within its timeout of a stop signal (it has been SIGKILLed)."""


class NodeProcess:
    """One node's argv in a subprocess, its output (stdout and stderr) in a log file; restartable.

    The log of each start is ``log_dir/<log_stem>.log``, or ``<log_stem>.<n>.log`` for start n with
    ``numbered_logs`` (every start keeps its own). ``new_session``: the child leads a session of its own (a
    Ctrl-C at the terminal reaches it only through :meth:`interrupt`).
    """

    def __init__(self, name: str, argv: Sequence[str], log_dir: Union[str, Path], *,
                 env: Optional[Mapping[str, str]] = None, cwd: Union[str, Path, None] = None,
                 new_session: bool = False, numbered_logs: bool = False, log_stem: Optional[str] = None) -> None:
        self.name = name
        self.argv = list(argv)
        self.env = None if env is None else dict(env)
        self.cwd = cwd
        self.new_session = new_session
        self.numbered_logs = numbered_logs
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.log_stem = log_stem if log_stem is not None else name.replace('/', '_')
        self.process: Optional[subprocess.Popen] = None
        self.starts = 0
        self.log_path = self.log_dir / f'{self.log_stem}.log'

    def start(self) -> 'NodeProcess':
        """Start the process (again, once the last start has exited)."""
        if self.alive:
            raise RuntimeError(f'{self.name} is already running')
        self.starts += 1
        if self.numbered_logs:
            self.log_path = self.log_dir / f'{self.log_stem}.{self.starts}.log'
        with open(self.log_path, 'w') as log:     # the child holds its own descriptor of it
            self.process = subprocess.Popen(self.argv, env=self.env, cwd=self.cwd, stdout=log,
                                            stderr=subprocess.STDOUT, start_new_session=self.new_session)
        return self

    def restart(self, timeout: float = 20.0) -> 'NodeProcess':
        """:meth:`interrupt` it if it runs (SIGKILL after ``timeout`` s, no error), then start it again."""
        if self.alive:
            self.send_signal(signal.SIGINT)
            self.wait_or_kill(timeout)
        return self.start()

    @property
    def started(self) -> bool:
        return self.process is not None

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    @property
    def pid(self) -> int:
        if self.process is None:
            raise RuntimeError(f'{self.name} was never started')
        return self.process.pid

    @property
    def returncode(self) -> Optional[int]:
        """The exit status of the last start (negative: the signal that ended it), None while it runs."""
        return None if self.process is None else self.process.poll()

    def send_signal(self, signum: int) -> bool:
        """Send ``signum`` if it runs; whether it was sent."""
        if not self.alive:
            return False
        self.process.send_signal(signum)
        return True

    def wait(self, timeout: float) -> int:
        """Its exit status once it has exited; :class:`subprocess.TimeoutExpired` after ``timeout`` s."""
        if self.process is None:
            raise RuntimeError(f'{self.name} was never started')
        return self.process.wait(timeout=timeout)

    def wait_or_kill(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for it to exit, SIGKILL it after; whether it exited by itself."""
        if self.process is None:
            return True
        try:
            self.process.wait(timeout=timeout)
            return True
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=REAP_TIMEOUT_S)
            return False

    def interrupt(self, timeout: float = 20.0, signum: int = signal.SIGINT) -> Optional[int]:
        """SIGINT (or ``signum``) and its exit status; :class:`IgnoredSignal` when it had not exited within
        ``timeout`` s (it is SIGKILLed first). A process that is not running returns its status at once."""
        if not self.send_signal(signum):
            return self.returncode
        if not self.wait_or_kill(timeout):
            raise IgnoredSignal(f'{self.name} ignored signal {signum} for {timeout:g} s')
        return self.returncode

    def kill(self) -> float:
        """SIGKILL (no chance to clean up) if it runs, and reap it; the monotonic time of the signal."""
        killed_at = time.monotonic()
        if self.alive:
            self.process.kill()
            self.process.wait(timeout=REAP_TIMEOUT_S)
        return killed_at

    def log(self) -> str:
        """The log of the last start ('' before the first)."""
        try:
            return self.log_path.read_text(errors='replace')
        except FileNotFoundError:
            return ''

    def log_tail(self, chars: int = 3000) -> str:
        return self.log()[-chars:]


def interrupt_all(processes: Iterable[NodeProcess], timeout: float,
                  signum: int = signal.SIGINT) -> list[NodeProcess]:
    """Signal every running process (in the given order), then wait for each up to ``timeout`` s, SIGKILLing
    those still running; the ones that had to be killed."""
    processes = list(processes)
    for process in processes:
        process.send_signal(signum)
    return [process for process in processes if not process.wait_or_kill(timeout)]

"""
The training subprocesses of the tools that run many trainings (``compare``, ``tune_rewards``): one launcher.

:func:`run_training` starts ``python -m sb3_quadq.zoo ARGS`` (train.py) in its own session with its output appended
to a log file, polls it, and stops it. A Ctrl-C in the terminal therefore reaches only the tool: the trainings of a
thread pool are stopped with :func:`stop_all` from the main thread, a training waited on in the main thread (or in a
Ray task, which its driver's Ctrl-C cancels with a ``KeyboardInterrupt``) is stopped where the interrupt arrives.
Either way :func:`stop` ends it (SIGTERM, then SIGKILL), so it resumes from its last checkpoint.

On Linux a training also gets SIGTERM when the thread that started it dies (the tool was killed with -9), so no
orphan goes on writing into a run folder: train.py asks for it itself at start-up (:func:`sb3_quadq.zoo.die_with_parent`,
when ``SB3_QUADQ_PARENT_PID`` is set), since a ``preexec_fn`` is unsafe in a process with threads.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from sb3_quadq.zoo import PARENT_PID_VARIABLE

TRAINING_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg"}


class TrainingStopped(RuntimeError):
    """A training was not started because :func:`stop_all` had been called (a Ctrl-C came first)."""


class _Running:
    """The trainings this process has running, so that a Ctrl-C can stop them all and start no other."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.processes: set[subprocess.Popen] = set()
        self.stopping = False


_RUNNING = _Running()


def training_command(zoo_args: Sequence[str]) -> list[str]:
    """train.py's command line (``python -m sb3_quadq.zoo`` is train.py)."""
    return [sys.executable, "-m", "sb3_quadq.zoo", *zoo_args]


def run_training(
    zoo_args: Sequence[str],
    log_path: Path,
    cwd: Path | None = None,
    on_start: Callable[[subprocess.Popen], None] | None = None,
    on_poll: Callable[[], None] | None = None,
    poll_seconds: float = 0.5,
) -> int:
    """
    Run train.py to its end and return its exit code.

    :param zoo_args: train.py's arguments
    :param log_path: its stdout and stderr are appended there, after a ``$ command`` line
    :param cwd: its working directory
    :param on_start: called with the process once it runs (e.g. to record its pid)
    :param on_poll: called every ``poll_seconds`` while it runs; an exception from it stops the training and goes on
    :param poll_seconds: polling interval [s]
    :raises TrainingStopped: when :func:`stop_all` was called before the start
    """
    command = training_command(zoo_args)
    env = {**os.environ, **TRAINING_ENV, PARENT_PID_VARIABLE: str(os.getpid())}
    with open(log_path, "a") as log:
        log.write(f"$ {shlex.join(command)}\n")
        log.flush()
        with _RUNNING.lock:  # a Ctrl-C stops either this training or, if it came first, its start
            if _RUNNING.stopping:
                raise TrainingStopped("stopped before it started")
            process = subprocess.Popen(command, cwd=cwd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                       start_new_session=True)  # fmt: skip
            _RUNNING.processes.add(process)
        try:
            if on_start is not None:
                on_start(process)
            while process.poll() is None:
                time.sleep(poll_seconds)
                if on_poll is not None:
                    on_poll()
        finally:  # also on KeyboardInterrupt and on an exception from on_poll
            stop(process)
            with _RUNNING.lock:
                _RUNNING.processes.discard(process)
    return process.returncode


def stop_all() -> None:
    """Stop every training this process runs and let no other start (until :func:`allow_starts`)."""
    with _RUNNING.lock:
        _RUNNING.stopping = True
        processes = list(_RUNNING.processes)
    for process in processes:
        stop(process)


def allow_starts() -> None:
    """After :func:`stop_all`, once every waiting thread is done: later trainings of this process start again."""
    _RUNNING.stopping = False


def stopping() -> bool:
    """Whether :func:`stop_all` was called (and :func:`allow_starts` not yet)."""
    return _RUNNING.stopping


def stop(process: subprocess.Popen) -> None:
    """Stop a training and its children (it runs in its own session): SIGTERM, then SIGKILL after 15 s."""
    if process.poll() is not None:
        return
    try:
        os.killpg(process.pid, signal.SIGTERM)
        process.wait(timeout=15)
    except ProcessLookupError:
        return
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()

"""
Training subprocesses of the tools that run many trainings (``compare``, ``tune_rewards``).

Each training runs in its own session, so a Ctrl-C in the terminal reaches only the tool, which stops its trainings
in order; on Linux a training also gets SIGTERM when the thread that started it dies (the tool was killed with -9),
so no orphan training goes on writing into a run folder.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys


def training_preexec() -> None:
    """``preexec_fn`` of a training subprocess: its own session, and SIGTERM when its parent dies (Linux)."""
    os.setsid()
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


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

"""
Where a result comes from: the code's commit, the machine and the library versions.

Float rounding differs between CPUs (AVX-512 or not), so seeded runs repeat exactly only on alike machines: every
record of a run says which it had. ``train.py`` adds one line per attempt (the first start and each ``--resume``) to
the run folder's ``provenance.json`` (:func:`record_attempt`); :mod:`~sb3_quadq.experiments.compare` records the same
in each run's ``run.json`` and the report in its own ``provenance.json``.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from sb3_quadq.run_folder import PROVENANCE_FILE

#: What a commit of this checkout means as code: a change elsewhere (a report written into docs/results, a note) does
#: not make the recorded commit "with uncommitted changes".
CODE_PATHS = ("sb3_quadq", "zoo_configs", "train.py", "setup.cfg")
PACKAGES = ("sb3-quadq", "stable-baselines3", "sb3-contrib", "rl-zoo3", "torch", "gymnasium", "highway-env", "numpy",
            "pandas", "rliable", "matplotlib", "optuna", "ray")  # fmt: skip


def code_commit(root: Path | None = None) -> str | None:
    """The git commit of this sb3-quadq checkout (marked when its code, :data:`CODE_PATHS`, has uncommitted changes);
    ``None`` outside git.

    :param root: the checkout; by default the one this module is in
    """
    root = Path(__file__).resolve().parents[1] if root is None else root  # sb3_quadq/provenance.py -> the checkout
    if not (root / ".git").exists() or shutil.which("git") is None:
        return None
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS],
                           capture_output=True, text=True).stdout.strip()  # fmt: skip
    return (commit + (" (with uncommitted changes)" if dirty else "")) or None


def hardware() -> str:
    """The machine in one line: OS, CPU model (with or without AVX-512), cores available, memory."""
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        lines = cpuinfo.read_text().splitlines()
        models = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
        cpu = models[0] if models else cpu
        flags = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), [])
        cpu += " with AVX-512" if "avx512f" in flags else " without AVX-512"  # seeded runs match only alike
    memory = ""
    meminfo = Path("/proc/meminfo")
    if meminfo.is_file():
        total_kb = int(meminfo.read_text().split()[1])
        memory = f", {total_kb / 2**20:.0f} GiB RAM"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{platform.system()} {platform.release()}, {cpu}, {cores} cores available{memory}; no GPU used (CPU runs)"


def versions() -> dict[str, str]:
    """Python's and the installed versions of :data:`PACKAGES`."""
    found = {"python": platform.python_version()}
    for package in PACKAGES:
        try:
            found[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            continue
    return found


def record_attempt(run_dir: str | Path, command: list[str] | None = None) -> dict[str, Any]:
    """Add this process's attempt (when, the command, the commit, the machine, the versions) to the run folder's
    ``provenance.json``; returns the line added.

    :param command: the command line (default: this process's as it was started, ``sys.orig_argv``, as the RL Zoo's
        ``command.txt``)
    """
    path = Path(run_dir) / PROVENANCE_FILE
    attempts = json.loads(path.read_text())["attempts"] if path.is_file() else []
    attempt = {"started": time.time(), "command": shlex.join(command or sys.orig_argv),
               "commit": code_commit(), "host": os.uname().nodename, "hardware": hardware(),
               "versions": versions()}  # fmt: skip
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"attempts": [*attempts, attempt]}, indent=2))
    tmp.replace(path)
    return attempt

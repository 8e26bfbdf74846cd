"""
The RL Zoo's own command-line tools, with ``quadq`` and our envs registered: ``sb3-quadq enjoy ...`` is
``python -m rl_zoo3.enjoy ...`` (every flag of it), and so on for each tool of :data:`ZOO_TOOLS`.

``python -m rl_zoo3.enjoy --algo quadq`` itself cannot work: rl-zoo3 checks ``--algo`` against its ``ALGOS`` table
while parsing the command line, before it imports anything (``--gym-packages`` comes too late), and
``rl_zoo3.record_video`` has no ``--gym-packages`` at all, so it does not find our envs for any algorithm. Each tool
here fills the table (:func:`sb3_quadq.zoo.register`), imports our envs and runs the zoo's module unchanged:

- ``enjoy``, ``record-video``: a trained agent; ``--load-best``, ``--load-checkpoint N`` and
  ``--load-last-checkpoint`` find the files :func:`sb3_quadq.evaluation.link_zoo_models` names as the zoo does;
- ``record-training``: a video of every checkpoint (it starts ``record-video`` once per model: those subprocesses
  are sent here too) joined with ``ffmpeg``, imageio-ffmpeg's binary when there is none on ``PATH``;
- ``plot-train`` (training reward / success / length from the monitor files; ``--output FILE`` saves the figure
  instead of showing it), ``all-plots``, ``plot-from-file``: these need no registration, they are here so that one
  command has them all.
"""

import argparse
import contextlib
import functools
import importlib
import os
import runpy
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any
from unittest import mock


@dataclass(frozen=True)
class ZooTool:
    """One of rl-zoo3's command-line tools.

    :param module: its module
    :param function: the function that reads ``sys.argv``; ``None`` where the tool is the module's ``__main__`` block
    """

    module: str
    function: str | None


ZOO_TOOLS = {
    "enjoy": ZooTool("rl_zoo3.enjoy", "enjoy"),
    "record-video": ZooTool("rl_zoo3.record_video", None),
    "record-training": ZooTool("rl_zoo3.record_training", None),
    "plot-train": ZooTool("rl_zoo3.plots.plot_train", "plot_train"),
    "all-plots": ZooTool("rl_zoo3.plots.all_plots", "all_plots"),
    "plot-from-file": ZooTool("rl_zoo3.plots.plot_from_file", "plot_from_file"),
}
# How rl_zoo3.record_training starts each recording.
ZOO_RECORD_VIDEO = ["python", "-m", "rl_zoo3.record_video"]


def prepare() -> None:
    """Register QuadQ in rl-zoo3's tables and our envs with gymnasium; one torch thread, as train.py (enjoy's own
    ``--num-threads`` still wins)."""
    import torch as th

    import sb3_quadq.envs  # noqa: F401  (registers the environments)
    from sb3_quadq.zoo import register

    register()
    th.set_num_threads(1)


@contextlib.contextmanager
def _argv(argv: list[str]) -> Iterator[None]:
    old, sys.argv = sys.argv, argv
    try:
        yield
    finally:
        sys.argv = old


def what_a_log_folder_holds(folder: str, algo: str, env_id: str) -> str:
    """What the zoo's loaders can load from the latest run of ``algo`` on ``env_id`` under ``folder``, for an error."""
    from sb3_quadq.run_folder import BEST_MODEL_FILE, RunFolder, final_model_name

    runs = [run for run in RunFolder.find(folder, algo=algo, env=env_id) if run.path.name.rsplit("_", 1)[-1].isdigit()]
    if not runs:
        return (f"; there is no run folder {os.path.join(folder, algo, env_id)}_N: pass -f with train.py's log folder "
                f"(train.py -f, default logs), or train one (sb3-quadq train --algo {algo} --env {env_id})")  # fmt: skip
    run = max(runs, key=lambda run: int(run.path.name.rsplit("_", 1)[-1]))  # the zoo's latest: the highest N
    found = []
    if (run.path / final_model_name(env_id)).is_file():
        found.append(f"the final model {final_model_name(env_id)} (no --load-* flag)")
    if (run.path / BEST_MODEL_FILE).is_file():
        found.append(f"{BEST_MODEL_FILE} (--load-best)")
    steps = run.zoo_checkpoint_steps()
    if steps:
        found.append(f"checkpoints at steps {', '.join(map(str, steps))} (--load-checkpoint STEPS, --load-last-checkpoint)")
    return f"; {run.path} has: {', '.join(found) if found else 'no model yet'}"


def _explain_missing_model(get_model_path: Callable) -> Callable:
    """rl-zoo3's ``get_model_path``, whose "not found" errors also say what the folder does hold."""

    @functools.wraps(get_model_path)
    def explained(exp_id: int, folder: str, algo: str, env_name: Any, *args: Any, **kwargs: Any) -> tuple[str, str, str]:
        try:
            return get_model_path(exp_id, folder, algo, env_name, *args, **kwargs)
        except (AssertionError, ValueError) as error:
            if "rl-trained-agents" in folder:  # enjoy then downloads the agent from the Hugging Face hub, as rl-zoo3 does
                raise
            raise SystemExit(f"{sys.argv[0]}: error: {error}{what_a_log_folder_holds(folder, algo, str(env_name))}") from error

    return explained


def run_zoo_tool(name: str, argv: list[str]) -> None:
    """Run rl-zoo3's tool ``name`` of :data:`ZOO_TOOLS` with the command line ``argv``, QuadQ and our envs registered.

    :param name: the tool (``"enjoy"``, ``"record-video"``, ...)
    :param argv: its arguments, as for ``python -m <its module>``
    """
    if name not in ZOO_TOOLS:
        raise ValueError(f"name: unknown RL Zoo tool {name!r}; one of {', '.join(ZOO_TOOLS)}")
    tool = ZOO_TOOLS[name]
    prepare()
    import rl_zoo3.enjoy
    import rl_zoo3.utils

    explained = _explain_missing_model(rl_zoo3.utils.get_model_path)
    with (_argv([f"sb3-quadq {name}", *argv]), mock.patch.object(rl_zoo3.utils, "get_model_path", explained),
          mock.patch.object(rl_zoo3.enjoy, "get_model_path", explained)):  # fmt: skip
        if tool.function is None:
            runpy.run_module(tool.module, run_name="__main__")
        else:
            getattr(importlib.import_module(tool.module), tool.function)()


def _tool(name: str) -> Callable[[list[str] | None], None]:
    def main(argv: list[str] | None = None) -> None:
        run_zoo_tool(name, sys.argv[1:] if argv is None else argv)

    main.__doc__ = f"``sb3-quadq {name}``: ``python -m {ZOO_TOOLS[name].module}`` with quadq and our envs registered."
    return main


enjoy = _tool("enjoy")
record_video = _tool("record-video")
all_plots = _tool("all-plots")
plot_from_file = _tool("plot-from-file")


def plot_train(argv: list[str] | None = None) -> None:
    """``sb3-quadq plot-train``: rl-zoo3's ``plot_train``; ``-o/--output FILE`` saves the figure instead of showing it
    (the zoo's tool only shows it, which draws nothing on a machine without a display)."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("-o", "--output", default=None)
    ours, rest = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    if ours.output is None:
        run_zoo_tool("plot-train", rest)
        return
    import matplotlib.pyplot as plt

    if not os.path.isdir(os.path.dirname(os.path.abspath(ours.output))):
        raise SystemExit(f"sb3-quadq plot-train: error: --output {ours.output!r}: its folder does not exist")
    with mock.patch.object(plt, "show", lambda *args, **kwargs: plt.gcf().savefig(ours.output)):
        run_zoo_tool("plot-train", rest)
    print(f"Saved {ours.output}")


@contextlib.contextmanager
def _ffmpeg_on_path() -> Iterator[None]:
    """``ffmpeg`` on ``PATH`` for record_training's ``os.system("ffmpeg ...")``: imageio-ffmpeg's binary (it comes with
    moviepy, which the videos need anyway) where the system has none."""
    if shutil.which("ffmpeg") is not None:
        yield
        return
    import imageio_ffmpeg

    with tempfile.TemporaryDirectory() as folder:
        os.symlink(imageio_ffmpeg.get_ffmpeg_exe(), os.path.join(folder, "ffmpeg"))
        with mock.patch.dict(os.environ, {"PATH": folder + os.pathsep + os.environ.get("PATH", "")}):
            yield


def record_training(argv: list[str] | None = None) -> None:
    """``sb3-quadq record-training``: rl-zoo3's ``record_training``, whose per-model ``python -m
    rl_zoo3.record_video`` subprocesses run as ``sb3-quadq record-video`` (with this interpreter) instead."""
    call = subprocess.call

    def redirected(args, *rest, **kwargs):
        if isinstance(args, list) and args[: len(ZOO_RECORD_VIDEO)] == ZOO_RECORD_VIDEO:
            args = [sys.executable, "-m", __name__, "record-video", *args[len(ZOO_RECORD_VIDEO) :]]
        return call(args, *rest, **kwargs)

    argv = list(sys.argv[1:] if argv is None else argv)
    # rl-zoo3 lists the videos to join with paths relative to the working directory, which ffmpeg reads relative to
    # the list's folder: with a relative -o the joined training.mp4 is never written.
    for i, arg in enumerate(argv[:-1]):
        if arg in ("-o", "--output-folder"):
            argv[i + 1] = os.path.abspath(argv[i + 1])
    with _ffmpeg_on_path(), mock.patch.object(subprocess, "call", redirected):
        run_zoo_tool("record-training", argv)


#: ``sb3-quadq VERB`` for each tool (:mod:`sb3_quadq.cli` lists them).
MAINS = {
    "enjoy": enjoy,
    "record-video": record_video,
    "record-training": record_training,
    "plot-train": plot_train,
    "all-plots": all_plots,
    "plot-from-file": plot_from_file,
}


def main(argv: list[str] | None = None) -> None:
    """``python -m sb3_quadq.zoo_tools TOOL ...``."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in MAINS:
        parser = argparse.ArgumentParser(
            prog="python -m sb3_quadq.zoo_tools", description="rl-zoo3's tools with quadq and the sb3-quadq envs registered"
        )
        parser.add_argument("tool", choices=list(MAINS))
        parser.parse_args(argv[:1])
    MAINS[argv[0]](argv[1:])


if __name__ == "__main__":
    main()

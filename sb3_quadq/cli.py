"""The ``sb3-quadq`` command: ``sb3-quadq train ...`` is ``python train.py ...``; each verb is one module's ``main``
(``"module"``), or one function of a module that holds several verbs (``"module:function"``).

``enjoy``, ``record-video``, ``record-training``, ``plot-train``, ``all-plots`` and ``plot-from-file`` are rl-zoo3's own
tools with quadq and our envs registered (:mod:`sb3_quadq.zoo_tools`).
"""

import argparse
import importlib
import sys

COMMANDS = {
    "train": ("sb3_quadq.zoo", "train with the RL Zoo (all rl-zoo3 flags; see train.py)"),
    "plots": ("sb3_quadq.plots", "the paper's figures of one train.py run folder"),
    "results": ("sb3_quadq.experiments.results", "a Markdown table of train.py runs (and the README's results block)"),
    "compare": ("sb3_quadq.experiments.compare", "QuadQ against DDPG, TD3 and SAC: run the matrix, write the report"),
    "archive": ("sb3_quadq.experiments.archive", "a comparison's finished runs without their models, to commit or restore"),
    "tune-rewards": ("sb3_quadq.experiments.tune_rewards", "tune the reward weights with Optuna"),
    "task-validity": ("sb3_quadq.experiments.task_validity", "the reference controllers on a task's test scenarios"),
    "enjoy": ("sb3_quadq.zoo_tools:enjoy", "run a trained agent (rl_zoo3.enjoy; --load-best, --load-checkpoint N)"),
    "record-video": ("sb3_quadq.zoo_tools:record_video", "a video of a trained agent (rl_zoo3.record_video)"),
    "record-training": ("sb3_quadq.zoo_tools:record_training", "one video of every checkpoint (rl_zoo3.record_training)"),
    "plot-train": ("sb3_quadq.zoo_tools:plot_train", "training reward / success curves (rl_zoo3 plot_train)"),
    "all-plots": ("sb3_quadq.zoo_tools:all_plots", "evaluation curves and table of runs (rl_zoo3 all_plots)"),
    "plot-from-file": ("sb3_quadq.zoo_tools:plot_from_file", "plots from all-plots' file (rl_zoo3 plot_from_file)"),
}


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in COMMANDS:
        parser = argparse.ArgumentParser(
            prog="sb3-quadq",
            description="sb3-quadq commands: " + "; ".join(f"{name}: {text}" for name, (_, text) in COMMANDS.items()),
        )
        parser.add_argument("command", choices=list(COMMANDS))
        parser.parse_args(argv[:1])
    target, _ = COMMANDS[argv[0]]
    module_name, _, function = target.partition(":")
    getattr(importlib.import_module(module_name), function or "main")(argv[1:])

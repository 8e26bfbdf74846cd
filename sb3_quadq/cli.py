"""The ``sb3-quadq`` command: ``sb3-quadq train ...`` is ``python train.py ...``; each verb is one module's ``main``."""

import argparse
import importlib
import sys

COMMANDS = {
    "train": ("sb3_quadq.zoo", "train with the RL Zoo (all rl-zoo3 flags; see train.py)"),
    "plots": ("sb3_quadq.plots", "the paper's figures of one train.py run folder"),
    "results": ("sb3_quadq.experiments.results", "a Markdown table of train.py runs (and the README's results block)"),
    "compare": ("sb3_quadq.experiments.compare", "QuadQ against DDPG, TD3 and SAC: run the matrix, write the report"),
    "tune-rewards": ("sb3_quadq.experiments.tune_rewards", "tune the reward weights with Optuna"),
    "task-validity": ("sb3_quadq.experiments.task_validity", "the reference controllers on a task's test scenarios"),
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
    module_name, _ = COMMANDS[argv[0]]
    importlib.import_module(module_name).main(argv[1:])

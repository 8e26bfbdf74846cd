"""The ``sb3-quadq`` command: ``sb3-quadq train ...`` is ``python train.py ...``."""

import argparse
import sys

COMMANDS = {
    "train": ("sb3_quadq.zoo", "train with the RL Zoo (all rl-zoo3 flags; see train.py)"),
    "compare": ("sb3_quadq.compare", "QuadQ against DDPG, TD3 and SAC: run the matrix, write the report"),
    "tune-rewards": ("sb3_quadq.tune_rewards", "tune the reward weights with Optuna (python -m sb3_quadq.tune_rewards)"),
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
    module = __import__(module_name, fromlist=["main"])
    module.main(argv[1:])

"""
Wall-clock of a train.py run, measured on a short budget and extrapolated to a long one, with the evaluation's share.

Runs ``train.py --algo quadq --env ENV --conf-file CONF -n STEPS`` with the default 12 checkpoints of 100 test
episodes, reads the run's ``timing.json`` (training and evaluation seconds, as train.py's clock counts them) and
prints the training steps/s, the evaluation's seconds per checkpoint and, for ``--extrapolate-to`` steps, the
wall-clock and the evaluation's share: the training seconds scale with the steps, the 12 checkpoints cost the same at
any budget (their test episodes do not depend on it). Target (issue 15): the share at most 5 % at 600k steps.

    python benchmarks/bench_wall_clock.py [--env RampMerge-v1] [--steps 50000] [--extrapolate-to 600000]
"""

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(env_id: str, conf_file: str, steps: int, seed: int, folder: Path) -> dict[str, float]:
    """One train.py run; its timing.json."""
    command = [sys.executable, str(ROOT / "train.py"), "--algo", "quadq", "--env", env_id, "--conf-file", conf_file,
               "-n", str(steps), "--seed", str(seed), "-f", str(folder), "--no-progress"]  # fmt: skip
    subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    (timing,) = folder.glob("quadq/*/timing.json")
    return json.loads(timing.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="RampMerge-v1")
    parser.add_argument("--conf-file", default="zoo_configs/quadq_tuned.yml")
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--extrapolate-to", type=int, default=600_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        timing = run(args.env, args.conf_file, args.steps, args.seed, Path(folder))
    train, evaluation = timing["train_seconds"], timing["eval_seconds"]
    long_train = train * args.extrapolate_to / args.steps
    print(f"train.py --algo quadq --env {args.env} --conf-file {args.conf_file} -n {args.steps} --seed {args.seed} "
          f"({platform.processor() or platform.machine()}), 12 checkpoints x 100 test episodes")  # fmt: skip
    share = timing["eval_share"]
    print(f"  measured: {timing['wall_seconds']:.0f} s wall-clock, training {train:.0f} s ({args.steps / train:.0f} "
          f"steps/s), evaluation {evaluation:.0f} s ({evaluation / 12:.1f} s a checkpoint), share {share:.1%}")  # fmt: skip
    print(f"  extrapolated to {args.extrapolate_to}: {(long_train + evaluation) / 60:.1f} min wall-clock, "
          f"evaluation share {evaluation / (long_train + evaluation):.1%}  (target <= 5 %)")  # fmt: skip


if __name__ == "__main__":
    main()

"""
Summarise train.py runs into a Markdown table: ``python -m sb3_quadq.results LOG_FOLDER... [--readme README.md]``.

One row per run folder (``LOG_FOLDER/<algo>/<env>_<n>``) with a completed checkpoint evaluation: its config file and
``-params`` overrides, success and collision rate and mean test return at the last checkpoint (and the first, to show
the rise), the success rate over the last checkpoint's commanded episodes with their number (the lane change's
episodes without a command are successes for a do-nothing policy; '–' for runs from before the ``commanded``
column), wall-clock and training env steps per second (evaluation time excluded). With ``--readme`` the table
replaces the block between ``<!-- results:begin -->`` and ``<!-- results:end -->`` in that file, so the README's
numbers come from the runs.
"""

import argparse
import json
import platform
from pathlib import Path

import pandas as pd
import yaml

from sb3_quadq.evaluation import METRICS_FILE, commanded_success, read_state

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"


def run_args(run_dir: Path) -> dict:
    """The command-line arguments the RL Zoo recorded in ``<run>/<env>/args.yml`` (empty when there is none)."""
    for args_file in run_dir.glob("*/args.yml"):
        return dict(yaml.load(args_file.read_text(), Loader=yaml.UnsafeLoader))
    return {}


def config_label(args: dict) -> str:
    """The config file of a run, with its ``-params`` overrides."""
    label = Path(str(args.get("conf_file") or "rl_zoo3 default")).name
    overrides = args.get("hyperparams") or {}
    return label + "".join(f", {key}={value}" for key, value in sorted(overrides.items()))


def summarise_run(run_dir: Path) -> dict | None:
    """The summary row of one run folder, or ``None`` when it has no completed checkpoint."""
    state = read_state(run_dir)
    if state is None or not (run_dir / METRICS_FILE).is_file():
        return None
    metrics = pd.read_csv(run_dir / METRICS_FILE)
    first = metrics[metrics["checkpoint"] == metrics["checkpoint"].min()]
    last = metrics[metrics["checkpoint"] == state["completed"]]
    args = run_args(run_dir)
    timing = json.loads((run_dir / "timing.json").read_text()) if (run_dir / "timing.json").is_file() else {}
    train_seconds = timing.get("train_seconds", float("nan"))
    known = "commanded" in last and last["commanded"].notna().any()  # runs from before the column have none
    success_commanded, n_commanded = commanded_success(last["is_success"], last["commanded"]) if known else (float("nan"), 0)
    return {
        "algo": args.get("algo", run_dir.parent.name),
        "env": args.get("env", run_dir.name.rsplit("_", 1)[0]),
        "seed": args.get("seed"),
        "run": run_dir.name,
        "config": config_label(args),
        "checkpoints": f"{state['completed']}/{state['n_checkpoints']}",
        "steps": state["timesteps"],
        "success_last": 100 * last["is_success"].mean(),
        "success_commanded_last": 100 * success_commanded,
        "commanded_last": n_commanded if known else float("nan"),
        "collision_last": 100 * last["crashed"].mean(),
        "return_first": first["return"].mean(),
        "return_last": last["return"].mean(),
        "wall_minutes": timing.get("wall_seconds", float("nan")) / 60,
        "eval_share": 100 * timing.get("eval_share", float("nan")),
        "train_steps_per_s": state["timesteps"] / train_seconds if train_seconds else float("nan"),
        "episodes": len(last),
    }


def summarise(*log_folders: str | Path) -> pd.DataFrame:
    runs = [run for folder in log_folders for run in sorted(Path(folder).glob("*/*_*")) if run.is_dir()]
    rows = [summarise_run(run) for run in runs]
    return pd.DataFrame([row for row in rows if row is not None])


def markdown_table(summary: pd.DataFrame) -> str:
    if summary.empty:
        return "_No completed runs._\n"
    header = ("| algo | config | env | seed | checkpoints | steps | success (last) | success commanded (last) "
              "| collisions (last) | test return first → last | wall-clock | eval share | train steps/s |\n"
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")  # fmt: skip
    lines = [
        f"| {r.algo} | {r.config} | {r.env} | {r.seed} | {r.checkpoints} | {r.steps} | {r.success_last:.0f} % "
        f"| {commanded_cell(r.success_commanded_last, r.commanded_last)} | {r.collision_last:.0f} % "
        f"| {r.return_first:.1f} → {r.return_last:.1f} | {r.wall_minutes:.1f} min | {r.eval_share:.0f} % "
        f"| {r.train_steps_per_s:.0f} |"
        for r in summary.sort_values(["env", "algo", "config", "seed"]).itertuples()
    ]
    episodes = int(summary["episodes"].iloc[0])
    note = (
        f"\nLast checkpoint tested on {episodes} fixed episodes per run; success commanded: over the episodes in which "
        f"the decision module issued its command (their number in brackets); machine: {platform.machine()}, "
        f"{platform.python_implementation()} {platform.python_version()}. Written by `python -m sb3_quadq.results`.\n"
    )
    return header + "\n".join(lines) + "\n" + note


def commanded_cell(rate: float, count: float) -> str:
    """``"99 % (93)"``: success [%] over the commanded episodes and their number; '–' when unknown (older runs)."""
    if pd.isna(count):
        return "–"
    return f"{rate:.0f} % ({int(count)})" if count else "– (0)"


def block_markers(block: str = "results") -> tuple[str, str]:
    """``<!-- results:begin -->`` / ``<!-- results:end -->``, or ``<!-- results:NAME:begin -->`` for another block."""
    if block == "results":
        return BEGIN, END
    return f"<!-- results:{block}:begin -->", f"<!-- results:{block}:end -->"


def replace_block(path: Path, table: str, block: str = "results") -> None:
    begin, end = block_markers(block)
    text = path.read_text()
    if begin not in text or end not in text:
        raise ValueError(f"{path} has no {begin} ... {end} block to replace")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    path.write_text(f"{head}{begin}\n{table}{end}{tail}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log_folders", nargs="+", help="train.py's -f folder(s)")
    parser.add_argument("--readme", type=Path, default=None, help="file whose results block is replaced by the table")
    parser.add_argument("--block", default="results", help="name of the block: <!-- results:NAME:begin --> unless 'results'")
    args = parser.parse_args(argv)
    table = markdown_table(summarise(*args.log_folders))
    if args.readme is not None:
        replace_block(args.readme, table, args.block)
    print(table)


if __name__ == "__main__":
    main()

"""
Summarise train.py runs into a Markdown table: ``python -m sb3_quadq.experiments.results LOG_FOLDER... [--readme README.md]``.

One row per run folder (``LOG_FOLDER/<algo>/<env>_<n>``) with a completed checkpoint evaluation: its config file and
``-params`` overrides, success and collision rate and mean test return at the last checkpoint (and the first, to show
the rise), the success rate over the last checkpoint's commanded episodes with their number (the lane change's
episodes without a command are successes for a do-nothing policy; '–' for runs from before the ``commanded``
column), wall-clock and training env steps per second (evaluation time excluded). With ``--readme`` the table
replaces the block between ``<!-- results:begin -->`` and ``<!-- results:end -->`` in that file, so the README's
numbers come from the runs.
"""

import argparse
import platform
from pathlib import Path

import pandas as pd

from sb3_quadq.run_folder import RunFolder, checkpoint_summary

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"


def markdown(frame: pd.DataFrame) -> str:
    """A Markdown table of the frame's cells as they are, ``|`` escaped.

    Not ``DataFrame.to_markdown``: tabulate pads every cell to its column's width, so one changed number rewrites
    every line of a committed table, and it needs tabulate for these five lines.
    """
    cells = [[str(value).replace("|", "\\|") for value in row] for row in frame.itertuples(index=False)]
    lines = ["| " + " | ".join(map(str, frame.columns)) + " |", "|" + "---|" * len(frame.columns)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in cells])


def config_label(args: dict) -> str:
    """The config file of a run, with its ``-params`` overrides."""
    label = Path(str(args.get("conf_file") or "rl_zoo3 default")).name
    overrides = args.get("hyperparams") or {}
    return label + "".join(f", {key}={value}" for key, value in sorted(overrides.items()))


def summarise_run(run: RunFolder) -> dict | None:
    """The summary row of one run folder, or ``None`` when it has no completed checkpoint."""
    state, checkpoints = run.state, run.checkpoints()
    if state is None or not checkpoints:
        return None
    first, last = checkpoint_summary(checkpoints[min(checkpoints)]), checkpoint_summary(checkpoints[state["completed"]])
    args, timing = run.args, run.timing
    return {
        "algo": run.algo,
        "env": run.env_id,
        "seed": args.get("seed"),
        "run": run.path.name,
        "config": config_label(args),
        "checkpoints": f"{state['completed']}/{state['n_checkpoints']}",
        "steps": state["timesteps"],
        "success_last": 100 * last["success_rate"],
        "success_commanded_last": 100 * last["success_rate_commanded"],
        "commanded_last": last["commanded_episodes"],
        "collision_last": 100 * last["collision_rate"],
        "return_first": first["return_mean"],
        "return_last": last["return_mean"],
        "wall_minutes": timing.get("wall_seconds", float("nan")) / 60,
        "eval_share": 100 * timing.get("eval_share", float("nan")),
        "train_steps_per_s": run.train_steps_per_s,
        "episodes": last["episodes"],
    }


def summarise(*log_folders: str | Path) -> pd.DataFrame:
    rows = [summarise_run(run) for run in RunFolder.find(*log_folders)]
    return pd.DataFrame([row for row in rows if row is not None])


def markdown_table(summary: pd.DataFrame) -> str:
    if summary.empty:
        return "_No completed runs._\n"
    table = pd.DataFrame([
        {
            "algo": r.algo,
            "config": r.config,
            "env": r.env,
            "seed": r.seed,
            "checkpoints": r.checkpoints,
            "steps": r.steps,
            "success (last)": f"{r.success_last:.0f} %",
            "success commanded (last)": commanded_cell(r.success_commanded_last, r.commanded_last),
            "collisions (last)": f"{r.collision_last:.0f} %",
            "test return first → last": f"{r.return_first:.1f} → {r.return_last:.1f}",
            "wall-clock": f"{r.wall_minutes:.1f} min",
            "eval share": f"{r.eval_share:.0f} %",
            "train steps/s": f"{r.train_steps_per_s:.0f}",
        }
        for r in summary.sort_values(["env", "algo", "config", "seed"]).itertuples()
    ])  # fmt: skip
    episodes = int(summary["episodes"].iloc[0])
    note = (
        f"\nLast checkpoint tested on {episodes} fixed episodes per run; success commanded: over the episodes in which "
        f"the decision module issued its command (their number in brackets); machine: {platform.machine()}, "
        f"{platform.python_implementation()} {platform.python_version()}. Written by "
        "`python -m sb3_quadq.experiments.results`.\n"
    )
    return markdown(table) + "\n" + note


def ending_shares(episodes: pd.DataFrame, by: str) -> pd.DataFrame:
    """
    How episodes ended: the share (0-1) of each ``termination_reason`` per group of ``by``, groups in first-seen order;
    columns ``success`` and ``collision`` first (where they occurred), then the other reasons alphabetically.
    """
    shares = pd.crosstab(episodes[by], episodes["termination_reason"], normalize="index")
    shares = shares.reindex(pd.unique(episodes[by]), fill_value=0.0)
    first = [reason for reason in ("success", "collision") if reason in shares]
    return shares[first + sorted(set(shares.columns) - set(first))]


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
    parser = argparse.ArgumentParser(prog="python -m sb3_quadq.experiments.results", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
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

"""Where each entry's last-checkpoint test episodes fail on RampMerge-v1, by where the target gap starts.

    python docs/results/merge_100k/gap_position.py [--algos quadq-fast sac-gamma-0.99 ...] [--study FOLDER]

Each test scenario i is ``reset(seed=1_000_000 + i)`` (the seed column of ``checkpoint_metrics.csv``). At reset the
gap-selection module has picked its gap, so the scenario's first control error says where the target slot starts:
Δx, the slot's position ahead of the ego [m], and Δv, its speed minus the ego's [m/s]. This bins the scenarios by
Δx and prints, per entry, the success and ``merge_failed`` shares of its last-checkpoint episodes (all seeds) in
each bin. It reads only the committed run folders and the env (no model).
"""

import argparse
from pathlib import Path

import gymnasium as gym
import pandas as pd

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq.envs.ramp_merge import POSITION_SCALE

BINS = [-100, -25, 0, 25, 50, 150]  # [m]


def last_checkpoint_episodes(study: Path, algo: str) -> pd.DataFrame:
    """The last checkpoint's episode rows of every seed of ``algo`` on RampMerge-v1."""
    frames = []
    for path in sorted((study / "runs" / algo / "RampMerge-v1").glob("seed*/**/checkpoint_metrics.csv")):
        rows = pd.read_csv(path)
        frames.append(rows[rows.checkpoint == rows.checkpoint.max()].assign(algo=algo))
    if not frames:
        raise SystemExit(f"no RampMerge-v1 runs of {algo} in {study / 'runs'}")
    return pd.concat(frames)


def slot_at_reset(seeds: pd.Series) -> pd.DataFrame:
    """Δx [m] and Δv [m/s] of the target slot at reset, per episode index."""
    env = gym.make("RampMerge-v1").unwrapped
    rows = []
    for episode, seed in seeds.items():
        env.reset(seed=int(seed))
        error, _ = env.control_error()
        rows.append({"episode": episode, "dx": error[0] * POSITION_SCALE, "dv": error[1]})
    return pd.DataFrame(rows).set_index("episode")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--study", type=Path, default=Path(__file__).parent)
    parser.add_argument("--algos", nargs="+", default=["quadq-fast", "sac-gamma-0.99", "td3-gamma-0.99"])
    args = parser.parse_args()
    episodes = pd.concat([last_checkpoint_episodes(args.study, algo) for algo in args.algos])
    episodes = episodes.join(slot_at_reset(episodes.groupby("episode").seed.first()), on="episode")
    episodes["slot ahead [m]"] = pd.cut(episodes.dx, BINS)
    episodes["merge_failed"] = episodes.termination_reason == "merge_failed"
    scenarios = episodes.groupby("slot ahead [m]", observed=True).episode.nunique().rename("scenarios")
    for column, name in (("is_success", "success"), ("merge_failed", "merge_failed")):
        table = episodes.pivot_table(index="slot ahead [m]", columns="algo", values=column, aggfunc="mean", observed=True)
        print(f"\n{name} (share of the last checkpoint's episodes, all seeds)")
        print((100 * table[args.algos]).round(1).join(scenarios).to_string())
    print("\nslot at reset, over the 100 scenarios:")
    print(episodes.groupby("episode")[["dx", "dv"]].first().describe().round(1).to_string())


if __name__ == "__main__":
    main()

"""
The paper's figures for one training run: ``python -m sb3_quadq.plots LOGDIR [--env ENV_ID]``.

- ``fig4_training.png``: training loss and episode reward vs steps (paper Fig. 4);
- ``fig5_checkpoints.png``: mean test return ± one standard deviation, success and collision rate per checkpoint
  (paper Fig. 5);
- ``fig6_first_last.png``: at the first and the last checkpoint, lane-change trajectories (lateral position vs
  distance; left changes blue, right changes red) or ramp-merge acceleration profiles (paper Fig. 6).

``LOGDIR`` is a run folder of ``train.py`` (holding ``checkpoint_metrics.csv`` and ``checkpoint_traces.csv``).
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from stable_baselines3.common.monitor import load_results

from sb3_quadq.evaluation import METRICS_FILE, TRACES_FILE
from sb3_quadq.results import run_args

DPI = 120
LOSS_COLUMNS = ("train/loss", "train/critic_loss")


def training_log(log_dir: Path) -> pd.DataFrame:
    """The ``progress_from_*.csv`` files of a run (several after a resume), rows past a resumption point dropped."""
    parts = sorted(log_dir.glob("progress_from_*.csv"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    frames = []
    for i, path in enumerate(parts):
        if path.stat().st_size == 0:  # an attempt killed before its first log line
            continue
        frame = pd.read_csv(path)
        if "time/total_timesteps" not in frame or frame.empty:
            continue
        if i + 1 < len(parts):
            frame = frame[frame["time/total_timesteps"] <= int(parts[i + 1].stem.rsplit("_", 1)[1])]
        frames.append(frame)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def env_id_of(log_dir: Path) -> str | None:
    """The env id recorded by the RL Zoo in ``<run>/<env>/args.yml``."""
    env_id = run_args(log_dir).get("env")
    return None if env_id is None else str(env_id)


def plot_training(log_dir: Path, ax_loss: plt.Axes, ax_reward: plt.Axes, label: str | None = None) -> None:
    progress = training_log(log_dir)
    # QuadQ logs its TD loss as train/loss, the actor-critic baselines as train/critic_loss.
    column = next((c for c in LOSS_COLUMNS if c in progress), None)
    if column is not None:
        rows = progress.dropna(subset=[column])
        ax_loss.plot(rows["time/total_timesteps"], rows[column], label=label)
    ax_loss.set(title="Training loss (Fig. 4)", xlabel="training steps", ylabel="TD loss (Q / critic)", yscale="log")
    try:
        monitor = load_results(str(log_dir))
    except Exception:  # no monitor file: nothing to draw
        monitor = pd.DataFrame()
    if not monitor.empty:
        steps = monitor["l"].cumsum()
        whole = monitor["cut"].fillna(0) != 1 if "cut" in monitor else np.ones(len(monitor), dtype=bool)
        steps, rewards = steps[whole], monitor["r"][whole]  # episodes a resume cut short count steps, not rewards
        ax_reward.plot(steps, rewards, alpha=0.3, lw=0.8, label="episode" if label is None else None)
        window = max(1, len(rewards) // 50)
        ax_reward.plot(steps, rewards.rolling(window, min_periods=1).mean(), label=label or f"mean of {window}")
        ax_reward.legend()
    ax_reward.set(title="Training episode reward (Fig. 4)", xlabel="training steps", ylabel="episode reward")


def plot_checkpoints(metrics: pd.DataFrame, ax_return: plt.Axes, ax_rates: plt.Axes) -> None:
    per_checkpoint = metrics.groupby("timesteps")
    mean, std = per_checkpoint["return"].mean(), per_checkpoint["return"].std(ddof=0)
    ax_return.plot(mean.index, mean.values, "o-", label="mean test return")
    ax_return.fill_between(mean.index, mean - std, mean + std, alpha=0.25, label="± 1 std")
    n_episodes = int(per_checkpoint.size().iloc[0])
    ax_return.set(title=f"Test return per checkpoint, {n_episodes} episodes each (Fig. 5)", xlabel="training steps",
                  ylabel="test return")  # fmt: skip
    ax_return.legend()
    if metrics["is_success"].notna().any():
        ax_rates.plot(mean.index, 100 * per_checkpoint["is_success"].mean(), "o-", color="tab:green", label="success")
        ax_rates.plot(mean.index, 100 * per_checkpoint["crashed"].mean(), "s-", color="tab:red", label="collision")
        ax_rates.legend()
    ax_rates.set(title="Success and collision rate per checkpoint", xlabel="training steps", ylabel="% of test episodes",
                 ylim=(-2, 102))  # fmt: skip


def plot_lane_change(traces: pd.DataFrame, ax: plt.Axes, title: str) -> None:
    for _, episode in traces.groupby("episode"):
        commands = episode["command"][episode["command"] != 0]
        direction = commands.iloc[0] if len(commands) else 0
        color = {1.0: "tab:blue", -1.0: "tab:red"}.get(direction, "tab:gray")
        ax.plot(episode["ego_x"], episode["ego_lateral"], color=color, lw=1)
    for name, color in (("left change", "tab:blue"), ("right change", "tab:red"), ("ended before the command", "tab:gray")):
        ax.plot([], [], color=color, label=name)
    ax.set(title=title, xlabel="longitudinal position [m]", ylabel="lateral position [m] (left +)")
    ax.legend(loc="upper left")


def plot_ramp_merge(traces: pd.DataFrame, ax: plt.Axes, title: str, dt: float) -> None:
    for episode_id, episode in traces.groupby("episode"):
        ax.plot(episode["step"] * dt, episode["ego_long_acc"], lw=1, label=f"episode {episode_id}")
    ax.set(title=title, xlabel="time [s]", ylabel="longitudinal acceleration [m/s²]")
    ax.legend(fontsize="x-small", ncol=2)


def plot_first_last(traces: pd.DataFrame, env_id: str | None, axes: np.ndarray, dt: float = 0.1) -> bool:
    """Fig. 6 panels for the first and the last checkpoint; False when the env has no such figure."""
    lane_change = (env_id or "").startswith("LaneChange") or (traces["command"] < 0).any()
    ramp_merge = (env_id or "").startswith("RampMerge")
    if not (lane_change or ramp_merge) or traces.empty:
        return False
    checkpoints = sorted(traces["checkpoint"].unique())
    for ax, checkpoint in zip(axes, (checkpoints[0], checkpoints[-1]), strict=True):
        rows = traces[traces["checkpoint"] == checkpoint]
        title = f"{'first' if checkpoint == checkpoints[0] else 'last'} checkpoint ({int(rows['timesteps'].iloc[0])} steps)"
        if lane_change:
            plot_lane_change(rows, ax, f"Lane-change trajectories, {title}")
        else:
            plot_ramp_merge(rows, ax, f"Ramp-merge acceleration, {title}", dt)
    if lane_change:  # same scale on both panels, so smoothness can be compared
        low = min(ax.get_ylim()[0] for ax in axes)
        high = max(ax.get_ylim()[1] for ax in axes)
        for ax in axes:
            ax.set_ylim(low, high)
    return True


def write_figures(log_dir: str | Path, env_id: str | None = None) -> list[Path]:
    """Write the paper's figures for a run folder; returns the files written."""
    log_dir = Path(log_dir)
    env_id = env_id or env_id_of(log_dir)
    written = []

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    plot_training(log_dir, *axes)
    fig.suptitle(f"{env_id or log_dir.name}: training")
    fig.tight_layout()
    written.append(_save(fig, log_dir / "fig4_training.png"))

    if (log_dir / METRICS_FILE).is_file():
        metrics = pd.read_csv(log_dir / METRICS_FILE)
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
        plot_checkpoints(metrics, *axes)
        fig.suptitle(f"{env_id or log_dir.name}: checkpoint tests")
        fig.tight_layout()
        written.append(_save(fig, log_dir / "fig5_checkpoints.png"))

    if (log_dir / TRACES_FILE).is_file():
        traces = pd.read_csv(log_dir / TRACES_FILE)
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharex=True)
        if plot_first_last(traces, env_id, axes):
            fig.suptitle(f"{env_id}: first vs last checkpoint (Fig. 6)")
            fig.tight_layout()
            written.append(_save(fig, log_dir / "fig6_first_last.png"))
        else:
            plt.close(fig)
    return written


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log_dir", help="run folder of train.py")
    parser.add_argument("--env", default=None, help="env id (default: read from the run's args.yml)")
    args = parser.parse_args(argv)
    if not Path(args.log_dir).is_dir():
        parser.error(f"log_dir {args.log_dir!r} is not a folder")
    for path in write_figures(args.log_dir, args.env):
        print(path)


if __name__ == "__main__":
    main()

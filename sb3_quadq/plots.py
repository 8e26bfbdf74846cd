"""
The paper's figures for one training run: ``python -m sb3_quadq.plots LOGDIR [--env ENV_ID]``.

- ``fig4_training.png``: training loss and episode reward vs steps (paper Fig. 4);
- ``fig5_checkpoints.png``: mean test return ± one standard deviation, success and collision rate per checkpoint
  (paper Fig. 5);
- ``fig6_first_last.png``: at the first and the last checkpoint, lane-change trajectories (lateral position vs
  distance; left changes blue, right changes red) or ramp-merge acceleration profiles (paper Fig. 6); for the joint
  tasks both, the trajectory above the longitudinal acceleration, against the distance travelled.

``LOGDIR`` is a run folder of ``train.py`` (holding ``checkpoint_metrics.csv`` and ``checkpoint_traces.csv``). The
Fig. 6 drawing of each task is in :data:`FIG6`, keyed by the env class's ``TASK``. What a folder lacks (a run without
the checkpoint evaluation has no training log, so no loss) is said in the empty panel and on stderr.
"""

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from gymnasium.envs.registration import load_env_creator
from stable_baselines3.common.monitor import load_results

from sb3_quadq.run_folder import PROGRESS_GLOB, RunFolder

DPI = 120
LOSS_COLUMNS = ("train/loss", "train/critic_loss")


def no_loss_reason(log_dir: Path) -> str:
    """Why a run folder's training log has no loss to draw."""
    if not any(Path(log_dir).glob(PROGRESS_GLOB)):
        # The training log is the CSV output that the checkpoint evaluation adds to the model's logger.
        return (f"no training log ({PROGRESS_GLOB}): it is written by the\ncheckpoint evaluation, which this run did "
                "not have\n(train.py --n-checkpoints 0, or a run of rl-zoo3 itself);\nrun train.py with "
                "--n-checkpoints N to get it")  # fmt: skip
    return (f"no {' or '.join(LOSS_COLUMNS)} in {PROGRESS_GLOB}:\nno gradient step was logged (a run shorter than "
            "learning_starts,\nor an algorithm that logs its loss under another name)")  # fmt: skip


def _note(ax: plt.Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize="small", wrap=True)


def plot_training(log_dir: Path, ax_loss: plt.Axes, ax_reward: plt.Axes, label: str | None = None) -> list[str]:
    """Fig. 4's two panels; returns what could not be drawn, and why (also written in the empty panels)."""
    notes = []
    progress = RunFolder(log_dir).training_log()
    # QuadQ logs its TD loss as train/loss, the actor-critic baselines as train/critic_loss.
    column = next((c for c in LOSS_COLUMNS if c in progress and progress[c].notna().any()), None)
    if column is not None:
        # The checkpoint rows (logger.dump at a checkpoint) repeat the loss without time/total_timesteps.
        rows = progress.dropna(subset=[column, "time/total_timesteps"])
        ax_loss.plot(rows["time/total_timesteps"], rows[column], label=label)
        ax_loss.set(yscale="log")
    else:
        why = no_loss_reason(log_dir)
        notes.append(f"Training loss: {why}")
        _note(ax_loss, why)
    ax_loss.set(title="Training loss (Fig. 4)", xlabel="training steps", ylabel="TD loss (Q / critic)")
    try:
        monitor = load_results(str(log_dir))
    except Exception:  # no monitor file: nothing to draw
        monitor = pd.DataFrame()
    if monitor.empty:
        why = "no training episode in *.monitor.csv"
        notes.append(f"Training episode reward: {why}")
        _note(ax_reward, why)
    else:
        steps = monitor["l"].cumsum()
        whole = monitor["cut"].fillna(0) != 1 if "cut" in monitor else np.ones(len(monitor), dtype=bool)
        steps, rewards = steps[whole], monitor["r"][whole]  # episodes a resume cut short count steps, not rewards
        ax_reward.plot(steps, rewards, alpha=0.3, lw=0.8, label="episode" if label is None else None)
        window = max(1, len(rewards) // 50)
        ax_reward.plot(steps, rewards.rolling(window, min_periods=1).mean(), label=label or f"mean of {window}")
        ax_reward.legend()
    ax_reward.set(title="Training episode reward (Fig. 4)", xlabel="training steps", ylabel="episode reward")
    return notes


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
    else:
        _note(ax_rates, "no success or collision to draw:\nthe env's info has no is_success / crashed")
    ax_rates.set(title="Success and collision rate per checkpoint", xlabel="training steps", ylabel="% of test episodes",
                 ylim=(-2, 102))  # fmt: skip


def plot_lane_change(traces: pd.DataFrame, ax: plt.Axes, title: str) -> None:
    colors = _episode_colors(traces, by_command=True)
    for episode_id, episode in traces.groupby("episode"):
        ax.plot(episode["ego_x"], episode["ego_lateral"], color=colors[episode_id], lw=1)
    for name, color in (("left change", "tab:blue"), ("right change", "tab:red"), ("ended before the command", "tab:gray")):
        ax.plot([], [], color=color, label=name)
    ax.set(title=title, xlabel="longitudinal position [m]", ylabel="lateral position [m] (left +)")
    ax.legend(loc="upper left")


def plot_ramp_merge(traces: pd.DataFrame, ax: plt.Axes, title: str) -> None:
    # Trace files from before the time column: against the step.
    x, xlabel = ("time", "time [s]") if "time" in traces else ("step", "step")
    for episode_id, episode in traces.groupby("episode"):
        ax.plot(episode[x], episode["ego_long_acc"], lw=1, label=f"episode {episode_id}")
    ax.set(title=title, xlabel=xlabel, ylabel="longitudinal acceleration [m/s²]")
    ax.legend(fontsize="x-small", ncol=2)


def _episode_colors(traces: pd.DataFrame, by_command: bool) -> dict:
    """Each episode's colour: by the lane-change direction, or one colour per episode."""
    if not by_command:
        return {episode: f"C{k % 10}" for k, episode in enumerate(traces["episode"].unique())}
    colors = {}
    for episode_id, episode in traces.groupby("episode"):
        commands = episode["command"][episode["command"] != 0]
        colors[episode_id] = {1.0: "tab:blue", -1.0: "tab:red"}.get(commands.iloc[0] if len(commands) else 0, "tab:gray")
    return colors


def _plot_joint(traces: pd.DataFrame, ax: plt.Axes, title: str, lane_change: bool) -> None:
    """Both directions of a joint task on one panel: the trajectory, and below it the longitudinal acceleration."""
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    colors = _episode_colors(traces, by_command=lane_change)
    below = make_axes_locatable(ax).append_axes("bottom", size="80%", pad=0.35, sharex=ax)
    for episode_id, episode in traces.groupby("episode"):
        ax.plot(episode["ego_x"], episode["ego_lateral"], color=colors[episode_id], lw=1, label=f"episode {episode_id}")
        below.plot(episode["ego_x"], episode["ego_long_acc"], color=colors[episode_id], lw=1)
    if lane_change:
        for name, color in (("left change", "tab:blue"), ("right change", "tab:red"), ("no command", "tab:gray")):
            ax.plot([], [], color=color, label=name)
        handles = ax.lines[-3:]
        ax.legend(handles=handles, loc="upper left", fontsize="x-small")
    else:
        ax.legend(fontsize="x-small", ncol=2)
    ax.set(title=title, ylabel="lateral position [m] (left +)")
    ax.tick_params(labelbottom=False)
    below.set(xlabel="longitudinal position [m]", ylabel="long. acceleration [m/s²]")


def plot_lane_change_joint(traces: pd.DataFrame, ax: plt.Axes, title: str) -> None:
    _plot_joint(traces, ax, title, lane_change=True)


def plot_ramp_merge_joint(traces: pd.DataFrame, ax: plt.Axes, title: str) -> None:
    _plot_joint(traces, ax, title, lane_change=False)


@dataclass(frozen=True)
class TaskFigure:
    """The paper's Fig. 6 for one task: how a checkpoint's test episodes are drawn on one panel.

    :param draw: ``draw(traces, ax, title)``
    :param what: what the panels show
    :param same_scale: give every panel the same y range (trajectories compared for smoothness)
    :param one_legend: every panel shows the same episodes: a legend on the first only
    :param height: height of a panel [in] (the joint tasks' panels hold two plots)
    """

    draw: Callable[[pd.DataFrame, plt.Axes, str], None]
    what: str
    same_scale: bool
    one_legend: bool
    height: float = 4.2


FIG6 = {
    "lane_change": TaskFigure(plot_lane_change, "lane-change trajectories", same_scale=True, one_legend=False),
    "ramp_merge": TaskFigure(plot_ramp_merge, "ramp-merge acceleration profiles", same_scale=False, one_legend=True),
    "lane_change_joint": TaskFigure(
        plot_lane_change_joint, "lane changes and accelerations", same_scale=True, one_legend=False, height=7.0
    ),
    "ramp_merge_joint": TaskFigure(
        plot_ramp_merge_joint, "merges and accelerations", same_scale=False, one_legend=True, height=7.0
    ),
}


def task_figure(env_id: str | None) -> TaskFigure | None:
    """The Fig. 6 drawing of an env id (from its env class's ``TASK``); ``None`` for envs without one."""
    try:
        entry_point = gym.spec(env_id).entry_point if env_id else None
    except gym.error.Error:  # not registered in this process
        return None
    env_class = load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point
    return FIG6.get(getattr(env_class, "TASK", None))


def plot_first_last(traces: pd.DataFrame, env_id: str | None, axes: np.ndarray) -> bool:
    """Fig. 6 panels for the first and the last checkpoint; False when the env has no such figure."""
    figure = task_figure(env_id)
    if figure is None or traces.empty:
        return False
    checkpoints = sorted(traces["checkpoint"].unique())
    for ax, checkpoint in zip(axes, (checkpoints[0], checkpoints[-1]), strict=True):
        rows = traces[traces["checkpoint"] == checkpoint]
        which = "first" if checkpoint == checkpoints[0] else "last"
        figure.draw(rows, ax, f"{figure.what.capitalize()}, {which} checkpoint ({int(rows['timesteps'].iloc[0])} steps)")
    if figure.same_scale:
        low = min(ax.get_ylim()[0] for ax in axes)
        high = max(ax.get_ylim()[1] for ax in axes)
        for ax in axes:
            ax.set_ylim(low, high)
    return True


def write_figures(log_dir: str | Path, env_id: str | None = None, notes: list[str] | None = None) -> list[Path]:
    """Write the paper's figures for a run folder; returns the files written.

    :param notes: if given, gets what could not be drawn, and why (the empty panels say it too)
    """
    log_dir = Path(log_dir)
    run = RunFolder(log_dir)
    env_id = env_id or run.args.get("env")
    written = []

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    training_notes = plot_training(log_dir, *axes)
    if notes is not None:
        notes += [f"fig4_training.png: {note}" for note in training_notes]
    fig.suptitle(f"{env_id or log_dir.name}: training")
    fig.tight_layout()
    written.append(_save(fig, log_dir / "fig4_training.png"))

    metrics = run.episodes()
    if not metrics.empty:
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
        plot_checkpoints(metrics, *axes)
        fig.suptitle(f"{env_id or log_dir.name}: checkpoint tests")
        fig.tight_layout()
        written.append(_save(fig, log_dir / "fig5_checkpoints.png"))
    elif notes is not None:
        notes.append("fig5_checkpoints.png not written: no completed checkpoint (train.py --n-checkpoints N)")

    traces = run.traces()
    if not traces.empty:
        figure = task_figure(env_id)
        fig, axes = plt.subplots(1, 2, figsize=(12, figure.height if figure else 4.2), sharex=True)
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
    notes: list[str] = []
    for path in write_figures(args.log_dir, args.env, notes):
        print(path)
    for note in notes:
        print(note.replace("\n", " "), file=sys.stderr)


if __name__ == "__main__":
    main()

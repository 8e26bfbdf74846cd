"""rl-zoo3's own tools on a train.py run folder (sb3-quadq enjoy, record-video, record-training, plot-train, ...), the
zoo's names of the checkpoints (rl_model_<steps>_steps.zip, best_model.zip) and is_success in the monitor files."""

import json
import os
import subprocess
import sys
from pathlib import Path

import imageio_ffmpeg
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from stable_baselines3.common.monitor import load_results

from sb3_quadq import cli, zoo, zoo_tools
from sb3_quadq.envs import METRIC_KEYS
from sb3_quadq.evaluation import link_zoo_models
from sb3_quadq.run_folder import RunFolder

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "LaneChange-v0"
TOOLS = ("enjoy", "record-video", "record-training", "plot-train", "all-plots", "plot-from-file")
CLI = [sys.executable, "-c", "from sb3_quadq.cli import main; main()"]


def tool_env() -> dict[str, str]:
    # This checkout's package in every subprocess, headless drawing.
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg"}


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    """A tiny train.py run: 600 steps of QuadQ on the lane change, 3 checkpoints of 2 test episodes (about 10 s)."""
    folder = tmp_path_factory.mktemp("logs")
    result = subprocess.run([sys.executable, str(ROOT / "train.py"), "--algo", "quadq", "--env", ENV_ID, "-n", "600", "-f",
                             str(folder), "--seed", "0", "-params", "learning_starts:100", "--n-checkpoints", "3",
                             "--checkpoint-episodes", "2", "--checkpoint-envs", "2"],
                            capture_output=True, text=True, timeout=300, env=tool_env(), cwd=folder)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    return folder


def run_dir(logs: Path) -> Path:
    return logs / "quadq" / f"{ENV_ID}_1"


def test_cli_lists_the_zoo_tools(capsys):
    for verb in TOOLS:
        target = cli.COMMANDS[verb][0]
        module, _, function = target.partition(":")
        assert module == "sb3_quadq.zoo_tools" and callable(getattr(zoo_tools, function)), verb
        assert zoo_tools.MAINS[verb] is getattr(zoo_tools, function)
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert all(verb in out for verb in TOOLS), out
    with pytest.raises(ValueError, match="name: unknown RL Zoo tool 'enjoi'"):
        zoo_tools.run_zoo_tool("enjoi", [])


def test_monitor_files_record_success_and_metrics(logs):
    monitor = load_results(str(run_dir(logs)))
    assert len(monitor) >= 3
    for column in zoo.MONITOR_KEYS:
        assert column in monitor, column
    assert set(monitor["is_success"]) <= {True, False} and monitor["is_success"].notna().all()
    assert set(monitor["crashed"]) <= {True, False}
    assert monitor["rms_jerk"].notna().all() and (monitor["min_gap"] > 0).all()
    assert set(METRIC_KEYS) <= set(monitor)


def test_monitor_kwargs_default_only_for_our_envs():
    assert zoo.monitor_kwargs_for(ENV_ID, {}) == {"info_keywords": zoo.MONITOR_KEYS}
    assert zoo.monitor_kwargs_for("RampMerge-v1", {"override_existing": False}) == {
        "override_existing": False, "info_keywords": zoo.MONITOR_KEYS}  # fmt: skip
    assert zoo.monitor_kwargs_for(ENV_ID, {"info_keywords": ("is_success",)}) == {"info_keywords": ("is_success",)}
    assert zoo.monitor_kwargs_for("Pendulum-v1", {}) == {}  # it has no is_success: Monitor would raise KeyError


def test_checkpoints_have_the_zoos_names(logs):
    run = RunFolder(run_dir(logs))
    models = run.checkpoint_models()
    assert sorted(models) == [1, 2, 3]
    assert run.zoo_checkpoint_steps() == [200, 400, 600]
    for index, steps in zip((1, 2, 3), (200, 400, 600), strict=True):
        assert os.path.samefile(run.path / f"rl_model_{steps}_steps.zip", models[index])
    means = {k: rows["return"].mean() for k, rows in run.checkpoints().items()}
    best = run.best_checkpoint()
    assert means[best] == max(means.values())
    assert os.path.samefile(run.path / "best_model.zip", models[best])


LOADS = [([], f"{ENV_ID}.zip"), (["--load-best"], "best_model.zip"), (["--load-last-checkpoint"], "rl_model_600_steps.zip"),
         (["--load-checkpoint", "400"], "rl_model_400_steps.zip")]  # fmt: skip


@pytest.mark.parametrize(("flags", "expected"), LOADS, ids=["final", "best", "last-checkpoint", "checkpoint-400"])
def test_enjoy_loads_the_file_the_flag_names(logs, capsys, flags, expected):
    zoo_tools.enjoy(["--algo", "quadq", "--env", ENV_ID, "-f", str(logs), "-n", "5", "--no-render", *flags])
    assert f"Loading {run_dir(logs) / expected}\n" in capsys.readouterr().out


def test_enjoy_without_the_model_says_what_there_is(logs, tmp_path):
    with pytest.raises(SystemExit, match=r"rl_model_401_steps.zip; .* has: the final model LaneChange-v0.zip .*"
                                         r"best_model.zip \(--load-best\), checkpoints at steps 200, 400, 600"):  # fmt: skip
        zoo_tools.enjoy(["--algo", "quadq", "--env", ENV_ID, "-f", str(logs), "--no-render", "--load-checkpoint", "401"])
    with pytest.raises(SystemExit, match=r"there is no run folder .*RampMerge-v1_N: pass -f"):
        zoo_tools.enjoy(["--algo", "quadq", "--env", "RampMerge-v1", "-f", str(logs), "--no-render"])


def test_enjoy_command_runs_an_episode(logs):
    """The real command, as a user types it: quadq accepted, a whole episode run with the best model."""
    result = subprocess.run([*CLI, "enjoy", "--algo", "quadq", "--env", ENV_ID, "-f", str(logs), "-n", "400",
                             "--no-render", "--load-best"], capture_output=True, text=True, timeout=300,
                            env=tool_env())  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert "best_model.zip" in result.stdout and "Episode Reward:" in result.stdout, result.stdout[-2000:]


def test_record_video_of_20_steps(logs, tmp_path):
    result = subprocess.run([*CLI, "record-video", "--algo", "quadq", "--env", ENV_ID, "-f", str(logs), "-n", "20",
                             "--load-best", "-o", str(tmp_path)], capture_output=True, text=True, timeout=300,
                            env=tool_env())  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    videos = list(tmp_path.glob("*.mp4"))
    assert [v.name for v in videos] == [f"best-model-quadq-{ENV_ID}-step-0-to-step-20.mp4"]
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(videos[0]))
    assert frames == 21  # SB3's VecVideoRecorder: the frame after reset, then one per step
    reader = imageio_ffmpeg.read_frames(str(videos[0]))
    meta = next(reader)
    frame = np.frombuffer(next(reader), dtype=np.uint8).reshape(meta["size"][1], meta["size"][0], 3)
    reader.close()
    assert frame.std() > 10  # the road and the vehicles, not a blank image


def test_plot_train_success_has_data(logs, tmp_path):
    output = tmp_path / "success.png"
    zoo_tools.plot_train(["--algo", "quadq", "--env", ENV_ID, "-f", str(logs), "-y", "success", "-w", "2", "-o", str(output)])
    try:
        figure = plt.figure("Training Success Rate")
        lines = figure.axes[0].get_lines()
        assert len(lines) == 1 and lines[0].get_label() == f"{ENV_ID}_1"
        y = lines[0].get_ydata()
        assert len(y) >= 2 and np.isfinite(y).all() and ((y >= 0) & (y <= 1)).all()
    finally:
        plt.close("all")
    assert output.stat().st_size > 10_000
    with pytest.raises(SystemExit, match=r"--output .*its folder does not exist"):
        zoo_tools.plot_train(["--algo", "quadq", "--env", ENV_ID, "-f", str(logs), "-o", str(tmp_path / "no" / "x.png")])


def test_all_plots_success_key(logs, tmp_path, capsys):
    zoo_tools.all_plots(["-a", "quadq", "-e", ENV_ID, "-f", str(logs), "-k", "successes", "--no-display", "-o",
                         str(tmp_path / "plots")])  # fmt: skip
    plt.close("all")
    assert (tmp_path / "plots.pkl").is_file()
    assert ENV_ID in capsys.readouterr().out  # the zoo's table


@pytest.mark.slow
def test_record_training_joins_a_video_per_model(logs, tmp_path):
    """Five recordings (final, best, three checkpoints) in subprocesses, joined by ffmpeg (about 35 s)."""
    result = subprocess.run([*CLI, "record-training", "--algo", "quadq", "--env", ENV_ID, "-f", str(logs), "-n", "10",
                             "-o", "videos"], capture_output=True, text=True, timeout=600, env=tool_env(),
                            cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    names = sorted(p.name for p in (tmp_path / "videos").glob("*.mp4"))
    assert len(names) == 6 and "training.mp4" in names, names
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "videos" / "training.mp4"))
    assert frames == 50  # record_training records with --no-render: 10 frames per model


def fake_run(folder: Path, completed: int, returns: list[float]) -> None:
    """A run folder as the checkpoint evaluation leaves it: one model file and test episode per checkpoint."""
    (folder / "checkpoints").mkdir(parents=True, exist_ok=True)
    rows = []
    for index, mean in enumerate(returns, start=1):
        (folder / "checkpoints" / f"checkpoint_{index:02d}_{index * 100}_steps.zip").write_text(f"model {index}")
        rows.append({"checkpoint": index, "timesteps": index * 100, "episode": 0, "return": mean})
    pd.DataFrame(rows).to_csv(folder / "checkpoint_metrics.csv", index=False)
    (folder / "checkpoints" / "state.json").write_text(json.dumps({"completed": completed, "timesteps": completed * 100}))


def test_zoo_names_follow_the_completed_checkpoints(tmp_path):
    """A run killed after checkpoint 3's model was saved but before its state: only 1 and 2 get the zoo's names, and
    best_model.zip is the best of those, so the file the resumed run saves again is shared with no link."""
    fake_run(tmp_path, completed=2, returns=[-5.0, -3.0, -1.0])
    link_zoo_models(tmp_path)
    assert sorted(p.name for p in tmp_path.glob("rl_model_*")) == ["rl_model_100_steps.zip", "rl_model_200_steps.zip"]
    assert (tmp_path / "best_model.zip").read_text() == "model 2"
    link_zoo_models(tmp_path)  # idempotent
    assert os.path.samefile(tmp_path / "best_model.zip", tmp_path / "checkpoints" / "checkpoint_02_200_steps.zip")
    # The resumed run completes checkpoint 3 (a worse one this time) and 4; ties keep the earlier checkpoint.
    fake_run(tmp_path, completed=4, returns=[-5.0, -3.0, -4.0, -3.0])
    link_zoo_models(tmp_path)
    assert RunFolder(tmp_path).zoo_checkpoint_steps() == [100, 200, 300, 400]
    assert (tmp_path / "best_model.zip").read_text() == "model 2"
    assert (tmp_path / "rl_model_300_steps.zip").read_text() == "model 3"
    assert not list(tmp_path.glob(".*.tmp"))


def test_link_falls_back_to_a_copy(tmp_path, monkeypatch):
    fake_run(tmp_path, completed=1, returns=[-1.0])
    monkeypatch.setattr(os, "link", lambda *args: (_ for _ in ()).throw(OSError("no hard links here")))
    link_zoo_models(tmp_path)
    assert (tmp_path / "best_model.zip").read_text() == "model 1"
    assert not os.path.samefile(tmp_path / "best_model.zip", tmp_path / "checkpoints" / "checkpoint_01_100_steps.zip")


def test_resume_archive_keeps_the_info_columns(tmp_path):
    """The monitor history of a resumed run keeps is_success and the metrics; the cut episode neither succeeded nor
    crashed in the steps it ran."""
    header = {"t_start": 1000.0, "env_id": ENV_ID}
    rows = pd.DataFrame({"r": [-1.0, -2.0], "l": [10, 10], "t": [1.0, 2.0], "is_success": [True, False],
                         "crashed": [False, True], "termination_reason": ["success", "collision"],
                         "min_gap": [3.0, 0.0]})  # fmt: skip
    with open(tmp_path / "0.monitor.csv", "w") as file:
        file.write("#" + json.dumps(header) + "\n")
        rows.to_csv(file, index=False)
    state = {"timesteps": 25, "n_envs": 1, "episodes_in_progress": [{"r": -0.5, "l": 5, "time": 1003.0}]}
    zoo.archive_monitor_files(tmp_path, state)
    assert [p.name for p in tmp_path.glob("*.monitor.csv")] == ["0.from_0_until_25.monitor.csv"]
    monitor = load_results(str(tmp_path))
    assert list(monitor["l"]) == [10, 10, 5] and list(monitor["cut"]) == [0, 0, 1]
    assert list(monitor["is_success"]) == [True, False, False] and list(monitor["crashed"]) == [False, True, False]
    assert list(monitor["termination_reason"][:2]) == ["success", "collision"]
    assert monitor["min_gap"].iloc[0] == 3.0 and np.isnan(monitor["min_gap"].iloc[2])

"""Checkpoint evaluation, the paper's figures, and resuming a killed train.py run."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from stable_baselines3.common.monitor import Monitor

from sb3_quadq import QuadQ, plots
from sb3_quadq.envs import METRIC_KEYS
from sb3_quadq.envs.reference_policies import ReferencePolicy
from sb3_quadq.evaluation import CheckpointEvalCallback, checkpoint_schedule, run_test_episodes
from sb3_quadq.plots import plot_training, write_figures
from sb3_quadq.provenance import hardware
from sb3_quadq.run_folder import RunFolder, read_state

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--n-checkpoints", "2", "--checkpoint-episodes", "3", "--checkpoint-envs", "2"]


def train_cmd(*args):
    return [sys.executable, str(ROOT / "train.py"), *args]


def run_folder(log_folder: Path, algo: str, env_id: str) -> Path:
    runs = sorted((log_folder / algo).glob(f"{env_id}_*"))
    assert len(runs) == 1, runs
    return runs[0]


def test_schedule_is_even_and_ends_at_the_budget():
    assert checkpoint_schedule(1200, 12) == list(range(100, 1300, 100))
    assert checkpoint_schedule(1000, 3) == [333, 667, 1000]


def test_same_scenarios_at_every_checkpoint():
    """The scenarios depend only on the seeds: not on how many test envs run side by side, nor on the run.

    Compared exactly only where no float can differ: the scripted PD works element by element, so its actions do not
    depend on the batch; a network's do (its matrix products round differently per batch size and per CPU, e.g. with
    AVX-512), so QuadQ is compared with itself at the same batch sizes.
    """
    seeds = [7, 8, 9]
    make_env = lambda: gym.make("RampMerge-v1")  # noqa: E731
    pd = ReferencePolicy("pd", make_env())
    rows_a, traces_a = run_test_episodes(pd, make_env, seeds, n_envs=2, n_trace_episodes=1)
    rows_b, _ = run_test_episodes(pd, make_env, seeds, n_envs=3)
    assert [r["return"] for r in rows_a] == [r["return"] for r in rows_b]
    assert [r["length"] for r in rows_a] == [r["length"] for r in rows_b]
    model = QuadQ("QuadQPolicy", "RampMerge-v1", seed=0)
    rows_c, _ = run_test_episodes(model, make_env, seeds, n_envs=2)
    rows_d, _ = run_test_episodes(model, make_env, seeds, n_envs=2)
    assert [r["return"] for r in rows_c] == [r["return"] for r in rows_d]
    assert [r["seed"] for r in rows_a] == [r["seed"] for r in rows_c] == seeds
    assert {r["episode"] for r in traces_a} == {0}
    assert all(key in rows_a[0] for key in METRIC_KEYS)
    assert rows_c[0]["termination_reason"] in {"success", "collision", "merge_failed", "timeout", "missed_gap",
                                               "unsafe_merge", "forced_braking"}  # fmt: skip


def test_test_episodes_shared_between_workers_are_the_same_episodes():
    """Forked workers run every other episode with half the envs: the rows and traces of one process, in order.

    Exactly for the scripted PD (element-wise, no batch effect); a network's returns to rounding (its batches differ).
    """
    seeds = [11, 12, 13, 14, 15]
    make_env = lambda: gym.make("RampMerge-v1")  # noqa: E731
    pd = ReferencePolicy("pd", make_env())
    one = run_test_episodes(pd, make_env, seeds, n_envs=4, n_trace_episodes=3)
    two = run_test_episodes(pd, make_env, seeds, n_envs=4, n_trace_episodes=3, n_workers=2)
    assert [r["episode"] for r in two[0]] == [0, 1, 2, 3, 4] and [r["seed"] for r in two[0]] == seeds
    assert two == one
    assert {row["episode"] for row in two[1]} == {0, 1, 2}
    model = QuadQ("QuadQPolicy", "RampMerge-v1", seed=0)
    rows_one, _ = run_test_episodes(model, make_env, seeds, n_envs=4)
    rows_two, _ = run_test_episodes(model, make_env, seeds, n_envs=4, n_workers=3)
    assert [r["length"] for r in rows_one] == [r["length"] for r in rows_two]
    assert [r["termination_reason"] for r in rows_one] == [r["termination_reason"] for r in rows_two]
    # The batches' rounding grows through 100-300 closed-loop steps: up to 5e-6 relative on an AMD EPYC (no AVX-512).
    assert np.allclose([r["return"] for r in rows_one], [r["return"] for r in rows_two], rtol=1e-4)


def test_a_model_off_the_cpu_is_tested_in_this_process():
    """A forked worker cannot use the parent's CUDA context, so a model on a GPU never goes to the workers."""
    from types import SimpleNamespace

    from sb3_quadq.evaluation import _forkable

    assert _forkable(QuadQ("QuadQPolicy", "RampMerge-v1", seed=0))
    assert _forkable(ReferencePolicy("pd", gym.make("RampMerge-v1")))
    assert not _forkable(SimpleNamespace(policy=SimpleNamespace(device="cuda:0")))


def _failing_env():
    raise RuntimeError("no test env here")


def test_a_worker_error_reaches_the_training():
    pd = ReferencePolicy("pd", gym.make("RampMerge-v1"))
    with pytest.raises(RuntimeError, match="no test env here"):
        run_test_episodes(pd, _failing_env, [1, 2], n_workers=2)


def test_callback_outputs(tmp_path):
    model = QuadQ("QuadQPolicy", "LaneChange-v0", seed=0, learning_starts=50)
    callback = CheckpointEvalCallback(lambda: gym.make("LaneChange-v0"), tmp_path, n_checkpoints=3, n_eval_episodes=4,
                                      n_eval_envs=2, n_trace_episodes=2, verbose=0)  # fmt: skip
    model.learn(300, callback=callback)
    checkpoints = sorted(p.name for p in (tmp_path / "checkpoints").glob("checkpoint_*.zip"))
    assert checkpoints == ["checkpoint_01_100_steps.zip", "checkpoint_02_200_steps.zip", "checkpoint_03_300_steps.zip"]
    assert [p.name for p in (tmp_path / "checkpoints").glob("replay_buffer_*.pkl")] == ["replay_buffer_03.pkl"]
    evaluations = np.load(tmp_path / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [100, 200, 300]
    assert evaluations["results"].shape == evaluations["ep_lengths"].shape == evaluations["successes"].shape == (3, 4)
    metrics = pd.read_csv(tmp_path / "checkpoint_metrics.csv")
    assert len(metrics) == 12
    assert set(metrics["checkpoint"]) == {1, 2, 3}
    assert metrics.groupby("checkpoint")["seed"].apply(list).map(tuple).nunique() == 1  # same scenarios each time
    clock = metrics.groupby("checkpoint")["train_seconds"].agg(["min", "max"])
    assert (clock["min"] == clock["max"]).all() and (clock["min"] > 0).all() and clock["min"].is_monotonic_increasing
    for column in ("return", "is_success", "crashed", *METRIC_KEYS):
        assert column in metrics
    traces = pd.read_csv(tmp_path / "checkpoint_traces.csv")
    assert set(traces["episode"]) == {0, 1} and set(traces["checkpoint"]) == {1, 2, 3}
    assert read_state(tmp_path)["completed"] == 3
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert 0 < timing["eval_share"] < 1


def test_callback_refuses_other_settings(tmp_path):
    model = QuadQ("QuadQPolicy", "Pendulum-v1", seed=0, learning_starts=50)
    model.learn(100, callback=CheckpointEvalCallback(lambda: gym.make("Pendulum-v1"), tmp_path, 1, 1, verbose=0))
    with pytest.raises(ValueError, match="n_eval_episodes=1, this run has n_eval_episodes=2"):
        model.learn(100, callback=CheckpointEvalCallback(lambda: gym.make("Pendulum-v1"), tmp_path, 1, 2, verbose=0))


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["quadq", "td3"])
@pytest.mark.parametrize("env_id", ["RampMerge-v1", "LaneChange-v0"])
def test_train_py_writes_the_run_files(tmp_path, algo, env_id):
    result = subprocess.run(train_cmd("--algo", algo, "--env", env_id, "-n", "400", "-f", str(tmp_path), "--seed", "0",
                                      "-params", "learning_starts:100", *TINY),
                            capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    folder = run_folder(tmp_path, algo, env_id)
    assert len(list((folder / "checkpoints").glob("checkpoint_*_steps.zip"))) == 2
    evaluations = np.load(folder / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [200, 400] and evaluations["results"].shape == (2, 3)
    assert len(pd.read_csv(folder / "checkpoint_metrics.csv")) == 6
    for figure in ("fig4_training.png", "fig5_checkpoints.png", "fig6_first_last.png"):
        assert (folder / figure).stat().st_size > 10_000, figure
    progress = pd.read_csv(folder / "progress_from_0.csv")
    assert "train/loss" in progress or "train/critic_loss" in progress
    # rl_zoo3's own plotting reads evaluations.npz as one of its own
    result = subprocess.run([sys.executable, "-m", "rl_zoo3.plots.all_plots", "-a", algo, "-e", env_id, "-f", str(tmp_path),
                             "--no-display", "-o", str(tmp_path / "zoo_plots")], capture_output=True, text=True,
                            env={**os.environ, "MPLBACKEND": "Agg"}, timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert (tmp_path / "zoo_plots.pkl").is_file()


@pytest.mark.slow
def test_train_py_resumes_a_killed_run(tmp_path):
    args = ["--algo", "quadq", "--env", "RampMerge-v1", "-n", "1500", "-f", str(tmp_path), "--seed", "0",
            "-params", "learning_starts:100", "--n-checkpoints", "3", "--checkpoint-episodes", "2"]  # fmt: skip
    process = subprocess.Popen(train_cmd(*args), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    folder = None
    while time.time() < deadline:
        runs = list((tmp_path / "quadq").glob("RampMerge-v1_*")) if (tmp_path / "quadq").is_dir() else []
        if runs and (read_state(runs[0]) or {}).get("completed") == 1:
            folder = runs[0]
            break
        time.sleep(0.05)
    assert folder is not None, "no first checkpoint"
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert read_state(folder)["completed"] < 3

    result = subprocess.run(train_cmd(*args, "--resume", str(folder)), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Resuming" in result.stdout and "Loading the checkpoint's replay buffer" in result.stdout
    state = read_state(folder)
    assert state["completed"] == 3 and state["timesteps"] == 1500
    assert list(np.load(folder / "evaluations.npz")["timesteps"]) == [500, 1000, 1500]
    metrics = pd.read_csv(folder / "checkpoint_metrics.csv")
    assert list(metrics["checkpoint"]) == [1, 1, 2, 2, 3, 3]
    assert list(tmp_path.joinpath("quadq").glob("RampMerge-v1_*")) == [folder], "resumed in the same folder"
    assert len(list(folder.glob("*.monitor.csv"))) == 2  # the archived part and the resumed part
    first, resumed = RunFolder(folder).attempts  # provenance.json: one line per attempt, with its command
    assert "--resume" not in first["command"] and resumed["command"].endswith(f"--resume {folder}")
    assert first["started"] < resumed["started"] and first["hardware"] == resumed["hardware"] == hardware()
    # The RL Zoo's names: every checkpoint of both attempts, and the best of all three (enjoy --load-best).
    models = sorted((folder / "checkpoints").glob("checkpoint_*_steps.zip"))
    for steps, model in zip((500, 1000, 1500), models, strict=True):
        assert os.path.samefile(folder / f"rl_model_{steps}_steps.zip", model)
    best = metrics.groupby("checkpoint")["return"].mean().idxmax()
    assert os.path.samefile(folder / "best_model.zip", models[best - 1])


@pytest.mark.slow
def test_resume_restores_vecnormalize(tmp_path):
    """A run with normalize: the checkpoint's VecNormalize statistics come back on resume."""
    args = ["--algo", "quadq", "--env", "RampMerge-v1", "-n", "400", "-f", str(tmp_path), "--seed", "0",
            "-params", "learning_starts:100", "normalize:True", *TINY]  # fmt: skip
    result = subprocess.run(train_cmd(*args), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    folder = run_folder(tmp_path, "quadq", "RampMerge-v1")
    # As if killed after the first checkpoint: the state file is written last, so this is what a kill leaves.
    state_file = folder / "checkpoints" / "state.json"
    state = json.loads(state_file.read_text())
    assert state["vecnormalize"] == "vecnormalize_02.pkl"
    state.update(completed=1, timesteps=200, model="checkpoint_01_200_steps.zip", vecnormalize="vecnormalize_01.pkl",
                 replay_buffer=None)  # fmt: skip
    state_file.write_text(json.dumps(state))
    result = subprocess.run(train_cmd(*args, "--resume", str(folder)), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Loading saved VecNormalize stats" in result.stdout
    assert read_state(folder)["completed"] == 2


@pytest.mark.slow
def test_bad_flags(tmp_path):
    result = subprocess.run(train_cmd("--algo", "quadq", "--env", "RampMerge-v1", "--n-checkpoints", "-1"),
                            capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert result.returncode != 0 and "--n-checkpoints must be >= 0" in result.stderr
    result = subprocess.run(train_cmd("--algo", "quadq", "--env", "RampMerge-v1", "--eval-freq", "100", "-n", "10"),
                            capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert result.returncode != 0 and "--n-checkpoints 0" in result.stderr
    result = subprocess.run(train_cmd("--algo", "quadq", "--env", "RampMerge-v1", "--resume", str(tmp_path)),
                            capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert result.returncode != 0 and "no completed checkpoint" in result.stderr


@pytest.mark.slow
def test_plots_command_for_pendulum(tmp_path):
    """Other envs get Fig. 4 and 5; Fig. 6 exists only for the driving tasks."""
    model = QuadQ("QuadQPolicy", "Pendulum-v1", seed=0, learning_starts=50)
    model.learn(200, callback=CheckpointEvalCallback(lambda: gym.make("Pendulum-v1"), tmp_path, 2, 2, verbose=0))
    written = {p.name for p in write_figures(tmp_path, "Pendulum-v1")}
    assert written == {"fig4_training.png", "fig5_checkpoints.png"}
    result = subprocess.run([sys.executable, "-m", "sb3_quadq.plots", str(tmp_path / "missing")], capture_output=True,
                            text=True, env={**os.environ, "MPLBACKEND": "Agg"})  # fmt: skip
    assert result.returncode == 2 and "is not a folder" in result.stderr


def test_fig4_says_why_it_has_no_training_loss(tmp_path, capsys):
    """A run folder without the checkpoint evaluation's training log: the empty panel and the plots command say why."""
    env = Monitor(gym.make("Pendulum-v1"), str(tmp_path / "0"))  # training episodes, as the zoo's runs write them
    env.reset(seed=0)
    for _ in range(400):
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    env.close()
    notes = []
    assert {p.name for p in write_figures(tmp_path, "Pendulum-v1", notes)} == {"fig4_training.png"}
    assert any("no training log (progress_from_*.csv): it is written by the\ncheckpoint evaluation" in n for n in notes)
    assert any(n.startswith("fig5_checkpoints.png not written: no completed checkpoint") for n in notes)
    fig, axes = plt.subplots(1, 2)
    assert len(plot_training(tmp_path, *axes)) == 1
    assert "--n-checkpoints N" in axes[0].texts[0].get_text() and not axes[1].texts  # the rewards are drawn
    plt.close(fig)
    # A training log without a loss (no gradient step yet).
    pd.DataFrame({"time/total_timesteps": [100], "time/fps": [50]}).to_csv(tmp_path / "progress_from_0.csv", index=False)
    fig, axes = plt.subplots(1, 2)
    assert plot_training(tmp_path, *axes)[0].startswith("Training loss: no train/loss or train/critic_loss in progress_")
    plt.close(fig)
    plots.main([str(tmp_path)])
    captured = capsys.readouterr()
    assert str(tmp_path / "fig4_training.png") in captured.out
    assert "fig4_training.png: Training loss: no train/loss or train/critic_loss" in captured.err
    # A checkpoint's logger.dump repeats the loss without time/total_timesteps: one unbroken line, not segments.
    pd.DataFrame({"time/total_timesteps": [100, np.nan, 200], "train/loss": [1.0, 0.5, 0.25]}).to_csv(
        tmp_path / "progress_from_0.csv", index=False
    )
    fig, axes = plt.subplots(1, 2)
    assert plot_training(tmp_path, *axes) == []
    assert list(axes[0].lines[0].get_xdata()) == [100, 200]
    plt.close(fig)


def test_fig5_says_when_the_env_has_no_success():
    metrics = pd.DataFrame({"timesteps": [100, 100, 200, 200], "return": [-3.0, -1.0, -2.0, 0.0],
                            "is_success": np.nan, "crashed": np.nan})  # fmt: skip
    fig, axes = plt.subplots(1, 2)
    plots.plot_checkpoints(metrics, *axes)
    assert not axes[1].lines and "no is_success / crashed" in axes[1].texts[0].get_text()
    plt.close(fig)


@pytest.mark.slow
def test_results_table_replaces_the_readme_block(tmp_path):
    from sb3_quadq.experiments.results import BEGIN, END, main

    log_folder = tmp_path / "logs"
    result = subprocess.run(train_cmd("--algo", "quadq", "--env", "RampMerge-v1", "-n", "200", "-f", str(log_folder),
                                      "--seed", "3", *TINY), capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n{BEGIN}\nold\n{END}\nafter\n")
    main([str(log_folder), "--readme", str(readme)])
    text = readme.read_text()
    assert "old" not in text and text.endswith(f"{END}\nafter\n")
    row = next(line for line in text.splitlines() if line.startswith("| quadq |"))
    assert "| quadq.yml | RampMerge-v1 | 3 | 2/2 | 200 |" in row
    # A named block is replaced alone.
    readme.write_text(f"{BEGIN}\nkeep\n{END}\n<!-- results:old:begin -->\nstale\n<!-- results:old:end -->\n")
    main([str(log_folder), "--readme", str(readme), "--block", "old"])
    text = readme.read_text()
    assert "keep" in text and "stale" not in text and "| quadq.yml | RampMerge-v1 | 3 | 2/2 | 200 |" in text


class ZeroModel:
    """The do-nothing policy, in the interface ``run_test_episodes`` uses."""

    def get_vec_normalize_env(self):
        return None

    def predict(self, obs, deterministic=True):
        return np.zeros((len(obs["observation"]), 1), dtype=np.float32), None


def test_evaluation_rows_say_whether_the_episode_was_commanded(tmp_path):
    # Scenario 12 of the evaluation seeds gets no lane-change command (the zero action then succeeds), scenario 0 does.
    seeds = [1_000_012, 1_000_000]
    rows, _ = run_test_episodes(ZeroModel(), lambda: gym.make("LaneChange-v0"), seeds, n_envs=2)
    assert [r["commanded"] for r in rows] == [0.0, 1.0]
    assert [r["is_success"] for r in rows] == [1.0, 0.0]
    assert rows[0]["command"] == 0.0 and rows[1]["command"] in (1.0, -1.0)  # no side; left or right
    from sb3_quadq.evaluation import EPISODE_COLUMNS, commanded_success

    assert "commanded" in EPISODE_COLUMNS and "command" in EPISODE_COLUMNS
    assert commanded_success([r["is_success"] for r in rows], [r["commanded"] for r in rows]) == (0.0, 1)
    assert np.isnan(commanded_success([1.0, 0.0], [np.nan, np.nan])[0])  # unknown (older runs, other envs)
    rows, _ = run_test_episodes(ZeroModel(), lambda: gym.make("RampMerge-v1"), [7], n_envs=1)
    assert rows[0]["commanded"] == 1.0  # the merge is always asked for
    assert rows[0]["command"] in (0.0, 1.0)  # its command is a flag (1 once given), not a side


def fake_run(log_folder: Path, env_id: str, seed: int, success: list[float], commanded: list[float] | None) -> Path:
    """A train.py run folder with one completed checkpoint; ``commanded=None``: written before that column existed."""
    folder = log_folder / "quadq" / f"{env_id}_{seed + 1}"
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "checkpoints" / "state.json").write_text(json.dumps({"completed": 1, "n_checkpoints": 1, "timesteps": 100}))
    frame = pd.DataFrame({"checkpoint": 1, "timesteps": 100, "episode": range(len(success)), "return": -1.0,
                          "is_success": success, "crashed": 0.0})  # fmt: skip
    if commanded is not None:
        frame["commanded"] = commanded
    frame.to_csv(folder / "checkpoint_metrics.csv", index=False)
    return folder


def test_results_table_shows_success_over_commanded_episodes(tmp_path):
    from sb3_quadq.experiments.results import markdown_table, summarise

    fake_run(tmp_path, "LaneChange-v0", 0, [1.0, 1.0, 0.0, 1.0], [0.0, 1.0, 1.0, 1.0])
    fake_run(tmp_path, "LaneChange-v0", 1, [1.0, 1.0], None)  # an old run folder
    table = markdown_table(summarise(tmp_path))
    assert "| success (last) | success commanded (last) | collisions (last) |" in table
    lines = [line for line in table.splitlines() if line.startswith("| quadq |")]
    assert len(lines) == 2
    assert sum("| 75 % | 67 % (3) | 0 % |" in line for line in lines) == 1
    assert sum("| 100 % | – | 0 % |" in line for line in lines) == 1  # the old run: unknown, not 100 %

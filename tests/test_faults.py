"""Faults users hit (issue 11): runs killed and resumed lose nothing and change nothing.

Each test names the item of issue 11 it covers. The runs are train.py processes killed with SIGKILL right after a
checkpoint's state file appears, as a crash or a lost machine would.
"""

import itertools
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from stable_baselines3.common.monitor import load_results

from sb3_quadq import QuadQ
from sb3_quadq.run_folder import read_state

pytestmark = pytest.mark.slow  # every test runs train.py or compare end to end

ROOT = Path(__file__).resolve().parents[1]
N_STEPS = 900
ARGS = ["--algo", "quadq", "--env", "RampMerge-v1", "-n", str(N_STEPS), "--seed", "0", "-params", "learning_starts:100",
        "--n-checkpoints", "3", "--checkpoint-episodes", "2", "--checkpoint-envs", "2"]  # fmt: skip


def train(log_folder: Path, *extra: str, timeout: float = 600) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "train.py"), *ARGS, "-f", str(log_folder), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def train_until_checkpoint(log_folder: Path, checkpoint: int, *extra: str) -> Path:
    """Start train.py and SIGKILL it as soon as ``checkpoint`` is complete; the run folder."""
    cmd = [sys.executable, str(ROOT / "train.py"), *ARGS, "-f", str(log_folder), *extra]
    process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    try:
        while time.time() < deadline:
            runs = sorted((log_folder / "quadq").glob("RampMerge-v1_*")) if (log_folder / "quadq").is_dir() else []
            if runs and (read_state(runs[0]) or {}).get("completed", 0) >= checkpoint:
                return runs[0]
            if process.poll() is not None:
                raise AssertionError(f"train.py ended (exit {process.returncode}) before checkpoint {checkpoint}")
            time.sleep(0.02)
        raise AssertionError(f"no checkpoint {checkpoint} within 300 s")
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()


def monitor_steps(folder: Path) -> list[tuple[str, int]]:
    return sorted((p.name, int(pd.read_csv(p, skiprows=1)["l"].sum())) for p in folder.glob("*.monitor.csv"))


def test_item1_episode_history_covers_every_step_once_after_any_number_of_resumes(tmp_path):
    folder = train_until_checkpoint(tmp_path, 1)
    # A rejected resume (other checkpoint settings), then the right one, killed again after checkpoint 2.
    rejected = train(tmp_path, "--resume", str(folder), "--n-checkpoints", "4")
    assert rejected.returncode != 0 and "n_checkpoints=3" in rejected.stderr
    cmd = [sys.executable, str(ROOT / "train.py"), *ARGS, "-f", str(tmp_path), "--resume", str(folder)]
    process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while (read_state(folder) or {}).get("completed", 0) < 2 and process.poll() is None:
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert read_state(folder)["completed"] == 2
    for _ in range(2):  # resumed twice from the same checkpoint: the second finds nothing left to do
        result = train(tmp_path, "--resume", str(folder))
        assert result.returncode == 0, result.stderr[-3000:]
    assert read_state(folder)["completed"] == 3
    files = monitor_steps(folder)
    assert sum(steps for _, steps in files) == N_STEPS, files
    spans = sorted(tuple(int(x) for x in re.match(r"0\.from_(\d+)_until_(\d+)", name).groups())
                   for name, _ in files if "until" in name)  # fmt: skip
    assert spans[:2] == [(0, 300), (300, 600)] and all(a[1] == b[0] for a, b in itertools.pairwise(spans)), files
    archived_steps = [steps for name, steps in files if "until" in name]
    assert [end - start for start, end in spans] == archived_steps, files
    episodes = load_results(str(folder))  # what Fig. 4 and rl-zoo3's plots read
    assert int(episodes["l"].sum()) == N_STEPS
    assert set(episodes["cut"].dropna()) <= {0, 1} and (episodes["cut"] == 1).sum() <= len(spans)  # one cut a resume


def test_item2_a_run_killed_after_its_last_checkpoint_finishes_on_resume(tmp_path):
    result = train(tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    folder = next((tmp_path / "quadq").glob("RampMerge-v1_*"))
    final_model = folder / "RampMerge-v1.zip"
    final_model.unlink()  # as if killed after the last checkpoint, before the zoo saved the final model
    (folder / "fig4_training.png").unlink()
    for _ in range(2):
        result = train(tmp_path, "--resume", str(folder))
        assert result.returncode == 0, result.stderr[-3000:]
        assert final_model.is_file() and (folder / "fig4_training.png").is_file()
    assert all(p.stat().st_size > 0 for p in folder.glob("progress_from_*.csv"))
    assert sum(steps for _, steps in monitor_steps(folder)) == N_STEPS


def test_item4_a_resumed_run_has_the_transitions_and_gradient_steps_of_one_never_stopped(tmp_path):
    result = train(tmp_path / "straight")
    assert result.returncode == 0, result.stderr[-3000:]
    straight = next((tmp_path / "straight" / "quadq").glob("RampMerge-v1_*"))
    folder = train_until_checkpoint(tmp_path / "killed", 1)
    result = train(tmp_path / "killed", "--resume", str(folder))
    assert result.returncode == 0, result.stderr[-3000:]
    counts = {}
    for name, run in (("straight", straight), ("resumed", folder)):
        state = read_state(run)
        model = QuadQ.load(run / "checkpoints" / state["model"])
        model.load_replay_buffer(run / "checkpoints" / state["replay_buffer"])
        counts[name] = (model.num_timesteps, model.replay_buffer.size(), model._n_updates)
        first = QuadQ.load(next((run / "checkpoints").glob("checkpoint_01_*_steps.zip")))
        assert first.num_timesteps == 300 and first._n_updates == 300 - 100  # trained on every step after learning_starts
    assert counts["straight"] == counts["resumed"] == (N_STEPS, N_STEPS, N_STEPS - 100)


def test_item3_resume_refuses_other_settings_and_keeps_the_record(tmp_path):
    short = ["-n", "400", "--n-checkpoints", "2"]
    result = train(tmp_path, *short)
    assert result.returncode == 0, result.stderr[-3000:]
    folder = next((tmp_path / "quadq").glob("RampMerge-v1_*"))
    record = {name: (folder / "RampMerge-v1" / name).read_text() for name in ("config.yml", "args.yml")}
    for extra, named in ((["--seed", "5"], "--seed 0 -> 5"), (["-n", "800"], "-n 400 -> 800"),
                         (["-params", "learning_starts:100", "gamma:0.5"], "gamma 0.95 -> 0.5")):  # fmt: skip
        result = train(tmp_path, *short, *extra, "--resume", str(folder))
        assert result.returncode != 0 and named in result.stderr and "changes the run's settings" in result.stderr
    assert {name: (folder / "RampMerge-v1" / name).read_text() for name in record} == record
    # Without --seed the zoo would draw a random one: the resume takes the run's seed instead.
    cmd = [sys.executable, str(ROOT / "train.py"), *[a for a in ARGS if a not in ("--seed", "0")], *short, "-f",
           str(tmp_path), "--resume", str(folder)]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Seed: " in result.stdout and {name: (folder / "RampMerge-v1" / name).read_text() for name in record} == record


def test_item6_damaged_checkpoint_files_are_named_on_resume(tmp_path):
    short = ["-n", "400", "--n-checkpoints", "2"]
    result = train(tmp_path, *short)
    assert result.returncode == 0, result.stderr[-3000:]
    folder = next((tmp_path / "quadq").glob("RampMerge-v1_*"))
    state = read_state(folder)
    checkpoints = folder / "checkpoints"
    damages = {
        checkpoints / state["model"]: "checkpoint model",
        checkpoints / state["replay_buffer"]: "replay buffer",
        folder / "checkpoint_metrics.csv": "no test episodes of checkpoint(s) [1, 2]",
        checkpoints / "state.json": "not a readable checkpoint state",
    }
    for path, named in damages.items():
        original = path.read_bytes()
        path.write_bytes(original[: len(original) // 2] if path.suffix != ".csv" else original.splitlines(True)[0])
        result = train(tmp_path, *short, "--resume", str(folder))
        assert result.returncode != 0 and str(path) in result.stderr and named in result.stderr, result.stderr[-2000:]
        path.write_bytes(original)
    result = train(tmp_path, *short, "--resume", str(folder))
    assert result.returncode == 0, result.stderr[-3000:]


def test_item7_a_run_with_incomplete_test_results_is_excluded_in_words(tmp_path):
    cmd = [sys.executable, "-m", "sb3_quadq.experiments.compare", "--algos", "quadq", "--envs", "RampMerge-v1", "--seeds", "0",
           "--n-timesteps", "300", "--n-checkpoints", "1", "--checkpoint-episodes", "3", "--out", str(tmp_path)]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    metrics_file = next(tmp_path.glob("runs/quadq/RampMerge-v1/seed0/quadq/RampMerge-v1_*/checkpoint_metrics.csv"))
    metrics = pd.read_csv(metrics_file)
    assert "| QuadQ | 1/1 |" in (tmp_path / "report.md").read_text()
    for damaged, reason in ((metrics.iloc[:1], "has 1 of the 3 test episodes of checkpoint 1"),
                            (metrics.assign(**{"return": [float("nan"), 1.0, 2.0]}), "non-finite test return")):  # fmt: skip
        damaged.to_csv(metrics_file, index=False)
        result = subprocess.run([*cmd, "--report-only"], capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, result.stderr[-3000:]
        report = (tmp_path / "report.md").read_text()
        assert "Runs: 0 finished of 1." in report
        assert "Excluded from every table and figure: quadq on RampMerge-v1, seed 0" in report
        assert reason in report and "| QuadQ | 1/1 |" not in report

"""RunFolder, the one reader of a train.py run folder: what it gives before, during and after the checkpoints."""

import json

import numpy as np
import pandas as pd

from sb3_quadq.run_folder import RunFolder, checkpoint_summary


def write_state(run: RunFolder, completed: int, n_eval_episodes: int = 2) -> None:
    (run.path / "checkpoints").mkdir(parents=True, exist_ok=True)
    state = {"completed": completed, "n_checkpoints": 3, "timesteps": 100 * completed, "n_eval_episodes": n_eval_episodes}
    (run.path / "checkpoints" / "state.json").write_text(json.dumps(state))


def write_metrics(run: RunFolder, checkpoints: list[int], returns: float = -1.0) -> None:
    rows = [{"checkpoint": k, "timesteps": 100 * k, "episode": i, "return": returns, "is_success": float(i == 0),
             "crashed": 0.0, "commanded": 1.0} for k in checkpoints for i in range(2)]  # fmt: skip
    pd.DataFrame(rows).to_csv(run.path / "checkpoint_metrics.csv", index=False)


def test_a_run_before_its_first_checkpoint(tmp_path):
    run = RunFolder(tmp_path / "quadq" / "RampMerge-v1_1")
    run.path.mkdir(parents=True)
    assert run.state is None and run.timing == {} and run.args == {}
    assert run.episodes().empty and run.traces().empty and run.checkpoints() == {} and run.training_log().empty
    assert run.algo == "quadq" and run.env_id == "RampMerge-v1"
    assert np.isnan(run.train_steps_per_s)
    assert run.incomplete() == "no completed checkpoint"
    write_state(run, 1)  # the state written, the metrics file not (or lost)
    assert run.checkpoints() == {}
    assert RunFolder.find(tmp_path)[0].path == run.path


def test_rows_of_a_checkpoint_in_progress_are_dropped(tmp_path):
    run = RunFolder(tmp_path / "td3" / "LaneChange-v0_2")
    run.path.mkdir(parents=True)
    write_state(run, 1)
    write_metrics(run, [1, 2])  # checkpoint 2's rows written, its state not yet
    assert list(run.checkpoints()) == [1] and len(run.episodes()) == 2
    assert run.incomplete() == ""
    summary = checkpoint_summary(run.checkpoints()[1])
    assert summary["episodes"] == 2 and summary["success_rate"] == 0.5 and summary["success_rate_commanded"] == 0.5
    assert np.isnan(summary["rms_jerk"])  # a column the run did not write


def test_incomplete_results_are_named(tmp_path):
    run = RunFolder(tmp_path / "quadq" / "RampMerge-v1_1")
    run.path.mkdir(parents=True)
    write_state(run, 2, n_eval_episodes=3)
    write_metrics(run, [1, 2])
    assert run.incomplete() == "checkpoint_metrics.csv has 2 of the 3 test episodes of checkpoint 1"
    write_state(run, 2, n_eval_episodes=2)
    write_metrics(run, [1, 2], returns=float("nan"))
    assert run.incomplete() == "checkpoint_metrics.csv has a non-finite test return at checkpoint 1"


def test_hyperparams_compared_as_the_zoo_passes_them(tmp_path):
    """``policy_kwargs`` from a config (a string the zoo evaluates) and from ``-params`` (recorded evaluated) are the
    same setting when they evaluate alike; another value, or a string the zoo cannot evaluate, still differs."""
    import yaml

    run = RunFolder(tmp_path / "quadq" / "RampMerge-v1_1")
    (run.path / "RampMerge-v1").mkdir(parents=True)
    recorded = {"batch_size": 256, "policy_kwargs": {"twin_value": True, "excluded_features": {"observation": [1]}},
                "replay_buffer_kwargs": "dict(handle_timeout_termination=True)"}  # fmt: skip
    (run.path / "RampMerge-v1" / "config.yml").write_text(yaml.dump(recorded))
    same = {"batch_size": 256, "policy_kwargs": "dict(excluded_features={'observation': [1]}, twin_value=True)",
            "replay_buffer_kwargs": {"handle_timeout_termination": True}}  # fmt: skip
    assert run.changed_hyperparams("RampMerge-v1", same) == []
    other = {**same, "policy_kwargs": "dict(twin_value=True, net_arch=[32, 32])"}
    written = run.hyperparams("RampMerge-v1")["policy_kwargs"]
    assert run.changed_hyperparams("RampMerge-v1", other) == [f"policy_kwargs {written!r} -> {other['policy_kwargs']!r}"]
    assert run.changed_hyperparams("RampMerge-v1", {**same, "policy_kwargs": "dict(twin_value="}) != []
    assert run.changed_hyperparams("RampMerge-v1", {**same, "batch_size": "256"}) != []  # only the zoo's evaluated keys
    # A key the run did not record stands for the algorithm's default: set to it now, it asks for what the run had.
    defaults = {"mirror_augmentation": False}
    assert run.changed_hyperparams("RampMerge-v1", {**same, "mirror_augmentation": False}) != []
    assert run.changed_hyperparams("RampMerge-v1", {**same, "mirror_augmentation": False}, defaults) == []
    changed = run.changed_hyperparams("RampMerge-v1", {**same, "mirror_augmentation": True}, defaults)
    assert changed == ["mirror_augmentation '(not set)' -> True"]
    assert run.changed_hyperparams("RampMerge-v1", same, {"batch_size": 64}) == []  # recorded keys stay as recorded


def test_the_records_of_a_run_made_before_provenance_json(tmp_path):
    """Without ``provenance.json``: the attempts are counted from the training logs, training began at the earliest
    monitor ``t_start``, the command is the zoo's ``command.txt``; with it, its lines count."""
    run = RunFolder(tmp_path / "quadq" / "RampMerge-v1_1")
    (run.path / "RampMerge-v1").mkdir(parents=True)
    assert run.attempts == [] and run.n_attempts == 0 and run.monitor_start is None and run.zoo_command == ""
    assert run.state_time is None
    for name, start in (("0.from_0_until_500.monitor.csv", 100.0), ("0.monitor.csv", 250.0)):
        (run.path / name).write_text(f'#{{"t_start": {start}, "env_id": "RampMerge-v1"}}\nr,l,t\n-1.0,10,1.0\n')
    for steps in (0, 500):
        (run.path / f"progress_from_{steps}.csv").write_text("time/total_timesteps\n10\n")
    (run.path / "RampMerge-v1" / "command.txt").write_text("python train.py --resume X\n")
    write_state(run, 3)
    assert run.monitor_start == 100.0 and run.n_attempts == 2 and run.zoo_command == "python train.py --resume X"
    assert run.state_time == (run.path / "checkpoints" / "state.json").stat().st_mtime
    (run.path / "provenance.json").write_text(json.dumps({"attempts": [{"command": "python train.py"}]}))
    assert run.n_attempts == 1 and run.attempts == [{"command": "python train.py"}]

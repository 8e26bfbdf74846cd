"""train.py on the RL Zoo: quadq registered, committed configs, -optimize with the QuadQ sampler, --trial-id 0."""

import subprocess
import sys
from pathlib import Path
from unittest import mock

import optuna
import pytest
import yaml

from sb3_quadq import zoo

ROOT = Path(__file__).resolve().parents[1]


def train(*args, cwd):
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )


def run_dir(log_folder: Path, algo: str, env_id: str) -> Path:
    runs = sorted((log_folder / algo).glob(f"{env_id}_*"))
    assert runs, f"no run folder in {log_folder / algo}"
    return runs[-1]


def test_prepare_argv_defaults():
    argv = zoo.prepare_argv(["--algo", "td3", "--env", "Pendulum-v1"])
    assert argv[argv.index("--num-threads") + 1] == "1"
    assert argv[argv.index("--conf-file") + 1] == str(ROOT / "zoo_configs" / "td3.yml")
    argv = zoo.prepare_argv(["--algo=quadq", "--num-threads", "2", "-conf", "mine.yml"])
    assert argv.count("--num-threads") == 1 and "--conf-file" not in argv


def test_converter_round_trip():
    hyperparams = zoo.convert_quadq_params(
        {
            "one_minus_gamma": 0.05,
            "learning_rate": 1e-3,
            "batch_size_pow": 6,
            "buffer_size": 2000,
            "target_update": "hard_1000",
            "pretrain_steps": 500,
            "exploration_noise_std": 0.1,
            "loss": "mse",
            "net_arch": "small",
        }
    )
    assert hyperparams["gamma"] == pytest.approx(0.95)
    assert hyperparams["batch_size"] == 64
    assert hyperparams["tau"] == 1.0 and hyperparams["target_update_interval"] == 1000
    assert hyperparams["policy_kwargs"] == {"net_arch": [64, 64]}


def resuming_manager(n_timesteps: int, log_interval: int) -> zoo.QuadQExperimentManager:
    # Only the attributes learn() reads: building a real manager needs an env and a run folder.
    manager = zoo.QuadQExperimentManager.__new__(zoo.QuadQExperimentManager)
    manager.algo, manager.n_envs, manager.n_timesteps, manager.log_interval = "quadq", 1, n_timesteps, log_interval
    manager.resume_state = {"timesteps": 300, "total_timesteps": 300 + n_timesteps}
    manager.callbacks = [mock.MagicMock(), mock.MagicMock()]
    return manager


@pytest.mark.parametrize(("log_interval", "expected"), [(-1, {}), (-2, {"log_interval": None}), (4, {"log_interval": 4})])
def test_resume_goes_through_the_zoos_learn(log_interval, expected):
    """A resume trains the remaining steps, numbered on, with everything rl-zoo3's learn() does around model.learn."""
    manager = resuming_manager(500, log_interval)
    model = mock.MagicMock()
    model.env.close.side_effect = EOFError  # the zoo's guard: a subprocess env that is already gone
    manager._learn_resumed(model)
    model.learn.assert_called_once_with(500, reset_num_timesteps=False, callback=manager.callbacks, **expected)
    manager.callbacks[0].on_training_end.assert_called_once()  # the zoo closes the progress bar
    model.env.close.assert_called_once()


def test_resume_with_nothing_left_to_train():
    manager = resuming_manager(0, -1)
    callbacks = manager.callbacks
    model = mock.MagicMock()
    manager._learn_resumed(model)
    model.learn.assert_not_called()
    callbacks[0].on_training_end.assert_not_called()  # never started
    model.env.close.assert_called_once()
    assert manager.callbacks is callbacks


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["quadq", "td3", "ddpg", "sac"])
def test_train_pendulum_each_algo(tmp_path, algo):
    result = train("--algo", algo, "--env", "Pendulum-v1", "-n", "300", "-f", str(tmp_path), "--eval-freq", "-1",
                   "--seed", "1", "-params", "learning_starts:100", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    folder = run_dir(tmp_path, algo, "Pendulum-v1")
    assert (folder / "Pendulum-v1.zip").is_file()
    config = yaml.load((folder / "Pendulum-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(config)["learning_starts"] == 100


@pytest.mark.slow
def test_unknown_hyperparameter_is_a_clear_error(tmp_path):
    result = train("--algo", "quadq", "--env", "Pendulum-v1", "-n", "100", "-f", str(tmp_path), "-params", "lerning_rate:0.1",
                   cwd=tmp_path)  # fmt: skip
    assert result.returncode != 0
    assert "Unknown hyperparameter(s) ['lerning_rate'] for QuadQ" in result.stderr


@pytest.mark.slow
def test_bad_flag_fails(tmp_path):
    result = train("--algo", "quadq", "--env", "Pendulum-v1", "--n-timestep", "x", cwd=tmp_path)
    assert result.returncode == 2
    assert "n-timestep" in result.stderr


@pytest.mark.slow
def test_optimize_then_load_trial_zero(tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    result = train("--algo", "quadq", "--env", "Pendulum-v1", "-n", "400", "-optimize", "--n-trials", "2", "--n-jobs", "1",
                   "--n-evaluations", "1", "--eval-episodes", "1", "--storage", storage, "--study-name", "s",
                   "--no-optim-plots", "-f", str(tmp_path / "opt"), "--sampler", "random", "--pruner", "none",
                   cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    study = optuna.load_study(study_name="s", storage=storage)
    assert len(study.trials) == 2
    trial0 = study.trials[0]
    expected = zoo.convert_quadq_params(trial0.params)

    result = train("--algo", "quadq", "--env", "Pendulum-v1", "-n", "200", "--eval-freq", "-1", "--storage", storage,
                   "--study-name", "s", "--trial-id", "0", "-f", str(tmp_path / "run"), cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Loading trial 0" in result.stdout
    config = dict(yaml.load((run_dir(tmp_path / "run", "quadq", "Pendulum-v1") / "Pendulum-v1" / "config.yml").read_text(),
                            Loader=yaml.UnsafeLoader))  # fmt: skip
    assert config["learning_rate"] == pytest.approx(expected["learning_rate"])
    assert config["pretrain_steps"] == expected["pretrain_steps"]

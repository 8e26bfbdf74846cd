"""train.py on the RL Zoo: quadq registered, committed configs, -optimize with the QuadQ sampler, --trial-id 0."""

import os
import pty
import re
import subprocess
import sys
from pathlib import Path
from unittest import mock

import optuna
import pytest
import yaml
from conftest import PointMassEnv
from huggingface_sb3 import EnvironmentName

from sb3_quadq import QuadQ, zoo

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


def test_converter_of_the_sample_efficiency_options():
    base = {"one_minus_gamma": 0.01, "learning_rate": 1e-3, "batch_size_pow": 7, "buffer_size": 100_000,
            "target_update": "polyak_0.005", "pretrain_steps": 0, "exploration_noise_std": 0.2, "loss": "huber",
            "net_arch": "medium"}  # fmt: skip
    hyperparams = zoo.convert_quadq_params({**base, "n_steps": 3, "gradient_steps": 4, "twin_value": True,
                                            "exploration_final_ratio": 0.1, "exploration_fraction": 0.5})  # fmt: skip
    assert hyperparams["n_steps"] == 3 and hyperparams["gradient_steps"] == 4
    assert hyperparams["policy_kwargs"] == {"net_arch": [256, 256], "twin_value": True}
    assert hyperparams["exploration_noise_std"] == 0.2
    assert hyperparams["exploration_noise_final_std"] == pytest.approx(0.02) and hyperparams["exploration_fraction"] == 0.5
    assert hyperparams["tau"] == 0.005 and hyperparams["target_update_interval"] == 1
    constant = zoo.convert_quadq_params({**base, "n_steps": 1, "gradient_steps": 1, "twin_value": False,
                                         "exploration_final_ratio": 1.0})  # fmt: skip
    assert "exploration_noise_final_std" not in constant and "exploration_fraction" not in constant
    assert constant["policy_kwargs"] == {"net_arch": [256, 256], "twin_value": False}
    assert "exploration_final_ratio" not in constant and "twin_value" not in constant


def test_sampler_samples_every_option_and_builds_quadq():
    """Random trials: each lever's every value comes up, the study's params convert to what the sampler returned and
    QuadQ takes every sampled set."""
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    seen: dict[str, set] = {"n_steps": set(), "gradient_steps": set(), "twin_value": set(), "decay": set(), "smooth": set()}
    for _ in range(25):
        trial = study.ask()
        hyperparams = zoo.sample_quadq_params(trial, n_actions=1, n_envs=1, additional_args={})
        assert hyperparams == zoo.convert_quadq_params(trial.params)
        assert ("exploration_fraction" in trial.params) == (trial.params["exploration_final_ratio"] < 1.0)
        model = QuadQ("QuadQPolicy", PointMassEnv(), **{**hyperparams, "buffer_size": 100})
        assert model.q_net.value_heads == (("value", "value_2") if hyperparams["policy_kwargs"]["twin_value"] else ("value",))
        assert getattr(model.replay_buffer, "n_steps", 1) == hyperparams["n_steps"]
        seen["n_steps"].add(hyperparams["n_steps"])
        seen["gradient_steps"].add(hyperparams["gradient_steps"])
        seen["twin_value"].add(hyperparams["policy_kwargs"]["twin_value"])
        seen["decay"].add(hyperparams.get("exploration_noise_final_std") is not None)
        assert model.mu_smoothness_coef == hyperparams["mu_smoothness_coef"]
        seen["smooth"].add(hyperparams["mu_smoothness_coef"])
        study.tell(trial, 0.0)
    assert seen == {"n_steps": {1, 3, 5}, "gradient_steps": {1, 2, 4}, "twin_value": {False, True}, "decay": {False, True},
                    "smooth": set(zoo.MU_SMOOTHNESS_COEFS)}  # fmt: skip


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
    # --n-checkpoints 0: the zoo's own behaviour, which this test was written for (checkpoints: see below).
    result = train("--algo", algo, "--env", "Pendulum-v1", "-n", "300", "-f", str(tmp_path), "--eval-freq", "-1",
                   "--seed", "1", "-params", "learning_starts:100", "--n-checkpoints", "0", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    folder = run_dir(tmp_path, algo, "Pendulum-v1")
    assert (folder / "Pendulum-v1.zip").is_file()
    assert not (folder / "checkpoints").exists() and not (folder / "fig4_training.png").exists()
    last = result.stdout.strip().splitlines()[-1]
    assert last.startswith("Done: 300 steps in ") and "no test evaluation" in last, last
    assert "mean return of the last 1 training episode (exploring): " in last, last  # one 200-step episode in 300 steps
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
                   "--study-name", "s", "--trial-id", "0", "-f", str(tmp_path / "run"), "--n-checkpoints", "0",
                   cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Loading trial 0" in result.stdout
    config = dict(yaml.load((run_dir(tmp_path / "run", "quadq", "Pendulum-v1") / "Pendulum-v1" / "config.yml").read_text(),
                            Loader=yaml.UnsafeLoader))  # fmt: skip
    assert config["learning_rate"] == pytest.approx(expected["learning_rate"])
    assert config["pretrain_steps"] == expected["pretrain_steps"]


def test_prepare_argv_progress_bar():
    assert "--progress" in zoo.prepare_argv(["--algo", "quadq"], progress_bar=True)
    assert zoo.prepare_argv(["-P"], progress_bar=True).count("--progress") == 0  # the user's -P stays the only one
    assert "--progress" not in zoo.prepare_argv(["--algo", "quadq"])


def test_our_flags_parsed_and_in_the_help():
    options, rest = zoo.parse_train_options(["--algo", "quadq", "--no-progress", "--n-checkpoints", "3"])
    assert options.no_progress and options.n_checkpoints == 3 and rest == ["--algo", "quadq"]
    assert not zoo.parse_train_options([])[0].no_progress
    text = zoo.train_options_parser().format_help()
    for flag in ("--n-checkpoints", "--checkpoint-episodes", "--checkpoint-envs", "--checkpoint-workers", "--resume",
                 "--no-progress"):  # fmt: skip
        assert flag in text
    assert options.checkpoint_workers == 2
    assert zoo.parse_train_options(["--checkpoint-workers", "1"])[0].checkpoint_workers == 1
    with pytest.raises(SystemExit, match="--checkpoint-workers must be >= 1, got 0"):
        zoo.parse_train_options(["--checkpoint-workers", "0"])
    assert zoo._help_requested(["--algo", "x", "-h"]) and zoo._help_requested(["--hel"])
    assert not zoo._help_requested(["--h"]) and not zoo._help_requested(["--hyperparams"])  # --h is ambiguous there


def evaluation_manager(env_id: str, n_checkpoints=None, eval_freq=25_000, eval_freq_given=False, total=20_000,
                       frame_stack=None) -> zoo.QuadQExperimentManager:  # fmt: skip
    # Only what _choose_evaluation reads.
    manager = zoo.QuadQExperimentManager.__new__(zoo.QuadQExperimentManager)
    manager.env_name, manager.optimize_hyperparameters, manager.frame_stack = EnvironmentName(env_id), False, frame_stack
    manager.eval_freq, manager.total_timesteps, manager.n_envs = eval_freq, total, 1
    manager.options = zoo.TrainOptions(n_checkpoints=n_checkpoints, eval_freq_given=eval_freq_given)
    return manager


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "RampMerge-v1"])
def test_checkpoints_on_by_default_for_every_env(env_id):
    manager = evaluation_manager(env_id)
    manager._choose_evaluation(False)
    assert manager.options.n_checkpoints == 12 and manager.eval_freq == -1  # the zoo's EvalCallback off
    manager = evaluation_manager(env_id, total=5)
    manager._choose_evaluation(False)
    assert manager.options.n_checkpoints == 5  # a budget too small for 12: one per step, not an error
    manager = evaluation_manager(env_id, n_checkpoints=0)
    manager._choose_evaluation(False)
    assert manager.options.n_checkpoints == 0 and manager.eval_freq == 25_000  # the zoo's own behaviour


def test_zoo_eval_freq_wins_on_other_envs_only(capsys):
    manager = evaluation_manager("Pendulum-v1", eval_freq=5000, eval_freq_given=True)
    manager._choose_evaluation(False)
    assert manager.options.n_checkpoints == 0 and manager.eval_freq == 5000
    assert "rl-zoo3's EvalCallback evaluates this run" in capsys.readouterr().out
    with pytest.raises(ValueError, match="pass --n-checkpoints 0"):
        evaluation_manager("RampMerge-v1", eval_freq=5000, eval_freq_given=True)._choose_evaluation(False)
    with pytest.raises(ValueError, match="pass --n-checkpoints 0"):
        evaluation_manager("Pendulum-v1", n_checkpoints=4, eval_freq=5000, eval_freq_given=True)._choose_evaluation(False)


def test_no_checkpoints_where_the_test_envs_cannot_match_the_training_env(capsys):
    manager = evaluation_manager("Pendulum-v1", frame_stack=4)
    manager._choose_evaluation(False)
    assert manager.options.n_checkpoints == 0 and manager.eval_freq == 25_000
    assert "frame_stack" in capsys.readouterr().out
    manager = evaluation_manager("Pendulum-v1")
    manager._choose_evaluation(True)
    assert manager.options.n_checkpoints == 0
    with pytest.raises(ValueError, match="cannot reproduce the config's vec_env_wrapper"):
        evaluation_manager("Pendulum-v1", n_checkpoints=3)._choose_evaluation(True)


@pytest.mark.slow
@pytest.mark.parametrize("command", [[str(ROOT / "train.py")], ["-c", "from sb3_quadq.cli import main; main()", "train"]],
                         ids=["train.py", "sb3-quadq train"])  # fmt: skip
def test_help_lists_our_flags_and_the_zoos(tmp_path, command):
    result = subprocess.run([sys.executable, *command, "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    for flag in ("--algo", "--eval-freq", "--n-checkpoints", "--checkpoint-episodes", "--checkpoint-envs", "--resume",
                 "--no-progress"):  # fmt: skip
        assert flag in result.stdout, flag
    assert "test episodes per checkpoint" in result.stdout  # with their help texts
    assert result.stdout.index("--algo") < result.stdout.index("sb3-quadq options")  # rl-zoo3's first, then ours


def run_in_terminal(args: list[str], cwd: Path) -> tuple[int, str]:
    """Run a command with stdout and stderr on a pseudo-terminal, as a user's shell would; its exit code and output."""
    primary, secondary = pty.openpty()
    process = subprocess.Popen(args, cwd=cwd, stdin=subprocess.DEVNULL, stdout=secondary, stderr=secondary)
    os.close(secondary)
    chunks = []
    while True:
        try:
            chunk = os.read(primary, 65536)
        except OSError:  # EIO: the command closed the terminal
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(primary)
    returncode = process.wait(timeout=600)
    text = b"".join(chunks).decode(errors="replace").replace("\r\n", "\n")
    return returncode, re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", text)  # without the terminal's colour/cursor codes


@pytest.mark.slow
def test_setup_command_shows_progress_checkpoints_and_a_summary(tmp_path):
    """The README's set-up command on another env than ours (shorter): progress bar, checkpoints, figures, last line."""
    returncode, output = run_in_terminal(
        [sys.executable, str(ROOT / "train.py"), "--algo", "quadq", "--env", "Pendulum-v1", "-n", "600", "-f",
         str(tmp_path), "--seed", "0", "-params", "learning_starts:100", "--checkpoint-episodes", "2",
         "--checkpoint-envs", "2"], cwd=tmp_path)  # fmt: skip
    assert returncode == 0, output[-3000:]
    assert "600/600" in output, output[-3000:]  # the progress bar (a terminal, no --no-progress)
    folder = run_dir(tmp_path, "quadq", "Pendulum-v1")
    last = output.strip().splitlines()[-1]
    assert last.startswith("Done: 600 steps in "), last
    assert "last checkpoint (12/12, 600 steps): mean test return " in last and " over 2 episodes" in last, last
    assert "success" not in last  # Pendulum has no success or collision
    assert f"run folder {folder} (figures fig4_training.png, fig5_checkpoints.png)" in last, last
    assert len(list((folder / "checkpoints").glob("checkpoint_*_steps.zip"))) == 12
    for figure in ("fig4_training.png", "fig5_checkpoints.png"):
        assert (folder / figure).stat().st_size > 10_000, figure


@pytest.mark.slow
def test_eval_freq_on_another_env_is_the_zoos_evaluation(tmp_path):
    result = train("--algo", "quadq", "--env", "Pendulum-v1", "-n", "300", "-f", str(tmp_path), "--seed", "0",
                   "-params", "learning_starts:100", "--eval-freq", "100", "--eval-episodes", "2", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert "rl-zoo3's EvalCallback evaluates this run" in result.stdout
    assert "600/600" not in result.stdout and "━" not in result.stdout  # not a terminal: no progress bar
    folder = run_dir(tmp_path, "quadq", "Pendulum-v1")
    assert not (folder / "checkpoints").exists() and not (folder / "fig4_training.png").exists()
    assert (folder / "best_model.zip").is_file()
    last = result.stdout.strip().splitlines()[-1]
    assert last.startswith("Done: 300 steps in "), last
    assert "last evaluation (rl-zoo3's EvalCallback, 300 steps): mean return " in last and " over 2 episodes" in last, last
    assert last.endswith(f"run folder {folder}"), last

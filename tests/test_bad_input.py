"""Bad input gets a clear error naming the argument (issue 11 items 9-12); what SB3 allows on purpose stays allowed."""

import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import TD3

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq import QuadQ
from sb3_quadq.evaluation import CheckpointEvalCallback

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"buffer_size": 0}, "buffer_size"),
        ({"buffer_size": -5}, "buffer_size"),
        ({"exploration_noise_std": float("inf")}, "exploration_noise_std"),
        ({"batch_size": 0}, "batch_size"),
        ({"policy_kwargs": {"net_arch": [0]}}, "net_arch"),
        ({"policy_kwargs": {"net_arch": [-5, 64]}}, "net_arch"),
        ({"policy_kwargs": {"net_arch": [64.5]}}, "net_arch"),
        ({"policy_kwargs": {"net_arch": {"m": 5}}}, "net_arch\\['m'\\]"),
        ({"learning_rate": "abc"}, "learning_rate"),
        ({"learning_rate": 0}, "learning_rate"),
        ({"gradient_steps": 0}, "gradient_steps"),
        ({"train_freq": 0}, "train_freq"),
        ({"train_freq": (1, "minute")}, "train_freq"),
        ({"n_steps": 0}, "n_steps"),
        ({"learning_starts": -1}, "learning_starts"),
    ],
)
def test_item10_bad_arguments_raise_at_construction(kwargs, named):
    with pytest.raises(ValueError, match=named):
        QuadQ("MlpPolicy", "Pendulum-v1", **kwargs)


def test_item10_bad_policy_and_budget():
    with pytest.raises(TypeError, match="policy"):
        QuadQ(5, "Pendulum-v1")
    model = QuadQ("MlpPolicy", "Pendulum-v1", learning_starts=10)
    with pytest.raises(ValueError, match="total_timesteps"):
        model.learn(-10)


def test_item10_what_sb3_allows_on_purpose_stays_allowed():
    model = QuadQ("MlpPolicy", "Pendulum-v1", gradient_steps=-1, train_freq=(1, "episode"), learning_starts=0,
                  learning_rate=lambda progress: 1e-3 * progress, policy_kwargs={"net_arch": []})  # fmt: skip
    model.learn(6e1)  # a float budget, as in learn(6e5)
    assert model.num_timesteps >= 60


@pytest.mark.slow
def test_item10_train_py_refuses_a_non_positive_budget(tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "train.py"), "--algo", "quadq", "--env", "Pendulum-v1", "-n", "-5"],
                            capture_output=True, text=True, cwd=tmp_path, timeout=300)  # fmt: skip
    assert result.returncode != 0 and "-n/--n-timesteps must be >= 1" in result.stderr


def test_item9_more_checkpoints_than_steps_is_refused(tmp_path):
    model = QuadQ("MlpPolicy", "Pendulum-v1", learning_starts=10)
    callback = CheckpointEvalCallback(lambda: gym.make("Pendulum-v1"), tmp_path, n_checkpoints=100, n_eval_episodes=1)
    with pytest.raises(ValueError, match="n_checkpoints=100 is more than a budget of 60 steps"):
        model.learn(60, callback=callback)


@pytest.mark.parametrize("env_id", ["LaneChange-v0", "RampMerge-v1"])
def test_item11_env_inputs(env_id):
    env = gym.make(env_id, config={"desired_speed_kmh": [1, 1], "lanes_count": np.int64(3)})
    env.reset(seed=0)  # was an OverflowError in the analytic placement of traffic
    assert env.unwrapped.config["lanes_count"] == 3 and type(env.unwrapped.config["lanes_count"]) is int
    for bad in ("1", None, [object()]):
        with pytest.raises(ValueError, match="numeric"):
            env.unwrapped.step(bad)
    with pytest.raises(ValueError, match="render_mode"):
        gym.make(env_id, render_mode="ansi")


def test_item11_stepping_after_the_end_warns():
    env = gym.make("RampMerge-v1").unwrapped
    env.reset(seed=0)
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, _ = env.step(np.array([0.0]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.step(np.array([0.0]))
    assert any("after this episode ended" in str(w.message) for w in caught)
    env.reset(seed=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.step(np.array([0.0]))
    assert not any("after this episode ended" in str(w.message) for w in caught)


def test_item12_load_names_the_problem(tmp_path):
    TD3("MlpPolicy", "Pendulum-v1").save(tmp_path / "td3")
    with pytest.raises(ValueError, match="TD3Policy, not a QuadQ model"):
        QuadQ.load(tmp_path / "td3.zip")
    with pytest.raises(FileNotFoundError, match=r"No saved model at .*missing \(nor .*missing.zip\)"):
        QuadQ.load(tmp_path / "missing")
    QuadQ("MlpPolicy", "Pendulum-v1").save(tmp_path / "quadq")
    assert isinstance(QuadQ.load(tmp_path / "quadq"), QuadQ)  # without the suffix, as SB3


def test_item12_predict_refuses_a_non_finite_observation():
    model = QuadQ("QuadQPolicy", "RampMerge-v1")
    obs = model.observation_space.sample()
    obs["control_error"][0] = np.nan
    with pytest.raises(ValueError, match="control_error"):
        model.predict(obs, deterministic=True)
    with pytest.raises(ValueError, match="control_error"):
        model.policy.predict(obs, deterministic=True)  # the policy checks it, for predict and the inspection methods
    obs["control_error"][0] = 0.0
    model.predict(obs, deterministic=True)
    with pytest.raises(ValueError, match=r"The observation is not finite \(NaN or inf\)"):
        QuadQ("MlpPolicy", "Pendulum-v1").predict(np.array([np.inf, 0.0, 0.0], dtype=np.float32))


@pytest.mark.slow
def test_item8_compare_input(tmp_path):
    from sb3_quadq.experiments import compare

    def run(*args):
        return subprocess.run([sys.executable, "-m", "sb3_quadq.experiments.compare", *args], capture_output=True, text=True,
                              cwd=tmp_path, timeout=300)  # fmt: skip

    for folder in (tmp_path / "missing", tmp_path):
        result = run("--report-only", "--out", str(folder))
        assert result.returncode != 0 and "no runs in" in result.stderr
    result = run("--seeds", "-1", "--out", str(tmp_path / "x"))
    assert result.returncode != 0 and "--seeds must be >= 0" in result.stderr
    record = compare.Run("td3", "RampMerge-v1", 0).log_folder(tmp_path) / compare.RUN_FILE
    record.parent.mkdir(parents=True)
    record.write_text('{"status": "do')
    with pytest.raises(ValueError, match=str(record)):
        compare.read_run_file(compare.Run("td3", "RampMerge-v1", 0), tmp_path)


@pytest.mark.slow
def test_item8_compare_on_an_env_without_success(tmp_path):
    """Pendulum-v1 has no success measure: the report says '–' instead of dying with KeyError 'success_rate'."""
    result = subprocess.run([sys.executable, "-m", "sb3_quadq.experiments.compare", "--algos", "quadq",
                             "--envs", "Pendulum-v1", "--seeds", "0", "--n-timesteps", "300", "--n-checkpoints", "1",
                             "--checkpoint-episodes", "1", "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    row = next(line for line in (tmp_path / "report.md").read_text().splitlines() if line.startswith("| QuadQ |"))
    assert "| – | – | – |" in row and "not reached" not in row

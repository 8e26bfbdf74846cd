"""Save / load round-trips (in the style of SB3's test_save_load)."""

import numpy as np
import pytest
import torch as th
from conftest import PointMassEnv
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_quadq import QuadQ

FAST = dict(learning_starts=50, buffer_size=1000, pretrain_steps=20, target_update_interval=50)


@pytest.mark.parametrize("env_factory", [lambda: "Pendulum-v1", PointMassEnv])
def test_save_load_same_predictions(tmp_path, env_factory):
    model = QuadQ("QuadQPolicy", env_factory(), seed=0, **FAST)
    model.learn(300)
    env = model.get_env()
    obs = env.reset()
    before, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        value_before = model.policy.state_value(obs)
    model.save(tmp_path / "model.zip")

    loaded = QuadQ.load(tmp_path / "model.zip", env=env)
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    with th.no_grad():
        assert th.equal(value_before, loaded.policy.state_value(obs))
    for p, q in zip(model.policy.parameters(), loaded.policy.parameters(), strict=True):
        assert th.equal(p, q)
    assert loaded.pretrain_steps == model.pretrain_steps
    assert loaded.target_update_interval == model.target_update_interval
    assert loaded.policy.action_net == model.policy.action_net


def test_resume_with_replay_buffer(tmp_path):
    """A stopped run resumes where it was: same buffer, same update count, optimizer state and target network."""
    env = make_vec_env(PointMassEnv, n_envs=1, seed=0)
    model = QuadQ("QuadQPolicy", env, seed=0, **FAST)
    model.learn(300)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")

    loaded = QuadQ.load(tmp_path / "model.zip", env=env)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    loaded.set_logger(configure(None, []))
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    np.testing.assert_array_equal(loaded.replay_buffer.actions, model.replay_buffer.actions)
    assert loaded._n_updates == model._n_updates
    for p, q in zip(model.q_net_target.parameters(), loaded.q_net_target.parameters(), strict=True):
        assert th.equal(p, q)
    # One identical gradient step from both: the optimizer state came back too.
    th.manual_seed(1)
    np.random.seed(1)
    model.train(gradient_steps=1, batch_size=32)
    th.manual_seed(1)
    np.random.seed(1)
    loaded.train(gradient_steps=1, batch_size=32)
    for p, q in zip(model.q_net.parameters(), loaded.q_net.parameters(), strict=True):
        assert th.allclose(p, q, atol=1e-7)
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.num_timesteps == 500


def test_load_without_env(tmp_path):
    model = QuadQ("QuadQPolicy", PointMassEnv(), seed=0, **FAST)
    model.save(tmp_path / "model.zip")
    loaded = QuadQ.load(tmp_path / "model.zip")
    obs, _ = PointMassEnv().reset(seed=0)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


def test_save_load_with_the_sample_efficiency_levers(tmp_path):
    """Twin V heads, n-step returns on the Dict buffer and the noise schedule come back from a save."""
    levers = dict(n_steps=3, gradient_steps=2, exploration_noise_final_std=0.05, exploration_fraction=0.5,
                  policy_kwargs=dict(twin_value=True))  # fmt: skip
    model = QuadQ("QuadQPolicy", PointMassEnv(), seed=0, **FAST, **levers)
    model.learn(200)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = QuadQ.load(tmp_path / "model.zip", env=model.get_env())
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    obs = model.policy.obs_to_tensor(model.get_env().reset())[0]
    with th.no_grad():
        assert th.equal(model.q_net.state_values(obs), loaded.q_net.state_values(obs))
        assert loaded.q_net.value_heads == ("value", "value_2")
    for p, q in zip(model.policy.parameters(), loaded.policy.parameters(), strict=True):
        assert th.equal(p, q)
    assert type(loaded.replay_buffer) is type(model.replay_buffer) and loaded.replay_buffer.n_steps == 3
    assert loaded.exploration_noise_schedule(0.75) == pytest.approx(0.1 - 0.05 * 0.25 / 0.5)
    assert loaded.action_noise._sigma.tolist() == pytest.approx([0.05])
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded._n_updates == model._n_updates + 200

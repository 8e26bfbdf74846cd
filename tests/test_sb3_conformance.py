"""QuadQ where TD3 was: SB3's interface behaves the same (issue 13, "SB3 conformance"), tiny budgets."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import PointMassEnv
from gymnasium import spaces
from stable_baselines3 import TD3, HerReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv, IdentityEnvBox, SimpleMultiObsEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize, VecTransposeImage

from sb3_quadq import QuadQ, QuadQPolicy
from sb3_quadq.quadq import CnnPolicy, UnsupportedActionSpaceError

TINY = dict(learning_starts=20, buffer_size=200, batch_size=16, target_update_interval=10, pretrain_steps=5)
# NatureCNN's smallest input is 36 x 36; a narrow features layer keeps the heads small.
CNN_KWARGS = dict(features_extractor_kwargs=dict(features_dim=32), net_arch=[16])


def image_env():
    return FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=False)


def same_predictions(model_a, model_b, obs):
    np.testing.assert_array_equal(model_a.predict(obs, deterministic=True)[0], model_b.predict(obs, deterministic=True)[0])


class ImagePointMassEnv(PointMassEnv):
    """The PID observation contract plus a (constant) uint8 camera image: a Dict of image and vectors."""

    def __init__(self):
        super().__init__()
        self.observation_space = spaces.Dict(
            {**self.observation_space.spaces, "camera": spaces.Box(0, 255, (36, 36, 1), np.uint8)}
        )

    def _obs(self):
        return {**super()._obs(), "camera": np.full((36, 36, 1), 128, np.uint8)}


class MatrixActionEnv(gym.Env):
    """Actions of shape (2, 2); the reward is best at the action ``[[0.5, -0.5], [0, 0.25]]``, scaled into [0, 2]."""

    target = np.array([[0.5, -0.5], [0.0, 0.25]], dtype=np.float32)

    def __init__(self):
        self.observation_space = spaces.Box(-1, 1, (3,), np.float32)
        self.action_space = spaces.Box(0.0, 2.0, (2, 2), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(3, np.float32), {}

    def step(self, action):
        assert action.shape == (2, 2), action.shape
        self.t += 1
        reward = -float(np.sum((action - (self.target + 1.0)) ** 2))
        return np.zeros(3, np.float32), reward, False, self.t >= 10, {}


# Image observations


def test_cnn_policy_uses_nature_cnn_on_normalised_images(tmp_path):
    model = QuadQ("CnnPolicy", image_env(), seed=0, policy_kwargs=CNN_KWARGS, **TINY)
    assert isinstance(model.policy, CnnPolicy)
    assert isinstance(model.get_env(), VecTransposeImage), "channel-last images are transposed, as for TD3"
    q_net, target = model.q_net, model.q_net_target
    assert isinstance(q_net.features_extractor, NatureCNN) and isinstance(target.features_extractor, NatureCNN)
    assert q_net.features_extractor is not target.features_extractor
    model.learn(40)
    obs = model.get_env().reset()
    # The heads read NatureCNN(obs / 255): SB3's preprocess_obs through extract_features.
    obs_tensor = th.as_tensor(obs)
    assert obs_tensor.dtype == th.uint8
    with th.no_grad():
        features = q_net.features_extractor(obs_tensor.float() / 255.0)
        value = q_net.head_nets[0](features)[q_net.groups[0].index("value")]
        np.testing.assert_allclose(model.policy.state_value(obs).numpy(), value.numpy(), rtol=1e-5, atol=1e-6)
    model.save(tmp_path / "model")
    loaded = QuadQ.load(tmp_path / "model", env=model.get_env())
    assert isinstance(loaded.policy, CnnPolicy) and isinstance(loaded.q_net.features_extractor, NatureCNN)
    same_predictions(model, loaded, obs)


def test_mlp_policy_flattens_an_image_as_td3():
    """TD3's MlpPolicy takes a uint8 image too: transposed, divided by 255 and flattened (no CNN, no warning)."""
    quadq = QuadQ("MlpPolicy", image_env(), seed=0, **TINY)
    td3 = TD3("MlpPolicy", image_env(), seed=0, buffer_size=100)
    for model, extractor in ((quadq, quadq.q_net.features_extractor), (td3, td3.actor.features_extractor)):
        assert isinstance(model.get_env(), VecTransposeImage)
        assert isinstance(extractor, FlattenExtractor)
    obs = th.as_tensor(quadq.get_env().reset())
    features = quadq.q_net.extract_features(obs, quadq.q_net.features_extractor)
    assert th.equal(features, obs.float().flatten(1) / 255.0)
    quadq.learn(30)


def test_multi_input_policy_image_and_vector(tmp_path):
    env = SimpleMultiObsEnv(discrete_actions=False)
    model = QuadQ("MultiInputPolicy", env, seed=0, policy_kwargs=dict(net_arch=[16]), **TINY)
    assert isinstance(model.q_net.features_extractor, CombinedExtractor)
    assert isinstance(model.q_net.features_extractor.extractors["img"], NatureCNN)
    assert model.policy.action_net == "mlp"
    model.learn(40)
    model.save(tmp_path / "model")
    loaded = QuadQ.load(tmp_path / "model", env=model.get_env())
    same_predictions(model, loaded, model.get_env().reset())


def test_mlp_policy_on_a_dict_is_refused_as_in_sb3():
    with pytest.raises(ValueError, match="MultiInputPolicy"):
        QuadQ("MlpPolicy", SimpleMultiObsEnv(discrete_actions=False))


def test_pid_action_net_with_an_image_in_the_dict():
    """The PID network reads the raw control-error keys; M, V and the PID heads read the CombinedExtractor features."""
    model = QuadQ("MultiInputPolicy", ImagePointMassEnv(), seed=0, policy_kwargs=dict(net_arch=[16]), **TINY)
    assert model.policy.action_net == "pid"
    assert isinstance(model.q_net.features_extractor.extractors["camera"], NatureCNN)
    model.learn(40)
    obs = model.get_env().reset()
    obs_tensor = model.policy.obs_to_tensor(obs)[0]
    with th.no_grad():
        heads = model.q_net.heads(obs_tensor)
        a_max, beta_sen, t_trs = model.q_net.pid_terms(heads)
        a_tmp = obs_tensor["control_error"] / t_trs**2 + obs_tensor["control_error_rate"] / t_trs
        room = th.where(a_tmp >= 0, model.q_net.range_pos, model.q_net.range_neg)
        expected = model.q_net.action_zero + room * a_max * th.tanh(beta_sen * a_tmp)
        assert th.allclose(model.policy.mu(obs), expected)


@pytest.mark.parametrize("share", [True, False])
def test_share_features_extractor(share):
    """Shared (default), a trainable extractor moves μ(s) during pre-training; μ's own one keeps μ(s) frozen."""
    policy_kwargs = dict(share_features_extractor=share, **CNN_KWARGS)
    model = QuadQ("CnnPolicy", image_env(), seed=0, policy_kwargs=policy_kwargs, **{**TINY, "pretrain_steps": 100})
    q_net = model.q_net
    assert (q_net.mu_features_extractor is None) == share
    if not share:
        assert q_net.mu_features_extractor is not q_net.features_extractor
        assert q_net.mu_features_extractor is not model.q_net_target.mu_features_extractor
    model.learn(20)
    obs = model.get_env().reset()
    with th.no_grad():
        mu_before = model.policy.mu(obs).clone()
    model.train(gradient_steps=10, batch_size=8)
    assert model.pretraining
    with th.no_grad():
        mu_after = model.policy.mu(obs)
    assert th.equal(mu_before, mu_after) != share


def test_custom_features_extractor_and_batch_norm_target_copy():
    class BatchNormExtractor(BaseFeaturesExtractor):
        def __init__(self, observation_space, features_dim=8):
            super().__init__(observation_space, features_dim)
            self.net = th.nn.Sequential(th.nn.Linear(3, features_dim), th.nn.BatchNorm1d(features_dim))

        def forward(self, observations):
            return self.net(observations)

    policy_kwargs = dict(features_extractor_class=BatchNormExtractor, features_extractor_kwargs=dict(features_dim=6))
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, policy_kwargs=policy_kwargs, **TINY)
    assert isinstance(model.q_net.features_extractor, BatchNormExtractor)
    assert model.q_net.features_extractor.features_dim == 6
    model.learn(30)  # 10 gradient steps: one hard target update
    online = model.q_net.features_extractor.net[1].running_mean
    target = model.q_net_target.features_extractor.net[1].running_mean
    assert not th.equal(online, th.zeros_like(online)) and th.equal(online, target)


# Actions of any Box shape


def test_multi_dimensional_box_action():
    model = QuadQ("MlpPolicy", MatrixActionEnv(), seed=0, **TINY)
    assert model.action_noise().shape == (2, 2)
    model.learn(40)
    assert model.replay_buffer.actions.shape == (200, 1, 4)  # stored flat, as SB3 does
    obs = np.zeros((5, 3), np.float32)
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (5, 2, 2)
    assert model.predict(obs[0], deterministic=True)[0].shape == (2, 2)
    assert all(model.action_space.contains(a) for a in actions)
    # The normalised-box inspection methods take and give flat actions.
    mu = model.policy.mu(obs)
    assert mu.shape == (5, 4) and model.policy.m_matrix(obs).shape == (5, 4, 4)
    np.testing.assert_allclose(model.policy.unscale_action(mu.detach().numpy().reshape(5, 2, 2)), actions, rtol=1e-6)
    assert model.policy.q_value(obs, mu.reshape(5, 2, 2)).shape == (5, 1)
    # An explicit noise in the action's shape, as a TD3 user would write it.
    noise = NormalActionNoise(np.zeros((2, 2)), 0.1 * np.ones((2, 2)))
    QuadQ("MlpPolicy", MatrixActionEnv(), seed=0, action_noise=noise, **TINY).learn(30)


def test_multi_dimensional_box_action_pid():
    class MatrixPointMassEnv(PointMassEnv):
        def __init__(self):
            super().__init__()
            self.action_space = spaces.Box(-2.0, 1.0, (1, 1), np.float32)

        def step(self, action):
            assert action.shape == (1, 1)
            return super().step(action[0])

    model = QuadQ("MultiInputPolicy", MatrixPointMassEnv(), seed=0, **TINY)
    assert model.policy.action_net == "pid"
    model.learn(40)
    assert model.predict(model.observation_space.sample(), deterministic=True)[0].shape == (1, 1)


# Unsupported spaces


@pytest.mark.parametrize("env_id", ["CartPole-v1", "FrozenLake-v1"])
def test_discrete_action_space_is_an_assertion_error_as_in_sb3(env_id):
    with pytest.raises(AssertionError):
        TD3("MlpPolicy", env_id)
    with pytest.raises(AssertionError, match="Box action space"):
        QuadQ("MlpPolicy", env_id)
    with pytest.raises(TypeError, match="Box action space"):
        QuadQ("MlpPolicy", env_id)
    env = gym.make(env_id)
    with pytest.raises(UnsupportedActionSpaceError):
        QuadQPolicy(env.observation_space, env.action_space, lambda _: 1e-3)


# Pre-training default and target update


@pytest.mark.parametrize(
    "kwargs, total, expected",
    [
        (dict(), 400, 30),  # a tenth of 300 gradient steps
        (dict(), 50_000, 1_000),  # the paper's 1000
        (dict(pretrain_steps=1_000), 400, 1_000),  # explicit: the paper's schedule on any budget
        (dict(pretrain_steps=0), 400, 0),
        (dict(train_freq=4, gradient_steps=2), 500, 20),  # 200 gradient steps
        (dict(train_freq=(1, "episode"), gradient_steps=-1), 500, 40),  # as many as env steps
        (dict(train_freq=(1, "episode"), gradient_steps=2), 500, 0),  # not known in advance
    ],
)
def test_auto_pretrain_steps(kwargs, total, expected):
    model = QuadQ("MlpPolicy", "Pendulum-v1", learning_starts=100, **kwargs)
    assert model.pretrain_steps == kwargs.get("pretrain_steps", "auto")
    model._setup_learn(total)
    assert model.pretrain_steps == expected


def test_auto_pretrain_steps_resolved_once_and_saved(tmp_path):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = QuadQ("MlpPolicy", env, seed=0, learning_starts=20, buffer_size=500, batch_size=16, train_freq=2)
    model.learn(140)
    # (140 − 20) env steps, 2 per vec step and 2 vec steps per rollout: 30 rollouts of one gradient step, a tenth.
    assert model._n_updates == 30 and model.pretrain_steps == 3
    model.learn(100, reset_num_timesteps=False)
    assert model.pretrain_steps == 3
    model.save(tmp_path / "model")
    assert QuadQ.load(tmp_path / "model").pretrain_steps == 3


def test_target_held_by_the_update_interval():
    """SB3 holds the target with ``tau=0``; QuadQ refuses it (no learning) and holds it with a long interval instead."""
    with pytest.raises(ValueError, match="tau"):
        QuadQ("MlpPolicy", "Pendulum-v1", tau=0.0)
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, tau=0.5, **{**TINY, "target_update_interval": 10**9})
    initial = [p.detach().clone() for p in model.q_net_target.parameters()]
    model.learn(60)
    assert all(th.equal(a, b) for a, b in zip(initial, model.q_net_target.parameters(), strict=True))


def test_identity_check():
    """SB3's tests/test_identity.py::test_continuous with TD3's settings (TD3 reaches 100 on seeds 0, 1, 2)."""
    env = IdentityEnvBox(eps=0.5)
    model = QuadQ("MlpPolicy", env, policy_kwargs=dict(net_arch=[64, 64]), seed=0, gamma=0.95, learning_rate=1e-3,
                  action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)))  # fmt: skip
    model.learn(400)
    evaluate_policy(model, env, n_eval_episodes=20, reward_threshold=90)


# The rest of SB3's interface


def test_get_and_set_parameters():
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, **TINY)
    model.learn(40)
    params = model.get_parameters()
    assert set(params) == {"policy", "policy.optimizer"}
    other = QuadQ("MlpPolicy", "Pendulum-v1", seed=1, **TINY)
    obs = np.zeros((2, 3), np.float32)
    assert not np.array_equal(model.predict(obs, deterministic=True)[0], other.predict(obs, deterministic=True)[0])
    other.set_parameters(params, exact_match=True)
    same_predictions(model, other, obs)
    for p, q in zip(model.q_net_target.parameters(), other.q_net_target.parameters(), strict=True):
        assert th.equal(p, q)
    with pytest.raises(ValueError):
        other.set_parameters({"policy": params["policy"]}, exact_match=True)


@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy"])
def test_policy_save_and_load(tmp_path, policy):
    env = image_env() if policy == "CnnPolicy" else PointMassEnv()
    policy_kwargs = dict(share_features_extractor=False, **CNN_KWARGS) if policy == "CnnPolicy" else None
    if policy == "MlpPolicy":
        policy = "MultiInputPolicy"
    model = QuadQ(policy, env, seed=0, policy_kwargs=policy_kwargs, **TINY)
    model.learn(40)
    model.policy.save(tmp_path / "policy.pth")
    loaded = type(model.policy).load(tmp_path / "policy.pth")
    assert type(loaded) is type(model.policy)
    assert loaded.action_net == model.policy.action_net
    assert loaded.share_features_extractor == model.policy.share_features_extractor
    obs = model.get_env().reset()
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_predict_takes_state_and_episode_start():
    model = QuadQ("MultiInputPolicy", PointMassEnv(), seed=0)
    obs = model.get_env().reset()
    action, state = model.predict(obs, state=None, episode_start=np.array([True]), deterministic=True)
    assert state is None
    np.testing.assert_array_equal(action, model.predict(obs, deterministic=True)[0])


def test_set_env_and_load_with_another_n_envs(tmp_path):
    """As TD3: ``set_env`` needs the same number of envs, ``load(path, env)`` takes another one."""
    for algo in (TD3, QuadQ):
        kwargs = dict(learning_starts=20, buffer_size=200, batch_size=16)
        model = algo("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1), seed=0, **kwargs)
        model.learn(30)
        with pytest.raises(AssertionError, match="number of environments"):
            model.set_env(make_vec_env("Pendulum-v1", n_envs=3))
        model.set_env(make_vec_env("Pendulum-v1", n_envs=1))
        model.save(tmp_path / "model")
        loaded = algo.load(tmp_path / "model", env=make_vec_env("Pendulum-v1", n_envs=3))
        assert loaded.n_envs == 3
        loaded.learn(30, reset_num_timesteps=False)
        assert loaded.num_timesteps == 60


def test_vec_normalize(tmp_path):
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=0), gamma=0.95)
    model = QuadQ("MlpPolicy", env, seed=0, **TINY)
    assert model.get_vec_normalize_env() is env
    model.learn(60)
    assert env.obs_rms.count > 1
    # Sampled through the VecNormalize statistics, as TD3 samples them.
    inds = np.arange(16)
    np.random.seed(0)
    batch = model.replay_buffer._get_samples(inds, env=env)
    np.random.seed(0)
    raw = model.replay_buffer._get_samples(inds)
    np.testing.assert_allclose(batch.observations.numpy(), env.normalize_obs(raw.observations.numpy()), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(batch.rewards.numpy(), env.normalize_reward(raw.rewards.numpy()), rtol=1e-5, atol=1e-6)
    model.save(tmp_path / "model")
    env.save(tmp_path / "vecnormalize.pkl")
    eval_env = VecNormalize.load(tmp_path / "vecnormalize.pkl", make_vec_env("Pendulum-v1", n_envs=1))
    eval_env.training, eval_env.norm_reward = False, False
    loaded = QuadQ.load(tmp_path / "model", env=eval_env)
    mean, _ = evaluate_policy(loaded, eval_env, n_eval_episodes=1)
    assert np.isfinite(mean)


def test_her_replay_buffer_with_a_goal_env(tmp_path):
    """NAF with hindsight relabelling: BitFlippingEnv's continuous variant, as in SB3's test_her."""
    env = BitFlippingEnv(n_bits=4, continuous=True)
    model = QuadQ("MultiInputPolicy", env, seed=0, replay_buffer_class=HerReplayBuffer,
                  replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future"),
                  policy_kwargs=dict(net_arch=[16]), **{**TINY, "learning_starts": 30})  # fmt: skip
    assert model.policy.action_net == "mlp"
    model.learn(80)
    assert isinstance(model.replay_buffer, HerReplayBuffer)
    model.save(tmp_path / "model")
    loaded = QuadQ.load(tmp_path / "model", env=model.get_env())
    same_predictions(model, loaded, model.get_env().reset())
    assert model.predict(env.reset()[0], deterministic=True)[0].shape == (4,)


def test_callbacks(tmp_path):
    class StopAfter(BaseCallback):
        def __init__(self, n_calls):
            super().__init__()
            self.limit = n_calls

        def _on_step(self):
            return self.n_calls < self.limit

    eval_env = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    callbacks = CallbackList(
        [
            EvalCallback(eval_env, n_eval_episodes=1, eval_freq=20, log_path=str(tmp_path), verbose=0),
            CheckpointCallback(save_freq=25, save_path=str(tmp_path / "ckpt"), save_replay_buffer=True),
            StopAfter(50),
        ]
    )
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, **TINY)
    model.learn(1_000, callback=callbacks)
    assert model.num_timesteps == 50, "a callback returning False stops training"
    assert len(np.load(tmp_path / "evaluations.npz")["timesteps"]) == 2
    assert sorted(p.name for p in (tmp_path / "ckpt").glob("*.zip")) == ["rl_model_25_steps.zip", "rl_model_50_steps.zip"]
    assert isinstance(QuadQ.load(tmp_path / "ckpt" / "rl_model_50_steps.zip"), QuadQ)

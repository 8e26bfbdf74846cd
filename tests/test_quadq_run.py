"""QuadQ runs with every standard SB3 off-policy argument, and its training mechanics (in the style of SB3's test_run)."""

import glob
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import PointMassEnv
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnvBox
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch.nn import functional as F

from sb3_quadq import QuadQ
from sb3_quadq.quadq import NonFiniteTrainingError
from sb3_quadq.quadq.buffers import FlatDictNStepReplayBuffer

FAST = dict(learning_starts=50, buffer_size=1000, pretrain_steps=20, target_update_interval=50)
NORMAL_NOISE = NormalActionNoise(np.zeros(1), np.ones(1))


def params(model, name):
    return [p.detach().clone() for p in model.q_net.sub_network_parameters(name)]


def same(a, b):
    return all(th.equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "IdentityEnvBox"])
def test_run_box(env_id):
    env = IdentityEnvBox(ep_length=20) if env_id == "IdentityEnvBox" else env_id
    model = QuadQ("QuadQPolicy", env, seed=0, **FAST)
    model.learn(200)
    assert model.policy.action_net == "mlp"
    assert isinstance(model.action_noise, NormalActionNoise), "Gaussian exploration on μ by default"


def test_run_dict_pid(point_mass_env):
    model = QuadQ("MultiInputPolicy", point_mass_env, seed=0, **FAST)
    model.learn(200)
    assert model.policy.action_net == "pid"
    model = QuadQ("QuadQPolicy", point_mass_env, seed=0, policy_kwargs=dict(action_net="mlp"), **FAST)
    model.learn(100)
    assert model.policy.action_net == "mlp"


def test_n_envs(point_mass_env):
    vec_env = make_vec_env(PointMassEnv, n_envs=3, seed=0)
    model = QuadQ("QuadQPolicy", vec_env, seed=0, train_freq=2, gradient_steps=-1, **FAST)
    model.learn(300)
    assert model.num_timesteps >= 300
    obs = vec_env.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (3, 1)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(learning_rate=lambda progress: 1e-3 * progress),
        dict(action_noise=OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.2 * np.ones(1))),
        dict(exploration_noise_std=0.0),
        dict(train_freq=(1, "episode"), gradient_steps=-1),
        dict(loss="huber", max_grad_norm=1.0),
        dict(tau=0.01),
        dict(n_steps=3),
        dict(replay_buffer_class=ReplayBuffer, replay_buffer_kwargs=dict(handle_timeout_termination=True)),
        dict(optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False)),
        dict(policy_kwargs=dict(net_arch=dict(m=[32], value=[64, 64], mu=[32, 32]), activation_fn=th.nn.Tanh)),
        dict(policy_kwargs=dict(m_structure="diagonal", optimizer_class=th.optim.RMSprop, optimizer_kwargs={})),
    ],
)
def test_run_arguments(kwargs):
    args = {**FAST, **kwargs}
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, **args)
    model.learn(300)
    if "action_noise" in kwargs:
        assert model.action_noise is kwargs["action_noise"]
    if kwargs.get("exploration_noise_std") == 0.0:
        assert model.action_noise is None


def test_learning_rate_schedule_applied():
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, learning_rate=lambda progress: 1e-3 * progress, **FAST)
    model.learn(400)
    lr = model.policy.optimizer.param_groups[0]["lr"]
    assert 0 <= lr < 1e-3 * 0.01  # progress remaining is ~0 at the end


def test_tensorboard_logging(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = QuadQ("QuadQPolicy", PointMassEnv(), seed=0, tensorboard_log=str(tmp_path), **FAST)
    model.learn(300, tb_log_name="run", log_interval=1)
    events = glob.glob(str(tmp_path / "run_1" / "events.*"))
    assert events
    accumulator = EventAccumulator(events[0])
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    for tag in ("train/loss", "train/value_mean", "train/m_eigenvalue_mean", "train/pretraining", "train/learning_rate"):
        assert tag in tags, tag
    assert all(event.value < 0 for event in accumulator.Scalars("train/m_eigenvalue_mean"))


@pytest.mark.parametrize("m_structure", ["full", "diagonal"])
def test_train_stats_are_their_formulas(m_structure):
    """The logged train/ values of one batch, recomputed: mean Q and V, mean eigenvalue of M, μ saturated, penalty."""
    model = QuadQ("QuadQPolicy", "RampMergeJoint-v0", seed=0, policy_kwargs=dict(m_structure=m_structure), **FAST)
    model.learn(100)
    batch = model.replay_buffer.sample(32)
    out = model.q_net(batch.observations, batch.actions)
    out["mu"] = th.cat([out["mu"][:4].sign(), out["mu"][4:]]).detach()  # 4 of the 32 actions saturated (times 2 dims)
    recorded = {}
    model.logger.record = lambda key, value, exclude=None: recorded.__setitem__(key, value)
    for penalty in (None, th.tensor(0.25)):
        model._record_train_stats(1.5, out, penalty, pretraining=False)
        m_eigenvalues = th.linalg.eigvalsh(model.q_net.m_from_l(out["l"]))
        expected = {"train/loss": 1.5, "train/q_mean": out["q"].mean().item(), "train/value_mean": out["value"].mean().item(),
                    "train/m_eigenvalue_mean": m_eigenvalues.mean().item(), "train/mu_saturated_fraction": 8 / 64,
                    "train/mu_bound_penalty": 0.0 if penalty is None else 0.25, "train/pretraining": 0}  # fmt: skip
        assert {key: recorded[key] for key in expected} == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("mu_smoothness_coef", [0.0, 1.0])
def test_pretraining_freezes_mu_then_trains_everything(point_mass_env, mu_smoothness_coef):
    model = QuadQ("QuadQPolicy", point_mass_env, seed=0, learning_starts=64, pretrain_steps=30, target_update_interval=1000,
                  mu_smoothness_coef=mu_smoothness_coef)  # fmt: skip
    model.learn(64)  # fills the buffer, no update yet
    mu_heads = ("a_max", "beta_sen", "t_trs")
    before = {name: params(model, name) for name in (*mu_heads, "m", "value")}
    model.train(gradient_steps=30, batch_size=32)
    assert model._n_updates == 30 and not model.pretraining
    for name in mu_heads:
        assert same(before[name], params(model, name)), f"{name} changed during pre-training"
    for name in ("m", "value"):
        assert not same(before[name], params(model, name)), f"{name} was not trained during pre-training"
    model.train(gradient_steps=5, batch_size=32)
    for name in mu_heads:
        assert not same(before[name], params(model, name)), f"{name} frozen after pre-training"


def target_params(model):
    return [p.detach().clone() for p in model.q_net_target.parameters()]


def test_hard_target_update_only_at_interval():
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, learning_starts=64, pretrain_steps=0, target_update_interval=10)
    model.learn(64)
    initial = target_params(model)
    model.train(gradient_steps=9, batch_size=32)
    assert same(initial, target_params(model))
    model.train(gradient_steps=1, batch_size=32)
    online = [p.detach() for p in model.q_net.parameters()]
    assert same(online, target_params(model))
    assert not same(initial, target_params(model))


def test_polyak_target_update():
    tau = 0.1
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, learning_starts=64, pretrain_steps=0, tau=tau)
    assert model.target_update_interval == 1
    model.learn(64)
    old_target = target_params(model)
    model.train(gradient_steps=1, batch_size=32)
    for old, new_online, new_target in zip(old_target, model.q_net.parameters(), model.q_net_target.parameters(), strict=True):
        assert th.allclose(new_target, (1 - tau) * old + tau * new_online.detach(), atol=1e-6)


def test_td_target_formula():
    """y = r + γ (1 − done) V_target(s'), not r + γ·mask + V (a known NAF implementation bug)."""
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, gamma=0.9)
    obs = th.randn(4, 3)
    next_obs = th.randn(4, 3)
    rewards = th.tensor([[1.0], [-2.0], [0.5], [0.0]])
    dones = th.tensor([[0.0], [1.0], [0.0], [1.0]])
    batch = ReplayBufferSamples(obs, th.zeros(4, 1), next_obs, dones, rewards)
    with th.no_grad():
        next_value = model.q_net_target.state_value(next_obs)
    expected = rewards + 0.9 * (1 - dones) * next_value
    assert th.allclose(model.td_target(batch), expected)
    assert th.allclose(model.td_target(batch)[dones.bool().flatten()], rewards[dones.bool().flatten()])


def test_non_finite_loss_stops_training():
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, learning_starts=32, pretrain_steps=0)
    model.learn(32)
    model.replay_buffer.rewards[:] = np.nan
    before = [p.detach().clone() for p in model.q_net.parameters()]
    with pytest.raises(NonFiniteTrainingError, match=r"gradient step 1;.*TD target"):
        model.train(gradient_steps=1, batch_size=16)
    assert same(before, [p.detach() for p in model.q_net.parameters()]), "the NaN update must not be applied"


def test_non_finite_network_output_named():
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, learning_starts=32, pretrain_steps=0)
    model.learn(32)
    with th.no_grad():
        model.q_net.head_nets[0].layers()[-1][1].fill_(float("inf"))
    with pytest.raises(NonFiniteTrainingError, match=r"Q\(s,a\)"):
        model.train(gradient_steps=1, batch_size=16)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(pretrain_steps=-1), ValueError, "pretrain_steps"),
        (dict(pretrain_steps=1.5), ValueError, "pretrain_steps"),
        (dict(target_update_interval=0), ValueError, "target_update_interval"),
        (dict(gamma=1.5), ValueError, "gamma"),
        (dict(gamma=-0.1), ValueError, "gamma"),
        (dict(tau=0.0), ValueError, "tau"),
        (dict(loss="l1"), ValueError, "loss"),
        (dict(max_grad_norm=0.0), ValueError, "max_grad_norm"),
        (dict(mu_smoothness_coef=-0.1), ValueError, "mu_smoothness_coef"),
        (dict(mu_smoothness_coef=float("nan")), ValueError, "mu_smoothness_coef"),
        (dict(exploration_noise_std=-1.0), ValueError, "exploration_noise_std"),
        (dict(exploration_noise_final_std=-0.1), ValueError, "exploration_noise_final_std"),
        (dict(exploration_noise_final_std=0.05, exploration_fraction=0.0), ValueError, "exploration_fraction"),
        (dict(exploration_noise_final_std=0.05, action_noise=NORMAL_NOISE), ValueError, "cannot be combined with action"),
        (dict(policy_kwargs=dict(action_net="pid")), ValueError, "control_error"),
        (dict(policy_kwargs=dict(action_net="linear")), ValueError, "action_net must be one of"),
        (dict(policy_kwargs=dict(m_structure="banded")), ValueError, "m_structure"),
        (dict(policy_kwargs=dict(net_arch="big")), TypeError, "net_arch"),
    ],
)
def test_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        QuadQ("QuadQPolicy", "Pendulum-v1", **kwargs)


def test_discrete_action_space_rejected():
    with pytest.raises(TypeError, match="Box action space"):
        QuadQ("QuadQPolicy", "CartPole-v1")


def test_same_seed_same_parameters():
    def run():
        model = QuadQ("QuadQPolicy", PointMassEnv(), seed=3, **FAST)
        model.learn(300)
        return [p.detach().clone() for p in model.q_net.parameters()]

    first, second = run(), run()
    assert same(first, second)


@pytest.mark.parametrize("env_factory", [lambda: gym.make("Pendulum-v1"), PointMassEnv])
def test_predict_shapes_and_bounds(env_factory):
    env = env_factory()
    model = QuadQ("QuadQPolicy", env, seed=0)
    obs, _ = env.reset(seed=0)
    action, state = model.predict(obs, deterministic=True)
    assert state is None
    assert action.shape == env.action_space.shape
    assert env.action_space.contains(action)
    batch = {key: np.stack([value] * 5) for key, value in obs.items()} if isinstance(obs, dict) else np.stack([obs] * 5)
    actions, _ = model.predict(batch, deterministic=True)
    assert actions.shape == (5, *env.action_space.shape)
    np.testing.assert_allclose(actions[0], action, rtol=1e-6)
    # predict is μ(s) unscaled to the env's bounds
    mu = model.policy.mu(batch).detach().numpy()
    np.testing.assert_allclose(model.policy.unscale_action(mu), actions, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("env_factory", [PointMassEnv, lambda: gym.make("RampMerge-v1")])
def test_n_step_returns_on_dict_observations(env_factory):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # neither SB3's Dict assertion nor its "n_steps is ignored" warning
        model = QuadQ("QuadQPolicy", env_factory(), seed=0, n_steps=3, gamma=0.9, **FAST)
    buffer = model.replay_buffer
    assert isinstance(buffer, FlatDictNStepReplayBuffer) and (buffer.n_steps, buffer.gamma) == (3, 0.9)
    model.learn(200)
    assert model._n_updates == 150
    np.random.seed(0)
    batch = buffer.sample(1_000)  # of 200 transitions: every window is in it
    full = th.isclose(batch.discounts, th.tensor(0.9**3))
    assert full.any() and (~full).any()  # 3-step windows, and windows cut by the end of an episode
    with th.no_grad():
        next_value = model.q_net_target.state_value(batch.next_observations)
    expected = batch.rewards + (1 - batch.dones) * batch.discounts * next_value
    assert th.allclose(model.td_target(batch), expected)
    one_step_discount = batch.rewards + (1 - batch.dones) * 0.9 * next_value
    assert not th.allclose(model.td_target(batch), one_step_discount)  # γ^K, not γ


def test_twin_value_td_target_is_the_minimum_computed_by_hand():
    """y = r + γ (1 − d) min(V_1'(s'), V_2'(s')), each V' evaluated here from its own weights."""
    model = QuadQ("MlpPolicy", "Pendulum-v1", seed=0, gamma=0.9, policy_kwargs=dict(twin_value=True))
    next_obs = th.randn(64, 3)
    rewards, dones = th.randn(64, 1), (th.rand(64, 1) < 0.3).float()
    batch = ReplayBufferSamples(th.randn(64, 3), th.zeros(64, 1), next_obs, dones, rewards)
    values = []
    for name in ("value", "value_2"):
        w0, w1, w2, b0, b1, b2 = model.q_net_target.sub_network_parameters(name)
        hidden = th.relu(th.relu(next_obs @ w0 + b0) @ w1 + b1)
        values.append((hidden @ w2 + b2)[:, :1])
    assert not th.allclose(values[0], values[1])  # two heads, two values: the minimum matters
    expected = rewards + 0.9 * (1 - dones) * th.minimum(*values)
    assert th.allclose(model.td_target(batch), expected, atol=1e-6)


def test_twin_value_trains_both_heads_on_the_summed_loss(point_mass_env):
    model = QuadQ("QuadQPolicy", point_mass_env, seed=0, learning_starts=64, pretrain_steps=0,
                  policy_kwargs=dict(twin_value=True))  # fmt: skip
    model.learn(64)
    q, target = th.randn(32, 2), th.randn(32, 1)
    assert th.allclose(model.td_loss(q, target), F.mse_loss(q[:, :1], target) + F.mse_loss(q[:, 1:], target))
    before = {name: params(model, name) for name in ("value", "value_2")}
    model.train(gradient_steps=5, batch_size=32)
    for name in ("value", "value_2"):
        assert not same(before[name], params(model, name)), f"{name} was not trained"


def test_levers_off_train_as_the_defaults():
    """Every sample-efficiency option passed at its default value: the same weights as not passing it."""

    def run(**kwargs):
        model = QuadQ("QuadQPolicy", PointMassEnv(), seed=3, **FAST, **kwargs)
        model.learn(300)
        return [p.detach().clone() for p in model.q_net.parameters()]

    levers_off = dict(n_steps=1, gradient_steps=1, exploration_noise_final_std=None, policy_kwargs=dict(twin_value=False),
                      mu_smoothness_coef=0.0)  # fmt: skip
    assert same(run(), run(**levers_off))


@pytest.mark.parametrize("n_envs", [1, 2])
def test_exploration_noise_decays_linearly_over_the_fraction(n_envs):
    """σ goes from 0.4 to 0.1 over the first half of learn(200), then stays at 0.1."""
    seen = {}

    class RecordStd(BaseCallback):
        def _on_step(self):
            noise = self.model.action_noise
            noises = noise.noises if n_envs > 1 else [noise]
            seen[self.num_timesteps] = [float(n._sigma[0]) for n in noises]
            return True

    env = make_vec_env(PointMassEnv, n_envs=n_envs, seed=0)
    model = QuadQ("QuadQPolicy", env, seed=0, exploration_noise_std=0.4, exploration_noise_final_std=0.1,
                  exploration_fraction=0.5, **FAST)  # fmt: skip
    model.learn(200, callback=RecordStd())
    # The action of step t (num_timesteps = t · n_envs at its callback) drew noise of σ(progress after step t − 1).
    expected = {n_envs: 0.4, 50: 0.4 - 0.3 * (50 - n_envs) / 100, 100: 0.1 + 0.3 * n_envs / 100, 150: 0.1, 200: 0.1}
    for timestep, std in expected.items():
        assert seen[timestep] == pytest.approx([std] * n_envs), timestep
    seen.clear()
    model.learn(100, callback=RecordStd())  # a second call decays again from the initial std
    assert seen[n_envs] == pytest.approx([0.4] * n_envs)
    assert seen[50] == pytest.approx([0.4 - 0.3 * (50 - n_envs) / 50] * n_envs)


def test_exploration_noise_constant_by_default():
    model = QuadQ("QuadQPolicy", PointMassEnv(), seed=0, exploration_noise_std=0.3, **FAST)
    model.learn(100)
    assert model.exploration_noise_schedule is None and model.action_noise._sigma.tolist() == [0.3]


def test_several_gradient_steps_per_env_step():
    """train_freq=1, gradient_steps=4: four updates per step after learning_starts; "auto" pre-trains a tenth of them."""
    model = QuadQ("QuadQPolicy", PointMassEnv(), seed=0, learning_starts=100, train_freq=1, gradient_steps=4)
    model.learn(300)
    assert model._n_updates == 4 * (300 - 100)
    assert model.pretrain_steps == 80 and not model.pretraining


@pytest.mark.parametrize("env_factory", [lambda: gym.make("Pendulum-v1"), PointMassEnv, lambda: gym.make("RampMerge-v1")])
def test_mu_smoothness_is_the_mean_distance_computed_by_hand(env_factory):
    """L_T = mean_i ‖μ(s_i) − μ(s'_i)‖₂ over a replay batch, μ from every head (as acting computes it)."""
    model = QuadQ("QuadQPolicy", env_factory(), seed=0, mu_smoothness_coef=1.0, **FAST)
    model.learn(100)
    batch = model.replay_buffer.sample(32)
    with th.no_grad():
        mu, mu_next = model.q_net.mu(batch.observations), model.q_net.mu(batch.next_observations)
        expected = th.sqrt(((mu - mu_next) ** 2).sum(dim=1)).mean()
        assert expected > 0
        assert th.allclose(model.mu_smoothness(mu, batch.next_observations), expected, rtol=1e-5)


def test_mu_smoothness_trains_a_smoother_mu():
    """The same replay data, the same updates but for λ_T: with it, μ changes less from each s to its s'."""

    def smoothness_after_training(coef):
        model = QuadQ("QuadQPolicy", PointMassEnv(), seed=0, learning_starts=500, pretrain_steps=0, exploration_noise_std=0.5,
                      mu_smoothness_coef=coef)  # fmt: skip
        model.learn(500)  # the buffer only: no update yet, the same transitions for both
        before = params(model, "a_max")
        model.train(gradient_steps=300, batch_size=64)
        assert not same(before, params(model, "a_max"))
        data = model.replay_buffer._get_samples(np.arange(500))
        with th.no_grad():
            step_changes = model.q_net.mu(data.observations) - model.q_net.mu(data.next_observations)
        return th.linalg.vector_norm(step_changes, dim=1).mean()

    assert smoothness_after_training(3.0) < 0.5 * smoothness_after_training(0.0)


def test_mu_smoothness_logged(tmp_path):
    from stable_baselines3.common.logger import configure

    model = QuadQ("QuadQPolicy", PointMassEnv(), seed=0, mu_smoothness_coef=0.5, **FAST)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(200)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0]
    assert "train/mu_smoothness" in header.split(","), header

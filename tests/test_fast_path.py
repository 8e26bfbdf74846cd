"""The training fast path changes no result: each optimisation off gives bit-identical weights (same CPU, same batch)."""

import contextlib
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer
from stable_baselines3.common.torch_layers import CombinedExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import sb3_quadq.envs  # noqa: F401
from sb3_quadq import QuadQ
from sb3_quadq.quadq import quadq as quadq_module
from sb3_quadq.quadq.buffers import FlatDictNStepReplayBuffer, FlatDictObs, FlatDictReplayBuffer
from sb3_quadq.quadq.policies import StackedMLP
from sb3_quadq.quadq.quadq import flush_denormals, fused_adam_step

# Each optimisation, and how to turn it off.
OPTIMISATIONS = {
    "flat replay buffer": lambda mp, kwargs: kwargs.update(replay_buffer_class=DictReplayBuffer),
    "fused Adam kernel called directly": lambda mp, kwargs: mp.setattr(quadq_module, "fused_adam_step", lambda opt: False),
    "flushed denormals": lambda mp, kwargs: mp.setattr(quadq_module, "flush_denormals", contextlib.nullcontext),
    "flat observations to act": lambda mp, kwargs: kwargs.update(_flat_observations=False),
    "mode switches without module walks": lambda mp, kwargs: kwargs.update(_plain_train_modules=None),
    "eq. 6-7 without the ops that multiply by 1 or add 0": lambda mp, kwargs: kwargs.update(_every_pid_op=True),
    "weight views made once for acting and the target": lambda mp, kwargs: mp.setattr(
        StackedMLP, "_plain_layers", lambda self, select: _sliced(self.layers(self.flat.detach()), select)
    ),
    "head outputs by one unbind": lambda mp, kwargs: mp.setattr(
        StackedMLP, "_outputs", lambda self, out, indices: [out[j, :, : self.out_dims[k]] for j, k in enumerate(indices)]
    ),
}


def _sliced(layers, select):
    return layers if select is None else [(weight[select], bias[select]) for weight, bias in layers]


def _train(env_id: str, **kwargs) -> QuadQ:
    policy_attributes = {key: kwargs.pop(key) for key in ("_flat_observations", "_plain_train_modules") if key in kwargs}
    every_pid_op = kwargs.pop("_every_pid_op", False)
    model = QuadQ("QuadQPolicy", env_id, learning_starts=100, buffer_size=5_000, gamma=0.99, seed=4, **kwargs)
    for q_net in (model.q_net, model.q_net_target) if every_pid_op else ():
        assert q_net.full_rate  # every rate term kept (and LaneChange-v0's box is centred on zero, RampMerge-v1's not)
        q_net.zero_centred = q_net.full_rate = False
    if "_flat_observations" in policy_attributes:
        model.policy.flat_observations = policy_attributes["_flat_observations"]
    if "_plain_train_modules" in policy_attributes:
        model.policy._plain_train_modules = None
    model.learn(500)
    return model


def _state(model: QuadQ) -> list[th.Tensor]:
    optimizer_state = [t for state in model.policy.optimizer.state.values() for t in state.values()]
    return [*model.policy.state_dict().values(), *optimizer_state]


@pytest.fixture(scope="module")
def fast_models():
    return {env_id: _train(env_id) for env_id in ("RampMerge-v1", "Pendulum-v1")}


@pytest.mark.parametrize("env_id", ["RampMerge-v1", "Pendulum-v1"])
@pytest.mark.parametrize("name", list(OPTIMISATIONS))
def test_each_optimisation_changes_no_weight(fast_models, monkeypatch, env_id, name):
    if env_id == "Pendulum-v1" and name in ("flat replay buffer", "flat observations to act"):
        pytest.skip("a Box observation has no Dict path")
    if env_id == "Pendulum-v1" and name.startswith("eq. 6-7"):
        pytest.skip("the MLP action network has no eq. 6-7")
    kwargs: dict = {}
    OPTIMISATIONS[name](monkeypatch, kwargs)
    slow = _train(env_id, **kwargs)
    fast = fast_models[env_id]
    assert fast._n_updates == slow._n_updates == 400
    fast_state, slow_state = _state(fast), _state(slow)
    assert len(fast_state) == len(slow_state)
    assert all(th.equal(a, b) for a, b in zip(fast_state, slow_state, strict=True))


def test_eq_6_7_on_a_box_centred_on_zero_changes_no_weight():
    fast, slow = _train("LaneChange-v0"), _train("LaneChange-v0", _every_pid_op=True)
    assert fast.q_net.zero_centred and not slow.q_net.zero_centred
    assert all(th.equal(a, b) for a, b in zip(_state(fast), _state(slow), strict=True))


def test_the_comparison_sees_a_change(fast_models):
    other = _state(_train("RampMerge-v1", learning_rate=1.1e-3))
    assert not all(th.equal(a, b) for a, b in zip(_state(fast_models["RampMerge-v1"]), other, strict=True))


def test_the_fast_path_is_on_for_the_driving_tasks(fast_models):
    model = fast_models["RampMerge-v1"]
    assert isinstance(model.replay_buffer, FlatDictReplayBuffer)
    assert model.policy.flat_observations and model.policy._plain_train_modules is not None
    assert not fast_models["Pendulum-v1"].policy.flat_observations


def _dict_space() -> spaces.Dict:
    return spaces.Dict({"a": spaces.Box(-1, 1, (2, 3), np.float32), "b": spaces.Box(-1, 1, (4,), np.float32)})


def _filled(buffer_class, space, n=50, seed=0):
    rng = np.random.default_rng(seed)
    buffer = buffer_class(100, space, spaces.Box(-1, 1, (1,), np.float32), device="cpu", n_envs=2)
    for _ in range(n):
        obs = {key: rng.standard_normal((2, *s.shape)).astype(np.float32) for key, s in space.spaces.items()}
        next_obs = {key: rng.standard_normal((2, *s.shape)).astype(np.float32) for key, s in space.spaces.items()}
        buffer.add(obs, next_obs, rng.uniform(-1, 1, (2, 1)), rng.standard_normal(2), rng.uniform(size=2) < 0.1,
                   [{"TimeLimit.truncated": bool(rng.uniform() < 0.5)}, {}])  # fmt: skip
    return buffer


def _assert_same_samples(flat, dict_buffer, env=None):
    np.random.seed(7)
    a = flat.sample(32, env=env)
    np.random.seed(7)
    b = dict_buffer.sample(32, env=env)
    for name in ("observations", "next_observations"):
        x, y = getattr(a, name), getattr(b, name)
        assert list(x) == list(y)
        assert all(th.equal(x[key], y[key]) for key in y)
    for name in ("actions", "rewards", "dones"):
        assert th.equal(getattr(a, name), getattr(b, name))
    return a


def test_flat_buffer_samples_what_the_dict_buffer_samples():
    space = _dict_space()
    sample = _assert_same_samples(_filled(FlatDictReplayBuffer, space), _filled(DictReplayBuffer, space))
    obs = sample.observations
    assert isinstance(obs, FlatDictObs) and obs["a"].shape == (32, 2, 3) and obs.flat.shape == (32, 10)
    # The flat tensor is exactly what CombinedExtractor computes from the dict.
    assert th.equal(CombinedExtractor(space)(dict(obs)), obs.flat)


def test_flat_buffer_keys_are_views_and_survive_pickling(tmp_path):
    buffer = _filled(FlatDictReplayBuffer, _dict_space())
    assert np.shares_memory(buffer.observations["a"], buffer.flat_observations)
    restored = pickle.loads(pickle.dumps(buffer))
    assert np.shares_memory(restored.observations["b"], restored.flat_observations)
    assert np.array_equal(restored.observations["a"], buffer.observations["a"])
    restored.observations["b"][0] = 5.0
    assert (restored.flat_observations[0, :, 6:] == 5.0).all()


def test_flat_buffer_with_vec_normalize_samples_as_the_dict_buffer():
    space = _dict_space()
    env = gym.make("RampMerge-v1")
    env.observation_space = space
    vec_normalize = VecNormalize(DummyVecEnv([lambda: env]), norm_obs_keys=["a", "b"])
    vec_normalize.obs_rms["a"].mean[:] = 0.3
    _assert_same_samples(_filled(FlatDictReplayBuffer, space), _filled(DictReplayBuffer, space), env=vec_normalize)


@pytest.mark.parametrize(
    "space",
    [
        spaces.Dict({"a": spaces.Box(-1, 1, (2,), np.float64)}),
        spaces.Dict({"image": spaces.Box(0, 255, (32, 32, 3), np.uint8)}),
        spaces.Box(-1, 1, (2,), np.float32),
    ],
)
def test_flat_buffer_refuses_what_it_cannot_store(space):
    with pytest.raises(ValueError, match="FlatDictReplayBuffer needs a Dict observation space of float32 Boxes"):
        FlatDictReplayBuffer(10, space, spaces.Box(-1, 1, (1,), np.float32))


def _n_step_pair(n_adds: int, n_steps: int = 3, gamma: float = 0.9):
    """The same transitions in the flat Dict n-step buffer and in SB3's NStepReplayBuffer on the flattened Box."""
    space = _dict_space()
    box = spaces.Box(-1, 1, (10,), np.float32)
    kwargs = dict(device="cpu", n_envs=2, n_steps=n_steps, gamma=gamma)
    flat = FlatDictNStepReplayBuffer(20, space, spaces.Box(-1, 1, (1,), np.float32), **kwargs)
    reference = NStepReplayBuffer(20, box, spaces.Box(-1, 1, (1,), np.float32), **kwargs)
    rng = np.random.default_rng(3)
    for _ in range(n_adds):
        obs = {key: rng.standard_normal((2, *s.shape)).astype(np.float32) for key, s in space.spaces.items()}
        next_obs = {key: rng.standard_normal((2, *s.shape)).astype(np.float32) for key, s in space.spaces.items()}
        # An episode ends in about one step in four, half of the ends are timeouts (done and TimeLimit.truncated).
        dones = rng.uniform(size=2) < 0.25
        infos = [{"TimeLimit.truncated": bool(done and rng.uniform() < 0.5)} for done in dones]
        actions, rewards = rng.uniform(-1, 1, (2, 1)), rng.standard_normal(2)
        flat.add(obs, next_obs, actions, rewards, dones, infos)
        as_box = [np.concatenate([o[key].reshape(2, -1) for key in space.spaces], axis=1) for o in (obs, next_obs)]
        reference.add(*as_box, actions, rewards, dones, infos)
    return flat, reference


@pytest.mark.parametrize("n_adds", [12, 47])  # the buffer (20 steps) part filled, and wrapped around twice
def test_flat_n_step_buffer_samples_what_sb3s_n_step_buffer_samples(n_adds):
    flat, reference = _n_step_pair(n_adds)
    np.random.seed(7)
    a = flat.sample(256)
    np.random.seed(7)
    b = reference.sample(256)
    assert isinstance(a.observations, FlatDictObs) and isinstance(a.next_observations, FlatDictObs)
    assert th.equal(a.observations.flat, b.observations) and th.equal(a.next_observations.flat, b.next_observations)
    for name in ("actions", "rewards", "dones", "discounts"):
        assert th.equal(getattr(a, name), getattr(b, name)), name
    # The batch has full windows, windows cut by an episode's end (done = 1) and cut by a timeout (done = 0).
    full = th.isclose(a.discounts, th.tensor(0.9**3))
    assert full.any() and (~full & (a.dones == 1)).any() and (~full & (a.dones == 0)).any()
    assert set(np.round(a.discounts.flatten().tolist(), 5)) == {0.9, 0.81, 0.729}  # γ^K, K = 1, 2, 3
    np.testing.assert_array_equal(flat.timeouts, reference.timeouts)  # the newest step's timeout restored after


def test_flat_n_step_buffer_survives_pickling_and_normalises_each_key():
    flat, _ = _n_step_pair(30)
    restored = pickle.loads(pickle.dumps(flat))
    assert restored.n_steps == 3 and restored.gamma == 0.9
    assert np.shares_memory(restored.observations["b"], restored.flat_observations)
    env = gym.make("RampMerge-v1")
    env.observation_space = _dict_space()
    vec_normalize = VecNormalize(DummyVecEnv([lambda: env]), norm_obs_keys=["a", "b"], norm_reward=False)
    vec_normalize.obs_rms["a"].mean[:] = 0.3
    vec_normalize.obs_rms["b"].var[:] = 4.0
    np.random.seed(2)
    raw = restored.sample(16)
    np.random.seed(2)
    normalized = restored.sample(16, env=vec_normalize)
    for name in ("observations", "next_observations"):
        expected = vec_normalize.normalize_obs({key: value.numpy() for key, value in getattr(raw, name).items()})
        for key in ("a", "b"):
            np.testing.assert_array_equal(getattr(normalized, name)[key].numpy(), expected[key])
    for name in ("rewards", "dones", "discounts"):
        assert th.equal(getattr(raw, name), getattr(normalized, name))


def test_quadq_keeps_the_dict_buffer_for_other_dict_spaces():
    env = gym.make("RampMerge-v1")
    model = QuadQ("QuadQPolicy", env, replay_buffer_class=DictReplayBuffer)
    assert type(model.replay_buffer) is DictReplayBuffer


def test_flat_observations_to_act_match_sb3s(fast_models):
    policy = fast_models["RampMerge-v1"].policy
    env = gym.make("RampMerge-v1")
    obs, _ = env.reset(seed=3)
    for observation in (obs, {key: np.stack([value, value + 1]) for key, value in obs.items()}):
        fast, fast_vectorized = policy.obs_to_tensor(observation)
        policy.flat_observations = False
        try:
            slow, slow_vectorized = policy.obs_to_tensor(observation)
            slow_action = policy.predict(observation)[0]
        finally:
            policy.flat_observations = True
        assert isinstance(fast, FlatDictObs) and fast_vectorized == slow_vectorized
        assert all(th.equal(fast[key], slow[key]) for key in slow)
        assert np.array_equal(policy.predict(observation)[0], slow_action)
    assert policy.predict(obs)[0].shape == (1,)


def test_mode_switches_set_every_module():
    model = QuadQ("QuadQPolicy", "RampMerge-v1")
    model.policy.set_training_mode(False)
    assert not any(module.training for module in model.policy.q_net.modules())
    model.policy.set_training_mode(True)
    assert all(module.training for module in model.policy.q_net.modules())


def _adam_pair(**kwargs):
    params = [th.nn.Parameter(th.randn(50)), th.nn.Parameter(th.randn(3, 4))]
    twins = [th.nn.Parameter(p.detach().clone()) for p in params]
    return (params, th.optim.Adam(params, lr=1e-2, **kwargs)), (twins, th.optim.Adam(twins, lr=1e-2, **kwargs))


@pytest.mark.parametrize("kwargs", [dict(fused=True), dict(fused=True, weight_decay=0.1)])
def test_fused_adam_step_is_adams_step(kwargs):
    (params, optimizer), (twins, reference) = _adam_pair(**kwargs)
    generator = th.Generator().manual_seed(0)
    used = []
    for _ in range(20):
        for p, q in zip(params, twins, strict=True):
            p.grad = th.randn(p.shape, generator=generator)
            q.grad = p.grad.clone()
        used.append(fused_adam_step(optimizer))
        if not used[-1]:
            optimizer.step()
        reference.step()
    assert used == [False] + [True] * 19  # the first step creates the state
    assert all(th.equal(p, q) for p, q in zip(params, twins, strict=True))
    for p, q in zip(params, twins, strict=True):
        assert all(th.equal(a, b) for a, b in zip(optimizer.state[p].values(), reference.state[q].values(), strict=True))


@pytest.mark.parametrize("kwargs", [dict(), dict(fused=True, amsgrad=True), dict(foreach=True)])
def test_fused_adam_step_leaves_other_optimizers_to_their_step(kwargs):
    (params, optimizer), _ = _adam_pair(**kwargs)
    for p in params:
        p.grad = th.ones_like(p)
    optimizer.step()
    assert not fused_adam_step(optimizer)
    assert not fused_adam_step(th.optim.SGD(params, lr=0.1))


def test_fused_adam_step_respects_hooks():
    (params, optimizer), _ = _adam_pair(fused=True)
    for p in params:
        p.grad = th.ones_like(p)
    optimizer.step()
    optimizer.register_step_post_hook(lambda *args: None)
    assert not fused_adam_step(optimizer)


def _denormals_flushed() -> bool:
    return (th.tensor([1], dtype=th.int32).view(th.float32) * 1.0).item() == 0.0


def test_flush_denormals_restores_the_mode():
    assert not _denormals_flushed()
    with flush_denormals():
        assert _denormals_flushed()
    assert not _denormals_flushed()
    th.set_flush_denormal(True)
    try:
        with flush_denormals():
            assert _denormals_flushed()
        assert _denormals_flushed()  # already on before: left on
    finally:
        th.set_flush_denormal(False)


def test_weight_views_follow_the_parameter():
    """The cached views read the parameter as it is now: after an in-place update, a new dtype, a load and a copy."""
    th.manual_seed(0)
    net, x = StackedMLP(5, [8], [1, 2], th.nn.ReLU), th.randn(3, 5)

    def check(network, inputs):
        with th.no_grad():
            fast = network(inputs)
        expected = network._outputs(network._last_layer(inputs, network.layers(network.flat.detach())), range(2))
        assert all(th.equal(a, b) for a, b in zip(fast, expected, strict=True))
        return fast

    before = check(net, x)
    with th.no_grad():
        net.flat.mul_(2.0)  # as the optimizer and the target update do
    assert not th.equal(check(net, x)[0], before[0])
    copy = pickle.loads(pickle.dumps(net))
    with th.no_grad():
        copy.flat.add_(1.0)
    check(copy, x)
    assert not th.equal(check(copy, x)[0], check(net, x)[0])
    net.double()
    check(net, x.double())
    net.load_state_dict({"flat": th.zeros_like(net.flat)})
    assert all(th.equal(out, th.zeros_like(out)) for out in check(net, x.double()))

"""The maths of the quadratic Q-network: eq. 3 (Q, M ≤ 0, argmax), eq. 6-7 (PID action network)."""

import math

import numpy as np
import pytest
import torch as th
from conftest import PointMassEnv
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule

from sb3_quadq.quadq import QuadQPolicy, pid_action
from sb3_quadq.quadq.buffers import FlatDictObs


def make_policy(obs_dim=4, n_actions=1, low=-1.0, high=1.0, **kwargs):
    obs_space = spaces.Box(-10, 10, (obs_dim,), np.float32)
    action_space = spaces.Box(low, high, (n_actions,), np.float32)
    return QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), **kwargs)


def random_obs(n=256, obs_dim=4, seed=0):
    return th.as_tensor(np.random.default_rng(seed).normal(0, 3, (n, obs_dim)), dtype=th.float32)


@pytest.mark.parametrize("n_actions", [1, 2, 3])
@pytest.mark.parametrize("m_structure", ["full", "diagonal"])
def test_m_negative_semidefinite_and_mu_is_argmax(n_actions, m_structure):
    th.manual_seed(0)
    policy = make_policy(n_actions=n_actions, m_structure=m_structure)
    obs = random_obs()
    with th.no_grad():
        m = policy.m_matrix(obs)
        assert m.shape == (256, n_actions, n_actions)
        assert th.allclose(m, m.transpose(1, 2), atol=1e-6)
        eigenvalues = th.linalg.eigvalsh(m)
        assert (eigenvalues <= 0).all()
        assert (eigenvalues < 0).all(), "m_diag_min keeps M strictly negative definite"

        mu = policy.mu(obs)
        assert (mu.abs() <= 1).all()
        value = policy.state_value(obs)
        q_mu = policy.q_value(obs, mu)
        assert th.allclose(q_mu, value, atol=1e-5)  # Q(s, μ(s)) = V(s)
        for seed in range(5):
            actions = th.as_tensor(np.random.default_rng(seed).uniform(-1, 1, (256, n_actions)), dtype=th.float32)
            assert (policy.q_value(obs, actions) <= q_mu + 1e-6).all()


@pytest.mark.parametrize("n_actions", [1, 2])
def test_q_value_is_the_quadratic_form(n_actions):
    th.manual_seed(1)
    policy = make_policy(n_actions=n_actions)
    obs = random_obs(8)
    actions = th.rand(8, n_actions) * 2 - 1
    with th.no_grad():
        delta = (policy.mu(obs) - actions).unsqueeze(-1)
        expected = (delta.transpose(1, 2) @ policy.m_matrix(obs) @ delta).squeeze(-1) + policy.state_value(obs)
        assert th.allclose(policy.q_value(obs, actions), expected, atol=1e-5)


def test_exploding_l_stays_finite():
    """The NAF failure mode: an exp-parameterised L diagonal overflows for large pre-activations; softplus does not."""
    policy = make_policy(n_actions=2)
    raw = th.tensor([[80.0, 3.0, 200.0], [1e4, -1e4, 1e4]])
    l_mat = policy.q_net.l_matrix(raw)
    m = policy.q_net.m_from_l(l_mat)
    assert th.isfinite(m).all()
    assert th.allclose(th.diagonal(l_mat, dim1=1, dim2=2), th.tensor([[80.0, 200.0], [1e4, 1e4]]), rtol=1e-4)


def test_pid_equations_hand_calculation():
    # Two error channels summed into one action: a_tmp = 1/2² + (−0.2)/2 + 0.5/1² + 0.1/1 = 0.75 (eq. 6)
    err, rate = th.tensor([[1.0, 0.5]]), th.tensor([[-0.2, 0.1]])
    t_trs, a_max, beta = th.tensor([[2.0, 1.0]]), th.tensor([[0.5]]), th.tensor([[0.8]])
    action = pid_action(err, rate, a_max, beta, t_trs, th.ones(1, 2))
    assert action.item() == pytest.approx(0.5 * math.tanh(0.8 * 0.75))  # eq. 7: 0.26852...
    assert action.item() == pytest.approx(0.268524783, rel=1e-6)
    # The sign of the error sets the sign of the action.
    assert pid_action(-err, -rate, a_max, beta, t_trs, th.ones(1, 2)).item() == pytest.approx(-action.item())


def test_pid_asymmetric_bounds_keep_physical_zero():
    """On [-4.5, 2.5] m/s² (ramp merge), a_tmp = 0 is zero acceleration and a_max scales the room on each side."""
    obs_space = PointMassEnv().observation_space
    action_space = spaces.Box(-4.5, 2.5, (1,), np.float32)
    policy = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3))
    q_net = policy.q_net
    assert policy.action_net == "pid"
    for sign, bound in ((1.0, 2.5), (-1.0, -4.5)):
        a_tmp = sign * 0.75
        err, rate = th.tensor([[sign * 0.75]]), th.zeros(1, 1)
        mu = pid_action(
            err, rate, th.tensor([[0.5]]), th.tensor([[0.8]]), th.ones(1, 1), q_net.error_to_action,
            q_net.action_zero, q_net.range_pos, q_net.range_neg,
        )  # fmt: skip
        physical = policy.unscale_action(mu.detach().numpy())
        assert physical.item() == pytest.approx(abs(bound) * 0.5 * math.tanh(0.8 * a_tmp), rel=1e-5)
    zero = pid_action(th.zeros(1, 1), th.zeros(1, 1), th.ones(1, 1), th.ones(1, 1), th.ones(1, 1), q_net.error_to_action,
                      q_net.action_zero, q_net.range_pos, q_net.range_neg)  # fmt: skip
    assert policy.unscale_action(zero.numpy()).item() == pytest.approx(0.0, abs=1e-6)


def test_pid_network_uses_its_heads_and_stays_in_bounds():
    env = PointMassEnv()
    policy = QuadQPolicy(env.observation_space, env.action_space, ConstantSchedule(1e-3), action_net="auto")
    assert policy.action_net == "pid"
    q_net = policy.q_net
    for scale in (0.1, 10.0, 1e6):
        obs = {
            "observation": th.randn(64, 2),
            "control_error": scale * th.randn(64, 1),
            "control_error_rate": scale * th.randn(64, 1),
        }
        with th.no_grad():
            heads = q_net.heads(obs)
            a_max, beta_sen, t_trs = q_net.pid_terms(heads)
            assert (a_max >= 0).all() and (a_max <= 1).all()
            assert (t_trs >= q_net.pid_t_trs_min).all()
            if scale <= 10:  # strictly inside before float32 saturation
                assert (a_max > 0).all() and (a_max < 1).all() and (beta_sen > 0).all()
            expected = pid_action(
                obs["control_error"], obs["control_error_rate"], a_max, beta_sen, t_trs, q_net.error_to_action,
                q_net.action_zero, q_net.range_pos, q_net.range_neg,
            )  # fmt: skip
            mu = policy.mu(obs)
            assert th.allclose(mu, expected)
            assert (mu >= -1).all() and (mu <= 1).all()
            physical = policy.unscale_action(mu.numpy())
            assert (physical >= -2.0 - 1e-5).all() and (physical <= 1.0 + 1e-5).all()


def test_pid_error_to_action_mapping():
    obs_space = spaces.Dict(
        {
            "observation": spaces.Box(-1, 1, (3,), np.float32),
            "control_error": spaces.Box(-1, 1, (3,), np.float32),
            "control_error_rate": spaces.Box(-1, 1, (3,), np.float32),
        }
    )
    two_actions = spaces.Box(-1, 1, (2,), np.float32)
    with pytest.raises(ValueError, match="pid_error_to_action"):
        QuadQPolicy(obs_space, two_actions, ConstantSchedule(1e-3))
    with pytest.raises(ValueError, match="pid_error_to_action must have shape"):
        QuadQPolicy(obs_space, two_actions, ConstantSchedule(1e-3), pid_error_to_action=[[1, 0], [0, 1]])
    policy = QuadQPolicy(obs_space, two_actions, ConstantSchedule(1e-3), pid_error_to_action=[[1, 1, 0], [0, 0, 1]])
    assert policy.q_net.error_to_action.shape == (2, 3)


def test_pid_rate_mask_drops_the_derivative_term_of_the_masked_channels():
    obs_space = spaces.Dict(
        {
            "observation": spaces.Box(-1, 1, (3,), np.float32),
            "control_error": spaces.Box(-1, 1, (2,), np.float32),
            "control_error_rate": spaces.Box(-1, 1, (2,), np.float32),
        }
    )
    action_space = spaces.Box(-4.5, 2.5, (1,), np.float32)
    th.manual_seed(0)
    masked = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_rate_mask=[1, 0])
    plain = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3))
    plain.load_state_dict(masked.state_dict())  # the mask is not a saved tensor: same keys as without the option
    obs = {key: th.randn(8, *space.shape) for key, space in obs_space.spaces.items()}
    with th.no_grad():
        heads = masked.q_net.heads(obs)
        a_max, beta_sen, t_trs = masked.q_net.pid_terms(heads)
        # eq. 6 with f'(Δs) of channel 2 left out: a_tmp = e1 / T1² + ė1 / T1 + e2 / T2²
        kept_rate = obs["control_error_rate"] * th.tensor([1.0, 0.0])
        a_tmp = (obs["control_error"] / t_trs**2 + kept_rate / t_trs).sum(1, keepdim=True)
        zero, room = masked.q_net.action_zero, th.where(a_tmp >= 0, masked.q_net.range_pos, masked.q_net.range_neg)
        assert th.allclose(masked.mu(obs), zero + room * a_max * th.tanh(beta_sen * a_tmp), atol=1e-6)  # eq. 7
        assert not th.allclose(masked.mu(obs), plain.mu(obs))  # the same weights without the mask use that term
    # μ's own use of the masked rate is gone: only the heads' features still see it (the input of every head).
    rate = obs["control_error_rate"].clone().requires_grad_(True)
    (grad,) = th.autograd.grad(pid_action(obs["control_error"], rate, a_max, beta_sen, t_trs, masked.q_net.error_to_action,
                                          masked.q_net.action_zero, 1.0, 1.0, masked.q_net.rate_mask).sum(), rate)  # fmt: skip
    assert (grad[:, 1] == 0).all() and (grad[:, 0] != 0).all()
    # Saved with the model's constructor arguments.
    assert masked._get_constructor_parameters()["pid_rate_mask"] == [1.0, 0.0]
    for bad in ([1], [1, 0.5], [[1, 0]]):
        with pytest.raises(ValueError, match="pid_rate_mask must be a list of 2 values, each 0 or 1"):
            QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_rate_mask=bad)
    with pytest.raises(ValueError, match="pid_rate_mask is an option of the PID action network"):
        QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), action_net="mlp", pid_rate_mask=[1, 0])


def test_pid_t_trs_min_per_channel_floors_each_channel():
    """pid_t_trs_min as a list: T_trs ≥ its own floor on each channel (a far-negative head sits on the floor), one
    value is every channel's floor, and a wrong count, a floor ≤ 0 or a NaN is refused by name."""
    obs_space = spaces.Dict(
        {
            "observation": spaces.Box(-1, 1, (3,), np.float32),
            "control_error": spaces.Box(-1, 1, (2,), np.float32),
            "control_error_rate": spaces.Box(-1, 1, (2,), np.float32),
        }
    )
    action_space = spaces.Box(-1, 1, (1,), np.float32)
    floors = [0.1, 1.0]
    policy = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_t_trs_min=floors)
    heads = {"a_max": th.zeros(5, 1), "beta_sen": th.zeros(5, 1), "t_trs": th.full((5, 2), -50.0)}
    _, _, t_trs = policy.q_net.pid_terms(heads)
    assert th.allclose(t_trs, th.tensor([floors] * 5))
    heads["t_trs"] = th.zeros(5, 2)
    _, _, t_trs = policy.q_net.pid_terms(heads)
    assert th.allclose(t_trs, th.tensor(floors) + math.log(2.0))  # floor + softplus(0)
    obs = {key: th.randn(64, *space.shape) for key, space in obs_space.spaces.items()}
    with th.no_grad():
        _, _, t_trs = policy.q_net.pid_terms(policy.q_net.heads(obs))
    assert (t_trs >= th.tensor(floors)).all() and (t_trs[:, 1] >= 1.0).all()
    assert policy._get_constructor_parameters()["pid_t_trs_min"] == floors  # saved with the model
    scalar = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_t_trs_min=0.3)
    assert th.equal(scalar.q_net.t_trs_min, th.full((2,), 0.3))
    with pytest.raises(ValueError, match=r"pid_t_trs_min must be one value or a list of 2"):
        QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_t_trs_min=[0.1, 0.2, 0.3])
    for bad in ([0.1, 0.0], [0.1, float("nan")], -1.0, [[0.1, 0.2]], []):
        with pytest.raises(ValueError, match="pid_t_trs_min must be > 0 and finite"):
            QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_t_trs_min=bad)


def test_pid_t_trs_groups_share_one_transition_time():
    """pid_t_trs_groups: channels with the same index read one output of the T_trs head, so eq. 6 weighs them with
    the same T_trs (each above its own floor); the action is eq. 6-7 with those terms; bad groups are refused by name."""
    obs_space = spaces.Dict(
        {
            "observation": spaces.Box(-1, 1, (3,), np.float32),
            "control_error": spaces.Box(-1, 1, (4,), np.float32),
            "control_error_rate": spaces.Box(-1, 1, (4,), np.float32),
        }
    )
    action_space = spaces.Box(-1, 1, (2,), np.float32)
    policy = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_t_trs_groups=[0, 0, 1, 2])
    q_net = policy.q_net
    assert q_net.heads({key: th.zeros(1, *space.shape) for key, space in obs_space.spaces.items()})["t_trs"].shape == (1, 3)
    raw = th.tensor([[-1.0, 0.5, 2.0]])
    heads = {"a_max": th.zeros(1, 2), "beta_sen": th.zeros(1, 2), "t_trs": raw}
    _, _, t_trs = q_net.pid_terms(heads)
    softplus = th.nn.functional.softplus(raw[0])
    assert th.allclose(t_trs[0], 0.1 + softplus[[0, 0, 1, 2]])
    obs = {key: th.randn(64, *space.shape) for key, space in obs_space.spaces.items()}
    with th.no_grad():
        heads = q_net.heads(obs)
        a_max, beta_sen, t_trs = q_net.pid_terms(heads)
        mu = q_net.mu_from_heads(obs, heads)
    assert th.equal(t_trs[:, 0], t_trs[:, 1]) and not th.equal(t_trs[:, 2], t_trs[:, 3])
    e, de = obs["control_error"], obs["control_error_rate"]
    yaw = e[:, 0] / t_trs[:, 0] ** 2 + de[:, 0] / t_trs[:, 0] + e[:, 1] / t_trs[:, 0] ** 2 + de[:, 1] / t_trs[:, 0]
    assert th.allclose(mu[:, 0], a_max[:, 0] * th.tanh(beta_sen[:, 0] * yaw), atol=1e-6)  # eq. 6-7, one T for both
    floored = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_t_trs_groups=[0, 0, 1, 1],
                          pid_t_trs_min=[0.1, 1.0, 0.1, 0.1])  # fmt: skip
    far_negative = {"a_max": th.zeros(1, 2), "beta_sen": th.zeros(1, 2), "t_trs": th.full((1, 2), -50.0)}
    _, _, t_trs = floored.q_net.pid_terms(far_negative)
    assert th.allclose(t_trs, th.tensor([[0.1, 1.0, 0.1, 0.1]]))
    assert policy._get_constructor_parameters()["pid_t_trs_groups"] == [0, 0, 1, 2]  # saved with the model
    for bad in ([0, 0, 1], [0, 0, 2, 2], [1, 1, 2, 2], [0, 0.5, 1, 1], [True, False, 0, 0], "0011"):
        with pytest.raises(ValueError, match="pid_t_trs_groups must be a list of 4 integers"):
            QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_t_trs_groups=bad)
    with pytest.raises(ValueError, match="pid_t_trs_groups is an option of the PID action network"):
        QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), action_net="mlp", pid_t_trs_groups=[0, 0, 1, 1])


def test_pid_a_max_floor_and_t_trs_cap():
    """pid_a_max_min floors a_max per action and pid_t_trs_max caps T_trs per channel (None: uncapped, softplus as
    before), with finite gradients everywhere; the bound penalty covers a capped T_trs's upper side; bad values are
    refused by name, and the options are saved with the model."""
    obs_space = spaces.Dict(
        {
            "observation": spaces.Box(-1, 1, (3,), np.float32),
            "control_error": spaces.Box(-1, 1, (4,), np.float32),
            "control_error_rate": spaces.Box(-1, 1, (4,), np.float32),
        }
    )
    action_space = spaces.Box(-1, 1, (2,), np.float32)
    kwargs = dict(pid_a_max_min=[0.5, 0.0], pid_t_trs_max=[2.0, 2.0, None, None], pid_t_trs_groups=[0, 0, 1, 2])
    policy = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), **kwargs)
    q_net = policy.q_net
    raw = th.tensor([[-50.0, -50.0], [50.0, 50.0], [0.0, 0.0]], requires_grad=True)
    raw_t = th.tensor([[-50.0, -50.0, -50.0], [50.0, 50.0, 50.0], [0.0, 1.0, 2.0]], requires_grad=True)
    a_max, _, t_trs = q_net.pid_terms({"a_max": raw, "beta_sen": th.zeros(3, 2), "t_trs": raw_t})
    assert th.allclose(a_max[:, 0], th.tensor([0.5, 1.0, 0.75])) and th.allclose(a_max[:, 1], th.tensor([0.0, 1.0, 0.5]))
    softplus = th.nn.functional.softplus
    assert th.allclose(t_trs[:, :2], th.tensor([[0.1, 0.1], [2.0, 2.0], [1.05, 1.05]]))  # 0.1 + 1.9 σ(x)
    assert th.allclose(t_trs[:, 2:], 0.1 + softplus(raw_t[:, 1:].detach()))  # the longitudinal channels: unbounded
    (a_max.sum() + t_trs.sum()).backward()
    assert th.isfinite(raw.grad).all() and th.isfinite(raw_t.grad).all()
    assert raw_t.grad[2, 0] > 0 and raw_t.grad[2, 2] > 0  # both forms still learn
    over = {"a_max": th.zeros(4, 2), "beta_sen": th.zeros(4, 2), "t_trs": th.tensor([[7.0, 7.0, 7.0]] * 4)}
    penalty = q_net.mu_bound_penalty(over)  # only the capped channels' (0, 1: group 0) 7 > 5 is penalised
    assert penalty is not None and th.isclose(penalty, th.tensor(4.0))
    plain = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3)).q_net
    assert plain.a_max_min is None and plain.t_trs_capped is None and plain.mu_bound_penalty(over) is None
    as_arrays = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_a_max_min=np.array([0.5, 0.0]),
                            pid_t_trs_max=np.array([2.0, 2.0, 3.0, 3.0])).q_net  # fmt: skip
    assert th.equal(as_arrays.a_max_min, q_net.a_max_min) and as_arrays.t_trs_capped.all()
    saved = policy._get_constructor_parameters()
    assert saved["pid_a_max_min"] == [0.5, 0.0] and saved["pid_t_trs_max"] == [2.0, 2.0, None, None]
    for bad in (1.0, -0.1, [], [0.5, 0.5, 0.5], True, "0.5", [0.5, float("nan")], np.zeros((2, 2))):
        with pytest.raises(ValueError, match="pid_a_max_min must be in \\[0, 1\\), one value or a list of 2"):
            QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_a_max_min=bad)
    for bad in (0.1, 0.05, [2.0, 2.0], [2.0, 2.0, 0.0, None], "2", [True, 2.0, 2.0, 2.0], float("nan")):
        with pytest.raises(ValueError, match="pid_t_trs_max must be above pid_t_trs_min, one value or a list of 4"):
            QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_t_trs_max=bad)
    for name, value in (("pid_a_max_min", 0.5), ("pid_t_trs_max", 2.0)):
        with pytest.raises(ValueError, match=f"{name} is an option of the PID action network"):
            QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), action_net="mlp", **{name: value})


def test_excluded_features_are_read_by_no_head():
    obs_space = spaces.Dict(
        {
            "observation": spaces.Box(-1, 1, (3,), np.float32),
            "control_error": spaces.Box(-1, 1, (2,), np.float32),
            "control_error_rate": spaces.Box(-1, 1, (2,), np.float32),
        }
    )
    action_space = spaces.Box(-4.5, 2.5, (1,), np.float32)
    excluded = {"observation": [1], "control_error_rate": [1]}
    th.manual_seed(0)
    policy = QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), pid_rate_mask=[1, 0], excluded_features=excluded,
                         twin_value=True)  # fmt: skip
    assert policy.q_net.features_dim == 7 - 2
    assert policy._get_constructor_parameters()["excluded_features"] == excluded
    obs = {key: th.randn(16, *space.shape, requires_grad=True) for key, space in obs_space.spaces.items()}
    out = policy.q_net(obs, th.rand(16, 1) * 2 - 1)
    for name in ("mu", "q"):
        grads = th.autograd.grad(out[name].sum(), list(obs.values()), retain_graph=True)
        by_key = dict(zip(obs, grads, strict=True))
        # μ (eq. 6 with the masked rate and heads blind to the entries), M and V: nothing reads the two entries
        assert (by_key["observation"][:, 1] == 0).all() and (by_key["control_error_rate"][:, 1] == 0).all()
        assert (by_key["observation"][:, 0] != 0).any() and (by_key["control_error_rate"][:, 0] != 0).any()
    # The flat replay-buffer batch (FlatDictObs) gives the same features as the dict.
    flat = FlatDictObs.from_flat(th.cat([obs[key].detach() for key in obs_space.spaces], dim=1),
                                 {key: space.shape for key, space in obs_space.spaces.items()})  # fmt: skip
    with th.no_grad():
        assert th.allclose(policy.mu(flat), policy.mu({key: value.detach() for key, value in obs.items()}))
    with pytest.raises(ValueError, match="excluded_features: unknown observation key 'speed'"):
        QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), excluded_features={"speed": [0]})
    with pytest.raises(ValueError, match=r"excluded_features\['observation'\]: flat indices in \[0, 3\)"):
        QuadQPolicy(obs_space, action_space, ConstantSchedule(1e-3), excluded_features={"observation": [3]})


def test_net_arch_per_sub_network():
    policy = make_policy(net_arch={"m": [32], "value": [64, 64], "mu": [16, 16]})
    q_net = policy.q_net
    assert len(q_net.head_nets) == 3  # one stacked network per distinct hidden layout
    shapes = [tuple(w.shape) for w in q_net.sub_network_parameters("m")]
    assert shapes == [(4, 32), (32, 1), (1, 32), (1, 1)]
    same = make_policy(net_arch=[32, 32])
    assert len(same.q_net.head_nets) == 1
    with pytest.raises(ValueError, match="Unknown net_arch keys"):
        make_policy(net_arch={"critic": [64]})


@pytest.mark.parametrize("n_actions", [1, 2])
def test_twin_value_heads_share_mu_and_m_and_each_q_i_at_mu_is_v_i(n_actions):
    th.manual_seed(2)
    policy = make_policy(n_actions=n_actions, twin_value=True)
    q_net = policy.q_net
    assert len(q_net.head_nets) == 1 and q_net.groups == [["m", "value", "value_2", "mu"]]  # one more stacked head
    obs = random_obs(64)
    actions = th.rand(64, n_actions) * 2 - 1
    with th.no_grad():
        mu = policy.mu(obs)
        at_mu = q_net(obs, mu)
        values = q_net.state_values(obs)
        assert at_mu["q"].shape == values.shape == (64, 2)
        assert th.allclose(at_mu["q"], values, atol=1e-5)  # Q_i(s, μ(s)) = V_i(s), each head
        assert not th.allclose(values[:, :1], values[:, 1:])  # two heads, initialised apart
        delta = (mu - actions).unsqueeze(-1)
        advantage = (delta.transpose(1, 2) @ policy.m_matrix(obs) @ delta).squeeze(-1)
        assert th.allclose(q_net(obs, actions)["q"], advantage + values, atol=1e-5)  # one M, one μ for both
        assert th.equal(policy.state_value(obs), th.minimum(values[:, :1], values[:, 1:]))
        assert th.allclose(policy.q_value(obs, mu), policy.state_value(obs), atol=1e-5)
    one = make_policy(n_actions=n_actions)
    assert one.q_net.value_heads == ("value",) and one.state_value(obs).shape == (64, 1)


def test_mu_bound_penalty_is_zero_inside_and_grows_outside():
    env = PointMassEnv()
    q_net = QuadQPolicy(env.observation_space, env.action_space, ConstantSchedule(1e-3)).q_net
    inside = {"value": th.zeros(4, 1), "a_max": th.full((4, 1), 4.9), "beta_sen": th.full((4, 1), -4.9),
              "t_trs": th.full((4, 1), 100.0)}  # fmt: skip
    assert q_net.mu_bound_penalty(inside) is None  # the paper's loss: no term, no graph
    outside = {**inside, "a_max": th.tensor([[-7.0], [0.0], [0.0], [6.0]]), "beta_sen": th.full((4, 1), -8.0)}
    assert q_net.mu_bound_penalty(outside).item() == pytest.approx((4 + 1) / 4 + 9)
    q_net.mu_preactivation_bound = None
    assert q_net.mu_bound_penalty(outside) is None


@pytest.mark.parametrize("bound", [5.0, None])
def test_saturated_a_max_recovers_only_with_the_bound(bound):
    from sb3_quadq import QuadQ

    model = QuadQ("QuadQPolicy", PointMassEnv(), learning_starts=64, pretrain_steps=0, seed=0,
                  policy_kwargs={"mu_preactivation_bound": bound})  # fmt: skip
    with th.no_grad():
        model.q_net.sub_network_parameters("a_max")[-1].fill_(-60.0)  # the a_max output bias: a_max ≈ 0, μ ≈ 0
    model.learn(600)
    with th.no_grad():
        a_max_raw = model.q_net.heads(model.replay_buffer.sample(256).observations)["a_max"]
    if bound is None:
        assert (a_max_raw < -40).all()  # the sigmoid's gradient vanished: Adam cannot bring it back
    else:
        # Back inside the bound for most states: a_max is a usable fraction of the box again, with a gradient.
        assert a_max_raw.median() > -5.0 and th.sigmoid(a_max_raw).mean() > 0.05

"""Left/right mirror augmentation: the lane change is its own mirror image, and QuadQ replays mirrored transitions."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import OneSidedPointMassEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq import QuadQ
from sb3_quadq.envs.mirror import Mirror, named_mirror
from sb3_quadq.envs.reference_policies import pd_action, pd_gains

LANE_IDS = ["LaneChange-v0", "LaneChangeJoint-v0"]


def _without_traffic(env) -> dict:
    """The scene emptied of traffic (none left, none to come), and the ego's observation in it."""
    task = env.unwrapped
    task.road.vehicles[:] = [task.vehicle]
    task.road.invalidate()
    task.spawner.next_departure = [np.inf] * len(task.spawner.next_departure)
    return task.observation_type.observe()


@pytest.mark.parametrize("env_id", LANE_IDS)
def test_a_change_to_the_left_mirrored_is_the_change_to_the_right(env_id):
    """On an empty road, the right change driven by the mirrored actions of a left one sees the mirrored observations
    and earns the same rewards, step by step to the same success."""
    left = gym.make(env_id, config={"command_direction": "left"})
    right = gym.make(env_id, config={"command_direction": "right"})
    left.reset(seed=3), right.reset(seed=3)
    mirror, gains = left.unwrapped.mirror_map(), pd_gains(left)
    obs_left, obs_right = _without_traffic(left), _without_traffic(right)
    rng = np.random.default_rng(0)
    for _ in range(400):
        for key, value in mirror.observation(obs_left).items():
            np.testing.assert_allclose(value, obs_right[key], atol=1e-6, err_msg=key)
        noise = rng.normal(0.0, 0.1, left.action_space.shape)
        action = np.clip(pd_action(obs_left, gains) + noise, left.action_space.low, left.action_space.high).astype(np.float32)
        obs_left, reward_left, *ends_left, info_left = left.step(action)
        obs_right, reward_right, *ends_right, info_right = right.step(mirror.action(action))
        assert reward_right == pytest.approx(reward_left, abs=1e-9)
        assert ends_right == ends_left
        if any(ends_left):
            break
    assert info_left["termination_reason"] == info_right["termination_reason"] == "success"
    assert (info_left["command"], info_right["command"]) == (1.0, -1.0)


def test_lane_change_mirror_swaps_the_sides_and_negates_lateral_entries():
    env = gym.make("LaneChangeJoint-v0").unwrapped
    mirror = env.mirror_map()
    names = [name for name, _, _ in env.FEATURES]
    obs = {key: np.arange(1.0, space.shape[0] + 1) for key, space in env.observation_space.spaces.items()}
    mirrored = dict(zip(names, mirror.observation(obs)["observation"], strict=True))
    value = dict(zip(names, obs["observation"], strict=True))
    assert mirrored["left_front_dx"] == value["right_front_dx"] and mirrored["right_rear_dv"] == value["left_rear_dv"]
    assert mirrored["left_lane"] == value["right_lane"]
    assert mirrored["left_front_dy"] == -value["right_front_dy"] and mirrored["current_front_dy"] == -value["current_front_dy"]
    for name in ("lateral", "heading", "yaw_rate", "yaw_acceleration", "command", "target_offset", "curvature"):
        assert mirrored[name] == -value[name], name
    for name in ("speed", "to_command", "acceleration", "leader_gap", "reference_speed", "current_front_dx"):
        assert mirrored[name] == value[name], name
    np.testing.assert_array_equal(mirror.observation(obs)["control_error"], [-1, -2, 3, 4])  # lateral channels only
    np.testing.assert_array_equal(mirror.action([0.5, -0.25]), [-0.5, -0.25])  # the yaw acceleration only
    twice = mirror.observation(mirror.observation(obs))
    assert all(np.array_equal(twice[key], obs[key]) for key in obs)


@pytest.mark.parametrize(("config", "key"), [({"curve_radius": 300.0}, "curve_radius"), ({"lanes_count": 4}, "lanes_count")])
def test_lane_change_mirror_needs_a_symmetric_road(config, key):
    env = gym.make("LaneChange-v0", config=config).unwrapped
    with pytest.raises(ValueError, match=key):
        env.mirror_map()


def test_a_mirror_must_be_its_own_inverse():
    with pytest.raises(ValueError, match="own inverse"):
        Mirror({"observation": np.array([1, 2, 0])}, {"observation": np.ones(3)}, np.ones(1))
    with pytest.raises(ValueError, match="agree on swapped"):
        Mirror({"observation": np.array([1, 0])}, {"observation": np.array([1.0, -1.0])}, np.ones(1))
    with pytest.raises(ValueError, match="no partner 'right_x'"):
        named_mirror(["left_x", "speed"], set())


def _briefly_trained(env, **kwargs) -> QuadQ:
    model = QuadQ("QuadQPolicy", env, learning_starts=50, buffer_size=1000, n_steps=3, seed=0, device="cpu",
                  mirror_augmentation=True, **kwargs)  # fmt: skip
    model.learn(200)
    return model


def test_replayed_batches_are_mirrored_transition_by_transition():
    """About half the transitions of a batch come back mirrored, observation, action and next observation together;
    rewards, dones and discounts are the sampled ones."""
    env = gym.make("LaneChangeJoint-v0")
    model = _briefly_trained(env)
    mirror = env.unwrapped.mirror_map()
    th.manual_seed(0)
    batch = model.replay_buffer.sample(512)
    out = model._batch_mirror(batch)
    actions, mirrored_actions = batch.actions.numpy(), out.actions.numpy()
    flipped = mirrored_actions[:, 0] != actions[:, 0]
    assert 0.4 < flipped.mean() < 0.6
    np.testing.assert_array_equal(mirrored_actions[:, 1], actions[:, 1])
    for field in ("observations", "next_observations"):
        before = {key: value.numpy() for key, value in getattr(batch, field).items()}
        after = {key: value.numpy() for key, value in getattr(out, field).items()}
        for key, value in mirror.observation(before).items():
            np.testing.assert_array_equal(after[key][flipped], value[flipped])
            np.testing.assert_array_equal(after[key][~flipped], before[key][~flipped])
        assert th.equal(getattr(out, field).flat, th.cat([getattr(out, field)[key] for key in before], dim=1))
    np.testing.assert_array_equal(mirrored_actions[flipped, 0], -actions[flipped, 0])
    for field in ("rewards", "dones", "discounts"):
        assert th.equal(getattr(out, field), getattr(batch, field)), field


def test_mirror_augmentation_is_seeded_and_survives_save_and_load(tmp_path):
    first, second = (_briefly_trained(gym.make("LaneChange-v0")) for _ in range(2))
    for a, b in zip(first.policy.parameters(), second.policy.parameters(), strict=True):
        assert th.equal(a, b)
    first.save(tmp_path / "model")
    loaded = QuadQ.load(tmp_path / "model", env=gym.make("LaneChange-v0"), device="cpu")
    assert loaded.mirror_augmentation and loaded._batch_mirror is None
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded._batch_mirror is not None


def test_mirror_augmentation_bad_input():
    with pytest.raises(ValueError, match="mirror_augmentation must be True or False"):
        QuadQ("QuadQPolicy", gym.make("LaneChange-v0"), mirror_augmentation="yes")
    with pytest.raises(ValueError, match=r"mirror_augmentation=True needs an env with a mirror_map.*RampMergeJoint-v0"):
        QuadQ("QuadQPolicy", gym.make("RampMergeJoint-v0"), mirror_augmentation=True).learn(10)
    with pytest.raises(ValueError, match="'lanes_count' odd"):
        QuadQ("QuadQPolicy", gym.make("LaneChange-v0", config={"lanes_count": 4}), mirror_augmentation=True).learn(10)
    normalized = VecNormalize(DummyVecEnv([OneSidedPointMassEnv]))
    with pytest.raises(ValueError, match="no VecNormalize"):
        QuadQ("QuadQPolicy", normalized, mirror_augmentation=True).learn(10)


@pytest.mark.slow  # two trainings of 6000 steps
def test_mirror_augmentation_learns_the_side_it_never_saw():
    """Trained from starts on one side of the target only, μ with mirror augmentation is close to mirror-equivariant on
    the states it saw, μ(M s) ≈ −μ(s) (measured: 4 % of |μ| against 30 % without, seed 0; 7 against 18 %, seed 2),
    and brings the mass to the target from the side it never started from (holding still returns about −66)."""
    equivariance_error, unseen = {}, {}
    for mirror in (False, True):
        env = OneSidedPointMassEnv()
        model = QuadQ("QuadQPolicy", env, learning_rate=3e-3, gamma=0.9, buffer_size=20_000, tau=0.01,
                      learning_starts=500, pretrain_steps=500, seed=0, mirror_augmentation=mirror)  # fmt: skip
        model.learn(6000)
        n = model.replay_buffer.size()
        visited = {key: value[:n, 0] for key, value in model.replay_buffer.observations.items()}
        mu, _ = model.predict(visited, deterministic=True)
        mu_mirrored, _ = model.predict(env.mirror_map().observation(visited), deterministic=True)
        equivariance_error[mirror] = np.mean(np.abs(mu_mirrored + mu)) / np.mean(np.abs(mu))
        other_side = DummyVecEnv([lambda: OneSidedPointMassEnv(start=(-2.0, -0.5))])
        other_side.seed(0)
        unseen[mirror], _ = evaluate_policy(model, other_side, n_eval_episodes=20)
    assert equivariance_error[True] < 0.1 and equivariance_error[True] < equivariance_error[False] / 2, equivariance_error
    assert unseen[True] > -25, unseen

"""Tests of LaneChange-v0 and RampMerge-v1 (issue 3); RampMerge-v1's own rules are in test_ramp_merge.py."""

import json
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium.utils.env_checker import check_env as gym_check_env
from highway_env.envs.common.abstract import AbstractEnv
from stable_baselines3 import TD3
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq.envs import METRIC_KEYS, TRACE_KEYS, LaneChangeEnv, RampMergeEnv, RampMergeV0Env
from sb3_quadq.envs.config import merge_config
from sb3_quadq.envs.lane_change import LANE_WIDTH
from sb3_quadq.envs.reference_policies import PD_GAINS as PD_GAINS_BY_ENV
from sb3_quadq.envs.reference_policies import pd_action as reference_pd_action
from sb3_quadq.envs.rewards import LANE_CHANGE_WEIGHTS, RAMP_MERGE_WEIGHTS, lane_change_reward, ramp_merge_reward
from sb3_quadq.envs.traffic import TrafficVehicle
from sb3_quadq.quadq import QuadQ

ENV_IDS = ["LaneChange-v0", "RampMerge-v1"]
KMH = 1 / 3.6

# The scripted PD controllers on control_error (gains and why: sb3_quadq/envs/reference_policies.py).
PD_GAINS = {env_id: PD_GAINS_BY_ENV[LaneChangeEnv if env_id.startswith("LaneChange") else RampMergeEnv]
            for env_id in (*ENV_IDS, "RampMerge-v0")}  # fmt: skip


def pd_action(env_id: str, obs: dict) -> np.ndarray:
    return reference_pd_action(obs, PD_GAINS[env_id])


def run_episode(env, policy, seed):
    obs, info = env.reset(seed=seed)
    infos, rewards = [info], []
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        infos.append(info)
        rewards.append(reward)
        done = terminated or truncated
    return infos, rewards


@pytest.mark.parametrize("env_id", [*ENV_IDS, "LaneChangeJoint-v0", "RampMergeJoint-v0"])
def test_check_env(env_id):
    env = gym.make(env_id)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_spaces_and_physical_actions(env_id):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    assert isinstance(env.observation_space, gym.spaces.Dict)
    assert set(obs) == {"observation", "control_error", "control_error_rate"}
    assert all(v.dtype == np.float32 for v in obs.values())
    assert obs["control_error"].shape == obs["control_error_rate"].shape == (2,)
    assert obs["observation"].shape == (len(env.unwrapped.FEATURES),)
    space = env.action_space
    assert space.dtype == np.float32 and space.shape == (1,)
    if env_id == "RampMerge-v1":
        assert space.low[0] == pytest.approx(-4.5) and space.high[0] == pytest.approx(2.5)
    else:
        assert space.low[0] == -space.high[0] > -np.inf
    # Out-of-range actions are clipped to the bound; the reward penalises the clipped physical value.
    env.step(np.array([1e3], dtype=np.float32))
    assert env.unwrapped.action_type.last_action == pytest.approx(float(space.high[0]))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_nan_action_raises(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], dtype=np.float32))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_info_contract(env_id):
    env = gym.make(env_id)
    infos, rewards = run_episode(env, lambda obs: pd_action(env_id, obs), seed=4)
    for info, reward in zip(infos[1:], rewards, strict=True):
        terms = info["rewards"]
        assert set(terms) == {"safety", "comfort", "efficiency", "terminal"}
        assert sum(terms.values()) == pytest.approx(reward)
        for key in ("ego_x", "ego_lateral", "ego_speed", "ego_long_acc", "ego_yaw_rate", "command"):
            assert isinstance(info[key], float)
    last = infos[-1]
    assert isinstance(last["is_success"], bool) and isinstance(last["crashed"], bool)
    assert last["termination_reason"] in {"success", "collision", "offroad", "merge_failed", "timeout", "missed_gap",
                                          "unsafe_merge", "forced_braking"}  # fmt: skip
    for key in METRIC_KEYS:
        assert isinstance(last[key], float)
    assert last["is_success"] and last["termination_reason"] == "success"
    assert last["completion_time"] > 0 and last["min_gap"] > 0 and last["peak_yaw_rate"] >= 0
    assert last["commanded"] is True  # a completed lane change was commanded; the merge always is
    assert "is_success" not in infos[-2] and "commanded" not in infos[-2]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_step_is_highway_envs_protocol(env_id):
    """highway-env's own step calls the hooks; they answer what the step returned, and info has highway-env's keys."""
    env = gym.make(env_id)
    u = env.unwrapped
    assert type(u).step is AbstractEnv.step
    _, info = env.reset(seed=3)
    assert info["rewards"] == {"safety": 0.0, "comfort": 0.0, "efficiency": 0.0, "terminal": 0.0}
    assert {"speed", "crashed", "action", *TRACE_KEYS} <= set(info) and "is_success" not in info
    for _ in range(20):
        _, reward, terminated, truncated, info = env.step(np.full(1, 0.1, dtype=np.float32))
        assert u._reward(None) == reward and u._rewards(None) == info["rewards"]
        assert (u._is_terminated(), u._is_truncated()) == (terminated, truncated)
        assert info["speed"] == info["ego_speed"] and info["crashed"] is u.vehicle.crashed
        if terminated or truncated:
            break


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_a_refused_action_leaves_the_env_as_it_was(env_id):
    envs = [gym.make(env_id).unwrapped for _ in range(2)]
    for env in envs:
        env.reset(seed=5)
        for _ in range(3):
            env.step(np.zeros(1, dtype=np.float32))
    time, steps = envs[0].time, envs[0].steps
    with pytest.raises(ValueError, match="finite"):
        envs[0].step(np.array([np.nan], dtype=np.float32))
    assert (envs[0].time, envs[0].steps) == (time, steps)
    obs = [env.step(np.ones(1, dtype=np.float32))[0] for env in envs]
    assert all(np.array_equal(obs[0][key], obs[1][key]) for key in obs[0]) and envs[0].time == envs[1].time


@pytest.mark.parametrize("env_class", [LaneChangeEnv, RampMergeEnv, RampMergeV0Env])
def test_default_config_is_the_schema_defaults(env_class):
    schema, config = env_class.config_schema(), env_class.default_config()
    assert list(config) == list(schema)
    assert merge_config({}, config, schema) == config  # every default is a valid value of its key
    assert config == {name: env_class.DEFAULT_OVERRIDES.get(name, key.default_value()) for name, key in schema.items()}
    config["centering_position"].append(1.0)
    config["reward_weights"]["time"] = 1.0
    assert env_class.default_config()["centering_position"] == [0.3, 0.5]  # configs do not share the schema's lists
    assert env_class.default_config()["reward_weights"]["time"] == 0.05
    task = "lane_change" if env_class is LaneChangeEnv else "ramp_merge"
    assert task == env_class.TASK
    assert env_class(config={"timeout_penalty": -5.0}).config["timeout_penalty"] == -5.0


def test_lane_change_reward_is_table1():
    env = gym.make("LaneChange-v0")
    obs, _ = env.reset(seed=1)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    for _ in range(200):
        action = pd_action("LaneChange-v0", obs) + rng.normal(0, 0.3)
        obs, reward, terminated, truncated, info = env.step(action)
        ego = u.vehicle
        target_y = u.target_lane * LANE_WIDTH
        applied = float(np.clip(action[0], -1.0, 1.0))
        expected = (
            -0.05 * abs(ego.position[1] - target_y) - 0.5 * abs(applied) - 2.0 * abs(ego.yaw_rate) - 0.05 * 0.1
        ) + info["rewards"]["terminal"]
        assert reward == pytest.approx(expected, rel=1e-6, abs=1e-9)
        assert sum(
            lane_change_reward(ego.position[1] - target_y, applied, ego.yaw_rate, 0.1, LANE_CHANGE_WEIGHTS).values()
        ) == (pytest.approx(reward - info["rewards"]["terminal"]))
        if terminated or truncated:
            break


def test_ramp_merge_v0_reward_is_table1():
    """Table 1 as written (RampMerge-v0); v1's f_s1 on the distance from the slot: test_ramp_merge.py."""
    env = gym.make("RampMerge-v0")
    obs, _ = env.reset(seed=2)
    u = env.unwrapped
    for _ in range(200):
        action = pd_action("RampMerge-v0", obs)
        obs, reward, terminated, truncated, info = env.step(action)
        ego = u.vehicle
        distances = [abs(v.position[0] - ego.position[0]) for v in u.gap if v is not None]
        applied = float(np.clip(action[0], -4.5, 2.5))
        expected = -0.01 * sum(distances) - 0.5 * abs(applied) - 0.05 * 0.1 + info["rewards"]["terminal"]
        assert reward == pytest.approx(expected, rel=1e-6, abs=1e-9)
        assert sum(ramp_merge_reward(distances, applied, 0.1, RAMP_MERGE_WEIGHTS).values()) == pytest.approx(
            reward - info["rewards"]["terminal"]
        )
        if terminated or truncated:
            break


def test_reward_weights_are_configurable():
    env = gym.make("LaneChange-v0", config={"reward_weights": {"time": 1.0}})
    env.reset(seed=0)
    assert env.unwrapped.config["reward_weights"] == {**LANE_CHANGE_WEIGHTS, "time": 1.0}
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["rewards"]["efficiency"] == pytest.approx(-0.1)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_scripted_controller_solves_task(env_id):
    env = gym.make(env_id)
    results = []
    for seed in range(20):
        infos, _ = run_episode(env, lambda obs: pd_action(env_id, obs), seed)
        results.append(infos[-1]["is_success"])
    assert np.mean(results) >= 0.8, results


def test_commanded_flag_separates_lane_keeping_episodes():
    """Evaluation scenario 12 gets no command (no side is feasible in time): the zero action succeeds by keeping its lane."""
    env = gym.make("LaneChange-v0")
    zero = lambda obs: np.zeros(1, dtype=np.float32)  # noqa: E731
    infos, _ = run_episode(env, zero, seed=1_000_012)
    assert infos[-1]["commanded"] is False and infos[-1]["is_success"]
    assert {info["command"] for info in infos} == {0.0}
    infos, _ = run_episode(env, zero, seed=1_000_000)
    assert infos[-1]["commanded"] is True and not infos[-1]["is_success"]
    assert infos[-1]["termination_reason"] == "timeout"


def test_command_goes_left_and_right():
    env = gym.make("LaneChange-v0")
    commands = set()
    for seed in range(10):
        infos, _ = run_episode(env, lambda obs: pd_action("LaneChange-v0", obs), seed)
        commands |= {info["command"] for info in infos}
        start = infos[0]["ego_lateral"]
        if infos[-1]["is_success"]:
            # The ego ends one lane away, on the commanded side (ego_lateral is positive to the left).
            command = infos[-1]["command"]
            assert infos[-1]["ego_lateral"] - start == pytest.approx(command * LANE_WIDTH, abs=0.3)
    assert {1.0, -1.0} <= commands
    for side, sign in (("left", 1.0), ("right", -1.0)):
        env = gym.make("LaneChange-v0", config={"command_direction": side})
        infos, _ = run_episode(env, lambda obs: pd_action("LaneChange-v0", obs), 0)
        assert {info["command"] for info in infos} <= {0.0, sign}


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_traffic_in_paper_ranges(env_id):
    env = gym.make(env_id)
    for seed in range(3):
        env.reset(seed=seed)
        u = env.unwrapped
        for _ in range(150):
            env.step(env.action_space.sample() * 0)
        log = u.spawner.log
        assert len(log) > 5
        for lane in {d.lane for d in log}:
            times = sorted(d.time for d in log if d.lane == lane)
            intervals = np.diff(times)
            assert np.all(intervals >= 5.0 - 1e-9) and np.all(intervals <= 10.0 + 1e-9), intervals
        assert all(30 * KMH <= d.initial_speed <= 50 * KMH for d in log)
        assert all(80 * KMH <= d.desired_speed <= 120 * KMH for d in log)
        for v in u.road.vehicles:
            if isinstance(v, TrafficVehicle):
                assert 80 * KMH <= v.target_speed <= 120 * KMH
                assert v.speed >= 0


def test_driver_shares_as_configured():
    env = LaneChangeEnv(config={"driver_shares": {"aggressive": 0.3, "defensive": 0.2}, "departure_interval": [0.5, 0.5]})
    names = []
    for seed in range(15):
        env.reset(seed=seed)
        names += [d.profile for d in env.spawner.log]
    names = np.array(names)
    assert len(names) > 1000
    assert np.mean(names == "aggressive") == pytest.approx(0.3, abs=0.05)
    assert np.mean(names == "defensive") == pytest.approx(0.2, abs=0.05)
    profiles = {v.profile.name: v for v in env.road.vehicles if isinstance(v, TrafficVehicle)}
    # Per-vehicle IDM parameters; highway-env's class constants stay untouched.
    assert profiles["aggressive"].TIME_WANTED < profiles["normal"].TIME_WANTED < profiles["defensive"].TIME_WANTED
    from highway_env.vehicle.behavior import IDMVehicle

    assert IDMVehicle.TIME_WANTED == 1.5 and IDMVehicle.COMFORT_ACC_MAX == 3.0


@pytest.mark.parametrize(
    "config, key",
    [
        ({"not_a_key": 1}, "not_a_key"),
        ({"lanes_count": -1}, "lanes_count"),
        ({"lanes_count": 3.5}, "lanes_count"),
        ({"departure_interval": [10, 5]}, "departure_interval"),
        ({"departure_interval": "5-10"}, "departure_interval"),
        ({"reward_weights": {"bogus": 1.0}}, "bogus"),
        ({"reward_weights": {"action": -1.0}}, "reward_weights"),
        ({"driver_shares": {"aggressive": 0.8, "defensive": 0.5}}, "driver_shares"),
        ({"collision_penalty": 5.0}, "collision_penalty"),
        ({"policy_frequency": 3}, "policy_frequency"),
        ({"show_trajectories": "yes"}, "show_trajectories"),
    ],
)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_bad_config_raises(env_id, config, key):
    with pytest.raises(ValueError, match=key):
        gym.make(env_id, config=config)


def test_task_specific_bad_configs():
    with pytest.raises(ValueError, match="command_direction"):
        gym.make("LaneChange-v0", config={"command_direction": "up"})
    with pytest.raises(ValueError, match="acceleration_range"):
        gym.make("RampMerge-v1", config={"acceleration_range": [1.0, 2.0]})
    with pytest.raises(ValueError, match="merge_failed_penalty"):
        gym.make("LaneChange-v0", config={"merge_failed_penalty": -1.0})


def _trajectory(env_id: str, seed: int, steps: int = 60) -> list:
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [float(x) for x in obs["observation"]]
    for _ in range(steps):
        action = env.action_space.low + (env.action_space.high - env.action_space.low) * rng.random(1)
        obs, reward, terminated, truncated, _ = env.step(action.astype(np.float32))
        out += [float(x) for x in obs["observation"]] + [float(reward)]
        if terminated or truncated:
            break
    out += [float(v.position[0]) for v in env.unwrapped.road.vehicles]
    return out


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seeded_determinism_across_processes(env_id):
    here = _trajectory(env_id, seed=7)
    assert here == _trajectory(env_id, seed=7)
    assert here != _trajectory(env_id, seed=8)
    code = f"import json, tests.test_envs as t; print(json.dumps(t._trajectory({env_id!r}, 7)))"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, check=True)
    assert json.loads(result.stdout.strip().splitlines()[-1]) == here


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_render_rgb_array_headless(env_id):
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0
    env.close()


def assert_trained(model, network: th.nn.Module, before: list[th.Tensor]) -> None:
    """300 steps collected and stored, one gradient step each after learning_starts, the network moved and finite."""
    assert model.num_timesteps == 300
    assert model.replay_buffer.size() == 300
    assert np.isfinite(model.replay_buffer.rewards[:300]).all() and np.ptp(model.replay_buffer.actions[:300]) > 0
    assert model._n_updates == 300 - 100  # train_freq 1, gradient_steps 1
    after = list(network.parameters())
    assert any(not th.equal(b, a) for b, a in zip(before, after, strict=True)), "no parameter changed"
    assert all(th.isfinite(p).all() for p in model.policy.parameters())


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_td3_learns_briefly(env_id):
    model = TD3("MultiInputPolicy", env_id, learning_starts=100, seed=0, policy_kwargs={"net_arch": [32, 32]})
    before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(300)
    assert_trained(model, model.actor, before)  # policy_delay 2: the actor took 100 of the gradient steps


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_quadq_runs(env_id):
    model = QuadQ("QuadQPolicy", env_id, learning_starts=100, seed=0)
    before = [p.detach().clone() for p in model.q_net.parameters()]
    model.learn(300)
    assert_trained(model, model.q_net, before)
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    for deterministic in (True, False):
        action, _ = model.predict(obs, deterministic=deterministic)
        assert env.action_space.contains(action), action
    env.close()


@pytest.mark.parametrize("env_id", ["sb3_quadq:RampMerge-v1", "sb3_quadq:LaneChange-v0"])
def test_subproc_vec_env_makes_env_by_id(env_id):
    # Fresh worker processes import the package named before the colon, which registers the ids.
    vec_env = make_vec_env(env_id, n_envs=2, vec_env_cls=SubprocVecEnv, seed=0)
    obs = vec_env.reset()
    assert obs["control_error"].shape == (2, 2)
    obs, rewards, _dones, infos = vec_env.step(np.zeros((2, 1), dtype=np.float32))
    assert rewards.shape == (2,) and "rewards" in infos[0]
    vec_env.close()


def test_double_import_does_not_reregister():
    import importlib

    import sb3_quadq.envs as envs

    importlib.reload(envs)
    assert gym.spec("LaneChange-v0").entry_point == "sb3_quadq.envs.lane_change:LaneChangeEnv"
    assert isinstance(gym.make("RampMerge-v1").unwrapped, RampMergeEnv)


def _episodes(env_id: str, n_episodes: int = 4) -> list[tuple]:
    """Observation bytes, reward, flags and info of every step of a few zero-action and random-action episodes."""
    env, rng, steps = gym.make(env_id), np.random.default_rng(0), []
    for episode in range(n_episodes):
        env.reset(seed=200 + episode)
        done = False
        while not done:
            zero = np.zeros(env.action_space.shape, np.float32)
            action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32) if episode % 2 else zero
            obs, reward, terminated, truncated, info = env.step(action)
            features = np.concatenate([obs[key] for key in sorted(obs)]).tobytes()
            steps.append((features, reward, terminated, truncated, repr(sorted(info.items(), key=lambda item: item[0]))))
            done = terminated or truncated
    return steps


@pytest.mark.parametrize("env_id", ["RampMerge-v1", "LaneChange-v0"])
def test_scalar_clip_controllers_drive_as_highway_envs(env_id, monkeypatch):
    from highway_env.vehicle.behavior import IDMVehicle
    from highway_env.vehicle.controller import ControlledVehicle

    from sb3_quadq.envs.vehicles import MergingVehicle

    fast = _episodes(env_id)
    monkeypatch.setattr(TrafficVehicle, "idm_mobil_act", IDMVehicle.act)
    monkeypatch.setattr(TrafficVehicle, "acceleration", IDMVehicle.acceleration)
    for vehicle_class in (TrafficVehicle, MergingVehicle):
        monkeypatch.setattr(vehicle_class, "steering_control", ControlledVehicle.steering_control)
    highway_env_steps = _episodes(env_id)
    assert len(fast) == len(highway_env_steps) > 300
    assert fast == highway_env_steps  # bit for bit


def test_scalar_clip_is_np_clip():
    from sb3_quadq.envs.controllers import clip

    for value in (-3.0, -1.0, 0.2, 1.0, 7.5, float("inf"), float("-inf")):
        assert clip(value, -1.0, 1.0) == np.clip(value, -1.0, 1.0)
    assert np.isnan(clip(float("nan"), -1.0, 1.0))

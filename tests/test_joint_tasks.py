"""Tests of the joint tasks (issue 17): LaneChangeJoint-v0 and RampMergeJoint-v0, both directions learned.

Both ``check_env``s run on them in test_envs.py::test_check_env."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3.common.utils import ConstantSchedule

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq import plots
from sb3_quadq.envs import METRIC_KEYS, LaneChangeJointEnv, RampMergeJointEnv
from sb3_quadq.envs.reference_policies import PD_GAINS, ReferencePolicy, pd_action, scaled_gains
from sb3_quadq.envs.rewards import (
    LANE_CHANGE_JOINT_WEIGHTS,
    RAMP_MERGE_JOINT_WEIGHTS,
    lane_change_joint_reward,
    lane_change_reward,
    ramp_merge_joint_reward,
    ramp_merge_reward,
)
from sb3_quadq.experiments import task_validity
from sb3_quadq.experiments.task_validity import SCENARIO_SEED, evaluate_reference_policies
from sb3_quadq.quadq import QuadQ, QuadQPolicy
from sb3_quadq.quadq.policies import pid_action as pid_action_fn
from sb3_quadq.run_folder import RunFolder

JOINT_IDS = ["LaneChangeJoint-v0", "RampMergeJoint-v0"]
# [yaw acceleration, acceleration] bounds: the lane change's and the merge's.
LOW, HIGH = np.array([-1.0, -4.5]), np.array([1.0, 2.5])


def run_episode(env, policy, seed):
    obs, info = env.reset(seed=seed)
    observations, infos = [obs], [info]
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        observations.append(obs)
        infos.append(info)
        if terminated or truncated:
            return observations, infos


def reference(name, env):
    policy = ReferencePolicy(name, env)
    return lambda obs: policy.predict({k: v[None] for k, v in obs.items()})[0][0]


@pytest.mark.parametrize("env_id", JOINT_IDS)
def test_spaces_and_physical_actions(env_id):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float32
    np.testing.assert_allclose(env.action_space.low, LOW)
    np.testing.assert_allclose(env.action_space.high, HIGH)
    assert obs["control_error"].shape == obs["control_error_rate"].shape == (4,) == (len(u.CONTROL_ERROR_CHANNELS),)
    assert obs["observation"].shape == (len(u.FEATURES),)
    env.step(np.array([1e3, -1e3], dtype=np.float32))  # clipped per axis
    assert u.action_type.last_yaw_acceleration == 1.0 and u.action_type.last_acceleration == -4.5
    assert u.vehicle.yaw_acceleration == 1.0 and u.vehicle.action["acceleration"] <= 0.0
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0.0, np.nan], dtype=np.float32))
    with pytest.raises(ValueError, match="Expected 2 action values"):
        env.step(np.zeros(1, dtype=np.float32))


@pytest.mark.parametrize("env_id", JOINT_IDS)
def test_seeded_determinism(env_id):
    def trajectory(seed):
        env = gym.make(env_id)
        rng = np.random.default_rng(seed)
        observations, _ = run_episode(env, lambda obs: rng.uniform(LOW / 4, HIGH / 4).astype(np.float32), seed)
        return np.concatenate([o["observation"] for o in observations])

    first = trajectory(3)
    np.testing.assert_array_equal(first, trajectory(3))
    assert first.shape != trajectory(4).shape or not np.array_equal(first, trajectory(4))


@pytest.mark.parametrize(
    ("env_id", "config", "key"),
    [
        ("LaneChangeJoint-v0", {"acceleration_range": [1.0, 2.0]}, "acceleration_range"),
        ("LaneChangeJoint-v0", {"headway_time": 0.0}, "headway_time"),
        ("LaneChangeJoint-v0", {"reward_weights": {"action": 1.0}}, "reward_weights"),  # the joint names are per axis
        ("LaneChangeJoint-v0", {"unsafe_headway_penalty": 1.0}, "unsafe_headway_penalty"),
        ("RampMergeJoint-v0", {"max_yaw_acceleration": -1.0}, "max_yaw_acceleration"),
        ("RampMergeJoint-v0", {"success_heading_tolerance": 1.0}, "success_heading_tolerance"),
        ("RampMergeJoint-v0", {"reward_weights": {"headway": 1.0}}, "reward_weights"),
        ("RampMergeJoint-v0", {"offroad_penalty": 1.0}, "offroad_penalty"),
    ],
)
def test_bad_config_raises(env_id, config, key):
    with pytest.raises(ValueError, match=key):
        gym.make(env_id, config=config)


@pytest.mark.parametrize("env_id", JOINT_IDS)
def test_scripted_pd_on_both_axes_solves_the_task_and_one_axis_does_not(env_id):
    """The evaluation's first scenarios (docs/environments.md has the 100-scenario table)."""
    env = gym.make(env_id)
    seeds = [SCENARIO_SEED + i for i in range(10)]
    names = ("pd", "zero", "full_positive", "random", "pd_yaw_only", "pd_acceleration_only")
    outcome, returns = {}, {}
    for name in names:
        ends = [run_episode(env, reference(name, env), s)[1] for s in seeds]
        outcome[name] = [infos[-1]["is_success"] for infos in ends]
        returns[name] = np.mean([sum(sum(info["rewards"].values()) for info in infos[1:]) for infos in ends])
    assert sum(outcome["pd"]) >= 9, outcome
    for name in ("zero", "full_positive", "random", "pd_acceleration_only"):
        assert sum(outcome[name]) <= 1, (name, outcome)
    assert sum(outcome["pd_yaw_only"]) <= 6, outcome
    # No way out pays: ending the episode early (off the road, a collision) returns less than solving the task.
    assert returns["pd"] == max(returns.values()), returns


def test_single_axis_references_zero_the_other_axis():
    env = gym.make("RampMergeJoint-v0")
    obs, _ = env.reset(seed=0)
    batch = {k: v[None] for k, v in obs.items()}
    both = pd_action(batch, PD_GAINS[RampMergeJointEnv])
    yaw = ReferencePolicy("pd_yaw_only", env).predict(batch)[0]
    acc = ReferencePolicy("pd_acceleration_only", env).predict(batch)[0]
    np.testing.assert_allclose(yaw, [[np.clip(both[0, 0], -1, 1), 0.0]])
    np.testing.assert_allclose(acc, [[0.0, np.clip(both[0, 1], -4.5, 2.5)]])
    with pytest.raises(ValueError, match="joint tasks"):
        ReferencePolicy("pd_yaw_only", gym.make("RampMerge-v1"))


def test_pd_gain_scale_scales_each_action_of_the_pd():
    env = gym.make("RampMergeJoint-v0")
    obs, _ = env.reset(seed=0)
    batch = {k: v[None] for k, v in obs.items()}
    tuned = pd_action(batch, PD_GAINS[RampMergeJointEnv])
    scaled = pd_action(batch, scaled_gains(PD_GAINS[RampMergeJointEnv], (2.0, 0.25)))
    np.testing.assert_allclose(scaled, tuned * [[2.0, 0.25]], rtol=1e-6)
    policy = ReferencePolicy("pd", env, gain_scale=(1.0, 0.25))
    np.testing.assert_allclose(policy.predict(batch)[0], np.clip(tuned * [[1.0, 0.25]], [-1, -4.5], [1, 2.5]), rtol=1e-6)
    for bad in ((1.0,), (1.0, 0.0), (1.0, -2.0), (1.0, float("nan"))):
        with pytest.raises(ValueError, match="gain_scale must be 2 finite factor"):
            ReferencePolicy("pd", env, gain_scale=bad)
    with pytest.raises(ValueError, match="applies to the PD controllers"):
        ReferencePolicy("zero", env, gain_scale=(1.0, 1.0))


def test_task_validity_scans_pd_gains_under_an_env_config(capsys):
    config = {f"{reason}_penalty": -300.0 for reason in ("merge_failed", "missed_gap", "unsafe_merge", "forced_braking")}
    episodes = evaluate_reference_policies("RampMergeJoint-v0", 3, ["zero", "pd"], env_kwargs={"config": config},
                                           gain_scales=[(1.0, 0.05)])  # fmt: skip
    assert list(episodes["policy"].unique()) == ["zero", "pd", "pd x(1, 0.05)"]  # the zero action is not scaled
    lazy = episodes[episodes["policy"] == "pd x(1, 0.05)"]
    failed = lazy[lazy["termination_reason"].isin([key.removesuffix("_penalty") for key in config])]
    assert len(failed) >= 1 and (failed["return"] < -300).all()  # a 20th of the speed gains fails; at -300 (the config)
    assert lazy["mean_abs_long_acc"].mean() < 0.5 * episodes[episodes["policy"] == "pd"]["mean_abs_long_acc"].mean()
    task_validity.main(["--env", "RampMergeJoint-v0", "--policies", "pd", "--episodes", "2", "--gain-scale", "1", "0.5",
                        "--config", '{"merge_failed_penalty": -300}'])  # fmt: skip
    out = capsys.readouterr().out
    assert "| pd x(1, 0.5) |" in out and "completion time p50 [s]" in out and "merge_failed_penalty" in out
    for argv, message in ((["--gain-scale", "1"], "--gain-scale takes 2 factor"),
                          (["--gain-scale", "1", "0"], "--gain-scale takes 2 factor"),
                          (["--config", "[1]"], "--config must be a JSON object")):  # fmt: skip
        with pytest.raises(SystemExit):
            task_validity.main(["--env", "RampMergeJoint-v0", "--episodes", "1", *argv])
        assert message in capsys.readouterr().err


def test_lane_change_joint_control_error_and_reward():
    env = gym.make("LaneChangeJoint-v0", config={"command_direction": "right"})
    u = env.unwrapped
    observations, infos = run_episode(env, reference("pd", env), seed=SCENARIO_SEED + 1)
    first = observations[0]["control_error"]
    assert first[2] > 5.0  # starts at 30-50 km/h with a desired speed of 80-120 km/h: accelerate
    assert all(o["control_error"][3] <= 0.0 for o in observations)  # the headway channel only ever says brake
    assert any(o["control_error"][0] > 1.0 for o in observations)  # after the right command: steer right
    assert infos[-1]["is_success"]
    # The reward of the last steps is both columns of Table 1 plus the speed term.
    env.reset(seed=SCENARIO_SEED + 1)
    rng = np.random.default_rng(0)
    weights = {**LANE_CHANGE_JOINT_WEIGHTS, "speed": 0.2}
    env.unwrapped.configure({"reward_weights": {"speed": 0.2}})
    for _ in range(40):
        action = rng.uniform(LOW / 2, HIGH / 2).astype(np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        ego = u.vehicle
        lateral = ego.position[1] - u.target_lane * 4.0
        shortfall = u.headway_shortfall()
        expected = (-0.05 * abs(lateral) - 0.5 * abs(action[0]) - 2.0 * abs(ego.yaw_rate) - 0.05 * 0.1
                    - 0.01 * shortfall - 0.5 * abs(action[1]) - 0.2 * abs(u.speed_error()))  # fmt: skip
        assert reward - info["rewards"]["terminal"] == pytest.approx(expected, rel=1e-5, abs=1e-6)
        terms = lane_change_joint_reward(lateral, float(action[0]), ego.yaw_rate, shortfall, float(action[1]),
                                         u.speed_error(), 0.1, weights)  # fmt: skip
        single = lane_change_reward(lateral, float(action[0]), ego.yaw_rate, 0.1, {**weights, "action": 0.5})
        assert terms["safety"] - single["safety"] == pytest.approx(-0.01 * shortfall)
        if terminated or truncated:
            break


def test_lane_change_joint_reference_speed_follows_the_leader():
    env = gym.make("LaneChangeJoint-v0")
    u = env.unwrapped
    env.reset(seed=0)
    ego = u.vehicle
    front, gap = u.leader()
    v_ref, _, following = u._reference()
    assert v_ref <= ego.target_speed
    if front is not None and following:
        d_star = 2.0 + 1.5 * ego.speed
        assert v_ref == pytest.approx(max(front.speed + (gap - d_star) / 4.0, 0.0))
    # Headway error zero outside d*, negative (brake) inside, and "unsafe_headway" below the minimal gap.
    for _ in range(200):
        obs, _, terminated, truncated, info = env.step(np.array([0.0, 2.5], dtype=np.float32))
        front, gap = u.leader()
        if front is not None and gap < u.safe_headway():
            assert obs["control_error"][3] == pytest.approx((gap - u.safe_headway()) / 10.0, abs=1e-5)
        else:
            assert obs["control_error"][3] == 0.0
        if terminated or truncated:
            break
    assert info["termination_reason"] in ("unsafe_headway", "collision", "timeout")


def test_ramp_merge_joint_reward_and_lateral_errors():
    env = gym.make("RampMergeJoint-v0")
    u = env.unwrapped
    policy = reference("pd", env)
    obs = env.reset(seed=SCENARIO_SEED)[0]
    seen_lanes = set()
    for _ in range(300):
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        seen_lanes.add(u.lateral_target_lane()[:2])
        lateral, _, _ = u._lane_frame()
        assert obs["control_error"][0] == pytest.approx(-lateral, abs=1e-4)  # rightward offset: steer right
        slot = u.slot_distances()
        gaps = [d - s for d, s in zip(u.gap_distances(), slot, strict=True)]
        applied = np.clip(action, LOW, HIGH)
        expected = (-0.01 * sum(abs(g) for g in gaps) - 0.05 * abs(lateral) - 0.5 * abs(applied[1])
                    - 0.5 * abs(applied[0]) - 2.0 * abs(u.vehicle.yaw_rate) - 0.05 * 0.1)  # fmt: skip
        assert reward - info["rewards"]["terminal"] == pytest.approx(expected, rel=1e-5, abs=1e-6)
        single = ramp_merge_reward(gaps, float(applied[1]), 0.1, {**RAMP_MERGE_JOINT_WEIGHTS, "action": 0.5})
        joint = ramp_merge_joint_reward(gaps, lateral, float(applied[1]), float(applied[0]), u.vehicle.yaw_rate, 0.1,
                                        RAMP_MERGE_JOINT_WEIGHTS)  # fmt: skip
        assert joint["efficiency"] == single["efficiency"]
        if terminated or truncated:
            break
    assert info["is_success"]
    assert {("j", "k"), ("k", "b"), ("b", "c")} <= seen_lanes  # ramp, its curve, the acceleration lane, the main lane


def test_ramp_merge_joint_lane_frame_cache_changes_nothing(monkeypatch):
    """``_lane_frame`` is computed once per step: an episode with the cache emptied before every read is the same
    episode bit for bit, and within a step the cached frame is a fresh computation's."""
    cached = gym.make("RampMergeJoint-v0")
    uncached = gym.make("RampMergeJoint-v0")
    compute = RampMergeJointEnv._lane_frame

    def fresh(self):
        self._lane_frame_cache = None
        return compute(self)

    monkeypatch.setattr(uncached.unwrapped, "_lane_frame", fresh.__get__(uncached.unwrapped))
    policy = reference("pd", cached)
    runs = [run_episode(env, policy, seed=SCENARIO_SEED + 1) for env in (cached, uncached)]
    (obs_a, infos_a), (obs_b, infos_b) = runs
    assert len(obs_a) == len(obs_b) > 50
    for a, b in zip(obs_a, obs_b, strict=True):
        assert all(a[k].tobytes() == b[k].tobytes() for k in a)
    assert [i["rewards"] for i in infos_a] == [i["rewards"] for i in infos_b]
    assert infos_a[-1]["termination_reason"] == infos_b[-1]["termination_reason"]
    u = cached.unwrapped
    assert u._lane_frame() == fresh(u)


@pytest.mark.parametrize("env_id", JOINT_IDS)
def test_control_error_rate_is_the_derivative(env_id):
    """The rates are computed from the state; between two steps they match the error's finite difference."""
    env = gym.make(env_id)
    observations, _ = run_episode(env, reference("pd", env), seed=SCENARIO_SEED + 2)
    errors = np.array([o["control_error"] for o in observations])
    rates = np.array([o["control_error_rate"] for o in observations])
    difference = np.abs(np.diff(errors, axis=0) / 0.1 - 0.5 * (rates[1:] + rates[:-1]))
    assert (np.median(difference, axis=0) < 0.05).all(), np.median(difference, axis=0)


@pytest.mark.parametrize("env_id", JOINT_IDS)
def test_both_axes_metrics(env_id):
    env = gym.make(env_id)
    _, infos = run_episode(env, reference("pd", env), seed=SCENARIO_SEED)
    last = infos[-1]
    assert set(METRIC_KEYS) <= set(last)
    assert last["rms_jerk_lateral"] > 0 and last["rms_jerk_longitudinal"] > 0
    axis = "lateral" if env_id.startswith("LaneChange") else "longitudinal"
    assert last["rms_jerk"] == last[f"rms_jerk_{axis}"]
    assert last["completion_time"] > 0 and last["peak_yaw_rate"] > 0 and last["min_gap"] > 0


@pytest.mark.parametrize("env_id", JOINT_IDS)
def test_pid_mu_with_two_actions_and_full_m(env_id):
    """The 2-D PID μ: each action from its own channels (eq. 6-7), inside the box; Q(s, μ) = V(s) is the box max."""
    env = gym.make(env_id)
    policy = QuadQPolicy(env.observation_space, env.action_space, ConstantSchedule(1e-3))
    q_net = policy.q_net
    th.testing.assert_close(q_net.error_to_action, th.tensor([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]]))
    assert not q_net.diagonal  # full M: a cross term couples steering and speed
    with th.no_grad():  # the cross term is non-zero from the start
        for p in q_net.parameters():
            p.add_(0.1 * th.randn_like(p))
    rng = np.random.default_rng(0)
    obs = {k: th.as_tensor(np.stack([env.observation_space[k].sample() * 0.05 for _ in range(16)])) for k in
           env.observation_space.spaces}  # fmt: skip
    with th.no_grad():
        mu = policy.mu(obs)
        m = policy.m_matrix(obs)
        assert (mu.abs() <= 1).all()  # tanh keeps μ in the box (a saturated float32 tanh is exactly ±1)
        assert (m[:, 0, 1].abs() > 1e-6).all() and th.allclose(m[:, 0, 1], m[:, 1, 0])
        eigenvalues = th.linalg.eigvalsh(m.double())
        assert (eigenvalues <= 1e-5 * eigenvalues.abs().amax(dim=1, keepdim=True)).all()  # M ≤ 0 to float32 rounding
        value = policy.state_value(obs)
        th.testing.assert_close(policy.q_value(obs, mu), value)
        corners = th.tensor([[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]])
        samples = th.as_tensor(rng.uniform(-1, 1, (64, 2)), dtype=th.float32)
        for action in th.cat([corners, samples]):
            assert (policy.q_value(obs, action.expand(16, 2)) <= value + 1e-5).all()
        # Eq. 6 with the heads' a_max, β_sen, T_trs of these states: action 0 sums channels 0-1, action 1 channels 2-3.
        a_max, beta_sen, t_trs = q_net.pid_terms(q_net.heads(obs))
        error, rate = obs["control_error"].float(), obs["control_error_rate"].float()

        def mu_of(error, rate):
            return pid_action_fn(error, rate, a_max, beta_sen, t_trs, q_net.error_to_action, q_net.action_zero,
                                 q_net.range_pos, q_net.range_neg)  # fmt: skip

        th.testing.assert_close(mu_of(error, rate), mu)
        a_tmp = error / t_trs**2 + rate / t_trs
        for axis, channels in ((0, slice(0, 2)), (1, slice(2, 4))):
            room = th.where(a_tmp[:, channels].sum(1) >= 0, q_net.range_pos[axis], q_net.range_neg[axis])
            expected = q_net.action_zero[axis] + room * a_max[:, axis] * th.tanh(beta_sen[:, axis] * a_tmp[:, channels].sum(1))
            th.testing.assert_close(mu[:, axis], expected)
        moved = mu_of(error + th.tensor([0.0, 0.0, 1.0, 1.0]), rate)
        th.testing.assert_close(moved[:, 0], mu[:, 0])
        assert not th.allclose(moved[:, 1], mu[:, 1])


@pytest.mark.parametrize("env_id", JOINT_IDS)
def test_quadq_trains_briefly_on_joint_task(env_id):
    env = gym.make(env_id)
    model = QuadQ("QuadQPolicy", env, learning_starts=50, batch_size=16, pretrain_steps=10, seed=0)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(300)
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2,) and (action >= LOW - 1e-6).all() and (action <= HIGH + 1e-6).all()


def test_joint_classes_extend_the_single_direction_tasks():
    from sb3_quadq.envs import LaneChangeEnv, RampMergeEnv

    assert issubclass(LaneChangeJointEnv, LaneChangeEnv) and issubclass(RampMergeJointEnv, RampMergeEnv)
    assert LaneChangeJointEnv.FEATURES[: len(LaneChangeEnv.FEATURES)] == LaneChangeEnv.FEATURES
    assert set(RampMergeEnv.FEATURES) <= set(RampMergeJointEnv.FEATURES)


@pytest.mark.slow
@pytest.mark.parametrize(("algo", "conf"), [("quadq", "quadq_tuned.yml"), ("quadq", "quadq_fast.yml"), ("sac", "sac.yml")])
@pytest.mark.parametrize("env_id", JOINT_IDS)
def test_train_py_on_joint_task(tmp_path, algo, conf, env_id):
    """The committed zoo configs train on the joint tasks through train.py; the run folder has both axes' metrics and
    the joint Fig. 6 (trajectories above accelerations)."""
    root = Path(__file__).resolve().parents[1]
    tiny = ["--n-checkpoints", "2", "--checkpoint-episodes", "2", "--checkpoint-envs", "2"]
    command = [sys.executable, str(root / "train.py"), "--algo", algo, "--env", env_id, "--conf-file",
               str(root / "zoo_configs" / conf), "-n", "300", "-f", str(tmp_path), "--seed", "0", "-params",
               "learning_starts:100", *tiny]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    folder = tmp_path / algo / f"{env_id}_1"
    metrics = pd.read_csv(folder / "checkpoint_metrics.csv")
    assert len(metrics) == 4 and {"rms_jerk_lateral", "rms_jerk_longitudinal", "min_gap", "min_ttc"} <= set(metrics)
    assert (folder / "fig6_first_last.png").stat().st_size > 10_000
    assert plots.task_figure(env_id).height > 4.2  # two plots per panel
    if conf == "quadq_fast.yml":  # the lane change mirrors its replayed transitions, the merge has no mirror image
        assert RunFolder(folder).hyperparams(env_id)["mirror_augmentation"] == (env_id == "LaneChangeJoint-v0")


def test_replay_failures_trace_prints_the_episode_from_the_merge_command(tmp_path, capsys, monkeypatch):
    """docs/results/joint_merge_pilots/replay_failures.py --trace: one test episode of a saved QuadQ, a line per third
    step from the merge command on (time rising, the action inside the env's box), then how the episode ended."""
    import runpy

    from sb3_quadq.envs.ramp_merge import FAILURES

    env = gym.make("RampMergeJoint-v0")
    path = tmp_path / "model.zip"
    QuadQ("QuadQPolicy", env, seed=0, policy_kwargs={"pid_a_max_min": [0.5, 0.0]}).save(path)
    script = Path(__file__).parents[1] / "docs/results/joint_merge_pilots/replay_failures.py"
    monkeypatch.setattr(sys, "argv", ["replay_failures.py", str(path), "--trace", "0"])
    runpy.run_path(str(script), run_name="__main__")
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1] in (*FAILURES, "success", "offroad", "timeout")
    steps = [line.split() for line in lines[:-1]]
    assert steps and all(fields[0] == "t" and fields[-3] == "action" for fields in steps)
    times = [float(fields[1]) for fields in steps]
    actions = np.array([[float(v) for v in fields[-2:]] for fields in steps])
    assert times == sorted(times)
    assert (actions >= env.action_space.low - 0.01).all() and (actions <= env.action_space.high + 0.01).all()

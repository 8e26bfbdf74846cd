"""RampMerge-v1 (issue 10): only a good controller passes; each safe-merge rule, the gap, the deadline, the reward."""

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq.envs import RampMergeEnv, RampMergeV0Env
from sb3_quadq.envs.ramp_merge import FAILURES
from sb3_quadq.envs.reference_policies import ReferencePolicy
from sb3_quadq.envs.rewards import RAMP_MERGE_WEIGHTS, ramp_merge_gap_features, ramp_merge_reward
from sb3_quadq.experiments.task_validity import SCENARIO_SEED, evaluate_reference_policies, validity_table

EVAL_SEEDS = [SCENARIO_SEED + i for i in range(30)]


def run(env, policy_name, seed, on_step=None):
    """One episode of a reference policy; ``on_step(env, info)`` sees every step. Returns the infos."""
    policy = ReferencePolicy(policy_name, env)
    obs, info = env.reset(seed=seed)
    infos = [info]
    done = False
    while not done:
        action, _ = policy.predict({k: v[None] for k, v in obs.items()})
        obs, _, terminated, truncated, info = env.step(action[0])
        infos.append(info)
        done = terminated or truncated
        if on_step is not None:
            on_step(env.unwrapped, info)
    return infos


def test_zero_action_fails_and_pd_passes():
    """The task validity bounds on the first 40 evaluation scenarios (docs/environments.md has all 100)."""
    episodes = evaluate_reference_policies("RampMerge-v1", 40, ["zero", "pd"])
    success = episodes.groupby("policy")["is_success"].mean()
    returns = episodes.groupby("policy")["return"].mean()
    assert success["zero"] <= 0.35, success
    assert success["pd"] >= 0.95, success
    assert returns["pd"] - returns["zero"] > 30.0, returns
    assert episodes["crashed"].sum() == 0
    table = validity_table(episodes)
    assert table.splitlines()[0].startswith("| policy | success | collisions |") and "| pd | " in table


def test_validity_table_columns_are_the_failures_that_occurred():
    """One column per failure reason seen in any policy's episodes, 0 % where that policy had none."""
    reasons = {"zero": ["success", "forced_braking", "missed_gap", "forced_braking"], "pd": ["success"] * 3 + ["unsafe_merge"]}
    episodes = pd.DataFrame([{"policy": name, "termination_reason": reason, "is_success": float(reason == "success"),
                              "crashed": 0.0, "min_ttc": np.inf, "min_gap": 30.0, "return": -100.0,
                              "mean_abs_long_acc": 1.0 + (name == "pd"),
                              "completion_time": 11.0 if reason == "success" else np.nan}
                             for name, rows in reasons.items() for reason in rows])  # fmt: skip
    lines = validity_table(episodes).splitlines()
    assert lines[0].startswith("| policy | success | collisions | forced_braking | missed_gap | unsafe_merge | min TTC")
    assert lines[2].startswith("| zero | 25 % | 0 % | 50 % | 25 % | 0 % |")
    assert lines[3].startswith("| pd | 75 % | 0 % | 0 % | 0 % | 25 % |")
    assert lines[0].endswith("| return | mean abs. long. acc. [m/s²] | completion time p50 [s] |")
    assert lines[2].endswith("| 1.00 | 11.0 |") and lines[3].endswith("| 2.00 | 11.0 |")  # the successes' median


def test_every_failure_ends_the_episode_with_its_reason_and_penalty():
    env = gym.make("RampMerge-v1")
    seen = {}
    for policy in ("zero", "full_positive"):
        for seed in EVAL_SEEDS:
            last = run(env, policy, seed)[-1]
            seen.setdefault(last["termination_reason"], last)
    assert {"unsafe_merge", "forced_braking", "missed_gap", "merge_failed", "success"} <= set(seen), sorted(seen)
    for reason, info in seen.items():
        assert info["is_success"] == (reason == "success")
        expected = 0.0 if reason == "success" else env.unwrapped.config[f"{reason}_penalty"]
        assert info["rewards"]["terminal"] == expected
    assert set(FAILURES) == {"collision", "merge_failed", "missed_gap", "unsafe_merge", "forced_braking"}


def test_success_comes_after_the_settle_period():
    env = gym.make("RampMerge-v1")
    steps = []
    infos = run(env, "pd", EVAL_SEEDS[0], on_step=lambda u, info: steps.append((u.time, u.merged, u.merge_commanded)))
    u = env.unwrapped
    assert infos[-1]["is_success"]
    aligned = next(t for t, merged, _ in steps if merged)
    assert aligned == u.aligned_time and infos[-1]["completion_time"] == pytest.approx(aligned)
    assert steps[-1][0] - aligned == pytest.approx(u.config["settle_time"], abs=u.dt / 2)
    assert any(commanded and not merged for _, merged, commanded in steps)  # the window starts at the command


@pytest.mark.parametrize("env_cls", [RampMergeEnv, RampMergeV0Env])
def test_an_ego_too_close_to_its_follower_in_the_merge_window_is_an_unsafe_merge(env_cls):
    """Also RampMerge-v0's old bug: a merged ego that never had its 2 m gap drove on and ended as merge_failed."""
    env = env_cls()

    def close_in(u, info):
        _, rear = u.road.neighbour_vehicles(u.vehicle, u.main_lane)
        if u.merge_commanded and rear is not None and not close_in.done:
            rear.position[0] = u.vehicle.position[0] - u.vehicle.LENGTH - 1.0  # a 1 m bumper gap
            rear.speed = u.vehicle.speed
            close_in.done = True

    close_in.done = False
    for seed in EVAL_SEEDS:
        infos = run(env, "pd", seed, on_step=close_in)
        if close_in.done:
            break
    assert close_in.done, "no merge with a follower in the first 30 scenarios"
    assert infos[-1]["termination_reason"] == "unsafe_merge" and not infos[-1]["is_success"]


def test_the_gap_is_kept_until_it_ceases_to_exist():
    """v1 re-selects only when the gap is gone; v0 also when the ego is too slow for it (the zero action)."""
    reselected_existing = {}
    for env_cls in (RampMergeEnv, RampMergeV0Env):
        env = env_cls()
        original = env._select_gap
        calls = []

        def select(original=original, env=env, calls=calls):
            calls.append(env._gap_exists())
            original()

        env._select_gap = select
        for seed in EVAL_SEEDS[:15]:
            calls.clear()
            run(env, "zero", seed)
            reselected_existing[env_cls] = reselected_existing.get(env_cls, 0) + sum(calls)
    assert reselected_existing[RampMergeEnv] == 0
    assert reselected_existing[RampMergeV0Env] > 0


def test_merge_deadline_is_the_eta_plus_the_margin():
    env = RampMergeEnv()
    env.reset(seed=EVAL_SEEDS[5])
    ego = env.vehicle
    vehicles = env._main_lane_vehicles()
    aim_x = env.merge_x + env.config["acceleration_lane_length"] / 3
    eta = (aim_x - ego.position[0]) / max(0.5 * (ego.speed + np.mean([v.speed for v in vehicles])), 5.0)
    assert env.merge_deadline == pytest.approx(eta + 3.0)
    obs = env.observation_type.observe()
    index = [name for name, _, _ in env.FEATURES].index("to_deadline")
    assert obs["observation"][index] == pytest.approx(env.merge_deadline / 10.0, rel=1e-6)
    for seed in EVAL_SEEDS:
        infos = run(env, "zero", seed)
        if infos[-1]["termination_reason"] == "missed_gap":
            assert not env.merge_commanded and 0 < env.time - env.merge_deadline <= env.dt + 1e-9
            break
    else:
        pytest.fail("the zero action never missed its gap in 30 scenarios")
    assert RampMergeV0Env().merge_deadline == np.inf


def test_safety_reward_is_the_distance_from_the_target_slot():
    env = gym.make("RampMerge-v1")
    u = env.unwrapped

    def check(u, info):
        ego_x = u.vehicle.position[0]
        present = [v for v in u.gap if v is not None]
        slot_x = u._slot()[0]
        expected = -0.01 * len(present) * abs(slot_x - ego_x)
        assert info["rewards"]["safety"] == pytest.approx(expected, rel=1e-9, abs=1e-12)
        features = ramp_merge_gap_features(u.gap_distances(), u.slot_distances())
        terms = ramp_merge_reward(features, u.action_type.last_action, u.dt, RAMP_MERGE_WEIGHTS)
        assert sum(terms.values()) + info["rewards"]["terminal"] == pytest.approx(sum(info["rewards"].values()))

    run(env, "pd", EVAL_SEEDS[2], on_step=check)
    assert u.config["reward_weights"] == RAMP_MERGE_WEIGHTS  # Table 1's weights stay the defaults
    # In the slot the term vanishes; Table 1's plain form (v0) is the gap length there.
    assert ramp_merge_gap_features([20.0, -20.0], [20.0, -20.0]) == [0.0, 0.0]
    assert sum(abs(d) for d in ramp_merge_gap_features([20.0, -20.0])) == 40.0


def test_converge_lane_neighbours_are_not_main_road_vehicles():
    env = RampMergeEnv()
    on_converge = []

    def check(u, info):
        if tuple(u.vehicle.lane_index) == ("k", "b", 0):
            front, rear = u.road.neighbour_vehicles(u.vehicle)
            on_converge.append(front is None and rear is None)  # only the ego drives on the ramp

    for seed in EVAL_SEEDS[:5]:
        run(env, "pd", seed, on_step=check)
    assert len(on_converge) > 100 and all(on_converge)


def test_gaps_are_measured_on_the_lanes_that_matter():
    """Before the merge command nothing shares the ego's lane: the gap's vehicles alongside do not count."""
    env = RampMergeEnv()
    before = []
    after = []

    def check(u, info):
        (after if u.merge_commanded else before).append(u.metrics.min_gap)

    for seed in EVAL_SEEDS[:5]:
        before.clear()
        run(env, "pd", seed, on_step=check)
        assert before and all(g == np.inf for g in before)
    assert np.isfinite(after[-1])


def test_speed_error_and_position_error_rate_use_the_same_speed():
    env = gym.make("RampMerge-v1")

    def check(u, info):
        error, rate = u.control_error()
        assert error[1] == pytest.approx(10.0 * rate[0], rel=1e-12, abs=1e-12)

    run(env, "pd", EVAL_SEEDS[3], on_step=check)


def test_v0_preset_is_the_first_version():
    assert isinstance(gym.make("RampMerge-v0").unwrapped, RampMergeV0Env)
    env = RampMergeV0Env()
    assert env.config["gap_reselection"] == "infeasible" and env.config["merge_deadline_margin"] is None
    assert "to_deadline" not in [name for name, _, _ in env.FEATURES]
    assert env.observation_space["observation"].shape == (len(RampMergeEnv.FEATURES) - 1,)
    successes = [run(env, "zero", seed)[-1]["is_success"] for seed in EVAL_SEEDS[:10]]
    assert np.mean(successes) >= 0.8  # the free ride that v1 removes


@pytest.mark.parametrize(
    ("config", "key"),
    [
        ({"gap_reselection": "always"}, "gap_reselection"),
        ({"merge_deadline_margin": -1.0}, "merge_deadline_margin"),
        ({"success_min_ttc": "1.5"}, "success_min_ttc"),
        ({"max_forced_braking": -3.0}, "max_forced_braking"),
        ({"safety_feature": "power"}, "safety_feature"),
        ({"unsafe_merge_penalty": 1.0}, "unsafe_merge_penalty"),
    ],
)
def test_bad_v1_config_raises(config, key):
    with pytest.raises(ValueError, match=key):
        gym.make("RampMerge-v1", config=config)


def test_checks_can_be_switched_off():
    env = gym.make("RampMerge-v1", config={"merge_deadline_margin": None, "max_forced_braking": None,
                                           "max_closing_speed": None, "success_min_ttc": 0.0})  # fmt: skip
    reasons = {run(env, "zero", seed)[-1]["termination_reason"] for seed in EVAL_SEEDS[:10]}
    assert not reasons & {"missed_gap", "forced_braking"}


def test_the_ego_s_last_acceleration_enters_the_observation_where_self_feedback_py_reads_it(tmp_path, capsys):
    """docs/results/rate_mask_merge_pilot/self_feedback.py: a_{t-1} is observation[1] x 3 m/s² and the slot's
    acceleration minus control_error_rate[1]; the script runs on a saved model and sums its paths."""
    import runpy
    from pathlib import Path

    from sb3_quadq import QuadQ

    env = gym.make("RampMerge-v1")
    env.reset(seed=1_000_003)
    assert env.unwrapped.FEATURES[1][:2] == ("long_acc", 3.0)
    for acceleration in (1.5, -2.0, 0.5):
        obs, *_ = env.step(np.array([acceleration], dtype=np.float32))
        slot_acceleration = env.unwrapped._slot()[2]
        assert obs["observation"][1] * 3.0 == pytest.approx(acceleration, abs=1e-5)
        assert slot_acceleration - obs["control_error_rate"][1] == pytest.approx(acceleration, abs=1e-5)
    path = tmp_path / "model.zip"
    QuadQ("QuadQPolicy", env, seed=0).save(path)
    script = Path(__file__).parents[1] / "docs/results/rate_mask_merge_pilot/self_feedback.py"
    runpy.run_path(str(script))["main"]([str(path), "--episodes", "0"])
    out = capsys.readouterr().out
    rows = {line[:26].strip(): line[26:].split() for line in out.splitlines() if line[:26].strip() in
            ("speed-error rate", "long_acc feature", "speed error", "position rate", "speed feature", "sum g")}  # fmt: skip
    assert len(rows) == 6 and "1 episodes" in out
    assert all(np.isfinite(float(v)) for values in rows.values() for v in values)

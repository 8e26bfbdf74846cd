"""``python -m sb3_quadq.experiments.compare``: a tiny matrix end to end (local pool and Ray), rerun/retry, the report
in Chromium."""

import inspect
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
import yaml
from chromium_check import check_in_chromium

from sb3_quadq import QuadQ
from sb3_quadq.envs.ramp_merge import FAILURES as MERGE_FAILURES
from sb3_quadq.envs.rewards import LANE_CHANGE_JOINT_WEIGHTS, RAMP_MERGE_JOINT_WEIGHTS
from sb3_quadq.experiments import compare, processes, report
from sb3_quadq.experiments.matrix import HARD_TARGET
from sb3_quadq.provenance import code_commit
from sb3_quadq.run_folder import read_state

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--envs", "RampMerge-v1", "--seeds", "0", "1", "--n-checkpoints", "2", "--checkpoint-episodes", "3"]
REPORT_FILES = ["report.html", "report.md", "results.csv", "provenance.json", "figures/RampMerge-v1_curves.png",
                "figures/RampMerge-v1_fig6.png"]  # fmt: skip


def records(out: Path) -> dict[str, dict]:
    return {str(run): compare.read_run_file(run, out) for run in report.discover_runs(out)}


def check_report(out: Path, algos: list[str], n_seeds: int = 2, n_checkpoints: int = 2) -> None:
    for name in REPORT_FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    results = pd.read_csv(out / "results.csv")
    assert len(results) == len(algos) * n_seeds * n_checkpoints  # algorithm × env × seed × checkpoint
    assert set(results["algo"]) == set(algos) and (results["episodes"] == 3).all()
    assert not results.duplicated(["algo", "env", "seed", "checkpoint"]).any()
    md, page = (out / "report.md").read_text(), (out / "report.html").read_text()
    for name in algos:
        label = compare.ENTRIES[name].label
        assert f"| {label} | {n_seeds}/{n_seeds} |" in md
        assert f"<td>{label}</td>" in page
    assert "IQM return [95 % CI]" in md and "P(QuadQ > algo)" in md and "Versions: python" in md
    assert "| success [95 % CI] | success (commanded) | collisions [95 % CI] | timeouts [95 % CI] |" in md
    for env in set(results["env"]):  # the learning curves (in steps and in time) and the performance profiles
        assert (out / "figures" / f"{env}_curves.png").is_file() and (out / "figures" / f"{env}_profiles.png").is_file()
    assert results["train_seconds"].gt(0).all()
    assert {"success_rate_commanded", "commanded_episodes"} <= set(results.columns)
    assert "http://" not in page and "https://" not in page and "<script" not in page  # opens with no network
    for run in report.discover_runs(out):  # each run folder is a normal train.py log folder
        run_dir = run.run_dir(out)
        assert (run_dir / "evaluations.npz").is_file() and (run_dir / "checkpoint_metrics.csv").is_file()
        assert (run_dir / run.env / "config.yml").is_file()


def test_commands_of_the_ablations(tmp_path):
    settings = compare.Settings(500, 2, 3, {"quadq": str(ROOT / "zoo_configs" / "quadq.yml")}, ["gamma:0.99"])
    mlp = compare.train_command(compare.Run("quadq-mlp", "RampMerge-v1", 3), tmp_path, settings)
    assert mlp[mlp.index("--algo") + 1] == "quadq" and mlp[mlp.index("--seed") + 1] == "3"
    assert mlp[mlp.index("-n") + 1] == "500" and mlp[mlp.index("--num-threads") + 1] == "1"
    params = mlp[mlp.index("-params") + 1 :]
    assert params == ["gamma:0.99", "policy_kwargs:dict(dict(), action_net='mlp')"]
    no_pretrain = compare.train_command(compare.Run("quadq-no-pretrain", "LaneChange-v0", 0), tmp_path, settings)
    assert no_pretrain[no_pretrain.index("-params") + 1 :] == ["gamma:0.99", "pretrain_steps:0"]



@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_baseline_entries_at_quadqs_discount(tmp_path, algo):
    settings = compare.Settings(500, 2, 3, {algo: str(ROOT / "zoo_configs" / f"{algo}.yml")}, [])
    command = compare.train_command(compare.Run(f"{algo}-gamma-0.99", "LaneChange-v0", 1), tmp_path, settings)
    assert command[command.index("--algo") + 1] == algo
    assert command[command.index("--conf-file") + 1].endswith(f"zoo_configs/{algo}.yml")  # the committed config
    assert command[command.index("-params") + 1 :] == ["gamma:0.99"]
    assert compare.ENTRIES[f"{algo}-gamma-0.99"].label == f"{algo.upper()}, γ 0.99"


FAST_CONFIG = ROOT / "zoo_configs" / "quadq_fast.yml"


@pytest.mark.parametrize(
    ("name", "params"),
    [
        ("quadq-fast", []),
        ("quadq-fast-no-nstep", ["n_steps:1"]),
        ("quadq-fast-no-twin", None),  # the config's policy_kwargs, twin_value replaced: per env, below
        ("quadq-fast-1-gradient-step", ["gradient_steps:1"]),
        ("quadq-fast-constant-noise", ["exploration_noise_final_std:None", "mirror_augmentation:False"]),
        ("quadq-fast-noise-decay", ["exploration_noise_final_std:0.02"]),
        ("quadq-fast-smooth", ["mu_smoothness_coef:0.3"]),
        ("quadq-fast-sighted", ["policy_kwargs:'dict(twin_value=True)'"]),
        ("quadq-fast-batch-256", ["batch_size:256"]),
        ("quadq-fast-hard-target", ["tau:1.0", "target_update_interval:1000"]),
        ("quadq-fast-3-step", ["n_steps:3"]),
        ("quadq-fast-hard-target-3-step", ["tau:1.0", "target_update_interval:1000", "n_steps:3"]),
        ("quadq-fast-hard-target-3-step-sighted",
         ["tau:1.0", "target_update_interval:1000", "n_steps:3", "policy_kwargs:'dict(twin_value=True)'"]),
        ("quadq-fast-hard-target-3-step-batch-256", ["tau:1.0", "target_update_interval:1000", "n_steps:3", "batch_size:256"]),
    ],
)
@pytest.mark.parametrize("env", ["RampMerge-v1", "LaneChange-v0"])
def test_commands_of_the_fast_entry_and_its_ablations(tmp_path, name, params, env):
    """quadq-fast and its ablations train with zoo_configs/quadq_fast.yml, each ablation turning one option off."""
    args = compare.parse_args(["--out", str(tmp_path), "--algos", "quadq", name])
    assert args.conf_files == {"quadq": str(ROOT / "zoo_configs" / "quadq.yml"), "quadq_fast": str(FAST_CONFIG)}
    settings = compare.Settings(None, 2, 3, args.conf_files, [])
    command = compare.train_command(compare.Run(name, env, 1), tmp_path, settings)
    if params is None:
        params = [f"policy_kwargs:dict({compare.config_entry(FAST_CONFIG, env)['policy_kwargs']}, twin_value=False)"]
    assert command[command.index("--algo") + 1] == "quadq"
    assert command[command.index("--conf-file") + 1] == str(FAST_CONFIG)
    if params:
        assert command[command.index("-params") + 1 :] == params
    else:
        assert "-params" not in command
    config = compare.config_entry(FAST_CONFIG, env)  # the options the ablations turn off are on in the config
    assert config["n_steps"] > 1 and config["gradient_steps"] > 1
    decays = {"RampMerge-v1": True, "LaneChange-v0": False}[env]  # the noise schedule is per task
    assert (config.get("exploration_noise_final_std") is not None) == decays and config["exploration_fraction"] == 0.5
    blind = {"RampMerge-v1": {"pid_rate_mask": [1, 0], "excluded_features": {"observation": [1], "control_error_rate": [1]}},
             "LaneChange-v0": {"excluded_features": {"observation": [5]}}}[env]  # no head reads the last action
    assert eval(config["policy_kwargs"]) == {"twin_value": True, **blind}
    assert config["batch_size"] == 64
    for item in params:  # what train.py -params does with each (rl_zoo3's StoreDict evaluates the value)
        key, value = item.split(":", 1)
        expected = {"n_steps": 3 if "3-step" in name else 1, "gradient_steps": 1, "mu_smoothness_coef": 0.3,
                    "batch_size": 256, "tau": 1.0, "target_update_interval": 1000,
                    "policy_kwargs": "dict(twin_value=True)" if name.endswith("sighted") else
                    {"twin_value": False, **blind},
                    "exploration_noise_final_std": 0.02 if name.endswith("decay") else None,
                    "mirror_augmentation": False}  # fmt: skip
        assert eval(value) == expected[key]
    assert "mu_smoothness_coef" not in config  # the comfort option is added by quadq-fast-smooth, off in the config
    quadq = compare.train_command(compare.Run("quadq", env, 1), tmp_path, settings)
    assert quadq[quadq.index("--conf-file") + 1] == str(ROOT / "zoo_configs" / "quadq.yml")


def _quadq_arguments(env: str, entry: str) -> dict:
    """The QuadQ constructor arguments, defaults included, that an entry's hyperparameters give on ``env``."""
    hyperparams = {**compare.config_entry(FAST_CONFIG, env), **compare.ENTRIES[entry].overrides}
    del hyperparams["n_timesteps"], hyperparams["policy"]  # the zoo's, not QuadQ's
    bound = inspect.signature(QuadQ).bind_partial(**hyperparams)
    bound.apply_defaults()
    return dict(bound.arguments)


@pytest.mark.parametrize(("env", "own", "other"), [("LaneChange-v0", "quadq-fast-constant-noise", "quadq-fast-noise-decay"),
                                                   ("RampMerge-v1", "quadq-fast-noise-decay", "quadq-fast-constant-noise")])
def test_the_noise_entry_of_a_tasks_own_schedule_is_quadq_fast(env, own, other):
    """The noise schedule is per task: the entry with the task's own schedule builds quadq-fast's QuadQ argument for
    argument (so the lane study's constant-noise runs are quadq-fast's), the other entry does not."""
    assert _quadq_arguments(env, own) == _quadq_arguments(env, "quadq-fast")
    assert _quadq_arguments(env, other) != _quadq_arguments(env, "quadq-fast")


@pytest.mark.parametrize("entry", ["quadq-fast-hard-target", "quadq-fast-3-step", "quadq-fast-hard-target-3-step"])
def test_polyak_and_10_step_entries(entry):
    """The merge's Polyak targets (tau 0.005 after every gradient step) and 10-step returns; the lane change has
    neither, so there each entry that turns them off builds quadq-fast's QuadQ."""
    merge = _quadq_arguments("RampMerge-v1", "quadq-fast")
    assert (merge["tau"], merge["target_update_interval"], merge["n_steps"]) == (0.005, 1, 10)
    ablation = _quadq_arguments("RampMerge-v1", entry)
    off = {"quadq-fast-hard-target": HARD_TARGET, "quadq-fast-3-step": {"n_steps": 3},
           "quadq-fast-hard-target-3-step": {**HARD_TARGET, "n_steps": 3}}  # HARD_TARGET: quadq_tuned.yml's, tested below
    assert ablation == {**merge, **off[entry]}
    assert _quadq_arguments("LaneChange-v0", entry) == _quadq_arguments("LaneChange-v0", "quadq-fast")


def _fast_entry_params(tmp_path: Path, entry: str, env: str) -> dict:
    """The hyperparameters that an entry's train.py command sets with -params, as train.py evaluates them."""
    settings = compare.Settings(500, 2, 3, {"quadq_fast": str(FAST_CONFIG)}, [])
    command = compare.train_command(compare.Run(entry, env, 1), tmp_path, settings)
    return compare.evaluate_params(command[command.index("-params") + 1 :])


@pytest.mark.parametrize("weight", [0.15, 0.25])
def test_lateral_weight_entries(tmp_path, weight):
    """quadq-fast with only the env's lateral-deviation weight raised: train.py's -params give the env that weight and
    Table 1's / the joint task's defaults for the others, and quadq-fast's QuadQ otherwise."""
    entry = f"quadq-fast-lateral-{weight}"
    env_kwargs = _fast_entry_params(tmp_path, entry, "LaneChangeJoint-v0")["env_kwargs"]
    env = gym.make("LaneChangeJoint-v0", **env_kwargs).unwrapped
    assert env.config["reward_weights"] == {**LANE_CHANGE_JOINT_WEIGHTS, "lateral_deviation": weight}
    env.close()
    assert set(compare.ENTRIES[entry].overrides) == {"env_kwargs", "mirror_augmentation"}  # quadq-fast's config otherwise
    assert not compare.ENTRIES[entry].overrides["mirror_augmentation"]  # as the pilot ran
    assert compare.ENTRIES[entry].config_name == compare.ENTRIES["quadq-fast"].config_name


@pytest.mark.parametrize(
    "entry, lateral_weight", [("quadq-fast-penalty-300", 0.05), ("quadq-fast-lateral-0.25-penalty-300", 0.25)]
)
def test_penalty_entries(tmp_path, entry, lateral_weight):
    """quadq-fast-penalty-300 (and with w_s2 0.25): the joint merge with every failure ending at -300 (the env's
    <reason>_penalty keys) and quadq-fast's QuadQ otherwise; an episode that fails returns below -300."""
    env_kwargs = _fast_entry_params(tmp_path, entry, "RampMergeJoint-v0")["env_kwargs"]
    env = gym.make("RampMergeJoint-v0", **env_kwargs)
    penalties = {key: value for key, value in env.unwrapped.config.items() if key.endswith("_penalty")}
    assert penalties == {**{f"{reason}_penalty": -300.0 for reason in (*MERGE_FAILURES, "offroad")}, "timeout_penalty": -50.0}
    assert env.unwrapped.config["reward_weights"] == {**RAMP_MERGE_JOINT_WEIGHTS, "lateral_deviation": lateral_weight}
    assert set(compare.ENTRIES[entry].overrides) == {"env_kwargs"}
    env.reset(seed=0)
    total, terminated, truncated = 0.0, False, False
    while not (terminated or truncated):  # the zero action leaves the ramp at its curve
        _, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        total += reward
    assert info["termination_reason"] == "offroad" and total < -300
    env.close()


@pytest.mark.parametrize("env", ["LaneChangeJoint-v0", "RampMergeJoint-v0"])
def test_wide_entry(tmp_path, env):
    """quadq-fast-wide: quadq-fast's policy_kwargs on each task (what its heads read) with every head's hidden layers
    [256, 256], and the QuadQ that train.py builds from them has those layers."""
    policy_kwargs = _fast_entry_params(tmp_path, "quadq-fast-wide", env)["policy_kwargs"]
    assert policy_kwargs == {**eval(compare.config_entry(FAST_CONFIG, env)["policy_kwargs"]), "net_arch": [256, 256]}
    assert compare.ENTRIES["quadq-fast-wide"].overrides == {"mirror_augmentation": False}  # as the pilot ran
    model = QuadQ("QuadQPolicy", gym.make(env), policy_kwargs=policy_kwargs, device="cpu")
    heads = model.policy.q_net.head_nets
    assert sum(len(net.out_dims) for net in heads) == len(model.policy.q_net.head_names) == 6  # m, two V, three PID
    assert all([shape[2] for shape in net.shapes[0:-2:2]] == [256, 256] for net in heads)


def test_constant_noise_bound_entry(tmp_path):
    """quadq-fast-constant-noise-bound-2: quadq-fast's config on the joint lane change with constant noise and the μ
    heads' bound at 2, which the QuadQ that train.py builds from the -params keeps (a β_sen head at -3 is penalised)."""
    params = _fast_entry_params(tmp_path, "quadq-fast-constant-noise-bound-2", "LaneChangeJoint-v0")
    config_kwargs = eval(compare.config_entry(FAST_CONFIG, "LaneChangeJoint-v0")["policy_kwargs"])
    assert params["policy_kwargs"] == {**config_kwargs, "mu_preactivation_bound": 2.0}
    assert params["exploration_noise_final_std"] is None
    model = QuadQ("QuadQPolicy", gym.make("LaneChangeJoint-v0"), policy_kwargs=params["policy_kwargs"], device="cpu")
    heads = {"a_max": th.zeros(4, 2), "beta_sen": th.full((4, 2), -3.0), "t_trs": th.zeros(4, 4)}
    assert model.policy.q_net.mu_bound_penalty(heads).item() == pytest.approx(1.0)  # (-3 - (-2))^2


def test_bound_entry_keeps_the_noise_schedule(tmp_path):
    """quadq-fast-bound-2: quadq-fast's config on the joint merge with the μ heads' bound at 2 and nothing else changed
    (the decaying noise kept, no mirror on the merge)."""
    assert compare.ENTRIES["quadq-fast-bound-2"].overrides == {}
    params = _fast_entry_params(tmp_path, "quadq-fast-bound-2", "RampMergeJoint-v0")
    config_kwargs = eval(compare.config_entry(FAST_CONFIG, "RampMergeJoint-v0")["policy_kwargs"])
    assert params == {"policy_kwargs": {**config_kwargs, "mu_preactivation_bound": 2.0}}  # the rest: quadq_fast.yml's


def _merge_entry_round_trip(tmp_path: Path, entry: str, policy_kwargs: dict) -> QuadQ:
    """An entry that adds only ``policy_kwargs`` to quadq-fast's joint merge: its -params are exactly those, and the
    QuadQ that train.py builds from them, saved and loaded."""
    assert compare.ENTRIES[entry].overrides == {}
    params = _fast_entry_params(tmp_path, entry, "RampMergeJoint-v0")
    config_kwargs = eval(compare.config_entry(FAST_CONFIG, "RampMergeJoint-v0")["policy_kwargs"])
    assert params == {"policy_kwargs": {**config_kwargs, **policy_kwargs}}
    model = QuadQ("QuadQPolicy", gym.make("RampMergeJoint-v0"), policy_kwargs=params["policy_kwargs"], device="cpu")
    model.save(tmp_path / "model.zip")
    return QuadQ.load(tmp_path / "model.zip", device="cpu")


def test_lateral_speed_floor_entry(tmp_path):
    """quadq-fast-lateral-speed-t-min-1: quadq-fast's config on the joint merge with T_trs ≥ 1 s on its lateral-speed
    channel only; the QuadQ that train.py builds from the -params keeps the floors through save and load."""
    loaded = _merge_entry_round_trip(tmp_path, "quadq-fast-lateral-speed-t-min-1", {"pid_t_trs_min": [0.1, 1.0, 0.1, 0.1]})
    assert th.allclose(loaded.policy.q_net.t_trs_min, th.tensor([0.1, 1.0, 0.1, 0.1]))


def test_gamma_entry(tmp_path):
    """quadq-fast-gamma-0.999: quadq-fast's config with only the discount changed, which the QuadQ that train.py
    builds from the -params uses (its 10-step returns then discount by 0.999 ** 10)."""
    params = _fast_entry_params(tmp_path, "quadq-fast-gamma-0.999", "RampMergeJoint-v0")
    assert params == {"gamma": 0.999}
    both = _fast_entry_params(tmp_path, "quadq-fast-gamma-0.999-shared-lateral-t-trs", "RampMergeJoint-v0")
    shared = _fast_entry_params(tmp_path, "quadq-fast-shared-lateral-t-trs", "RampMergeJoint-v0")
    assert both == {**shared, "gamma": 0.999}
    config = compare.config_entry(FAST_CONFIG, "RampMergeJoint-v0")
    assert config["gamma"] == 0.99 and config["n_steps"] == 10
    model = QuadQ("QuadQPolicy", gym.make("RampMergeJoint-v0"), gamma=params["gamma"], n_steps=10, device="cpu")
    assert model.gamma == 0.999


def test_shared_lateral_t_trs_entry(tmp_path):
    """quadq-fast-shared-lateral-t-trs: quadq-fast's config on the joint merge with its two lateral channels on one
    T_trs (the T_trs head has three outputs); the QuadQ that train.py builds keeps the groups through save and load."""
    loaded = _merge_entry_round_trip(tmp_path, "quadq-fast-shared-lateral-t-trs", {"pid_t_trs_groups": [0, 0, 1, 2]})
    obs = {key: th.as_tensor(value)[None] for key, value in loaded.observation_space.sample().items()}
    _, _, t_trs = loaded.policy.q_net.pid_terms(loaded.policy.q_net.heads(obs))
    assert t_trs.shape == (1, 4) and t_trs[0, 0] == t_trs[0, 1]
    assert loaded.policy.q_net.t_trs_group.tolist() == [0, 0, 1, 2]


def test_yaw_bounds_entry(tmp_path):
    """quadq-fast-gamma-0.999-shared-lateral-t-trs-yaw-bounds: the entry before it plus a floor on the yaw's a_max and a
    cap on the lateral T_trs, which the QuadQ that train.py builds keeps through save and load."""
    entry = "quadq-fast-gamma-0.999-shared-lateral-t-trs-yaw-bounds"
    params = _fast_entry_params(tmp_path, entry, "RampMergeJoint-v0")
    before = _fast_entry_params(tmp_path, "quadq-fast-gamma-0.999-shared-lateral-t-trs", "RampMergeJoint-v0")
    bounds = {"pid_a_max_min": [0.5, 0.0], "pid_t_trs_max": [2.0, 2.0, None, None]}
    assert params == {**before, "policy_kwargs": {**before["policy_kwargs"], **bounds}}
    model = QuadQ("QuadQPolicy", gym.make("RampMergeJoint-v0"), gamma=params["gamma"], policy_kwargs=params["policy_kwargs"],
                  device="cpu")  # fmt: skip
    model.save(tmp_path / "model.zip")
    q_net = QuadQ.load(tmp_path / "model.zip", device="cpu").policy.q_net
    obs = {key: th.as_tensor(value)[None] for key, value in model.observation_space.sample().items()}
    a_max, _, t_trs = q_net.pid_terms(q_net.heads(obs))
    assert a_max[0, 0] >= 0.5 and (t_trs[0, :2] <= 2.0).all() and q_net.t_trs_capped.tolist() == [True, True, False, False]


@pytest.mark.parametrize(("entry", "change", "lane"), [
    ("quadq-fast-hard-target-3-step-sighted", {"policy_kwargs": "dict(twin_value=True)"}, "quadq-fast-sighted"),
    ("quadq-fast-hard-target-3-step-batch-256", {"batch_size": 256}, "quadq-fast-batch-256")])
def test_the_entries_of_levers_measured_before_polyak_and_10_step(entry, change, lane):
    """The merge's runs of the sighted heads and of batch 256 from before its sixth and seventh options have entries of
    their own: the config before them plus that one change; on the lane change they are the plain entries."""
    before = _quadq_arguments("RampMerge-v1", "quadq-fast-hard-target-3-step")
    assert _quadq_arguments("RampMerge-v1", entry) == {**before, **change}
    assert _quadq_arguments("RampMerge-v1", entry) != _quadq_arguments("RampMerge-v1", lane)
    assert _quadq_arguments("LaneChange-v0", entry) == _quadq_arguments("LaneChange-v0", lane)


def test_quadq_tuned_is_quadq_fast_without_its_options(tmp_path):
    """quadq-tuned trains quadq_tuned.yml as it is; quadq_fast.yml is that config with the four options added."""
    args = compare.parse_args(["--out", str(tmp_path), "--algos", "quadq-tuned", "quadq-fast"])
    tuned = ROOT / "zoo_configs" / "quadq_tuned.yml"
    assert args.conf_files == {"quadq_tuned": str(tuned), "quadq_fast": str(FAST_CONFIG)}
    settings = compare.Settings(None, 2, 3, args.conf_files, [])
    command = compare.train_command(compare.Run("quadq-tuned", "LaneChange-v0", 0), tmp_path, settings)
    assert command[command.index("--conf-file") + 1] == str(tuned) and "-params" not in command
    options = {"n_steps", "gradient_steps", "policy_kwargs", "exploration_noise_final_std", "exploration_fraction"}
    targets = set(HARD_TARGET)  # the tuned config's hard copy, replaced by Polyak averaging on the merge
    polyak = {"LaneChange-v0": HARD_TARGET, "RampMerge-v1": {"tau": 0.005, "target_update_interval": 1}}
    for env in ("LaneChange-v0", "RampMerge-v1"):
        base, fast = compare.config_entry(tuned, env), compare.config_entry(FAST_CONFIG, env)
        assert {key: value for key, value in fast.items() if key not in options | targets} == {
            key: value for key, value in base.items() if key not in targets
        }, env
        assert not options & set(base), env
        assert {key: base[key] for key in targets} == HARD_TARGET and {key: fast[key] for key in targets} == polyak[env]


def test_conf_file_replaces_the_config_of_an_algo_or_of_an_entrys_own(tmp_path):
    mine, fast = tmp_path / "mine.yml", tmp_path / "fast.yml"
    mine.write_text("RampMerge-v1: {}")
    fast.write_text("RampMerge-v1: {policy_kwargs: 'dict(twin_value=True, net_arch=[32])'}")
    algos = ["--out", str(tmp_path / "r"), "--algos", "quadq", "quadq-mlp", "quadq-fast", "quadq-fast-no-twin", "td3"]
    args = compare.parse_args([*algos, "--conf-file", f"quadq={mine}"])
    assert args.conf_files == {"quadq": str(mine), "quadq_fast": str(FAST_CONFIG),
                               "td3": str(ROOT / "zoo_configs" / "td3.yml")}  # fmt: skip
    args = compare.parse_args([*algos, "--conf-file", f"quadq_fast={fast}", f"td3={mine}"])
    assert args.conf_files == {"quadq": str(ROOT / "zoo_configs" / "quadq.yml"), "quadq_fast": str(fast), "td3": str(mine)}
    settings = compare.Settings(None, 2, 3, args.conf_files, [])
    for name, expected in (("quadq-mlp", ROOT / "zoo_configs" / "quadq.yml"), ("quadq-fast-no-twin", fast)):
        command = compare.train_command(compare.Run(name, "RampMerge-v1", 0), tmp_path, settings)
        assert command[command.index("--conf-file") + 1] == str(expected)
    # The entry's policy_kwargs are added to those of the config it runs with, its own keys replacing the config's.
    assert command[-1] == "policy_kwargs:dict(dict(twin_value=True, net_arch=[32]), twin_value=False)"
    assert eval(command[-1].split(":", 1)[1]) == {"twin_value": False, "net_arch": [32]}


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--algos", "quadq", "ppo2"], "--algos: unknown ['ppo2']"),
        (["--algos", "quadq", "--n-jobs", "0"], "--n-jobs must be >= 1"),
        (["--algos", "quadq", "--conf-file", "td3=x.yml"], "--conf-file 'td3=x.yml': expected ALGO=PATH with ALGO among"),
        (["--algos", "quadq", "--conf-file", "quadq_fast=x.yml"], "with ALGO among ['quadq']"),
        (["--algos", "quadq-fast", "--conf-file", "quadq_fast=x.yml"], "--conf-file 'quadq_fast=x.yml': no such file"),
        (["--algos", "quadq", "--hyperparams", "gamma=0.9"], "--hyperparams: expected KEY:VALUE"),
        (["--algos", "quadq", "--hyperparams", "gamma:0.9", "learning_rate:lin_5e-4"],
         "--hyperparams 'learning_rate:lin_5e-4': the value is not a Python expression"),
        (["--algos", "quadq", "--seeds", "0", "0"], "--seeds: repeated seeds"),
    ],
)
def test_bad_flags_are_clear_errors(tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as error:
        compare.main(["--out", str(tmp_path / "r"), *flags])
    assert error.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def child_of(log_folder: Path) -> int | None:
    """PID of the train.py process writing into ``log_folder``."""
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmdline = (proc / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"sb3_quadq.zoo" in cmdline and str(log_folder).encode() in cmdline:
                return int(proc.name)
    return None


@pytest.mark.slow
def test_local_matrix_kill_rerun_and_report(tmp_path):
    out = tmp_path / "report"
    cmd = [sys.executable, "-m", "sb3_quadq.experiments.compare", "--algos", "quadq-mlp", "td3", *TINY,
           "--n-timesteps", "1500", "--n-jobs", "2", "--out", str(out)]  # fmt: skip
    victim = compare.Run("quadq-mlp", "RampMerge-v1", 1)
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # Kill the victim's train.py (kill -9) once it has its first checkpoint, before it ends.
    deadline, killed = time.monotonic() + 300, False
    while time.monotonic() < deadline and proc.poll() is None and not killed:
        run_dir = victim.run_dir(out)
        state = read_state(run_dir) if run_dir is not None else None
        pid = child_of(victim.log_folder(out))
        if state is not None and state["completed"] == 1 and pid is not None:
            os.kill(pid, signal.SIGKILL)
            killed = True
        time.sleep(0.05)
    output = proc.communicate(timeout=600)[0]
    assert killed, output[-3000:]
    assert proc.returncode == 1, output[-3000:]  # one run failed: the command says so, the others finished
    assert "FAILED: quadq-mlp/RampMerge-v1/seed1" in output and "1 runs not finished" in output
    first = records(out)
    assert first[str(victim)]["status"] == "failed" and first[str(victim)]["returncode"] == -signal.SIGKILL
    assert all(r["status"] == "done" for name, r in first.items() if name != str(victim))

    # The same command again: the killed run resumes from its checkpoint, the finished ones are left alone.
    result = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "4 runs, 3 finished before, 1 to run" in result.stdout
    second = records(out)
    assert second[str(victim)]["status"] == "done" and second[str(victim)]["attempts"] == 2
    assert "--resume" in second[str(victim)]["command"]
    assert "Resuming" in (victim.log_folder(out) / compare.TRAIN_LOG).read_text()
    for name, record in first.items():
        if name != str(victim):
            assert second[name] == record  # not rerun
    config = yaml.load((victim.run_dir(out) / "RampMerge-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(config)["policy_kwargs"]["action_net"] == "mlp"  # the ablation really ran with the MLP action network
    check_report(out, ["quadq-mlp", "td3"])
    assert json.loads((out / "provenance.json").read_text())["invocations"][-1]["settings"]["n_timesteps"] == 1500
    # Wall-clock is train.py's clock, summed over attempts up to each one's last checkpoint (run.json misses kills).
    results = pd.read_csv(out / "results.csv")
    victim_wall = results[(results["algo"] == "quadq-mlp") & (results["seed"] == 1)]["wall_seconds"]
    timing = json.loads((victim.run_dir(out) / "timing.json").read_text())
    assert victim_wall.tolist() == pytest.approx([timing["wall_seconds"]] * 2)
    assert second[str(victim)]["commit"] == compare.code_commit()
    assert f"Code that trained the runs: sb3-quadq `{compare.code_commit()}` (4 runs)" in (out / "report.md").read_text()

    # --report-only re-renders from the runs; other settings on the same folder are refused, not mixed in.
    (out / "report.md").unlink()
    compare.main(["--report-only", "--out", str(out)])
    assert (out / "report.md").is_file()
    with pytest.raises(SystemExit, match="was run with"):
        compare.main(["--algos", "td3", *TINY, "--n-timesteps", "700", "--out", str(out)])


def default_sigint() -> None:
    """In the child: Ctrl-C's default action, also when the tests run where SIGINT is ignored (a background job of a
    non-interactive shell, nohup ... &), whose children would inherit the ignore."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for_training(log_folder: Path, proc: subprocess.Popen, timeout: float = 120) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[0][-3000:]
        pid = child_of(log_folder)
        if pid is not None:
            return pid
        time.sleep(0.05)
    raise AssertionError(f"no train.py in {log_folder} after {timeout} s")


def pid_alive(pid: int, timeout: float) -> bool:
    """Whether ``pid`` (not our child) still runs after up to ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            return False
        if state == "Z":  # exited, not yet reaped
            return False
        time.sleep(0.1)
    return True


@pytest.mark.slow
def test_ctrl_c_stops_the_trainings_and_starts_no_queued_run_and_kill_9_leaves_no_orphan(tmp_path):
    out = tmp_path / "report"
    cmd = [sys.executable, "-m", "sb3_quadq.experiments.compare", "--algos", "quadq-mlp", "td3", *TINY,
           "--n-timesteps", "100000", "--n-jobs", "1", "--out", str(out)]  # fmt: skip
    first = compare.Run("quadq-mlp", "RampMerge-v1", 0)
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=default_sigint)  # fmt: skip
    pid = wait_for_training(first.log_folder(out), proc)
    proc.send_signal(signal.SIGINT)  # a terminal's Ctrl-C: the trainings run in their own sessions, so only here
    output = proc.communicate(timeout=60)[0]
    assert proc.returncode == 130 and "[compare] interrupted" in output, output[-3000:]
    assert not pid_alive(pid, timeout=5)
    assert compare.read_run_file(first, out)["status"] == "failed"  # retried by the next invocation
    assert sorted(str(run) for run in report.discover_runs(out)) == [str(first)]  # nothing queued was started

    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pid = wait_for_training(first.log_folder(out), proc)
    proc.kill()  # kill -9: no chance to stop anything, yet the training must not go on as an orphan
    proc.communicate(timeout=60)
    assert not pid_alive(pid, timeout=30)


def test_after_a_ctrl_c_the_next_invocation_in_the_same_process_starts_its_runs(tmp_path):
    run = compare.Run("td3", "RampMerge-v1", 0)
    settings = compare.Settings(100, 1, 1, {"td3": str(ROOT / "zoo_configs" / "td3.yml")}, [])
    processes.stop_all()  # as a Ctrl-C does
    try:
        record = compare.execute(run, tmp_path, settings)
        assert record["status"] == "failed" and "pid" not in compare.read_run_file(run, tmp_path)  # not started
    finally:
        compare.run_local([], tmp_path, settings, 1, compare.Progress(0, 0, 1))  # the interrupted invocation ends
    assert not processes.stopping()


@pytest.mark.slow
def test_ray_backend(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = tmp_path / "report"
        compare.main(["--algos", "quadq-no-pretrain", "ddpg", *TINY, "--n-timesteps", "300", "--backend", "ray",
                      "--out", str(out)])  # fmt: skip
    finally:
        ray.shutdown()
    check_report(out, ["quadq-no-pretrain", "ddpg"])
    assert all(r["status"] == "done" and r["attempts"] == 1 for r in records(out).values())
    config = yaml.load((compare.Run("quadq-no-pretrain", "RampMerge-v1", 0).run_dir(out) / "RampMerge-v1" / "config.yml")
                       .read_text(), Loader=yaml.UnsafeLoader)  # fmt: skip
    assert dict(config)["pretrain_steps"] == 0


@pytest.mark.slow
@pytest.mark.skipif(not (shutil.which("chromium") and shutil.which("chromedriver")), reason="needs chromium, chromedriver")
def test_report_renders_in_headless_chromium(tmp_path):
    pytest.importorskip("selenium")
    out = tmp_path / "report"
    compare.main(["--algos", "quadq", "sac", *TINY, "--n-timesteps", "200", "--n-jobs", "2", "--out", str(out)])
    screenshot = tmp_path / "report.png"
    assert check_in_chromium(out / "report.html", screenshot) == []
    assert screenshot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and screenshot.stat().st_size > 50_000
    (out / "figures" / "RampMerge-v1_fig6.png").unlink()  # and the check does see a broken image
    assert any("image did not load" in problem for problem in check_in_chromium(out / "report.html"))


def test_a_run_still_alive_from_a_killed_invocation_is_not_started_twice(tmp_path):
    run = compare.Run("td3", "RampMerge-v1", 0)
    folder = run.log_folder(tmp_path)
    folder.mkdir(parents=True)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "sb3_quadq.zoo", str(folder)])
    try:
        record = {"status": "running", "pid": sleeper.pid, "host": os.uname().nodename, "log_folder": str(folder)}
        deadline = time.monotonic() + 30
        while not compare.still_running(record) and time.monotonic() < deadline:  # until its cmdline is readable
            assert sleeper.poll() is None, "the stand-in train.py exited"
            time.sleep(0.05)
        assert compare.still_running(record)
        compare.write_run_file(folder, {"status": "running", "pid": sleeper.pid, "host": os.uname().nodename,
                                        "log_folder": str(folder), "command": "x"})  # fmt: skip
        settings = compare.Settings(100, 1, 1, {"td3": str(ROOT / "zoo_configs" / "td3.yml")}, [])
        record = compare.execute(run, tmp_path, settings)
        assert record["status"] == "failed" and compare.read_run_file(run, tmp_path)["pid"] == sleeper.pid
        assert not (folder / compare.TRAIN_LOG).exists()
    finally:
        sleeper.kill()
        sleeper.wait()
    assert not compare.still_running(compare.read_run_file(run, tmp_path))


def test_a_run_finished_by_another_invocation_meanwhile_is_not_relaunched(tmp_path, capsys):
    """Two compares on one --out with their runs in other orders: a queued run that the other finished after this one
    listed its work is left as it is (a relaunch would rewrite its run.json: a new start, attempt and wall-clock)."""
    flags = ["--algos", "td3", "--envs", "RampMerge-v1", "--seeds", "0", "--n-timesteps", "200", "--n-checkpoints", "1",
             "--checkpoint-episodes", "2", "--out", str(tmp_path)]  # fmt: skip
    compare.main(flags)
    run = compare.Run("td3", "RampMerge-v1", 0)
    record, log = (run.log_folder(tmp_path) / name for name in (compare.RUN_FILE, compare.TRAIN_LOG))
    before = record.read_bytes(), log.read_bytes()
    args = compare.parse_args(flags)
    settings = compare.Settings(args.n_timesteps, args.n_checkpoints, args.checkpoint_episodes, args.conf_files,
                                args.hyperparams)  # fmt: skip
    progress = compare.Progress(1, 0, 1)
    compare.run_local([run], tmp_path, settings, 1, progress)  # as the other invocation's queue would reach it
    assert (record.read_bytes(), log.read_bytes()) == before
    assert progress.done == 1 and progress.failed == 0
    assert "td3/RampMerge-v1/seed0 was finished meanwhile by another invocation; left as it is" in capsys.readouterr().out


def test_vectorised_probability_of_improvement_is_rliables():
    from rliable import metrics

    rng = np.random.default_rng(0)
    x, y = rng.normal(0, 1, (3, 40)), rng.normal(0.3, 1, (4, 40))
    y[:, :5] = x[0, :5]  # ties
    x[:, 5] = y[0, 5]
    assert report.mean_improvement_probability(x, y) == pytest.approx(metrics.probability_of_improvement(x, y), abs=1e-12)
    point, low, high = report.probability_of_improvement(x, y)
    assert 0 <= low <= point <= high <= 1



def test_bootstrap_intervals_are_reproducible():
    """rliable resamples from NumPy's global generator, not from the random_state it is given: the report seeds it, so
    one set of runs renders one set of intervals, and leaves the caller's generator where it was."""
    rng = np.random.default_rng(1)
    x, y, curves = rng.normal(0, 1, (3, 100)), rng.normal(0.2, 1, (3, 100)), rng.uniform(0, 1, (3, 12))
    np.random.seed(123)
    expected_draw = np.random.random()
    np.random.seed(123)
    first = report.final_estimates(x), report.probability_of_improvement(x, y), report.curve_estimates(curves)
    assert np.random.random() == expected_draw
    np.random.random(7)  # another global state: the same intervals
    again = report.final_estimates(x), report.probability_of_improvement(x, y), report.curve_estimates(curves)
    assert again[0] == first[0] and again[1] == first[1]
    assert all(np.array_equal(a, b) for a, b in zip(again[2], first[2], strict=True))
    assert report.final_estimates(x, seed=1)["iqm"][1:] != first[0]["iqm"][1:]  # the seed is what sets them


def final_rows(md: str) -> dict[str, str]:
    """The final table's lines by algorithm label (those before the endings table, which repeats the labels)."""
    table = md.split(report._ENDINGS_NOTE)[0]
    return {line.split(" | ")[0].lstrip("| "): line for line in table.splitlines() if line.startswith("| ")}


def fake_compare_run(out: Path, name: str, env: str, seed: int, success: list[float], commanded: list[float] | None,
                     **columns: list | float):  # fmt: skip
    """A finished compare run with one checkpoint; ``commanded=None``: written before that column existed; ``columns``
    adds more (e.g. ``termination_reason``, ``train_seconds``)."""
    run = compare.Run(name, env, seed)
    run_dir = run.log_folder(out) / run.entry.algo / f"{env}_1"
    (run_dir / "checkpoints").mkdir(parents=True)
    compare.write_run_file(run.log_folder(out), {"status": "done", "command": "x"})
    (run_dir / "checkpoints" / "state.json").write_text(json.dumps({"completed": 1, "n_checkpoints": 1, "timesteps": 100}))
    frame = pd.DataFrame({"checkpoint": 1, "timesteps": 100, "episode": range(len(success)), "return": np.arange(len(success)),
                          "is_success": success, "crashed": 0.0})  # fmt: skip
    for column in ("rms_jerk", "mean_abs_long_acc", "mean_abs_lat_acc", "completion_time"):
        frame[column] = 1.0
    if commanded is not None:
        frame["commanded"] = commanded
    for column, values in columns.items():
        frame[column] = values
    frame.to_csv(run_dir / "checkpoint_metrics.csv", index=False)


def test_report_shows_success_over_commanded_episodes(tmp_path):
    # QuadQ: 2 seeds; of 8 episodes 6 commanded, 4 of those succeed (the 2 lane-keeping ones succeed as well).
    fake_compare_run(tmp_path, "quadq", "LaneChange-v0", 0, [1.0, 1.0, 0.0, 1.0], [0.0, 1.0, 1.0, 1.0])
    fake_compare_run(tmp_path, "quadq", "LaneChange-v0", 1, [1.0, 1.0, 0.0, 1.0], [1.0, 0.0, 1.0, 1.0])
    fake_compare_run(tmp_path, "td3", "LaneChange-v0", 0, [1.0, 1.0, 1.0, 1.0], None)  # a run from before the column
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "| success [95 % CI] | success (commanded) | collisions [95 % CI] | timeouts [95 % CI] |" in md
    rows = final_rows(md)
    # Both seeds alike on every scenario: the bootstrap CI is the point; no termination reasons: no timeout rate.
    assert "| 75 % [75, 75] | 67 % (6/8) | 0 % [0, 0] | – |" in rows[compare.ENTRIES["quadq"].label]
    assert "| 100 % [100, 100] | – | 0 % [0, 0] | – |" in rows[compare.ENTRIES["td3"].label]
    results = pd.read_csv(tmp_path / "results.csv")
    quadq = results[results["algo"] == "quadq"].sort_values("seed")
    assert quadq["success_rate_commanded"].tolist() == pytest.approx([2 / 3, 2 / 3])
    assert quadq["commanded_episodes"].tolist() == [3, 3]
    assert results[results["algo"] == "td3"]["commanded_episodes"].isna().all()


def test_report_shows_how_the_final_test_episodes_ended(tmp_path):
    quadq = {0: ["success", "success", "forced_braking", "merge_failed"], 1: ["success"] * 3 + ["forced_braking"]}
    for seed, reasons in quadq.items():
        success = [float(r == "success") for r in reasons]
        fake_compare_run(tmp_path, "quadq", "RampMerge-v1", seed, success, success, termination_reason=reasons)
    reasons = ["success", "collision", "unsafe_merge", "unsafe_merge"]
    fake_compare_run(tmp_path, "td3", "RampMerge-v1", 0, [1.0, 0.0, 0.0, 0.0], None, termination_reason=reasons,
                     crashed=[0.0, 1.0, 0.0, 0.0])  # fmt: skip
    # Pendulum reports no success: its "truncated" is no failure, so it gets no table.
    fake_compare_run(tmp_path, "quadq", "Pendulum-v1", 0, [np.nan] * 4, None, termination_reason="truncated")
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    merge, pendulum = md.split("## RampMerge-v1")[1].split("## Reproducing")[0], md.split("## Pendulum-v1")[1]
    assert report._ENDINGS_NOTE in merge and report._ENDINGS_NOTE not in pendulum.split("## RampMerge-v1")[0]
    header = "| algorithm | episodes | success | collision | forced_braking | merge_failed | unsafe_merge |"
    assert header in merge
    label = compare.ENTRIES["quadq"].label
    assert f"| {label} | 8 | 62.5 % | 0.0 % | 25.0 % | 12.5 % | 0.0 % |" in merge  # both seeds pooled
    assert f"| {compare.ENTRIES['td3'].label} | 4 | 25.0 % | 25.0 % | 0.0 % | 0.0 % | 50.0 % |" in merge
    assert "forced_braking</th>" in (tmp_path / "report.html").read_text()


def test_report_shows_success_by_side(tmp_path):
    # The lane change's command: +1 left, -1 right, 0 none (lane keeping, not counted). QuadQ fails its right changes.
    for seed in (0, 1):
        fake_compare_run(tmp_path, "quadq", "LaneChange-v0", seed, [1.0, 1.0, 0.0, 1.0], [1.0, 1.0, 1.0, 0.0],
                         command=[1.0, 1.0, -1.0, 0.0])  # fmt: skip
    fake_compare_run(tmp_path, "sac", "LaneChange-v0", 0, [1.0, 0.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0],
                     command=[1.0, 1.0, -1.0, -1.0])  # fmt: skip
    fake_compare_run(tmp_path, "td3", "LaneChange-v0", 0, [1.0] * 4, [1.0] * 4)  # from before the column: left out
    fake_compare_run(tmp_path, "quadq", "RampMerge-v1", 0, [1.0] * 4, [1.0] * 4, command=1.0)  # one side: no table
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    lane, merge = md.split("## LaneChange-v0")[1].split("## RampMerge-v1")
    assert report._SIDES_NOTE in lane and report._SIDES_NOTE not in merge
    assert "| algorithm | left changes | success left | right changes | success right |" in lane
    assert f"| {compare.ENTRIES['quadq'].label} | 4 | 100 % | 2 | 0 % |" in lane  # both seeds pooled
    assert f"| {compare.ENTRIES['sac'].label} | 2 | 50 % | 2 | 100 % |" in lane
    assert f"| {compare.ENTRIES['td3'].label} |" not in lane.split(report._SIDES_NOTE)[1]
    assert "success right</th>" in (tmp_path / "report.html").read_text()


def test_report_rates_with_cis_performance_profiles_and_curves_in_time(tmp_path, monkeypatch):
    reasons = {0: ["success", "timeout", "success", "collision"], 1: ["success", "success", "timeout", "timeout"]}
    for seed, reason in reasons.items():
        success = [float(r == "success") for r in reason]
        fake_compare_run(tmp_path, "quadq", "LaneChange-v0", seed, success, success, termination_reason=reason,
                         train_seconds=120.0 + 60 * seed, crashed=[float(r == "collision") for r in reason])  # fmt: skip
    fake_compare_run(tmp_path, "td3", "LaneChange-v0", 0, [0.0, 1.0, 1.0, 1.0], None,
                     termination_reason=["timeout", "success", "success", "success"], train_seconds=300.0)  # fmt: skip
    figures = {}
    save = report._save
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.setdefault(path.name, fig) and save(fig, path))
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    rows = final_rows(md)
    quadq, td3 = rows[compare.ENTRIES["quadq"].label], rows[compare.ENTRIES["td3"].label]
    # 3 timeouts in 8 episodes; the CI comes from resampling the two seeds within each scenario.
    cells = quadq.split(" | ")
    header = next(line for line in md.splitlines() if line.startswith("| algorithm")).split(" | ")
    timeouts = cells[header.index("timeouts [95 % CI]")]
    assert timeouts.startswith("38 % [") and timeouts != "38 % [38, 38]"
    assert cells[header.index("collisions [95 % CI]")].startswith("12 % [0, 25]")
    assert " | 25 % [25, 25] | " in td3  # one seed: one timeout in four
    # Performance profiles: one per algorithm, from 1 (every episode above the lowest return) down to 0.
    assert "figures/LaneChange-v0_profiles.png" in md and (tmp_path / "figures" / "LaneChange-v0_profiles.png").is_file()
    returns_ax, success_ax = figures["LaneChange-v0_profiles.png"].axes[:2]
    assert len(returns_ax.lines) == 2 and len(success_ax.lines) == 2
    ys = returns_ax.lines[0].get_ydata()
    assert ys[0] >= ys[-1] and ys.min() >= 0.0 and ys.max() <= 1.0
    # Learning curves against train.py's clock: each algorithm's checkpoint at the mean of its seeds' times.
    curves = figures["LaneChange-v0_curves.png"].axes
    minutes = sorted(line.get_xdata()[0] for line in curves[2].lines)
    assert minutes == pytest.approx([2.5, 5.0])
    assert pd.read_csv(tmp_path / "results.csv")["train_seconds"].notna().all()


def test_ablation_report_measures_against_quadq_fast(tmp_path):
    """With QuadQ-fast in the report, P(X > algo) compares every other entry with QuadQ-fast, not the paper's QuadQ."""
    for name, returns in [("quadq-fast", [5.0, 6.0, 7.0, 8.0]), ("quadq-fast-no-twin", [0.0, 1.0, 2.0, 3.0]),
                          ("quadq", [0.0, 1.0, 2.0, 3.0]), ("sac", [9.0, 10.0, 11.0, 12.0])]:  # fmt: skip
        for seed in (0, 1):
            seconds = {"quadq-fast": 60.0 + 60 * seed, "sac": 600.0}.get(name)  # the others: runs from before the clock
            clock = {} if seconds is None else {"train_seconds": seconds}
            fake_compare_run(tmp_path, name, "LaneChange-v0", seed, [1.0] * 4, [1.0] * 4, **{"return": returns}, **clock)
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| algorithm")).split(" | ")
    column = header.index("P(QuadQ-fast > algo) [95 % CI]")
    assert "P(QuadQ > algo)" not in md
    rows = {label: line.split(" | ") for label, line in final_rows(md).items()}
    assert rows["QuadQ-fast"][column] == "–"
    assert rows[compare.ENTRIES["quadq-fast-no-twin"].label][column].startswith("1.00")  # fast wins every scenario
    assert rows["QuadQ"][column].startswith("1.00")
    assert rows["SAC"][column].startswith("0.00")
    assert report.reference_entry(["quadq", "sac"]) == "quadq"
    # Time to 90 % success on train.py's clock: the median over the seeds (1 and 2 min), unknown without the clock.
    steps, minutes = header.index("steps to 90 % success"), header.index("train time to 90 % success [min]")
    assert rows["QuadQ-fast"][steps] == "100 (2/2 seeds)" and rows["QuadQ-fast"][minutes] == "1.5 (2/2 seeds)"
    assert rows["SAC"][minutes] == "10.0 (2/2 seeds)" and rows["QuadQ"][minutes] == "–"


def test_an_entry_with_other_reward_weights_is_compared_by_the_weight_free_measures(tmp_path, monkeypatch):
    """The tuned-reward entry's returns are on another scale: no return cells, P, return curve or return profile."""
    weights = {"lateral_deviation": 0.1, "action": 0.2, "yaw_rate": 3.0, "time": 0.01}
    for name in ("quadq", "quadq-rewards-comfort"):
        for seed in (0, 1):
            fake_compare_run(tmp_path, name, "LaneChange-v0", seed, [1.0, 1.0, 0.0, 1.0], [1.0] * 4)
    for seed in (0, 1):  # what the RL Zoo records of the tuned entry's config
        run = compare.Run("quadq-rewards-comfort", "LaneChange-v0", seed)
        run_dir = run.log_folder(tmp_path) / "quadq" / "LaneChange-v0_1"
        (run_dir / "LaneChange-v0").mkdir()
        config = {"env_kwargs": {"config": {"reward_weights": weights}}}
        (run_dir / "LaneChange-v0" / "config.yml").write_text(yaml.dump(config))
    figures = {}
    save = report._save
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.setdefault(path.name, fig) and save(fig, path))
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| algorithm")).split(" | ")
    rows = {label: line.split(" | ") for label, line in final_rows(md).items()}
    tuned = rows["QuadQ, front's comfort weights †"]
    for column in ("IQM return [95 % CI]", "mean return [95 % CI]", "P(QuadQ > algo) [95 % CI]"):
        assert tuned[header.index(column)] == "–"
    assert rows["QuadQ"][header.index("IQM return [95 % CI]")] != "–"
    assert tuned[header.index("success [95 % CI]")] == "75 % [75, 75]"  # the weight-free measures stay
    assert f"Reward weights of QuadQ, front's comfort weights on LaneChange-v0: `{json.dumps(weights, sort_keys=True)}`" in md
    assert "An entry marked †" in md
    curves, profiles = figures["LaneChange-v0_curves.png"].axes, figures["LaneChange-v0_profiles.png"].axes
    assert len(curves[0].lines) == 1 and len(curves[1].lines) == 2  # return: QuadQ alone; success: both
    assert len(profiles[0].lines) == 1 and len(profiles[1].lines) == 2
    # The same weights as the env's, written out, are the env's.
    folder = compare.Run("quadq-rewards-comfort", "LaneChange-v0", 0).run_folder(tmp_path)
    paper = {"lateral_deviation": 0.05, "action": 0.5, "yaw_rate": 2.0, "time": 0.05}
    (folder.path / "LaneChange-v0" / "config.yml").write_text(yaml.dump({"env_kwargs": {"config": {"reward_weights": paper}}}))
    assert report.reward_weights(folder, "LaneChange-v0") == "default"


def test_report_settings_come_from_every_runs_record(tmp_path):
    """A folder filled by several invocations (other entries, other configs) lists every run's config and budget,
    not only the last invocation's."""
    configs = {"quadq-fast": ("quadq_fast", "/c/quadq_fast.yml"), "quadq-fast-no-twin": ("quadq_fast", "/c/quadq_fast.yml"),
               "sac": ("sac", "/c/sac.yml")}  # fmt: skip
    for name, (config, path) in configs.items():
        fake_compare_run(tmp_path, name, "LaneChange-v0", 0, [1.0] * 4, [1.0] * 4)
        settings = {"n_timesteps": 60000, "n_checkpoints": 1, "checkpoint_episodes": 4, "conf_files": {config: path},
                    "hyperparams": []}  # fmt: skip
        compare.write_run_file(compare.Run(name, "LaneChange-v0", 0).log_folder(tmp_path),
                               {"status": "done", "command": "x", "settings": settings})  # fmt: skip
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "Zoo configs: `/c/quadq_fast.yml` (quadq-fast, quadq-fast-no-twin), `/c/sac.yml` (sac)." in md
    assert "Budget: 60000 env steps per run, the same for every algorithm;" in md
    # The repository's configs by their place in it, whichever checkout ran them: two checkouts are one config line.
    for name, checkout in (("quadq-fast", "/work/a"), ("quadq-fast-no-twin", "/work/b")):
        settings = {"n_timesteps": 60000, "n_checkpoints": 1, "checkpoint_episodes": 4,
                    "conf_files": {"quadq_fast": f"{checkout}/zoo_configs/quadq_fast.yml"}, "hyperparams": []}  # fmt: skip
        compare.write_run_file(compare.Run(name, "LaneChange-v0", 0).log_folder(tmp_path),
                               {"status": "done", "command": "x", "settings": settings})  # fmt: skip
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "Zoo configs: `zoo_configs/quadq_fast.yml` (quadq-fast, quadq-fast-no-twin), `/c/sac.yml` (sac)." in md
    # One run with another budget: both budgets, and no claim that they are the same.
    fake_compare_run(tmp_path, "quadq", "LaneChange-v0", 0, [1.0] * 4, [1.0] * 4)
    config_budget = {"status": "done", "command": "x", "settings": {"n_timesteps": None, "conf_files": {}}}
    compare.write_run_file(compare.Run("quadq", "LaneChange-v0", 0).log_folder(tmp_path), config_budget)
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "Budget: 60000 / each zoo config's n_timesteps env steps per run, each run's in its command;" in md
    # Budgets in their numeric order (100000 after 60000, not before it as a string would be).
    fake_compare_run(tmp_path, "ddpg", "LaneChange-v0", 0, [1.0] * 4, [1.0] * 4)
    longer = {"status": "done", "command": "x", "settings": {"n_timesteps": 100000, "conf_files": {}}}
    compare.write_run_file(compare.Run("ddpg", "LaneChange-v0", 0).log_folder(tmp_path), longer)
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "Budget: 60000 / 100000 / each zoo config's n_timesteps env steps" in md
    assert "Overrides" not in md  # no run had --hyperparams
    # --hyperparams from the runs' records: one run with them is not every run.
    longer["settings"]["hyperparams"] = ["gamma:0.9"]
    compare.write_run_file(compare.Run("ddpg", "LaneChange-v0", 0).log_folder(tmp_path), longer)
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "Overrides (`-params`) differ between the runs: each run's are in its command" in md
    assert "Overrides for every run" not in md
    for name in ("quadq-fast", "quadq-fast-no-twin", "sac", "quadq"):
        record = compare.read_run_file(compare.Run(name, "LaneChange-v0", 0), tmp_path)
        record["settings"]["hyperparams"] = ["gamma:0.9"]
        compare.write_run_file(compare.Run(name, "LaneChange-v0", 0).log_folder(tmp_path), record)
    report.write_report(tmp_path)
    assert "Overrides for every run (`-params`): `gamma:0.9`." in (tmp_path / "report.md").read_text()


def test_report_header_says_which_seeds_its_tables_hold_mid_study(tmp_path):
    """A matrix with a seed still training names the seeds of its finished runs, not only the seeds planned."""
    for seed in (0, 1):
        fake_compare_run(tmp_path, "quadq-fast", "RampMerge-v1", seed, [1.0] * 4, [1.0] * 4)
    report.write_report(tmp_path)
    assert "Seeds: 0, 1. Runs: 2 finished of 2.\n" in (tmp_path / "report.md").read_text()
    compare.write_run_file(compare.Run("quadq-fast", "RampMerge-v1", 1).log_folder(tmp_path), {"status": "running"})
    report.write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "Seeds: 0, 1. Runs: 1 finished of 2. The tables and figures hold the finished runs only: seeds 0." in md


@pytest.mark.parametrize(
    ("algos", "title"),
    [
        (["sac", "quadq", "ddpg", "td3"], "QuadQ against DDPG, TD3 and SAC"),
        (["quadq", "quadq-mlp", "quadq-no-pretrain", "sac"], "QuadQ and its ablations against SAC"),
        (["quadq-fast-no-twin", "quadq-fast", "quadq-fast-no-nstep"], "QuadQ-fast and its ablations"),
        (["sac", "quadq-fast", "quadq"], "QuadQ-fast against QuadQ and SAC"),
        (["sac-gamma-0.99", "td3"], "TD3 against SAC, γ 0.99"),
        (["quadq-fast", "quadq", "td3-gamma-0.99", "sac-gamma-0.99"], "QuadQ-fast against QuadQ; TD3, γ 0.99 and SAC, γ 0.99"),
    ],
)
def test_report_title_names_what_it_compares(tmp_path, algos, title):
    for name in algos:
        fake_compare_run(tmp_path, name, "RampMerge-v1", 0, [1.0, 0.0], [1.0, 1.0])
    report.write_report(tmp_path)
    assert (tmp_path / "report.md").read_text().splitlines()[0] == f"# {title}"
    assert f"<h1>{title}</h1>" in (tmp_path / "report.html").read_text()


def test_report_names_the_machines_that_trained_the_runs(tmp_path):
    """Seeded runs repeat exactly only on alike CPUs: each run.json records its machine, the report lists them."""
    assert "AVX-512" in report.hardware()
    for seed, machine in ((0, "Linux, Intel Xeon with AVX-512"), (1, "Linux, AMD EPYC without AVX-512"), (2, None)):
        fake_compare_run(tmp_path, "quadq", "RampMerge-v1", seed, [1.0, 0.0], [1.0, 1.0])
        if machine is not None:
            folder = compare.Run("quadq", "RampMerge-v1", seed).log_folder(tmp_path)
            compare.write_run_file(folder, {**compare.read_run_file(compare.Run("quadq", "RampMerge-v1", seed), tmp_path),
                                            "hardware": machine})  # fmt: skip
    report.write_report(tmp_path)
    line = next(line for line in (tmp_path / "report.md").read_text().splitlines() if "Machines that trained" in line)
    for part in ("Linux, Intel Xeon with AVX-512 (1 runs)", "Linux, AMD EPYC without AVX-512 (1 runs)",
                 "not recorded in run.json (1 runs)"):  # fmt: skip
        assert part in line


def test_report_shows_the_note_of_a_moved_run(tmp_path):
    """A run moved to another entry keeps its command as it ran; its run.json ``note`` says why, in the runs table."""
    for seed in (0, 1):
        fake_compare_run(tmp_path, "quadq-fast-noise-decay", "LaneChange-v0", seed, [1.0, 0.0], [1.0, 1.0])
    report.write_report(tmp_path)
    assert "| note |" not in (tmp_path / "report.md").read_text()  # no run has one: no column
    folder = compare.Run("quadq-fast-noise-decay", "LaneChange-v0", 1).log_folder(tmp_path)
    note = "run as quadq-fast when quadq_fast.yml decayed the noise on LaneChange-v0"
    compare.write_run_file(folder, {"status": "done", "command": "x", "note": note})
    report.write_report(tmp_path)
    md, page = (tmp_path / "report.md").read_text(), (tmp_path / "report.html").read_text()
    assert "| command | note |" in md and f"| `x` | {note} |" in md and "| `x` |  |" in md
    assert f"<td>{note}</td>" in page


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_code_commit_is_marked_by_changes_to_the_code_only(tmp_path):
    """A report written into a tracked docs/results folder, or an edited note, leaves the commit unmarked; an edited
    module or zoo config marks it (the runs and reports record which code they come from)."""
    git = ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t"]
    for path in ("sb3_quadq/quadq.py", "zoo_configs/quadq.yml", "docs/results/report.md"):
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text("a\n")
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-qm", "c"], check=True)
    head = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    (tmp_path / "docs/results/report.md").write_text("b\n")
    (tmp_path / "sb3_quadq/new.py").write_text("untracked\n")
    assert code_commit(tmp_path) == head
    for path in ("sb3_quadq/quadq.py", "zoo_configs/quadq.yml"):
        (tmp_path / path).write_text("b\n")
        assert code_commit(tmp_path) == f"{head} (with uncommitted changes)"
        subprocess.run([*git, "checkout", "-q", path], check=True)
    assert code_commit(tmp_path) == head


def test_mirror_entries():
    """quadq-fast mirrors the replayed transitions on the joint lane change only (quadq-fast-mirror is quadq-fast there);
    quadq-fast-no-mirror is quadq-fast without it; the pilots measured before it keep it off."""
    fast = _quadq_arguments("LaneChangeJoint-v0", "quadq-fast")
    assert fast["mirror_augmentation"] and _quadq_arguments("LaneChangeJoint-v0", "quadq-fast-mirror") == fast
    assert _quadq_arguments("LaneChangeJoint-v0", "quadq-fast-no-mirror") == {**fast, "mirror_augmentation": False}
    for env in ("RampMergeJoint-v0", "LaneChange-v0", "RampMerge-v1"):
        assert not _quadq_arguments(env, "quadq-fast")["mirror_augmentation"], env
    for entry in ("quadq-fast-constant-noise", "quadq-fast-constant-noise-bound-2", "quadq-fast-wide"):
        assert not _quadq_arguments("LaneChangeJoint-v0", entry)["mirror_augmentation"], entry

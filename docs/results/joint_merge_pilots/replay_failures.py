"""Where the joint merge's failures come from: replay checkpoints (and the scripted PD) on the 100 test scenarios.

For each episode: its ending, when and where the merge was commanded, the ego's speed then, its lateral position at
the command and at the end, and over the last 3 s its mean |offset| and |heading error| to the lateral target lane
and, for a QuadQ model, the median of its yaw PID's terms (eq. 6-7: a_max and β_sen of the yaw acceleration, T_trs of
the lateral offset and lateral speed channels). This is how docs/environments.md ("The joint merge: how far the
return's optimum is from the failures") found the `merge_failed` endings to be lateral (a QuadQ checkpoint of the
`quadq-fast-penalty-300` pilot), and docs/results/README.md ("The joint merge's yaw PID") their T_trs::

    python docs/results/joint_merge_pilots/replay_failures.py RUN/checkpoints/checkpoint_04_66667_steps.zip \\
        --config '{"merge_failed_penalty": -300, ...}' --csv episodes.csv

``--trace EPISODE`` prints one test episode of the first model step by step instead (docs/results/README.md, "The
yaw's PID bounded").
"""

import argparse
import json

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq import QuadQ
from sb3_quadq.envs.reference_policies import ReferencePolicy
from sb3_quadq.evaluation import SCENARIO_SEED

LAST_STEPS = 30  # 3 s at 10 Hz
PID_COLUMNS = ("a_max_yaw", "beta_sen_yaw", "t_trs_offset", "t_trs_lateral_speed")


def yaw_pid_terms(policy, obs: dict) -> tuple[float, ...]:
    """(a_max, β_sen) of the yaw acceleration and T_trs of the two lateral channels at ``obs``; NaN for a non-QuadQ."""
    if not isinstance(policy, QuadQ):
        return (np.nan,) * len(PID_COLUMNS)
    tensors, _ = policy.policy.obs_to_tensor(obs)
    with th.no_grad():
        a_max, beta_sen, t_trs = policy.policy.q_net.pid_terms(policy.policy.q_net.heads(tensors))
    return float(a_max[0, 0]), float(beta_sen[0, 0]), float(t_trs[0, 0]), float(t_trs[0, 1])


def replay(policy, env, seed: int) -> dict:
    u = env.unwrapped
    obs, _ = env.reset(seed=seed)
    done, command, after, accelerations, pid = False, None, [], [], []
    while not done:
        if command is not None:
            pid.append(yaw_pid_terms(policy, obs))
        action = policy.predict({k: v[None] for k, v in obs.items()}, deterministic=True)[0][0]
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        accelerations.append(abs(float(action[1])))
        if u.merge_commanded and command is None:
            command = {"command_time": u.time, "command_x": float(u.vehicle.position[0]), "command_speed": u.vehicle.speed}
        if command is not None:
            lateral, heading, _ = u._lane_frame()
            after.append((float(u.vehicle.position[1]), abs(lateral), abs(heading)))
    after = np.array(after) if after else np.full((1, 3), np.nan)
    pid = np.array(pid) if pid else np.full((1, len(PID_COLUMNS)), np.nan)
    return {"ending": info["termination_reason"], **(command or {}), "end_x": float(u.vehicle.position[0]),
            "lane_end_x": u.lane_end_x, "y_command": after[0, 0], "y_end": after[-1, 0],
            "last_abs_offset": after[-LAST_STEPS:, 1].mean(), "last_abs_heading_error": after[-LAST_STEPS:, 2].mean(),
            "mean_abs_acceleration": np.mean(accelerations),
            **dict(zip(PID_COLUMNS, np.median(pid[-LAST_STEPS:], axis=0), strict=True))}  # fmt: skip


def trace(policy, env, seed: int, every: int = 3) -> None:
    """Print, every ``every`` steps from the merge command on, the ego's position, lane frame and action."""
    u = env.unwrapped
    obs, _ = env.reset(seed=seed)
    done, step = False, 0
    while not done:
        action = policy.predict({k: v[None] for k, v in obs.items()}, deterministic=True)[0][0]
        obs, _, terminated, truncated, info = env.step(action)
        done, step = terminated or truncated, step + 1
        if u.merge_commanded and step % every == 0:
            lateral, heading, _ = u._lane_frame()
            print(f"t {u.time:5.1f} s  x {u.vehicle.position[0]:6.1f}  y {u.vehicle.position[1]:5.2f}  offset {lateral:+.2f}"
                  f"  heading error {heading:+.3f}  aligned {u._aligned()}  merged {u.merged}"
                  f"  action {action[0]:+.2f} {action[1]:+.2f}")  # fmt: skip
    print(info["termination_reason"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="*", help="QuadQ model files (the PD always runs)")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--csv", default=None)
    parser.add_argument("--trace", type=int, default=None, metavar="EPISODE",
                        help="print one test episode of the first model step by step from the merge command on")
    args = parser.parse_args()
    env = gym.make("RampMergeJoint-v0", config=args.config)
    if args.trace is not None:
        trace(QuadQ.load(args.models[0], device="cpu"), env, SCENARIO_SEED + args.trace)
        return
    policies = {"pd": ReferencePolicy("pd", env), **{path: QuadQ.load(path, device="cpu") for path in args.models}}
    rows = [{"policy": name, "episode": i, **replay(policy, env, SCENARIO_SEED + i)}
            for name, policy in policies.items() for i in range(args.episodes)]  # fmt: skip
    episodes = pd.DataFrame(rows)
    if args.csv:
        episodes.to_csv(args.csv, index=False)
    columns = ["command_x", "command_speed", "y_command", "y_end", "end_x", "last_abs_offset", "last_abs_heading_error",
               *PID_COLUMNS]  # fmt: skip
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(episodes.groupby(["policy", "ending"])[columns].median().round(3))
        print(episodes.groupby(["policy", "ending"]).size())


if __name__ == "__main__":
    main()

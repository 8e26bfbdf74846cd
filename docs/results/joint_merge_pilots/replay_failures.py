"""Where the joint merge's failures come from: replay checkpoints (and the scripted PD) on the 100 test scenarios.

For each episode: its ending, when and where the merge was commanded, the ego's speed then, its lateral position at
the command and at the end, and over the last 3 s its mean |offset| and |heading error| to the lateral target lane.
This is how docs/environments.md ("The joint merge: how far the return's optimum is from the failures") found the
`merge_failed` endings to be lateral (a QuadQ checkpoint of the `quadq-fast-penalty-300` pilot)::

    python docs/results/joint_merge_pilots/replay_failures.py RUN/checkpoints/checkpoint_04_66667_steps.zip \\
        --config '{"merge_failed_penalty": -300, ...}' --csv episodes.csv
"""

import argparse
import json

import gymnasium as gym
import numpy as np
import pandas as pd

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq import QuadQ
from sb3_quadq.envs.reference_policies import ReferencePolicy
from sb3_quadq.evaluation import SCENARIO_SEED

LAST_STEPS = 30  # 3 s at 10 Hz


def replay(policy, env, seed: int) -> dict:
    u = env.unwrapped
    obs, _ = env.reset(seed=seed)
    done, command, after, accelerations = False, None, [], []
    while not done:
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
    return {"ending": info["termination_reason"], **(command or {}), "end_x": float(u.vehicle.position[0]),
            "lane_end_x": u.lane_end_x, "y_command": after[0, 0], "y_end": after[-1, 0],
            "last_abs_offset": after[-LAST_STEPS:, 1].mean(), "last_abs_heading_error": after[-LAST_STEPS:, 2].mean(),
            "mean_abs_acceleration": np.mean(accelerations)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="*", help="QuadQ model files (the PD always runs)")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--csv", default=None)
    args = parser.parse_args()
    env = gym.make("RampMergeJoint-v0", config=args.config)
    policies = {"pd": ReferencePolicy("pd", env), **{path: QuadQ.load(path, device="cpu") for path in args.models}}
    rows = [{"policy": name, "episode": i, **replay(policy, env, SCENARIO_SEED + i)}
            for name, policy in policies.items() for i in range(args.episodes)]  # fmt: skip
    episodes = pd.DataFrame(rows)
    if args.csv:
        episodes.to_csv(args.csv, index=False)
    columns = ["command_x", "command_speed", "y_command", "y_end", "end_x", "last_abs_offset", "last_abs_heading_error"]
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(episodes.groupby(["policy", "ending"])[columns].median().round(3))
        print(episodes.groupby(["policy", "ending"]).size())


if __name__ == "__main__":
    main()

"""What does the joint merge's return favour at the learner's discount? The scripted controllers' returns discounted
from the episode start.

A learner maximises the discounted return, not the undiscounted one that the evaluation reports. On the joint merge the
comfort costs of accelerating are paid in the first seconds and a failure's penalty at the end, 100-200 steps later,
so at γ 0.99 a controller that fails can have the better start-state value. Each ``--policy`` (a reference
controller, optionally ``:F_YAW,F_ACC`` for its PD gains times one factor per action) runs the test scenarios; the
table gives its endings and its mean return at each ``--gammas`` (1 = undiscounted)::

    python docs/results/joint_merge_pilots/discounted_returns.py --episodes 30 \\
        --policy pd --policy pd_yaw_only --policy pd:1,0.25 --policy pd:1,0.6 --policy pd:0.25,1
    python docs/results/joint_merge_pilots/discounted_returns.py --episodes 30 --policy pd --policy pd_yaw_only \\
        --config '{"reward_weights": {"gap_distance": 0.03}}'

(docs/results/README.md, "The joint merge's discount".)
"""

import argparse
import json

import gymnasium as gym
import numpy as np
import pandas as pd

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq.envs.reference_policies import ReferencePolicy
from sb3_quadq.evaluation import SCENARIO_SEED


def parse_policy(text: str) -> tuple[str, tuple[float, ...] | None]:
    """``"pd"`` or ``"pd:1,0.25"`` (the PD's gains times 1 on the yaw and 0.25 on the acceleration)."""
    name, _, scale = text.partition(":")
    return name, tuple(float(f) for f in scale.split(",")) if scale else None


def rewards_of_episode(env: gym.Env, policy: ReferencePolicy, seed: int) -> tuple[list[float], str]:
    obs, _ = env.reset(seed=seed)
    done, rewards = False, []
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.predict({k: v[None] for k, v in obs.items()})[0][0])
        rewards.append(float(reward))
        done = terminated or truncated
    return rewards, info["termination_reason"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="RampMergeJoint-v0")
    parser.add_argument("--policy", action="append", required=True, help="NAME or NAME:F_YAW,F_ACC; repeatable")
    parser.add_argument("--gammas", nargs="+", type=float, default=[1.0, 0.99, 0.995, 0.999])
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    args = parser.parse_args()
    rows = []
    for text in args.policy:
        name, scale = parse_policy(text)
        env = gym.make(args.env, config=args.config)
        policy = ReferencePolicy(name, env, gain_scale=scale)
        returns = {gamma: [] for gamma in args.gammas}
        endings: dict[str, int] = {}
        for i in range(args.episodes):
            rewards, ending = rewards_of_episode(env, policy, SCENARIO_SEED + i)
            endings[ending] = endings.get(ending, 0) + 1
            for gamma in args.gammas:
                returns[gamma].append(float(np.dot(rewards, gamma ** np.arange(len(rewards)))))
        rows.append({"policy": text, **{f"return γ {g:g}": round(np.mean(r), 1) for g, r in returns.items()}, **endings})
        print(rows[-1], flush=True)
    print(pd.DataFrame(rows).fillna(0).to_string(index=False))


if __name__ == "__main__":
    main()

"""Does the yaw PID's shape explain the joint merge's ``merge_failed`` endings? Fixed-gain controllers in eq. 6-7's form.

From the merge command on, the yaw acceleration is QuadQ's PID action (``pid_action``: a_max · tanh(β_sen · a_tmp),
a_tmp = Σ_i Δs_i / T_i² + Δs_i' / T_i over the two lateral channels, the derivative kept on both as in
``quadq_fast.yml``) with fixed a_max, β_sen, T_offset and T_lateral_speed; before the command and for the
acceleration throughout it is the scripted PD (``ReferencePolicy("pd")``). Each (T_offset, T_lateral_speed) pair runs
the 100 test scenarios; the table gives the endings and the median |offset| over the last 3 s::

    python docs/results/joint_merge_pilots/pid_form_controllers.py --terms 0.97 0.104 0.52 0.16 --terms 0.79 0.142 1.75 0.148

Eq. 6 ties a channel's derivative gain to its proportional gain (1/T and 1/T²): a lateral-speed channel with a short
T damps the yaw rate strongly only by also damping the lateral speed 1/T², which leaves a weak pull towards the
lane centre (docs/results/README.md, "The joint merge's yaw PID").
"""

import argparse

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq.envs.reference_policies import ReferencePolicy
from sb3_quadq.evaluation import SCENARIO_SEED
from sb3_quadq.quadq.policies import pid_action

LAST_STEPS = 30  # 3 s at 10 Hz


class PIDFormYaw(ReferencePolicy):
    """The PD, with the yaw acceleration from eq. 6-7 with fixed terms once the merge is commanded."""

    def __init__(self, env: gym.Env, a_max: float, beta_sen: float, t_offset: float, t_lateral_speed: float) -> None:
        super().__init__("pd", env)
        self.env, self.terms = env.unwrapped, (a_max, beta_sen, t_offset, t_lateral_speed)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        action, _ = super().predict(observation)
        if self.env.merge_commanded:
            a_max, beta_sen, t_offset, t_lateral_speed = self.terms
            error = th.as_tensor(observation["control_error"][:, :2], dtype=th.float32)
            rate = th.as_tensor(observation["control_error_rate"][:, :2], dtype=th.float32)
            mu = pid_action(error, rate, th.tensor([[a_max]]), th.tensor([[beta_sen]]),
                            th.tensor([[t_offset, t_lateral_speed]]), th.ones(1, 2))  # fmt: skip
            action[:, 0] = mu[:, 0].numpy() * self.high[0]
        return action, None


def replay(policy: PIDFormYaw, env: gym.Env, seed: int) -> dict:
    obs, _ = env.reset(seed=seed)
    done, offsets = False, []
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.predict({k: v[None] for k, v in obs.items()})[0][0])
        done = terminated or truncated
        if env.unwrapped.merge_commanded:
            offsets.append(abs(env.unwrapped._lane_frame()[0]))
    return {"ending": info["termination_reason"], "last_abs_offset": np.mean(offsets[-LAST_STEPS:]) if offsets else np.nan}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--terms", nargs=4, type=float, action="append", required=True,
                        metavar=("A_MAX", "BETA_SEN", "T_OFFSET", "T_LATERAL_SPEED"), help="repeatable")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args()
    rows = []
    for terms in args.terms:
        env = gym.make("RampMergeJoint-v0")
        policy = PIDFormYaw(env, *terms)
        episodes = pd.DataFrame([replay(policy, env, SCENARIO_SEED + i) for i in range(args.episodes)])
        ends = episodes["ending"].value_counts().to_dict()
        rows.append({"a_max, β_sen, T_offset, T_lateral_speed": " ".join(f"{t:g}" for t in terms), **ends,
                     "median last |offset| [m]": round(episodes["last_abs_offset"].median(), 3)})  # fmt: skip
        print(rows[-1], flush=True)
    print(pd.DataFrame(rows).fillna(0).to_string(index=False))


if __name__ == "__main__":
    main()

"""How strongly QuadQ's greedy acceleration on RampMerge-v1 answers its own last action, path by path.

    python docs/results/rate_mask_merge_pilot/self_feedback.py MODEL.zip [--episodes 0 1 2 ...]

The merge's observation carries the ego's last acceleration a_{t-1} twice: the ``long_acc`` feature (a / 3 m/s²)
and the rate of the speed-error channel (the slot's acceleration minus a_{t-1}); a_{t-1} also moves the speed error
(by -a dt) and its copy in the position channel's rate (/10). Linearised at each step of the test episodes
(the checkpoints' scenarios, ``reset(seed=1_000_000 + i)``), g = ∂a_t / ∂a_{t-1} is the sum of those paths; g < -1
makes a deviation flip sign and grow from one step to the next (a period-2 oscillation, held by the tanh).
The speed-error rate's path is given whole (eq. 6's term and the heads that read it) and as eq. 6's term alone.
"""

import argparse

import gymnasium as gym
import numpy as np
import torch as th

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq import QuadQ

PATHS = ("speed-error rate", "long_acc feature", "speed error", "position rate", "speed feature")


def step_paths(q_net, obs: dict[str, np.ndarray], low: float, high: float, dt: float) -> tuple[float, list[float], float]:
    """The greedy physical action, the five paths of ∂a_t / ∂a_{t-1}, and eq. 6's own share of the first."""
    t = {key: th.as_tensor(value[None], dtype=th.float32).requires_grad_(True) for key, value in obs.items()}
    heads = q_net.heads(t)
    action = low + (q_net.mu_from_heads(t, heads)[0, 0] + 1) * (high - low) / 2
    g_obs, g_error, g_rate = th.autograd.grad(action, [t["observation"], t["control_error"], t["control_error_rate"]])
    # a_{t-1} enters: rate[1] = a_slot - a (-1), observation[1] = a / 3, error[1] -= a dt, rate[0] -= a dt / 10,
    # observation[0] (speed / 30) += a dt / 30
    paths = [-g_rate[0, 1], g_obs[0, 1] / 3, -g_error[0, 1] * dt, -g_rate[0, 0] * dt / 10, g_obs[0, 0] * dt / 30]
    # eq. 6's own share: μ with the heads held fixed, differentiated by the rate alone
    rate = t["control_error_rate"].detach().clone().requires_grad_(True)
    fixed = {key: value.detach() for key, value in t.items()} | {"control_error_rate": rate}
    mu = q_net.mu_from_heads(fixed, {name: value.detach() for name, value in heads.items()})
    (g_direct,) = th.autograd.grad(low + (mu[0, 0] + 1) * (high - low) / 2, [rate])
    return action.item(), [float(p) for p in paths], float(-g_direct[0, 1])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a QuadQ model trained on RampMerge-v1 (zip)")
    parser.add_argument("--episodes", type=int, nargs="+", default=list(range(10)))
    args = parser.parse_args(argv)
    model = QuadQ.load(args.model, device="cpu")
    env = gym.make("RampMerge-v1")
    dt, low, high = env.unwrapped.dt, float(env.action_space.low[0]), float(env.action_space.high[0])
    all_paths, all_direct, jerks, reversals = [], [], [], []
    for episode in args.episodes:
        obs, _ = env.reset(seed=1_000_000 + episode)
        actions, done, info = [], False, {}
        while not done:
            action, paths, direct = step_paths(model.policy.q_net, obs, low, high, dt)
            actions.append(action)
            all_paths.append(paths)
            all_direct.append(direct)
            obs, _, terminated, truncated, info = env.step(np.array([action], dtype=np.float32))
            done = terminated or truncated
        change = np.diff(actions)
        jerks.append(float(np.sqrt(np.mean((change / dt) ** 2))))
        reversals.append(float(np.mean(change[1:] * change[:-1] < 0)))
        print(f"episode {episode}: {info.get('termination_reason')}, {len(actions)} steps, "
              f"RMS jerk of the actions {jerks[-1]:.2f} m/s³, reversals {reversals[-1]:.2f}")  # fmt: skip
    paths, direct = np.array(all_paths), np.array(all_direct)
    total = paths.sum(1)
    print(f"\n{len(args.episodes)} episodes: RMS jerk {np.mean(jerks):.2f} m/s³, reversals {np.mean(reversals):.2f}, "
          f"steps with g < -1: {np.mean(total < -1):.1%}")  # fmt: skip
    print("path                       median   10th percentile")
    for name, column in zip((*PATHS, "sum g"), (*paths.T, total), strict=True):
        print(f"{name:<26} {np.median(column):7.3f}   {np.percentile(column, 10):7.3f}")
    print(f"{'  of it eq. 6 term alone':<26} {np.median(direct):7.3f}   {np.percentile(direct, 10):7.3f}")


if __name__ == "__main__":
    main()

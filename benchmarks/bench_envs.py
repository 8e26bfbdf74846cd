"""Steps per second of LaneChange-v0 and RampMerge-v1 against highway-env's merge-v0, in one run.

merge-v0 is configured as the issue asks: a continuous longitudinal action and simulation_frequency =
policy_frequency = 10 Hz. LaneChange-v0 is also timed with its optional curve (``CURVE_CONFIG``). Every env gets
random actions from its own seeded action space; episodes restart on termination (reset time is included). Runs are
interleaved, and the median over repeats is printed.

Usage: ``python benchmarks/bench_envs.py [--steps 2000] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import highway_env  # noqa: F401  (registers merge-v0)

import sb3_quadq  # noqa: F401  (registers our envs)

MERGE_V0_CONFIG = {
    "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": False},
    "simulation_frequency": 10,
    "policy_frequency": 10,
}
# LaneChange-v0 with a curve: 200 m of arc of radius 200 m from 100 m on (the lane change happens on it).
CURVE_CONFIG = {"curve_radius": 200.0, "curve_start": 100.0, "curve_length": 200.0}


def steps_per_second(env_id: str, config: dict | None, steps: int, seed: int) -> float:
    """Random-action steps per second of ``env_id``, resets included."""
    env = gym.make(env_id, config=config)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    envs = {"merge-v0 (10/10 Hz, continuous)": ("merge-v0", MERGE_V0_CONFIG), "LaneChange-v0": ("LaneChange-v0", None)}
    envs["LaneChange-v0 (curved, R = 200 m)"] = ("LaneChange-v0", CURVE_CONFIG)
    envs["RampMerge-v1"] = ("RampMerge-v1", None)
    results: dict[str, list[float]] = {name: [] for name in envs}
    for repeat in range(args.repeats):
        for name, (env_id, config) in envs.items():
            results[name].append(steps_per_second(env_id, config, args.steps, seed=repeat))

    baseline = statistics.median(results["merge-v0 (10/10 Hz, continuous)"])
    print(f"{'env':34s} {'steps/s (median)':>17s} {'vs merge-v0':>12s}")
    for name, values in results.items():
        median = statistics.median(values)
        print(f"{name:34s} {median:17.0f} {median / baseline:11.2f}x")


if __name__ == "__main__":
    main()

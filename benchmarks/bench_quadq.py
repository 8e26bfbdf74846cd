"""
QuadQ against SB3's TD3: the cost of one gradient step, of acting, and end-to-end training throughput.

One process, one torch thread, batch 64 and hidden layers [64, 64] for both, one gradient step per env step. Rounds
alternate between the algorithms so that drift of the machine hits both alike; the medians are printed with their
ratios. Two workloads:

- ``Pendulum-v1``: QuadQ's MLP action network on a Box observation (NAF). Targets: gradient step <= 0.6x TD3's,
  training steps/s >= 1.3x TD3's.
- the driving tasks (``RampMerge-v1``, ``LaneChange-v0``): the PID action network on their Dict observations, what
  users train (γ 0.99, buffer 100000, QuadQ's hard target update every 1000 steps as in zoo_configs/quadq_tuned.yml,
  TD3's ``MultiInputPolicy`` with its defaults). Targets: training steps/s >= 2.0x TD3's and >= 0.35x the env's own
  zero-action steps/s; gradient step <= 0.6x TD3's; predict <= TD3's.

    python benchmarks/bench_quadq.py [--envs Pendulum-v1 RampMerge-v1 LaneChange-v0] [--rounds 3]
"""

import argparse
import platform
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.base_class import BaseAlgorithm

import sb3_quadq
import sb3_quadq.envs
from sb3_quadq import QuadQ

PENDULUM = "Pendulum-v1"
COMMON = dict(batch_size=64, learning_starts=1000, buffer_size=100_000, train_freq=1, gradient_steps=1, seed=0)


def make(algo: str, env_id: str) -> BaseAlgorithm:
    kwargs = dict(COMMON, policy_kwargs=dict(net_arch=[64, 64]))
    if env_id != PENDULUM:
        kwargs["gamma"] = 0.99
    if algo == "quadq":
        target = dict(tau=0.005) if env_id == PENDULUM else dict(tau=1.0, target_update_interval=1000)
        return QuadQ("QuadQPolicy", env_id, pretrain_steps=0, **target, **kwargs)
    return TD3("MlpPolicy" if env_id == PENDULUM else "MultiInputPolicy", env_id, **kwargs)


def warm(model: BaseAlgorithm) -> BaseAlgorithm:
    """Fill the buffer past ``learning_starts`` and take a few gradient steps."""
    model.learn(COMMON["learning_starts"])
    model.train(gradient_steps=100, batch_size=64)
    return model


def per_call_ms(function: Callable[[], object], n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        function()
    return (time.perf_counter() - start) / n * 1e3


def gradient_step_ms(model: BaseAlgorithm, n: int) -> float:
    """Milliseconds per gradient step (replay sampling included)."""
    start = time.perf_counter()
    model.train(gradient_steps=n, batch_size=64)
    return (time.perf_counter() - start) / n * 1e3


def training_steps_per_s(model: BaseAlgorithm, n: int) -> float:
    """Env steps per second of ``learn`` past the warm-up (one gradient step per env step)."""
    start = time.perf_counter()
    model.learn(n, reset_num_timesteps=False)
    return n / (time.perf_counter() - start)


def env_steps_per_s(env_id: str, n: int) -> float:
    """The env alone, zero action, resets included."""
    env = gym.make(env_id)
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    start = time.perf_counter()
    for _ in range(n):
        _, _, terminated, truncated, _ = env.step(zero)
        if terminated or truncated:
            env.reset()
    return n / (time.perf_counter() - start)


def measure(env_id: str, rounds: int, grad_steps: int, train_steps: int) -> dict[str, dict[str, float]]:
    """Medians over interleaved rounds: ``figures[algo][what]``."""
    samples: dict[str, dict[str, list[float]]] = {"td3": {}, "quadq": {}, "env": {}}
    models = {algo: warm(make(algo, env_id)) for algo in ("td3", "quadq")}
    for _ in range(rounds):
        for algo, model in models.items():
            obs = model._last_obs
            figures = {"grad": gradient_step_ms(model, grad_steps), "train": training_steps_per_s(model, train_steps)}
            if env_id != PENDULUM:
                figures["predict"] = per_call_ms(lambda m=model, o=obs: m.predict(o), 1000)
                figures["sample"] = per_call_ms(lambda m=model: m.replay_buffer.sample(64), 1000)
            for what, value in figures.items():
                samples[algo].setdefault(what, []).append(value)
        if env_id != PENDULUM:
            samples["env"].setdefault("train", []).append(env_steps_per_s(env_id, train_steps))
    return {algo: {what: statistics.median(v) for what, v in whats.items()} for algo, whats in samples.items()}


def report(env_id: str, f: dict[str, dict[str, float]], rounds: int) -> None:
    q, t = f["quadq"], f["td3"]
    print(f"\n{env_id} (medians of {rounds} interleaved rounds)")
    print(f"  gradient step: TD3 {t['grad']:.3f} ms  QuadQ {q['grad']:.3f} ms  ratio {q['grad'] / t['grad']:.2f}"
          "  (target <= 0.60)")  # fmt: skip
    train_target = 1.3 if env_id == PENDULUM else 2.0
    print(f"  training: TD3 {t['train']:.0f}  QuadQ {q['train']:.0f} env steps/s  ratio {q['train'] / t['train']:.2f}"
          f"  (target >= {train_target:.2f})")  # fmt: skip
    if env_id != PENDULUM:
        env = f["env"]["train"]
        print(f"  env alone (zero action): {env:.0f} steps/s; QuadQ training / env {q['train'] / env:.2f}  (target >= 0.35)")
        print(f"  predict (one observation): TD3 {t['predict']:.3f} ms  QuadQ {q['predict']:.3f} ms  "
              f"ratio {q['predict'] / t['predict']:.2f}  (target <= 1.00)")  # fmt: skip
        print(f"  replay sample (64): TD3 {t['sample']:.3f} ms  QuadQ {q['sample']:.3f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=[PENDULUM, "RampMerge-v1", "LaneChange-v0"])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--grad-steps", type=int, default=1000)
    parser.add_argument("--train-steps", type=int, default=1500)
    args = parser.parse_args()
    th.set_num_threads(1)
    print(
        f"sb3-quadq {sb3_quadq.__version__}, SB3 {stable_baselines3.__version__}, torch {th.__version__}, "
        f"{platform.processor() or platform.machine()}, 1 torch thread, batch 64, net_arch [64, 64]"
    )
    for env_id in args.envs:
        report(env_id, measure(env_id, args.rounds, args.grad_steps, args.train_steps), args.rounds)


if __name__ == "__main__":
    main()

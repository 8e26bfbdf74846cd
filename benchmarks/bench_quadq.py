"""
QuadQ against SB3's TD3 on Pendulum-v1: the cost of one gradient step and end-to-end training throughput.

One process, one torch thread, batch 64 and hidden layers [64, 64] for both. Rounds alternate between the two
algorithms so that drift of the machine hits both alike; the medians are printed with their ratios.
Targets: QuadQ gradient step <= 0.6x TD3's; QuadQ training steps/s >= 1.3x TD3's.

    python benchmarks/bench_quadq.py [--rounds 5] [--grad-steps 2000] [--train-steps 5000]
"""

import argparse
import platform
import statistics
import time

import stable_baselines3
import torch as th
from stable_baselines3 import TD3

import sb3_quadq
from sb3_quadq import QuadQ

COMMON = dict(batch_size=64, learning_starts=1000, buffer_size=100_000, train_freq=1, gradient_steps=1, seed=0)


def make(algo: str):
    if algo == "quadq":
        return QuadQ("QuadQPolicy", "Pendulum-v1", tau=0.005, pretrain_steps=0, policy_kwargs=dict(net_arch=[64, 64]),
                     **COMMON)  # fmt: skip
    return TD3("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[64, 64]), **COMMON)


def time_gradient_step(algo: str, n_steps: int) -> float:
    """Milliseconds per gradient step (replay sampling included), after filling the buffer."""
    model = make(algo)
    model.learn(COMMON["learning_starts"])
    model.train(gradient_steps=100, batch_size=64)  # warm-up
    start = time.perf_counter()
    model.train(gradient_steps=n_steps, batch_size=64)
    return (time.perf_counter() - start) / n_steps * 1e3


def time_training(algo: str, n_steps: int) -> float:
    """Env steps per second of ``learn`` past the warm-up (one gradient step per env step)."""
    model = make(algo)
    model.learn(COMMON["learning_starts"])
    start = time.perf_counter()
    model.learn(n_steps, reset_num_timesteps=False)
    return n_steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--grad-steps", type=int, default=2000)
    parser.add_argument("--train-steps", type=int, default=5000)
    args = parser.parse_args()
    th.set_num_threads(1)
    print(
        f"sb3-quadq {sb3_quadq.__version__}, SB3 {stable_baselines3.__version__}, torch {th.__version__}, "
        f"{platform.processor() or platform.machine()}, 1 torch thread, batch 64, net_arch [64, 64]"
    )
    grad = {"quadq": [], "td3": []}
    train = {"quadq": [], "td3": []}
    for _ in range(args.rounds):
        for algo in ("td3", "quadq"):
            grad[algo].append(time_gradient_step(algo, args.grad_steps))
            train[algo].append(time_training(algo, args.train_steps))
    g = {algo: statistics.median(v) for algo, v in grad.items()}
    t = {algo: statistics.median(v) for algo, v in train.items()}
    print(f"gradient step (ms, median of {args.rounds}): TD3 {g['td3']:.3f}  QuadQ {g['quadq']:.3f}")
    print(f"  ratio QuadQ / TD3 = {g['quadq'] / g['td3']:.2f}  (target <= 0.60)")
    print(f"training (env steps/s, median of {args.rounds}): TD3 {t['td3']:.0f}  QuadQ {t['quadq']:.0f}")
    print(f"  ratio QuadQ / TD3 = {t['quadq'] / t['td3']:.2f}  (target >= 1.30)")


if __name__ == "__main__":
    main()

"""QuadQ learns, not just runs."""

import pytest
from conftest import PointMassEnv
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_quadq import QuadQ

pytestmark = pytest.mark.slow  # 10,000 and 20,000 steps


def test_pendulum_mlp_action_net_learns():
    """NAF-style QuadQ (MLP μ) reaches a mean return of at least −400 on Pendulum-v1 within 20,000 steps."""
    model = QuadQ(
        "QuadQPolicy",
        "Pendulum-v1",
        gamma=0.98,
        buffer_size=100_000,
        tau=0.005,
        learning_starts=1000,
        pretrain_steps=0,
        policy_kwargs=dict(action_net="mlp"),
        seed=0,
    )
    model.learn(20_000)
    mean_return, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=10)
    assert mean_return >= -400


def test_pid_action_net_learns_point_mass():
    """
    The PID action network, with pre-training, learns to bring the double integrator to its target.

    For scale: holding still returns about −66, the best hand-tuned PD controller about −9.6 (gains searched on a grid).
    """
    env = PointMassEnv()
    model = QuadQ("QuadQPolicy", env, learning_rate=3e-3, gamma=0.9, buffer_size=20_000, tau=0.01, learning_starts=500,
                  pretrain_steps=500, seed=0)  # fmt: skip
    untrained, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=20)
    model.learn(10_000)
    trained, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=20)
    assert trained > untrained
    assert trained > -16, (untrained, trained)

"""Re-test a joint lane-change model on the 100 test scenarios, by the side of the command (the figures of README.md's
"The joint lane change with constant noise" for models saved before checkpoint_metrics.csv had a ``command`` column).

    python docs/results/joint_constant_noise/retest_by_side.py MODEL.zip [--beta-sen-min B] [--a-max-min A] [--t-trs-min T]
    python docs/results/joint_constant_noise/retest_by_side.py MODEL.zip --trace EPISODE   # the PID terms every 1.5 s

The floors clamp the PID terms at test time only (a probe of whether the rest of the controller steers when the gains
are not collapsed); without them the episodes are the checkpoint evaluation's (same seeds, deterministic actions).
"""

import argparse
import collections

import gymnasium as gym
import numpy as np
import torch as th

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq.evaluation import SCENARIO_SEED, run_test_episodes
from sb3_quadq.experiments.report import SIDES
from sb3_quadq.quadq import QuadQ
from sb3_quadq.quadq.policies import QuadraticQNetwork

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("model")
parser.add_argument("--env", default="LaneChangeJoint-v0")
parser.add_argument("--beta-sen-min", type=float, default=0.0)
parser.add_argument("--a-max-min", type=float, default=0.0)
parser.add_argument("--t-trs-min", type=float, default=0.0)
parser.add_argument("--trace", type=int, help="step one scenario alone and print the PID terms every 1.5 s")
args = parser.parse_args()
th.set_num_threads(1)

pid_terms = QuadraticQNetwork.pid_terms


def floored(self, heads):
    a_max, beta_sen, t_trs = pid_terms(self, heads)
    return a_max.clamp(min=args.a_max_min), beta_sen.clamp(min=args.beta_sen_min), t_trs.clamp(min=args.t_trs_min)


QuadraticQNetwork.pid_terms = floored
model = QuadQ.load(args.model, device="cpu")
if args.trace is not None:
    env, q_net = gym.make(args.env), model.policy.q_net
    obs, _ = env.reset(seed=SCENARIO_SEED + args.trace)
    for step in range(10_000):
        action, _ = model.predict(obs, deterministic=True)
        if step % 15 == 0:
            with th.no_grad():
                a_max, beta_sen, t_trs = q_net.pid_terms(q_net.heads(model.policy.obs_to_tensor(obs)[0]))
            print(
                f"t={step / 10:4.1f} s command {env.unwrapped.command:+d} control error {np.round(obs['control_error'], 2)} "
                f"a_max {np.round(a_max[0].numpy(), 2)} beta_sen {np.round(beta_sen[0].numpy(), 2)} "
                f"T_trs {np.round(t_trs[0].numpy(), 2)} action {np.round(action, 3)}"
            )
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            raise SystemExit(f"ended at {(step + 1) / 10:.1f} s: {info['termination_reason']}")
rows, _ = run_test_episodes(model, lambda: gym.make(args.env), [SCENARIO_SEED + i for i in range(100)])
by_side = collections.defaultdict(collections.Counter)
for row in rows:
    by_side[SIDES.get(row["command"], "none")][row["termination_reason"]] += 1
print(f"{args.model}: success {np.mean([r['is_success'] for r in rows]):.0%}")
for side, reasons in sorted(by_side.items()):
    print(f"  {side}: {sum(reasons.values())} episodes, {dict(reasons)}")

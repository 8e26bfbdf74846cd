"""Does a task separate good controllers from bad? The reference controllers on its evaluation scenarios.

Runs each of :data:`sb3_quadq.envs.reference_policies.REFERENCE_POLICIES` on the scenarios that the checkpoint
evaluation uses (episode i starts from ``reset(seed=1_000_000 + i)``) and prints a Markdown table: success,
collisions, each ending, percentiles of the smallest TTC and gap, and the return::

    python -m sb3_quadq.experiments.task_validity --env RampMerge-v1 --episodes 100

``--gain-scale`` adds the PD controllers with their gains scaled per action (how the return and the endings change
around the tuned controller: is the return's optimum near the failures?), ``--config`` overrides the env's config.

"success (commanded)" (shown where some episodes had no command: the lane change's lane keeping) is the success
over the episodes in which the decision module issued its command, with their number. A task is useful only when
the zero action fails most episodes and the scripted PD passes nearly all of them
(docs/environments.md has the tables of both tasks).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import pandas as pd

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq.envs.reference_policies import (
    JOINT_REFERENCE_POLICIES,
    REFERENCE_POLICIES,
    ReferencePolicy,
    pd_gains,
    scaled_gains,
)
from sb3_quadq.evaluation import SCENARIO_SEED, run_test_episodes
from sb3_quadq.experiments.results import commanded_cell, ending_shares, markdown
from sb3_quadq.run_folder import commanded_success


def evaluate_reference_policies(env_id: str, n_episodes: int = 100, policies: Sequence[str] = REFERENCE_POLICIES,
                                noise_std: float = 1.0, env_kwargs: dict | None = None,
                                scenario_seed: int = SCENARIO_SEED,
                                gain_scales: Sequence[Sequence[float]] = ()) -> pd.DataFrame:  # fmt: skip
    """One row per policy × episode (the columns of ``run_test_episodes`` plus ``policy``).

    :param env_id: a registered env id
    :param n_episodes: episodes per policy, on the seeds ``scenario_seed + i``
    :param policies: names from ``REFERENCE_POLICIES``
    :param noise_std: noise of ``pd_noise`` in the action's units
    :param env_kwargs: passed to ``gym.make``
    :param scenario_seed: seed of the first scenario
    :param gain_scales: for each, the PD controllers again with their gains scaled per action (``ReferencePolicy``'s
        ``gain_scale``), named e.g. ``pd x(1, 0.25)``
    """
    env_kwargs = env_kwargs or {}
    seeds = [scenario_seed + i for i in range(n_episodes)]
    variants = [(name, None) for name in policies]
    variants += [(name, tuple(scale)) for scale in gain_scales for name in policies if name.startswith("pd")]
    frames = []
    for name, scale in variants:
        policy = ReferencePolicy(name, gym.make(env_id, **env_kwargs), noise_std=noise_std, gain_scale=scale)
        rows, _ = run_test_episodes(policy, lambda: gym.make(env_id, **env_kwargs), seeds, n_envs=1)  # type: ignore[arg-type]
        label = name if scale is None else f"{name} x({', '.join(f'{factor:g}' for factor in scale)})"
        frames.append(pd.DataFrame(rows).assign(policy=label))
    return pd.concat(frames, ignore_index=True)


def validity_table(episodes: pd.DataFrame) -> str:
    """Markdown table of :func:`evaluate_reference_policies`' rows, one line per policy."""
    shares = ending_shares(episodes, "policy") * 100
    reasons = [reason for reason in shares.columns if reason not in ("success", "collision")]
    commanded = "commanded" in episodes and not episodes["commanded"].astype(float).gt(0.5).all()
    rows = []
    for name, group in episodes.groupby("policy", sort=False):
        ttc = np.percentile(group["min_ttc"], [10, 50], method="lower")  # "lower": inf (never closing) stays inf
        gap = np.percentile(group["min_gap"], [10, 50], method="lower")
        rows.append({
            "policy": name,
            "success": f"{100 * group['is_success'].mean():.0f} %",
            **({"success (commanded)": commanded_column(group)} if commanded else {}),
            "collisions": f"{100 * group['crashed'].mean():.0f} %",
            **{reason: f"{shares.loc[name, reason]:.0f} %" for reason in reasons},
            "min TTC p10 / p50 [s]": f"{ttc[0]:.2f} / {ttc[1]:.2f}",
            "min gap p10 / p50 [m]": f"{gap[0]:.1f} / {gap[1]:.1f}",
            "return": f"{group['return'].mean():.1f} ± {group['return'].std():.1f}",
            "mean abs. long. acc. [m/s²]": f"{group['mean_abs_long_acc'].mean():.2f}",
            "completion time p50 [s]": _median_cell(group["completion_time"][group["is_success"] > 0.5]),
        })  # fmt: skip
    return markdown(pd.DataFrame(rows)) + "\n"


def _median_cell(values: pd.Series) -> str:
    return f"{values.median():.1f}" if len(values) else "–"


def commanded_column(group: pd.DataFrame) -> str:
    rate, count = commanded_success(group["is_success"], group["commanded"])
    return commanded_cell(100 * rate, count)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", required=True, help="env id, e.g. RampMerge-v1")
    parser.add_argument("--episodes", type=int, default=100, help="scenarios per policy (default 100)")
    parser.add_argument("--policies", nargs="+", default=None, choices=JOINT_REFERENCE_POLICIES,
                        help="default: every controller that applies (the joint tasks add the single-axis PDs)")
    parser.add_argument("--noise-std", type=float, default=1.0, help="pd_noise's noise in the action's units")
    parser.add_argument("--csv", default=None, help="also write the per-episode rows here")
    parser.add_argument("--gain-scale", nargs="+", type=float, action="append", default=[], metavar="FACTOR",
                        help="the PD controllers again with their gains times one factor per action; repeatable")
    parser.add_argument("--config", type=json.loads, default={}, metavar="JSON",
                        help='env config overrides, e.g. \'{"merge_failed_penalty": -300}\'')
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if not isinstance(args.config, dict):
        parser.error(f"--config must be a JSON object, got {args.config!r}")
    start = time.time()
    env_kwargs = {"config": args.config}
    env = gym.make(args.env, **env_kwargs)
    n_actions = env.action_space.shape[0]
    policies = args.policies or (JOINT_REFERENCE_POLICIES if n_actions == 2 else REFERENCE_POLICIES)
    for scale in args.gain_scale:
        try:  # ReferencePolicy's own check, before any episode runs
            scaled_gains(pd_gains(env), scale)
        except ValueError:
            parser.error(f"--gain-scale takes {n_actions} factor(s) > 0 (finite) for {args.env}, got {scale}")
    episodes = evaluate_reference_policies(args.env, args.episodes, policies, args.noise_std, env_kwargs,
                                           gain_scales=args.gain_scale)  # fmt: skip
    if args.csv:
        episodes.to_csv(args.csv, index=False)
    print(validity_table(episodes))
    print(f"{args.env}, {args.episodes} scenarios from reset(seed={SCENARIO_SEED}) on, "
          f"pd_noise std {args.noise_std}{f', config {args.config}' if args.config else ''}; "
          f"{time.time() - start:.0f} s")  # fmt: skip


if __name__ == "__main__":
    main()

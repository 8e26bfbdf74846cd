"""The comparison matrix: its entries (algorithm + ablation), its runs and where each run keeps its record.

Shared by :mod:`~sb3_quadq.experiments.compare` (which runs the matrix) and :mod:`~sb3_quadq.experiments.report`
(which reads it), so that imports go one way: compare -> report -> matrix -> run_folder.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sb3_quadq.envs.ramp_merge import FAILURES as MERGE_FAILURES
from sb3_quadq.run_folder import RunFolder

RUN_FILE = "run.json"


@dataclass(frozen=True)
class Entry:
    """
    An entry of ``--algos``: a zoo algorithm, its zoo config and the hyperparameters changed from that config.

    :param algo: the zoo algorithm (``train.py --algo``)
    :param label: the name in the report
    :param overrides: hyperparameters set instead of the config's (``train.py -params``)
    :param policy_kwargs: ``policy_kwargs`` entries set instead of the config's
    :param conf_file: the entry's own config in ``zoo_configs/`` (e.g. ``"quadq_fast.yml"``); ``None``: the
        algorithm's, ``zoo_configs/<algo>.yml``. Entries with the same config share it, and ``compare --conf-file
        NAME=PATH`` replaces it for all of them, NAME being :attr:`config_name`
    """

    algo: str
    label: str
    overrides: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    conf_file: str | None = None

    @property
    def config_name(self) -> str:
        """The config's name: the stem of ``conf_file`` (``quadq_fast``), else the algorithm (``quadq``)."""
        return self.algo if self.conf_file is None else Path(self.conf_file).stem


#: QuadQ with the sample-efficiency options of issue 16 on (zoo_configs/quadq_fast.yml), and one ablation per option.
FAST = "quadq_fast.yml"
#: quadq_tuned.yml's target network: a hard copy every 1000 gradient steps, instead of Polyak averaging after each.
HARD_TARGET = {"tau": 1.0, "target_update_interval": 1000}
#: quadq_fast.yml's RampMerge-v1 entry before its Polyak targets and 10-step returns (a hard copy, 3-step returns).
BEFORE_POLYAK = {**HARD_TARGET, "n_steps": 3}
#: The joint lane change's pilots of issue 17 ran before quadq-fast mirrored its replayed transitions there
#: (mirror_augmentation): their entries keep the setting they were measured with.
NO_MIRROR = {"mirror_augmentation": False}
#: Every failure of the joint merge (offroad included) at -300 instead of -100 (-200).
PENALTIES_300 = {f"{reason}_penalty": -300.0 for reason in (*MERGE_FAILURES, "offroad")}
#: The config's policy_kwargs before the fifth option (heads that read a_{t-1}).
SIGHTED = {"policy_kwargs": "dict(twin_value=True)"}

ENTRIES = {
    "quadq": Entry("quadq", "QuadQ"),
    # quadq_fast.yml's base: its settings and budgets without the four options, so the report shows what they are worth.
    "quadq-tuned": Entry("quadq", "QuadQ-tuned", conf_file="quadq_tuned.yml"),
    "quadq-mlp": Entry("quadq", "QuadQ, MLP action net (NAF)", policy_kwargs={"action_net": "mlp"}),
    "quadq-no-pretrain": Entry("quadq", "QuadQ, no pre-training", overrides={"pretrain_steps": 0}),
    "quadq-fast": Entry("quadq", "QuadQ-fast", conf_file=FAST),
    "quadq-fast-no-nstep": Entry("quadq", "QuadQ-fast, 1-step returns", overrides={"n_steps": 1}, conf_file=FAST),
    "quadq-fast-no-twin": Entry("quadq", "QuadQ-fast, one V head", policy_kwargs={"twin_value": False}, conf_file=FAST),
    "quadq-fast-1-gradient-step": Entry(
        "quadq", "QuadQ-fast, 1 gradient step", overrides={"gradient_steps": 1}, conf_file=FAST
    ),
    # The noise schedule is per task in quadq_fast.yml (decay on the merge, constant on the lane change): each of these
    # two is quadq-fast itself on the task whose config already has its schedule.
    # (On the joint lane change without mirror augmentation, as it was measured there before the entry had it.)
    "quadq-fast-constant-noise": Entry(
        "quadq", "QuadQ-fast, constant noise", overrides={"exploration_noise_final_std": None, **NO_MIRROR}, conf_file=FAST
    ),
    "quadq-fast-noise-decay": Entry(
        "quadq", "QuadQ-fast, noise decay", overrides={"exploration_noise_final_std": 0.02}, conf_file=FAST
    ),
    # The fifth option off: the config's policy_kwargs as they were before it (heads that read a_{t-1}).
    "quadq-fast-sighted": Entry(
        "quadq", "QuadQ-fast, heads read a_{t−1}", overrides=SIGHTED, conf_file=FAST
    ),
    # The merge's sixth and seventh options, Polyak targets and 10-step returns, off one at a time and both; on the lane
    # change, whose config has neither, each of the three is quadq-fast itself.
    "quadq-fast-hard-target": Entry("quadq", "QuadQ-fast, hard target copy", overrides=HARD_TARGET, conf_file=FAST),
    "quadq-fast-3-step": Entry("quadq", "QuadQ-fast, 3-step returns", overrides={"n_steps": 3}, conf_file=FAST),
    "quadq-fast-hard-target-3-step": Entry(
        "quadq", "QuadQ-fast, hard targets, 3-step", overrides=BEFORE_POLYAK, conf_file=FAST
    ),
    # A lever tried and not adopted: SAC's batch size (docs/results/README.md, merge_100k).
    "quadq-fast-batch-256": Entry("quadq", "QuadQ-fast, batch 256", overrides={"batch_size": 256}, conf_file=FAST),
    # The fifth option off and batch 256 as they were measured on the merge before Polyak targets and 10-step returns
    # (merge_100k's runs of them are filed here); on the lane change, quadq-fast-sighted and quadq-fast-batch-256.
    "quadq-fast-hard-target-3-step-sighted": Entry(
        "quadq", "QuadQ-fast, hard targets, 3-step, heads read a_{t−1}", overrides={**BEFORE_POLYAK, **SIGHTED},
        conf_file=FAST,
    ),
    "quadq-fast-hard-target-3-step-batch-256": Entry(
        "quadq", "QuadQ-fast, hard targets, 3-step, batch 256", overrides={**BEFORE_POLYAK, "batch_size": 256}, conf_file=FAST
    ),
    # A comfort option added to quadq-fast, not one of its levers: λ_T 0.3 from a one-seed pilot on RampMerge-v1
    # (README, "Sample-efficiency options"; 1 and more cost success there).
    "quadq-fast-smooth": Entry(
        "quadq", "QuadQ-fast, smoothness λ_T 0.3", overrides={"mu_smoothness_coef": 0.3}, conf_file=FAST
    ),
    # The joint lane change's lateral-deviation weight w_s2 (Table 1's 0.05) raised, a pilot of issue 17: its timeouts are
    # changes that do not settle laterally in time (docs/results/README.md, "The joint lane change's lateral weight").
    **{
        f"quadq-fast-lateral-{weight}": Entry(
            "quadq", f"QuadQ-fast, w_s2 {weight}", conf_file=FAST,
            overrides={"env_kwargs": {"config": {"reward_weights": {"lateral_deviation": weight}}}, **NO_MIRROR},
        )
        for weight in (0.15, 0.25)
    },
    # Every failure of the joint merge at -300 instead of -100 (offroad -200), a pilot of issue 17: a scripted PD with
    # its longitudinal gains at 0.25x fails 14 % (merge_failed 10 %, as QuadQ-fast's runs) and returns only 15 points
    # below the best gains' 100 %; at -300 the gap is 43. Stopped at 66.7k no better than at -100: the failures are
    # lateral (docs/environments.md, "The joint merge: how far the return's optimum is from the failures").
    "quadq-fast-penalty-300": Entry(
        "quadq", "QuadQ-fast, failure penalties −300", conf_file=FAST,
        overrides={"env_kwargs": {"config": PENALTIES_300}},
    ),
    # Both: w_s2 0.25 took the merge_failed endings away (settled merges) and left forced_braking (merging slower than
    # the traffic); at -300 a forced braking costs more than the lateral deviation of waiting for the speed.
    "quadq-fast-lateral-0.25-penalty-300": Entry(
        "quadq", "QuadQ-fast, w_s2 0.25, failure penalties −300", conf_file=FAST,
        overrides={"env_kwargs": {"config": {"reward_weights": {"lateral_deviation": 0.25}, **PENALTIES_300}}},
    ),
    # The baselines' hidden layers ([256, 256]) for every head instead of the paper's [64, 64], a pilot of issue 17 on the
    # joint tasks, whose 2-D action gives M three entries and the PID network four error channels.
    "quadq-fast-wide": Entry(
        "quadq", "QuadQ-fast, heads [256, 256]", overrides=NO_MIRROR, policy_kwargs={"net_arch": [256, 256]}, conf_file=FAST
    ),
    # Constant noise with the μ heads' raw outputs kept within ±2 instead of ±5 (a_max and β_sen ≳ 0.12, where their
    # gradients live), a pilot of issue 17: on the joint lane change, the changes to one side fail where the yaw PID's
    # β_sen or a_max has sunk to ~0.01. Seed 0 ended at 76 % with its right changes at 50 %; not adopted (docs/results/
    # README.md, "The joint lane change with constant noise").
    "quadq-fast-constant-noise-bound-2": Entry(
        "quadq", "QuadQ-fast, constant noise, μ bound 2", overrides={"exploration_noise_final_std": None, **NO_MIRROR},
        policy_kwargs={"mu_preactivation_bound": 2.0}, conf_file=FAST,
    ),
    # The μ heads' bound at 2 alone (quadq-fast's noise schedule kept), a pilot of issue 17 on the joint merge: its
    # merge_failed endings steer with β_sen at 0.001-0.04 where the lateral error still calls for action (docs/results/
    # README.md, "The joint merge's yaw PID"). Stopped at 50k: 78, 29, 77 %.
    "quadq-fast-bound-2": Entry(
        "quadq", "QuadQ-fast, μ bound 2", policy_kwargs={"mu_preactivation_bound": 2.0}, conf_file=FAST
    ),
    # The joint merge's lateral-speed channel (control error 1) with T_trs ≥ 1 s instead of 0.1, a pilot of issue 17:
    # its merge_failed endings have T_offset / T_lateral_speed 2.3-12 (successes 1.2-3.3), so eq. 6's 1/T² damps the
    # lateral speed more than 1/T_offset² pulls to the lane centre; fixed-gain PID-form yaw controllers fail at a ratio
    # ≥ 1.75 and succeed at ≤ 1.04 (docs/results/README.md, "The joint merge's yaw PID"). Merge-only: one floor per
    # control-error channel of RampMergeJoint-v0.
    "quadq-fast-lateral-speed-t-min-1": Entry(
        "quadq", "QuadQ-fast, T_trs ≥ 1 s on the lateral speed", conf_file=FAST,
        policy_kwargs={"pid_t_trs_min": [0.1, 1.0, 0.1, 0.1]},
    ),
    # The joint merge's two lateral channels (offset, lateral speed error) on one T_trs, a pilot of issue 17: the ratio
    # T_offset / T_lateral_speed is then 1, where fixed-gain PID-form yaw controllers succeed (0.3, 0.52 and 1 s: 98-100 %)
    # and the merge_failed endings are not (2.3-12; under the lateral-speed floor the heads raise T_offset instead).
    # The paper's eq. 6 has one T_trs per action. Merge-only: one group per channel of RampMergeJoint-v0.
    "quadq-fast-shared-lateral-t-trs": Entry(
        "quadq", "QuadQ-fast, one T_trs for the lateral channels", conf_file=FAST,
        policy_kwargs={"pid_t_trs_groups": [0, 0, 1, 2]},
    ),
    # quadq-fast at γ 0.999 instead of 0.99, a pilot of issue 17 on the joint merge: discounted at 0.99 from the start, the
    # PD on yaw only (13 of 30 scenarios succeed) returns -85.7 against the PD's -107.4 (30 of 30), and the PD at 0.25x
    # its speed gains -96.7; at 0.999 the order is the successes' (-177.9 against -215.2 and -181.1; README, "The joint
    # merge's discount"). QuadQ's discount only: the baselines' runs at 0.99 stay as they are.
    "quadq-fast-gamma-0.999": Entry("quadq", "QuadQ-fast, γ 0.999", overrides={"gamma": 0.999}, conf_file=FAST),
    # Both: at γ 0.999 the merges hurry (completion 11.6-13.1 s, forced_braking 0-4 %) and fail laterally (merge_failed
    # and offroad up to 25 % each at 50k), while with one lateral T_trs the merge_failed left are uncommanded or late.
    "quadq-fast-gamma-0.999-shared-lateral-t-trs": Entry(
        "quadq", "QuadQ-fast, γ 0.999, one T_trs for the lateral channels", overrides={"gamma": 0.999}, conf_file=FAST,
        policy_kwargs={"pid_t_trs_groups": [0, 0, 1, 2]},
    ),
    # And bounds on the yaw's PID terms: its seed 2 collapsed to a_max 0.13 (saturated, β_sen 8-15), with the lateral
    # T_trs at 3.5 s in its merge_failed and 15.5 s in its offroad endings; fixed gains with T_trs ≤ 1 s succeed 98 %.
    # Seeds 0-2 at 200k: 76, 86, 91 % (84 % pooled), seeds 3-4: 91, 90 % (docs/results/README.md, "The yaw's PID bounded").
    "quadq-fast-gamma-0.999-shared-lateral-t-trs-yaw-bounds": Entry(
        "quadq", "QuadQ-fast, γ 0.999, one lateral T_trs ≤ 2 s, yaw a_max ≥ 0.5", overrides={"gamma": 0.999},
        conf_file=FAST,
        policy_kwargs={"pid_t_trs_groups": [0, 0, 1, 2], "pid_a_max_min": [0.5, 0.0], "pid_t_trs_max": [2.0, 2.0, None, None]},
    ),
    # Each replayed transition mirrored left/right with p = 1/2 (QuadQ's mirror_augmentation): first a pilot of issue 17
    # on the joint lane change, whose failing seeds failed the changes to one side only, then part of its quadq-fast
    # entry (there quadq-fast-mirror is quadq-fast, and quadq-fast-no-mirror the entry before).
    "quadq-fast-mirror": Entry(
        "quadq", "QuadQ-fast, mirror augmentation", overrides={"mirror_augmentation": True}, conf_file=FAST
    ),
    "quadq-fast-no-mirror": Entry(
        "quadq", "QuadQ-fast, no mirror augmentation", overrides={"mirror_augmentation": False}, conf_file=FAST
    ),
    # quadq_tuned.yml's settings with reward weights from the tuning study's Pareto front (docs/results/tuning): run
    # them beside "quadq" with --conf-file quadq=zoo_configs/quadq_tuned.yml to compare the paper's weights with them.
    "quadq-rewards-comfort": Entry("quadq", "QuadQ, front's comfort weights", conf_file="quadq_rewards_comfort.yml"),
    "quadq-rewards-fast": Entry("quadq", "QuadQ, front's fast weights", conf_file="quadq_rewards_fast.yml"),
    # quadq_fast.yml's settings with the knee point of the merge's tuning study (its trials ran QuadQ-fast): run it beside
    # "quadq-fast" to compare the paper's weights with it.
    "quadq-fast-rewards-knee": Entry("quadq", "QuadQ-fast, front's knee weights", conf_file="quadq_fast_rewards_knee.yml"),
    # And its fastest point (trial 30), also its most successful at 50k steps: 5x the paper's slot-tracking weight.
    "quadq-fast-rewards-fast": Entry("quadq", "QuadQ-fast, front's fast weights", conf_file="quadq_fast_rewards_fast.yml"),
    "ddpg": Entry("ddpg", "DDPG"),
    "td3": Entry("td3", "TD3"),
    "sac": Entry("sac", "SAC"),
    # The baselines at QuadQ's discount: their committed single-direction configs have γ = 0.95, at which not changing
    # lanes is the lane change's discounted optimum (docs/environments.md, "Discounting"); QuadQ's tuned ones 0.99.
    **{
        f"{algo}-gamma-0.99": Entry(algo, f"{algo.upper()}, γ 0.99", overrides={"gamma": 0.99})
        for algo in ("ddpg", "td3", "sac")
    },
}


def repository_config_path(path: str) -> str:
    """A config in a ``zoo_configs`` folder named from that folder on (``zoo_configs/quadq_fast.yml``), whichever
    checkout holds it; any other config by its path as given."""
    parts = Path(path).parts
    folders = [i for i, part in enumerate(parts) if part == "zoo_configs"]
    return "/".join(parts[folders[-1] :]) if folders else path


@dataclass(frozen=True)
class Run:
    """One cell of the matrix."""

    name: str  # entry of ENTRIES
    env: str
    seed: int

    @property
    def entry(self) -> Entry:
        return ENTRIES[self.name]

    def log_folder(self, out: Path) -> Path:
        """The ``-f`` folder of the run's train.py."""
        return out / "runs" / self.name / self.env / f"seed{self.seed}"

    def run_folder(self, out: Path) -> RunFolder | None:
        """The train.py run folder (``<algo>/<env>_<id>``), or ``None`` before the run created it."""
        found = RunFolder.find(self.log_folder(out), algo=self.entry.algo, env=self.env)
        return found[-1] if found else None

    def run_dir(self, out: Path) -> Path | None:
        """The path of :meth:`run_folder`."""
        folder = self.run_folder(out)
        return None if folder is None else folder.path

    def __str__(self) -> str:
        return f"{self.name}/{self.env}/seed{self.seed}"

    @classmethod
    def parse(cls, text: str) -> Run:
        """The run of its ``str``: ``NAME/ENV/seedS``."""
        name, env, seed = text.split("/")
        return cls(name, env, int(seed.removeprefix("seed")))


def read_run_file(run: Run, out: Path) -> dict[str, Any]:
    path = run.log_folder(out) / RUN_FILE
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not readable ({error}): delete it to run {run} again, or restore it") from error


"""
Optuna tuning of the reward weights (Table 1), replacing the paper's manual tuning (§3.4).

``python -m sb3_quadq.experiments.tune_rewards --env RampMerge-v1 --algo quadq --n-trials 40 --n-timesteps 100000
--storage sqlite:///tune.db --study-name NAME --out tune/NAME`` (also ``sb3-quadq tune-rewards ...``).

Each trial samples the env's Table 1 weights log-uniformly around the paper's values (by default one decade either
side, ``--range NAME=LOW:HIGH`` overrides), trains with them through ``train.py``'s entry point
(:func:`sb3_quadq.zoo.main`, in a subprocess, so that a crash only fails the trial) with a zoo config that is the
algorithm's entry for the env plus ``env_kwargs`` with the weights, and reads the last checkpoint's test episodes
(fixed scenarios) from ``checkpoint_metrics.csv``.

The objectives do not depend on the weights (the weights change the reward's scale, so the return cannot be one),
all minimised:

- safety: ``collision_rate``, the share of test episodes that ended in a collision;
- comfort: ``rms_jerk`` [m/s³], the mean over test episodes of the RMS jerk (lateral for the lane change,
  longitudinal for the ramp merge);
- efficiency: ``completion_time`` [s], the mean time to complete the task over the episodes that pose it (all but the
  lane change's lane-keeping ones, which have no command), an episode that did not complete it counting as the time
  limit (``duration``).

The success rate is a constraint, ``success_rate >= --min-success`` (``Trial.set_constraint``, Optuna 5: feasible
trials dominate infeasible ones in NSGA-II, and TPE models the constraint with ``--scalarize``).

Multi-objective by default (``NSGAIISampler``); ``--scalarize`` minimises one weighted sum
Σ_k w_k m_k / s_k (``--objective-weight NAME=W``, scales s: 1 for the collision rate, 1 m/s³ for the jerk, the time
limit for the completion time) with a TPE sampler and a median pruner on the intermediate checkpoints.

Written in ``--out``: ``pareto_front.csv`` and ``pareto_front.png`` (the feasible non-dominated trials, Optuna's
``study.best_trials``; the non-dominated ones among all completed trials when none is feasible or with
``--scalarize``, whose ``best_trials`` is its single best; the figure is ours, not ``optuna.visualization``'s
``plot_pareto_front``, to mark the paper's weights and the exported trial on each pair of objectives),
``trials.csv`` (every trial, with its error if it failed), ``importances.csv`` (Optuna's fANOVA importance of each
weight for each objective and for the success rate), ``study.json`` (settings, storage URL without password, and
where the paper's weights sit: their metrics, on the front or not, the trials that dominate them),
``config_trial_<N>.yml`` (the zoo config of ``--export N`` or by default the knee point of the front, or the best
trial with ``--scalarize``) and ``trials/<N>/`` (each trial's run folder, config and ``train.log``).
"""

import argparse
import json
import math
import random
import shutil
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import pandas as pd
import yaml
from gymnasium.envs.registration import load_env_creator
from optuna.trial import FrozenTrial, TrialState

from sb3_quadq.envs import ENV_IDS, default_reward_weights
from sb3_quadq.experiments import processes
from sb3_quadq.run_folder import RunFolder
from sb3_quadq.zoo import default_config_file

#: The objectives: user-attribute key, label, unit, scale of the scalarised objective (``None``: the time limit).
OBJECTIVES = (
    ("collision_rate", "collision rate", "fraction of test episodes", 1.0),
    ("rms_jerk", "RMS jerk", "m/s³", 1.0),
    ("completion_time", "completion time", "s", None),
)
OBJECTIVE_KEYS = tuple(key for key, *_ in OBJECTIVES)
#: Default sampling range: the paper's weight divided / multiplied by this factor.
RANGE_FACTOR = 10.0
#: What the completion time is averaged over; a study's record of it (studies before it averaged over every episode,
#: a lane-keeping one counting as the time limit).
COMPLETION_TIME = "episodes that pose the task"
#: Prefix of the fraction of a checkpoint's episodes that ended for each reason (``ending_collision``, ...).
ENDING_PREFIX = "ending_"
#: User attribute of a trial with the weights of an earlier completed trial (its number).
REPEAT_OF = "repeat_of_trial"
#: User attribute of a trial re-created from a failed one whose run had finished (the failed trial's number).
RECOVERED_FROM = "recovered_from_trial"
POLL_SECONDS = 0.5
SCHEMA_RETRIES = 5


class TrialFailed(RuntimeError):
    """A trial's training crashed, stopped early or gave NaN: Optuna records it as FAIL and the study goes on."""


# -- weights, ranges and configs -------------------------------------------------------------------------------------


def paper_weights(env_id: str) -> dict[str, float]:
    """The paper's Table 1 weights of an env (its default ``reward_weights``)."""
    return default_reward_weights(env_id)


def default_ranges(env_id: str) -> dict[str, tuple[float, float]]:
    """Log-uniform sampling ranges: one decade either side of each paper weight."""
    return {name: (value / RANGE_FACTOR, value * RANGE_FACTOR) for name, value in paper_weights(env_id).items()}


def parse_assignment(text: str, flag: str) -> tuple[str, str]:
    """``NAME=VALUE`` to ``(NAME, VALUE)``.

    :raises ValueError: naming the flag
    """
    name, sep, value = text.partition("=")
    if not sep or not name or not value:
        raise ValueError(f"{flag} {text!r}: expected NAME=VALUE")
    return name.strip(), value.strip()


def weight_limit(env_id: str) -> float:
    """The largest weight the env's config accepts (its ``reward_weights`` schema)."""
    key = load_env_creator(ENV_IDS[env_id]).config_schema()["reward_weights"]
    return min(sub.high for sub in key.keys.values())


def parse_range(text: str, names: Sequence[str], limit: float = math.inf) -> tuple[str, tuple[float, float]]:
    """``NAME=LOW:HIGH`` with 0 < LOW < HIGH <= ``limit``, NAME one of the env's weights.

    :raises ValueError: a message that names the flag and the problem
    """
    name, bounds = parse_assignment(text, "--range")
    if name not in names:
        raise ValueError(f"--range {text!r}: unknown weight {name!r}; this env's weights are {sorted(names)}")
    low_text, sep, high_text = bounds.partition(":")
    try:
        low, high = float(low_text), float(high_text)
    except ValueError:
        raise ValueError(f"--range {text!r}: expected NAME=LOW:HIGH with numbers, e.g. action=0.05:5") from None
    if not sep or not (math.isfinite(low) and math.isfinite(high)) or not 0 < low < high:
        raise ValueError(f"--range {text!r}: need 0 < LOW < HIGH (the weights are sampled log-uniformly)")
    if high > limit:  # every trial's env would refuse the weight
        raise ValueError(f"--range {text!r}: HIGH must be <= {limit:g}, the largest weight the env accepts")
    return name, (low, high)


def load_base_hyperparams(conf_file: Path, env_id: str) -> dict[str, Any]:
    """The env's entry of a zoo config file (what ``train.py --conf-file`` would read)."""
    with open(conf_file) as file:
        config = yaml.load(file, Loader=yaml.UnsafeLoader) or {}
    if env_id not in config:
        raise ValueError(f"--conf-file {conf_file} has no entry for {env_id} (entries: {sorted(config)})")
    return dict(config[env_id])


def zoo_config(base: dict[str, Any], env_id: str, weights: dict[str, float], n_timesteps: int) -> dict[str, dict[str, Any]]:
    """A zoo config snippet: the base hyperparameters with the weights merged into ``env_kwargs.config``.

    :param base: the algorithm's hyperparameters for the env
    :param env_id: the env
    :param weights: reward weights
    :param n_timesteps: the budget when ``base`` has none (the zoo needs one)
    """
    hyperparams = {"n_timesteps": n_timesteps, **base}
    env_kwargs = dict(hyperparams.get("env_kwargs") or {})
    env_config = dict(env_kwargs.get("config") or {})
    env_config["reward_weights"] = {**(env_config.get("reward_weights") or {}), **{k: float(v) for k, v in weights.items()}}
    env_kwargs["config"] = env_config
    hyperparams["env_kwargs"] = env_kwargs
    return {env_id: hyperparams}


def write_zoo_config(path: Path, config: dict[str, dict[str, Any]], header: str) -> None:
    """Write a snippet that ``train.py --conf-file`` reads unchanged."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "".join(f"# {line}\n" for line in header.splitlines())
    path.write_text(text + yaml.dump(config, sort_keys=False, default_flow_style=False))


def time_limit(base: dict[str, Any], env_id: str) -> float:
    """The episode time limit [s] of the trained env (a config's ``duration``, else the env's default)."""
    env_config = (base.get("env_kwargs") or {}).get("config") or {}
    return float(env_config.get("duration", load_env_creator(ENV_IDS[env_id]).default_config()["duration"]))


# -- storage ---------------------------------------------------------------------------------------------------------


def mask_url(url: str) -> str:
    """The storage URL without its password (for logs and outputs)."""
    from sqlalchemy.engine import make_url

    try:
        parsed = make_url(url)
    except Exception:  # not a URL we can parse: show only the scheme
        return url.split(":", 1)[0] + "://***"
    if "password" in parsed.query:
        parsed = parsed.update_query_dict({"password": "***"})
    return parsed.render_as_string(hide_password=True)


def scrub(text: str, url: str) -> str:
    """Remove the storage password from a message (database errors may quote the URL)."""
    from sqlalchemy.engine import make_url

    try:
        password = make_url(url).password
    except Exception:
        return text
    return text.replace(str(password), "***") if password else text


def make_storage(url: str) -> optuna.storages.RDBStorage:
    """The study's storage, with heartbeats: a worker killed mid-trial (kill -9, lost machine) leaves no RUNNING
    trial forever; the next worker to start a trial records it as FAIL."""
    engine_kwargs = {"pool_pre_ping": True} if not url.startswith("sqlite") else {"connect_args": {"timeout": 60}}
    from sqlalchemy.exc import IntegrityError, ProgrammingError

    for attempt in range(SCHEMA_RETRIES):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs, heartbeat_interval=30, grace_period=120)
        except (IntegrityError, ProgrammingError):
            # Workers starting together on an empty database race to create Optuna's tables; the loser's transaction
            # is rolled back and the tables exist on the next try.
            if attempt == SCHEMA_RETRIES - 1:
                raise
            time.sleep(0.5 + random.random())
    raise AssertionError("unreachable")


# -- one trial -------------------------------------------------------------------------------------------------------


def summarize_checkpoint(rows: pd.DataFrame, duration: float) -> dict[str, float]:
    """The tuning metrics of one checkpoint's test episodes.

    :param rows: the checkpoint's rows of ``checkpoint_metrics.csv``
    :param duration: the episode time limit [s], the completion time of an episode that did not complete the task;
        the completion time is the mean over the episodes that pose the task (the lane change's commanded ones)
    :return: the objectives, ``success_rate`` and the other driving metrics (means over episodes; min_gap and
        min_ttc: the smallest over episodes), and ``ending_<reason>``: the fraction of episodes that ended so, for each
        termination reason that occurred (a ramp merge's failures: merge_failed, unsafe_merge, forced_braking ...)
    """
    success = rows["is_success"].astype(float).fillna(0.0)
    completion = rows["completion_time"].astype(float).where(success > 0.5, duration).fillna(duration)
    # A lane-keeping episode (no command) poses no task to complete: it has no completion time.
    posed = rows["commanded"].astype(float).fillna(1.0) > 0.5 if "commanded" in rows else pd.Series(True, rows.index)
    summary = {
        "collision_rate": float(rows["crashed"].astype(float).fillna(0.0).mean()),
        "rms_jerk": float(rows["rms_jerk"].astype(float).mean()),
        "completion_time": float(completion[posed].mean()) if posed.any() else math.nan,
        "success_rate": float(success.mean()),
        "mean_return": float(rows["return"].astype(float).mean()),
        "mean_abs_long_acc": float(rows["mean_abs_long_acc"].astype(float).mean()),
        "mean_abs_lat_acc": float(rows["mean_abs_lat_acc"].astype(float).mean()),
        "peak_yaw_rate": float(rows["peak_yaw_rate"].astype(float).mean()),
        "min_gap": float(rows["min_gap"].astype(float).min()),
        "min_ttc": float(rows["min_ttc"].astype(float).min()),
        "timesteps": int(rows["timesteps"].iloc[0]),
    }
    if "termination_reason" in rows:  # how the unsuccessful episodes failed: collisions are not the only unsafe ending
        endings = rows["termination_reason"].fillna("unknown").value_counts(normalize=True)
        summary.update({f"{ENDING_PREFIX}{reason}": float(rate) for reason, rate in sorted(endings.items())})
    return summary


def read_checkpoints(log_folder: Path) -> dict[int, pd.DataFrame]:
    """The completed checkpoints of a trial's run (its train.py ``-f`` folder), by index."""
    runs = RunFolder.find(log_folder)
    return runs[-1].checkpoints() if runs else {}


def scalarized(metrics: dict[str, float], weights: dict[str, float], duration: float) -> float:
    """Σ_k w_k m_k / s_k over the objectives."""
    scales = {key: scale if scale is not None else duration for key, _, _, scale in OBJECTIVES}
    return float(sum(weights[key] * metrics[key] / scales[key] for key in OBJECTIVE_KEYS))


def last_error_line(log_path: Path) -> str:
    """The exception line of a crashed training (the last line that names an error), else the log's last line."""
    lines = [line.strip() for line in log_path.read_text(errors="replace").splitlines() if line.strip()]
    for line in reversed(lines):
        if "Error" in line.split(":", 1)[0] or "Exception" in line.split(":", 1)[0]:
            return line
    return lines[-1] if lines else "(empty log)"


def completed_with_weights(trial: optuna.Trial) -> FrozenTrial | None:
    """The first completed trial of the study whose weights are exactly ``trial``'s, if any."""
    for other in trial.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        if other.params == trial.params:
            return other
    return None


class TrialRunner:
    """Runs trials: samples the weights, trains in a subprocess, reads the checkpoints, returns the objectives.

    :param args: the parsed command line
    :param base: the algorithm's hyperparameters for the env
    :param ranges: sampling range of each weight
    """

    def __init__(self, args: argparse.Namespace, base: dict[str, Any], ranges: dict[str, tuple[float, float]]):
        self.args = args
        self.base = base
        self.ranges = ranges
        self.duration = time_limit(base, args.env)
        self.numbers: list[int] = []  # the trials this command ran

    def sample(self, trial: optuna.Trial) -> dict[str, float]:
        return {name: trial.suggest_float(name, low, high, log=True) for name, (low, high) in self.ranges.items()}

    def train_args(self, conf_file: Path, log_folder: Path) -> list[str]:
        """``train.py``'s arguments for one trial."""
        args = self.args
        return ["--algo", args.algo, "--env", args.env, "-n", str(args.n_timesteps),
                "--conf-file", str(conf_file), "-f", str(log_folder), "--seed", str(args.seed),
                "--n-checkpoints", str(args.n_checkpoints), "--checkpoint-episodes", str(args.checkpoint_episodes),
                "--checkpoint-envs", str(args.checkpoint_envs)]  # fmt: skip

    def __call__(self, trial: optuna.Trial) -> float | tuple[float, ...]:
        self.numbers.append(trial.number)
        weights = self.sample(trial)
        earlier = completed_with_weights(trial)
        if earlier is not None:
            return self.repeat(trial, earlier)  # or TrialPruned
        trial_dir = Path(self.args.out).resolve() / "trials" / str(trial.number)
        if trial_dir.exists():  # left by another study in the same --out: trial numbers restart per study
            shutil.rmtree(trial_dir)
        conf_file = trial_dir / "config.yml"
        config = zoo_config(self.base, self.args.env, weights, self.args.n_timesteps)
        write_zoo_config(conf_file, config, f"Trial {trial.number} of study {self.args.study_name!r}")
        trial.set_user_attr("trial_dir", str(trial_dir))
        try:
            metrics = self.train(trial, trial_dir, conf_file)
        except TrialFailed as error:
            trial.set_user_attr("error", str(error))  # Optuna logs it
            raise
        except KeyboardInterrupt:
            trial.set_user_attr("error", "interrupted (Ctrl-C)")
            raise
        for key, value in metrics.items():
            trial.set_user_attr(key, value)
        set_success_constraint(trial, metrics["success_rate"], self.args.min_success)
        print(f"Trial {trial.number}: " + ", ".join(f"{key} {metrics[key]:.4g}" for key in (*OBJECTIVE_KEYS, "success_rate")),
              flush=True)  # fmt: skip
        if self.args.scalarize:
            return scalarized(metrics, self.args.objective_weights, self.duration)
        return tuple(metrics[key] for key in OBJECTIVE_KEYS)

    def repeat(self, trial: optuna.Trial, earlier: FrozenTrial) -> float:
        """A trial with the weights of ``earlier``, a completed trial, is not trained again: with every trial's seed the
        same it would repeat that run (on the same CPU; floats differ across CPUs).

        NSGA-II's child is a copy of a parent when the tournament picks one parent twice and mutation leaves it; as a
        completed trial it would enter the next parents twice and breed more copies, so it is pruned (in no
        generation; the sampler draws another child). TPE ranks pruned trials without intermediate values among the
        worst, so with ``--scalarize`` it takes ``earlier``'s result (Optuna's FAQ recipe for duplicates).
        """
        trial.set_user_attr(REPEAT_OF, earlier.number)
        if not self.args.scalarize:
            print(f"Trial {trial.number}: the weights of trial {earlier.number}; pruned, not trained again", flush=True)
            raise optuna.TrialPruned(f"the weights of trial {earlier.number}")
        for key, value in earlier.user_attrs.items():
            if key not in (RECOVERED_FROM, REPEAT_OF):
                trial.set_user_attr(key, value)  # the metrics, and trial_dir: the run is earlier's
        set_success_constraint(trial, earlier.user_attrs["success_rate"], self.args.min_success)
        print(f"Trial {trial.number}: the weights of trial {earlier.number}; its result, not trained again", flush=True)
        return earlier.values[0]

    def train(self, trial: optuna.Trial, trial_dir: Path, conf_file: Path) -> dict[str, float]:
        """Train and test; with ``--scalarize`` report each checkpoint as it appears and stop a pruned trial."""
        log_folder = trial_dir / "logs"
        log_path = trial_dir / "train.log"
        reported = 0

        def report_checkpoints() -> None:
            nonlocal reported
            reported = self.report(trial, log_folder, reported)

        returncode = processes.run_training(self.train_args(conf_file, log_folder), log_path, cwd=trial_dir,
                                            on_poll=report_checkpoints if self.args.scalarize else None,
                                            poll_seconds=POLL_SECONDS)  # fmt: skip
        if returncode != 0:
            raise TrialFailed(f"training exited with code {returncode}: {last_error_line(log_path)} (log: {log_path})")
        checkpoints = read_checkpoints(log_folder)
        if len(checkpoints) < self.args.n_checkpoints:
            done = f"{len(checkpoints)} of {self.args.n_checkpoints}"
            raise TrialFailed(f"training ended after {done} checkpoints (log: {log_path})")
        if self.args.scalarize:
            self.report(trial, log_folder, reported)
        metrics = summarize_checkpoint(checkpoints[max(checkpoints)], self.duration)
        nan = [key for key in (*OBJECTIVE_KEYS, "success_rate", "mean_return") if not math.isfinite(metrics[key])]
        if nan:
            raise TrialFailed(f"NaN or infinite {nan} at the last checkpoint (log: {log_path})")
        return metrics

    def report(self, trial: optuna.Trial, log_folder: Path, reported: int) -> int:
        """Report the checkpoints completed since the last call; :raises optuna.TrialPruned: when the pruner says so."""
        checkpoints = read_checkpoints(log_folder)
        for index in sorted(k for k in checkpoints if k > reported):
            metrics = summarize_checkpoint(checkpoints[index], self.duration)
            value = scalarized(metrics, self.args.objective_weights, self.duration)
            if not math.isfinite(value):
                raise TrialFailed(f"NaN objective at checkpoint {index}")
            trial.report(value, step=metrics["timesteps"])
            reported = index
            if index < self.args.n_checkpoints and trial.should_prune():
                raise optuna.TrialPruned(f"pruned at checkpoint {index} ({metrics['timesteps']} steps): {value:.4g}")
        return reported


# -- the study -------------------------------------------------------------------------------------------------------


def study_settings(args: argparse.Namespace) -> dict[str, Any]:
    """What must not change when a study is continued (trials are only comparable under the same settings)."""
    return {"env": args.env, "algo": args.algo, "n_timesteps": args.n_timesteps, "scalarize": args.scalarize,
            "n_checkpoints": args.n_checkpoints, "checkpoint_episodes": args.checkpoint_episodes, "seed": args.seed,
            "min_success": args.min_success, "completion_time": COMPLETION_TIME}  # fmt: skip


def set_success_constraint(trial: optuna.Trial, success_rate: float, min_success: float) -> None:
    """Feasible when ``success_rate >= min_success`` (a constraint value <= 0; NSGA-II and TPE read it)."""
    trial.set_constraint("success_rate", min_success - success_rate)


def sampler_seed(seed: int | None, n_trials: int) -> int | None:
    """The sampler's seed for a command that finds ``n_trials`` trials in the study: ``--sampler-seed`` itself for a
    new study, else mixed with ``n_trials``. A worker continued with its seed would otherwise replay its first
    command's draws: with the same parents, NSGA-II's children are that command's again (weights trained twice)."""
    if seed is None or n_trials == 0:
        return seed
    return int(np.random.SeedSequence([seed, n_trials]).generate_state(1)[0])


def make_sampler(args: argparse.Namespace, n_trials: int = 0) -> optuna.samplers.BaseSampler:
    seed = sampler_seed(args.sampler_seed, n_trials)
    if args.scalarize:
        return optuna.samplers.TPESampler(seed=seed)
    return optuna.samplers.NSGAIISampler(population_size=args.population_size, seed=seed)


def open_study(args: argparse.Namespace, storage: optuna.storages.BaseStorage) -> optuna.Study:
    """Create the study, or continue it (same command); the creator enqueues the paper's weights as a first trial."""
    sampler = make_sampler(args)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=args.pruner_startup_trials) if args.scalarize else None
    directions = ["minimize"] if args.scalarize else ["minimize"] * len(OBJECTIVE_KEYS)
    settings = study_settings(args)
    try:
        # Not load_if_exists: exactly one of several workers starting together creates the study (unique name).
        study = optuna.create_study(storage=storage, study_name=args.study_name, sampler=sampler, pruner=pruner,
                                    directions=directions)  # fmt: skip
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(study_name=args.study_name, storage=storage, sampler=sampler, pruner=pruner)
        check_settings(study, settings)
        study.sampler = make_sampler(args, len(study.trials))
        with warnings.catch_warnings():  # trials of workers that died (no heartbeat for 120 s) become FAIL now
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
        recover_finished_trials(study, args)
        print(f"Continuing study {args.study_name!r} ({len(study.trials)} trials so far)", flush=True)
        return study
    # The completion time first: a worker that loads the study while these are written takes one with ``env`` but
    # without ``completion_time`` for an earlier tuner's (check_settings).
    for key in sorted(settings, key=lambda key: key != "completion_time"):
        study.set_user_attr(key, settings[key])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.set_metric_names(["scalarized"] if args.scalarize else list(OBJECTIVE_KEYS))
    if args.paper_trial:
        study.enqueue_trial(paper_weights(args.env))
    print(f"Created study {args.study_name!r}", flush=True)
    return study


def recover_finished_trials(study: optuna.Study, args: argparse.Namespace) -> None:
    """Record the trials whose worker died after their training had finished (before Optuna heard of the result).

    Such a trial is FAIL without an ``error`` (Optuna failed it when its heartbeat stopped) although its run folder
    holds every checkpoint: its result is added as a new COMPLETE trial with the same weights, with the user
    attribute ``recovered_from_trial``. Otherwise the enqueued trial 0, the paper's weights, would be lost that way.
    """
    recovered = {t.user_attrs.get(RECOVERED_FROM) for t in study.trials}
    duration = time_limit(args.base, args.env)
    for trial in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
        trial_dir = trial.user_attrs.get("trial_dir")
        if "error" in trial.user_attrs or trial.number in recovered or not trial_dir:
            continue
        checkpoints = read_checkpoints(Path(trial_dir) / "logs")
        if len(checkpoints) < args.n_checkpoints:
            continue
        metrics = summarize_checkpoint(checkpoints[max(checkpoints)], duration)
        if not all(math.isfinite(metrics[key]) for key in (*OBJECTIVE_KEYS, "success_rate")):
            continue
        values = [scalarized(metrics, args.objective_weights, duration)] if args.scalarize else [
            metrics[key] for key in OBJECTIVE_KEYS]  # fmt: skip
        study.add_trial(optuna.trial.create_trial(
            params=trial.params, distributions=trial.distributions, values=values,
            user_attrs={**metrics, "trial_dir": trial_dir, RECOVERED_FROM: trial.number},
            constraints={"success_rate": args.min_success - metrics["success_rate"]}))  # fmt: skip
        print(f"Trial {trial.number}: its worker stopped after the training had finished; its result is recorded as "
              f"trial {len(study.trials) - 1}", flush=True)  # fmt: skip


def check_settings(study: optuna.Study, settings: dict[str, Any]) -> None:
    """:raises SystemExit: when the command does not match the study it continues."""
    recorded = study.user_attrs
    if "env" in recorded and "completion_time" not in recorded:
        raise SystemExit(f"tune_rewards: error: study {study.study_name!r} was made by an earlier tuner whose completion "
                         "time counted every lane-keeping episode as the time limit; its trials cannot be continued with "
                         "the current objective: choose another --study-name")  # fmt: skip
    # Attributes not yet written: another worker is creating the study right now.
    different = {key: recorded[key] for key, value in settings.items() if key in recorded and recorded[key] != value}
    if different:
        flags = ", ".join(f"--{key.replace('_', '-')}={value}" for key, value in different.items())
        raise SystemExit(f"tune_rewards: error: study {study.study_name!r} was made with {flags}: repeat those to "
                         "continue it, or choose another --study-name")  # fmt: skip


# -- outputs ---------------------------------------------------------------------------------------------------------


def trials_table(study: optuna.Study, paper: dict[str, float]) -> pd.DataFrame:
    """One row per trial (Optuna's ``trials_dataframe``): state, weights (``w_<name>``), whether they are the paper's,
    metrics and error (the user attributes) and, with ``--scalarize``, the objective (``scalarized``)."""
    frame = study.trials_dataframe(attrs=("number", "state", "params", "user_attrs", "value"))
    if frame.empty:
        return pd.DataFrame(columns=["number", "state", "paper_weights"])
    frame = frame.drop(columns=[c for c in frame if c.startswith("values_") or c == "user_attrs_trial_dir"])
    frame = frame.rename(columns=lambda c: "scalarized" if c.startswith("value") else
                         c.replace("params_", "w_", 1).removeprefix("user_attrs_"))  # fmt: skip
    endings = [c for c in frame if c.startswith(ENDING_PREFIX)]
    if endings:  # a reason that a measured trial never saw ended none of its episodes
        measured = frame["success_rate"].notna()
        frame.loc[measured, endings] = frame.loc[measured, endings].fillna(0.0)
    weights = frame[[f"w_{name}" for name in paper if f"w_{name}" in frame]]
    is_paper = np.isclose(weights.to_numpy(dtype=float), [paper[c[2:]] for c in weights]).all(axis=1)
    frame.insert(2, "paper_weights", is_paper & (len(weights.columns) == len(paper)))
    return frame


def dominating(points: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Mask of the rows that dominate ``point``: no worse in every column, better in one (all minimised)."""
    return np.all(points <= point, axis=1) & np.any(points < point, axis=1)


def non_dominated(points: np.ndarray) -> np.ndarray:
    """Mask of the rows not dominated by another row (all columns minimised)."""
    return np.array([not dominating(points, point).any() for point in points], dtype=bool)


def pareto_front(study: optuna.Study, table: pd.DataFrame) -> pd.DataFrame:
    """The feasible completed trials on the Pareto front (Optuna's ``best_trials``), the knee point marked; the
    non-dominated trials among all completed ones when no trial is feasible or the study is scalarised."""
    if table.empty or "success_rate" not in table:
        return table.iloc[0:0]
    done = table[table["state"] == "COMPLETE"]
    best = [trial.number for trial in study.best_trials] if len(study.directions) > 1 else []
    front = done[done["number"].isin(best)] if best else done[non_dominated(done[list(OBJECTIVE_KEYS)].to_numpy(float))]
    if front.empty:
        return front
    front = front.assign(knee=False)
    front.loc[knee_point(front), "knee"] = True
    return front.sort_values("completion_time")


def knee_point(front: pd.DataFrame) -> Any:
    """The front's trial closest to the ideal point, each objective min-max normalised over the front."""
    values = front[list(OBJECTIVE_KEYS)].to_numpy(dtype=float)
    span = values.max(axis=0) - values.min(axis=0)
    normalised = (values - values.min(axis=0)) / np.where(span > 0, span, 1.0)
    return front.index[int(np.argmin(np.linalg.norm(normalised, axis=1)))]


def choose_trial(study: optuna.Study, table: pd.DataFrame, front: pd.DataFrame, args: argparse.Namespace) -> int | None:
    """``--export N``, else the knee point (multi-objective) or the best feasible trial (``--scalarize``)."""
    if args.export is not None:
        return args.export
    if args.scalarize and "scalarized" in table:
        done = table[(table["state"] == "COMPLETE")]
        feasible = done[done["success_rate"] >= args.min_success]
        pool = feasible if not feasible.empty else done
        return None if pool.empty else int(pool.loc[pool["scalarized"].idxmin(), "number"])
    return None if front.empty else int(front.loc[front["knee"], "number"].iloc[0])


def export_trial(study: optuna.Study, number: int, args: argparse.Namespace, base: dict[str, Any]) -> Path:
    """Write the zoo config of a trial's weights; :raises SystemExit: when the trial has none."""
    trials = {trial.number: trial for trial in study.get_trials(deepcopy=False)}
    if number not in trials:
        raise SystemExit(f"tune_rewards: error: --export {number}: study {args.study_name!r} has no trial {number} "
                         f"(trials 0-{len(trials) - 1})")  # fmt: skip
    trial = trials[number]
    if trial.state != TrialState.COMPLETE:
        raise SystemExit(f"tune_rewards: error: --export {number}: trial {number} is {trial.state.name}, not COMPLETE")
    weights = {name: trial.params[name] for name in paper_weights(args.env) if name in trial.params}
    metrics = ", ".join(f"{key} {trial.user_attrs[key]:.4g}" for key in (*OBJECTIVE_KEYS, "success_rate"))
    path = Path(args.out) / f"config_trial_{number}.yml"
    header = (f"Reward weights of trial {number} of study {args.study_name!r} ({args.env}, {args.algo}, "
              f"{args.n_timesteps} steps per trial): {metrics}.\n"
              f"python train.py --algo {args.algo} --env {args.env} --conf-file {path}")  # fmt: skip
    write_zoo_config(path, zoo_config(base, args.env, weights, args.n_timesteps), header)
    return path


#: What the importances explain: the objectives and the constraint's success rate.
IMPORTANCE_TARGETS = (*OBJECTIVE_KEYS, "success_rate")


def importances(study: optuna.Study, seed: int = 0) -> pd.DataFrame:
    """Optuna's fANOVA importance of each weight for each objective and for the success rate, over the completed
    trials (``optuna.importance.get_param_importances``, seeded): one row per weight, one column per target, each
    column summing to 1. A target that does not vary over the trials (e.g. no collision in any) has no variance to
    explain: its column is NaN, as it is with fewer than two completed trials. A copy of an earlier trial's weights
    (``repeat_of_trial``, completed under ``--scalarize``) is counted once, as in :func:`correlations`."""
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if any(REPEAT_OF in trial.user_attrs for trial in done):
        done = [trial for trial in done if REPEAT_OF not in trial.user_attrs]
        study = optuna.create_study(directions=study.directions)  # in memory: the distinct trials alone
        study.add_trials(done)
    names = sorted({name for trial in done for name in trial.params})
    frame = pd.DataFrame(np.nan, index=pd.Index(names, name="weight"), columns=list(IMPORTANCE_TARGETS))
    for key in IMPORTANCE_TARGETS:
        values = [trial.user_attrs.get(key, math.nan) for trial in done]
        if len(done) < 2 or not np.all(np.isfinite(values)) or np.ptp(values) == 0:
            continue
        evaluator = optuna.importance.FanovaImportanceEvaluator(seed=seed)
        scores = optuna.importance.get_param_importances(
            study, evaluator=evaluator, target=lambda trial, key=key: trial.user_attrs[key], normalize=True
        )
        frame[key] = pd.Series(scores)
    return frame


def correlations(table: pd.DataFrame) -> pd.DataFrame:
    """Spearman's rank correlation of each weight with each objective, the success rate and each ending, over the
    completed trials (a copy of an earlier trial's weights counted once): its sign says which way a weight pushes,
    which fANOVA's importances do not. One row per weight; NaN for a quantity that did not vary."""
    weights = [c for c in table if c.startswith("w_")]
    targets = [c for c in (*IMPORTANCE_TARGETS, *sorted(c for c in table if c.startswith(ENDING_PREFIX))) if c in table]
    done = table[table["state"] == "COMPLETE"]
    if REPEAT_OF in done:
        done = done[done[REPEAT_OF].isna()]
    with np.errstate(invalid="ignore", divide="ignore"):  # a constant column: NaN
        frame = done[weights + targets].astype(float).corr(method="spearman")
    return frame.loc[weights, targets].rename(index=lambda c: c.removeprefix("w_")).rename_axis("weight")


def paper_standing(table: pd.DataFrame, front: pd.DataFrame) -> dict[str, Any] | None:
    """Where the paper's weights sit: their trial, its metrics, whether it is on the front, and the completed
    feasible trials that dominate it (no worse on every objective, better on one); ``None`` without that trial."""
    done = table[table["state"] == "COMPLETE"] if "success_rate" in table else table.iloc[0:0]
    paper = done[done["paper_weights"].astype(bool)]
    if paper.empty:
        return None
    row = paper.iloc[0]
    point = row[list(OBJECTIVE_KEYS)].to_numpy(dtype=float)
    others = done[done["feasible"].astype(bool)] if "feasible" in done else done
    dominates = dominating(others[list(OBJECTIVE_KEYS)].to_numpy(dtype=float), point)
    return {"trial": int(row["number"]), **{key: float(row[key]) for key in (*OBJECTIVE_KEYS, "success_rate")},
            "on_front": bool(front["number"].eq(row["number"]).any()) if not front.empty else False,
            "dominated_by": [int(n) for n in others["number"][dominates]]}  # fmt: skip


def plot_front(
    table: pd.DataFrame, front: pd.DataFrame, chosen: int | None, chosen_label: str, path: Path, title: str
) -> None:
    """The three pairs of objectives: every completed trial, the Pareto front, the exported trial, the paper's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = table[table["state"] == "COMPLETE"]
    feasible = done["feasible"].astype(bool) if "feasible" in done else pd.Series(True, index=done.index)
    if "success_rate" not in done:  # no completed trial yet: empty axes
        done = done.assign(**{key: pd.Series(dtype=float) for key in OBJECTIVE_KEYS})
    pairs = ((2, 1), (2, 0), (1, 0))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), constrained_layout=True)
    for ax, (x, y) in zip(axes, pairs, strict=True):
        (xkey, xlabel, xunit, _), (ykey, ylabel, yunit, _) = OBJECTIVES[x], OBJECTIVES[y]
        layers = (
            (done[feasible], dict(marker="o", color="0.65", s=30, label="trial (feasible)")),
            (done[~feasible], dict(marker="x", color="0.65", s=30, label="trial (success rate below --min-success)")),
            (front, dict(marker="o", color="tab:red", s=55, label="Pareto front")),
            (done[done["paper_weights"].astype(bool)], dict(marker="s", facecolor="none", edgecolor="tab:blue", s=240,
                                                            linewidths=1.8, label="paper's Table 1 weights")),
            (done[done["number"] == chosen], dict(marker="*", color="gold", edgecolor="k", s=260,
                                                  label=f"exported: trial {chosen} ({chosen_label})")),
        )  # fmt: skip
        for rows, style in layers:
            if style and not rows.empty:
                ax.scatter(rows[xkey], rows[ykey], zorder=3, **style)
        ax.set_xlabel(f"{xlabel} [{xunit}]")
        ax.set_ylabel(f"{ylabel} [{yunit}]")
        if ykey == "collision_rate":  # a fraction: show all of [0, 1] so that equal rates look equal
            ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        ax.set_title(f"{ylabel} vs {xlabel} (lower is better)", fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(study: optuna.Study, args: argparse.Namespace, base: dict[str, Any]) -> None:
    """``trials.csv``, ``pareto_front.csv``, ``pareto_front.png``, ``importances.csv``, ``correlations.csv``,
    ``study.json`` (with where the paper's weights sit) and the exported config."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = trials_table(study, paper_weights(args.env))
    front = pareto_front(study, table)
    if not table.empty and "success_rate" in table:
        table["feasible"] = table["success_rate"] >= args.min_success
    table.to_csv(out / "trials.csv", index=False)
    front.to_csv(out / "pareto_front.csv", index=False)
    chosen = choose_trial(study, table, front, args)
    n_done = int((table["state"] == "COMPLETE").sum()) if not table.empty else 0
    title = (f"Reward-weight tuning of {args.algo} on {args.env}: study {args.study_name!r}, {n_done} completed trials, "
             f"{len(front)} on the Pareto front")  # fmt: skip
    label = "--export" if args.export is not None else ("best" if args.scalarize else "knee point")
    plot_front(table, front, chosen, label, out / "pareto_front.png", title)
    exported = export_trial(study, chosen, args, base) if chosen is not None else None
    importances(study).to_csv(out / "importances.csv")
    correlations(table).to_csv(out / "correlations.csv")
    summary = {"study_name": args.study_name, "storage": mask_url(args.storage), **study_settings(args),
               "ranges": {name: list(bounds) for name, bounds in args.ranges.items()},
               "states": table["state"].value_counts().to_dict() if not table.empty else {},
               "exported_trial": chosen, "exported_config": str(exported) if exported else None,
               "paper_weights": paper_standing(table, front)}  # fmt: skip
    (out / "study.json").write_text(json.dumps(summary, indent=2))
    print(f"Outputs in {out}: pareto_front.csv, pareto_front.png, trials.csv, importances.csv, correlations.csv, study.json"
          + (f", {exported.name} (trial {chosen})" if exported else ""), flush=True)  # fmt: skip


# -- command line ----------------------------------------------------------------------------------------------------


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_quadq.experiments.tune_rewards",
        description="Tune the Table 1 reward weights with Optuna on weight-independent driving metrics.",
    )
    parser.add_argument("--env", required=True, choices=sorted(ENV_IDS), help="the task")
    parser.add_argument("--algo", default="quadq", help="algorithm (as train.py's --algo)")
    parser.add_argument("--n-trials", type=int, default=20, help="trials this worker runs (failed and pruned included)")
    parser.add_argument("--n-timesteps", type=int, default=None, help="training steps per trial (default: the config's)")
    parser.add_argument(
        "--storage",
        default=None,
        help="Optuna storage URL (default sqlite:///OUT/study.db); "
        "postgresql+psycopg2://USER@HOST/DB for many workers, password from the URL or PGPASSWORD",
    )
    parser.add_argument("--study-name", default=None, help="study name (default ALGO-ENV-rewards)")
    parser.add_argument("--out", default=None, help="output folder (default tune/STUDY_NAME)")
    parser.add_argument(
        "--range",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH",
        help="sampling range of a weight (log-uniform; default paper value /10 to x10); repeatable",
    )
    parser.add_argument(
        "--scalarize",
        action="store_true",
        help="one weighted objective (TPE, median pruner on the checkpoints) instead of NSGA-II",
    )
    parser.add_argument(
        "--objective-weight",
        action="append",
        default=[],
        metavar="NAME=W",
        help=f"weight of an objective in --scalarize ({', '.join(OBJECTIVE_KEYS)}; default 1)",
    )
    parser.add_argument("--min-success", type=float, default=0.8, help="constraint: success rate >= this (0 to 1)")
    parser.add_argument(
        "--export",
        type=int,
        default=None,
        metavar="TRIAL",
        help="trial whose weights go to the zoo config (default: the knee point / best trial)",
    )
    parser.add_argument(
        "--conf-file", default=None, help="zoo config with the algorithm's hyperparameters (default zoo_configs/ALGO.yml)"
    )
    parser.add_argument("--n-checkpoints", type=int, default=4, help="checkpoints per trial (the last is the result)")
    parser.add_argument("--checkpoint-episodes", type=int, default=20, help="test episodes (fixed scenarios) per checkpoint")
    parser.add_argument("--checkpoint-envs", type=int, default=10, help="test envs stepped side by side")
    parser.add_argument("--seed", type=int, default=0, help="training seed of every trial (trials differ only by weights)")
    parser.add_argument("--sampler-seed", type=int, default=None, help="sampler seed (give each worker its own)")
    parser.add_argument("--population-size", type=int, default=10, help="NSGA-II population size")
    parser.add_argument("--pruner-startup-trials", type=int, default=5, help="--scalarize: trials before pruning starts")
    parser.add_argument(
        "--no-paper-trial",
        dest="paper_trial",
        action="store_false",
        help="do not enqueue the paper's weights as the first trial of a new study",
    )
    return parser


def parse_objective_weight(text: str) -> tuple[str, float]:
    """``NAME=W`` with NAME an objective and W >= 0; :raises ValueError: naming the flag."""
    name, value = parse_assignment(text, "--objective-weight")
    if name not in OBJECTIVE_KEYS:
        raise ValueError(f"--objective-weight {text!r}: unknown objective {name!r}; objectives: {list(OBJECTIVE_KEYS)}")
    try:
        weight = float(value)
    except ValueError:
        weight = math.nan
    if not (math.isfinite(weight) and weight >= 0):
        raise ValueError(f"--objective-weight {text!r}: the weight must be a number >= 0")
    return name, weight


def check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Validate and complete the parsed flags; errors go through ``parser.error`` and name the flag."""
    bounds = (("--n-trials", args.n_trials, 0), ("--n-checkpoints", args.n_checkpoints, 1),
              ("--checkpoint-episodes", args.checkpoint_episodes, 1), ("--checkpoint-envs", args.checkpoint_envs, 1),
              ("--population-size", args.population_size, 2), ("--pruner-startup-trials", args.pruner_startup_trials, 0),
              ("--export", args.export, 0))  # fmt: skip
    for flag, value, low in bounds:
        if value is not None and value < low:
            parser.error(f"{flag} must be >= {low}, got {value}")
    if not 0.0 <= args.min_success <= 1.0:
        parser.error(f"--min-success must be in [0, 1], got {args.min_success}")
    args.conf_file = Path(args.conf_file) if args.conf_file else default_config_file(args.algo)
    if not args.conf_file.is_file():
        parser.error(f"--conf-file {args.conf_file} does not exist")
    try:
        args.base = load_base_hyperparams(args.conf_file, args.env)
        args.ranges = default_ranges(args.env)
        limit = weight_limit(args.env)
        args.ranges.update(parse_range(text, list(args.ranges), limit) for text in args.range)
        args.objective_weights = {key: 1.0 for key in OBJECTIVE_KEYS}
        args.objective_weights.update(parse_objective_weight(text) for text in args.objective_weight)
    except ValueError as error:
        parser.error(str(error))
    if args.objective_weight and not args.scalarize:
        parser.error("--objective-weight only applies with --scalarize")
    if args.n_timesteps is None:
        args.n_timesteps = int(args.base.get("n_timesteps", 0)) or parser.error("--n-timesteps: the config has none")
    if args.n_timesteps < args.n_checkpoints:
        parser.error(f"--n-timesteps ({args.n_timesteps}) must be >= --n-checkpoints ({args.n_checkpoints})")
    args.study_name = args.study_name or f"{args.algo}-{args.env}-rewards"
    args.out = args.out or str(Path("tune") / args.study_name)
    args.storage = args.storage or f"sqlite:///{Path(args.out).resolve() / 'study.db'}"


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = make_parser()
    args = parser.parse_args(argv)
    check_args(parser, args)
    return args


def claim_out_folder(out: Path, study_name: str) -> None:
    """One study per ``--out``: a second study would delete the first's ``trials/N`` and overwrite its outputs.

    :raises SystemExit: when ``out/study.json`` names another study
    """
    summary = out / "study.json"
    owner = json.loads(summary.read_text()).get("study_name") if summary.is_file() else None
    if owner is not None and owner != study_name:
        raise SystemExit(f"tune_rewards: error: --out {out} holds the outputs of study {owner!r}; "
                         f"give study {study_name!r} its own --out")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    """``python -m sb3_quadq.experiments.tune_rewards``: run ``--n-trials`` trials of the study, then write the outputs."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    claim_out_folder(Path(args.out), args.study_name)
    print(f"Storage {mask_url(args.storage)}, study {args.study_name!r}, weights "
          + ", ".join(f"{name} in [{low:g}, {high:g}]" for name, (low, high) in args.ranges.items()), flush=True)  # fmt: skip
    try:
        storage = make_storage(args.storage)
        study = open_study(args, storage)
    except SystemExit:
        raise
    except Exception as error:  # a database error may quote the URL
        raise SystemExit(f"tune_rewards: error: cannot open --storage {mask_url(args.storage)}: "
                         f"{scrub(str(error), args.storage)}") from None  # fmt: skip
    interrupted = False
    runner = TrialRunner(args, args.base, args.ranges)
    try:
        if args.n_trials:
            study.optimize(runner, n_trials=args.n_trials, catch=(TrialFailed,))
    except KeyboardInterrupt:
        # Optuna has recorded the running trial as FAIL: the storage is consistent and the same command continues.
        interrupted = True
        print("Interrupted: the running trial is recorded as FAIL; repeat the command to continue the study.", flush=True)
    write_outputs(study, args, args.base)
    if interrupted:
        raise SystemExit(130)
    mine = [trial for trial in study.trials if trial.number in runner.numbers]
    if args.n_trials and mine and not any(trial.state in (TrialState.COMPLETE, TrialState.PRUNED) for trial in mine):
        errors = sorted({str(trial.user_attrs.get("error", trial.state.name)) for trial in mine})
        raise SystemExit(f"tune_rewards: error: none of this command's {len(mine)} trials completed: {'; '.join(errors)}")


if __name__ == "__main__":
    main()

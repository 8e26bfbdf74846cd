"""
QuadQ in the RL Zoo: the algorithm, its Optuna sampler and converter, and the zoo's training entry point.

``rl_zoo3.train.train()`` is used as it is; this module registers ``quadq`` in ``rl_zoo3``'s tables, points
``--conf-file`` at ``zoo_configs/<algo>.yml`` when none is given, defaults to one torch thread per process and to a
progress bar on a terminal, lists its own flags in ``--help`` after rl-zoo3's, and plugs in an ``ExperimentManager``
subclass that

- adds the checkpoint evaluation (``--n-checkpoints``, default 12; ``--checkpoint-episodes``, default 100) and writes
  the paper's figures at the end of the run;
- ends with one line saying what the run reached and where its files are;
- resumes a killed run from its last checkpoint, replay buffer included, to the same total budget (``--resume``);
- loads ``--trial-id 0`` (which the zoo skips) and rejects hyperparameters the algorithm does not take;
- records, on our envs, ``is_success``, ``crashed``, ``termination_reason`` and the driving metrics of every training
  episode in the monitor files (:data:`MONITOR_KEYS`; rl-zoo3's ``plot_train -y success`` reads ``is_success``),
  unless the config's ``monitor_kwargs`` names its own ``info_keywords``.
"""

import argparse
import ctypes
import functools
import inspect
import io
import json
import os
import re
import shutil
import signal
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import optuna
import pandas as pd
import rl_zoo3.train
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import ALGOS
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.monitor import load_results
from stable_baselines3.common.utils import set_random_seed

import sb3_quadq  # noqa: F401  (registers the environments)
from sb3_quadq import plots, provenance
from sb3_quadq.envs.metrics import METRIC_KEYS
from sb3_quadq.evaluation import CheckpointEvalCallback, link_zoo_models
from sb3_quadq.quadq import QuadQ
from sb3_quadq.run_folder import CHECKPOINT_DIR, EVALUATIONS_FILE, METRICS_FILE, RunFolder, checkpoint_summary, read_csv_rows

CONFIG_DIR_NAME = "zoo_configs"
#: Set by :func:`sb3_quadq.experiments.processes.run_training`: the pid of the tool that waits for this training.
PARENT_PID_VARIABLE = "SB3_QUADQ_PARENT_PID"
# Keys the zoo consumes after ``_preprocess_hyperparams`` (turned into ``action_noise``).
LATE_ZOO_KEYS = {"noise_type", "noise_std"}
NET_ARCHS = {"small": [64, 64], "medium": [256, 256], "big": [400, 300]}
DEFAULT_CHECKPOINTS = 12
#: The end-of-episode ``info`` keys of our envs that the training monitor files record (``Monitor(info_keywords=...)``).
MONITOR_KEYS = ("is_success", "crashed", "commanded", "termination_reason", *METRIC_KEYS)


def config_dir() -> Path:
    """The folder of the committed zoo configs: the source tree's, else the copy installed with the package."""
    source_tree = Path(__file__).resolve().parents[1] / CONFIG_DIR_NAME
    if source_tree.is_dir():
        return source_tree
    return Path(sys.prefix) / "share" / "sb3-quadq" / CONFIG_DIR_NAME


def default_config_file(algo: str) -> Path:
    """``zoo_configs/<algo>.yml``."""
    return config_dir() / f"{algo}.yml"


#: Final exploration std as a fraction of the initial one (1.0: constant noise, the default).
EXPLORATION_FINAL_RATIOS = [1.0, 0.5, 0.1]
#: λ_T of the temporal smoothness term on μ (0: the paper's loss, the default).
MU_SMOOTHNESS_COEFS = [0.0, 0.1, 1.0]


def sample_quadq_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for QuadQ hyperparameters (``train.py -optimize``); reward weights are tuned elsewhere.

    Besides the paper's hyperparameters it samples the sample-efficiency options: ``n_steps`` (1, 3, 5),
    ``gradient_steps`` (1, 2, 4), ``twin_value`` (policy kwarg) and the exploration decay: ``exploration_final_ratio``
    (σ_final / σ_0 among :data:`EXPLORATION_FINAL_RATIOS`, 1.0 = constant noise) and, for a decay only,
    ``exploration_fraction`` (0.1 to 1); and the comfort option ``mu_smoothness_coef`` (:data:`MU_SMOOTHNESS_COEFS`).
    """
    one_minus_gamma = trial.suggest_float("one_minus_gamma", 0.005, 0.1, log=True)
    learning_rate = trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True)
    batch_size_pow = trial.suggest_int("batch_size_pow", 5, 8)
    buffer_size = trial.suggest_categorical("buffer_size", [2_000, 10_000, 100_000, 1_000_000])
    target_update = trial.suggest_categorical("target_update", ["hard_100", "hard_1000", "polyak_0.005", "polyak_0.02"])
    pretrain_steps = trial.suggest_categorical("pretrain_steps", [0, 500, 1_000, 5_000])
    exploration_noise_std = trial.suggest_float("exploration_noise_std", 0.05, 0.5, log=True)
    loss = trial.suggest_categorical("loss", ["mse", "huber"])
    net_arch = trial.suggest_categorical("net_arch", list(NET_ARCHS))
    sampled = {
        "one_minus_gamma": one_minus_gamma,
        "learning_rate": learning_rate,
        "batch_size_pow": batch_size_pow,
        "buffer_size": buffer_size,
        "target_update": target_update,
        "pretrain_steps": pretrain_steps,
        "exploration_noise_std": exploration_noise_std,
        "loss": loss,
        "net_arch": net_arch,
        "n_steps": trial.suggest_categorical("n_steps", [1, 3, 5]),
        "gradient_steps": trial.suggest_categorical("gradient_steps", [1, 2, 4]),
        "twin_value": trial.suggest_categorical("twin_value", [False, True]),
        "exploration_final_ratio": trial.suggest_categorical("exploration_final_ratio", EXPLORATION_FINAL_RATIOS),
    }
    if sampled["exploration_final_ratio"] < 1.0:
        sampled["exploration_fraction"] = trial.suggest_float("exploration_fraction", 0.1, 1.0)
    sampled["mu_smoothness_coef"] = trial.suggest_categorical("mu_smoothness_coef", MU_SMOOTHNESS_COEFS)
    trial.set_user_attr("gamma", 1 - one_minus_gamma)
    trial.set_user_attr("batch_size", 2**batch_size_pow)
    return convert_quadq_params(sampled)


def convert_quadq_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Sampled values (as stored in the Optuna study) to QuadQ keyword arguments.

    ``twin_value`` goes into ``policy_kwargs``; ``exploration_final_ratio`` < 1 becomes ``exploration_noise_final_std``
    = ratio · ``exploration_noise_std`` with its ``exploration_fraction``. The options a study of an earlier sampler
    did not sample are left out (their defaults: one V head, constant noise).
    """
    params = dict(sampled_params)
    hyperparams = {"gamma": 1 - params.pop("one_minus_gamma"), "batch_size": 2 ** params.pop("batch_size_pow")}
    kind, value = params.pop("target_update").split("_")
    if kind == "hard":
        hyperparams.update(tau=1.0, target_update_interval=int(value))
    else:
        hyperparams.update(tau=float(value), target_update_interval=1)
    hyperparams["policy_kwargs"] = {"net_arch": NET_ARCHS[params.pop("net_arch")]}
    if "twin_value" in params:
        hyperparams["policy_kwargs"]["twin_value"] = params.pop("twin_value")
    ratio, fraction = params.pop("exploration_final_ratio", 1.0), params.pop("exploration_fraction", None)
    if ratio < 1.0:
        hyperparams.update(exploration_noise_final_std=ratio * params["exploration_noise_std"], exploration_fraction=fraction)
    hyperparams.update(params)
    return hyperparams


def register() -> None:
    """Add QuadQ to the RL Zoo's algorithm, sampler and converter tables (idempotent)."""
    ALGOS["quadq"] = QuadQ
    HYPERPARAMS_SAMPLER["quadq"] = sample_quadq_params
    HYPERPARAMS_CONVERTER["quadq"] = convert_quadq_params


@dataclass
class TrainOptions:
    """The flags ``train.py`` adds to rl-zoo3's.

    :param n_checkpoints: checkpoints evenly spaced over the run (``None``: the default, see
        ``QuadQExperimentManager._choose_evaluation``)
    :param checkpoint_episodes: test episodes per checkpoint
    :param checkpoint_envs: test envs stepped side by side
    :param checkpoint_workers: processes the test episodes are shared between
    :param resume: run folder to resume from its last checkpoint
    :param no_progress: no progress bar, even on a terminal
    :param eval_freq_given: whether ``--eval-freq`` was on the command line
    :param seed_given: whether ``--seed`` was on the command line (a resume without it takes the run's seed)
    """

    n_checkpoints: int | None = None
    checkpoint_episodes: int = 100
    checkpoint_envs: int = 10
    resume: str | None = None
    checkpoint_workers: int = 2
    no_progress: bool = False
    eval_freq_given: bool = False
    seed_given: bool = False


def is_our_env(env_id: str) -> bool:
    """Whether the env is one of sb3_quadq's (there the checkpoint evaluation is the paper's protocol)."""
    return str(gym.spec(env_id).entry_point).startswith("sb3_quadq")


def monitor_kwargs_for(env_id: str, monitor_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The training envs' ``Monitor`` arguments: the config's ``monitor_kwargs``, plus ``info_keywords`` =
    :data:`MONITOR_KEYS` on our envs where the config names none (rl-zoo3 itself records ``is_success`` only for
    robotics envs and ``parking-v0``; every episode of ours ends with these keys in ``info``).

    :param env_id: the training env
    :param monitor_kwargs: the config's ``monitor_kwargs`` (``{}`` when it has none)
    """
    if is_our_env(env_id) and "info_keywords" not in monitor_kwargs:
        return {**monitor_kwargs, "info_keywords": MONITOR_KEYS}
    return monitor_kwargs


LIVE_MONITOR = re.compile(r"^(\d+)\.monitor\.csv$")
ARCHIVED_MONITOR = re.compile(r"^(\d+)\.(?:from_(\d+)_)?until_(\d+)\.monitor\.csv$")


def archive_monitor_files(run_dir: Path, state: dict[str, Any]) -> None:
    """Before resuming from the checkpoint at T: keep each env's training episodes up to T.

    The live ``<rank>.monitor.csv`` began at the previous resumption point T0 (0, or the end of the latest archive);
    its episodes that ended by T move to ``<rank>.from_<T0>_until_<T>.monitor.csv`` (a name ``load_results`` still
    reads), followed by the episode that the checkpoint cut short, as a row with ``cut`` = 1 (its return and length
    up to T, from the checkpoint's state). So however often a run is killed and resumed, its monitor files cover
    every training step exactly once.

    :param run_dir: the run folder
    :param state: the checkpoint state resumed from (``read_state``)
    """
    timesteps, n_envs = int(state["timesteps"]), int(state.get("n_envs", 1))
    in_progress = state.get("episodes_in_progress") or []
    for path in sorted(run_dir.glob("*.monitor.csv")):
        live = LIVE_MONITOR.match(path.name)
        if live is None:
            continue
        rank = int(live.group(1))
        archived = (ARCHIVED_MONITOR.match(p.name) for p in run_dir.glob(f"{rank}.*until_*.monitor.csv"))
        start = max((int(m.group(3)) for m in archived if m is not None), default=0)
        if start >= timesteps:  # resumed from this checkpoint before: nothing in this file is before it
            path.unlink()
            continue
        header, *lines = path.read_text().splitlines()
        rows = pd.read_csv(io.StringIO("\n".join(lines))) if lines else pd.DataFrame(columns=["r", "l", "t"])
        rows = rows.dropna(subset=["l"])  # a line cut short by a kill
        steps = (timesteps - start) // n_envs
        rows = rows[rows["l"].cumsum() <= steps].assign(cut=0)
        cut = in_progress[rank] if rank < len(in_progress) else None
        if cut and cut["l"] > 0 and int(rows["l"].sum()) + cut["l"] == steps:
            t = cut["time"] - json.loads(header.lstrip("#"))["t_start"]
            cut_row = {"r": cut["r"], "l": cut["l"], "t": t, "cut": 1}
            # In the steps it ran the cut episode neither succeeded nor crashed (either would have ended it); left
            # empty, is_success would make a gap in every rolling mean of rl-zoo3's plot_train -y success.
            cut_row.update({key: False for key in ("is_success", "crashed") if key in rows})
            rows = pd.concat([rows, pd.DataFrame([cut_row])], ignore_index=True)
        target = run_dir / f"{rank}.from_{start}_until_{timesteps}.monitor.csv"
        tmp = target.with_suffix(".tmp")
        with open(tmp, "w") as file:
            file.write(header + "\n")
            rows.to_csv(file, index=False)
        os.replace(tmp, target)
        path.unlink()


DAMAGED = ("; checkpoint files are written before the state that names them, so it was damaged after the run: "
           "restore it, or start the run again in a new folder")


def check_checkpoint_files(run_dir: Path, state: dict[str, Any]) -> None:
    """The files a resume needs are there and readable; else a ``ValueError`` with the path and the cause."""
    checkpoints = run_dir / CHECKPOINT_DIR
    model = checkpoints / state["model"]
    try:
        with zipfile.ZipFile(model) as archive:
            damaged = archive.testzip()
    except (OSError, zipfile.BadZipFile) as error:
        raise ValueError(f"--resume: the checkpoint model {model} cannot be read ({error}){DAMAGED}") from error
    if damaged is not None:
        raise ValueError(f"--resume: the checkpoint model {model} is damaged (member {damaged}){DAMAGED}")
    for name in (state.get("replay_buffer"), state.get("vecnormalize")):
        if name and not (checkpoints / name).is_file():
            raise ValueError(f"--resume: {checkpoints / name} is missing{DAMAGED}")
    metrics = run_dir / METRICS_FILE
    found = {int(row["checkpoint"]) for row in read_csv_rows(metrics)}
    missing = sorted(set(range(1, int(state["completed"]) + 1)) - found)
    if missing:
        raise ValueError(f"--resume: {metrics} has no test episodes of checkpoint(s) {missing}{DAMAGED}")


class ResumedModel:
    """A model as the zoo's ``ExperimentManager.learn`` sees it on a resume; all but ``learn`` is the model's.

    A view rather than ``model.learn`` replaced: an instance attribute would be pickled by every ``model.save``.

    :param model: the model loaded from the checkpoint
    """

    def __init__(self, model: BaseAlgorithm) -> None:
        self.model = model

    def __getattr__(self, name: str) -> Any:
        return getattr(self.model, name)

    def learn(self, total_timesteps: int, **kwargs: Any) -> BaseAlgorithm:
        """The remaining steps, numbered on from the checkpoint's, so the checkpoints and the budget are the run's."""
        if total_timesteps == 0:  # learn(0) would still reset the env and open an empty progress_from_<T>.csv
            return self.model
        return self.model.learn(total_timesteps, reset_num_timesteps=False, **kwargs)


class QuadQExperimentManager(ExperimentManager):
    """
    The RL Zoo's ``ExperimentManager`` with the checkpoint evaluation, resumption, ``--trial-id 0`` honoured and
    unknown hyperparameters rejected.

    :param options: the flags ``train.py`` adds
    """

    def __init__(self, *args: Any, options: TrainOptions | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.options = options or TrainOptions()
        self.learn_seconds = 0.0
        self.figures: list[Path] = []
        self.resume_state: dict[str, Any] | None = None
        if self.options.resume is not None:
            self._prepare_resume(Path(self.options.resume))

    def _prepare_resume(self, run_dir: Path) -> None:
        run = RunFolder(run_dir)
        state = run.state
        if state is None:
            raise ValueError(f"--resume {run_dir}: no completed checkpoint there ({run_dir / CHECKPOINT_DIR / 'state.json'})")
        self.recorded_args = run.args
        if self.recorded_args:
            for key, mine in (("algo", self.algo), ("env", self.env_name.gym_id)):
                if self.recorded_args.get(key) != mine:
                    raise ValueError(f"--resume {run_dir} was a run of {key}={self.recorded_args.get(key)!r}, not {mine!r}")
        check_checkpoint_files(run_dir, state)
        self.resume_state = state
        self.save_path = str(run_dir)
        self.params_path = f"{self.save_path}/{self.env_name}"
        self.trained_agent = str(run_dir / CHECKPOINT_DIR / state["model"])
        self.continue_training = True
        if state.get("vecnormalize"):
            # Where the zoo looks for the statistics of a pretrained agent: <agent folder>/<env>/vecnormalize.pkl.
            target = run_dir / CHECKPOINT_DIR / str(self.env_name) / "vecnormalize.pkl"
            target.parent.mkdir(exist_ok=True)
            shutil.copyfile(run_dir / CHECKPOINT_DIR / state["vecnormalize"], target)
        archive_monitor_files(run_dir, state)
        link_zoo_models(run_dir)  # a run killed between a checkpoint's state and its zoo names gets them here
        print(f"Resuming {run_dir} from checkpoint {state['completed']} ({state['timesteps']} of "
              f"{state['total_timesteps']} steps)")  # fmt: skip

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        # The zoo tests ``if self.trial_id:``, so trial 0 would be silently ignored: load the trial here instead.
        trial_id, self.trial_id = self.trial_id, None
        try:
            hyperparams, saved_hyperparams = super().read_hyperparameters()
        finally:
            self.trial_id = trial_id
        if trial_id is not None:
            if not (self.storage and self.study_name):
                raise ValueError("--trial-id needs --storage and --study-name")
            print(f"Loading trial {trial_id} of study {self.study_name!r}...")
            study_params = self.load_trial(self.storage, self.study_name, trial_id)
            overridden = set(self.custom_hyperparams or {})  # -params still wins over the study
            hyperparams.update({key: value for key, value in study_params.items() if key not in overridden})
            saved_hyperparams = dict(sorted(hyperparams.items()))
        if self.resume_state is not None:
            self._check_same_settings(saved_hyperparams)
        return hyperparams, saved_hyperparams

    def _check_same_settings(self, saved_hyperparams: dict[str, Any]) -> None:
        """A resume goes on with the run's own hyperparameters, seed and budget; a command that changes any is refused.

        Otherwise the rest of the run would train with other settings and ``config.yml`` / ``args.yml`` would be
        overwritten with them, describing a run that never happened.
        """
        params_dir = Path(self.save_path) / self.env_name.gym_id
        differences = RunFolder(self.save_path).changed_hyperparams(self.env_name.gym_id, saved_hyperparams)
        args = self.recorded_args
        if "seed" in args and args["seed"] != self.seed:
            if self.options.seed_given:
                differences.append(f"--seed {args['seed']} -> {self.seed}")
            else:  # the zoo drew a random seed for this command: take the run's
                self.seed = self.args.seed = int(args["seed"])
                set_random_seed(self.seed)
        if self.args.n_timesteps > 0 and self.args.n_timesteps != self.resume_state["total_timesteps"]:
            differences.append(f"-n {self.resume_state['total_timesteps']} -> {self.args.n_timesteps}")
        if differences:
            command = params_dir / "command.txt"
            raise ValueError(
                f"--resume {self.save_path}: this command changes the run's settings ({'; '.join(differences)}). "
                f"Resume with the run's own settings (its command is in {command}), or start a new run."
            )

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]):  # type: ignore[override]
        hyperparams, env_wrapper, callbacks, vec_env_wrapper = super()._preprocess_hyperparams(hyperparams)
        self._check_hyperparameter_names(hyperparams)
        self.monitor_kwargs = monitor_kwargs_for(self.env_name.gym_id, self.monitor_kwargs)
        if self.resume_state is not None:
            self.total_timesteps = self.resume_state["total_timesteps"]
            self.n_timesteps = self.total_timesteps - self.resume_state["timesteps"]
        else:
            self.total_timesteps = self.n_timesteps
        self._choose_evaluation(vec_env_wrapper is not None)
        return hyperparams, env_wrapper, callbacks, vec_env_wrapper

    def _choose_evaluation(self, has_vec_env_wrapper: bool) -> None:
        """The checkpoint evaluation or the zoo's ``EvalCallback``, once the config (budget, wrappers) is known.

        Without ``--n-checkpoints``: 12 checkpoints (fewer when the budget is smaller), except where the zoo's own
        evaluation is asked for (``--eval-freq N`` on an env that is not ours, as in rl-zoo3) or the test envs could
        not reproduce the training env (``frame_stack``, ``vec_env_wrapper``: they wrap the VecEnv, the test envs are
        single gym envs). ``--eval-freq N`` on our envs is an error: there the checkpoints are the paper's protocol.
        """
        options = self.options
        if self.optimize_hyperparameters:
            options.n_checkpoints = 0 if options.n_checkpoints is None else options.n_checkpoints
            return
        unsupported = [name for name, used in (("frame_stack", self.frame_stack is not None),
                                               ("vec_env_wrapper", has_vec_env_wrapper)) if used]  # fmt: skip
        zoo_eval = options.eval_freq_given and self.eval_freq > 0
        if options.n_checkpoints is None:
            if unsupported:
                print(f"No checkpoint evaluation: its test envs cannot reproduce the config's {' and '.join(unsupported)}")
                options.n_checkpoints = 0
            elif zoo_eval and not is_our_env(self.env_name.gym_id):
                print(f"--eval-freq {self.eval_freq}: rl-zoo3's EvalCallback evaluates this run, not the checkpoint "
                      "evaluation (pass --n-checkpoints N for that instead)")  # fmt: skip
                options.n_checkpoints = 0
            else:
                # A budget too small for 12 evenly spaced checkpoints gets one per step rather than an error.
                options.n_checkpoints = min(DEFAULT_CHECKPOINTS, self.total_timesteps // max(1, self.n_envs))
        elif options.n_checkpoints > 0 and unsupported:
            raise ValueError(f"--n-checkpoints: the checkpoint evaluation's test envs cannot reproduce the config's "
                             f"{' and '.join(unsupported)}; pass --n-checkpoints 0 (rl-zoo3's EvalCallback)")  # fmt: skip
        if options.n_checkpoints > 0:
            if zoo_eval:
                raise ValueError(
                    "--eval-freq and the checkpoint evaluation both write evaluations.npz: "
                    "pass --n-checkpoints 0 to use the RL Zoo's EvalCallback instead"
                )
            self.eval_freq = -1

    def create_callbacks(self) -> None:
        super().create_callbacks()
        if self.options.n_checkpoints and not self.optimize_hyperparameters:
            self.callbacks.append(
                CheckpointEvalCallback(
                    self._make_eval_env,
                    self.save_path,
                    n_checkpoints=self.options.n_checkpoints,
                    n_eval_episodes=self.options.checkpoint_episodes,
                    total_timesteps=self.total_timesteps,
                    n_eval_envs=self.options.checkpoint_envs,
                    n_eval_workers=self.options.checkpoint_workers,
                    verbose=self.verbose,
                )
            )

    def _make_eval_env(self) -> gym.Env:
        env = gym.make(self.env_name.gym_id, **(self.eval_env_kwargs or {}))
        return self.env_wrapper(env) if self.env_wrapper is not None else env

    def _load_pretrained_agent(self, hyperparams: dict[str, Any], env):  # type: ignore[override]
        model = super()._load_pretrained_agent(hyperparams, env)
        if self.resume_state is not None and self.resume_state.get("replay_buffer"):
            print("Loading the checkpoint's replay buffer")
            path = Path(self.save_path) / CHECKPOINT_DIR / self.resume_state["replay_buffer"]
            try:
                model.load_replay_buffer(path)
            except Exception as error:  # a truncated pickle: EOFError, UnpicklingError, ValueError, ...
                raise ValueError(f"--resume: the checkpoint's replay buffer {path} cannot be read "
                                 f"({type(error).__name__}: {error}){DAMAGED}") from error  # fmt: skip
        return model

    def learn(self, model) -> None:  # type: ignore[override]
        if not self.optimize_hyperparameters:
            provenance.record_attempt(self.save_path)  # each attempt's commit and machine, in the run folder
        start = time.perf_counter()
        if self.resume_state is None:
            super().learn(model)
        else:
            self._learn_resumed(model)
        self.learn_seconds = time.perf_counter() - start
        if self.options.n_checkpoints and not self.optimize_hyperparameters:
            self.figures = plots.write_figures(self.save_path, self.env_name.gym_id)

    def save_trained_model(self, model: BaseAlgorithm) -> None:
        super().save_trained_model(model)
        print(self.summary(model))

    def summary(self, model: BaseAlgorithm) -> str:
        """The run's last line: the steps reached, its last test result, its folder and figures."""
        total = self.total_timesteps
        steps = f"{model.num_timesteps} steps" if model.num_timesteps >= total else f"{model.num_timesteps} of {total} steps"
        if self.resume_state is not None:
            steps += f" (resumed at {self.resume_state['timesteps']})"
        head = "Done" if model.num_timesteps >= total else "Stopped"
        figures = f" (figures {', '.join(path.name for path in self.figures)})" if self.figures else ""
        return f"{head}: {steps} in {self.learn_seconds:.0f} s; {self._last_test()}; run folder {self.save_path}{figures}"

    def _last_test(self) -> str:
        run = RunFolder(self.save_path)
        state = run.state
        if state is not None:
            episodes = run.checkpoints()[int(state["completed"])]
            returns, result = episodes["return"].astype(float), checkpoint_summary(episodes)
            text = (f"last checkpoint ({state['completed']}/{state['n_checkpoints']}, {state['timesteps']} steps): mean "
                    f"test return {returns.mean():.1f} ± {returns.std(ddof=0):.1f} over {len(returns)} episodes")  # fmt: skip
            if not np.isnan(result["success_rate"]):  # envs without is_success (Pendulum) have none
                text += f", success {result['success_rate']:.0%}, collisions {result['collision_rate']:.0%}"
            return text
        evaluations = Path(self.save_path) / EVALUATIONS_FILE
        if evaluations.is_file():  # rl-zoo3's EvalCallback
            with np.load(evaluations) as data:
                if len(data["timesteps"]):
                    returns = data["results"][-1]
                    return (f"last evaluation (rl-zoo3's EvalCallback, {int(data['timesteps'][-1])} steps): mean return "
                            f"{returns.mean():.1f} ± {returns.std():.1f} over {len(returns)} episodes")  # fmt: skip
        try:
            monitor = load_results(self.save_path)
        except Exception:  # no monitor file
            monitor = pd.DataFrame()
        text = "no test evaluation (--n-checkpoints N or --eval-freq N gives one)"
        if len(monitor):
            last = monitor["r"].tail(100)
            episodes = f"{len(last)} training episode{'s' if len(last) > 1 else ''}"
            text += f"; mean return of the last {episodes} (exploring): {last.mean():.1f} ± {last.std(ddof=0):.1f}"
        return text

    def _learn_resumed(self, model: BaseAlgorithm) -> None:
        # The zoo's own learn(), handed a model whose learn() goes on counting steps.
        callbacks = self.callbacks
        if self.n_timesteps == 0:
            # Killed after its last checkpoint: nothing is trained, so no callback starts and the zoo must not end one.
            self.callbacks = []
        try:
            super().learn(ResumedModel(model))  # type: ignore[arg-type]
        finally:
            self.callbacks = callbacks

    def _check_hyperparameter_names(self, hyperparams: dict[str, Any]) -> None:
        algo_class = ALGOS[self.algo]
        allowed = set(inspect.signature(algo_class.__init__).parameters) - {"self", "env", "_init_setup_model"}
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in inspect.signature(algo_class.__init__).parameters.values()):
            return
        unknown = sorted(set(hyperparams) - allowed - LATE_ZOO_KEYS)
        if unknown:
            raise ValueError(
                f"Unknown hyperparameter(s) {unknown} for {algo_class.__name__} on {self.env_name.gym_id} "
                f"(config: {self.config or 'rl_zoo3 default'}). Allowed: {sorted(allowed)}, plus the zoo's own keys "
                "n_timesteps, n_envs, env_kwargs, normalize, env_wrapper, vec_env_wrapper, frame_stack, callback, "
                "noise_type, noise_std, policy_kwargs."
            )


def _option_given(argv: list[str], *names: str) -> bool:
    return any(arg == name or arg.startswith(name + "=") for arg in argv for name in names)


def prepare_argv(argv: list[str], progress_bar: bool = False) -> list[str]:
    """Add our defaults to a ``train.py`` command line: the committed config of the algorithm and one torch thread.

    :param argv: the command line without our own flags
    :param progress_bar: add rl-zoo3's ``--progress`` (``main``: when stdout is a terminal and no ``--no-progress``)
    """
    argv = list(argv)
    if not _option_given(argv, "--num-threads"):
        argv += ["--num-threads", "1"]
    if progress_bar and not _option_given(argv, "-P", "--progress"):
        argv += ["--progress"]
    if not _option_given(argv, "-conf", "--conf-file"):
        algo = "ppo"  # the zoo's default
        for i, arg in enumerate(argv):
            if arg == "--algo" and i + 1 < len(argv):
                algo = argv[i + 1]
            elif arg.startswith("--algo="):
                algo = arg.split("=", 1)[1]
        config = default_config_file(algo)
        if config.is_file():
            argv += ["--conf-file", str(config)]
    return argv


def train_options_parser() -> argparse.ArgumentParser:
    """The parser of the flags ``train.py`` adds to rl-zoo3's (``--help`` prints them after rl-zoo3's)."""
    parser = argparse.ArgumentParser(add_help=False, usage=argparse.SUPPRESS)
    group = parser.add_argument_group("sb3-quadq options", "train.py takes these besides rl-zoo3's options above")
    group.add_argument("--n-checkpoints", type=int, default=None, metavar="N",
                       help=f"checkpoints evenly spaced over the run, each tested on fixed scenarios (default "
                            f"{DEFAULT_CHECKPOINTS}, fewer for a smaller budget; 0: off, rl-zoo3's --eval-freq "
                            "evaluation instead; off by default where --eval-freq N is given for an env that is not "
                            "sb3-quadq's, or the config has frame_stack / vec_env_wrapper)")  # fmt: skip
    group.add_argument("--checkpoint-episodes", type=int, default=100, metavar="N",
                       help="test episodes per checkpoint (default 100)")
    group.add_argument("--checkpoint-envs", type=int, default=10, metavar="N",
                       help="test envs stepped side by side (default 10)")
    group.add_argument("--checkpoint-workers", type=int, default=2, metavar="N",
                       help="processes the test episodes are shared between, each with its share of the envs "
                            "(default 2; forked on Linux, 1 elsewhere)")
    group.add_argument("--resume", type=str, default=None, metavar="RUN_DIR",
                       help="resume the run in RUN_DIR from its last checkpoint (repeat the run's command and add this)")
    group.add_argument("--no-progress", action="store_true",
                       help="no progress bar (default: one when stdout is a terminal; -P/--progress: always)")
    return parser


def _help_requested(argv: list[str]) -> bool:
    # rl-zoo3's parser also takes an unambiguous prefix of --help (--he, --hel).
    return any(arg == "-h" or (len(arg) > 3 and "--help".startswith(arg)) for arg in argv)


def parse_train_options(argv: list[str]) -> tuple[TrainOptions, list[str]]:
    """Take our flags off a ``train.py`` command line; the rest goes to rl-zoo3."""
    ours, rest = train_options_parser().parse_known_args(argv)
    bounds = (("--n-checkpoints", ours.n_checkpoints, 0), ("--checkpoint-episodes", ours.checkpoint_episodes, 1),
              ("--checkpoint-envs", ours.checkpoint_envs, 1),
              ("--checkpoint-workers", ours.checkpoint_workers, 1))  # fmt: skip
    for flag, value, low in bounds:
        if value is not None and value < low:
            raise SystemExit(f"train.py: error: {flag} must be >= {low}, got {value}")
    budget = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    budget.add_argument("-n", "--n-timesteps", type=int, default=None)
    n_timesteps = budget.parse_known_args(rest)[0].n_timesteps
    if n_timesteps is not None and n_timesteps < 1:  # rl-zoo3 would take any value <= 0 for "the config's budget"
        raise SystemExit(f"train.py: error: -n/--n-timesteps must be >= 1 (leave it out for the config's), got {n_timesteps}")
    if ours.resume is not None and not Path(ours.resume).is_dir():
        raise SystemExit(f"train.py: error: --resume {ours.resume!r} is not a folder")
    options = TrainOptions(ours.n_checkpoints, ours.checkpoint_episodes, ours.checkpoint_envs, ours.resume,
                           no_progress=ours.no_progress, eval_freq_given=_option_given(rest, "--eval-freq"),
                           seed_given=_option_given(rest, "--seed"), checkpoint_workers=ours.checkpoint_workers)  # fmt: skip
    return options, rest


def die_with_parent() -> None:
    """A training started by a tool (``PARENT_PID_VARIABLE`` set) gets SIGTERM when the tool's starting thread dies
    (Linux), and exits at once if the tool died before this call: no orphan writes on into a run folder."""
    parent = os.environ.get(PARENT_PID_VARIABLE)
    if parent is None or not sys.platform.startswith("linux"):
        return
    ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != int(parent):
        raise SystemExit("train.py: the tool that started this training is gone")


def main(argv: list[str] | None = None) -> None:
    """``train.py``: the RL Zoo's ``train()`` with QuadQ and our envs registered."""
    die_with_parent()
    register()
    argv = sys.argv[1:] if argv is None else argv
    help_requested = _help_requested(argv)
    options, argv = parse_train_options(argv)
    argv = prepare_argv(argv, progress_bar=not options.no_progress and sys.stdout.isatty())
    # The zoo's train() builds its manager by this name.
    rl_zoo3.train.ExperimentManager = functools.partial(QuadQExperimentManager, options=options)
    old_argv, sys.argv = sys.argv, [sys.argv[0], *argv]
    try:
        rl_zoo3.train.train()
    except SystemExit as stop:
        # rl-zoo3's parser printed its help and exits: our flags (parsed before it) follow.
        if help_requested and not stop.code:
            print("\n" + train_options_parser().format_help(), end="")
        raise
    finally:
        sys.argv = old_argv


if __name__ == "__main__":
    main()

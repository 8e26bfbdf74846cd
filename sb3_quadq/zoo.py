"""
QuadQ in the RL Zoo: the algorithm, its Optuna sampler and converter, and the zoo's training entry point.

``rl_zoo3.train.train()`` is used as it is; this module registers ``quadq`` in ``rl_zoo3``'s tables, points
``--conf-file`` at ``zoo_configs/<algo>.yml`` when none is given, defaults to one torch thread per process, and plugs
in an ``ExperimentManager`` subclass that loads ``--trial-id 0`` (which the zoo skips) and rejects hyperparameters the
algorithm does not take with a message that names them.
"""

import inspect
import sys
from pathlib import Path
from typing import Any

import optuna
import rl_zoo3.train
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import ALGOS

import sb3_quadq  # noqa: F401  (registers the environments)
from sb3_quadq.quadq import QuadQ

CONFIG_DIR_NAME = "zoo_configs"
# Keys the zoo consumes after ``_preprocess_hyperparams`` (turned into ``action_noise``).
LATE_ZOO_KEYS = {"noise_type", "noise_std"}
NET_ARCHS = {"small": [64, 64], "medium": [256, 256], "big": [400, 300]}


def config_dir() -> Path:
    """The folder of the committed zoo configs: the source tree's, else the copy installed with the package."""
    source_tree = Path(__file__).resolve().parents[1] / CONFIG_DIR_NAME
    if source_tree.is_dir():
        return source_tree
    return Path(sys.prefix) / "share" / "sb3-quadq" / CONFIG_DIR_NAME


def default_config_file(algo: str) -> Path:
    """``zoo_configs/<algo>.yml``."""
    return config_dir() / f"{algo}.yml"


def sample_quadq_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler for QuadQ hyperparameters (``train.py -optimize``); reward weights are tuned elsewhere."""
    one_minus_gamma = trial.suggest_float("one_minus_gamma", 0.005, 0.1, log=True)
    learning_rate = trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True)
    batch_size_pow = trial.suggest_int("batch_size_pow", 5, 8)
    buffer_size = trial.suggest_categorical("buffer_size", [2_000, 10_000, 100_000, 1_000_000])
    target_update = trial.suggest_categorical("target_update", ["hard_100", "hard_1000", "polyak_0.005", "polyak_0.02"])
    pretrain_steps = trial.suggest_categorical("pretrain_steps", [0, 500, 1_000, 5_000])
    exploration_noise_std = trial.suggest_float("exploration_noise_std", 0.05, 0.5, log=True)
    loss = trial.suggest_categorical("loss", ["mse", "huber"])
    net_arch = trial.suggest_categorical("net_arch", list(NET_ARCHS))
    trial.set_user_attr("gamma", 1 - one_minus_gamma)
    trial.set_user_attr("batch_size", 2**batch_size_pow)
    return convert_quadq_params(
        {
            "one_minus_gamma": one_minus_gamma,
            "learning_rate": learning_rate,
            "batch_size_pow": batch_size_pow,
            "buffer_size": buffer_size,
            "target_update": target_update,
            "pretrain_steps": pretrain_steps,
            "exploration_noise_std": exploration_noise_std,
            "loss": loss,
            "net_arch": net_arch,
        }
    )


def convert_quadq_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Sampled values (as stored in the Optuna study) to QuadQ keyword arguments."""
    params = dict(sampled_params)
    hyperparams = {"gamma": 1 - params.pop("one_minus_gamma"), "batch_size": 2 ** params.pop("batch_size_pow")}
    kind, value = params.pop("target_update").split("_")
    if kind == "hard":
        hyperparams.update(tau=1.0, target_update_interval=int(value))
    else:
        hyperparams.update(tau=float(value), target_update_interval=1)
    hyperparams["policy_kwargs"] = {"net_arch": NET_ARCHS[params.pop("net_arch")]}
    hyperparams.update(params)
    return hyperparams


def register() -> None:
    """Add QuadQ to the RL Zoo's algorithm, sampler and converter tables (idempotent)."""
    ALGOS["quadq"] = QuadQ
    HYPERPARAMS_SAMPLER["quadq"] = sample_quadq_params
    HYPERPARAMS_CONVERTER["quadq"] = convert_quadq_params


class QuadQExperimentManager(ExperimentManager):
    """The RL Zoo's ``ExperimentManager`` with ``--trial-id 0`` honoured and unknown hyperparameters rejected."""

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
        return hyperparams, saved_hyperparams

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]):  # type: ignore[override]
        hyperparams, *rest = super()._preprocess_hyperparams(hyperparams)
        self._check_hyperparameter_names(hyperparams)
        return (hyperparams, *rest)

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


def prepare_argv(argv: list[str]) -> list[str]:
    """Add our defaults to a ``train.py`` command line: the committed config of the algorithm and one torch thread."""
    argv = list(argv)
    if not _option_given(argv, "--num-threads"):
        argv += ["--num-threads", "1"]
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


def main(argv: list[str] | None = None) -> None:
    """``train.py``: the RL Zoo's ``train()`` with QuadQ and our envs registered."""
    register()
    argv = prepare_argv(sys.argv[1:] if argv is None else argv)
    rl_zoo3.train.ExperimentManager = QuadQExperimentManager  # the zoo's train() builds its manager by this name
    old_argv, sys.argv = sys.argv, [sys.argv[0], *argv]
    try:
        rl_zoo3.train.train()
    finally:
        sys.argv = old_argv

"""
One train.py run folder, read back: the single reader of what a run writes, for the figures, the tables, the report,
the comparison and the tuner (it imports no other sb3_quadq module).

``LOG_FOLDER/<algo>/<env>_<n>/`` (rl-zoo3's layout) holds ``<env>/args.yml`` and ``<env>/config.yml`` (the zoo's
record of the command and the hyperparameters), ``*.monitor.csv`` (training episodes) and what
:class:`sb3_quadq.evaluation.CheckpointEvalCallback` writes: ``checkpoints/state.json`` (written last at each
checkpoint: what is complete), ``checkpoint_metrics.csv`` (one row per checkpoint × test episode),
``checkpoint_traces.csv`` (per-step traces), ``evaluations.npz``, ``timing.json`` and ``progress_from_<steps>.csv``
(the training log, one file per attempt of a resumed run) and ``provenance.json`` (each attempt's command, commit,
machine and versions); ``checkpoints/checkpoint_KK_<steps>_steps.zip`` (the models),
and, for the RL Zoo's loaders (``enjoy --load-checkpoint N / --load-last-checkpoint / --load-best``), each completed
checkpoint again as ``rl_model_<steps>_steps.zip`` and the best one by mean test return as ``best_model.zip`` (hard links
where the file system allows).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

METRICS_FILE = "checkpoint_metrics.csv"
TRACES_FILE = "checkpoint_traces.csv"
EVALUATIONS_FILE = "evaluations.npz"
TIMING_FILE = "timing.json"
STATE_FILE = "state.json"
CHECKPOINT_DIR = "checkpoints"
REPLAY_BUFFER_FILE = "replay_buffer.pkl"
PROGRESS_GLOB = "progress_from_*.csv"
PROVENANCE_FILE = "provenance.json"  # one line per attempt: the commit, the machine, the versions (sb3_quadq.provenance)
#: The RL Zoo's names (``rl_zoo3.utils.get_model_path``), in the run folder.
BEST_MODEL_FILE = "best_model.zip"
ZOO_CHECKPOINT_GLOB = "rl_model_*_steps.zip"


def checkpoint_model_name(index: int, timesteps: int) -> str:
    """The model file of checkpoint ``index`` (from 1) in ``checkpoints/``."""
    return f"checkpoint_{index:02d}_{timesteps}_steps.zip"


def final_model_name(env_id: str) -> str:
    """The RL Zoo's name of the model saved at the end of training, in the run folder."""
    return f"{env_id}.zip"


def zoo_checkpoint_name(timesteps: int) -> str:
    """The name under which the RL Zoo's ``--load-checkpoint N`` looks for the model of step N, in the run folder."""
    return f"rl_model_{timesteps}_steps.zip"


def read_state(run_dir: str | Path) -> dict[str, Any] | None:
    """The checkpoint state of a run folder (``None`` when no checkpoint was completed)."""
    path = Path(run_dir) / CHECKPOINT_DIR / STATE_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not a readable checkpoint state ({error}); it is written last, atomically, so it "
                         "was damaged after the run: restore it, or start the run again in a new folder") from error


def read_csv_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a CSV file as dicts, strings unparsed (none when it does not exist)."""
    if not path.is_file():
        return []
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def commanded_success(success: Sequence[float], commanded: Sequence[float]) -> tuple[float, int]:
    """
    Success rate over the commanded episodes, and their number.

    :param success: per episode, 1.0 / 0.0 (``is_success``)
    :param commanded: per episode, 1.0 / 0.0, NaN where unknown (runs from before the column, envs without it)
    :return: the rate (NaN when no episode is known to be commanded) and the number of commanded episodes
    """
    success, commanded = np.asarray(success, dtype=float), np.asarray(commanded, dtype=float)
    mask = commanded > 0.5  # NaN compares False: unknown episodes are not counted
    n = int(mask.sum())
    return (float(np.nanmean(success[mask])) if n and not np.isnan(success[mask]).all() else math.nan), n


#: :func:`checkpoint_summary` key: (``checkpoint_metrics.csv`` column, aggregation over the checkpoint's test episodes).
SUMMARY_COLUMNS = {
    "return_mean": ("return", "mean"),
    "return_std": ("return", "std"),
    "success_rate": ("is_success", "mean"),
    "collision_rate": ("crashed", "mean"),
    "rms_jerk": ("rms_jerk", "mean"),
    "mean_abs_long_acc": ("mean_abs_long_acc", "mean"),
    "mean_abs_lat_acc": ("mean_abs_lat_acc", "mean"),
    "completion_time": ("completion_time", "mean"),  # NaN for episodes that did not succeed
}


def checkpoint_summary(episodes: pd.DataFrame) -> dict[str, float]:
    """The means of one checkpoint's test episodes (:data:`SUMMARY_COLUMNS`), the number of episodes, and the success
    rate over the commanded ones with their number (``success_rate_commanded``, ``commanded_episodes``; NaN for runs
    from before the ``commanded`` column). A column the run did not write gives NaN."""
    summary = {"episodes": len(episodes)}
    for name, (column, how) in SUMMARY_COLUMNS.items():
        summary[name] = episodes[column].astype(float).agg(how) if column in episodes else math.nan
    if "commanded" in episodes and episodes["commanded"].notna().any():
        rate, count = commanded_success(episodes["is_success"], episodes["commanded"])
        summary.update(success_rate_commanded=rate, commanded_episodes=float(count))
    else:
        summary.update(success_rate_commanded=math.nan, commanded_episodes=math.nan)
    return summary


#: Hyperparameters that the RL Zoo evaluates when they are strings (``ExperimentManager._preprocess_hyperparams``).
ZOO_EVALUATED = ("policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs")


def zoo_value(key: str, value: Any) -> Any:
    """A hyperparameter as the RL Zoo hands it to the model: a string of :data:`ZOO_EVALUATED` evaluated as its
    experiment manager does, so that ``"dict(twin_value=True)"`` from a config and ``{"twin_value": True}`` from
    ``-params`` (which the zoo records evaluated) are the same setting; a string it cannot evaluate stays a string."""
    if key not in ZOO_EVALUATED or not isinstance(value, str):
        return value
    from rl_zoo3 import exp_manager  # the zoo's own namespace (torch.nn as nn, ...); heavy, so only when needed

    try:
        return eval(value, dict(vars(exp_manager)))  # what the zoo itself runs on this config value
    except Exception:  # the zoo would fail on it: compared as written
        return value


class RunFolder:
    """A train.py run folder (``LOG_FOLDER/<algo>/<env>_<n>``); every read goes to the files, so a live run's folder
    shows its progress.

    :param path: the run folder
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    @classmethod
    def find(cls, *log_folders: str | Path, algo: str = "*", env: str = "*") -> list[RunFolder]:
        """The run folders under train.py's ``-f`` folders (``<algo>/<env>_<n>``), oldest first within each."""
        found = []
        for folder in log_folders:
            runs = [path for path in Path(folder).glob(f"{algo}/{env}_*") if path.is_dir()]
            found += [cls(path) for path in sorted(runs, key=lambda p: (p.stat().st_mtime, p.name))]
        return found

    # -- what the RL Zoo records -------------------------------------------------------------------------------------

    @property
    def args(self) -> dict[str, Any]:
        """The command-line arguments the RL Zoo recorded in ``<env>/args.yml`` (empty when there is none)."""
        for path in sorted(self.path.glob("*/args.yml")):
            return dict(yaml.load(path.read_text(), Loader=yaml.UnsafeLoader) or {})
        return {}

    @property
    def zoo_command(self) -> str:
        """The command line the RL Zoo recorded in ``<env>/command.txt``, the last attempt's (empty when there is none)."""
        for path in sorted(self.path.glob("*/command.txt")):
            return path.read_text().strip()
        return ""

    def hyperparams(self, env_id: str) -> dict[str, Any]:
        """The hyperparameters the RL Zoo recorded in ``<env_id>/config.yml`` (empty when there is none)."""
        path = self.path / env_id / "config.yml"
        return dict(yaml.load(path.read_text(), Loader=yaml.UnsafeLoader) or {}) if path.is_file() else {}

    def changed_hyperparams(
        self, env_id: str, hyperparams: dict[str, Any], defaults: dict[str, Any] | None = None
    ) -> list[str]:
        """How ``hyperparams`` differ from those recorded (``KEY recorded -> given``); empty when none were recorded.

        :param defaults: the algorithm's constructor defaults: a key the run did not record stands for its default (a
            config that now sets an argument to its default asks for what the run trained with)
        """
        recorded, unset = self.hyperparams(env_id), "(not set)"
        keys = sorted(set(recorded) | set(hyperparams)) if recorded else []
        recorded_or_default = {**(defaults or {}), **recorded}
        before, now = (
            {key: zoo_value(key, params.get(key, unset)) for key in keys} for params in (recorded_or_default, hyperparams)
        )
        return [f"{key} {recorded.get(key, unset)!r} -> {hyperparams.get(key, unset)!r}"
                for key in keys if before[key] != now[key]]  # fmt: skip

    @property
    def algo(self) -> str:
        return str(self.args.get("algo", self.path.parent.name))

    @property
    def env_id(self) -> str:
        return str(self.args.get("env", self.path.name.rsplit("_", 1)[0]))

    # -- what the checkpoint evaluation writes -----------------------------------------------------------------------

    @property
    def state(self) -> dict[str, Any] | None:
        """The checkpoint state (:func:`read_state`): ``None`` before the first completed checkpoint."""
        return read_state(self.path)

    @property
    def attempts(self) -> list[dict[str, Any]]:
        """Each attempt's command, commit, machine and versions, in ``provenance.json``; empty for runs made before
        train.py recorded them."""
        path = self.path / PROVENANCE_FILE
        return json.loads(path.read_text())["attempts"] if path.is_file() else []

    @property
    def n_attempts(self) -> int:
        """How many times train.py started this run: ``provenance.json``'s lines, else (older runs) the training logs,
        one per attempt."""
        return len(self.attempts) or len(list(self.path.glob(PROGRESS_GLOB)))

    @property
    def monitor_start(self) -> float | None:
        """When training began: the earliest ``t_start`` of SB3's monitor files (their header line; a resumed run has
        one per attempt), ``None`` without one."""
        starts = []
        for path in self.path.glob("*monitor.csv"):
            with open(path) as f:
                header = f.readline()
            starts += [json.loads(header[1:])["t_start"]] if header.startswith("#") else []
        return min(starts, default=None)

    @property
    def state_time(self) -> float | None:
        """When the last checkpoint was completed: the time ``checkpoints/state.json`` was written (``None`` before)."""
        path = self.path / CHECKPOINT_DIR / STATE_FILE
        return path.stat().st_mtime if path.is_file() else None

    @property
    def timing(self) -> dict[str, float]:
        """Wall-clock of training and evaluation up to the last checkpoint (empty before it)."""
        path = self.path / TIMING_FILE
        return json.loads(path.read_text()) if path.is_file() else {}

    @property
    def train_steps_per_s(self) -> float:
        """Training env steps per second, evaluation time excluded (NaN before the first checkpoint)."""
        state, seconds = self.state, self.timing.get("train_seconds")
        return state["timesteps"] / seconds if state and seconds else math.nan

    def episodes(self) -> pd.DataFrame:
        """The test episodes of the completed checkpoints (rows of a checkpoint in progress dropped)."""
        return self._completed_rows(METRICS_FILE)

    def traces(self) -> pd.DataFrame:
        """The per-step traces of the completed checkpoints' first test episodes."""
        return self._completed_rows(TRACES_FILE)

    def checkpoints(self) -> dict[int, pd.DataFrame]:
        """The test episodes of each completed checkpoint, by index (none before the first)."""
        episodes = self.episodes()
        return {int(k): rows for k, rows in episodes.groupby("checkpoint")} if len(episodes) else {}

    def checkpoint_models(self) -> dict[int, Path]:
        """The model file of each completed checkpoint, by index (a file that was deleted is left out)."""
        models = {}
        for index, rows in self.checkpoints().items():
            path = self.path / CHECKPOINT_DIR / checkpoint_model_name(index, int(rows["timesteps"].iloc[0]))
            if path.is_file():
                models[index] = path
        return models

    def zoo_checkpoint_steps(self) -> list[int]:
        """The steps N of the ``rl_model_<N>_steps.zip`` files (the RL Zoo's ``--load-checkpoint N``), in order."""
        return sorted(int(path.name.split("_")[-2]) for path in self.path.glob(ZOO_CHECKPOINT_GLOB))

    def best_checkpoint(self, checkpoints: dict[int, pd.DataFrame] | None = None) -> int | None:
        """The completed checkpoint with the highest mean test return, the earliest of equals (as the RL Zoo's
        ``EvalCallback`` keeps its first best); ``None`` before the first checkpoint or if no return is finite.

        :param checkpoints: :meth:`checkpoints`, when the caller has read them already
        """
        checkpoints = self.checkpoints() if checkpoints is None else checkpoints
        means = {index: float(rows["return"].astype(float).mean()) for index, rows in checkpoints.items()}
        means = {index: mean for index, mean in means.items() if math.isfinite(mean)}
        return max(sorted(means), key=means.__getitem__) if means else None

    def _completed_rows(self, name: str) -> pd.DataFrame:
        path, state = self.path / name, self.state
        if state is None or not path.is_file():
            return pd.DataFrame()
        rows = pd.read_csv(path)
        return rows[rows["checkpoint"] <= state["completed"]] if len(rows) else rows

    def incomplete(self, checkpoints: dict[int, pd.DataFrame] | None = None) -> str:
        """What is missing or not finite in the test results (``""``: every scenario at every completed checkpoint).

        :param checkpoints: :meth:`checkpoints`, when the caller has read them already
        """
        state = self.state
        if state is None:
            return "no completed checkpoint"
        checkpoints = self.checkpoints() if checkpoints is None else checkpoints
        seen = [int(rows["episode"].max()) + 1 for rows in checkpoints.values()]
        expected = set(range(int(state.get("n_eval_episodes", max(seen, default=0)))))  # older states lack the count
        for checkpoint in range(1, int(state["completed"]) + 1):
            episodes = checkpoints.get(checkpoint)
            found = set(episodes["episode"].astype(int)) if episodes is not None else set()
            if found != expected:
                return (f"{METRICS_FILE} has {len(found & expected)} of the {len(expected)} test episodes of checkpoint "
                        f"{checkpoint}")  # fmt: skip
            if not np.isfinite(episodes["return"].astype(float)).all():
                return f"{METRICS_FILE} has a non-finite test return at checkpoint {checkpoint}"
        return ""

    # -- the training log --------------------------------------------------------------------------------------------

    def training_log(self) -> pd.DataFrame:
        """The ``progress_from_*.csv`` files (several after a resume), rows past the next resumption point dropped."""
        parts = sorted(self.path.glob(PROGRESS_GLOB), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
        frames = []
        for i, path in enumerate(parts):
            if path.stat().st_size == 0:  # an attempt killed before its first log line
                continue
            frame = pd.read_csv(path)
            if "time/total_timesteps" not in frame or frame.empty:
                continue
            if i + 1 < len(parts):
                frame = frame[frame["time/total_timesteps"] <= int(parts[i + 1].stem.rsplit("_", 1)[1])]
            frames.append(frame)
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()

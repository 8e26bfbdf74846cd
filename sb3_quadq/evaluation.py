"""
Checkpoint evaluation (paper §5.2): checkpoints evenly spaced over training, each tested on the same fixed scenarios.

At each of ``n_checkpoints`` checkpoints the model is tested on ``n_eval_episodes`` deterministic episodes whose
scenarios are fixed by seed (episode i always starts from ``reset(seed=scenario_seed + i)``), so the checkpoints are
compared on identical traffic (a paired comparison). Everything is written to the run's log folder:

- ``checkpoints/checkpoint_KK_<steps>_steps.zip``: the model; ``checkpoints/replay_buffer.pkl`` (the latest) and
  ``checkpoints/state.json`` (what was completed, the total budget), so that a killed run resumes (``train.py
  --resume``);
- ``rl_model_<steps>_steps.zip`` (each completed checkpoint) and ``best_model.zip`` (the completed checkpoint with the
  best mean test return so far), the names the RL Zoo's ``enjoy`` / ``record_video`` load (:func:`link_zoo_models`);
- ``evaluations.npz``: the RL Zoo's format (``timesteps``, ``results``, ``ep_lengths``, plus ``successes``), read by
  ``rl_zoo3``'s ``all_plots`` / ``plot_from_file``;
- ``checkpoint_metrics.csv``: one row per checkpoint × episode: ``train_seconds`` (train.py's clock of the
  training up to the checkpoint, summed over a resumed run's attempts, evaluation excluded), return, length,
  success, collision, termination reason, ``commanded`` (the env's end-of-episode ``info["commanded"]``: whether
  its decision module asked for the manoeuvre; empty for envs without it), ``command`` (the last step's
  ``info["command"]``: the lane change's side, +1 left, -1 right, 0 none; empty for envs without it) and the driving
  metrics of ``sb3_quadq.envs.METRIC_KEYS``;
- ``checkpoint_traces.csv``: the per-step ego trace of the first ``n_trace_episodes`` episodes (paper Fig. 6), with
  the time since the episode's start (``time`` [s], the env's ``dt`` times the step; NaN for envs without ``dt``);
- ``progress_from_<steps>.csv``: the training log (``train/loss`` ...), for the paper's Fig. 4;
- ``timing.json``: wall-clock of training and evaluation and the evaluation's share;
- TensorBoard scalars ``checkpoint/*`` of the per-checkpoint means, including ``checkpoint/success_rate_commanded``
  (success over the commanded episodes only: a lane change without a command is a success for the zero action).

:class:`sb3_quadq.run_folder.RunFolder` reads all of it back.
"""

import csv
import ctypes
import json
import math
import multiprocessing
import os
import shutil
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import CSVOutputFormat

from sb3_quadq.envs.metrics import METRIC_KEYS, TRACE_KEYS
from sb3_quadq.run_folder import (
    BEST_MODEL_FILE,
    CHECKPOINT_DIR,
    EVALUATIONS_FILE,
    METRICS_FILE,
    STATE_FILE,
    TIMING_FILE,
    TRACES_FILE,
    RunFolder,
    checkpoint_model_name,
    commanded_success,
    read_csv_rows,
    zoo_checkpoint_name,
)

#: Episode i of every checkpoint starts from ``reset(seed=SCENARIO_SEED + i)`` (``CheckpointEvalCallback``'s default).
SCENARIO_SEED = 1_000_000
EPISODE_COLUMNS = ("checkpoint", "timesteps", "train_seconds", "episode", "seed", "return", "length", "is_success",
                   "crashed", "termination_reason", "commanded", "command", *METRIC_KEYS)  # fmt: skip
TRACE_COLUMNS = ("checkpoint", "timesteps", "episode", "step", "time", "action", *TRACE_KEYS)


def checkpoint_schedule(total_timesteps: int, n_checkpoints: int) -> list[int]:
    """Timesteps of ``n_checkpoints`` checkpoints evenly spaced over training, the last at the end."""
    return [round(k * total_timesteps / n_checkpoints) for k in range(1, n_checkpoints + 1)]


def _as_float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def run_test_episodes(
    model: BaseAlgorithm,
    make_env: Callable[[], gym.Env],
    seeds: Sequence[int],
    n_envs: int = 10,
    n_trace_episodes: int = 0,
    deterministic: bool = True,
    episodes: Sequence[int] | None = None,
    n_workers: int = 1,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """
    Run one test episode per seed; ``n_envs`` envs step side by side so that the policy sees batches.

    With ``n_workers`` > 1 (on Linux) the episodes are shared between that many processes forked for the call, each
    with ``n_envs / n_workers`` of the envs and every ``n_workers``-th episode: the simulation, most of a checkpoint's
    time, runs on as many cores. Rows and traces come back in episode order, as from one process; a network's returns
    differ from one process's to rounding (its batches differ), so the same worker count gives the same results.

    :param model: the agent (its VecNormalize statistics, if any, normalise the observations)
    :param make_env: builds one test env
    :param seeds: episode i starts from ``reset(seed=seeds[i])``
    :param n_envs: envs run side by side
    :param n_trace_episodes: record the per-step ego trace of the first episodes
    :param deterministic: greedy actions
    :param episodes: the episodes' numbers in the rows and traces (default 0, 1, ...: a share of a larger set
        keeps its numbers, and its episodes below ``n_trace_episodes`` are traced)
    :param n_workers: processes the episodes are shared between (1: this one; ``fork`` is Linux only, and a model on
        a GPU is tested in this process)
    :return: one row per episode (``EPISODE_COLUMNS`` without checkpoint/timesteps/train_seconds) and the trace rows,
        by episode
    """
    if min(n_workers, len(seeds)) > 1 and _forkable(model):
        return _run_in_workers(model, make_env, seeds, n_envs, n_trace_episodes, deterministic, min(n_workers, len(seeds)))
    numbers = list(range(len(seeds))) if episodes is None else list(episodes)
    vec_normalize = model.get_vec_normalize_env()
    envs = [make_env() for _ in range(min(n_envs, len(seeds)))]
    dt = getattr(envs[0].unwrapped, "dt", math.nan) if envs else math.nan  # [s] per step, for the trace's time
    rows: list[dict[str, Any]] = [{} for _ in seeds]
    traces: list[dict[str, Any]] = []
    queue = list(range(len(seeds)))[::-1]
    slots: list[dict[str, Any] | None] = [None] * len(envs)

    def start(slot: int) -> None:
        episode = queue.pop()
        obs, _ = envs[slot].reset(seed=int(seeds[episode]))
        slots[slot] = {"episode": episode, "obs": obs, "return": 0.0, "length": 0}

    for slot in range(len(envs)):
        start(slot)
    while any(slot is not None for slot in slots):
        active = [i for i, slot in enumerate(slots) if slot is not None]
        observations = [slots[i]["obs"] for i in active]  # type: ignore[index]
        if isinstance(observations[0], dict):
            batch: Any = {key: np.stack([o[key] for o in observations]) for key in observations[0]}
        else:
            batch = np.stack(observations)
        if vec_normalize is not None:
            batch = vec_normalize.normalize_obs(batch)
        actions, _ = model.predict(batch, deterministic=deterministic)
        for i, action in zip(active, actions, strict=True):
            state = slots[i]
            assert state is not None
            obs, reward, terminated, truncated, info = envs[i].step(action)
            state["obs"], state["return"], state["length"] = obs, state["return"] + float(reward), state["length"] + 1
            if numbers[state["episode"]] < n_trace_episodes:
                traces.append({"episode": numbers[state["episode"]], "step": state["length"], "time": state["length"] * dt,
                               "action": float(np.asarray(action).ravel()[0]),
                               **{key: _as_float(info.get(key)) for key in TRACE_KEYS}})  # fmt: skip
            if terminated or truncated:
                rows[state["episode"]] = {
                    "episode": numbers[state["episode"]],
                    "seed": int(seeds[state["episode"]]),
                    "return": state["return"],
                    "length": state["length"],
                    "is_success": _as_float(info.get("is_success")),
                    "crashed": _as_float(info.get("crashed")),
                    "termination_reason": info.get("termination_reason", "terminated" if terminated else "truncated"),
                    "commanded": _as_float(info.get("commanded")),
                    "command": _as_float(info.get("command")),
                    **{key: _as_float(info.get(key)) for key in METRIC_KEYS},
                }
                slots[i] = None
                if queue:
                    start(i)
    for env in envs:
        env.close()
    return rows, sorted(traces, key=lambda row: (row["episode"], row["step"]))  # by episode, not as the envs stepped


# What the forked workers of run_test_episodes(n_workers > 1) evaluate: set just before the fork, so that they inherit the
# model and the env factory instead of receiving them pickled (the factory may be a closure).
_FORKED_EVALUATION: dict[str, Any] | None = None


def _forkable(model: BaseAlgorithm) -> bool:
    """Whether test episodes can go to forked workers: Linux, and a model on the CPU (a forked process cannot use its
    parent's CUDA context)."""
    device = getattr(getattr(model, "policy", None), "device", "cpu")  # the reference policies have none
    return sys.platform.startswith("linux") and str(device).startswith("cpu")


def _die_with_parent() -> None:
    ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: no worker outlives a killed training


def _evaluate_share(worker: int) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    job = _FORKED_EVALUATION
    assert job is not None
    seeds, n_workers = job["seeds"], job["n_workers"]
    episodes = list(range(worker, len(seeds), n_workers))  # interleaved, so that every worker gets long and short ones
    return run_test_episodes(job["model"], job["make_env"], [seeds[i] for i in episodes], job["n_envs"],
                             job["n_trace_episodes"], job["deterministic"], episodes=episodes)  # fmt: skip


def _run_in_workers(model: BaseAlgorithm, make_env: Callable[[], gym.Env], seeds: Sequence[int], n_envs: int,
                    n_trace_episodes: int, deterministic: bool, n_workers: int) -> tuple[list[dict], list[dict]]:  # fmt: skip
    global _FORKED_EVALUATION
    _FORKED_EVALUATION = dict(model=model, make_env=make_env, seeds=list(seeds), n_envs=max(1, math.ceil(n_envs / n_workers)),
                              n_trace_episodes=n_trace_episodes, deterministic=deterministic, n_workers=n_workers)  # fmt: skip
    try:
        with multiprocessing.get_context("fork").Pool(n_workers, initializer=_die_with_parent) as pool:
            shares = pool.map(_evaluate_share, range(n_workers))
    finally:
        _FORKED_EVALUATION = None
    rows = sorted((row for share, _ in shares for row in share), key=lambda row: row["episode"])
    traces = sorted((row for _, share in shares for row in share), key=lambda row: (row["episode"], row["step"]))
    return rows, traces


def _write_csv_atomic(path: Path, columns: Sequence[str], rows: list[dict[str, Any]]) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def _link(source: Path, target: Path) -> None:
    """``target`` becomes ``source``'s file: a hard link (no second copy on disk), a copy where links are not allowed;
    put in place with ``os.replace``, so a reader never sees a half-written file."""
    if target.exists() and os.path.samefile(source, target):
        return
    tmp = target.with_name(f".{target.name}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(source, tmp)
    except OSError:  # a file system without hard links (FAT, some network mounts)
        shutil.copyfile(source, tmp)
    os.replace(tmp, target)


def link_zoo_models(log_path: str | Path) -> None:
    """
    Give the completed checkpoints the RL Zoo's names in the run folder: ``rl_model_<steps>_steps.zip`` for each
    (``enjoy --load-checkpoint <steps>`` / ``--load-last-checkpoint``) and ``best_model.zip`` for the one with the best
    mean test return (``--load-best``).

    Derived from ``checkpoints/state.json`` and ``checkpoint_metrics.csv`` alone, so it is idempotent: called after
    each checkpoint's state is written and again on a resume, which also repairs a run killed between the two. Only
    completed checkpoints are linked, so a checkpoint file that a resumed run saves again (same name, written in place)
    never shares its file with a link.

    :param log_path: the run folder
    """
    run = RunFolder(log_path)
    checkpoints = run.checkpoints()
    models = run.checkpoint_models()
    for index, path in models.items():
        _link(path, run.path / zoo_checkpoint_name(int(checkpoints[index]["timesteps"].iloc[0])))
    best = run.best_checkpoint({index: checkpoints[index] for index in models})
    if best is not None:
        _link(models[best], run.path / BEST_MODEL_FILE)


class CheckpointEvalCallback(BaseCallback):
    """
    Save ``n_checkpoints`` checkpoints evenly spaced over training and test each on the same fixed scenarios.

    :param make_eval_env: builds one test env (separate from the training envs)
    :param log_path: the run's log folder
    :param n_checkpoints: number of checkpoints (paper: 12)
    :param n_eval_episodes: test episodes per checkpoint (paper: 100)
    :param total_timesteps: the run's total budget (default: the ``total_timesteps`` given to ``learn``)
    :param n_eval_envs: test envs stepped side by side (batched policy calls)
    :param n_eval_workers: processes the test episodes are shared between (see :func:`run_test_episodes`)
    :param scenario_seed: episode i of every checkpoint starts from ``reset(seed=scenario_seed + i)``
    :param n_trace_episodes: episodes whose per-step trace is kept (paper Fig. 6)
    :param save_replay_buffer: keep the latest replay buffer next to the checkpoints, so the run can resume
    :param verbose: 0 silent, 1 one line per checkpoint
    """

    def __init__(
        self,
        make_eval_env: Callable[[], gym.Env],
        log_path: str | Path,
        n_checkpoints: int = 12,
        n_eval_episodes: int = 100,
        total_timesteps: int | None = None,
        n_eval_envs: int = 10,
        n_eval_workers: int = 1,
        scenario_seed: int = SCENARIO_SEED,
        n_trace_episodes: int = 10,
        save_replay_buffer: bool = True,
        verbose: int = 1,
    ):
        super().__init__(verbose)
        if n_checkpoints < 1:
            raise ValueError(f"n_checkpoints must be >= 1, got {n_checkpoints}")
        if n_eval_episodes < 1:
            raise ValueError(f"n_eval_episodes must be >= 1, got {n_eval_episodes}")
        self.make_eval_env = make_eval_env
        self.log_path = Path(log_path)
        self.n_checkpoints = n_checkpoints
        self.n_eval_episodes = n_eval_episodes
        self.total_timesteps = total_timesteps
        self.n_eval_envs = n_eval_envs
        self.n_eval_workers = n_eval_workers
        self.seeds = [scenario_seed + i for i in range(n_eval_episodes)]
        self.n_trace_episodes = n_trace_episodes
        self.save_replay_buffer = save_replay_buffer
        self.eval_seconds = 0.0

    # -- set-up and resumption -------------------------------------------------------------------------------------

    def _on_training_start(self) -> None:
        if self.total_timesteps is None:
            self.total_timesteps = int(self.locals["total_timesteps"])
        step = self.training_env.num_envs  # num_timesteps grows by this much at a time
        if self.n_checkpoints * step > self.total_timesteps:
            raise ValueError(
                f"n_checkpoints={self.n_checkpoints} is more than a budget of {self.total_timesteps} steps "
                f"({step} env(s)) can space apart: at most {self.total_timesteps // step}"
            )
        self.schedule = checkpoint_schedule(self.total_timesteps, self.n_checkpoints)
        self.checkpoint_dir = self.log_path / CHECKPOINT_DIR
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        state = RunFolder(self.log_path).state
        self.completed = 0
        if state is not None:
            self._check_resumable(state)
            self.completed = state["completed"]
            link_zoo_models(self.log_path)
        # Results of checkpoints after the last completed one (a run killed mid-checkpoint) are dropped.
        self.rows = [r for r in read_csv_rows(self.log_path / METRICS_FILE) if int(r["checkpoint"]) <= self.completed]
        self.trace_rows = [r for r in read_csv_rows(self.log_path / TRACES_FILE) if int(r["checkpoint"]) <= self.completed]
        self.train_start = time.perf_counter()
        self.eval_seconds = 0.0
        self.previous_seconds = state.get("wall_seconds", 0.0) if state else 0.0
        self.previous_eval_seconds = state.get("eval_seconds", 0.0) if state else 0.0
        self.logger.output_formats.append(CSVOutputFormat(str(self.log_path / f"progress_from_{self.num_timesteps}.csv")))

    def _check_resumable(self, state: dict[str, Any]) -> None:
        for key, mine in (("total_timesteps", self.total_timesteps), ("n_checkpoints", self.n_checkpoints),
                          ("n_eval_episodes", self.n_eval_episodes), ("scenario_seed", self.seeds[0])):  # fmt: skip
            if state[key] != mine:
                raise ValueError(
                    f"{self.log_path} holds checkpoints made with {key}={state[key]}, this run has {key}={mine}: "
                    "resume with the same settings, or use a new log folder"
                )

    # -- the checkpoint --------------------------------------------------------------------------------------------

    def _on_step(self) -> bool:
        return True

    # Checkpoints are taken between rollouts, where the transitions collected so far are in the replay buffer and
    # their gradient steps are done (in ``_on_step`` transition T is not stored yet): a run resumed from one goes on
    # with the same transitions and gradient steps as a run never stopped. With ``train_freq`` = 1 step (our configs)
    # that is exactly at the scheduled step; with longer rollouts, at the first rollout boundary after it.
    def _on_rollout_start(self) -> None:
        self._take_due_checkpoints()

    def _on_training_end(self) -> None:
        self._take_due_checkpoints()

    def _take_due_checkpoints(self) -> None:
        while self.completed < self.n_checkpoints and self.num_timesteps >= self.schedule[self.completed]:
            self._checkpoint(self.completed + 1)

    def _episodes_in_progress(self) -> list[dict[str, float]] | None:
        """Per training env, the return and length so far of its episode in progress (from its ``Monitor``).

        A resume cuts that episode short; the monitor history keeps it as a row marked ``cut``, so that the training
        episodes still cover every step (``sb3_quadq.zoo.archive_monitor_files``).
        """
        try:
            rewards = self.training_env.get_attr("rewards")
        except AttributeError:  # no Monitor
            return None
        now = time.time()
        return [{"r": float(sum(r)), "l": len(r), "time": now} for r in rewards]

    def _checkpoint(self, index: int) -> None:
        start = time.perf_counter()
        # train.py's clock of the training up to here, over every attempt, evaluation excluded (learning curves in time)
        train_seconds = self.previous_seconds + start - self.train_start - self.previous_eval_seconds - self.eval_seconds
        rows, traces = run_test_episodes(self.model, self.make_eval_env, self.seeds, self.n_eval_envs, self.n_trace_episodes,
                                         deterministic=True, n_workers=self.n_eval_workers)  # fmt: skip
        self.eval_seconds += time.perf_counter() - start
        stamp = {"checkpoint": index, "timesteps": self.num_timesteps, "train_seconds": round(train_seconds, 3)}
        self.rows += [{**stamp, **row} for row in rows]
        self.trace_rows += [{**stamp, **row} for row in traces]
        # Model and buffer first, the state file last: a run killed in between resumes from the previous checkpoint.
        self.model.save(self.checkpoint_dir / checkpoint_model_name(index, self.num_timesteps))
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            vec_normalize.save(str(self.checkpoint_dir / f"vecnormalize_{index:02d}.pkl"))
        if self.save_replay_buffer and hasattr(self.model, "save_replay_buffer"):
            self.model.save_replay_buffer(self.checkpoint_dir / f"replay_buffer_{index:02d}.pkl")
        self._write_results()
        self._write_state(index)
        link_zoo_models(self.log_path)  # after the state: only completed checkpoints get the zoo's names
        self.completed = index
        self._remove_old_buffers(index)
        self._log(index, rows)

    def _write_results(self) -> None:
        _write_csv_atomic(self.log_path / METRICS_FILE, EPISODE_COLUMNS, self.rows)
        _write_csv_atomic(self.log_path / TRACES_FILE, TRACE_COLUMNS, self.trace_rows)
        checkpoints = sorted({int(r["checkpoint"]) for r in self.rows})

        def table(column: str) -> np.ndarray:
            return np.array([[float(r[column]) for r in self.rows if int(r["checkpoint"]) == k] for k in checkpoints])

        timesteps = [next(int(r["timesteps"]) for r in self.rows if int(r["checkpoint"]) == k) for k in checkpoints]
        tmp = self.log_path / "evaluations.tmp.npz"
        np.savez(tmp, timesteps=np.array(timesteps), results=table("return"), ep_lengths=table("length").astype(int),
                 successes=table("is_success"))  # fmt: skip
        os.replace(tmp, self.log_path / EVALUATIONS_FILE)

    def _write_state(self, index: int) -> None:
        wall = self.previous_seconds + time.perf_counter() - self.train_start
        evals = self.previous_eval_seconds + self.eval_seconds
        state = {
            "completed": index,
            "timesteps": self.num_timesteps,
            "total_timesteps": self.total_timesteps,
            "n_checkpoints": self.n_checkpoints,
            "n_eval_episodes": self.n_eval_episodes,
            "scenario_seed": self.seeds[0],
            "model": checkpoint_model_name(index, self.num_timesteps),
            "replay_buffer": f"replay_buffer_{index:02d}.pkl" if self.save_replay_buffer else None,
            "vecnormalize": f"vecnormalize_{index:02d}.pkl" if self.model.get_vec_normalize_env() is not None else None,
            "wall_seconds": wall,
            "eval_seconds": evals,
            "n_envs": self.training_env.num_envs,
            "episodes_in_progress": self._episodes_in_progress(),
        }
        tmp = self.checkpoint_dir / "state.tmp.json"
        tmp.write_text(json.dumps(state, indent=2))
        os.replace(tmp, self.checkpoint_dir / STATE_FILE)
        timing = {"wall_seconds": wall, "eval_seconds": evals, "train_seconds": wall - evals,
                  "eval_share": evals / wall if wall > 0 else math.nan, "timesteps": self.num_timesteps}  # fmt: skip
        (self.log_path / TIMING_FILE).write_text(json.dumps(timing, indent=2))

    def _remove_old_buffers(self, index: int) -> None:
        for path in self.checkpoint_dir.glob("replay_buffer_*.pkl"):
            if path.name != f"replay_buffer_{index:02d}.pkl":
                path.unlink()

    def _log(self, index: int, rows: list[dict[str, Any]]) -> None:
        returns = np.array([r["return"] for r in rows])
        success = np.array([r["is_success"] for r in rows], dtype=float)
        crashed = np.array([r["crashed"] for r in rows], dtype=float)
        rate_commanded, n_commanded = commanded_success(success, [r["commanded"] for r in rows])
        self.logger.record("checkpoint/index", index)
        self.logger.record("checkpoint/mean_return", float(returns.mean()))
        self.logger.record("checkpoint/std_return", float(returns.std()))
        if not np.isnan(success).all():
            self.logger.record("checkpoint/success_rate", float(np.nanmean(success)))
            self.logger.record("checkpoint/collision_rate", float(np.nanmean(crashed)))
        if n_commanded:
            self.logger.record("checkpoint/success_rate_commanded", rate_commanded)
            self.logger.record("checkpoint/commanded_episodes", n_commanded)
        for key in METRIC_KEYS:
            values = np.array([r[key] for r in rows], dtype=float)
            finite = values[np.isfinite(values)]
            if finite.size:
                self.logger.record(f"checkpoint/{key}", float(finite.mean()))
        wall = time.perf_counter() - self.train_start
        self.logger.record("checkpoint/eval_share", self.eval_seconds / wall if wall > 0 else math.nan)
        self.logger.dump(self.num_timesteps)
        if self.verbose >= 1:
            rate = ""
            if not np.isnan(success).all():
                rate = f", success {np.nanmean(success):.0%}"
                if n_commanded and n_commanded < len(rows):  # some episodes were lane keeping only
                    rate += f" ({rate_commanded:.0%} of {n_commanded} commanded)"
                rate += f", collisions {np.nanmean(crashed):.0%}"
            print(f"Checkpoint {index}/{self.n_checkpoints} at {self.num_timesteps} steps: "
                  f"return {returns.mean():.2f} ± {returns.std():.2f}{rate}")  # fmt: skip

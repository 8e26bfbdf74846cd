"""
The comparison report of :mod:`~sb3_quadq.experiments.compare`: ``report.html``, ``report.md``, ``results.csv``,
``figures/*.png``.

- ``results.csv``: one row per algorithm × env × seed × checkpoint (means over the checkpoint's test episodes), with
  ``success_rate_commanded`` over the episodes in which the env's decision module issued its command and their
  number ``commanded_episodes`` (NaN for runs from before the ``commanded`` column).
- Per env: learning curves (mean test return per checkpoint, 95 % stratified-bootstrap CI over seeds) and success
  rate curves, against env steps and against train.py's training clock; rliable's performance profiles of the final
  returns and of the runs' success rates; the paper's Fig. 6 panels at each algorithm's last checkpoint (first
  seed); the final-performance table (success, collision and timeout rates with 95 % CIs) and how the final test
  episodes ended (the share of each termination reason: the failure modes behind the success rate).
- Final performance is measured on the last checkpoint's test episodes, which are the same scenarios for every run.
  rliable's score matrix is runs × tasks with the seeds as runs and the test scenarios as tasks: IQM and mean over
  all seed × scenario returns, 95 % CIs by stratified bootstrap (seeds resampled within each scenario), and the
  probability of improvement P(QuadQ > X), the chance that on a test scenario a QuadQ seed beats a seed of X
  (QuadQ-fast's seeds where it ran: the ablations and baselines are measured against it).
- The provenance: the commands, package versions, seeds and hardware.
"""

from __future__ import annotations

import html
import json
import time
import warnings
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from sb3_quadq import plots
from sb3_quadq.envs import ENV_IDS, default_reward_weights
from sb3_quadq.envs.lane_change import COMMAND_SIDES
from sb3_quadq.experiments.matrix import ENTRIES, RUN_FILE, Run, read_run_file, repository_config_path
from sb3_quadq.experiments.results import ending_shares, markdown
from sb3_quadq.provenance import code_commit, hardware, versions
from sb3_quadq.run_folder import SUMMARY_COLUMNS, RunFolder, checkpoint_summary

REPS = 2000  # bootstrap resamples
SUCCESS_THRESHOLD = 0.9  # "env steps to first reach 90 % success"
# results.csv columns: the means of :data:`SUMMARY_COLUMNS`, then the success over the episodes with the decision
# module's command (lane change: the others are lane keeping, a success for the zero action) and their number.
COMMANDED_COLUMNS = ("success_rate_commanded", "commanded_episodes")


# -- data ------------------------------------------------------------------------------------------------------------


def discover_runs(out: Path) -> list[Run]:
    """The runs with a ``run.json`` under ``OUT/runs``, in ``--algos`` order of :data:`ENTRIES`."""
    runs = []
    for record in sorted(out.glob(f"runs/*/*/seed*/{RUN_FILE}")):
        name, env, seed = record.parts[-4], record.parts[-3], record.parts[-2]
        if name in ENTRIES:
            runs.append(Run(name, env, int(seed.removeprefix("seed"))))
    return sorted(runs, key=run_order)


def run_order(run: Run) -> tuple[str, int, int]:
    """Env, then the order of :data:`ENTRIES`, then seed."""
    return run.env, list(ENTRIES).index(run.name), run.seed


def read_invocations(path: Path) -> list[dict[str, Any]]:
    """The ``compare`` invocations recorded in ``path`` (``OUT/invocations.jsonl``), oldest first; none without it."""
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


def planned_runs(out: Path) -> list[Run]:
    """The matrix of the last ``compare`` invocation on ``out`` (runs not started yet included), from its record; a run
    filed under another entry since (``archive --as``) is planned no more. The lines of plain train.py runs filed
    there (``archive FOLDER DEST --as``) plan nothing: they ran one run each."""
    invocations = [inv for inv in read_invocations(out / "invocations.jsonl") if inv.get("backend") != "train.py"]
    runs = set(invocations[-1].get("runs", []) if invocations else []) - refiled_runs(out)
    return [run for run in map(Run.parse, sorted(runs)) if run.name in ENTRIES]


def refiled_runs(out: Path) -> set[str]:
    """The runs that the runs in ``out`` were filed from (``run.json``'s ``filed_from`` chain)."""
    names = set()
    for run in discover_runs(out):
        origin = read_run_file(run, out).get("filed_from")
        while origin:
            names.update([origin["run"]] if "run" in origin else [])  # a train.py folder's run had no name
            origin = origin.get("filed_from")
    return names


def collect(out: Path) -> tuple[pd.DataFrame, pd.DataFrame, dict[Run, pd.DataFrame]]:
    """``results.csv`` rows, one row per run (status, timing) and each run's last-checkpoint episodes."""
    rows, run_rows, finals = [], [], {}
    runs = sorted(set(discover_runs(out)) | set(planned_runs(out)), key=run_order)
    for run in runs:
        record = read_run_file(run, out)
        folder = run.run_folder(out)
        state = folder.state if folder is not None else None
        timing = folder.timing if folder is not None else {}
        info = {"algo": run.name, "env": run.env, "seed": run.seed, "status": record.get("status", "not started"),
                "checkpoints": f"{state['completed']}/{state['n_checkpoints']}" if state else "0",
                "timesteps": state["timesteps"] if state else 0,
                # train.py's own clock sums every attempt up to its last checkpoint; run.json's misses killed attempts
                "wall_seconds": timing.get("wall_seconds", record.get("wall_seconds", np.nan)),
                "train_steps_per_s": folder.train_steps_per_s if folder is not None else np.nan,
                "eval_share": timing.get("eval_share", np.nan), "host": record.get("host"), "commit": record.get("commit"),
                "hardware": record.get("hardware"),
                "command": record.get("command", ""), "note": record.get("note", ""),
                **run_settings(run, record),
                "reward_weights": reward_weights(folder, run.env) if folder is not None else "default"}  # fmt: skip
        run_rows.append(info)
        checkpoints = folder.checkpoints() if state is not None else {}
        if not checkpoints:
            continue
        problem = folder.incomplete(checkpoints)
        if problem:  # scored on what is left it would move every statistic: excluded, and said so
            info["status"] = f"excluded: {problem}"
            continue
        for checkpoint, episodes in checkpoints.items():
            row = {"algo": run.name, "env": run.env, "seed": run.seed, "checkpoint": checkpoint,
                   "timesteps": int(episodes["timesteps"].iloc[0]), "train_seconds": _train_seconds(episodes),
                   **checkpoint_summary(episodes),
                   "wall_seconds": info["wall_seconds"], "train_steps_per_s": info["train_steps_per_s"]}  # fmt: skip
            rows.append(row)
        if info["status"] == "done":
            finals[run] = checkpoints[state["completed"]].sort_values("episode")
    return pd.DataFrame(rows), pd.DataFrame(run_rows), finals


def run_settings(run: Run, record: dict[str, Any]) -> dict[str, Any]:
    """The run's zoo config and budget (``"config"``: the config's own), from its ``run.json``; ``None`` for runs
    recorded without their settings."""
    settings = record.get("settings")
    if settings is None:
        return {"conf_file": None, "budget": None, "overrides": None}
    return {"conf_file": settings.get("conf_files", {}).get(ENTRIES[run.name].config_name),
            "budget": settings.get("n_timesteps") or "config",
            "overrides": json.dumps(settings.get("hyperparams") or [])}  # fmt: skip


def reward_weights(folder: RunFolder, env: str) -> str:
    """The reward weights a run trained and was tested with, as JSON; ``"default"`` where they are the env's own
    (Table 1's), as for envs without weights."""
    config = (folder.hyperparams(env).get("env_kwargs") or {}).get("config") or {}
    weights = config.get("reward_weights")
    if not weights:
        return "default"
    defaults = default_reward_weights(env) if env in ENV_IDS else {}
    merged = {**defaults, **weights}
    return "default" if merged == defaults else json.dumps(merged, sort_keys=True)


def other_reward_entries(env: str, runs: pd.DataFrame) -> set[str]:
    """The entries of ``env`` whose reward weights differ from the reference entry's: their returns are on another
    scale, so the return columns, P(X > algo) and the return curves and profile leave them out."""
    env_runs = runs[runs["env"] == env] if len(runs) else runs
    if env_runs.empty or "reward_weights" not in env_runs:
        return set()
    weights = env_runs.groupby("algo")["reward_weights"].first()
    reference = reference_entry(list(weights.index))
    reference_weights = weights.get(reference, "default")
    return {algo for algo, value in weights.items() if value != reference_weights}


def _column(episodes: pd.DataFrame, name: str) -> pd.Series:
    """A column of a checkpoint's episodes; NaN for run folders from before it was recorded."""
    return episodes[name] if name in episodes else pd.Series(np.nan, index=episodes.index)


def _train_seconds(episodes: pd.DataFrame) -> float:
    """train.py's training clock at the checkpoint."""
    return float(_column(episodes, "train_seconds").iloc[0])


def _reason_known(episodes: pd.DataFrame) -> pd.Series:
    """Episodes whose termination reason is a task outcome: only where the env reports success (a task of ours);
    elsewhere "truncated" is no failure."""
    return _column(episodes, "is_success").notna() & _column(episodes, "termination_reason").notna()


def _timeouts(episodes: pd.DataFrame) -> np.ndarray:
    """Episodes ended by the time limit (NaN where :func:`_reason_known` is not)."""
    return np.where(_reason_known(episodes), _column(episodes, "termination_reason") == "timeout", np.nan)


# Per-episode outcome indicators of the final table's rates (NaN where a run folder does not record them).
OUTCOMES = {
    "success": lambda episodes: _column(episodes, "is_success").astype(float),
    "collisions": lambda episodes: _column(episodes, "crashed").astype(float),
    "timeouts": _timeouts,
}


def score_matrix(finals: dict[Run, pd.DataFrame], env: str, algo: str, column: str = "return") -> np.ndarray | None:
    """
    A last-checkpoint quantity, seeds × scenarios (rows in seed order), or ``None`` when no run finished.

    :param column: the test return, or an outcome of :data:`OUTCOMES` (0/1 per episode)
    """
    runs = sorted((run for run in finals if run.env == env and run.name == algo), key=lambda r: r.seed)
    if not runs:
        return None
    n = min(len(finals[run]) for run in runs)  # the same scenarios: episode i is reset(seed=base + i) in every run
    values = [OUTCOMES[column](finals[run]) if column in OUTCOMES else finals[run][column] for run in runs]
    return np.stack([np.asarray(v, dtype=float)[:n] for v in values])


# -- statistics (rliable) --------------------------------------------------------------------------------------------


def final_estimates(scores: np.ndarray, seed: int = 0) -> dict[str, tuple[float, float, float]]:
    """IQM and mean of the final returns with 95 % stratified-bootstrap CIs: ``{name: (point, low, high)}``."""
    from rliable import library as rly
    from rliable import metrics

    def aggregate(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    points, intervals = _interval_estimates(rly, {"x": scores}, aggregate, reps=REPS,
                                                   seed=seed)  # fmt: skip
    return {name: (points["x"][i], intervals["x"][0][i], intervals["x"][1][i]) for i, name in enumerate(("iqm", "mean"))}


def mean_improvement_probability(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """
    rliable's ``metrics.probability_of_improvement``, vectorised over tasks.

    Per task, P(X > Y) is the Mann-Whitney U statistic over the runs divided by n_x · n_y (ties count ½), then the
    mean over tasks. rliable computes it with one ``scipy.stats.mannwhitneyu`` call per task, which for 100 test
    scenarios × 2000 bootstrap resamples × each baseline took tens of minutes; the values are the same
    (tests/test_compare.py checks it).
    """
    diff = scores_x[:, None, :] - scores_y[None, :, :]  # (n_x, n_y, tasks)
    return float(((diff > 0) + 0.5 * (diff == 0)).mean())


def probability_of_improvement(x: np.ndarray, y: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """P(X > Y) over the shared test scenarios, with its 95 % stratified-bootstrap CI."""
    from rliable import library as rly

    n = min(x.shape[1], y.shape[1])
    points, intervals = _interval_estimates(rly, {"pair": (x[:, :n], y[:, :n])}, mean_improvement_probability,
                                            reps=REPS, seed=seed)  # fmt: skip
    low, high = np.ravel(intervals["pair"])
    return float(points["pair"]), float(low), float(high)


def _interval_estimates(rly, *args, seed: int, **kwargs):
    """rliable's ``get_interval_estimates``, reproducible: its stratified bootstraps draw their resamples from NumPy's
    global generator (``np.random.choice``), not from the ``random_state`` they are given, so that is seeded here
    and restored afterwards."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch (under rliable) deprecates the RandomState that rliable passes it
            warnings.simplefilter("ignore", FutureWarning)
            return rly.get_interval_estimates(*args, random_state=np.random.RandomState(seed), **kwargs)
    finally:
        np.random.set_state(state)


def curve_estimates(curves: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-checkpoint mean over seeds and its 95 % bootstrap CI; ``curves`` is seeds × checkpoints."""
    from rliable import library as rly

    if curves.shape[0] < 2:
        return curves[0], curves[0], curves[0]
    points, intervals = _interval_estimates(rly, {"c": curves}, lambda x: x.mean(axis=0), reps=REPS,
                                                   seed=seed)  # fmt: skip
    return points["c"], intervals["c"][0], intervals["c"][1]


def steps_to_success(results: pd.DataFrame, threshold: float = SUCCESS_THRESHOLD, column: str = "timesteps") -> pd.Series:
    """Per seed, ``column`` (env steps, or ``"train_seconds"``: train.py's clock) at the first checkpoint with a success
    rate ≥ ``threshold`` (NaN if never)."""
    reached = results[results["success_rate"] >= threshold - 1e-9].sort_values("checkpoint")
    first = reached.groupby("seed")[column].first()
    return first.reindex(sorted(results["seed"].unique()))


# -- tables ----------------------------------------------------------------------------------------------------------


def reference_entry(algos: list[str]) -> str:
    """The entry the others are measured against by P(X > algo): QuadQ-fast when it ran (its ablations and the
    baselines are compared with it), else the paper's QuadQ."""
    return "quadq-fast" if "quadq-fast" in algos else "quadq"


def final_table(
    env: str, results: pd.DataFrame, runs: pd.DataFrame, finals: dict[Run, pd.DataFrame], other_reward: set[str] = frozenset()
) -> pd.DataFrame:
    """The final-performance table of one env, one row per algorithm (formatted strings); an entry in ``other_reward``
    (:func:`other_reward_entries`) is marked †, without return cells."""
    env_results, env_runs = results[results["env"] == env], runs[runs["env"] == env]
    algos = [name for name in ENTRIES if name in set(env_runs["algo"])]
    reference_algo = reference_entry(algos)
    reference = score_matrix(finals, env, reference_algo)
    improvement = f"P({ENTRIES[reference_algo].label} > algo) [95 % CI]"
    rows = []
    for algo in algos:
        scores = score_matrix(finals, env, algo)
        algo_runs = env_runs[env_runs["algo"] == algo]
        done = algo_runs[algo_runs["status"] == "done"]
        last = env_results[env_results["algo"] == algo].sort_values("checkpoint").groupby("seed").tail(1)
        last = last[last["seed"].isin(done["seed"])]
        row = {"algorithm": ENTRIES[algo].label + (" †" if algo in other_reward else ""),
               "runs done": f"{len(done)}/{len(algo_runs)}"}
        if algo in other_reward:
            scores = None  # returns of another reward: no return cells, no P(X > algo)
        if scores is not None:
            estimates = final_estimates(scores)
            row["IQM return [95 % CI]"] = _interval(*estimates["iqm"])
            row["mean return [95 % CI]"] = _interval(*estimates["mean"])
        rates = {name: score_matrix(finals, env, algo, name) for name in OUTCOMES}
        row["success [95 % CI]"] = _rate_cell(rates["success"], last["success_rate"].mean())
        row["success (commanded)"] = _commanded_cell(last)
        row["collisions [95 % CI]"] = _rate_cell(rates["collisions"], last["collision_rate"].mean())
        row["timeouts [95 % CI]"] = _rate_cell(rates["timeouts"], np.nan)
        row["RMS jerk [m/s³]"] = _number(last["rms_jerk"].mean(), 2)
        row["mean abs. long. / lat. acc. [m/s²]"] = (
            f"{_number(last['mean_abs_long_acc'].mean(), 2)} / {_number(last['mean_abs_lat_acc'].mean(), 2)}"
        )
        row["completion time [s]"] = _number(last["completion_time"].mean(), 1)
        if reference is not None and scores is not None and algo != reference_algo:
            row[improvement] = _interval(*probability_of_improvement(reference, scores), digits=2)
        else:
            row[improvement] = "–"
        finished = env_results[(env_results["algo"] == algo) & env_results["seed"].isin(done["seed"])]
        has_success = finished["success_rate"].notna().any()
        reached = steps_to_success(finished) if len(last) and has_success else pd.Series(dtype=float)
        row["steps to 90 % success"] = _reached_cell(reached, lambda steps: f"{steps:,.0f}")
        timed = "train_seconds" in finished and finished["train_seconds"].notna().all()
        minutes = steps_to_success(finished, column="train_seconds") / 60 if len(reached) and timed else pd.Series(dtype=float)
        row["train time to 90 % success [min]"] = _reached_cell(minutes, lambda m: f"{m:.1f}")
        row["wall-clock per run [min]"] = _number(done["wall_seconds"].mean() / 60, 1)
        row["train steps/s"] = _number(done["train_steps_per_s"].mean(), 0)
        rows.append(row)
    return pd.DataFrame(rows).fillna("–")  # an algorithm with no finished run has no final estimates yet


def _final_episodes(env: str, finals: dict[Run, pd.DataFrame]) -> pd.DataFrame:
    """The last-checkpoint test episodes of every finished run on ``env``, in run order, with the run's ``algorithm``
    label; a column some runs did not record is NaN for theirs."""
    frames = [finals[run].assign(algorithm=ENTRIES[run.name].label)
              for run in sorted((run for run in finals if run.env == env), key=run_order)]  # fmt: skip
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["algorithm"])


def endings_table(env: str, finals: dict[Run, pd.DataFrame]) -> pd.DataFrame | None:
    """
    How the last checkpoint's test episodes ended, per algorithm over its seeds × scenarios (%): the failure modes
    behind the success rate, by the env's ``termination_reason``. ``None`` where no run records the reasons of a task
    of ours (:func:`_reason_known`).
    """
    episodes = _final_episodes(env, finals)
    episodes = episodes[_reason_known(episodes)]
    if episodes.empty:
        return None
    shares = ending_shares(episodes, "algorithm")
    table = (100 * shares).map(lambda share: f"{share:.1f} %")
    table.insert(0, "episodes", episodes.groupby("algorithm", sort=False).size().reindex(shares.index))
    return table.rename_axis("algorithm").reset_index().rename_axis(None, axis=1)


#: The lane change's ``command`` column (``LaneChangeEnv.command``) by the side the decision module chose.
SIDES = {float(command): side for side, command in COMMAND_SIDES.items()}


def sides_table(env: str, finals: dict[Run, pd.DataFrame]) -> pd.DataFrame | None:
    """
    Success of the last checkpoint's commanded test episodes by the side the decision module chose, per algorithm over
    its seeds × scenarios: a policy that has learned the change to one side only shows here. ``None`` where no run
    records a change to both sides (the merge, runs from before the ``command`` column).
    """
    episodes = _final_episodes(env, finals)
    episodes = pd.DataFrame({"algorithm": episodes["algorithm"], "side": _column(episodes, "command").map(SIDES),
                             "success": _column(episodes, "is_success").astype(float)}).dropna()  # fmt: skip
    if set(episodes["side"]) != set(SIDES.values()):
        return None
    rows = []
    for algorithm, group in episodes.groupby("algorithm", sort=False):
        row = {"algorithm": algorithm}
        for side in SIDES.values():
            success = group.loc[group["side"] == side, "success"]
            row[f"{side} changes"] = len(success)
            row[f"success {side}"] = _percent(success.mean()) if len(success) else "–"
        rows.append(row)
    return pd.DataFrame(rows)


def _reached_cell(reached: pd.Series, number) -> str:
    """The median over the seeds that reached the threshold and how many did, ``"27,500 (4/5 seeds)"``."""
    if reached.empty:
        return "–"
    if not reached.notna().any():
        return f"not reached (0/{len(reached)} seeds)"
    return f"{number(reached.median())} ({reached.notna().sum()}/{len(reached)} seeds)"


def _rate_cell(indicators: np.ndarray | None, fallback: float) -> str:
    """A rate over seeds × scenarios with its 95 % stratified-bootstrap CI, ``"75 % [50, 100]"``; the plain mean of
    unfinished runs' last checkpoints (``fallback``) where no run finished, '–' where neither is known."""
    if indicators is None or np.isnan(indicators).any():
        return _percent(fallback)
    point, low, high = final_estimates(indicators)["mean"]
    return f"{100 * point:.0f} % [{100 * low:.0f}, {100 * high:.0f}]"


def _commanded_cell(last: pd.DataFrame) -> str:
    """Success over the commanded last-checkpoint episodes of all seeds pooled, ``"98 % (465/500)"``; '–' if unknown."""
    known = last[last["commanded_episodes"].notna()] if "commanded_episodes" in last else last.iloc[:0]
    if known.empty:
        return "–"
    count = known["commanded_episodes"].sum()
    successes = (known["success_rate_commanded"].fillna(0.0) * known["commanded_episodes"]).sum()
    rate = "–" if count == 0 else f"{100 * successes / count:.0f} %"
    return f"{rate} ({count:.0f}/{known['episodes'].sum():.0f})"


def _interval(point: float, low: float, high: float, digits: int = 1) -> str:
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _percent(value: float) -> str:
    return "–" if pd.isna(value) else f"{100 * value:.0f} %"


def _number(value: float, digits: int) -> str:
    return "–" if pd.isna(value) else f"{value:,.{digits}f}"


# -- figures ---------------------------------------------------------------------------------------------------------


def plot_curves(env: str, results: pd.DataFrame, path: Path, other_reward: set[str] = frozenset()) -> Path:
    """
    Mean test return and success rate per checkpoint, one line per algorithm, 95 % CI over seeds shaded: against
    env steps (sample efficiency) and against train.py's training clock (time efficiency, the evaluation excluded;
    each checkpoint at the mean over seeds of its time). Entries in ``other_reward`` have success curves only.
    """
    fig, axes = plt.subplots(2, 2, figsize=(13, 9.2))
    env_results = results[results["env"] == env]
    # An env without a success measure (e.g. Pendulum-v1) has return curves only.
    panels = [(0, "return_mean", 1.0, "mean test return")]
    if env_results["success_rate"].notna().any():
        panels.append((1, "success_rate", 100.0, "% of test episodes"))
    else:
        for ax in axes[:, 1]:
            ax.text(0.5, 0.5, f"{env} reports no success", ha="center", va="center", transform=ax.transAxes)
    timed = "train_seconds" in env_results and env_results["train_seconds"].notna().any()
    if not timed:
        for ax in axes[1]:
            ax.text(0.5, 0.5, "no training clock in these run folders (made before it was recorded)", ha="center",
                    va="center", transform=ax.transAxes)  # fmt: skip
    for algo in [name for name in ENTRIES if name in set(env_results["algo"])]:
        rows = env_results[env_results["algo"] == algo]
        # Checkpoints every seed reached, so each point averages the same seeds.
        table = rows.pivot_table(index="seed", columns="timesteps", values=[column for _, column, _, _ in panels])
        table = table.dropna(axis=1)
        if table.empty:
            continue
        steps = table["return_mean"].columns.to_numpy()
        minutes = None
        if timed:
            clock = rows.pivot_table(index="seed", columns="timesteps", values="train_seconds").reindex(columns=steps)
            minutes = clock.mean(axis=0).to_numpy() / 60
        label = f"{ENTRIES[algo].label} ({len(table)} seed{'s' if len(table) != 1 else ''})"
        for col, column, scale, _ in panels:
            if column == "return_mean" and algo in other_reward:
                continue
            mean, low, high = curve_estimates(scale * table[column].to_numpy())
            for ax, x in ((axes[0, col], steps), (axes[1, col], minutes)):
                if x is None or np.isnan(x).all():
                    continue
                (line,) = ax.plot(x, mean, marker="o", ms=3, label=label)
                ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2)
    _label_curves(axes)
    fig.suptitle(f"{env}: learning curves in env steps and in time")
    fig.tight_layout()
    return _save(fig, path)


def _label_curves(axes: np.ndarray) -> None:
    for col, what, ylabel in ((0, "Mean test return", "mean test return"), (1, "Success rate", "% of test episodes")):
        axes[0, col].set(title=f"{what} per checkpoint (95 % CI over seeds)", xlabel="training steps", ylabel=ylabel)
        axes[1, col].set(title=f"{what} against training wall-clock", xlabel="training wall-clock [min] (train.py)",
                         ylabel=ylabel)  # fmt: skip
    for ax in axes[:, 1]:
        ax.set_ylim(-2, 102)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")


def plot_profiles(
    env: str, finals: dict[Run, pd.DataFrame], path: Path, seed: int = 0, other_reward: set[str] = frozenset()
) -> Path | None:
    """
    rliable's performance profiles at the last checkpoint: the fraction of seed × scenario episodes whose test return
    exceeds τ (entries in ``other_reward`` left out), and the fraction of runs whose success rate exceeds τ; 95 %
    stratified-bootstrap CIs shaded.
    """
    from rliable import library as rly
    from rliable import plot_utils

    algos = [name for name in ENTRIES if score_matrix(finals, env, name) is not None]
    if not algos:
        return None
    returns = {ENTRIES[a].label: score_matrix(finals, env, a) for a in algos if a not in other_reward}
    successes = {ENTRIES[a].label: score_matrix(finals, env, a, "success") for a in algos}
    successes = {label: s.mean(axis=1, keepdims=True) for label, s in successes.items() if not np.isnan(s).any()}
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
    profiles = []
    if returns:
        everything = np.concatenate([r.ravel() for r in returns.values()])
        profiles.append((axes[0], returns, np.linspace(everything.min(), everything.max(), 101), "test return (τ)",
                         "fraction of episodes with return > τ"))  # fmt: skip
    if successes:
        profiles.append((axes[1], successes, np.linspace(0, 1, 101), "success rate of a run (τ)",
                         "fraction of runs with success > τ"))  # fmt: skip
    else:
        axes[1].text(0.5, 0.5, f"{env} reports no success", ha="center", va="center", transform=axes[1].transAxes)
    for ax, scores, taus, xlabel, ylabel in profiles:
        points, intervals = _interval_estimates(rly, scores, lambda x, t=taus: rly.score_distributions(x, t), reps=REPS,
                                                seed=seed)  # fmt: skip
        plot_utils.plot_performance_profiles(points, taus, performance_profile_cis=intervals, ax=ax, xlabel=xlabel,
                                             ylabel=ylabel, labelsize="medium", ticklabelsize="small")  # fmt: skip
        ax.legend(ax.lines, list(scores), fontsize="small")  # the lines, not their CI bands
    axes[0].set_title("Performance profile of the final test returns")
    axes[1].set_title("Success-rate profile over runs (last checkpoint)")
    fig.suptitle(f"{env}: performance profiles (rliable; 95 % CI over seeds)")
    fig.tight_layout()
    return _save(fig, path)


def plot_last_checkpoints(env: str, out: Path, runs: list[Run], path: Path) -> Path | None:
    """The paper's Fig. 6 panel of each algorithm's last checkpoint (its first seed), side by side."""
    figure = plots.task_figure(env)
    if figure is None:
        return None
    panels = []
    for name in [n for n in ENTRIES if any(r.name == n and r.env == env for r in runs)]:
        run = min((r for r in runs if r.name == name and r.env == env), key=lambda r: r.seed)
        folder = run.run_folder(out)
        traces = folder.traces() if folder is not None else pd.DataFrame()
        if not traces.empty:
            panels.append((run, traces[traces["checkpoint"] == traces["checkpoint"].max()]))
    if not panels:
        return None
    n_cols = min(3, len(panels))
    n_rows = -(-len(panels) // n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(6.2 * n_cols, (figure.height + 0.2) * n_rows), squeeze=False,
                             sharey=True)  # fmt: skip
    for i, (ax, (run, traces)) in enumerate(zip(axes.flat, panels, strict=False)):
        figure.draw(traces, ax, f"{ENTRIES[run.name].label}, seed {run.seed}, {int(traces['timesteps'].iloc[0]):,} steps")
        if i and figure.one_legend:  # the same test episodes in every panel: one legend says which colour is which
            ax.get_legend().remove()
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    fig.suptitle(f"{env}: {figure.what} at the last checkpoint (paper Fig. 6)")
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- provenance ------------------------------------------------------------------------------------------------------


def provenance(out: Path) -> dict[str, Any]:
    return {
        "versions": versions(),
        "git_commit": code_commit(),
        "hardware": hardware(),
        "invocations": read_invocations(out / "invocations.jsonl"),
        "written": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }


# -- the report ------------------------------------------------------------------------------------------------------


def write_report(out: str | Path) -> list[Path]:
    """Write ``results.csv``, ``figures/*.png``, ``report.md`` and ``report.html`` in ``out``; returns the files."""
    out = Path(out)
    results, runs, finals = collect(out)
    all_runs = discover_runs(out)
    if results.empty:
        results = pd.DataFrame(columns=["algo", "env", "seed", "checkpoint", "timesteps", "episodes", *SUMMARY_COLUMNS,
                                        *COMMANDED_COLUMNS])  # fmt: skip
    results.to_csv(out / "results.csv", index=False)
    written = [out / "results.csv"]
    sections = []
    for env in sorted(set(runs["env"])) if len(runs) else []:
        figures = []
        other_reward = other_reward_entries(env, runs)
        if (results["env"] == env).any():
            figures.append(plot_curves(env, results, out / "figures" / f"{env}_curves.png", other_reward))
        profiles = plot_profiles(env, finals, out / "figures" / f"{env}_profiles.png", other_reward=other_reward)
        fig6 = plot_last_checkpoints(env, out, [r for r in all_runs if r in finals], out / "figures" / f"{env}_fig6.png")
        figures += [figure for figure in (profiles, fig6) if figure is not None]
        written += figures
        tables = final_table(env, results, runs, finals, other_reward), endings_table(env, finals), sides_table(env, finals)
        sections.append((env, *tables, [p.relative_to(out) for p in figures]))
    info = provenance(out)
    (out / "provenance.json").write_text(json.dumps(info, indent=2, default=str))
    (out / "report.md").write_text(render_markdown(sections, runs, info))
    (out / "report.html").write_text(render_html(sections, runs, info))
    return [*written, out / "provenance.json", out / "report.md", out / "report.html"]


def settings_lines(info: dict[str, Any], runs: pd.DataFrame) -> list[str]:
    settings = info["invocations"][-1]["settings"] if info["invocations"] else {}
    started = started_runs(runs)
    started = started[started["budget"].notna()] if len(started) else started
    # From the runs' own records: a folder filled by several invocations has the budgets and configs of all of them.
    recorded = set(started.get("budget", []))
    budgets = [str(b) for b in sorted({int(b) for b in recorded - {"config"}})]  # numeric order, not string order
    budgets += ["each zoo config's n_timesteps"] if "config" in recorded else []
    if not budgets:
        budgets = [str(settings.get("n_timesteps") or "each zoo config's n_timesteps")]
    same = "the same for every algorithm" if len(budgets) == 1 else "each run's in its command"
    configs = conf_files_used(settings, started)
    lines = [
        f"Budget: {' / '.join(budgets)} env steps per run, {same}; {settings.get('n_checkpoints', '?')} "
        f"checkpoints × {settings.get('checkpoint_episodes', '?')} deterministic test episodes (the same scenarios "
        "in every run).",
        seeds_line(runs),
        *excluded_lines(runs),
        "Zoo configs: " + ", ".join(f"`{path}` ({', '.join(names)})" for path, names in configs.items()) + ".",
    ]
    if len(runs) and "reward_weights" in runs:
        weights = runs.groupby(["algo", "env"], sort=False)["reward_weights"].first()
        lines += [f"Reward weights of {ENTRIES[algo].label} on {env}: `{value}` (entries not listed: the env's, Table 1's)."
                  for (algo, env), value in weights.items() if value != "default"]  # fmt: skip
    lines += overrides_lines(settings, started)
    return lines


def overrides_lines(settings: dict[str, Any], started: pd.DataFrame) -> list[str]:
    """compare's ``--hyperparams``: from the runs' own records (a folder filled by several invocations may hold runs
    made with and without them); without such records, the last invocation's."""
    recorded = set(started["overrides"].dropna()) if len(started) and "overrides" in started else set()
    if not recorded:
        recorded = {json.dumps(settings.get("hyperparams") or [])}
    if recorded == {"[]"}:
        return []
    if len(recorded) == 1:
        return ["Overrides for every run (`-params`): " + ", ".join(f"`{h}`" for h in json.loads(recorded.pop())) + "."]
    return ["Overrides (`-params`) differ between the runs: each run's are in its command (runs table)."]


def seeds_line(runs: pd.DataFrame) -> str:
    """The seeds of the matrix and, mid-study, the seeds the tables hold (only finished runs enter them)."""
    if not len(runs):
        return "Seeds: –. Runs: 0 finished of 0."
    done = runs[runs["status"] == "done"]
    listed = ", ".join(str(s) for s in sorted(runs["seed"].unique()))
    finished = ", ".join(str(s) for s in sorted(done["seed"].unique())) or "none"
    line = f"Seeds: {listed}. Runs: {len(done)} finished of {len(runs)}."
    if done["seed"].nunique() < runs["seed"].nunique():
        line += f" The tables and figures hold the finished runs only: seeds {finished}."
    return line


def started_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """The runs that have a ``run.json`` (finished, running, stopped or excluded)."""
    return runs[runs["status"] != "not started"] if len(runs) else runs


def conf_files_used(settings: dict[str, Any], started: pd.DataFrame) -> dict[str, list[str]]:
    """Each zoo config of the started runs (from their ``run.json``: a folder filled by several invocations has the
    configs of all of them) with the entries that ran it; without such runs, the last invocation's."""
    if started.empty:
        return {repository_config_path(path): [name] for name, path in settings.get("conf_files", {}).items()}
    used: dict[str, list[str]] = {}
    for algo, path in started[started["conf_file"].notna()][["algo", "conf_file"]].drop_duplicates().itertuples(index=False):
        names = used.setdefault(repository_config_path(path), [])
        names += [algo] if algo not in names else []
    return used


def excluded_lines(runs: pd.DataFrame) -> list[str]:
    """One line per run left out because its test results are incomplete (``RunFolder.incomplete``)."""
    excluded = runs[runs["status"].astype(str).str.startswith("excluded")] if len(runs) else runs
    return [f"Excluded from every table and figure: {r.algo} on {r.env}, seed {r.seed}: {r.status.removeprefix('excluded: ')}."
            for r in excluded.itertuples()]  # fmt: skip


def code_lines(info: dict[str, Any], runs: pd.DataFrame) -> list[str]:
    """Which sb3-quadq commits and machines trained the runs (from their ``run.json``) and which commit wrote the
    report: float rounding differs between CPUs (AVX-512 or not), so seeded runs repeat exactly only on alike ones."""
    started = started_runs(runs)
    commits = started["commit"].fillna("").value_counts() if len(started) else pd.Series(dtype=int)
    used = "; ".join(f"`{commit}` ({count} runs)" if commit else f"not recorded in run.json ({count} runs)"
                     for commit, count in commits.items()) or "–"  # fmt: skip
    machines = started["hardware"].fillna("").value_counts() if len(started) and "hardware" in started else pd.Series()
    trained_on = "; ".join(f"{machine} ({count} runs)" if machine else f"not recorded in run.json ({count} runs)"
                           for machine, count in machines.items()) or "–"  # fmt: skip
    return [f"Code that trained the runs: sb3-quadq {used}",
            f"Machines that trained the runs (each run's last attempt): {trained_on}",
            f"Report written by sb3-quadq `{info['git_commit'] or 'unknown (not a git checkout)'}`"]  # fmt: skip


def report_title(runs: pd.DataFrame) -> str:
    """What the report compares, from its entries: "QuadQ-fast and its ablations against QuadQ and SAC"."""
    names = [name for name in ENTRIES if len(runs) and name in set(runs["algo"])]
    if not names:
        return "Comparison report"
    reference = reference_entry(names) if reference_entry(names) in names else names[0]
    label = ENTRIES[reference].label
    ablations = [n for n in names if n != reference and ENTRIES[n].label.startswith(f"{label},")]
    others = [ENTRIES[n].label for n in names if n != reference and n not in ablations]
    title = f"{label} and its ablations" if ablations else label
    if others:
        separator = "; " if any("," in other for other in others) else ", "  # labels such as "SAC, γ 0.99" stay whole
        title += " against " + (f"{separator.join(others[:-1])} and {others[-1]}" if len(others) > 1 else others[0])
    return title


def render_markdown(sections: list, runs: pd.DataFrame, info: dict[str, Any]) -> str:
    parts = [f"# {report_title(runs)}", "", *[f"- {line}" for line in settings_lines(info, runs)], "",
             _STATISTICS_NOTE, ""]  # fmt: skip
    for env, table, endings, sides, figures in sections:
        parts += [f"## {env}", "", markdown(table), ""]
        if endings is not None:
            parts += [_ENDINGS_NOTE, "", markdown(endings), ""]
        if sides is not None:
            parts += [_SIDES_NOTE, "", markdown(sides), ""]
        parts += [f"![{env} {path.stem}]({path.as_posix()})" for path in figures] + [""]
    parts += ["## Reproducing", "", "Commands (in order):", ""]
    parts += [f"    {inv['command']}" for inv in info["invocations"]] + [""]
    parts += ["Each run's train.py command is in its `runs/<algo>/<env>/seed<S>/run.json` and in the table below.", ""]
    parts += [f"- {line}" for line in code_lines(info, runs)]
    parts += [f"- Hardware: {info['hardware']}", "- Versions: " + ", ".join(f"{k} {v}" for k, v in info["versions"].items())]
    parts += [f"- Written: {info['written']}", "", "### Runs", ""]
    parts += [markdown(run_table(runs)), ""]
    return "\n".join(parts)


_STATISTICS_NOTE = (
    "Final performance is the last checkpoint's test episodes. IQM / mean of the test return with 95 % stratified-"
    "bootstrap CIs (rliable; runs = seeds, tasks = the shared test scenarios); P(X > algo) is rliable's "
    "probability of improvement over the same scenarios, X being QuadQ-fast where it ran and else QuadQ. Success, "
    "collision and timeout rates are means over the "
    "seed × scenario episodes with 95 % stratified-bootstrap CIs (seeds resampled within each scenario); RMS jerk, "
    "accelerations and completion time (successful episodes) are means over seeds of the last checkpoint; the "
    "performance profiles are rliable's: the fraction of those episodes whose return exceeds τ, and the fraction of "
    "runs whose success rate exceeds τ. Curves in time use train.py's clock of the training (evaluation excluded), "
    "each checkpoint at the mean of its seeds' times. Success (commanded) counts only the "
    "episodes in which the decision module issued its command (all seeds pooled; commanded / all episodes in brackets), "
    "since a lane change without a command is a success for a do-nothing policy; steps to 90 % success (and train time to it, "
    "train.py's clock) is the first checkpoint at or above 90 %, a later dip not counted, median over the seeds that "
    "reached it. Learning-curve bands are 95 % bootstrap CIs over seeds. "
    "An entry marked † trained and was tested with other reward weights than X (listed above): its returns are on another "
    "scale, so it has no return cells, no P(X > algo), no return curve and no return profile; compare it by the rates, "
    "the RMS jerk and the completion time, which do not depend on the weights."
)


_ENDINGS_NOTE = (
    "How the last checkpoint's test episodes ended (the env's termination reason; share of each algorithm's seed × "
    "scenario episodes, finished runs):"
)
_SIDES_NOTE = (
    "Success of the last checkpoint's commanded test episodes by the side the decision module chose (each algorithm's "
    "seed × scenario episodes pooled, finished runs; runs from before the episodes' command column are left out):"
)


def run_table(runs: pd.DataFrame, markdown: bool = True) -> pd.DataFrame:
    if runs.empty:
        return pd.DataFrame(columns=["algo", "env", "seed", "status"])
    table = runs[["algo", "env", "seed", "status", "checkpoints", "timesteps", "wall_seconds", "train_steps_per_s", "host",
                  "command"]].copy()  # fmt: skip
    table["wall_seconds"] = (table["wall_seconds"] / 60).map(lambda v: _number(v, 1))
    table["train_steps_per_s"] = table["train_steps_per_s"].map(lambda v: _number(v, 0))
    table["command"] = table["command"].map(lambda c: f"`{c}`" if c and markdown else c)
    if runs["note"].fillna("").astype(bool).any():  # run.json's own note, e.g. why a run was moved to its entry
        table["note"] = runs["note"].fillna("")
    return table.rename(columns={"wall_seconds": "wall-clock [min]", "train_steps_per_s": "train steps/s"})


def render_html(sections: list, runs: pd.DataFrame, info: dict[str, Any]) -> str:
    body = [f"<h1>{html.escape(report_title(runs))}</h1>", "<ul>"]
    body += [f"<li>{_inline_code(html.escape(line))}</li>" for line in settings_lines(info, runs)] + ["</ul>"]
    body += [f"<p class='note'>{html.escape(_STATISTICS_NOTE)}</p>"]
    for env, table, endings, sides, figures in sections:
        body += [f"<h2>{html.escape(env)}</h2>", table.to_html(index=False, border=0, classes="results")]
        if endings is not None:
            body += [f"<p>{html.escape(_ENDINGS_NOTE)}</p>", endings.to_html(index=False, border=0, classes="results")]
        if sides is not None:
            body += [f"<p>{html.escape(_SIDES_NOTE)}</p>", sides.to_html(index=False, border=0, classes="results")]
        body += [f"<figure><img src='{path.as_posix()}' alt='{html.escape(env)} {path.stem}'></figure>" for path in figures]
    body += ["<h2>Reproducing</h2>", "<p>Commands (in order):</p>"]
    body += [f"<pre>{html.escape(inv['command'])}</pre>" for inv in info["invocations"]]
    body += ["<ul>", *[f"<li>{_inline_code(html.escape(line))}</li>" for line in code_lines(info, runs)],
             f"<li>Hardware: {html.escape(info['hardware'])}</li>",
             "<li>Versions: " + html.escape(", ".join(f"{k} {v}" for k, v in info["versions"].items())) + "</li>",
             f"<li>Written: {html.escape(info['written'])}</li>", "</ul>", "<h3>Runs</h3>",
             run_table(runs, markdown=False).to_html(index=False, border=0, classes="runs")]  # fmt: skip
    return _HTML.format(body="\n".join(body))


def _inline_code(text: str) -> str:
    parts = text.split("`")
    return "".join(f"<code>{part}</code>" if i % 2 else part for i, part in enumerate(parts))


_HTML = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>QuadQ comparison report</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1400px; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }}
th, td {{ border-bottom: 1px solid #ccc; padding: 4px 8px; text-align: left; vertical-align: top; }}
th {{ background: #f0f0f0; }}
table.runs td:last-child {{ font-family: monospace; font-size: 0.8em; }}
img {{ max-width: 100%; }}
pre {{ background: #f6f6f6; padding: 0.5em; white-space: pre-wrap; }}
.note {{ color: #555; }}
</style></head>
<body>
{body}
</body></html>
"""

"""
QuadQ against DDPG, TD3 and SAC, side by side: one command runs the matrix and writes the report.

    python -m sb3_quadq.experiments.compare --algos quadq ddpg td3 sac quadq-mlp quadq-no-pretrain \\
        --envs RampMerge-v1 LaneChange-v0 --seeds 0 1 2 --out reports/NAME

Every run is a ``train.py`` run with the committed zoo config of its entry (``zoo_configs/<algo>.yml``, or the
entry's own, e.g. ``zoo_configs/quadq_fast.yml``; ``--conf-file NAME=PATH`` picks another), the same budget for every
algorithm (the config's, or ``--n-timesteps``) and the checkpoint evaluation (``--n-checkpoints`` ×
``--checkpoint-episodes``). Its folder, ``OUT/runs/<algo>/<env>/seed<S>/<zoo algo>/<env>_1``, is a normal train.py
log folder; ``OUT/runs/<algo>/<env>/seed<S>/run.json`` records its command and status.

Ablations of QuadQ are entries of ``--algos``: ``quadq-mlp`` (the plain MLP action network, i.e. NAF) and
``quadq-no-pretrain`` (``pretrain_steps: 0``); both start from QuadQ's config. ``quadq-tuned`` runs
``zoo_configs/quadq_tuned.yml`` (γ 0.99, a large buffer, linear learning-rate decay). ``quadq-fast`` is QuadQ with the
sample-efficiency options on (``zoo_configs/quadq_fast.yml``), and each of ``quadq-fast-no-nstep``,
``quadq-fast-no-twin`` and ``quadq-fast-1-gradient-step`` turns one of them off, and ``quadq-fast-constant-noise``
(on the merge) or ``quadq-fast-noise-decay`` (on the lane change) swaps the task's noise schedule for the other's;
``quadq-fast-smooth`` adds the comfort option ``mu_smoothness_coef`` (λ_T 0.3) to them; ``quadq-fast-sighted`` gives
the heads back the ego's last action (the fifth option off); ``quadq-fast-hard-target``, ``quadq-fast-3-step`` and
``quadq-fast-hard-target-3-step`` turn off the merge's Polyak targets, its 10-step returns or both (on the lane
change, which has neither, they are quadq-fast); ``quadq-fast-batch-256`` is a lever tried and not adopted
(batch 256); ``quadq-fast-hard-target-3-step-sighted`` and ``quadq-fast-hard-target-3-step-batch-256`` are those two
as they were measured on the merge before its Polyak targets and 10-step returns. ``quadq-fast-lateral-0.15`` and
``quadq-fast-lateral-0.25`` train and test with the reward's lateral-deviation weight w_s2 raised from Table 1's 0.05
(the env's ``reward_weights``; a pilot on ``LaneChangeJoint-v0``). ``quadq-fast-penalty-300`` trains and tests
``RampMergeJoint-v0`` with every failure ending at -300 instead of -100 (offroad -200), and
``quadq-fast-lateral-0.25-penalty-300`` with w_s2 0.25 as well.
``ddpg-gamma-0.99``, ``td3-gamma-0.99`` and ``sac-gamma-0.99`` are the baselines' committed configs at QuadQ's
discount, γ = 0.99 (their lane-change and ramp-merge configs have 0.95; the joint tasks' already 0.99).

Rerunning the same command skips finished runs and retries the others: an interrupted run resumes from its last
checkpoint (``train.py --resume``), a run with no checkpoint starts over. One failing run does not stop the others.
Ctrl-C stops the running trainings (each runs in its own session, so they resume from their last checkpoint) and
starts no queued run; the command then exits with 130.
``--report-only`` re-renders the report (:mod:`sb3_quadq.experiments.report`) from the runs in ``OUT``.
``python -m sb3_quadq.experiments.archive OUT DEST`` keeps the finished runs without their models (to commit them, and
to restore them into another folder and add runs to the study); a restored run counts as finished when its settings
match, its zoo config compared by its path from ``zoo_configs/`` on (the checkout may be elsewhere). A finished run
whose recorded hyperparameters (``config.yml``) are not what its config entry and ``-params`` give now (the file was
edited since) is an error, not reused: move it to an entry that describes it, or use another ``OUT``.

Runs go to a local pool of ``--n-jobs`` processes (one torch thread each), or with ``--backend ray`` to a Ray cluster
(``--address``, default: a local Ray instance) as tasks of one CPU each. With several machines ``OUT`` must be a
folder that every Ray node sees at the same path (a shared file system).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import inspect
import json
import os
import shlex
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from rl_zoo3.utils import ALGOS, StoreDict

from sb3_quadq.experiments import processes, report
from sb3_quadq.experiments.matrix import ENTRIES, RUN_FILE, Entry, Run, read_run_file, repository_config_path
from sb3_quadq.provenance import code_commit, hardware
from sb3_quadq.run_folder import RunFolder
from sb3_quadq.zoo import config_dir, default_config_file, register

__all__ = ["ENTRIES", "RUN_FILE", "Entry", "Run", "Settings", "code_commit", "main", "read_run_file"]

TRAIN_LOG = "train.log"
PROGRESS_INTERVAL = 30.0  # [s] between progress lines while nothing changes


@dataclass
class Settings:
    """What every run of the matrix shares; a finished run made with other settings is not reused."""

    n_timesteps: int | None
    n_checkpoints: int
    checkpoint_episodes: int
    conf_files: dict[str, str]
    hyperparams: list[str]

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# -- the command of one run ------------------------------------------------------------------------------------------


def config_entry(conf_file: Path, env: str) -> dict[str, Any]:
    config = yaml.safe_load(conf_file.read_text()) or {}
    if env not in config:
        raise ValueError(f"{conf_file} has no entry for {env!r} (entries: {sorted(config)})")
    return config[env]


def hyperparam_args(run: Run, conf_file: Path, common: list[str]) -> list[str]:
    """``-params`` of the run: the shared ``--hyperparams``, then the entry's own changes."""
    params = list(common)
    params += [f"{key}:{value!r}" for key, value in run.entry.overrides.items()]
    if run.entry.policy_kwargs:
        base = config_entry(conf_file, run.env).get("policy_kwargs") or "dict()"
        extra = ", ".join(f"{key}={value!r}" for key, value in run.entry.policy_kwargs.items())
        params.append(f"policy_kwargs:dict({base}, {extra})")  # the entry's keys replace the config's
    return ["-params", *params] if params else []


def train_args(run: Run, out: Path, settings: Settings, resume: Path | None = None) -> list[str]:
    """train.py's arguments for a run."""
    conf_file = Path(settings.conf_files[run.entry.config_name])
    command = ["--algo", run.entry.algo, "--env", run.env,
               "--seed", str(run.seed), "-f", str(run.log_folder(out)), "--conf-file", str(conf_file),
               "--num-threads", "1", "--n-checkpoints", str(settings.n_checkpoints),
               "--checkpoint-episodes", str(settings.checkpoint_episodes), "--log-interval", "-1"]  # fmt: skip
    if settings.n_timesteps is not None:
        command += ["-n", str(settings.n_timesteps)]
    command += hyperparam_args(run, conf_file, settings.hyperparams)
    if resume is not None:
        command += ["--resume", str(resume)]
    return command


def train_command(run: Run, out: Path, settings: Settings, resume: Path | None = None) -> list[str]:
    """The train.py command line of a run."""
    return processes.training_command(train_args(run, out, settings, resume))


def is_finished(run: Run, out: Path, settings: Settings) -> bool:
    record = read_run_file(run, out)
    if record.get("status") != "done":
        return False
    if settings_of(run, record.get("settings")) != settings_of(run, settings.as_dict()):
        raise SystemExit(
            f"compare: error: {run} in {out} was run with {record.get('settings')}, not {settings.as_dict()}; "
            "use another --out or delete that run folder"
        )
    changed = changed_hyperparams(run, out, settings)
    if changed:  # same config path, other content: reusing the run would report it under settings it never had
        raise SystemExit(
            f"compare: error: {run} in {out} was trained with other hyperparameters than "
            f"{settings.conf_files[run.entry.config_name]} and its entry give now ({'; '.join(changed)}); "
            "use another --out, or file that run under an entry that describes it (python -m "
            "sb3_quadq.experiments.archive SRC DEST --as ENTRY --note WHY)"
        )
    return True


def expected_hyperparams(run: Run, settings: Settings) -> dict[str, Any]:
    """The hyperparameters train.py records in ``config.yml`` for ``run``: its config entry, ``-params`` applied."""
    conf_file = Path(settings.conf_files[run.entry.config_name])
    hyperparams = config_entry(conf_file, run.env)
    hyperparams.update(evaluate_params(hyperparam_args(run, conf_file, settings.hyperparams)[1:]))
    return hyperparams


def evaluate_params(items: list[str]) -> dict[str, Any]:
    """``KEY:VALUE`` items evaluated as train.py evaluates its ``-params`` (RL Zoo's ``StoreDict``)."""
    parser = argparse.ArgumentParser()
    parser.add_argument("-params", nargs="+", action=StoreDict, default={})
    return parser.parse_args(["-params", *items]).params if items else {}


def changed_hyperparams(run: Run, out: Path, settings: Settings, run_folder: RunFolder | None = None) -> list[str]:
    """How the hyperparameters recorded by a run differ from what ``settings`` give it now (``KEY recorded -> now``);
    ``run_folder``: the train.py folder to read them from, if not ``run``'s in ``out``."""
    run_folder = run.run_folder(out) if run_folder is None else run_folder
    if run_folder is None:
        return []
    return run_folder.changed_hyperparams(run.env, expected_hyperparams(run, settings), algorithm_defaults(run.entry.algo))


def algorithm_defaults(algo: str) -> dict[str, Any]:
    """The constructor defaults of a zoo algorithm (``"quadq"``, ``"sac"``, ...)."""
    register()
    parameters = inspect.signature(ALGOS[algo]).parameters.values()
    return {p.name: p.default for p in parameters if p.default is not inspect.Parameter.empty}


def settings_of(run: Run, settings: dict[str, Any] | None) -> dict[str, Any] | None:
    """What of ``settings`` made ``run``: the shared settings and the run's own config, named from its ``zoo_configs``
    folder on. So a finished run is reused by an invocation with other ``--algos`` (whose configs do not touch it) and
    from another checkout (an archive restored elsewhere, :mod:`~sb3_quadq.experiments.archive`)."""
    if not settings or not isinstance(settings.get("conf_files"), dict):
        return settings
    path = settings["conf_files"].get(run.entry.config_name)
    return {**settings, "conf_files": None if path is None else repository_config_path(path)}


def execute(run: Run, out: Path, settings: Settings) -> dict[str, Any]:
    """Train one run to the end (resuming it when it has a checkpoint); returns its ``run.json`` record."""
    folder = run.log_folder(out)
    previous = read_run_file(run, out)
    if previous.get("status") == "running" and still_running(previous):
        # An earlier invocation was killed but its train.py lives on: a second one would write into the same folder.
        print(f"[compare] {run} is still being trained by pid {previous['pid']} (an earlier invocation); "
              "wait for it or kill it, then rerun", flush=True)  # fmt: skip
        return {**previous, "status": "failed", "returncode": None}
    if previous.get("status") == "done" and is_finished(run, out, settings):
        # Another invocation on this --out finished it after this one listed its work: a relaunch would only rewrite
        # its record (a new start, attempt and wall-clock) and its model file.
        return {**previous, "finished_elsewhere": True}
    run_folder = run.run_folder(out)
    resume = run_folder.path if run_folder is not None and run_folder.state is not None else None
    if resume is None and folder.exists():
        shutil.rmtree(folder)  # no checkpoint to go on from: start over, so the folder holds one run
    folder.mkdir(parents=True, exist_ok=True)
    args = train_args(run, out, settings, resume)
    record = {"run": str(run), "status": "running", "command": shlex.join(processes.training_command(args)),
              "settings": settings.as_dict(), "attempts": previous.get("attempts", 0) + 1, "host": os.uname().nodename,
              "commit": code_commit(), "hardware": hardware(), "started": time.time()}  # fmt: skip
    write_run_file(folder, record)
    start = time.monotonic()
    started: list = []

    def on_start(process) -> None:
        started.append(process)
        write_run_file(folder, {**record, "pid": process.pid, "log_folder": str(folder)})

    try:
        returncode = processes.run_training(args, folder / TRAIN_LOG, on_start=on_start, poll_seconds=1.0)
    except processes.TrainingStopped:  # a Ctrl-C came before the start
        record.update(status="failed", returncode=None, finished=time.time())
        write_run_file(folder, record)
        return record
    except KeyboardInterrupt:  # a Ray task cancelled by its driver's Ctrl-C: the training is stopped
        returncode = started[0].returncode if started else None
    run_folder = run.run_folder(out)
    state = run_folder.state if run_folder is not None else None
    complete = state is not None and state["completed"] == state["n_checkpoints"]
    record.update(status="done" if returncode == 0 and complete else "failed", returncode=returncode,
                  wall_seconds=previous.get("wall_seconds", 0.0) + time.monotonic() - start, finished=time.time(),
                  run_dir=str(run_folder.path.relative_to(out)) if run_folder is not None else None)  # fmt: skip
    write_run_file(folder, record)
    return record


def still_running(record: dict[str, Any]) -> bool:
    """Whether the train.py of a ``run.json`` record is alive on this machine."""
    pid = record.get("pid")
    if pid is None or record.get("host") != os.uname().nodename:
        return False
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return False
    return "sb3_quadq.zoo" in cmdline and str(record.get("log_folder")) in cmdline


def write_run_file(folder: Path, record: dict[str, Any]) -> None:
    tmp = folder / (RUN_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=2))
    tmp.replace(folder / RUN_FILE)


# -- backends --------------------------------------------------------------------------------------------------------


class Progress:
    """One line per change (and every ``PROGRESS_INTERVAL`` s): runs done, running, failed, time left."""

    def __init__(self, total: int, skipped: int, n_workers: int) -> None:
        self.total, self.done, self.failed, self.running = total, skipped, 0, 0
        self.n_workers = n_workers
        self.durations: list[float] = []
        self.start = time.monotonic()
        self.last_line = 0.0

    def finished(self, run: Run, record: dict[str, Any], log_folder: Path) -> None:
        if record.get("finished_elsewhere"):
            self.done += 1
            print(f"[compare] {run} was finished meanwhile by another invocation; left as it is", flush=True)
            self.show(force=True)
            return
        ok = record["status"] == "done"
        self.done += ok
        self.failed += not ok
        seconds = record.get("finished", time.time()) - record.get("started", time.time())
        self.durations.append(seconds)
        tail = "" if ok else f" (exit {record.get('returncode')}; see {log_folder / TRAIN_LOG})"
        print(f"[compare] {'finished' if ok else 'FAILED'}: {run} in {seconds / 60:.1f} min{tail}", flush=True)
        self.show(force=True)

    def show(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last_line < PROGRESS_INTERVAL:
            return
        self.last_line = now
        queued = self.total - self.done - self.failed - self.running
        left = "unknown until a run finishes"
        if self.durations:
            mean = sum(self.durations) / len(self.durations)
            left = f"~{mean * (queued + 0.5 * self.running) / max(self.n_workers, 1) / 60:.0f} min left"
        print(f"[compare] {self.done}/{self.total} done, {self.running} running, {self.failed} failed, {queued} queued; "
              f"{(now - self.start) / 60:.1f} min elapsed, {left}", flush=True)  # fmt: skip


def run_local(runs: list[Run], out: Path, settings: Settings, n_jobs: int, progress: Progress) -> None:
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=n_jobs)  # each worker waits on one train.py
    futures = {pool.submit(execute, run, out, settings): run for run in runs}
    pending = set(futures)
    try:
        while pending:
            progress.running = min(n_jobs, len(pending))
            done, pending = concurrent.futures.wait(pending, timeout=PROGRESS_INTERVAL, return_when="FIRST_COMPLETED")
            for future in done:
                run = futures[future]
                progress.running = min(n_jobs, len(pending))
                progress.finished(run, future.result(), run.log_folder(out))
            progress.show()
    except KeyboardInterrupt:
        # Queued runs must not start: the pool would otherwise run every one of them before exiting.
        pool.shutdown(wait=False, cancel_futures=True)
        processes.stop_all()
        raise
    finally:
        pool.shutdown(wait=True)
        processes.allow_starts()  # every worker is done: a later invocation in this process starts its runs


def run_ray(runs: list[Run], out: Path, settings: Settings, address: str | None, progress: Progress) -> None:
    try:
        import ray
    except ImportError as error:
        raise SystemExit('compare: error: --backend ray needs Ray: pip install "sb3-quadq[ray]"') from error
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False)
    progress.n_workers = max(int(ray.cluster_resources().get("CPU", 1)), 1)
    remote = ray.remote(num_cpus=1, max_retries=0)(execute)
    refs = {remote.remote(run, out.resolve(), settings): run for run in runs}
    try:
        _wait_ray(refs, out, progress)
    except KeyboardInterrupt:
        for ref in refs:  # running tasks get a KeyboardInterrupt and stop their train.py; queued ones never start
            ray.cancel(ref)
        ray.wait(list(refs), num_returns=len(refs), timeout=30)
        raise


def _wait_ray(refs: dict, out: Path, progress: Progress) -> None:
    import ray

    while refs:
        progress.running = min(progress.n_workers, len(refs))
        done, _ = ray.wait(list(refs), num_returns=1, timeout=PROGRESS_INTERVAL)
        for ref in done:
            run = refs.pop(ref)
            try:
                record = ray.get(ref)
            except ray.exceptions.RayError as error:  # the worker died: the run is retried on the next invocation
                print(f"[compare] Ray task of {run} failed: {error}", flush=True)
                record = {"status": "failed", "returncode": None}
            progress.running = min(progress.n_workers, len(refs))
            progress.finished(run, record, run.log_folder(out))
        progress.show()


# -- command line ----------------------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_quadq.experiments.compare", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--algos", nargs="+", default=["quadq", "ddpg", "td3", "sac"], help=f"among {list(ENTRIES)}")
    parser.add_argument("--envs", nargs="+", default=["RampMerge-v1", "LaneChange-v0"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--out", required=True, help="report folder (runs go to OUT/runs)")
    parser.add_argument("--n-timesteps", type=int, default=None, help="budget of every run (default: each config's)")
    parser.add_argument("--n-checkpoints", type=int, default=12, help="checkpoints per run, as train.py")
    parser.add_argument("--checkpoint-episodes", type=int, default=100, help="test episodes per checkpoint, as train.py")
    parser.add_argument("--n-jobs", type=int, default=1, help="runs in parallel on this machine (local backend)")
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument("--address", default=None, help="Ray cluster address (--backend ray; default: local Ray)")
    parser.add_argument("--conf-file", nargs="+", default=[], metavar="ALGO=PATH",
                        help="zoo config instead of zoo_configs/ALGO.yml (QuadQ's ablations use quadq's); "
                             "quadq_fast=PATH replaces zoo_configs/quadq_fast.yml, that of quadq-fast and its "
                             "ablations")  # fmt: skip
    parser.add_argument("--hyperparams", nargs="+", default=[], metavar="KEY:VALUE",
                        help="overrides for every run, as train.py -params (e.g. gamma:0.99)")  # fmt: skip
    parser.add_argument("--report-only", action="store_true", help="only re-render the report from the runs in OUT")
    args = parser.parse_args(argv)
    unknown = [name for name in args.algos if name not in ENTRIES]
    if unknown:
        parser.error(f"--algos: unknown {unknown}; allowed: {list(ENTRIES)}")
    bounds = (("--n-checkpoints", args.n_checkpoints, 1), ("--checkpoint-episodes", args.checkpoint_episodes, 1),
              ("--n-jobs", args.n_jobs, 1), ("--n-timesteps", args.n_timesteps, 1))  # fmt: skip
    for flag, value, low in bounds:
        if value is not None and value < low:
            parser.error(f"{flag} must be >= {low}, got {value}")
    if any(seed < 0 for seed in args.seeds):  # train.py would draw a random seed for a negative one
        parser.error(f"--seeds must be >= 0, got {args.seeds}")
    if len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds: repeated seeds in {args.seeds}")
    if any(":" not in item for item in args.hyperparams):
        parser.error(f"--hyperparams: expected KEY:VALUE items, got {args.hyperparams}")
    for item in args.hyperparams:  # train.py evaluates each value; fail here, before any run starts
        try:
            evaluate_params([item])
        except Exception as error:
            parser.error(f"--hyperparams {item!r}: the value is not a Python expression as train.py -params evaluates "
                         f"it ({type(error).__name__}: {error}); quote strings, e.g. \"learning_rate:'lin_5e-4'\"")
    args.conf_files = conf_files(parser, args.conf_file, [ENTRIES[name] for name in args.algos])
    return args


def conf_files(parser: argparse.ArgumentParser, items: list[str], entries: list[Entry]) -> dict[str, str]:
    """The config of each config name of ``entries`` (:attr:`Entry.config_name`), ``--conf-file`` items applied."""
    files = {}
    for entry in sorted(entries, key=lambda entry: entry.config_name):
        default = default_config_file(entry.algo) if entry.conf_file is None else config_dir() / entry.conf_file
        files[entry.config_name] = str(default)
    for item in items:
        algo, sep, path = item.partition("=")
        if not sep or algo not in files:
            parser.error(f"--conf-file {item!r}: expected ALGO=PATH with ALGO among {sorted(files)}")
        if not Path(path).is_file():
            parser.error(f"--conf-file {item!r}: no such file")
        files[algo] = str(Path(path).resolve())
    return files


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    out = Path(args.out)
    if args.report_only and not report.discover_runs(out):
        missing = "" if out.is_dir() else f" ({out} does not exist)"
        raise SystemExit(f"[compare] --report-only: no runs in {out / 'runs'}{missing}")
    if not args.report_only:
        settings = Settings(args.n_timesteps, args.n_checkpoints, args.checkpoint_episodes, args.conf_files,
                            args.hyperparams)  # fmt: skip
        # Seed-major order: a matrix stopped halfway has every algorithm on the first seeds.
        runs = [Run(name, env, seed) for seed in args.seeds for env in args.envs for name in args.algos]
        for run in runs:  # a missing config entry is an error before anything runs
            config_entry(Path(settings.conf_files[run.entry.config_name]), run.env)
        out.mkdir(parents=True, exist_ok=True)
        todo = [run for run in runs if not is_finished(run, out, settings)]
        n_workers = args.n_jobs if args.backend == "local" else 1
        progress = Progress(len(runs), len(runs) - len(todo), n_workers)
        print(f"[compare] {len(runs)} runs, {len(runs) - len(todo)} finished before, {len(todo)} to run "
              f"({args.backend} backend)", flush=True)  # fmt: skip
        command = ["python", "-m", "sb3_quadq.experiments.compare", *(sys.argv[1:] if argv is None else argv)]
        invocation = {"command": shlex.join(command), "time": time.time(), "settings": settings.as_dict(),
                      "backend": args.backend, "runs": [str(run) for run in runs]}  # fmt: skip
        history = out / "invocations.jsonl"
        with open(history, "a") as f:
            f.write(json.dumps(invocation) + "\n")
        try:
            if args.backend == "local":
                run_local(todo, out, settings, args.n_jobs, progress)
            else:
                run_ray(todo, out, settings, args.address, progress)
        except KeyboardInterrupt:
            print("[compare] interrupted: running trainings stopped (they resume from their last checkpoint), queued "
                  "runs not started; rerun the same command to go on, or --report-only for a report of what is done",
                  flush=True)  # fmt: skip
            raise SystemExit(130) from None
    written = report.write_report(out)
    print(f"[compare] report: {', '.join(str(path) for path in written)}", flush=True)
    failed = [r for r in report.discover_runs(out) if read_run_file(r, out).get("status") != "done"]
    if failed and not args.report_only:
        print(f"[compare] {len(failed)} runs not finished: {', '.join(map(str, failed))}; rerun the command to retry them")
        raise SystemExit(1)


if __name__ == "__main__":
    main()

"""
A comparison's results without its models, to commit and to extend later: ``python -m sb3_quadq.experiments.archive
SRC DEST``.

A ``compare --out`` folder holds, per run, the checkpoint models and the replay buffer (tens of megabytes) beside the
test results that the report reads (about a megabyte). This copies the finished runs of SRC without the models into
DEST, and adds SRC's invocations to DEST's history:

- ``archive OUT docs/results/NAME``, then ``compare --report-only --out docs/results/NAME``: the report is rendered
  from committed files, so it survives the machine that trained the runs, and re-rendering it needs no training;
- a later sitting, on any machine: ``archive docs/results/NAME OUT``, then ``compare --out OUT --seeds ...`` with the
  same settings trains only the runs that are not there yet (an archived run counts as finished), and ``archive OUT
  docs/results/NAME`` adds them.

Not copied: the models (every ``*.zip``: checkpoints, ``best_model``, the zoo's names), replay buffers and VecNormalize
statistics (``*.pkl``), TensorBoard event files and the run's own figures (``*.png``: ``python -m sb3_quadq.plots``
draws them again from the copy). Of the per-step traces of test episodes, those of the first and the last checkpoint
are kept: the ones the report and the run's figures draw. Unfinished runs are not copied: they resume only from their
models. A run that DEST holds already is left as it is when it is the same run (the same ``run.json``) and is an
error when it is another finished one, so no result is overwritten; an unfinished run in DEST is replaced by SRC's
finished one.

``archive SRC DEST --as ENTRY [--entry NAME] [--note TEXT]`` files SRC's finished runs (of entry NAME, by default of
every entry) under another compare entry in DEST: when a config changes, the runs made with its old content move to
the entry that describes them, and a pilot run with ``--hyperparams`` becomes the entry whose config now gives the
same hyperparameters. Each run must have been trained with exactly ENTRY's hyperparameters under this checkout's zoo
configs (what rl_zoo3 recorded in its ``config.yml`` is compared, as ``compare`` does before reusing a run), else
nothing is filed. Its ``run.json`` then names ENTRY and records where it came from (``filed_from``: the old run name
and settings) and why (``note``, shown in the report); the command and ``train.log`` stay as they ran.

``archive FOLDER [FOLDER ...] DEST --as ENTRY --note TEXT`` files plain ``train.py`` runs, each FOLDER being the
``-f`` folder of one finished run (``python train.py ... -f FOLDER``), as runs of ENTRY: the same checks (the entry's
algorithm, config and hyperparameters), and a ``run.json`` made from what the run folder recorded: the budget, the
checkpoints and the config in ``args.yml`` and ``state.json``, train.py's clock, the folder it came from, and from
its ``provenance.json`` (:mod:`sb3_quadq.provenance`) the first attempt's command, the commit, the machine and the
number of attempts. A run made before train.py wrote that file has the RL Zoo's ``command.txt`` (the last
attempt's command) and records neither commit nor machine: say them in the note. The command is added to DEST's
history, so the report lists it.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path
from typing import Any

from sb3_quadq.experiments import report
from sb3_quadq.experiments.compare import Settings, changed_hyperparams, conf_files, still_running
from sb3_quadq.experiments.matrix import ENTRIES, RUN_FILE, Run, read_run_file
from sb3_quadq.run_folder import TRACES_FILE, RunFolder

HISTORY = "invocations.jsonl"
# The models and what only resuming or enjoy needs, and the per-run figures (``python -m sb3_quadq.plots`` redraws them).
LEFT_OUT = ("*.zip", "*.pkl", "events.out.tfevents.*", "*.png")


def archive(src: str | Path, dest: str | Path) -> tuple[list[Run], list[Run]]:
    """Copy the finished runs of ``src`` without their models into ``dest``, with ``src``'s invocations.

    :param src: a ``compare --out`` folder, or an archive
    :param dest: the archive (created if needed), or a ``compare --out`` folder to restore into
    :return: the runs copied, and the runs left out because they are not finished
    """
    src, dest = Path(src), Path(dest)
    runs = report.discover_runs(src)
    if not runs:
        raise SystemExit(f"archive: error: no runs in {src / 'runs'}" + ("" if src.is_dir() else f" ({src} does not exist)"))
    if src.resolve() == dest.resolve():
        raise SystemExit(f"archive: error: SRC and DEST are the same folder ({src})")
    finished = [run for run in runs if read_run_file(run, src).get("status") == "done"]
    copied = [run for run in finished if _needs_copy(run, src, dest)]  # every conflict found before anything is copied
    for run in copied:
        _copy_run(run, src, dest)
    merge_history(src / HISTORY, dest / HISTORY)
    return copied, [run for run in runs if run not in finished]


def _needs_copy(run: Run, src: Path, dest: Path) -> bool:
    """Whether ``dest`` lacks this finished run (``False``: it has it already); an error if it holds another one."""
    record, held = read_run_file(run, src), read_run_file(run, dest)
    if held == record:
        return False
    if held.get("status") == "done":
        raise SystemExit(f"archive: error: {dest} already holds another finished {run} (finished "
                         f"{held.get('finished')}, not {record.get('finished')}); delete {run.log_folder(dest)} "
                         "to replace it")  # fmt: skip
    if held.get("status") == "running" and still_running(held):
        raise SystemExit(f"archive: error: {run} is being trained in {dest} by pid {held['pid']}")
    return True


def _copy_run(run: Run, src: Path, dest: Path, target: Path | None = None, source: Path | None = None) -> None:
    """Copy ``run``'s ``-f`` folder of ``src`` (or the folder ``source``) to ``target`` (by default its place in
    ``dest``) without the models."""
    target = run.log_folder(dest) if target is None else target
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(f".{target.name}.partial")  # a copy cut short is never taken for the run
    if partial.exists():
        shutil.rmtree(partial)
    source = run.log_folder(src) if source is None else source
    shutil.copytree(source, partial, ignore=shutil.ignore_patterns(*LEFT_OUT))  # copy2 keeps mtimes
    for traces in partial.rglob(TRACES_FILE):
        keep_first_and_last(traces)
    if target.exists():
        shutil.rmtree(target)  # an unfinished attempt: the finished run takes its place
    partial.rename(target)


def keep_first_and_last(path: Path) -> None:
    """Keep the traces of the first and the last checkpoint, the ones the Fig. 6 panels draw (the report's and
    :mod:`sb3_quadq.plots`'): 2 of 12 checkpoints, most of a run's size otherwise."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        return
    column = rows[0].index("checkpoint")
    checkpoints = [int(row[column]) for row in rows[1:]]
    keep = {min(checkpoints), max(checkpoints)}
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([rows[0], *(row for row, k in zip(rows[1:], checkpoints, strict=True) if k in keep)])


def merge_history(src: Path, dest: Path) -> None:
    """Add the invocations of ``src`` that ``dest`` lacks; the history stays in time order."""
    add_to_history(dest, report.read_invocations(src))


def add_to_history(dest: Path, invocations: list[dict[str, Any]]) -> None:
    """Add those of ``invocations`` that the history ``dest`` lacks; it stays in time order."""
    held = report.read_invocations(dest)
    merged = held + [invocation for invocation in invocations if invocation not in held]
    if len(merged) == len(held):
        return
    merged.sort(key=lambda invocation: invocation.get("time", 0.0))  # stable: equal times keep their order
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(invocation) + "\n" for invocation in merged))
    tmp.replace(dest)


def file_under(src: str | Path, dest: str | Path, entry: str, note: str, only: str | None = None) -> list[Run]:
    """Copy the finished runs of ``src`` (of entry ``only``, else all) into ``dest`` as runs of ``entry``.

    :param src: a ``compare --out`` folder, or an archive
    :param dest: the archive or ``compare --out`` folder to file them in
    :param entry: the compare entry (:data:`~sb3_quadq.experiments.matrix.ENTRIES`) whose hyperparameters they have
    :param note: why they are filed there, kept in their ``run.json``
    :param only: the entry of ``src`` whose runs to file
    :return: the runs as filed in ``dest``
    """
    src, dest = Path(src), Path(dest)
    check_entry(entry)
    runs = [run for run in report.discover_runs(src) if only is None or run.name == only]
    runs = [run for run in runs if read_run_file(run, src).get("status") == "done"]
    if not runs:
        raise SystemExit(f"archive: error: no finished runs{f' of {only}' if only else ''} in {src / 'runs'}")
    filed = {run: Run(entry, run.env, run.seed) for run in runs}
    if len(set(filed.values())) < len(filed):
        raise SystemExit(f"archive: error: {src} has runs of several entries on the same env and seed; name the one "
                         "to file with --entry")  # fmt: skip
    for run, new in filed.items():  # every run checked before anything is copied
        _check_filing(run, new, src, dest)
    for run, new in filed.items():
        _copy_run(run, src, dest, target=new.log_folder(dest))
        _rename_record(run, new, src, dest, note)
    return list(filed.values())


def check_entry(entry: str) -> None:
    """:raises SystemExit: when ``entry`` is not a compare entry (``--as``)."""
    if entry not in ENTRIES:
        raise SystemExit(f"archive: error: --as {entry!r}: not a compare entry; allowed: {list(ENTRIES)}")


def check_hyperparams(subject: object, new: Run, settings: Settings, out: Path, run_folder: RunFolder | None) -> None:
    """Refuse (naming ``subject``) a run whose recorded hyperparameters are not what ``new``'s entry gives with
    ``settings`` under this checkout's config.

    :param out: the folder ``run_folder`` is looked up in when it is ``None``
    :raises SystemExit: naming the differences
    """
    settings = Settings(**{**settings.as_dict(), "conf_files": conf_files(argparse.ArgumentParser(), [], [new.entry])})
    changed = changed_hyperparams(new, out, settings, run_folder=run_folder)
    if changed:
        raise SystemExit(f"archive: error: {subject} was not trained with {new.name}'s hyperparameters "
                         f"({settings.conf_files[new.entry.config_name]}): {'; '.join(changed)}")  # fmt: skip


def _check_filing(run: Run, new: Run, src: Path, dest: Path) -> None:
    record = read_run_file(run, src)
    if not isinstance(record.get("settings"), dict):
        raise SystemExit(f"archive: error: {run} in {src} was recorded without its settings; it cannot be checked")
    path = _trained_conf_file(run, record["settings"])
    trained = Path(path).stem if path else run.entry.config_name
    if new.entry.algo != run.entry.algo or new.entry.config_name != trained:
        raise SystemExit(f"archive: error: {run} ran with the {trained} config, {new.name} uses "
                         f"{new.entry.config_name}")  # fmt: skip
    if read_run_file(new, dest):
        raise SystemExit(f"archive: error: {dest} already holds {new}; delete {new.log_folder(dest)} to replace it")
    check_hyperparams(run, new, Settings(**{**record["settings"], "hyperparams": []}), src, run.run_folder(src))


def _trained_conf_file(run: Run, settings: dict) -> str | None:
    """The config file ``run`` trained with as its settings name it (its entry's, or the one that ``compare
    --conf-file`` put in its place); ``None`` where they do not name it."""
    return (settings.get("conf_files") or {}).get(run.entry.config_name)


def _rename_record(run: Run, new: Run, src: Path, dest: Path, note: str) -> None:
    record = read_run_file(run, src)
    folder = new.run_folder(dest)
    settings = {**record["settings"], "hyperparams": []}
    trained = _trained_conf_file(run, settings)
    if trained is not None:  # under the new entry's config name, as compare records its runs
        others = {name: path for name, path in settings["conf_files"].items() if name != run.entry.config_name}
        settings["conf_files"] = {**others, new.entry.config_name: trained}
    origin = {"run": str(run), "settings": record["settings"], **({"filed_from": record["filed_from"]}
                                                                    if "filed_from" in record else {})}  # fmt: skip
    record.update(run=str(new), settings=settings, filed_from=origin, note=note,
                  run_dir=str(folder.path.relative_to(dest)) if folder is not None else record.get("run_dir"))  # fmt: skip
    (new.log_folder(dest) / RUN_FILE).write_text(json.dumps(record, indent=2))


def is_train_py_folder(folder: str | Path) -> bool:
    """Whether ``folder`` is a plain ``train.py -f`` folder (run folders ``<algo>/<env>_<n>``), not a comparison's."""
    folder = Path(folder)
    return not (folder / "runs").is_dir() and bool(RunFolder.find(folder))


def file_train_runs(folders: list[str | Path], dest: str | Path, entry: str, note: str) -> list[Run]:
    """File plain ``train.py`` runs in ``dest`` as runs of ``entry``, each with a ``run.json`` made from its folder.

    :param folders: ``train.py -f`` folders, each holding one finished run
    :param dest: the archive or ``compare --out`` folder to file them in
    :param entry: the compare entry (:data:`~sb3_quadq.experiments.matrix.ENTRIES`) whose hyperparameters they have
    :param note: why they are filed there (and, for runs older than ``provenance.json``, their commit and machine)
    :return: the runs as filed in ``dest`` (a run that ``dest`` holds already with the same record is left as it is)
    """
    dest = Path(dest)
    check_entry(entry)
    filed = [(Path(folder), *_train_py_record(Path(folder), entry, note)) for folder in folders]  # all checked first
    runs = [run for _, run, _, _ in filed]
    if len(set(runs)) < len(runs):
        raise SystemExit(f"archive: error: the folders hold the same env and seed more than once: "
                         f"{sorted({str(run) for run in runs if runs.count(run) > 1})}")  # fmt: skip
    held = [read_run_file(run, dest) for run in runs]
    for (_, run, record, _), before in zip(filed, held, strict=True):
        if before and before != record:
            raise SystemExit(f"archive: error: {dest} already holds {run}; delete {run.log_folder(dest)} to replace it")
    new = [item for item, before in zip(filed, held, strict=True) if before != item[2]]  # the same record: filed already
    for folder, run, record, _ in new:
        _copy_run(run, folder, dest, source=folder)
        (run.log_folder(dest) / RUN_FILE).write_text(json.dumps(record, indent=2))
    add_to_history(dest / HISTORY, [invocation for *_, invocation in new])
    return runs


def _train_py_record(folder: Path, entry: str, note: str) -> tuple[Run, dict[str, Any], dict[str, Any]]:
    """The run of a ``train.py -f`` folder as ``entry``'s, its ``run.json`` record and its history line; an error
    (naming the folder) when it is not one finished run with ``entry``'s algorithm, config and hyperparameters."""
    found = RunFolder.find(folder)
    if len(found) != 1:
        raise SystemExit(f"archive: error: {folder} holds {len(found)} train.py runs (<algo>/<env>_<n>): give the -f "
                         "folder of one run")  # fmt: skip
    run_folder, state = found[0], found[0].state
    if state is None or state["completed"] < state["n_checkpoints"]:
        done = 0 if state is None else state["completed"]
        raise SystemExit(f"archive: error: {run_folder.path} is not finished ({done} of its checkpoints): resume it "
                         "with train.py --resume first")  # fmt: skip
    args = run_folder.args
    run = Run(entry, run_folder.env_id, int(args["seed"]))
    if run_folder.algo != run.entry.algo:
        raise SystemExit(f"archive: error: {run_folder.path} is a {run_folder.algo} run, {entry} is {run.entry.algo}")
    trained = args.get("conf_file")
    if not trained or Path(trained).stem != run.entry.config_name:
        raise SystemExit(f"archive: error: {run_folder.path} ran with the config {trained}, {entry} uses "
                         f"{run.entry.config_name}")  # fmt: skip
    n_timesteps = args.get("n_timesteps")
    hyperparams = [f"{key}:{value!r}" for key, value in (args.get("hyperparams") or {}).items()]
    settings = Settings(n_timesteps if n_timesteps and n_timesteps > 0 else None, state["n_checkpoints"],
                        state["n_eval_episodes"], {run.entry.config_name: str(trained)}, hyperparams)  # fmt: skip
    check_hyperparams(run_folder.path, run, settings, folder, run_folder)
    recorded = run_folder.attempts  # train.py's provenance.json; runs made before it have the zoo's records only
    last = recorded[-1] if recorded else {}
    # The first attempt's command (the RL Zoo's command.txt holds the last one's, with its --resume).
    command = recorded[0]["command"] if recorded else run_folder.zoo_command
    started = recorded[0]["started"] if recorded else run_folder.monitor_start
    record = {"run": str(run), "status": "done", "command": command, "settings": settings.as_dict(),
              "attempts": run_folder.n_attempts, "host": last.get("host"), "commit": last.get("commit"),
              "hardware": last.get("hardware"), "started": started,
              "wall_seconds": run_folder.timing.get("wall_seconds"), "finished": run_folder.state_time,
              "run_dir": str(run.log_folder(Path()) / run_folder.path.relative_to(folder)),
              "filed_from": {"train_py_folder": str(folder.resolve())}, "note": note}  # fmt: skip
    invocation = {"command": command, "time": started or record["finished"], "settings": settings.as_dict(),
                  "backend": "train.py", "runs": [str(run)]}  # fmt: skip
    return run, record, invocation


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_quadq.experiments.archive", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("src", nargs="+", help="a compare --out folder (or an archive); with --as, or train.py -f folders")
    parser.add_argument("dest", help="the archive (or a compare --out folder to restore into)")
    parser.add_argument("--as", dest="entry", default=None, help=f"file the runs under this entry, among {list(ENTRIES)}")
    parser.add_argument("--entry", dest="only", default=None, help="with --as: only the runs of this entry of SRC")
    parser.add_argument("--note", default=None, help="with --as: why they are filed there (required with --as)")
    args = parser.parse_args(argv)
    train_py = [is_train_py_folder(src) for src in args.src]
    if any(train_py):
        if args.entry is None or args.only is not None or not all(train_py):
            plain = [src for src, is_plain in zip(args.src, train_py, strict=True) if is_plain]
            parser.error("train.py -f folders are filed with --as ENTRY --note TEXT (no --entry), and only with others "
                         f"of their kind: {plain}")  # fmt: skip
        if not args.note:
            parser.error("--as needs --note: say in the runs' record why they are filed under another entry")
        filed = file_train_runs(args.src, args.dest, args.entry, args.note)
        print(f"[archive] {len(filed)} train.py runs filed in {args.dest}: {', '.join(map(str, filed))}")
        return
    if len(args.src) > 1:
        parser.error("several SRC folders must all be train.py -f folders (with --as): a comparison folder is archived alone")
    src = args.src[0]
    if args.entry is not None:
        if not args.note:
            parser.error("--as needs --note: say in the runs' record why they are filed under another entry")
        filed = file_under(src, args.dest, args.entry, args.note, only=args.only)
        merge_history(Path(src) / HISTORY, Path(args.dest) / HISTORY)
        print(f"[archive] {len(filed)} finished runs filed in {args.dest}: {', '.join(map(str, filed))}")
        return
    if args.only is not None or args.note is not None:
        parser.error("--entry and --note go with --as")
    copied, unfinished = archive(src, args.dest)
    print(f"[archive] {len(copied)} finished runs copied to {args.dest}: {', '.join(map(str, copied)) or 'none new'}")
    if unfinished:
        print(f"[archive] not finished, left out: {', '.join(map(str, unfinished))}")

if __name__ == "__main__":
    main()

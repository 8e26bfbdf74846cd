"""``python -m sb3_quadq.experiments.archive``: a comparison's results kept without its models, its report rendered
from them alone, and the study extended from them in a fresh folder."""

import json
import os
import shlex
import shutil
import subprocess
import sys
from collections import OrderedDict
from pathlib import Path

import pandas as pd
import pytest
import yaml

from sb3_quadq import cli, plots
from sb3_quadq.experiments import archive, compare, report
from sb3_quadq.provenance import code_commit, hardware
from sb3_quadq.run_folder import RunFolder

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--algos", "quadq", "td3", "--envs", "RampMerge-v1", "--n-timesteps", "200", "--n-checkpoints", "3",
        "--checkpoint-episodes", "3", "--n-jobs", "2"]  # fmt: skip


def files(folder: Path) -> set[str]:
    return {str(path.relative_to(folder)) for path in folder.rglob("*") if path.is_file()}


def final_table(out: Path) -> list[str]:
    """The report's per-algorithm rows (what the runs measured, the final table's and the endings'), without the lines
    that name the rendering."""
    return [line for line in (out / "report.md").read_text().splitlines() if line.startswith("| QuadQ") or
            line.startswith("| TD3")]  # fmt: skip


@pytest.mark.slow
def test_archive_renders_the_same_report_and_a_restored_archive_extends_the_study(tmp_path):
    out, kept = tmp_path / "out", tmp_path / "docs" / "study"
    compare.main([*TINY, "--seeds", "0", "1", "--out", str(out)])
    copied, unfinished = archive.archive(out, kept)
    assert sorted(map(str, copied)) == sorted(map(str, report.discover_runs(out))) and unfinished == []
    assert {compare.read_run_file(run, kept)["hardware"] for run in copied} == {report.hardware()}  # the CPU kind

    # What is left out: the models, the replay buffers and VecNormalize files; every result file is there.
    trained = files(out / "runs")
    left_out = trained - files(kept / "runs")
    assert all(name.endswith((".zip", ".pkl", ".png")) for name in left_out)
    assert {Path(name).name.split("_")[0] for name in left_out} >= {"checkpoint", "replay", "best", "rl", "fig4"}
    assert not any(name.endswith((".zip", ".pkl", ".png")) for name in files(kept / "runs"))
    assert {name for name in trained if name.endswith(("checkpoint_metrics.csv", "checkpoint_traces.csv", "run.json",
                                                       "state.json", "timing.json"))} <= files(kept / "runs")  # fmt: skip

    for run in copied:  # of the traces, the first and the last checkpoint's, as trained
        traces = pd.read_csv(run.run_dir(out) / "checkpoint_traces.csv")
        assert set(traces["checkpoint"]) == {1, 2, 3}
        traces = traces[traces["checkpoint"].isin([1, 3])].reset_index(drop=True)
        pd.testing.assert_frame_equal(pd.read_csv(run.run_dir(kept) / "checkpoint_traces.csv"), traces)
    run_dir = compare.Run("quadq", "RampMerge-v1", 0).run_dir(kept)  # the run's own figures drawn again from the copy
    plots.main([str(run_dir)])
    assert {path.name for path in run_dir.glob("*.png")} == {path.name for path in compare.Run(
        "quadq", "RampMerge-v1", 0).run_dir(out).glob("*.png")}  # fmt: skip
    for path in run_dir.glob("*.png"):  # (not kept: the report reads none of them)
        path.unlink()

    # The report of the archive is the report of the trained folder.
    compare.main(["--report-only", "--out", str(kept)])
    pd.testing.assert_frame_equal(pd.read_csv(kept / "results.csv"), pd.read_csv(out / "results.csv"))
    assert final_table(kept) == final_table(out) and len(final_table(kept)) == 4  # 2 algorithms × 2 tables
    assert (kept / "figures" / "RampMerge-v1_fig6.png").is_file()
    assert (kept / "invocations.jsonl").read_text() == (out / "invocations.jsonl").read_text()

    # A later sitting: restore into a fresh folder, add a seed (only it trains), archive again.
    fresh, before = tmp_path / "later", files(kept)
    assert len(archive.archive(kept, fresh)[0]) == 4
    assert files(kept) == before  # a restore leaves the archive as it was
    compare.main([*TINY, "--seeds", "0", "1", "2", "--out", str(fresh)])
    assert json.loads((fresh / "invocations.jsonl").read_text().splitlines()[-1])["runs"][-1] == "td3/RampMerge-v1/seed2"
    for run in report.discover_runs(kept):  # the archived runs were not trained again
        assert compare.read_run_file(run, fresh) == compare.read_run_file(run, kept)
    copied, _ = archive.archive(fresh, kept)
    assert sorted(map(str, copied)) == ["quadq/RampMerge-v1/seed2", "td3/RampMerge-v1/seed2"]
    history = [json.loads(line) for line in (kept / "invocations.jsonl").read_text().splitlines()]
    assert len(history) == 2 and history[0]["time"] < history[1]["time"]
    compare.main(["--report-only", "--out", str(kept)])
    assert len(pd.read_csv(kept / "results.csv")) == 2 * 3 * 3  # algorithms × seeds × checkpoints
    assert "| QuadQ | 3/3 |" in (kept / "report.md").read_text()

    # No result is overwritten: another finished run of the same cell is an error; an unfinished one is not copied.
    run = compare.Run("td3", "RampMerge-v1", 1)
    record = compare.read_run_file(run, fresh)
    compare.write_run_file(run.log_folder(fresh), {**record, "finished": record["finished"] + 1})
    before = files(kept)
    with pytest.raises(SystemExit, match="already holds another finished td3/RampMerge-v1/seed1"):
        archive.archive(fresh, kept)
    assert files(kept) == before  # nothing copied when one run conflicts
    # A copy cut short (its run.json already there) is not taken for the run: the next archive copies it whole.
    cut = archive.archive(fresh, tmp_path / "cut")[0][0]
    (cut.log_folder(tmp_path / "cut")).rename(cut.log_folder(tmp_path / "cut").with_name(f".seed{cut.seed}.partial"))
    assert cut not in report.discover_runs(tmp_path / "cut")
    assert cut in archive.archive(fresh, tmp_path / "cut")[0]
    assert files(cut.log_folder(tmp_path / "cut")) == files(cut.log_folder(kept))
    compare.write_run_file(run.log_folder(fresh), {**record, "status": "failed"})
    copied, unfinished = archive.archive(fresh, tmp_path / "other")
    assert unfinished == [run] and run not in copied and not run.log_folder(tmp_path / "other").exists()


def test_archive_errors_name_the_folder(tmp_path):
    with pytest.raises(SystemExit, match=f"no runs in {tmp_path / 'missing' / 'runs'}.*does not exist"):
        cli.main(["archive", str(tmp_path / "missing"), str(tmp_path / "dest")])  # sb3-quadq archive SRC DEST
    folder = compare.Run("td3", "RampMerge-v1", 0).log_folder(tmp_path / "out")
    folder.mkdir(parents=True)
    compare.write_run_file(folder, {"status": "done"})
    with pytest.raises(SystemExit, match="SRC and DEST are the same folder"):
        archive.archive(tmp_path / "out", tmp_path / "out")


def test_history_merge_keeps_time_order_without_repeats(tmp_path):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    a.write_text(json.dumps({"command": "first", "time": 1.0}) + "\n" + json.dumps({"command": "third", "time": 3.0}) + "\n")
    b.write_text(json.dumps({"command": "second", "time": 2.0}) + "\n")
    archive.merge_history(a, b)
    archive.merge_history(a, b)  # again: nothing added
    assert [json.loads(line)["command"] for line in b.read_text().splitlines()] == ["first", "second", "third"]


def test_runs_finished_in_another_checkout_or_invocation_have_the_same_settings(tmp_path):
    """Settings name the zoo configs by absolute path, of every entry of the invocation; a restored archive's runs were
    made in another checkout, and a study grows by invocations with other --algos."""
    def settings(root: str, n_timesteps: int = 200, **more: str) -> compare.Settings:
        return compare.Settings(n_timesteps, 2, 3, {"quadq": f"{root}/zoo_configs/quadq_tuned.yml", **more}, [])

    run = compare.Run("quadq", "RampMerge-v1", 0)
    assert compare.settings_of(run, settings("/work/a").as_dict()) == compare.settings_of(
        run, settings("/home/b/sb3-quadq", sac="/home/b/sb3-quadq/zoo_configs/sac.yml").as_dict())  # fmt: skip
    assert compare.settings_of(run, settings("/a").as_dict())["conf_files"] == "zoo_configs/quadq_tuned.yml"
    mine = compare.Settings(200, 2, 3, {"quadq": "/elsewhere/mine.yml"}, [])
    assert compare.settings_of(run, mine.as_dict())["conf_files"] == "/elsewhere/mine.yml"
    run.log_folder(tmp_path).mkdir(parents=True)
    compare.write_run_file(run.log_folder(tmp_path), {"status": "done", "settings": settings("/work/a").as_dict()})
    assert compare.is_finished(run, tmp_path, settings(str(ROOT), td3=str(ROOT / "zoo_configs" / "td3.yml")))
    for other in (settings(str(ROOT), n_timesteps=300), mine):  # another budget, another config of its own
        with pytest.raises(SystemExit, match="was run with"):
            compare.is_finished(run, tmp_path, other)


def test_a_finished_run_whose_config_content_changed_is_refused(tmp_path):
    """Settings name the config by path; a run trained before that file (or its entry's ``-params``) changed is refused,
    not reported under hyperparameters it never had (what rl_zoo3 recorded in config.yml is compared)."""
    config = tmp_path / "zoo_configs" / "quadq_fast.yml"
    config.parent.mkdir()
    shutil.copyfile(ROOT / "zoo_configs" / "quadq_fast.yml", config)
    settings = compare.Settings(200, 2, 3, {"quadq_fast": str(config)}, ["gamma:0.95"])
    run = compare.Run("quadq-fast-no-twin", "RampMerge-v1", 0)
    recorded = compare.expected_hyperparams(run, settings)
    blind = eval(compare.config_entry(config, "RampMerge-v1")["policy_kwargs"])  # the merge entry's other kwargs
    assert recorded["gamma"] == 0.95 and recorded["policy_kwargs"] == {**blind, "twin_value": False}  # evaluated, as -params
    assert recorded["n_steps"] == yaml.safe_load(config.read_text())["RampMerge-v1"]["n_steps"]
    params_dir = run.log_folder(tmp_path / "out") / "quadq" / "RampMerge-v1_1" / "RampMerge-v1"
    params_dir.mkdir(parents=True)
    (params_dir / "config.yml").write_text(yaml.dump(OrderedDict(sorted(recorded.items()))))  # as rl_zoo3 saves it
    compare.write_run_file(run.log_folder(tmp_path / "out"), {"status": "done", "settings": settings.as_dict()})
    assert compare.is_finished(run, tmp_path / "out", settings)

    text = config.read_text().replace("gradient_steps: 2", "gradient_steps: 4")  # same path, other content
    assert text != config.read_text()
    config.write_text(text)
    with pytest.raises(SystemExit, match=r"other hyperparameters .*gradient_steps 2 -> 4"):
        compare.is_finished(run, tmp_path / "out", settings)
    shutil.copyfile(ROOT / "zoo_configs" / "quadq_fast.yml", config)
    assert compare.is_finished(run, tmp_path / "out", settings)
    recorded["policy_kwargs"] = blind  # a run of quadq-fast filed under its ablation
    (params_dir / "config.yml").write_text(yaml.dump(OrderedDict(sorted(recorded.items()))))
    with pytest.raises(SystemExit, match=r"policy_kwargs \{[^>]*'twin_value': True\} -> \{'twin_value': False"):
        compare.is_finished(run, tmp_path / "out", settings)


def test_runs_are_filed_only_under_an_entry_whose_hyperparameters_they_have(tmp_path):
    """``--as``: a pilot run of quadq-fast with ``--hyperparams n_steps:1`` is quadq-fast-no-nstep's run (its recorded
    config.yml is what that entry gives), not quadq-fast's; filed, compare reuses it as that entry's, with its origin
    and the note in run.json."""
    src, dest = tmp_path / "pilot", tmp_path / "study"
    fast = str(ROOT / "zoo_configs" / "quadq_fast.yml")
    pilot = compare.Settings(200, 2, 3, {"quadq_fast": "/elsewhere/zoo_configs/quadq_fast.yml"}, ["n_steps:1"])
    run = compare.Run("quadq-fast", "RampMerge-v1", 0)
    recorded = compare.expected_hyperparams(run, compare.Settings(200, 2, 3, {"quadq_fast": fast}, ["n_steps:1"]))
    params_dir = run.log_folder(src) / "quadq" / "RampMerge-v1_1" / "RampMerge-v1"
    params_dir.mkdir(parents=True)
    (params_dir / "config.yml").write_text(yaml.dump(OrderedDict(sorted(recorded.items()))))
    (params_dir.parent / "checkpoint_metrics.csv").write_text("checkpoint,timesteps\n")
    record = {"run": str(run), "status": "done", "command": "x", "settings": pilot.as_dict(),
              "run_dir": "runs/quadq-fast/RampMerge-v1/seed0/quadq/RampMerge-v1_1"}  # fmt: skip
    compare.write_run_file(run.log_folder(src), record)

    n_steps = compare.config_entry(Path(fast), "RampMerge-v1")["n_steps"]
    with pytest.raises(SystemExit, match=rf"not trained with quadq-fast's hyperparameters .*n_steps 1 -> {n_steps}"):
        archive.file_under(src, dest, "quadq-fast", "a note")
    with pytest.raises(SystemExit, match="ran with the quadq_fast config, sac uses sac"):
        archive.file_under(src, dest, "sac", "a note")
    with pytest.raises(SystemExit, match="not a compare entry"):
        archive.file_under(src, dest, "quadq-fast-nope", "a note")
    assert not dest.exists()  # nothing filed by a refusal

    filed = archive.file_under(src, dest, "quadq-fast-no-nstep", "ran as a pilot", only="quadq-fast")
    new = compare.Run("quadq-fast-no-nstep", "RampMerge-v1", 0)
    assert filed == [new]
    moved = compare.read_run_file(new, dest)
    assert moved["run"] == str(new) and moved["note"] == "ran as a pilot" and moved["settings"]["hyperparams"] == []
    assert moved["filed_from"] == {"run": str(run), "settings": pilot.as_dict()} and moved["command"] == "x"
    assert (dest / moved["run_dir"] / "checkpoint_metrics.csv").is_file() and new.run_dir(dest) == dest / moved["run_dir"]
    assert compare.is_finished(new, dest, compare.Settings(200, 2, 3, {"quadq_fast": fast}, []))  # reused as its run
    assert compare.read_run_file(run, src) == record  # the source is left as it ran
    with pytest.raises(SystemExit, match="already holds"):
        archive.file_under(src, dest, "quadq-fast-no-nstep", "again")
    with pytest.raises(SystemExit):  # --as needs its reason
        archive.main([str(src), str(tmp_path / "other"), "--as", "quadq-fast-no-nstep"])
    archive.main([str(src), str(tmp_path / "other"), "--as", "quadq-fast-no-nstep", "--note", "why"])
    assert compare.read_run_file(new, tmp_path / "other")["note"] == "why"
    shutil.copytree(run.log_folder(src), compare.Run("quadq-fast-no-twin", "RampMerge-v1", 0).log_folder(src))
    with pytest.raises(SystemExit, match="several entries on the same env and seed; name the one to file with --entry"):
        archive.file_under(src, tmp_path / "third", "quadq-fast-no-nstep", "two runs, one target")


def test_a_run_given_another_config_by_conf_file_is_filed_under_that_configs_entry(tmp_path):
    """``compare --algos quadq --conf-file quadq=zoo_configs/quadq_tuned.yml`` trains quadq-tuned's run under the name
    quadq: ``--as quadq-tuned`` files it (the config it ran with is the one its settings name), ``--as quadq`` does not."""
    src, dest = tmp_path / "out", tmp_path / "study"
    tuned = str(ROOT / "zoo_configs" / "quadq_tuned.yml")
    run = compare.Run("quadq", "RampMerge-v1", 3)
    ran = compare.Settings(200, 2, 3, {"quadq": "/elsewhere/zoo_configs/quadq_tuned.yml"}, [])
    recorded = compare.expected_hyperparams(run, compare.Settings(200, 2, 3, {"quadq": tuned}, []))
    params_dir = run.log_folder(src) / "quadq" / "RampMerge-v1_1" / "RampMerge-v1"
    params_dir.mkdir(parents=True)
    (params_dir / "config.yml").write_text(yaml.dump(OrderedDict(sorted(recorded.items()))))
    compare.write_run_file(run.log_folder(src), {"run": str(run), "status": "done", "settings": ran.as_dict(),
                                                 "run_dir": "runs/quadq/RampMerge-v1/seed3/quadq/RampMerge-v1_1"})  # fmt: skip
    for entry, config in (("quadq-fast", "quadq_fast"), ("sac", "sac")):
        with pytest.raises(SystemExit, match=f"ran with the quadq_tuned config, {entry} uses {config}"):
            archive.file_under(src, dest, entry, "a note")
    assert archive.file_under(src, dest, "quadq-tuned", "ran as quadq with quadq_tuned.yml") == [
        compare.Run("quadq-tuned", "RampMerge-v1", 3)]  # fmt: skip
    moved = compare.read_run_file(compare.Run("quadq-tuned", "RampMerge-v1", 3), dest)
    assert moved["settings"]["conf_files"] == {"quadq_tuned": "/elsewhere/zoo_configs/quadq_tuned.yml"}
    assert compare.is_finished(compare.Run("quadq-tuned", "RampMerge-v1", 3), dest,
                               compare.Settings(200, 2, 3, {"quadq_tuned": tuned}, []))  # fmt: skip


def test_a_refiled_run_is_no_longer_planned_under_its_old_entry(tmp_path):
    """The report's matrix is the last invocation's runs less those filed under another entry since: a folder whose
    runs moved with ``archive --as`` shows no 0/N row for the entry they ran as."""
    names = ("quadq-fast/RampMerge-v1/seed0", "quadq-fast-no-nstep/RampMerge-v1/seed0", "td3/RampMerge-v1/seed0")
    old, moved, other = (compare.Run.parse(name) for name in names)
    (tmp_path / "invocations.jsonl").write_text(json.dumps({"command": "x", "runs": [str(old), str(other)]}) + "\n")
    assert report.planned_runs(tmp_path) == [old, other]
    origin = {"run": str(old), "filed_from": {"run": "quadq-fast-sighted/RampMerge-v1/seed0"}}
    moved.log_folder(tmp_path).mkdir(parents=True)
    compare.write_run_file(moved.log_folder(tmp_path), {"run": str(moved), "status": "done", "filed_from": origin})
    assert report.refiled_runs(tmp_path) == {str(old), "quadq-fast-sighted/RampMerge-v1/seed0"}
    assert report.planned_runs(tmp_path) == [other]


@pytest.mark.slow
def test_plain_train_py_runs_are_filed_with_a_record_made_from_their_folders(tmp_path):
    """``archive FOLDER... DEST --as ENTRY``: two runs of ``train.py -f FOLDER`` filed as quadq-tuned's. Their
    ``run.json`` comes from what the folders recorded, compare reuses them as that entry's, the report reads them and
    lists their commands; filing them again changes nothing, and every refusal names what is wrong."""
    tuned = ROOT / "zoo_configs" / "quadq_tuned.yml"
    folders = [tmp_path / f"seed{seed}" for seed in (0, 1)]
    commands = [[sys.executable, str(ROOT / "train.py"), "--algo", "quadq", "--env", "RampMerge-v1", "-n", "300",
                 "--n-checkpoints", "2", "--checkpoint-episodes", "3", "--conf-file", str(tuned), "-f", str(folder),
                 "--seed", str(seed)] for seed, folder in enumerate(folders)]  # fmt: skip
    processes = [subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                 for command in commands]  # fmt: skip
    for process in processes:
        assert process.wait(timeout=600) == 0, process.stderr.read()[-3000:]
    dest = tmp_path / "study"
    archive.main([*map(str, folders), str(dest), "--as", "quadq-tuned", "--note", "ran by hand"])

    settings = compare.Settings(300, 2, 3, {"quadq_tuned": str(tuned)}, [])
    for seed, folder in enumerate(folders):
        run = compare.Run("quadq-tuned", "RampMerge-v1", seed)
        record, trained = compare.read_run_file(run, dest), RunFolder.find(folder)[0]
        assert record["status"] == "done" and record["note"] == "ran by hand" and record["attempts"] == 1
        (attempt,) = trained.attempts  # train.py's provenance.json, one line for its one attempt
        assert attempt["commit"] == code_commit() and attempt["hardware"] == hardware() and attempt["versions"]["torch"]
        assert [record[key] for key in ("commit", "hardware", "host")] == [attempt["commit"], hardware(), os.uname().nodename]
        assert record["started"] == attempt["started"] and commands[seed] == shlex.split(attempt["command"])
        assert record["command"] == (trained.path / "RampMerge-v1" / "command.txt").read_text().strip()
        assert record["settings"] == {**settings.as_dict(), "conf_files": {"quadq_tuned": str(tuned)}}
        assert record["wall_seconds"] == trained.timing["wall_seconds"] and record["started"] < record["finished"]
        assert record["filed_from"] == {"train_py_folder": str(folder.resolve())}
        assert dest / record["run_dir"] == run.run_dir(dest)
        assert compare.is_finished(run, dest, settings)  # compare --conf-file quadq=... would not train it again
        assert not any(name.endswith((".zip", ".pkl")) for name in files(run.log_folder(dest)))
    history = [json.loads(line) for line in (dest / "invocations.jsonl").read_text().splitlines()]
    assert sorted(line["command"] for line in history) == [compare.read_run_file(compare.Run(
        "quadq-tuned", "RampMerge-v1", s), dest)["command"] for s in (0, 1)]  # fmt: skip
    assert history[0]["time"] <= history[1]["time"] and {line["backend"] for line in history} == {"train.py"}
    compare.main(["--report-only", "--out", str(dest)])
    results = pd.read_csv(dest / "results.csv")
    assert sorted(zip(results["seed"], results["checkpoint"], strict=True)) == [(0, 1), (0, 2), (1, 1), (1, 2)]
    text = (dest / "report.md").read_text()
    assert "| QuadQ-tuned | 2/2 |" in text and all(f"    {line['command']}" in text for line in history)
    assert "ran by hand" in text

    before = {path: path.read_bytes() for path in dest.rglob("*") if path.is_file()}
    assert archive.file_train_runs(folders, dest, "quadq-tuned", "ran by hand") == [
        compare.Run("quadq-tuned", "RampMerge-v1", s) for s in (0, 1)]  # fmt: skip
    assert {path: path.read_bytes() for path in dest.rglob("*") if path.is_file()} == before  # the same runs: no change

    with pytest.raises(SystemExit, match="already holds quadq-tuned/RampMerge-v1/seed0"):
        archive.file_train_runs(folders[:1], dest, "quadq-tuned", "another note")
    other = tmp_path / "other"
    with pytest.raises(SystemExit, match=f"ran with the config {tuned}, quadq uses quadq"):
        archive.file_train_runs(folders, other, "quadq", "why")
    with pytest.raises(SystemExit, match="is a quadq run, sac is sac"):
        archive.file_train_runs(folders, other, "sac", "why")
    with pytest.raises(SystemExit, match=r"the same env and seed more than once: \['quadq-tuned/RampMerge-v1/seed0'\]"):
        archive.file_train_runs([folders[0], folders[0]], other, "quadq-tuned", "why")
    changed = tmp_path / "changed"
    shutil.copytree(folders[0], changed)
    config = RunFolder.find(changed)[0].path / "RampMerge-v1" / "config.yml"
    config.write_text(config.read_text().replace("- gamma\n    - 0.99", "- gamma\n    - 0.95"))
    with pytest.raises(SystemExit, match=f"{changed}.* not trained with quadq-tuned's hyperparameters .*gamma 0.95 -> 0.99"):
        archive.file_train_runs([changed], other, "quadq-tuned", "why")
    state = RunFolder.find(changed)[0].path / "checkpoints" / "state.json"
    state.write_text(json.dumps({**json.loads(state.read_text()), "completed": 1}))
    with pytest.raises(SystemExit, match=r"is not finished \(1 of its checkpoints\)"):
        archive.file_train_runs([changed], other, "quadq-tuned", "why")
    with pytest.raises(SystemExit, match=r"holds 0 train\.py runs"):
        archive.file_train_runs([tmp_path / "empty"], other, "quadq-tuned", "why")
    assert not other.exists()  # nothing filed by a refusal
    with pytest.raises(SystemExit):  # a train.py folder beside a comparison's, or without --as
        archive.main([str(folders[0]), str(dest), str(other), "--as", "quadq-tuned", "--note", "why"])
    with pytest.raises(SystemExit):
        archive.main([str(folders[0]), str(other)])


def test_train_py_lines_of_the_history_plan_no_runs(tmp_path):
    """A train.py run filed after a compare invocation leaves that invocation's matrix as the report's plan."""
    planned = ["quadq/RampMerge-v1/seed0", "td3/RampMerge-v1/seed0"]
    filed = {"command": "train.py", "time": 2.0, "backend": "train.py", "runs": ["quadq-tuned/RampMerge-v1/seed0"]}
    lines = [{"command": "compare", "time": 1.0, "runs": planned}, filed]
    (tmp_path / "invocations.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    assert report.planned_runs(tmp_path) == [compare.Run.parse(name) for name in planned]

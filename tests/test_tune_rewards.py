"""Reward-weight tuning (``python -m sb3_quadq.experiments.tune_rewards``): tiny studies on SQLite and on a PostgreSQL
server."""

import json
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest
import yaml
from optuna.trial import TrialState

from sb3_quadq import cli
from sb3_quadq.envs.rewards import RAMP_MERGE_WEIGHTS
from sb3_quadq.experiments import tune_rewards
from sb3_quadq.experiments.matrix import ENTRIES

ROOT = Path(__file__).resolve().parents[1]
POSTGRES_ENV = "SB3_QUADQ_TEST_POSTGRES_URL"
# The committed RampMerge-v1 entry, sized for a few hundred steps (no pre-training, learning from step 100).
TINY_CONFIG = {
    "RampMerge-v1": dict(
        n_timesteps=200,
        policy="QuadQPolicy",
        learning_rate=1e-3,
        buffer_size=2000,
        learning_starts=100,
        batch_size=32,
        gamma=0.95,
        pretrain_steps=0,
        exploration_noise_std=0.1,
    )
}


@pytest.fixture
def conf_file(tmp_path):
    path = tmp_path / "tiny.yml"
    path.write_text(yaml.safe_dump(TINY_CONFIG))
    return path


def tiny_args(conf_file: Path, out: Path, storage: str, study_name: str, n_trials: int, *extra: str) -> list[str]:
    return ["--env", "RampMerge-v1", "--algo", "quadq", "--n-trials", str(n_trials), "--n-timesteps", "200",
            "--storage", storage, "--study-name", study_name, "--out", str(out), "--conf-file", str(conf_file),
            "--n-checkpoints", "2", "--checkpoint-episodes", "2", "--checkpoint-envs", "2", *extra]  # fmt: skip


def tune_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "sb3_quadq.experiments.tune_rewards", *args]


def sqlite(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'study.db'}"


# -- pieces ----------------------------------------------------------------------------------------------------------


def test_default_ranges_are_a_decade_around_the_paper():
    assert tune_rewards.paper_weights("RampMerge-v1") == RAMP_MERGE_WEIGHTS
    ranges = tune_rewards.default_ranges("LaneChange-v0")
    assert ranges["yaw_rate"] == pytest.approx((0.2, 20.0))
    assert set(ranges) == {"lateral_deviation", "action", "yaw_rate", "time"}


def test_summary_counts_unfinished_episodes_at_the_time_limit():
    rows = pd.DataFrame({"checkpoint": [2] * 4, "timesteps": [200] * 4, "return": [-1.0, -2.0, -3.0, -4.0],
                         "is_success": [1.0, 1.0, 0.0, 0.0], "crashed": [0.0, 0.0, 1.0, 0.0],
                         "completion_time": [10.0, 12.0, math.nan, math.nan], "rms_jerk": [0.5, 1.5, 2.0, 0.0],
                         "mean_abs_long_acc": [1.0] * 4, "mean_abs_lat_acc": [0.5] * 4, "peak_yaw_rate": [0.1] * 4,
                         "min_gap": [5.0, 3.0, 0.0, math.inf], "min_ttc": [2.0, 1.0, 0.0, math.inf]})  # fmt: skip
    summary = tune_rewards.summarize_checkpoint(rows, duration=40.0)
    assert summary["collision_rate"] == 0.25
    assert summary["success_rate"] == 0.5
    assert summary["completion_time"] == pytest.approx((10 + 12 + 40 + 40) / 4)
    assert summary["rms_jerk"] == pytest.approx(1.0)
    assert summary["min_gap"] == 0.0
    weights = {"collision_rate": 1.0, "rms_jerk": 2.0, "completion_time": 1.0}
    assert tune_rewards.scalarized(summary, weights, 40.0) == pytest.approx(0.25 + 2.0 + 25.5 / 40)
    # A lane-keeping episode (no command, a success without a completion time) poses no task: it is left out of the
    # completion time, not counted as the time limit.
    lane_change = pd.concat([rows, rows.iloc[[0]].assign(completion_time=math.nan)], ignore_index=True)
    lane_change["commanded"] = [1.0, 1.0, 1.0, 1.0, 0.0]
    summary = tune_rewards.summarize_checkpoint(lane_change, duration=40.0)
    assert summary["completion_time"] == pytest.approx((10 + 12 + 40 + 40) / 4) and summary["success_rate"] == 0.6
    assert math.isnan(tune_rewards.summarize_checkpoint(lane_change.iloc[[4]], 40.0)["completion_time"])
    # How the episodes ended: the rate of each termination reason that occurred.
    merge = rows.assign(termination_reason=["success", "success", "collision", "forced_braking"])
    endings = {k: v for k, v in tune_rewards.summarize_checkpoint(merge, 40.0).items() if k.startswith("ending_")}
    assert endings == {"ending_collision": 0.25, "ending_forced_braking": 0.25, "ending_success": 0.5}


def test_trials_table_counts_a_reason_a_trial_never_saw_as_none_of_its_endings():
    study = optuna.create_study(directions=["minimize"] * 3)
    distributions = {"action": optuna.distributions.FloatDistribution(0.1, 10)}
    for action, endings in ((1.0, {"ending_success": 1.0}), (2.0, {"ending_success": 0.7, "ending_unsafe_merge": 0.3})):
        metrics = {**dict.fromkeys(tune_rewards.OBJECTIVE_KEYS, 0.0), "success_rate": endings["ending_success"], **endings}
        study.add_trial(optuna.trial.create_trial(params={"action": action}, distributions=distributions,
                                                  values=[0.0] * 3, user_attrs=metrics))  # fmt: skip
    study.add_trial(optuna.trial.create_trial(params={"action": 3.0}, distributions=distributions,
                                              state=TrialState.FAIL, user_attrs={"error": "boom"}))  # fmt: skip
    table = tune_rewards.trials_table(study, {"action": 1.0}).set_index("number")
    assert table["ending_unsafe_merge"].tolist()[:2] == [0.0, 0.3]
    assert math.isnan(table.loc[2, "ending_unsafe_merge"]) and math.isnan(table.loc[2, "ending_success"])


def test_a_study_with_the_earlier_completion_time_is_not_continued():
    settings = {"env": "LaneChange-v0", "n_timesteps": 200, "completion_time": tune_rewards.COMPLETION_TIME}
    study = optuna.create_study(study_name="old")
    for key, value in settings.items():
        study.set_user_attr(key, value)
    tune_rewards.check_settings(study, settings)  # the same settings: continued
    tune_rewards.check_settings(optuna.create_study(), settings)  # nothing recorded yet: another worker is creating it
    earlier = optuna.create_study(study_name="earlier")
    earlier.set_user_attr("env", "LaneChange-v0")  # settings recorded, but not the completion time's definition
    with pytest.raises(SystemExit, match="study 'earlier' was made by an earlier tuner whose completion time"):
        tune_rewards.check_settings(earlier, settings)


def test_a_worker_joining_while_the_study_is_created_continues_it(tmp_path, conf_file, monkeypatch):
    """The creator writes the settings one attribute at a time: a second worker that loads the study between two of
    them must see a study being created, never an earlier tuner's (CI once saw ``env`` before ``completion_time``)."""
    storage = optuna.storages.RDBStorage(sqlite(tmp_path))
    args = tune_rewards.parse_args(tiny_args(conf_file, tmp_path / "out", sqlite(tmp_path), "joined", 1))
    settings, seen = tune_rewards.study_settings(args), []
    set_user_attr = optuna.Study.set_user_attr

    def set_then_join(study, key, value):
        set_user_attr(study, key, value)
        joined = optuna.load_study(study_name="joined", storage=storage)
        tune_rewards.check_settings(joined, settings)  # raises SystemExit if it took the study for another's
        seen.append(dict(joined.user_attrs))

    monkeypatch.setattr(optuna.Study, "set_user_attr", set_then_join)
    tune_rewards.open_study(args, storage)
    assert len(seen) == len(settings) and seen[-1] == settings


def test_pareto_front_and_knee():
    points = np.array([[0.0, 1.0, 10.0], [0.0, 0.5, 12.0], [0.0, 1.0, 12.0], [0.5, 0.1, 9.0]])
    assert list(tune_rewards.non_dominated(points)) == [True, True, False, True]
    study = optuna.create_study(directions=["minimize"] * 3)
    for values, success in zip(points, [1.0, 1.0, 1.0, 0.5], strict=True):  # trial 3 is infeasible
        metrics = {**dict(zip(tune_rewards.OBJECTIVE_KEYS, values, strict=True)), "success_rate": success}
        study.add_trial(optuna.trial.create_trial(params={"action": 1.0},
                                                  distributions={"action": optuna.distributions.FloatDistribution(0.1, 10)},
                                                  values=list(values), user_attrs=metrics,
                                                  constraints={"success_rate": 0.8 - success}))  # fmt: skip
    table = tune_rewards.trials_table(study, {"action": 1.0})
    assert table["paper_weights"].all() and "w_action" in table
    front = tune_rewards.pareto_front(study, table)
    assert sorted(front["number"]) == [0, 1]
    assert front.loc[front["knee"], "number"].tolist() == [0]
    # No feasible trial: the non-dominated ones among all completed trials.
    infeasible = optuna.create_study(directions=["minimize"] * 3)
    for trial in study.trials:
        infeasible.add_trial(optuna.trial.create_trial(params=trial.params, distributions=trial.distributions,
                                                       values=trial.values, user_attrs=trial.user_attrs,
                                                       constraints={"success_rate": 1.0}))  # fmt: skip
    assert sorted(tune_rewards.pareto_front(infeasible, tune_rewards.trials_table(infeasible, {}))["number"]) == [0, 1, 3]


def test_importances_name_the_weight_that_drives_each_objective():
    distributions = {name: optuna.distributions.FloatDistribution(0.01, 10.0, log=True) for name in ("action", "time")}
    study = optuna.create_study(directions=["minimize"] * 3)
    rng = np.random.default_rng(0)
    for _ in range(30):
        params = {name: float(10 ** rng.uniform(-2, 1)) for name in distributions}
        # The jerk follows the action weight alone, the completion time the time weight alone; no collision anywhere.
        metrics = {"collision_rate": 0.0, "rms_jerk": 1.0 / params["action"], "completion_time": 20 - math.log(params["time"]),
                   "success_rate": 1.0}  # fmt: skip
        study.add_trial(optuna.trial.create_trial(params=params, distributions=distributions, user_attrs=metrics,
                                                  values=[metrics[key] for key in tune_rewards.OBJECTIVE_KEYS]))  # fmt: skip
    frame = tune_rewards.importances(study)
    assert list(frame.columns) == [*tune_rewards.OBJECTIVE_KEYS, "success_rate"] and list(frame.index) == ["action", "time"]
    assert frame.loc["action", "rms_jerk"] > 0.9 and frame.loc["time", "completion_time"] > 0.9
    assert frame["rms_jerk"].sum() == pytest.approx(1.0)
    assert frame["collision_rate"].isna().all() and frame["success_rate"].isna().all()  # constant: nothing to explain
    assert frame.equals(tune_rewards.importances(study))  # seeded
    assert tune_rewards.importances(optuna.create_study(directions=["minimize"] * 3)).empty
    # Which way each weight pushes: a heavier action weight, less jerk; a heavier time weight, a shorter completion.
    table = tune_rewards.trials_table(study, {"action": 1.0, "time": 1.0})
    signs = tune_rewards.correlations(table)
    assert list(signs.index) == ["action", "time"] and list(signs.columns) == list(frame.columns)
    assert signs.loc["action", "rms_jerk"] == pytest.approx(-1.0)
    assert signs.loc["time", "completion_time"] == pytest.approx(-1.0)
    assert abs(signs.loc["time", "rms_jerk"]) < 0.5 and signs["success_rate"].isna().all()
    # A copy of an earlier trial's weights (recorded with its result under --scalarize) is counted once.
    copies = pd.concat([table, table.iloc[[0] * 30].assign(repeat_of_trial=0.0)], ignore_index=True)
    assert tune_rewards.correlations(copies).equals(signs)
    copied = optuna.create_study(directions=["minimize"] * 3)
    copied.add_trials(study.trials)
    for _ in range(30):  # completed copies of trial 0 would weigh its weights 31 times in fANOVA's forest
        first = study.trials[0]
        copied.add_trial(optuna.trial.create_trial(params=first.params, distributions=first.distributions, values=first.values,
                                                   user_attrs={**first.user_attrs, "repeat_of_trial": 0}))  # fmt: skip
    assert tune_rewards.importances(copied).equals(frame)


def test_paper_standing_lists_the_trials_that_dominate_it():
    table = pd.DataFrame({"number": [0, 1, 2, 3, 4], "state": ["COMPLETE"] * 4 + ["FAIL"],
                          "paper_weights": [True, False, False, False, False],
                          "collision_rate": [0.0, 0.0, 0.0, 0.0, math.nan], "rms_jerk": [1.0, 0.5, 2.0, 0.2, math.nan],
                          "completion_time": [10.0, 9.0, 5.0, 8.0, math.nan],
                          "success_rate": [1.0, 1.0, 1.0, 0.5, math.nan]})  # fmt: skip
    table["feasible"] = table["success_rate"] >= 0.8
    front = table.iloc[[1, 2]]
    standing = tune_rewards.paper_standing(table, front)
    # Trial 3 is better on every objective but infeasible; trial 2 is faster but less comfortable.
    assert standing == {"trial": 0, "collision_rate": 0.0, "rms_jerk": 1.0, "completion_time": 10.0, "success_rate": 1.0,
                        "on_front": False, "dominated_by": [1]}  # fmt: skip
    assert tune_rewards.paper_standing(table.assign(paper_weights=False), front) is None


def test_storage_password_is_masked():
    url = "postgresql+psycopg2://tuner:s3cret@db.example:5432/tune"
    assert "s3cret" not in tune_rewards.mask_url(url)
    assert tune_rewards.mask_url(url).startswith("postgresql+psycopg2://tuner:***@db.example")
    assert tune_rewards.scrub("could not connect with s3cret", url) == "could not connect with ***"
    assert tune_rewards.mask_url("sqlite:///tune.db") == "sqlite:///tune.db"


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--range", "action=5:0.5"], "--range 'action=5:0.5': need 0 < LOW < HIGH"),
        (["--range", "action=0:1"], "--range 'action=0:1': need 0 < LOW < HIGH"),
        (["--range", "action=0.1"], "--range 'action=0.1': expected NAME=LOW:HIGH with numbers"),
        (["--range", "yaw_rate=0.1:1"], "--range 'yaw_rate=0.1:1': unknown weight 'yaw_rate'"),
        (["--range", "action"], "--range 'action': expected NAME=VALUE"),
        (["--range", "action=2e6:1e7"], "HIGH must be <= 1e+06, the largest weight the env accepts"),
        (["--n-trials", "-1"], "--n-trials must be >= 0"),
        (["--min-success", "1.5"], "--min-success must be in [0, 1]"),
        (["--scalarize", "--objective-weight", "comfort=1"], "unknown objective 'comfort'"),
        (["--objective-weight", "rms_jerk=2"], "--objective-weight only applies with --scalarize"),
    ],
)
def test_invalid_flags_are_clear_errors(tmp_path, conf_file, capsys, flags, message):
    with pytest.raises(SystemExit) as error:
        tune_rewards.main(tiny_args(conf_file, tmp_path / "out", sqlite(tmp_path), "s", 1, *flags))
    assert error.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "study.db").exists()


# -- studies ---------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_sqlite_study_end_to_end(tmp_path, conf_file):
    out, storage = tmp_path / "out", sqlite(tmp_path)
    result = subprocess.run(tune_cmd(*tiny_args(conf_file, out, storage, "e2e", 2)), capture_output=True, text=True,
                            timeout=600, cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    first_front = pd.read_csv(out / "pareto_front.csv")
    knee = int(first_front.loc[first_front["knee"], "number"].iloc[0])  # the third trial may move the knee
    # The same command continues the study (here through the console entry point's table, with --export).
    cli.main(["tune-rewards", *tiny_args(conf_file, out, storage, "e2e", 1, "--export", "0")])

    study = optuna.load_study(study_name="e2e", storage=storage)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 3
    assert study.trials[0].params == pytest.approx(RAMP_MERGE_WEIGHTS)  # the paper's weights, enqueued once
    assert len({tuple(sorted(t.params.items())) for t in study.trials}) == 3
    for trial in study.trials:
        assert trial.values == [trial.user_attrs[key] for key in tune_rewards.OBJECTIVE_KEYS]
        assert 0 <= trial.user_attrs["success_rate"] <= 1 and trial.user_attrs["timesteps"] == 200

    front = pd.read_csv(out / "pareto_front.csv")
    assert len(front) >= 1 and front["knee"].sum() == 1
    assert set(tune_rewards.OBJECTIVE_KEYS) <= set(front.columns) and "w_action" in front
    assert len(pd.read_csv(out / "trials.csv")) == 3
    importance = pd.read_csv(out / "importances.csv", index_col="weight")
    assert set(importance.index) == set(RAMP_MERGE_WEIGHTS) and "rms_jerk" in importance
    summary = json.loads((out / "study.json").read_text())
    paper = summary["paper_weights"]
    assert paper["trial"] == 0 and paper["success_rate"] == study.trials[0].user_attrs["success_rate"]
    png = (out / "pareto_front.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    snippet = yaml.safe_load((out / "config_trial_0.yml").read_text())
    assert snippet["RampMerge-v1"]["env_kwargs"]["config"]["reward_weights"] == pytest.approx(RAMP_MERGE_WEIGHTS)

    # The knee point's snippet, written by the first run, trains unchanged through train.py --conf-file.
    knee_config = out / f"config_trial_{knee}.yml"
    result = subprocess.run([sys.executable, str(ROOT / "train.py"), "--algo", "quadq", "--env", "RampMerge-v1",
                             "--conf-file", str(knee_config), "-n", "200", "--n-checkpoints", "0", "--eval-freq", "-1",
                             "-f", str(tmp_path / "logs")], capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    run_config = dict(yaml.load(next((tmp_path / "logs").glob("quadq/RampMerge-v1_*/RampMerge-v1/config.yml")).read_text(),
                                Loader=yaml.UnsafeLoader))  # fmt: skip
    assert run_config["env_kwargs"]["config"]["reward_weights"] == pytest.approx(study.trials[knee].params)

    # Continuing with other settings would mix incomparable trials.
    with pytest.raises(SystemExit, match="was made with --n-timesteps=200"):
        tune_rewards.main([*tiny_args(conf_file, out, storage, "e2e", 0), "--n-timesteps", "300"])
    with pytest.raises(SystemExit, match="--export 7: study 'e2e' has no trial 7"):
        tune_rewards.main(tiny_args(conf_file, out, storage, "e2e", 0, "--export", "7"))


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:Fixed parameter action with value 5000000.0 is out of range")
def test_failed_trial_is_recorded_and_the_study_continues(tmp_path, conf_file):
    out, storage = tmp_path / "out", sqlite(tmp_path)
    tune_rewards.main(tiny_args(conf_file, out, storage, "fail", 0, "--no-paper-trial"))  # creates the study
    # Above the env's largest allowed weight (1e6): train.py's env config check raises, the trial fails.
    optuna.load_study(study_name="fail", storage=storage).enqueue_trial({"action": 5e6})
    tune_rewards.main(tiny_args(conf_file, out, storage, "fail", 2))

    trials = optuna.load_study(study_name="fail", storage=storage).trials
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE]
    assert "Invalid config value for \"reward_weights['action']\": 5000000.0" in trials[0].user_attrs["error"]
    table = pd.read_csv(out / "trials.csv")
    assert table.loc[0, "state"] == "FAIL" and "reward_weights" in table.loc[0, "error"]
    assert list(pd.read_csv(out / "pareto_front.csv")["number"]) == [1]


def default_sigint() -> None:
    """In the child: Ctrl-C's default action, also where the tests run with SIGINT ignored (nohup ... &)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_ctrl_c_leaves_the_storage_consistent(tmp_path, conf_file):
    out, storage = tmp_path / "out", sqlite(tmp_path)
    process = subprocess.Popen(tune_cmd(*tiny_args(conf_file, out, storage, "int", 3)), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, cwd=tmp_path, preexec_fn=default_sigint)  # fmt: skip
    log = out / "trials" / "0" / "train.log"
    deadline = time.monotonic() + 120
    while not (log.is_file() and "Using cpu device" in log.read_text()):  # the training has started
        assert process.poll() is None and time.monotonic() < deadline, process.stdout.read()
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 130, output[-3000:]
    trials = optuna.load_study(study_name="int", storage=storage).trials
    assert [t.state for t in trials] == [TrialState.FAIL]
    assert trials[0].user_attrs["error"] == "interrupted (Ctrl-C)"
    # The trial's training was stopped with the tuner.
    trial_folder = str(out / "trials" / "0")
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            assert trial_folder not in cmdline.read_bytes().decode(errors="replace")
        except OSError:  # the process ended while we looked
            continue
    assert (out / "trials.csv").is_file()


@pytest.mark.slow
def test_scalarized_study_reports_each_checkpoint(tmp_path, conf_file):
    out, storage = tmp_path / "out", sqlite(tmp_path)
    tune_rewards.main(tiny_args(conf_file, out, storage, "scalar", 2, "--scalarize", "--pruner-startup-trials", "1",
                                "--objective-weight", "rms_jerk=0.5"))  # fmt: skip
    study = optuna.load_study(study_name="scalar", storage=storage)
    assert len(study.directions) == 1
    for trial in study.trials:
        assert trial.state in (TrialState.COMPLETE, TrialState.PRUNED)
        assert list(trial.intermediate_values) == ([100, 200] if trial.state == TrialState.COMPLETE else [100])
    first = study.trials[0]
    attrs = first.user_attrs
    expected = attrs["collision_rate"] + 0.5 * attrs["rms_jerk"] + attrs["completion_time"] / 40  # 40 s: the time limit
    assert first.value == pytest.approx(expected)
    assert first.intermediate_values[200] == pytest.approx(expected)
    assert list(out.glob("config_trial_*.yml"))


def postgres_url() -> str:
    url = os.environ.get(POSTGRES_ENV)
    if not url:
        pytest.skip(f"no PostgreSQL server: set {POSTGRES_ENV} (CI's .ci/run starts one)")
    return url


@pytest.mark.slow
def test_two_workers_on_one_postgres_server(tmp_path, conf_file):
    url = postgres_url()  # set: the server must be reachable (a failure here is a real failure)
    from sqlalchemy.engine import make_url

    password = make_url(url).password
    study_name = f"workers-{uuid.uuid4().hex[:8]}"
    workers = [subprocess.Popen(tune_cmd(*tiny_args(conf_file, tmp_path / f"out{i}", url, study_name, 3)),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
               for i in range(2)]  # fmt: skip
    try:
        outputs = [worker.communicate(timeout=600)[0] for worker in workers]
        for worker, output in zip(workers, outputs, strict=True):
            assert worker.returncode == 0, output[-3000:]
        study = optuna.load_study(study_name=study_name, storage=url)
        trials = study.trials
        assert len(trials) == 6 and all(t.state == TrialState.COMPLETE for t in trials)
        assert sorted(t.number for t in trials) == list(range(6))
        assert len({tuple(sorted(t.params.items())) for t in trials}) == 6
        assert sum(t.params == pytest.approx(RAMP_MERGE_WEIGHTS) for t in trials) == 1
        # Both workers ran trials, and each trial ran on exactly one of them.
        folders = [sorted(int(p.name) for p in (tmp_path / f"out{i}" / "trials").iterdir()) for i in range(2)]
        assert len(folders[0]) == len(folders[1]) == 3 and sorted(folders[0] + folders[1]) == list(range(6))
        if password:  # never printed or written
            assert all(password not in output for output in outputs)
            for path in tmp_path.rglob("*"):
                if path.is_file() and path.suffix in (".json", ".csv", ".yml", ".log", ".txt"):
                    assert password not in path.read_text(errors="replace"), path
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
        optuna.delete_study(study_name=study_name, storage=url)


# -- faults (issue 11 item 5) ----------------------------------------------------------------------------------------


def test_a_second_study_cannot_take_over_the_out_folder(tmp_path, conf_file):
    out, storage = tmp_path / "out", sqlite(tmp_path)
    tune_rewards.main(tiny_args(conf_file, out, storage, "first", 0))
    outputs = {name: (out / name).read_text() for name in ("study.json", "trials.csv")}
    with pytest.raises(SystemExit, match="holds the outputs of study 'first'"):
        tune_rewards.main(tiny_args(conf_file, out, storage, "second", 0))
    assert {name: (out / name).read_text() for name in outputs} == outputs
    tune_rewards.main(tiny_args(conf_file, out, storage, "first", 0))  # the same study continues


@pytest.mark.slow
def test_a_command_whose_trials_all_failed_exits_non_zero(tmp_path, conf_file):
    out, storage = tmp_path / "out", sqlite(tmp_path)
    tune_rewards.main(tiny_args(conf_file, out, storage, "failing", 0, "--no-paper-trial"))
    optuna.load_study(study_name="failing", storage=storage).enqueue_trial({"action": 5e6})
    with pytest.raises(SystemExit, match="none of this command's 1 trials completed"):
        tune_rewards.main(tiny_args(conf_file, out, storage, "failing", 1))
    assert (out / "trials.csv").is_file()  # the outputs are still written


@pytest.mark.slow
def test_a_trial_whose_worker_died_after_its_training_is_recorded(tmp_path, conf_file):
    out, storage = tmp_path / "out", sqlite(tmp_path)
    tune_rewards.main(tiny_args(conf_file, out, storage, "died", 0))  # creates the study, the paper's weights enqueued
    args = tune_rewards.parse_args(tiny_args(conf_file, out, storage, "died", 0))
    study = optuna.load_study(study_name="died", storage=storage)
    runner = tune_rewards.TrialRunner(args, args.base, args.ranges)
    trial = study.ask()
    weights = runner.sample(trial)
    assert weights == pytest.approx(RAMP_MERGE_WEIGHTS)
    trial_dir = (out / "trials" / str(trial.number)).resolve()
    conf = trial_dir / "config.yml"
    tune_rewards.write_zoo_config(conf, tune_rewards.zoo_config(args.base, args.env, weights, args.n_timesteps), "test")
    trial.set_user_attr("trial_dir", str(trial_dir))
    metrics = runner.train(trial, trial_dir, conf)  # the training finishes ...
    study._storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)  # ... and the worker dies: stale, FAIL
    tune_rewards.main(tiny_args(conf_file, out, storage, "died", 0))
    trials = optuna.load_study(study_name="died", storage=storage).trials
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE]
    assert trials[1].user_attrs["recovered_from_trial"] == 0 and trials[1].params == pytest.approx(RAMP_MERGE_WEIGHTS)
    assert trials[1].values == pytest.approx([metrics[key] for key in tune_rewards.OBJECTIVE_KEYS])
    tune_rewards.main(tiny_args(conf_file, out, storage, "died", 0))  # recorded once
    assert len(optuna.load_study(study_name="died", storage=storage).trials) == 2


@pytest.mark.parametrize("scalarize", [False, True])
def test_a_trial_with_the_weights_of_a_completed_one_is_not_trained_again(tmp_path, conf_file, scalarize):
    """NSGA-II: pruned (a copy would enter the next parents twice); TPE (--scalarize): the earlier trial's result."""
    out, storage = tmp_path / "out", sqlite(tmp_path)
    extra = ["--scalarize"] if scalarize else []
    tune_rewards.main(tiny_args(conf_file, out, storage, "repeat", 1, *extra))  # trial 0: the paper's weights, trained
    study = optuna.load_study(study_name="repeat", storage=storage)
    study.enqueue_trial(dict(RAMP_MERGE_WEIGHTS))  # as NSGA-II's child of one parent that mutation left unchanged
    tune_rewards.main(tiny_args(conf_file, out, storage, "repeat", 1, *extra))
    first, second = optuna.load_study(study_name="repeat", storage=storage).trials
    assert second.params == first.params and second.user_attrs["repeat_of_trial"] == 0
    assert not (out / "trials" / "1").exists()  # not trained again
    if scalarize:
        assert second.state == TrialState.COMPLETE and second.values == first.values
        assert second.user_attrs["trial_dir"] == first.user_attrs["trial_dir"]
        assert second.constraints == first.constraints
    else:
        assert second.state == TrialState.PRUNED and "success_rate" not in second.user_attrs
        assert pd.read_csv(out / "pareto_front.csv")["number"].tolist() == [0]
    table = pd.read_csv(out / "trials.csv")
    assert table.loc[table["number"] == 1, "repeat_of_trial"].item() == 0


def test_a_worker_continued_with_its_sampler_seed_does_not_replay_its_draws(tmp_path, conf_file):
    """Each command of a worker with ``--sampler-seed 1`` draws anew: the same seed on the same study would give its
    first command's weights again (to be trained twice)."""
    args = tune_rewards.parse_args(tiny_args(conf_file, tmp_path / "out", sqlite(tmp_path), "reseed", 0,
                                             "--sampler-seed", "1", "--no-paper-trial"))  # fmt: skip
    runner = tune_rewards.TrialRunner(args, args.base, args.ranges)
    drawn = []
    for _ in range(3):  # three commands of the same worker, one trial each
        study = tune_rewards.open_study(args, tune_rewards.make_storage(args.storage))
        trial = study.ask()
        drawn.append(runner.sample(trial))
        study.tell(trial, [0.0, 1.0, 10.0])
    assert len({tuple(sorted(weights.items())) for weights in drawn}) == 3
    fresh = tune_rewards.open_study(args, tune_rewards.make_storage(f"sqlite:///{tmp_path / 'other.db'}"))
    assert runner.sample(fresh.ask()) == drawn[0]  # a new study starts from the seed itself
    assert tune_rewards.sampler_seed(1, 0) == 1 and tune_rewards.sampler_seed(None, 5) is None
    assert tune_rewards.sampler_seed(1, 5) == tune_rewards.sampler_seed(1, 5) != tune_rewards.sampler_seed(1, 6)


FRONT_CONFIGS = [("knee", "quadq_fast_rewards_knee.yml", "quadq-fast-rewards-knee"),
                 ("fastest", "quadq_fast_rewards_fast.yml", "quadq-fast-rewards-fast")]


@pytest.mark.parametrize(("point", "config", "entry"), FRONT_CONFIGS)
def test_the_merge_front_configs_are_the_committed_studys_points_on_quadq_fast(point, config, entry):
    """zoo_configs/quadq_fast_rewards_{knee,fast}.yml (compare's quadq-fast-rewards-knee / -fast): quadq_fast.yml's
    RampMerge-v1 entry, the config the study's trials ran, with the weights of a point of the committed study's front:
    the knee that the study exported, and the front's shortest completion time."""
    folder = ROOT / "docs" / "results" / "tuning" / "RampMerge-v1"
    front = pd.read_csv(folder / "pareto_front.csv")
    if point == "knee":
        number = json.loads((folder / "study.json").read_text())["exported_trial"]
        assert front.loc[front["knee"], "number"].tolist() == [number]
    else:
        number = int(front.loc[front["completion_time"].idxmin(), "number"])
    row = pd.read_csv(folder / "trials.csv").set_index("number").loc[number]
    zoo_entry = yaml.safe_load((ROOT / "zoo_configs" / config).read_text())["RampMerge-v1"]
    weights = zoo_entry.pop("env_kwargs")["config"]["reward_weights"]
    assert weights == pytest.approx({name: row[f"w_{name}"] for name in RAMP_MERGE_WEIGHTS}, rel=1e-12)
    assert zoo_entry == yaml.safe_load((ROOT / "zoo_configs" / "quadq_fast.yml").read_text())["RampMerge-v1"]
    assert ENTRIES[entry].conf_file == config

"""Bad input, each case as a user meets it: one line naming what is wrong, exit code 2, no
traceback, and nothing written to the storage. A diverging trial is failed with its reason and the
study goes on; too many of them stop the workers with a clear line."""

import shutil
import socket
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import optuna
import pytest
import torch
from optuna.trial import TrialState

from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.study.storage import open_storage
from swiftdiff.study.worker import Objective
from swiftdiff.teachers.entry import list_teachers
from tests.study.conftest import cli, load

SPACE = {
    "lr": {"low": 1.0e-4, "high": 1.0e-2, "log": True},
    "num_layers": {"low": 1, "high": 3},
    "latent_dim": {"low": 16, "high": 48, "step": 16},
}


def assert_one_line_error(capsys, args, *fragments) -> None:
    code, _, error = cli(capsys, *args)
    lines = error.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in error, error
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def wrong_layout(folder):
    folder.mkdir()
    np.savez(folder / "data_3d_h36m.npz", positions_3d={"S1": {"Walking": np.zeros((300, 17, 3))}})
    return folder


def corrupted_checkpoint(path):
    path.write_bytes(b"PK\x03\x04 not really a checkpoint")
    return path


def foreign_checkpoint(path):
    torch.save({"epoch": 3, "model": {}}, path)
    return path


SPEC_CASES = {
    "malformed YAML": (None, "not valid YAML"),
    "unknown field": ({"epochs": 3}, "epochs: unknown field"),
    "inverted bounds": ({"search_space": {**SPACE, "lr": {"low": 1e-2, "high": 1e-4}}}, "must be below high"),
    "unknown case": ({"case": "fastest"}, "case: 'fastest' does not exist"),
    "validation fraction of one": ({"validation": {"fraction": 1}}, "validation.fraction: a share of the training"),
    "a quantile of one": ({"realtime": {"quantile": 1.0}}, "realtime.quantile: a quantile below 1"),
    "a budget of none": ({"realtime": {"budget_ms": 0}}, "realtime.budget_ms: must be positive"),
    "negative validation fraction": ({"validation": {"fraction": -0.1}}, "validation.fraction: must be positive"),
    "preset outside the space": (
        {"sampler": {"start_with_preset": True}, "search_space": {**SPACE, "latent_dim": {"low": 32, "high": 64}}},
        "sampler.start_with_preset: the preset's latent_dim 16 lies outside search_space.latent_dim",
    ),
    "unknown precision": ({"timing": {"precision": "half"}}, "timing.precision: 'half' is not one of float32"),
    "a negative training seed": ({"training": {"epochs": 1, "seed": -1}}, "training.seed: a seed is 0 or more"),
    # 20 epochs warm up for 2 (10 %): a first rung at 2 judges students in the warm-up's loss spike
    "a first rung in the warm-up": (
        {"training": {"epochs": 20}, "pruner": {"type": "SuccessiveHalvingPruner", "min_resource": 2}},
        "pruner.min_resource: the first rung must lie past stage 2's warm-up (2 epochs)",
    ),
    "a first rung left to Optuna": (
        {"training": {"epochs": 20}, "pruner": {"type": "HyperbandPruner"}}, "give an epoch count above 2, got None"
    ),
    "a pruner Optuna does not have": (
        {"pruner": {"type": "SuccessiveHalving"}},
        "pruner.type: 'SuccessiveHalving' is not an optuna.pruners class (choose from: HyperbandPruner,",
    ),
    "a moving average that does not decay": (
        {"pruner": {"type": "MedianPruner", "moving_average": 1.0}},
        "pruner.moving_average: the decay a step of the weights' moving average, a number between 0 and 1 "
        "(e.g. 0.998), got 1.0",
    ),
    "a moving average's decay in words": (
        {"pruner": {"type": "MedianPruner", "moving_average": "slow"}}, "pruner.moving_average: ",
    ),
    "a pruner setting it does not take": (
        {"pruner": {"type": "MedianPruner", "min_resource": 3}}, "pruner: MedianPruner: ",
    ),
    "validation subjects not a list": ({"validation": {"subjects": "S1"}}, "validation.subjects: expected a list"),
    "unknown validation subject": ({"validation": {"subjects": ["S99"]}}, "no training subject S99"),
    "missing dataset": (lambda tmp: {"data": str(tmp / "nowhere")}, "not found"),
    "dataset of the wrong layout": (lambda tmp: {"data": str(wrong_layout(tmp / "wrong"))}, "expected (frames, 32, 3)"),
    "corrupted checkpoint": (
        lambda tmp: {"teacher": {"checkpoint": str(corrupted_checkpoint(tmp / "bad.pt"))}}, "not a readable checkpoint"
    ),
    "foreign checkpoint": (
        lambda tmp: {"teacher": {"checkpoint": str(foreign_checkpoint(tmp / "other.pt"))}}, "not a swiftdiff checkpoint"
    ),
}


@pytest.mark.parametrize("case", SPEC_CASES)
def test_create_refuses_and_writes_nothing(case, micro_spec, home, tmp_path, capsys):
    change, message = SPEC_CASES[case]
    if change is None:
        spec = tmp_path / "malformed.yaml"
        spec.write_text("name: [unclosed\n")
    else:
        spec = micro_spec(**(change(tmp_path) if callable(change) else change))
    database = tmp_path / "new.db"
    assert_one_line_error(
        capsys, ["create", "--spec", str(spec), "--storage", f"sqlite:///{database}", "--home", str(home), "--quiet"],
        message,
    )  # fmt: skip
    assert not database.exists()


def test_a_spec_missing_fields_names_them_all_at_once(tmp_path, home, capsys):
    spec = tmp_path / "new.yaml"
    spec.write_text("dataset: h36m\npreset: micro\nbudget: {parallel: 1}\n")
    assert_one_line_error(
        capsys, ["create", "--spec", str(spec), "--storage", f"sqlite:///{tmp_path / 'new.db'}", "--home", str(home)],
        "missing fields: name, case, search_space, budget.trials",
    )  # fmt: skip


def test_a_validation_split_where_the_last_pose_rivals_the_teacher_is_refused(
    synthetic_h36m, home, tmp_path, capsys, monkeypatch
):
    # the demo's spec on the synthetic default (its bundled teacher: Acc_t 0.568 m), holding the last
    # pose made to score 0.60 m on validation: the teacher only 5 % better
    import swiftdiff.teachers.entry

    spec = Path("studies/demo.yaml")
    monkeypatch.setattr(swiftdiff.teachers.entry, "last_pose_metrics", lambda data, split: {"ADE-B": 0.60})
    database = tmp_path / "new.db"
    create = ["create", "--spec", str(spec), "--data", str(synthetic_h36m), "--storage", f"sqlite:///{database}",
              "--home", str(home), "--quiet"]  # fmt: skip
    assert_one_line_error(
        capsys, create, "the validation split (the last 0.1 of each training sequence) cannot rank students",
        "Acc_t 0.5684 m against 0.6000 m for holding the last pose", "(the teacher 5 % better)", "--weak-validation",
    )  # fmt: skip
    assert not database.exists()
    code, out, _ = cli(capsys, *create, "--weak-validation")
    assert code == 0 and "created study 'demo'" in out


NO_BUILD_CASES = {
    "other teacher seed": ({"teacher": {"seed": 4}}, "seed 0 (wanted 4)", "teacher build --preset micro"),
    "other validation fraction": ({"validation": {"fraction": 0.2}}, "for this data", "--val-fraction 0.2"),
}


@pytest.mark.parametrize("case", NO_BUILD_CASES)
def test_create_without_building_needs_the_teacher_the_spec_asks_for(case, micro_spec, home, tmp_path, capsys):
    change, difference, hint = NO_BUILD_CASES[case]
    database = tmp_path / "new.db"
    args = ["create", "--spec", str(micro_spec(**change)), "--no-build", "--storage", f"sqlite:///{database}",
            "--home", str(home), "--quiet"]  # fmt: skip
    assert_one_line_error(capsys, args, "no cached teacher", difference, hint)
    assert not database.exists()


def test_another_validation_size_needs_no_other_teacher(micro_spec, home, tmp_path, capsys):
    """M and K make the study's validation set from the cached teacher: nothing trains again."""
    teachers = sorted(path.name for path in (home / "teachers").iterdir())
    url = f"sqlite:///{tmp_path / 'new.db'}"
    spec = micro_spec(validation={"pairs": 8, "acc_samples": 3}, budget={"trials": 1, "parallel": 1})
    common = ["--storage", url, "--home", str(home)]
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    assert cli(capsys, "worker", "--study", "svc", *common)[0] == 0
    assert sorted(path.name for path in (home / "teachers").iterdir()) == teachers
    (entry,) = [path for path in (home / "teachers").iterdir() if (path / "manifest.json").is_file()]
    (made,) = (entry / "validation").glob("*.pt")
    saved = torch.load(made, weights_only=True)
    assert saved["x_obs"].shape[0] == 8 and saved["acc_samples"] == 3


@pytest.fixture
def existing(micro_spec, home, tmp_path, capsys):
    """A created study with no trials, and a snapshot of everything in its storage."""
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    assert cli(capsys, "create", "--spec", str(micro_spec()), "--no-build", "--quiet", *common)[0] == 0

    def snapshot():
        storage = open_storage(url)
        return [(s.study_name, s.n_trials, s.user_attrs) for s in optuna.get_all_study_summaries(storage, False)]

    return url, common, snapshot


def test_commands_on_a_study_refuse_and_write_nothing(existing, tmp_path, capsys):
    url, common, snapshot = existing
    before = snapshot()
    unreachable = "postgresql://postgres:secret-pw@127.0.0.1:1/studies"
    cases = [
        (["status", "--study", "nope", "--storage", url], "no study named 'nope'", "svc"),
        (["worker", "--study", "nope", *common], "no study named 'nope'"),
        (["launch", "--study", "svc", "-n", "0", *common], "argument -n: must be a whole number of at least 1, got 0"),
        (["launch", "--study", "svc", "--devices", "tpu:0", *common], "unknown device 'tpu:0'"),
        (["status", "--study", "svc", "--storage", unreachable], "cannot open storage", "postgres:***@127.0.0.1:1"),
        (["best", "--study", "svc", "--storage", url], "no completed trial"),
        (["report", "--study", "svc", "--samples", "0", *common], "--samples: must be a whole number of at least 1"),
        (["export", "--study", "svc", "--trial", "7", "--out", str(tmp_path / "x.pt"), *common], "trial 7"),
        (["evaluate", "--checkpoint", str(corrupted_checkpoint(tmp_path / "bad.pt")), "--quiet"], "not a readable"),
        (["report", "--study", "svc", *common], "study 'svc' has no completed trial yet"),
        (["export", "--study", "svc", "--out", str(tmp_path), *common], "is a folder: give a file name"),
        (["export", "--study", "svc", "--out", str(tmp_path / "best.onx"), *common], "as .pt or a graph as .onnx"),
        (["worker", "--study", "svc", "--threads", "0", *common], "--threads: must be a whole number of at least 1"),
        (["dashboard", "--port", "99999", "--storage", url], "--port: must be a whole number from 1 to 65535"),
        (["status", "--study", "svc", "--storage", f"sqlite:///{tmp_path / 'none.db'}"], "no database file at"),
        (["status", "--study", "svc", "--storage", f"sqlite:///{tmp_path}"], "is a folder, not an SQLite"),
        (["status", "--study", "svc", "--storage", "sqlite://study.db"], "follows three slashes"),
        (["status", "--study", "svc", "--storage", str(tmp_path / "s.db")], f"an SQLite file is sqlite:///{tmp_path}"),
        (["report", "--study", "svc", "--out-dir", str(tmp_path / "bad.pt"), *common], "is a file, not a folder"),
    ]
    for args, *fragments in cases:
        assert_one_line_error(capsys, args, *fragments)
    assert snapshot() == before
    assert not (tmp_path / "x.pt").exists() and not (tmp_path / "best.onx").exists()
    assert not (tmp_path / "none.db").exists() and not (tmp_path / "home" / "artifacts").exists()
    assert "secret-pw" not in capsys.readouterr().err


def test_resuming_with_another_spec_is_refused_and_the_same_one_reopens(existing, micro_spec, capsys):
    """--resume reopens a study as it was created: a changed spec or case is said, not ignored."""
    _, common, snapshot = existing
    before = snapshot()
    resume = ["create", "--no-build", "--quiet", "--resume", "--study", "svc", *common]
    assert_one_line_error(capsys, [*resume, "--spec", str(micro_spec()), "--case", "mse"], "differs in case")
    changed = micro_spec("changed.yaml", budget={"trials": 9, "parallel": 2})
    assert_one_line_error(capsys, [*resume, "--spec", str(changed)], "differs in budget", "another --study name")
    assert snapshot() == before
    code, out, _ = cli(capsys, *resume, "--spec", str(micro_spec()))
    assert code == 0 and "reopened study 'svc' (balance)" in out


def test_data_that_changed_under_the_study_is_refused(micro_data, micro_spec, home, tmp_path, capsys):
    """As on a host whose copy of the data differs: the worker names both fingerprints."""
    data = shutil.copytree(micro_data.sources[0].parent, tmp_path / "data")
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    assert cli(capsys, "create", "--spec", str(micro_spec(data=str(data))), "--no-build", "--quiet", *common)[0] == 0
    write_synthetic(data, "h36m", seed=1, seconds=26, per_subject=1)  # the files change under the study
    capsys.readouterr()
    assert_one_line_error(capsys, ["worker", "--study", "svc", *common], f"the data at {data} on this host",
                          "is not the study's (fingerprint")  # fmt: skip
    assert not load(url).trials
    # launched, the same refusal comes back from the worker's log, beneath the line naming the logs
    code, _, err = cli(capsys, "launch", "--study", "svc", "-n", "1", "--quiet", *common)
    first, reason = err.strip().splitlines()
    assert code == 2 and first.endswith(f"worker(s) 0 failed; see {home / 'logs' / 'svc'}"), err
    assert reason.startswith("  worker 0: swiftdiff-study: error: the data at") and "fingerprint" in reason, err
    assert not load(url).trials


def test_a_diverging_trial_is_told_the_worst_value_and_the_study_goes_on(micro_spec, home, tmp_path, capsys):
    space = {**SPACE, "lr": {"low": 1.0e-4, "high": 1.0e12, "log": True}}
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = micro_spec(search_space=space, training={"epochs": 3, "batch_size": 16, "windows_per_epoch": 32},
                      budget={"trials": 2, "parallel": 1, "max_failed": 3})  # fmt: skip
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    study = load(url)
    study.enqueue_trial({"lr": 1e12, "num_layers": 2, "latent_dim": 32})  # AdamW at this rate diverges
    study.enqueue_trial({"lr": 1e-3, "num_layers": 2, "latent_dim": 32})
    assert cli(capsys, "worker", "--study", "svc", *common)[0] == 0
    first, second = load(url).trials
    # completed, so the GP learns the region is bad, with the top of the band above holding still
    assert first.state == TrialState.COMPLETE and "training diverged" in first.user_attrs["diverged"]
    assert "artifact_id" not in first.user_attrs and first.value > second.value
    assert second.state == TrialState.COMPLETE
    code, out, _ = cli(capsys, "best", "--study", "svc", "--storage", url)
    assert code == 0 and out.startswith("best trial 1 of 'svc'")
    code, out, _ = cli(capsys, "status", "--study", "svc", "--storage", url)
    assert code == 0 and "diverged 1, told the search the worst value" in out
    export = ["export", "--study", "svc", "--trial", "0", "--out", str(tmp_path / "s.pt"), *common]
    assert_one_line_error(capsys, export, "trial 0 of 'svc' has no student: training diverged")


def test_too_many_failures_stop_the_workers(micro_spec, home, tmp_path, capsys):
    space = {**SPACE, "lr": {"low": 1.0e11, "high": 1.0e12, "log": True}}
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = micro_spec(search_space=space, training={"epochs": 3, "batch_size": 16, "windows_per_epoch": 32},
                      budget={"trials": 4, "parallel": 1, "max_failed": 2})  # fmt: skip
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    assert_one_line_error(
        capsys, ["worker", "--study", "svc", *common], "2 trials of 'svc' failed or diverged", "max_failed"
    )
    trials = load(url).trials
    assert len(trials) == 2 and all("diverged" in trial.user_attrs for trial in trials)
    assert_one_line_error(capsys, ["best", "--study", "svc", "--storage", url], "every completed trial", "diverged")
    code, out, _ = cli(capsys, "status", "--study", "svc", "--storage", url)
    assert code == 0 and "diverged 2" in out and "best so far" not in out


def test_a_checkpoint_file_is_never_unpickled(tmp_path, capsys):
    class Payload:
        def __reduce__(self):
            return (print, ("code ran",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "swiftdiff-checkpoint", "payload": Payload()}, path)
    assert_one_line_error(capsys, ["evaluate", "--checkpoint", str(path), "--quiet"], "refused to load")
    assert "code ran" not in capsys.readouterr().out


@contextmanager
def small_disk(folder: Path, kilobytes: int) -> Iterator[Path]:
    """A tmpfs of `kilobytes` mounted on `folder` (root only; skipped elsewhere)."""
    folder.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={kilobytes}k", "tmpfs", str(folder)],
                             capture_output=True, text=True)  # fmt: skip
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small disk here ({mounted.stderr.strip()})")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=True)


@pytest.mark.parametrize("disk", ["full", "read-only"])
def test_a_full_or_read_only_artifact_store_fails_trials_with_the_reason_and_stops(
    micro_spec, home, tmp_path, capsys, disk
):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = micro_spec(budget={"trials": 6, "parallel": 1, "max_failed": 2})
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    with small_disk(home / "artifacts", 64) as artifacts:
        if disk == "full":
            (artifacts / "filler").write_bytes(b"\0" * (64 * 1024 - 512))  # leaves less than a checkpoint
        else:
            subprocess.run(["mount", "-o", "remount,ro", str(artifacts)], check=True)
        before = sorted(path.name for path in artifacts.iterdir())
        assert_one_line_error(capsys, ["worker", "--study", "svc", *common], "2 trials of 'svc' failed", "stored")
        assert sorted(path.name for path in artifacts.iterdir()) == before  # no part of a checkpoint left
    trials = load(url).trials  # each failed trial asked its question again; the last retry waits
    assert [trial.state for trial in trials] == [TrialState.FAIL, TrialState.FAIL, TrialState.WAITING]
    assert trials[1].params == trials[0].params and trials[1].user_attrs["retry_of"] == 0
    reason = "No space left on device" if disk == "full" else "Read-only file system"
    assert all(reason in trial.user_attrs["failure"] for trial in trials[:2]), [t.user_attrs for t in trials]


@pytest.mark.parametrize("disk", ["full", "read-only"])
def test_a_teacher_build_on_a_full_or_read_only_disk_is_one_line(micro_data, tmp_path, capsys, disk):
    home = tmp_path / "home"
    build = ["teacher", "build", "--preset", "micro", "--data", str(micro_data.sources[0].parent), "--home", str(home),
             "--quiet"]  # fmt: skip
    with small_disk(home / "teachers", 64) as teachers:
        if disk == "full":
            (teachers / "filler").write_bytes(b"\0" * (64 * 1024 - 512))
        else:
            subprocess.run(["mount", "-o", "remount,ro", str(teachers)], check=True)
        reason = "No space left on device" if disk == "full" else "Read-only file system"
        assert_one_line_error(capsys, build, "cannot write the teacher cache", reason)
        assert list_teachers(home) == []
    assert cli(capsys, *build)[0] == 0 and len(list_teachers(home)) == 1  # with room, it builds


@pytest.mark.parametrize("when", ["recording a term", "telling its value", "completed elsewhere"])
def test_a_trial_failed_elsewhere_does_not_stop_the_worker(when, micro_spec, home, tmp_path, capsys, monkeypatch):
    """Its heartbeat came late (the database away, a starved host), so another worker failed the
    trial; this worker's result then cannot be recorded (UpdateFinishedTrialError while it records
    a term, "Cannot tell a FAIL trial" when it returns its value), and it goes on to the next."""
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = micro_spec(budget={"trials": 2, "parallel": 1})
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    run_trial = Objective._run
    calls = []

    def failed_elsewhere_once(objective, trial):
        calls.append(trial.number)
        if len(calls) > 1:
            return run_trial(objective, trial)
        if when == "recording a term":
            raise optuna.exceptions.UpdateFinishedTrialError(f"Trial#{trial.number} has already finished")
        if when == "completed elsewhere":  # claimed twice (a database without row locks); the other told first
            objective.study._storage.set_trial_state_values(trial._trial_id, TrialState.COMPLETE, [0.5])
            objective.session.set_user_attr(trial, "ratio_err", 0.1)  # what the worker records next
        values = run_trial(objective, trial)
        objective.study._storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)  # the other worker
        return values

    monkeypatch.setattr(Objective, "_run", failed_elsewhere_once)
    code, out, error = cli(capsys, "worker", "--study", "svc", *common)
    assert code == 0 and "another worker finished the trial first" in out, error
    states = [trial.state for trial in load(url).trials]
    if when == "completed elsewhere":  # its value stands: the budget is reached one trial later
        assert states == [TrialState.COMPLETE, TrialState.COMPLETE] and load(url).trials[0].value == 0.5
    else:
        assert states == [TrialState.FAIL, TrialState.COMPLETE, TrialState.COMPLETE]


def test_the_dashboard_on_a_busy_port_is_one_line_and_opens_nothing(tmp_path, capsys):
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        storage = tmp_path / "study.db"
        args = ["dashboard", "--storage", f"sqlite:///{storage}", "--host", "127.0.0.1", "--port", str(port)]
        assert_one_line_error(capsys, args, f"cannot listen on 127.0.0.1:{port}: Address already in use", "--port")
    assert not storage.exists()

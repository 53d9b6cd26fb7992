"""The study service end to end, as a user runs it, on a temporary SQLite file: create, launch 2
workers, budget reached exactly, GP proposals, user attributes, artifacts, best, export, evaluate."""

import json
import statistics

import optuna
import pytest
from optuna.trial import TrialState
from optuna_dashboard import get_note

from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.models.packed import packing_available
from swiftdiff.objectives import Weights
from swiftdiff.records import RECORD
from swiftdiff.study.storage import open_storage
from swiftdiff.teachers.entry import list_teachers
from tests.study.conftest import cli, load, swiftdiff_process, write_spec
from tests.test_cli import assert_user_error, run

pytestmark = pytest.mark.slow  # launches workers

BUDGET, STARTUP = 6, 2  # as write_spec writes them


@pytest.fixture(scope="module")
def finished(tmp_path_factory, micro_data, micro_home):
    root = tmp_path_factory.mktemp("service")
    home = micro_home
    spec = root / "spec.yaml"
    write_spec(spec, micro_data.sources[0].parent)
    url = f"sqlite:///{root / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    created = run("create", "--spec", str(spec), "--no-build", *common)
    assert created.returncode == 0, created.stderr
    launched = run("launch", "--study", "svc", "-n", "2", "--quiet", *common)
    assert launched.returncode == 0, launched.stderr
    return root, home, spec, url, common


def test_budget_is_reached_exactly_with_gp_proposals(finished):
    _, home, _, url, _ = finished
    study = optuna.load_study(study_name="svc", storage=open_storage(url))
    complete = study.get_trials(states=(TrialState.COMPLETE,))
    assert len(complete) == BUDGET
    assert not study.get_trials(states=(TrialState.RUNNING, TrialState.WAITING))
    numbers = [t.number for t in study.trials]
    assert len(numbers) == len(set(numbers))
    for trial in complete:
        assert 1e-4 <= trial.params["lr"] <= 1e-2
        assert trial.params["num_layers"] in (1, 2, 3) and trial.params["latent_dim"] in (16, 32, 48)
        for name in (
            "mse",
            "ratio_err",
            "ratio_acc",
            "ratio_inf",
            "ade_b",
            "inference_time",
            "params",
            "epochs_run",
            "device",
        ):
            assert name in trial.user_attrs, name
        assert set(trial.user_attrs["seconds"]) == {"timing", "training", "scoring", "checkpoint"}
        assert all(seconds >= 0 for seconds in trial.user_attrs["seconds"].values())
        terms = trial.user_attrs  # eq. 14 with the paper's weights, from the recorded terms
        (value,) = terms["objective"]
        assert value == pytest.approx(15 * terms["ratio_err"] + 15 * terms["ratio_acc"] + terms["ratio_inf"])
        # the search sees it as it is, or (worse than the last pose, as micro students are) softened
        assert trial.value == value if "softened" not in terms else trial.value < value
        assert terms["ratio_inf"] == pytest.approx(statistics.median(terms["timing_ratios"]) - 1)
        # one timing per architecture, from the latency table, whichever trial of it timed it
        shape = f"{trial.params['num_layers']}x{trial.params['latent_dim']}"
        assert terms["latency_entry"].endswith(f":{shape}")
        table = study.user_attrs[terms["latency_entry"]]
        assert terms["ratio_inf"] == table["timing"]["ratio_inf"]
        stored = optuna.artifacts.get_all_artifact_meta(trial, storage=study._storage)
        artifacts = {meta.filename: meta for meta in stored}
        checkpoint, figure = artifacts[f"trial-{trial.number}.pt"], artifacts[f"trial-{trial.number}-predictions.png"]
        assert len(artifacts) == 2 and checkpoint.artifact_id == trial.user_attrs["artifact_id"]
        assert all((home / "artifacts" / meta.artifact_id).is_file() for meta in artifacts.values())
        assert checkpoint.mimetype == "application/octet-stream"  # served as a download, not a SNES page table
        assert figure.mimetype == "image/png"  # the dashboard previews it
        note = get_note(optuna.Trial(study, trial._trial_id))  # its story, as the dashboard shows it
        assert note.startswith(f"### Trial {trial.number}: ") and "proposed by" in note
    record = study.user_attrs["swiftdiff"]
    assert record["sampler"]["name"] == "GPSampler" and record["case"] == "balance"
    assert study.metric_names == ["balance"]
    startup = [tuple(sorted(t.params.items())) for t in complete if t.user_attrs["proposed_by"] != "GPSampler"]
    assert len(set(startup)) == len(startup), startup  # the two workers drew different random starts
    by_gp = [t.number for t in complete if t.user_attrs["proposed_by"] == "GPSampler"]
    assert len(by_gp) >= BUDGET - STARTUP - 2, by_gp  # at most the 2 in flight when the GP took over


def test_launching_a_complete_study_starts_no_worker(finished):
    _, home, _, _, common = finished
    logs = sorted((home / "logs" / "svc").glob("worker-*.log"))
    written = [log.read_text() for log in logs]
    again = run("launch", "--study", "svc", "-n", "2", "--quiet", *common)
    assert again.returncode == 0, again.stderr
    assert again.stdout.startswith(f"study svc: {BUDGET} complete"), again.stdout  # what the first launch said
    assert [log.read_text() for log in logs] == written and len(logs) == 2  # no worker started, none logged


def test_best_export_and_evaluate(finished, tmp_path):
    _root, home, _, url, common = finished
    best = run("best", "--study", "svc", "--storage", url, "--format", "json")
    assert best.returncode == 0, best.stderr
    summary = json.loads(best.stdout)
    assert summary["case"] == "balance" and {"lr", "num_layers", "latent_dim"} == set(summary["params"])
    out = tmp_path / "best.pt"
    exported = run("export", "--study", "svc", "--out", str(out), *common)
    assert exported.returncode == 0, exported.stderr
    table = run(
        "evaluate",
        "--checkpoint",
        str(out),
        "--samples",
        "3",
        "--quiet",
        "--home",
        str(home),
        "--out-dir",
        str(tmp_path),
    )
    assert table.returncode == 0, table.stderr
    assert "SwiftDiff" in table.stdout
    status = run("status", "--study", "svc", "--storage", url)
    assert status.returncode == 0 and f"{BUDGET} of {BUDGET} finished" in status.stdout


def test_creating_twice_is_a_clear_error(finished):
    _, _, spec, _, common = finished
    assert_user_error(run("create", "--spec", str(spec), "--no-build", *common), "already exists", "--resume")
    resumed = run("create", "--spec", str(spec), "--no-build", "--resume", *common)
    assert resumed.returncode == 0 and "reopened" in resumed.stdout


def test_spec_files_in_studies_load():
    from pathlib import Path

    from swiftdiff.study.spec import load_spec, warmup_epochs

    specs = {path.stem: load_spec(path) for path in Path("studies").glob("*.yaml")}
    assert set(specs) == {"demo", "mocap", "realtime", "h36m-mse", "h36m-balance", "amass-mse", "amass-balance"}
    assert specs["mocap"].validation.subjects is None  # the import's whole-subject validation
    assert specs["demo"].data is None and specs["realtime"].data is None  # the synthetic default, in the home
    realtime = specs["realtime"]
    assert realtime.case == "realtime" and realtime.objectives == ("ratio_err",)
    assert (realtime.realtime.budget_ms, realtime.realtime.samples, realtime.realtime.quantile) == (20.0, 10, 0.99)
    assert realtime.search_space["num_layers"].high == 10 and realtime.search_space["latent_dim"].high == 1024
    h36m = specs["h36m-balance"]
    assert (h36m.search_space["lr"].low, h36m.search_space["lr"].high, h36m.search_space["lr"].log) == (
        1e-4,
        1e-3,
        True,
    )
    assert (h36m.search_space["num_layers"].low, h36m.search_space["num_layers"].high) == (6, 12)
    assert (specs["amass-mse"].search_space["latent_dim"].low, specs["amass-mse"].search_space["latent_dim"].high) == (
        384,
        896,
    )
    assert h36m.trials == 40 and h36m.budget.parallel == 5 and h36m.weights == Weights(a=15.0, b=15.0, c=1.0)
    for name in ("demo", "mocap", "realtime"):  # full-length students, cut short past the warm-up
        spec = specs[name]
        assert spec.training.epochs is None and spec.pruner["type"] == "SuccessiveHalvingPruner", name
        assert spec.pruner["min_resource"] > warmup_epochs(spec.preset, spec.training), name
        for parameter, value in spec.preset_params().items():  # the preset inside the space, on no edge
            assert spec.search_space[parameter].low < value < spec.search_space[parameter].high, (name, parameter)


def test_report_compares_the_teacher_with_the_best_student(finished, tmp_path):
    *_, common = finished
    result = run("report", "--study", "svc", "--samples", "3", "--quiet", "--out-dir", str(tmp_path), *common)
    assert result.returncode == 0, result.stderr
    assert "One-step TransFusion" in result.stdout and "SwiftDiff, balance (svc)" in result.stdout
    markdown = (tmp_path / "report.md").read_text()
    assert sum(line.startswith("|") for line in markdown.splitlines()) == 4  # header, rule, teacher, student
    assert "![progress](progress.png)" in markdown and "![predictions-svc](predictions-svc.png)" in markdown
    for name in ("progress.png", "progress.svg", "predictions-svc.png", "predictions-svc.svg"):
        assert (tmp_path / name).stat().st_size > 1000, name


def test_a_pruner_gets_intermediate_values(tmp_path, micro_data, micro_home):
    home = micro_home
    spec = tmp_path / "spec.yaml"
    write_spec(
        spec, micro_data.sources[0].parent, case="mse", budget={"trials": 2, "parallel": 1},
        training={"epochs": 4, "batch_size": 16, "windows_per_epoch": 32},
        pruner={"type": "MedianPruner", "n_startup_trials": 1, "n_warmup_steps": 0},
    )  # fmt: skip
    common = ["--storage", f"sqlite:///{tmp_path / 'study.db'}", "--home", str(home)]
    assert run("create", "--spec", str(spec), "--no-build", *common).returncode == 0
    worker = run("worker", "--study", "svc", "--device", "cpu", *common)
    assert worker.returncode == 0, worker.stderr
    study = optuna.load_study(study_name="svc", storage=open_storage(f"sqlite:///{tmp_path / 'study.db'}"))
    finished_trials = study.get_trials(states=(TrialState.COMPLETE, TrialState.PRUNED))
    assert len(finished_trials) == 2
    assert all(trial.intermediate_values for trial in finished_trials)
    assert study.metric_names == ["mse"]
    bad = tmp_path / "bad.yaml"
    write_spec(bad, micro_data.sources[0].parent, pruner={"type": "NoSuchPruner"})
    assert_user_error(run("create", "--spec", str(bad), "--no-build", "--study", "other", *common), "NoSuchPruner")


@pytest.mark.skipif(not packing_available("bfloat16"), reason="no bfloat16 products on this CPU")
def test_a_bfloat16_study_times_and_measures_its_students_in_bfloat16(tmp_path, micro_data, micro_home):
    spec = tmp_path / "spec.yaml"
    write_spec(spec, micro_data.sources[0].parent, budget={"trials": 1, "parallel": 1},
               timing={"samples": 4, "runs": 2, "precision": "bfloat16"})  # fmt: skip
    common = ["--storage", f"sqlite:///{tmp_path / 'study.db'}", "--home", str(micro_home)]
    assert run("create", "--spec", str(spec), "--no-build", *common).returncode == 0
    worker = run("worker", "--study", "svc", "--device", "cpu", *common)
    assert worker.returncode == 0, worker.stderr
    out = tmp_path / "chosen.pt"
    assert run("export", "--study", "svc", "--out", str(out), *common).returncode == 0
    student = load_checkpoint(out)
    assert student.meta["precision"] == "bfloat16" and student.meta["terms"]["inference_time"] > 0


def test_the_demo_runs_and_a_second_run_only_reports(micro_spec, home, tmp_path, capsys):
    spec = micro_spec(name="demo", budget={"trials": 3, "parallel": 2})
    url = f"sqlite:///{tmp_path / 'demo.db'}"
    args = ["demo", "--spec", str(spec), "--home", str(home), "--storage", url, "--quiet"]
    assert cli(capsys, *args)[0] == 0
    report = home / "reports" / "demo"
    assert {"report.csv", "report.md", "progress.png", "predictions-demo.png"} <= {p.name for p in report.iterdir()}
    first = load(url, "demo").trials
    assert len([t for t in first if t.state == TrialState.COMPLETE]) == 3
    code, out, _ = cli(capsys, *args)  # the finished study is reopened, reported, and not run again
    assert code == 0 and "best trial" in out and len(load(url, "demo").trials) == len(first)


@pytest.mark.slow  # two creating processes
def test_two_creates_at_once_share_one_teacher_build(micro_spec, tmp_path):
    """Two studies that need the same (not yet built) teacher, created at once into one empty home:
    one builds it while the other waits, and both record the same cache entry."""
    home = tmp_path / "fresh home"
    creates = []
    for name in ("first", "second"):
        spec, storage = micro_spec(f"{name}.yaml", name=name), f"sqlite:///{tmp_path / name}.db"
        arguments = ["create", "--spec", str(spec), "--home", str(home), "--storage", storage]
        creates.append(swiftdiff_process(*arguments, log=tmp_path / f"{name}.log"))
    assert [create.wait(timeout=300) for create in creates] == [0, 0]
    (entry,) = list_teachers(home)
    for name in ("first", "second"):
        assert load(f"sqlite:///{tmp_path / name}.db", name).user_attrs[RECORD]["teacher_key"] == entry.key

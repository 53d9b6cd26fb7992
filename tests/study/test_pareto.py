"""The pareto case: two objectives (Ratio_err, inference time in ms) searched by GPSampler's
multi-objective mode with two workers; `best` lists the front, `export --trial N` picks one."""

import json

import pytest
from optuna.trial import TrialState

from swiftdiff.checkpoint import load_checkpoint
from tests.study.conftest import cli, load, write_spec
from tests.test_cli import assert_user_error, run

pytestmark = pytest.mark.slow  # launches workers


def dominates(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(x <= y for x, y in zip(a, b, strict=True)) and a != b


@pytest.fixture(scope="module")
def pareto_study(tmp_path_factory, micro_data, micro_home):
    root = tmp_path_factory.mktemp("pareto")
    spec = write_spec(root / "spec.yaml", micro_data.sources[0].parent, budget={"trials": 8, "parallel": 2})
    url = f"sqlite:///{root / 'study.db'}"
    common = ["--storage", url, "--home", str(micro_home)]
    created = run("create", "--spec", str(spec), "--case", "pareto", "--no-build", *common)
    assert created.returncode == 0, created.stderr
    assert "created study 'svc-pareto' (pareto)" in created.stdout
    launched = run("launch", "--study", "svc-pareto", "-n", "2", "--quiet", *common)
    assert launched.returncode == 0, launched.stderr
    return root, url, common


def test_two_objectives_searched_by_the_gp(pareto_study):
    _, url, _ = pareto_study
    study = load(url, "svc-pareto")
    assert study.metric_names == ["ratio_err", "inference_time_ms"] and len(study.directions) == 2
    complete = study.get_trials(states=(TrialState.COMPLETE,))
    assert len(complete) == 8
    for trial in complete:
        assert trial.values == [trial.user_attrs["ratio_err"], pytest.approx(trial.user_attrs["inference_time"] * 1e3)]
    assert any(t.user_attrs["proposed_by"] == "GPSampler" for t in complete)
    assert study.user_attrs["swiftdiff"]["case"] == "pareto"


def test_best_lists_exactly_the_non_dominated_trials(pareto_study, capsys):
    _, url, _ = pareto_study
    code, out, _ = cli(capsys, "best", "--study", "svc-pareto", "--storage", url, "--format", "json")
    assert code == 0
    listed = json.loads(out)
    assert listed["case"] == "pareto"
    front = {entry["number"] for entry in listed["front"]}
    complete = {t.number: tuple(t.values) for t in load(url, "svc-pareto").get_trials(states=(TrialState.COMPLETE,))}
    expected = {n for n, v in complete.items() if not any(dominates(w, v) for w in complete.values())}
    assert front == expected and front
    for entry in listed["front"]:
        assert list(entry["values"]) == ["ratio_err", "inference_time_ms"] and "ade_b" in entry["terms"]
    code, table, _ = cli(capsys, "best", "--study", "svc-pareto", "--storage", url)
    assert code == 0 and f"{len(front)} trial(s)" in table and "--trial N" in table
    code, status, _ = cli(capsys, "status", "--study", "svc-pareto", "--storage", url)
    assert code == 0 and "8 of 8 finished" in status and f"Pareto front so far: {len(front)}" in status


def test_export_picks_a_trial_of_the_front(pareto_study, capsys, tmp_path):
    _, url, common = pareto_study
    study = load(url, "svc-pareto")
    fastest = min(study.best_trials, key=lambda t: t.values[1])
    out = tmp_path / "fastest.pt"
    code, printed, _ = cli(capsys, "export", "--study", "svc-pareto", "--trial", str(fastest.number),
                           "--out", str(out), *common)  # fmt: skip
    assert code == 0 and "inference_time_ms" in printed
    assert load_checkpoint(out).meta["terms"]["ratio_err"] == fastest.values[0]
    no_choice = run("export", "--study", "svc-pareto", "--out", str(tmp_path / "x.pt"), *common)
    assert_user_error(no_choice, "no single best", "--trial N", str(fastest.number))
    assert not (tmp_path / "x.pt").exists()


def test_report_shows_every_trial_of_the_front(pareto_study, tmp_path):
    _, url, common = pareto_study
    front = load(url, "svc-pareto").best_trials
    result = run("report", "--study", "svc-pareto", "--samples", "3", "--quiet", "--out-dir", str(tmp_path), *common)
    assert result.returncode == 0, result.stderr
    for trial in front:
        assert f"SwiftDiff, pareto (trial {trial.number}, svc-pareto)" in result.stdout


def test_a_pruner_is_refused_for_two_objectives(tmp_path, micro_data, micro_home, capsys):
    spec = write_spec(tmp_path / "spec.yaml", micro_data.sources[0].parent, pruner={"type": "MedianPruner"})
    url = f"sqlite:///{tmp_path / 'study.db'}"
    code, _, err = cli(capsys, "create", "--spec", str(spec), "--case", "pareto", "--no-build", "--storage", url,
                       "--home", str(micro_home))  # fmt: skip
    assert code == 2 and "pruner" in err and "two" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "study.db").exists()


def test_plot_progress_and_predictions(pareto_study, capsys, tmp_path):
    _, url, common = pareto_study
    trial = min(load(url, "svc-pareto").best_trials, key=lambda t: t.number)
    code, out, _ = cli(capsys, "plot", "progress", "--out-dir", str(tmp_path), *common)
    assert code == 0 and "progress.png" in out and (tmp_path / "progress.svg").is_file()
    code, out, _ = cli(capsys, "plot", "predictions", "--study", "svc-pareto", "--trial", str(trial.number),
                       "--samples", "2", "--gif", "--quiet", "--out-dir", str(tmp_path), *common)  # fmt: skip
    assert code == 0, out
    for suffix in ("png", "svg", "gif"):
        assert (tmp_path / f"predictions-svc-pareto.{suffix}").stat().st_size > 1000, suffix


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--study", "svc-pareto"], "no single best"),
        (["--study", "svc-pareto", "--trial", "999"], "no completed trial 999"),
        (["--study", "svc-pareto", "--trial", "0", "--window", "100000"], "out of range"),
        (["--study", "svc-pareto", "--trial", "0", "--samples", "0"], "at least 1"),
        (["--study", "nope"], "no study named 'nope'"),
    ],
)
def test_plot_predictions_refuses_bad_input(pareto_study, capsys, tmp_path, arguments, message):
    *_, common = pareto_study
    out_dir = tmp_path / "figures"
    code, _, err = cli(capsys, "plot", "predictions", *arguments, "--out-dir", str(out_dir), *common)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not out_dir.exists()

"""The realtime case: the most accurate student whose prediction meets a deadline. Latency is a
constraint Optuna's GP models beside Ratio_err; `best`, `export` and `status` take the best feasible
trial and say when none is."""

import json

from optuna_dashboard._serializer import serialize_frozen_trial

from swiftdiff.records import Latency
from swiftdiff.scoring import StudentScorer
from tests.study.conftest import cli, load

BUDGET_MS = 5.0


def latency_by_size(self, num_layers, latent_dim, *, samples, runs, quantile):
    """A stand-in for the timing, so that which students fit is known: 0.1 ms per layer x width / 1."""
    latency = num_layers * latent_dim / 10
    return Latency(latency_ms=latency, latency_p50_ms=latency, latency_quantile=quantile, latency_runtime="torch")


def realtime_spec(micro_spec, budget_ms: float, trials: int):
    return micro_spec(
        case="realtime", realtime={"budget_ms": budget_ms, "samples": 2, "runs": 20, "quantile": 0.9},
        budget={"trials": trials, "parallel": 1}, sampler={"n_startup_trials": 3, "seed": 0},
    )  # fmt: skip


def test_the_best_student_is_the_most_accurate_that_meets_the_deadline(micro_spec, home, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(StudentScorer, "latency", latency_by_size)
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = realtime_spec(micro_spec, BUDGET_MS, trials=6)
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    assert cli(capsys, "worker", "--study", "svc", *common)[0] == 0
    trials = load(url).trials
    for trial in trials:  # each measured before it trained, and told to Optuna as a constraint
        latency = trial.params["num_layers"] * trial.params["latent_dim"] / 10
        assert trial.user_attrs["latency_ms"] == latency and trial.user_attrs["feasible"] == (latency <= BUDGET_MS)
        assert trial.constraints == {"0": latency - BUDGET_MS}
        assert serialize_frozen_trial(0, trial, {})["constraints"] == [latency - BUDGET_MS]  # as the dashboard shows it
    feasible = [t for t in trials if t.user_attrs["feasible"]]
    assert feasible and len(feasible) < len(trials), [t.params for t in trials]
    for trial in feasible:
        assert trial.value == trial.user_attrs["ratio_err"] and "artifact_id" in trial.user_attrs
    for trial in (t for t in trials if not t.user_attrs["feasible"]):  # never trained, told the worst
        assert "untrained" in trial.user_attrs and "ratio_err" not in trial.user_attrs
        assert "artifact_id" not in trial.user_attrs and "seconds" not in trial.user_attrs
        assert trial.value > max(t.value for t in feasible)
    expected = min(feasible, key=lambda t: t.value)
    code, out, _ = cli(capsys, "best", "--study", "svc", "--storage", url, "--format", "json")
    best = json.loads(out)
    assert code == 0 and best["number"] == expected.number and best["terms"]["feasible"] is True
    assert best["terms"]["latency_ms"] <= BUDGET_MS and best["terms"]["latency_budget_ms"] == BUDGET_MS
    code, out, _ = cli(capsys, "export", "--study", "svc", "--out", str(tmp_path / "best.pt"), *common)
    assert code == 0 and f"trial {expected.number}" in out


def test_a_deadline_no_student_meets_is_said_in_one_line(micro_spec, home, tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = realtime_spec(micro_spec, 0.01, trials=2)
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    assert cli(capsys, "worker", "--study", "svc", *common)[0] == 0
    trials = load(url).trials
    assert all(t.user_attrs["latency_ms"] > 0.01 and not t.user_attrs["feasible"] for t in trials)
    assert all(t.user_attrs["latency_runtime"] in ("torch", "onnx") for t in trials)
    assert all("over the latency budget" in t.user_attrs["untrained"] for t in trials)
    for command in (["best", "--study", "svc", "--storage", url],
                    ["export", "--study", "svc", "--out", str(tmp_path / "best.pt"), *common]):  # fmt: skip
        code, _, error = cli(capsys, *command)
        lines = error.strip().splitlines()
        assert code == 2 and len(lines) == 1 and "no student met 0.01 ms: the fastest, trial" in lines[0], error
    assert not (tmp_path / "best.pt").exists()
    code, out, _ = cli(capsys, "status", "--study", "svc", "--storage", url)
    assert code == 0 and "so far no student met 0.01 ms" in out and "best so far" not in out

"""The storage contract: the same service run against SQLite, PostgreSQL and MariaDB: create,
create again, resume, launch workers (real processes), budget reached exactly, status, best,
export, artifacts."""

import json

import optuna
import pytest
from optuna.trial import TrialState

from swiftdiff.checkpoint import load_checkpoint
from tests.study.conftest import cli, load

pytestmark = pytest.mark.slow  # launches workers on every backend

BUDGET = 4


@pytest.mark.parametrize("storage_url", ["sqlite", "postgresql", "mariadb"], indirect=True)
def test_the_service_on(storage_url, micro_spec, home, tmp_path, capsys):
    spec = micro_spec(budget={"trials": BUDGET, "parallel": 2})
    common = ["--storage", storage_url, "--home", str(home)]
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    code, _, error = cli(capsys, "create", "--spec", str(spec), "--no-build", *common)
    assert code == 2 and "already exists" in error
    assert "reopened" in cli(capsys, "create", "--spec", str(spec), "--no-build", "--resume", *common)[1]

    assert cli(capsys, "launch", "--study", "svc", "-n", "2", "--quiet", *common)[0] == 0
    study = load(storage_url)
    complete = study.get_trials(states=(TrialState.COMPLETE,))
    assert len(complete) == BUDGET and not study.get_trials(states=(TrialState.RUNNING, TrialState.WAITING))
    assert len({t.number for t in study.trials}) == len(study.trials)
    for trial in complete:
        stored = optuna.artifacts.get_all_artifact_meta(trial, storage=study._storage)
        assert sorted(artifact.filename for artifact in stored) == [f"trial-{trial.number}-predictions.png",
                                                                    f"trial-{trial.number}.pt"]  # fmt: skip
        assert all((home / "artifacts" / artifact.artifact_id).is_file() for artifact in stored)

    status = json.loads(cli(capsys, "status", "--study", "svc", "--storage", storage_url, "--json")[1])
    assert status["finished"] == BUDGET and not status["running"]
    best = json.loads(cli(capsys, "best", "--study", "svc", "--storage", storage_url, "--format", "json")[1])
    best_trial = min(complete, key=lambda t: t.value)
    assert best["number"] == best_trial.number
    out = tmp_path / "best.pt"
    assert cli(capsys, "export", "--study", "svc", "--out", str(out), *common)[0] == 0
    assert load_checkpoint(out).meta["terms"]["mse"] == best_trial.user_attrs["mse"]

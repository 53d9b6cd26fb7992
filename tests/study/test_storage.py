"""The storage boundary against SQLite, PostgreSQL and MariaDB, each in a database of its own."""

import os
import uuid

import optuna
import pytest
import sqlalchemy

from swiftdiff.study.storage import StorageError, mask, open_storage

SERVERS = {
    "postgresql": ("postgresql://postgres@127.0.0.1:5432/test", "postgresql://postgres@127.0.0.1:5432/{name}"),
    "mariadb": ("mysql+pymysql://root@127.0.0.1:3306/test", "mysql+pymysql://root@127.0.0.1:3306/{name}"),
}


@pytest.fixture(params=["sqlite", *SERVERS])
def storage_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'study.db'}"
        return
    admin_url, template = SERVERS[request.param]
    name = f"swiftdiff_test_{uuid.uuid4().hex[:12]}"
    try:
        engine = sqlalchemy.create_engine(admin_url, isolation_level="AUTOCOMMIT")
        with engine.connect() as connection:
            connection.execute(sqlalchemy.text(f"CREATE DATABASE {name}"))
    except (sqlalchemy.exc.OperationalError, ModuleNotFoundError) as error:
        if os.environ.get("CI"):
            raise  # CI has the servers: a missing one is a failure, not a skip
        pytest.skip(f"{request.param} is not reachable here: {str(error).splitlines()[0]}")
    try:
        yield template.format(name=name)
    finally:
        with engine.connect() as connection:
            force = " WITH (FORCE)" if request.param == "postgresql" else ""  # the study's own pool may linger
            connection.execute(sqlalchemy.text(f"DROP DATABASE {name}{force}"))
        engine.dispose()


def test_studies_and_trials_round_trip(storage_url):
    storage = open_storage(storage_url, heartbeat_interval=5, grace_period=10, max_retry=1)
    study = optuna.create_study(storage=storage, study_name="round-trip", sampler=optuna.samplers.RandomSampler(seed=0))
    study.set_user_attr("swiftdiff", {"case": "mse", "nested": {"a": [1, 2]}})
    study.optimize(lambda trial: (trial.suggest_float("x", -1, 1) - 0.3) ** 2, n_trials=5)
    again = optuna.load_study(study_name="round-trip", storage=open_storage(storage_url))
    assert len(again.trials) == 5 and again.user_attrs["swiftdiff"]["nested"] == {"a": [1, 2]}
    assert again.best_value == min(t.value for t in again.trials)


def test_passwords_are_masked_and_errors_are_ours():
    assert mask("postgresql://user:hunter2@db.example/study") == "postgresql://user:***@db.example/study"
    with pytest.raises(StorageError) as caught:
        open_storage("postgresql://user:hunter2@127.0.0.1:1/nothing")
    assert "hunter2" not in str(caught.value) and "***" in str(caught.value)
    with pytest.raises(StorageError, match="not a database URL"):
        open_storage("no-scheme-here")
    with pytest.raises(StorageError, match="in-memory"):
        open_storage("sqlite://")

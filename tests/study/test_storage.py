"""The storage boundary against SQLite, PostgreSQL and MariaDB, each in a database of its own."""

import optuna
import pytest
import sqlalchemy

from swiftdiff.study.storage import StorageError, mask, open_storage

BACKENDS = ["sqlite", "postgresql", "mariadb"]


@pytest.mark.parametrize("storage_url", BACKENDS, indirect=True)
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


@pytest.mark.parametrize("storage_url", BACKENDS, indirect=True)
def test_reading_names_creates_nothing(storage_url):
    from swiftdiff.study.storage import stored_study_names

    assert stored_study_names(storage_url) == []
    engine = sqlalchemy.create_engine(storage_url)
    try:
        assert sqlalchemy.inspect(engine).get_table_names() == []
    finally:
        engine.dispose()
    optuna.create_study(storage=open_storage(storage_url), study_name="one")
    assert stored_study_names(storage_url) == ["one"]

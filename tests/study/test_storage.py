"""The storage boundary against SQLite, PostgreSQL and MariaDB, each in a database of its own."""

import optuna
import pytest
import sqlalchemy

from swiftdiff.study.storage import StorageError, StorageSession, mask, open_storage

BACKENDS = ["sqlite", "postgresql", "mariadb"]


@pytest.mark.parametrize("storage_url", BACKENDS, indirect=True)
def test_studies_and_trials_round_trip(storage_url):
    storage = open_storage(storage_url)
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
    assert StorageSession(storage_url).study_names() == []
    engine = sqlalchemy.create_engine(storage_url)
    try:
        assert sqlalchemy.inspect(engine).get_table_names() == []
    finally:
        engine.dispose()
    optuna.create_study(storage=open_storage(storage_url), study_name="one")
    assert StorageSession(storage_url).study_names() == ["one"]


def test_one_session_opens_one_storage_and_turns_heartbeats_on(storage_url, monkeypatch, micro_spec):
    """Listing, loading and writing through one session build one RDBStorage; a worker's open
    turns Optuna's heartbeat on it with the spec's settings."""
    from swiftdiff.study.coordinator import RECORD, open_study
    from swiftdiff.study.spec import load_spec

    spec = load_spec(micro_spec())
    study = optuna.create_study(storage=open_storage(storage_url), study_name="svc")
    study.set_user_attr(RECORD, {"spec": spec.to_dict(), "case": "balance", "teacher_key": "k"})
    built = []
    original = optuna.storages.RDBStorage.__init__

    def counting(self, *args, **kwargs):
        built.append(args)
        original(self, *args, **kwargs)

    monkeypatch.setattr(optuna.storages.RDBStorage, "__init__", counting)
    session = StorageSession(storage_url)
    opened = open_study("svc", session, heartbeat=True)
    session.set_user_attr(opened.study, "note", "written through the session")
    assert session.study_names() == ["svc"] and len(built) == 1
    assert getattr(opened.study._storage, "_backend", None) is session.storage  # optuna caches over it
    assert opened.spec.to_dict() == spec.to_dict()
    assert session.storage.get_heartbeat_interval() == 2 and session.storage.grace_period == 6
    retry = session.storage.get_heartbeat_stale_trial_callback()
    assert isinstance(retry, optuna.storages.RetryHeartbeatStaleTrialCallback)
    assert optuna.load_study(study_name="svc", storage=open_storage(storage_url)).user_attrs["note"]

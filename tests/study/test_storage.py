"""The storage boundary against SQLite, PostgreSQL and MariaDB, each in a database of its own."""

import contextlib
import threading

import optuna
import pytest
import sqlalchemy
from optuna.storages._rdb import models

from swiftdiff.records import Origin, question
from swiftdiff.study.artifacts import open_artifact_store
from swiftdiff.study.storage import RetryWithoutResults, StorageError, StorageSession, mask, open_storage

BACKENDS = ["sqlite", "postgresql", "mariadb"]


def test_passwords_are_masked_and_errors_are_ours():
    assert mask("postgresql://user:hunter2@db.example/study") == "postgresql://user:***@db.example/study"
    with pytest.raises(StorageError) as caught:
        open_storage("postgresql://user:hunter2@127.0.0.1:1/nothing")
    assert "hunter2" not in str(caught.value) and "***" in str(caught.value)
    with pytest.raises(StorageError, match="not a database URL"):
        open_storage("no-scheme-here")
    with pytest.raises(StorageError, match="in-memory"):
        open_storage("sqlite://")


@pytest.mark.parametrize(
    ("url", "advice"),
    [("postgres://u:hunter2@127.0.0.1/test", "'postgres' is not a database kind SQLAlchemy knows; write postgresql://"),
     ("sqlite3:///study.db", "write sqlite://"),
     ("oracle2://u@host/db", "SQLAlchemy's kinds: sqlite, postgresql, mysql+pymysql"),
     ("mysql://root@127.0.0.1/test", "the driver for mysql:// is not installed (No module named 'MySQLdb'); "
                                     "write mysql+pymysql://")],
)  # fmt: skip
def test_a_url_people_mistype_says_what_was_meant(url, advice, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(StorageError) as caught:
        StorageSession(url).study_names()
    assert advice in str(caught.value) and "hunter2" not in str(caught.value)
    assert list(tmp_path.iterdir()) == []  # no SQLite file made on the way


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


@pytest.mark.parametrize("storage_url", BACKENDS, indirect=True)
def test_an_enqueued_trial_is_claimed_by_one_worker(storage_url, monkeypatch):
    """Workers asking at once for the one enqueued trial: one gets it, the others new trials. Each
    worker is held after it reads the trial's state, so that without a claim the database makes
    atomic (SQLite ignores the SELECT ... FOR UPDATE Optuna's claim relies on) every worker reads
    WAITING before any writes RUNNING, and all of them would run the same trial."""
    workers = 3
    study = optuna.create_study(storage=open_storage(storage_url), study_name="queue")
    study.enqueue_trial({"x": 0.5})
    sessions = [StorageSession(storage_url) for _ in range(workers)]
    studies = [optuna.load_study(study_name="queue", storage=session.storage) for session in sessions]
    read_together = threading.Barrier(workers, timeout=2)  # a row lock keeps the others from reading
    asking = threading.local()
    find = models.TrialModel.find_or_raise_by_id

    def held_after_reading(trial_id, session, for_update=False):
        found = find(trial_id, session, for_update=for_update)
        if getattr(asking, "now", False):
            with contextlib.suppress(threading.BrokenBarrierError):
                read_together.wait()
        return found

    monkeypatch.setattr(models.TrialModel, "find_or_raise_by_id", held_after_reading)
    asked, errors = [], []

    def ask(worker_study):
        asking.now = True
        try:
            trial = worker_study.ask()
            asked.append((trial.number, trial.suggest_float("x", 0.0, 1.0)))
        except Exception as error:
            errors.append(error)

    threads = [threading.Thread(target=ask, args=(worker_study,)) for worker_study in studies]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert not errors and len(asked) == workers
    assert sorted(number for number, _ in asked) == list(range(workers))  # no number asked twice
    assert [x for number, x in asked if number == 0] == [0.5]
    states = [trial.state for trial in optuna.load_study(study_name="queue", storage=storage_url).trials]
    assert states == [optuna.trial.TrialState.RUNNING] * workers


def test_one_session_opens_one_storage_and_turns_heartbeats_on(storage_url, monkeypatch, micro_spec):
    """Listing, loading and writing through one session build one RDBStorage; a worker's open
    turns Optuna's heartbeat on it with the spec's settings."""
    from swiftdiff.records import RECORD, StudyRecord
    from swiftdiff.study.spec import load_spec
    from swiftdiff.study.studies import open_study

    spec = load_spec(micro_spec())
    study = optuna.create_study(storage=open_storage(storage_url), study_name="svc")
    record = StudyRecord(version="0", created="2026-12-22T00:00:00Z", case="balance", spec=spec.to_dict(),
                         sampler={"name": "GPSampler"}, teacher_key="k", data_fingerprint="f",
                         validation={})  # fmt: skip
    study.set_user_attr(RECORD, record.as_attribute())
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


def test_a_retried_trial_asks_again_without_the_dead_runs_results(storage_url, tmp_path):
    """The retry of a trial whose worker died has its parameters and who proposed them, and
    none of what the dead run recorded: its terms, its checkpoint's id and its artifact."""
    session = StorageSession(storage_url)
    study = optuna.create_study(storage=session.storage, study_name="retry")
    asked = question(Origin.PRESET, "the tiny preset's own")
    study.enqueue_trial({"x": 0.5}, user_attrs=asked)
    trial = study.ask()
    trial.suggest_float("x", 0, 1)
    checkpoint = tmp_path / "trial-0.pt"
    checkpoint.write_bytes(b"weights")
    store = open_artifact_store((tmp_path / "home" / "artifacts").as_uri())
    trial.set_user_attr("artifact_id", session.upload_artifact(trial, checkpoint, store))
    trial.set_user_attr("ratio_err", 0.25)
    study.tell(trial, state=optuna.trial.TrialState.FAIL)
    RetryWithoutResults(max_retry=3)(study, study.trials[0])
    retried = study.trials[1]
    assert retried.state == optuna.trial.TrialState.WAITING and retried.params == {"x": 0.5}
    assert retried.user_attrs == asked == {"origin": "preset", "proposed_by": "the tiny preset's own"}
    assert retried.system_attrs["failed_trial"] == 0 and retried.system_attrs["retry_history"] == [0]
    assert optuna.artifacts.get_all_artifact_meta(retried, storage=study._storage) == []
    assert len(optuna.artifacts.get_all_artifact_meta(study.trials[0], storage=study._storage)) == 1

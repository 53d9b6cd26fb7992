"""The one storage boundary: a process opens one `StorageSession` on a URL, and every study and
trial write goes through its one `RDBStorage`.

SQLite gets a busy timeout and write-ahead logging (so several workers on one file wait instead
of failing with "database is locked") and an atomic claim of a waiting trial; server databases get
pool pre-ping (so a connection the server dropped is replaced, not reused). Heartbeats and the
retry of trials whose worker died come from Optuna, turned on for a worker's session once its
study's spec is read. Database errors become `StorageError` with the URL's password masked.
"""

import copy
import datetime
import os
import sqlite3
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import optuna
import sqlalchemy
from optuna.storages._rdb import models
from optuna.trial import TrialState
from sqlalchemy.engine import make_url

from swiftdiff.errors import SwiftDiffError
from swiftdiff.locations import DEFAULT_STORAGE, STORAGE_ENV
from swiftdiff.records import StudyRecord, carried_question

if TYPE_CHECKING:
    from swiftdiff.study.artifacts import ArtifactStore

SQLITE_BUSY_TIMEOUT_S = 60
OUTAGE_POLL_S = 1.0  # how often a worker asks a database that went away whether it is back
# Database kinds people write that SQLAlchemy spells otherwise, and the extras that install the
# drivers of the kinds this project's URLs use.
MEANT = {"postgres": "postgresql", "pg": "postgresql", "psql": "postgresql", "mariadb": "mysql+pymysql",
         "mysql": "mysql+pymysql", "sqlite3": "sqlite"}  # fmt: skip
KINDS = "sqlite, postgresql, mysql+pymysql"
EXTRAS = {"postgresql": "postgresql", "postgresql+psycopg": "postgresql", "mysql+pymysql": "mysql"}
# Python's own guess for .pt is a video game console's page table: the dashboard would serve a
# checkpoint as that.
BINARY = "application/octet-stream"


class StorageError(SwiftDiffError):
    """A storage URL that is malformed, unreachable or refuses us."""


def storage_url(given: str | None) -> str:
    return given or os.environ.get(STORAGE_ENV) or DEFAULT_STORAGE


def mask(url: str) -> str:
    """The URL with its password replaced by ***, for messages and logs."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except sqlalchemy.exc.ArgumentError:
        return "<malformed storage URL>"


SQLITE_SLASHES = "sqlite:///RELATIVE/PATH.db or sqlite:////ABSOLUTE/PATH.db"


def _prepare_sqlite(url: sqlalchemy.engine.URL) -> None:
    if url.host:  # sqlite://name.db: the name parsed as a host, the database left in memory
        raise StorageError(f"storage {url}: an SQLite file path follows three slashes, {SQLITE_SLASHES}")
    if not url.database or url.database == ":memory:":
        raise StorageError("an in-memory SQLite database cannot be shared by workers; give a file path")
    path = Path(url.database)
    if path.is_dir():
        raise StorageError(f"storage {url}: {path} is a folder, not an SQLite database file")
    path.parent.mkdir(parents=True, exist_ok=True)
    with sqlite3.connect(path, timeout=SQLITE_BUSY_TIMEOUT_S) as connection:
        connection.execute("PRAGMA journal_mode=WAL")  # persistent: stored in the database file


def _parse(url: str) -> sqlalchemy.engine.URL:
    try:
        parsed = make_url(url)
    except sqlalchemy.exc.ArgumentError:
        shown = url if "@" not in url else mask(url)  # a malformed URL with a password is not echoed
        path = f"; an SQLite file is sqlite:///{url}" if "@" not in url and url.endswith(".db") else ""
        raise StorageError(f"not a database URL: {shown} (e.g. {DEFAULT_STORAGE}){path}") from None
    try:
        parsed.get_dialect()
    except sqlalchemy.exc.NoSuchModuleError:
        kind = parsed.drivername
        meant = f"write {MEANT[kind]}://..." if kind in MEANT else f"SQLAlchemy's kinds: {KINDS}"
        raise StorageError(f"storage {mask(url)}: '{kind}' is not a database kind SQLAlchemy knows; {meant}") from None
    return parsed


def _storage_error(url: str, error: Exception) -> StorageError:
    reason = str(error).splitlines()[0][:200]
    if isinstance(error, ImportError):  # the kind is known, its driver is not installed
        kind = make_url(url).drivername
        advice = [f"write {MEANT[kind]}://..."] if kind in MEANT else []
        if kind in EXTRAS:
            advice.append(f"pip install 'swiftdiff[{EXTRAS[kind]}]'")
        reason = f"the driver for {kind}:// is not installed ({reason})"
        if advice:
            reason += f"; {' or '.join(advice)}"
    return StorageError(f"cannot open storage {mask(url)}: {reason}")


class StorageSession:
    """One process's way into a study database: the URL parsed once, one `RDBStorage` opened on
    first use, and the project's writes (study and trial attributes, artifacts) going through it,
    their failures turned into `StorageError`."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.parsed = _parse(url)
        self.masked = mask(url)
        self._storage: StudyStorage | None = None

    @property
    def storage(self) -> "StudyStorage":
        """The RDB storage, opened (and its tables created) once."""
        if self._storage is None:
            self._storage = _open_rdb(self.url, self.parsed)
        return self._storage

    def study_names(self) -> list[str]:
        """The names of the studies stored there, read without creating anything: no SQLite file,
        no tables in a server database."""
        if self._storage is None and not self._has_tables():
            return []
        with self.failures("read the studies of"):
            summaries = optuna.get_all_study_summaries(self.storage, include_best_trial=False)
        return [summary.study_name for summary in summaries]

    def nothing_there(self) -> str:
        """Why no study is listed there: no SQLite file where the URL points (or a folder, or a URL
        with two slashes), or a database without studies."""
        if self.parsed.get_backend_name() == "sqlite":
            path = Path(self.parsed.database or "")
            if self.parsed.host:
                return f"an SQLite file path follows three slashes, {SQLITE_SLASHES}"
            if path.is_dir():
                return f"{path} is a folder, not an SQLite database file"
            if not path.is_file():
                return f"no database file at {path}"
        return "it holds no study"

    def _has_tables(self) -> bool:
        sqlite = self.parsed.get_backend_name() == "sqlite"
        if sqlite and not (self.parsed.database and Path(self.parsed.database).is_file()):
            return False
        try:
            engine = sqlalchemy.create_engine(self.parsed)
            try:
                return sqlalchemy.inspect(engine).has_table("studies")
            finally:
                engine.dispose()
        except (sqlalchemy.exc.SQLAlchemyError, ImportError) as error:
            raise _storage_error(self.url, error) from None

    def enable_heartbeat(self, *, interval: int, grace_period: int, max_retry: int) -> None:
        """Optuna's RDB heartbeat for the trials this process runs, and the retry of trials whose
        worker died (`RetryHeartbeatStaleTrialCallback`); set before the process runs a trial."""
        storage = self.storage
        retry = RetryWithoutResults(max_retry)
        storage.heartbeat_interval, storage.grace_period = interval, grace_period
        storage.heartbeat_stale_trial_callback = storage.failed_trial_callback = retry

    def reachable(self) -> bool:
        """Whether the database answers now."""
        try:
            with self.storage.engine.connect() as connection:
                connection.execute(sqlalchemy.text("SELECT 1"))
            return True
        except (sqlalchemy.exc.SQLAlchemyError, StorageError):
            return False

    def wait_until_reachable(self, seconds: float, sleep: Callable[[float], None]) -> float:
        """Polls the database until it answers; returns the seconds waited, or a `StorageError`
        once `seconds` have passed without an answer."""
        started = time.monotonic()
        while not self.reachable():
            waited = time.monotonic() - started
            if waited > seconds:
                raise StorageError(f"storage {self.masked} did not answer for {waited:.0f} s")
            sleep(OUTAGE_POLL_S)
        return time.monotonic() - started

    @contextmanager
    def failures(self, doing: str) -> Iterator[None]:
        """Database errors inside become one `StorageError` naming what was being done."""
        try:
            yield
        except (sqlalchemy.exc.SQLAlchemyError, ImportError) as error:
            reason = str(error).splitlines()[0][:200]
            raise StorageError(f"cannot {doing} storage {self.masked}: {reason}") from None

    def study_records(self) -> list[StudyRecord]:
        """The records of every study of the storage that swiftdiff created."""
        with self.failures("read the studies of"):
            studies = self.storage.get_all_studies()
        return [record for study in studies if (record := StudyRecord.read(study.user_attrs)) is not None]

    def set_user_attr(self, target: optuna.Study | optuna.Trial, key: str, value: object) -> None:
        with self.failures(f"write {key} to"):
            target.set_user_attr(key, value)

    def save_note(self, target: optuna.Study | optuna.Trial, body: str) -> None:
        """The study's or the trial's note, as optuna-dashboard shows it (Markdown)."""
        from optuna_dashboard import save_note

        with self.failures("write a note to"):
            save_note(target, body)

    def save_finished_trial_note(self, study: optuna.Study, trial_id: int, body: str) -> None:
        """A finished trial's note, written anew (optuna-dashboard's `save_note` takes a live
        `optuna.Trial`, whose making calls the sampler; this is what it does then)."""
        from optuna_dashboard._note import note_ver_key, save_note_with_version

        with self.failures("write a note to"):
            version = self.storage.get_study_system_attrs(study._study_id).get(note_ver_key(trial_id), 0) + 1
            save_note_with_version(self.storage, study._study_id, trial_id, version, body)

    def upload_artifact(self, trial: optuna.Trial, path: Path, store: "ArtifactStore") -> str:
        """Store `path` as an artifact of `trial` in `store`; returns its id."""
        from swiftdiff.study.artifacts import one_line, store_errors

        with self.failures("record an artifact in"):
            try:
                return optuna.artifacts.upload_artifact(
                    artifact_store=store, file_path=str(path), study_or_trial=trial,
                    mimetype=BINARY if path.suffix in (".pt", ".onnx") else None,  # a .png: image/png
                )  # fmt: skip
            except store_errors() as error:
                raise StorageError(f"cannot store {path.name} in {store.url}: {one_line(error)}") from None


class RetryWithoutResults(optuna.storages.RetryHeartbeatStaleTrialCallback):
    """Optuna's retry of a trial whose worker died, carrying its question (parameters, who proposed
    them, the retry history) but not what the dead run had recorded: Optuna copies every attribute,
    so a retried trial would also show the failed run's terms and checkpoint as its own, and start
    at the rung of a successive-halving pruner the dead run had reached."""

    def __init__(self, max_retry: int) -> None:
        with warnings.catch_warnings():  # heartbeats and their retry callback are marked experimental
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            super().__init__(max_retry)

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        question = copy.copy(trial)
        question.user_attrs = carried_question(trial)
        question.system_attrs = {
            key: value for key, value in trial.system_attrs.items()
            if not key.startswith(("artifacts:", "completed_rung_"))
        }  # fmt: skip
        super().__call__(study, question)


class StudyStorage(optuna.storages.RDBStorage):
    """Optuna's RDB storage, remembering the last trial this process started (created, or claimed
    from WAITING). The database going away inside `study.ask` (as Optuna reads the new trial back,
    or in the sampler's `before_trial`) leaves a trial RUNNING that no objective ever ran and no
    heartbeat ever reached: Optuna's stale check passes over it, and only the process that started
    it can know it is cut off."""

    started_trial_id: int | None = None

    def _create_new_trial(
        self, study_id: int, template_trial: optuna.trial.FrozenTrial | None = None
    ) -> optuna.trial.FrozenTrial:
        # The private one: Optuna's cached storage, which `study.ask` goes through, calls it directly.
        trial = super()._create_new_trial(study_id, template_trial)
        if template_trial is None or template_trial.state == TrialState.RUNNING:  # not one enqueued
            self.started_trial_id = trial._trial_id
        return trial

    def set_trial_state_values(self, trial_id: int, state: TrialState, values: Sequence[float] | None = None) -> bool:
        changed = self._set_state_values(trial_id, state, values)
        if changed and state == TrialState.RUNNING:
            self.started_trial_id = trial_id
        return changed

    def _set_state_values(self, trial_id: int, state: TrialState, values: Sequence[float] | None) -> bool:
        return super().set_trial_state_values(trial_id, state, values)


class SQLiteStorage(StudyStorage):
    """The study storage on an SQLite file, where a worker's claim of a waiting (enqueued) trial
    is one conditional UPDATE. Optuna reads the trial's state and then writes RUNNING, relying on
    SELECT ... FOR UPDATE to keep a second worker out between the two; SQLite ignores FOR UPDATE,
    and two workers then ran the same enqueued trial while the next one stayed waiting."""

    def _set_state_values(self, trial_id: int, state: TrialState, values: Sequence[float] | None) -> bool:
        if state != TrialState.RUNNING or values is not None:
            return super()._set_state_values(trial_id, state, values)
        trial_model = models.TrialModel
        session = self.scoped_session()
        try:
            claimed = (
                session.query(trial_model)
                .filter(trial_model.trial_id == trial_id, trial_model.state == TrialState.WAITING)
                .update({trial_model.state: TrialState.RUNNING}, synchronize_session=False)
            )
            if claimed:  # the UPDATE holds the file's write lock until the commit
                trial_model.find_or_raise_by_id(trial_id, session).datetime_start = datetime.datetime.now()
            session.commit()
        except sqlalchemy.exc.SQLAlchemyError as error:
            session.rollback()
            raise optuna.exceptions.StorageInternalError(f"claiming trial {trial_id} failed") from error
        if claimed:
            return True
        return super()._set_state_values(trial_id, state, None)  # False, or Optuna's error for a finished trial


def _open_rdb(url: str, parsed: sqlalchemy.engine.URL) -> StudyStorage:
    kind = StudyStorage
    if parsed.get_backend_name() == "sqlite":
        _prepare_sqlite(parsed)
        kind, engine_kwargs = SQLiteStorage, {"connect_args": {"timeout": SQLITE_BUSY_TIMEOUT_S}}
    else:
        engine_kwargs = {"pool_pre_ping": True}
    try:
        return kind(url, engine_kwargs=engine_kwargs)
    except (sqlalchemy.exc.SQLAlchemyError, ImportError, ValueError) as error:
        raise _storage_error(url, error) from None


def open_storage(url: str) -> optuna.storages.RDBStorage:
    """Open (and create the tables of) the study database at `url`: for tests and tools that want
    the plain RDB storage."""
    return StorageSession(url).storage

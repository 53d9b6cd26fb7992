"""The one storage boundary: every study and trial write goes through the `RDBStorage` opened here.

SQLite gets a busy timeout and write-ahead logging (so several workers on one file wait instead
of failing with "database is locked"); server databases get pool pre-ping (so a connection the
server dropped is replaced, not reused). Heartbeats and the retry of trials whose worker died come
from Optuna. Database errors become `StorageError` with the URL's password masked.
"""

import os
import sqlite3
import warnings
from pathlib import Path

import optuna
import sqlalchemy
from sqlalchemy.engine import make_url

from swiftdiff.errors import SwiftDiffError

DEFAULT_STORAGE = "sqlite:///storage/swiftdiff.db"
STORAGE_ENV = "SWIFTDIFF_STORAGE"
SQLITE_BUSY_TIMEOUT_S = 60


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


def _prepare_sqlite(url: sqlalchemy.engine.URL) -> None:
    if not url.database or url.database == ":memory:":
        raise StorageError("an in-memory SQLite database cannot be shared by workers; give a file path")
    path = Path(url.database)
    path.parent.mkdir(parents=True, exist_ok=True)
    with sqlite3.connect(path, timeout=SQLITE_BUSY_TIMEOUT_S) as connection:
        connection.execute("PRAGMA journal_mode=WAL")  # persistent: stored in the database file


def _parse(url: str) -> sqlalchemy.engine.URL:
    try:
        return make_url(url)
    except sqlalchemy.exc.ArgumentError:
        raise StorageError(f"not a database URL: {mask(url)} (e.g. sqlite:///storage/swiftdiff.db)") from None


def _storage_error(url: str, error: Exception) -> StorageError:
    reason = str(error).splitlines()[0][:200]
    return StorageError(f"cannot open storage {mask(url)}: {reason}")


def stored_study_names(url: str) -> list[str]:
    """The names of the studies at `url`, read without creating anything there: no SQLite file,
    no tables in a server database."""
    parsed = _parse(url)
    if parsed.get_backend_name() == "sqlite" and not (parsed.database and Path(parsed.database).is_file()):
        return []
    try:
        engine = sqlalchemy.create_engine(parsed)
        try:
            if not sqlalchemy.inspect(engine).has_table("studies"):
                return []
        finally:
            engine.dispose()
    except (sqlalchemy.exc.SQLAlchemyError, ImportError) as error:
        raise _storage_error(url, error) from None
    summaries = optuna.get_all_study_summaries(open_storage(url), include_best_trial=False)
    return [summary.study_name for summary in summaries]


def open_storage(
    url: str,
    *,
    heartbeat_interval: int | None = None,
    grace_period: int | None = None,
    max_retry: int | None = None,
) -> optuna.storages.RDBStorage:
    """Open (and create the tables of) the study database at `url`."""
    parsed = _parse(url)
    if parsed.get_backend_name() == "sqlite":
        _prepare_sqlite(parsed)
        engine_kwargs = {"connect_args": {"timeout": SQLITE_BUSY_TIMEOUT_S}}
    else:
        engine_kwargs = {"pool_pre_ping": True}
    try:
        with warnings.catch_warnings():  # heartbeats and their retry callback are marked experimental
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry) if heartbeat_interval else None
            return optuna.storages.RDBStorage(
                url, engine_kwargs=engine_kwargs, heartbeat_interval=heartbeat_interval,
                grace_period=grace_period, heartbeat_stale_trial_callback=retry,
            )  # fmt: skip
    except (sqlalchemy.exc.SQLAlchemyError, ImportError, ValueError) as error:
        raise _storage_error(url, error) from None

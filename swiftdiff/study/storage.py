"""The one storage boundary: every study and trial write goes through the `RDBStorage` opened here.

SQLite gets a busy timeout and write-ahead logging (so several workers on one file wait instead
of failing with "database is locked"); server databases get pool pre-ping (so a connection the
server dropped is replaced, not reused). Heartbeats and the retry of trials whose worker died come
from Optuna. Database errors become `StorageError` with the URL's password masked.
"""

import os
import sqlite3
from pathlib import Path

import optuna
import sqlalchemy
from sqlalchemy.engine import make_url

from swiftdiff.errors import SwiftDiffError

DEFAULT_STORAGE = "sqlite:///storage/swiftdiff.db"
SQLITE_BUSY_TIMEOUT_S = 60


class StorageError(SwiftDiffError):
    """A storage URL that is malformed, unreachable or refuses us."""


def storage_url(given: str | None) -> str:
    return given or os.environ.get("SWIFTDIFF_STORAGE") or DEFAULT_STORAGE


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


def open_storage(
    url: str,
    *,
    heartbeat_interval: int | None = None,
    grace_period: int | None = None,
    max_retry: int | None = None,
) -> optuna.storages.RDBStorage:
    """Open (and create the tables of) the study database at `url`."""
    try:
        parsed = make_url(url)
    except sqlalchemy.exc.ArgumentError:
        raise StorageError(f"not a database URL: {mask(url)} (e.g. sqlite:///storage/swiftdiff.db)") from None
    if parsed.get_backend_name() == "sqlite":
        _prepare_sqlite(parsed)
        engine_kwargs = {"connect_args": {"timeout": SQLITE_BUSY_TIMEOUT_S}}
    else:
        engine_kwargs = {"pool_pre_ping": True}
    retry = optuna.storages.RetryFailedTrialCallback(max_retry=max_retry) if heartbeat_interval else None
    try:
        return optuna.storages.RDBStorage(
            url, engine_kwargs=engine_kwargs, heartbeat_interval=heartbeat_interval,
            grace_period=grace_period, failed_trial_callback=retry,
        )  # fmt: skip
    except (sqlalchemy.exc.SQLAlchemyError, ImportError, ModuleNotFoundError, ValueError) as error:
        reason = str(error).splitlines()[0][:200]
        raise StorageError(f"cannot open storage {mask(url)}: {reason}") from None

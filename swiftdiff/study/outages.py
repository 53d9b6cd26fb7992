"""A worker's database going away and coming back: the worker waits for it (its trial under way
stays RUNNING until a heartbeat goes stale), and every failure is said in one line, in the
driver's own words."""

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from swiftdiff.progress import log_line
from swiftdiff.study.stopping import StopSignal
from swiftdiff.study.storage import StorageSession

DATABASE_OUTAGE_S = 300  # how long a worker waits for its database to come back before it gives up


def wait_for_the_database(session: StorageSession, error: Exception, stop: StopSignal) -> None:
    """The database went away: wait for it, then go on. The trial under way is left RUNNING until
    then: the worker fails it once the database is back (Objective.fail_cut_off), or another does
    once its heartbeat is stale, and its parameters run again."""
    log_line(f"the database went away ({root_cause(error)}); waiting up to {DATABASE_OUTAGE_S} s for it")
    waited = session.wait_until_reachable(DATABASE_OUTAGE_S, stop.sleep)
    log_line(f"the database is back after {waited:.0f} s; going on")


def root_cause(error: BaseException) -> str:
    """The first line of the innermost error behind `error`: the driver's own words (Optuna's
    wrappers guess at causes that are not this one)."""
    said = []
    while error is not None:
        if str(error).strip("() "):
            said.append(str(error).splitlines()[0][:160])
        error = error.__cause__ or error.__context__
    return said[-1] if said else "no reason given"


@contextmanager
def heartbeat_failures_in_one_line() -> Iterator[None]:
    """Optuna's heartbeat thread dies with a traceback when the database goes away; say it in one
    line instead (the worker's own loop waits for the database)."""
    default = threading.excepthook

    def hook(failure: threading.ExceptHookArgs) -> None:
        if failure.thread is not None and "heartbeat" in failure.thread.name:
            log_line(f"heartbeat not recorded: {root_cause(failure.exc_value)}")
        else:
            default(failure)

    threading.excepthook = hook
    try:
        yield
    finally:
        threading.excepthook = default

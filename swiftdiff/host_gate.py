"""One host's gate between timing and every other computation of its study workers.

Timing holds the gate exclusively; every piece of compute a worker does (a training step, a chunk
of validation outputs, a chunk of Acc sampling, a checkpoint write) runs holding it shared. So while
one worker times, the others finish the piece they are in and then wait, instead of competing for
the cores: Time_t and Time_s are measured on a quiet host.

Two file locks make it fair. A timer first takes the intent lock exclusively, then the gate; a
computation passes through the intent lock (shared, released at once) before it takes the gate
shared. A waiting timer therefore stops new computations from starting, and gets the gate as soon
as the running ones end: many workers computing in turn cannot starve it.
"""

import fcntl
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class HostGate:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._gate = path.open("a")
        self._intent = path.with_name(f"{path.name}.intent").open("a")
        self._depth = 0  # computing() nests within one process: only the outermost hold locks

    def __enter__(self) -> "HostGate":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Let go of both lock files (a worker run in a longer-lived process, e.g. from the API)."""
        self._gate.close()
        self._intent.close()

    @contextmanager
    def timing(self) -> Iterator[None]:
        """Exclusive: no worker of the host computes while this is held."""
        fcntl.flock(self._intent, fcntl.LOCK_EX)
        try:
            fcntl.flock(self._gate, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(self._gate, fcntl.LOCK_UN)
        finally:
            fcntl.flock(self._intent, fcntl.LOCK_UN)

    @contextmanager
    def computing(self) -> Iterator[None]:
        """Shared: waits while some worker times or waits to time."""
        if self._depth == 0:
            fcntl.flock(self._intent, fcntl.LOCK_SH)
            fcntl.flock(self._intent, fcntl.LOCK_UN)
            fcntl.flock(self._gate, fcntl.LOCK_SH)
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1
            if self._depth == 0:
                fcntl.flock(self._gate, fcntl.LOCK_UN)


class OpenGate:
    """The gate of a process that shares its host with no other worker: never waits."""

    @contextmanager
    def timing(self) -> Iterator[None]:
        yield

    @contextmanager
    def computing(self) -> Iterator[None]:
        yield


Gate = HostGate | OpenGate
OPEN = OpenGate()


def host_gate(home: Path) -> HostGate:
    """The gate every worker using `home` on this host shares."""
    return HostGate(home / "locks" / "timing.lock")

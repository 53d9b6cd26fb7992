"""The study's latency table: each architecture (layers, width) timed once per host and device, and
every trial of it scored with that one timing, so neither timing luck nor load can choose between
two students of one shape.

A student's time depends on its architecture alone (its weights do not change the work), so the
first trial of an architecture on a host times an untrained one before it trains: Time_s against
Time_t in the host gate's exclusive hold (swiftdiff/timing.py), and in the realtime case the whole
prediction's latency. The entry is a study user attribute of its own (`latency:HOST:DEVICE:LxW`),
written under a host-wide file lock, so two workers of a host never time one architecture twice;
every `RETIME_EVERY`-th use times it again and records how far it drifted, without changing the
value the trials were scored by.
"""

import datetime
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import optuna
from filelock import FileLock

from swiftdiff.records import Latency, LatencyEntry, Retiming, StudentTiming
from swiftdiff.study.storage import StorageSession

PREFIX = "latency:"
RETIME_EVERY = 4  # uses of an entry between re-timings (the 4th, 8th, ... trial of an architecture)
DRIFT_WARNING = 0.10  # a re-timing whose Time_s / Time_t moved further than this is reported


def entry_key(host: str, device: str, num_layers: int, latent_dim: int) -> str:
    return f"{PREFIX}{host}:{device}:{num_layers}x{latent_dim}"


def drift(table_ratio_inf: float, fresh_ratio_inf: float) -> float:
    """How far a re-timing's Time_s / Time_t lies from the table's, relative to the table's."""
    return (1.0 + fresh_ratio_inf) / (1.0 + table_ratio_inf) - 1.0


@dataclass(frozen=True)
class TableUse:
    """What one trial took from the table: the entry's timing (and latency), and how it got it."""

    key: str
    timing: StudentTiming  # the entry's first timing
    latency: Latency | None  # the realtime case's latency of the entry's first timing
    timed_here: bool  # this trial timed the architecture (its first on this host and device)
    drift: float | None  # this trial's re-timing against the table, where it re-timed


def read_table(study: optuna.Study) -> dict[str, LatencyEntry]:
    """Every entry of the study's table, fresh from the storage, by key."""
    return {key: LatencyEntry.from_dict(value) for key, value in sorted(study.user_attrs.items())
            if key.startswith(PREFIX)}  # fmt: skip


class LatencyTable:
    """The table as one worker uses it: look an architecture up, timing it where it is missing."""

    def __init__(self, session: StorageSession, study: optuna.Study, home: Path, *, host: str, device: str) -> None:
        self.session, self.study, self.host, self.device = session, study, host, device
        lock = home / "locks" / "latency.lock"
        lock.parent.mkdir(parents=True, exist_ok=True)
        self._lock = FileLock(lock)

    def use(
        self, trial: int, num_layers: int, latent_dim: int, *, time: Callable[[], StudentTiming],
        latency: Callable[[], Latency] | None = None,
    ) -> TableUse:  # fmt: skip
        """The entry of (num_layers, latent_dim) on this host and device, made with `time()` (and
        `latency()`) where it is missing, and re-timed with them on every RETIME_EVERY-th use."""
        key = entry_key(self.host, self.device, num_layers, latent_dim)
        with self._lock:  # the workers of this host wait here: one timing of an architecture
            with self.session.failures("read the latency table from"):
                entry = read_table(self.study).get(key)
            now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
            if entry is None:
                entry = LatencyEntry(host=self.host, device=self.device, num_layers=num_layers,
                                     latent_dim=latent_dim, timed_by=trial, timed_at=now, uses=1, timing=time(),
                                     latency=latency() if latency else None)  # fmt: skip
                self.session.set_user_attr(self.study, key, entry.as_dict())
                return TableUse(key, entry.timing, entry.latency, timed_here=True, drift=None)
            entry = replace(entry, uses=entry.uses + 1)
            moved = None
            if entry.uses % RETIME_EVERY == 0:
                fresh = time()
                moved = drift(entry.timing.ratio_inf, fresh.ratio_inf)
                again = Retiming(trial=trial, at=now, ratio_inf=fresh.ratio_inf, drift=moved,
                                 latency_ms=latency().latency_ms if latency and entry.latency else None)  # fmt: skip
                entry = replace(entry, retimed=(*entry.retimed, again))
            self.session.set_user_attr(self.study, key, entry.as_dict())
        return TableUse(key, entry.timing, entry.latency, timed_here=False, drift=moved)


@dataclass(frozen=True)
class LatencyRow:
    """One row of the table as `status` shows it (times in ms)."""

    architecture: str
    host: str
    device: str
    student_ms: float
    teacher_ms: float
    ratio_inf: float
    noisy: bool
    latency_ms: float | None
    uses: int
    retimings: int
    largest_drift: float | None


def latency_rows(entries: dict[str, LatencyEntry]) -> list[LatencyRow]:
    """The table as `status` shows it: one row per architecture, host and device, with its timing
    in ms, Ratio_inf, uses and the largest drift of its re-timings."""
    rows = []
    for entry in entries.values():
        timing, drifts = entry.timing, [abs(again.drift) for again in entry.retimed]
        rows.append(LatencyRow(
            architecture=f"{entry.num_layers} x {entry.latent_dim}", host=entry.host, device=entry.device,
            student_ms=1e3 * timing.inference_time, teacher_ms=1e3 * timing.teacher_inference_time,
            ratio_inf=timing.ratio_inf, noisy=timing.timing_noisy,
            latency_ms=entry.latency.latency_ms if entry.latency else None, uses=entry.uses,
            retimings=len(drifts), largest_drift=max(drifts) if drifts else None,
        ))  # fmt: skip
    return rows

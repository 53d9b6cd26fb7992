"""The study's latency table: one timing per architecture, host and device, reused by every trial
of it, re-timed every fourth use with its drift recorded, and never timed twice by two workers."""

import threading
import time

import optuna
import pytest

from swiftdiff.records import Latency, StudentTiming
from swiftdiff.study.latency import RETIME_EVERY, LatencyTable, latency_rows, read_table
from swiftdiff.study.storage import StorageSession


def timing(ratio_inf: float, student_s: float = 0.001) -> StudentTiming:
    teacher_s = student_s / (1 + ratio_inf)
    return StudentTiming(
        inference_time=student_s, inference_time_mean=student_s, teacher_inference_time=teacher_s,
        teacher_inference_time_mean=teacher_s, ratio_inf=ratio_inf, ratio_inf_mean=ratio_inf, timing_spread=0.0,
        timing_noisy=False, timing_ratios=(1 + ratio_inf,) * 3,
    )  # fmt: skip


class Timer:
    """Times -0.5 first, then -0.45 (Time_s / Time_t 0.55 against 0.5: a drift of +10 %)."""

    def __init__(self, pause: float = 0.0) -> None:
        self.calls, self.pause = 0, pause

    def __call__(self) -> StudentTiming:
        self.calls += 1
        time.sleep(self.pause)
        return timing(-0.5 if self.calls == 1 else -0.45)


@pytest.fixture
def session(tmp_path):
    return StorageSession(f"sqlite:///{tmp_path / 'study.db'}")


def test_an_architecture_is_timed_once_then_reused_and_re_timed_every_fourth_use(session, tmp_path):
    study = optuna.create_study(storage=session.storage, study_name="s")
    table = LatencyTable(session, study, tmp_path / "home", host="a", device="cpu")
    timer = Timer()
    uses = [table.use(number, 2, 256, time=timer) for number in range(2 * RETIME_EVERY)]
    assert timer.calls == 3  # the first use, the 4th and the 8th
    assert [use.timed_here for use in uses] == [True] + [False] * 7
    assert all(use.timing.ratio_inf == -0.5 for use in uses)  # the table keeps its first timing
    assert [use.drift is not None for use in uses] == [False, False, False, True, False, False, False, True]
    assert uses[3].drift == pytest.approx(0.55 / 0.5 - 1)
    (row,) = latency_rows(read_table(study))
    assert row.architecture == "2 x 256" and row.uses == 8 and row.retimings == 2
    assert row.largest_drift == pytest.approx(0.1) and row.student_ms == pytest.approx(1.0)
    assert row.teacher_ms == pytest.approx(2.0) and row.latency_ms is None


def test_hosts_devices_and_architectures_have_entries_of_their_own(session, tmp_path):
    study = optuna.create_study(storage=session.storage, study_name="s")
    timer = Timer()
    keys = {
        LatencyTable(session, study, tmp_path / "home", host=host, device=device).use(0, layers, 64, time=timer).key
        for host, device, layers in (("a", "cpu", 1), ("a", "cpu", 2), ("b", "cpu", 1), ("a", "cuda:0", 1))
    }
    assert timer.calls == 4 and len(keys) == 4 and set(read_table(study)) == keys


def test_the_realtime_latency_is_measured_with_the_timing_and_kept(session, tmp_path):
    study = optuna.create_study(storage=session.storage, study_name="s")
    table = LatencyTable(session, study, tmp_path / "home", host="a", device="cpu")
    measured = []

    def latency() -> Latency:
        measured.append(1)
        return Latency(latency_ms=12.0 + len(measured), latency_p50_ms=10.0, latency_quantile=0.99,
                       latency_runtime="torch")  # fmt: skip

    first = table.use(0, 1, 64, time=Timer(), latency=latency)
    second = table.use(1, 1, 64, time=Timer(), latency=latency)
    assert first.latency == second.latency and len(measured) == 1
    assert first.latency.latency_ms == 13.0 and first.latency.latency_p50_ms == 10.0


def test_two_workers_of_a_host_asking_at_once_time_the_architecture_once(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    optuna.create_study(storage=StorageSession(url).storage, study_name="s")
    timer = Timer(pause=0.3)
    uses = []

    def worker(number: int) -> None:
        session = StorageSession(url)  # each worker has its own connection, as processes do
        study = optuna.load_study(study_name="s", storage=session.storage)
        table = LatencyTable(session, study, tmp_path / "home", host="a", device="cpu")
        uses.append(table.use(number, 3, 96, time=timer))

    threads = [threading.Thread(target=worker, args=(number,)) for number in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert timer.calls == 1 and sorted(use.timed_here for use in uses) == [False, True]

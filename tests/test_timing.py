"""Time_t, Time_s and Ratio_inf against a fake clock: a busy host's outliers, the re-measuring of a
noisy timing, and the thread count the timing runs on."""

from types import SimpleNamespace

import pytest
import torch

from swiftdiff.records import Accuracy, Gap, TrialTerms
from swiftdiff.scoring import student_timing
from swiftdiff.timing import NOISY_SPREAD, TIMING_ROUNDS, all_cores, spread, time_against_teacher, time_calls

TEACHER_S, STUDENT_S = 0.010, 0.001  # quiet: Time_s / Time_t = 0.1, Ratio_inf = -0.9


class BusyHostClock:
    """Seconds advance only as the fake predictors run; every `every`-th prediction (teacher or
    student, counted together from `phase`) takes `factor` times as long, as when the host's other
    work takes the core."""

    def __init__(self, *, every: int = 0, phase: int = 0, factor: float = 50.0) -> None:
        self.now, self.calls = 0.0, 0
        self.every, self.phase, self.factor = every, phase, factor

    def __call__(self) -> float:
        return self.now

    def run(self, seconds: float) -> None:
        self.calls += 1
        slow = self.every and self.calls % self.every == self.phase
        self.now += seconds * (self.factor if slow else 1.0)


class FakePredictor:
    def __init__(self, clock: BusyHostClock, seconds: float | list[float]) -> None:
        self.config = SimpleNamespace(t_his=4, input_feats=3)
        self.device = torch.device("cpu")
        self.clock, self.seconds, self.runs, self.threads = clock, seconds, 0, set()

    def predict(self, x_obs: torch.Tensor, samples: int, generator: torch.Generator) -> torch.Tensor:
        seconds = self.seconds[self.runs % len(self.seconds)] if isinstance(self.seconds, list) else self.seconds
        self.runs += 1
        self.threads.add(torch.get_num_threads())
        self.clock.run(seconds)
        return torch.zeros(len(x_obs), samples, 1, self.config.input_feats)


def timed(clock: BusyHostClock, teacher_s=TEACHER_S, student_s=STUDENT_S, **options):
    teacher, student = FakePredictor(clock, teacher_s), FakePredictor(clock, student_s)
    timing = time_against_teacher(teacher, student, samples=5, runs=10, clock=clock, **options)
    return timing, teacher, student


def test_a_quiet_host_gives_the_plain_ratio_in_one_round():
    timing, teacher, student = timed(BusyHostClock())
    terms = student_timing(timing)
    assert terms.ratio_inf == pytest.approx(-0.9) and terms.ratio_inf_mean == pytest.approx(-0.9)
    assert terms.inference_time == pytest.approx(STUDENT_S) and terms.teacher_inference_time == pytest.approx(TEACHER_S)
    assert timing.rounds == 1 and len(timing.ratios) == 10 and not terms.timing_noisy
    assert teacher.runs == student.runs == 3 + 10  # warm-up, then the pairs


@pytest.mark.parametrize("phase", [1, 2], ids=["the teacher's runs slowed", "the student's runs slowed"])
def test_one_run_in_ten_fifty_times_slower_leaves_ratio_inf_in_place(phase):
    """Teacher and student alternate (calls 1, 3, 5 ... are the teacher's), so phase 1 slows the
    teacher's runs, phase 2 the student's. The paper's ratio of means moves by far more than 10 %."""
    timing, _, _ = timed(BusyHostClock(every=10, phase=phase))
    terms = student_timing(timing)
    quiet = STUDENT_S / TEACHER_S
    assert (terms.ratio_inf + 1) == pytest.approx(quiet, rel=0.10)
    assert abs((terms.ratio_inf_mean + 1) / quiet - 1) > 0.5  # the mean would have chosen by the outlier
    assert terms.inference_time == pytest.approx(STUDENT_S, rel=0.10)


def test_pairs_that_keep_disagreeing_are_timed_again_and_marked_noisy():
    """A student that takes 1 ms and 3 ms in turn: the spread of its pairs never falls, so every
    round is timed and the timing says it stayed noisy; a quiet one stops after one round."""
    timing, _, student = timed(BusyHostClock(), student_s=[0.001, 0.003])
    assert timing.spread > NOISY_SPREAD and timing.noisy
    assert timing.rounds == TIMING_ROUNDS and len(timing.ratios) == 10 * TIMING_ROUNDS
    assert student.runs == 3 + 10 * TIMING_ROUNDS
    assert student_timing(timing).timing_noisy is True


def test_spread_is_the_interquartile_range_over_the_median():
    # numpy's linear quantiles of 1, 2, 3, 4, 5: Q1 = 2, Q3 = 4, median 3
    assert spread([1.0, 2.0, 3.0, 4.0, 5.0]) == pytest.approx(2 / 3)
    assert spread([0.1] * 10) == 0.0


def test_timing_runs_on_the_threads_asked_for_and_gives_them_back():
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)  # a worker given one core of two by launch
        _, teacher, student = timed(BusyHostClock())
        assert teacher.threads == student.threads == {all_cores()}  # the whole host while the gate is held
        _, teacher, student = timed(BusyHostClock(), threads=2)
        assert teacher.threads == student.threads == {2}
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_ratio_inf_is_the_median_of_the_paired_ratios():
    """One slow student run in three moves a mean, not the median of the pairs."""
    timing, _, _ = timed(BusyHostClock(), student_s=[0.001, 0.001, 0.005])  # ratios 0.1, 0.1, 0.5 ...
    terms = TrialTerms.measured(
        Gap(mse=0.0, ratio_err=0.0), Accuracy(ade_b=0.0, teacher_ade_b=1.0, ratio_acc=0.0), student_timing(timing),
        params=1, epochs_run=1, final_loss=0.0,
    )
    assert terms.ratio_inf == pytest.approx(-0.9)  # 0.1 in most pairs
    assert terms.ratio_inf_mean > -0.9


def test_a_deadline_is_judged_on_the_quantile_of_whole_calls():
    # 100 calls of 1 ms, the 100th taking 30 ms: p99 by numpy's linear rule lies between the
    # sorted 99th (1 ms) and 100th (30 ms) values, at 1 + 0.01 * 29 = 1.29 ms; the median stays 1 ms
    clock = BusyHostClock(every=100, factor=30.0)
    threads = []

    def call():
        threads.append(torch.get_num_threads())
        clock.run(0.001)

    timing = time_calls(call, runs=100, warmup=0, threads=1, clock=clock)
    assert len(timing.seconds) == 100 and timing.median == pytest.approx(0.001)
    assert timing.quantile(0.99) == pytest.approx(0.00129) and timing.quantile(0.5) == pytest.approx(0.001)
    assert max(timing.seconds) == pytest.approx(0.030) and set(threads) == {1}

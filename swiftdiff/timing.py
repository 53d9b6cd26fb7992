"""How long a prediction takes: one predictor's repeated runs, and the teacher against a student
(Time_t, Time_s and Ratio_inf of eq. 13) measured so that a busy host cannot choose the winner.

The teacher and the student are timed in alternation (teacher, student, teacher, ...), in one
exclusive hold of the host's gate, with a fixed thread count, so both halves of each pair see the
same load and Ratio_inf does not depend on how many workers run. Ratio_inf is the median of the
paired ratios Time_s / Time_t, not the paper's ratio of means: one preempted run among ten moves a
mean ten times further than the accuracy terms move the objective, and leaves a median in place.
Where the pairs still disagree (their interquartile range over their median above `NOISY_SPREAD`),
more pairs are timed, up to `TIMING_ROUNDS` rounds, and the timing says it stayed noisy.
"""

import os
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from swiftdiff.host_gate import OPEN, Gate
from swiftdiff.prediction import Predictor

NOISY_SPREAD = 0.25  # IQR / median of the paired ratios above which a timing is re-measured
TIMING_ROUNDS = 3  # rounds of `runs` pairs at most; still noisy after them, the timing says so


@dataclass(frozen=True)
class Timing:
    """Seconds per prediction of repeated runs after warm-up; the paper's Time is their mean."""

    seconds: tuple[float, ...]

    @property
    def mean(self) -> float:
        return statistics.fmean(self.seconds)

    @property
    def median(self) -> float:
        return statistics.median(self.seconds)

    def quantile(self, q: float) -> float:
        """numpy's default (linear) quantile, as numpy.quantile and R's type 7 compute it."""
        return float(np.quantile(self.seconds, q))


@dataclass(frozen=True)
class PairedTiming:
    """Time_t and Time_s taken in alternation: run i of each forms pair i."""

    teacher: Timing
    student: Timing
    rounds: int = 1

    @property
    def ratios(self) -> tuple[float, ...]:
        return tuple(s / t for t, s in zip(self.teacher.seconds, self.student.seconds, strict=True))

    @property
    def ratio(self) -> float:
        """Time_s / Time_t: the median of the paired ratios."""
        return statistics.median(self.ratios)

    @property
    def spread(self) -> float:
        """The paired ratios' interquartile range over their median (numpy's linear quantiles)."""
        return spread(self.ratios)

    @property
    def noisy(self) -> bool:
        return self.spread > NOISY_SPREAD


def spread(ratios: tuple[float, ...] | list[float]) -> float:
    low, high = np.percentile(ratios, [25, 75])
    return float((high - low) / statistics.median(ratios))


def all_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0))


@contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Torch's CPU threads set to `threads` inside (None: unchanged), restored after."""
    before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _run_timer(predictor: Predictor, samples: int, clock: Callable[[], float]) -> Callable[[], float]:
    """A function that predicts `samples` futures of one observation and returns the seconds it took."""
    x_obs = torch.zeros(1, predictor.config.t_his, predictor.config.input_feats)
    generator = torch.Generator().manual_seed(0)
    synchronize = torch.cuda.synchronize if predictor.device.type == "cuda" else (lambda: None)

    def run() -> float:
        start = clock()
        predictor.predict(x_obs, samples, generator)
        synchronize()
        return clock() - start

    return run


def time_predictions(
    predictor: Predictor,
    *,
    samples: int,
    runs: int = 10,
    warmup: int = 3,
    clock: Callable[[], float] = time.perf_counter,
) -> Timing:
    """Time `runs` predictions of `samples` futures of one observation, after `warmup` untimed ones."""
    run = _run_timer(predictor, samples, clock)
    for _ in range(warmup):
        run()
    return Timing(tuple(run() for _ in range(runs)))


def time_against_teacher(
    teacher: Predictor,
    student: Predictor,
    *,
    samples: int,
    runs: int = 10,
    warmup: int = 3,
    gate: Gate = OPEN,
    threads: int | None = None,
    rounds: int = TIMING_ROUNDS,
    clock: Callable[[], float] = time.perf_counter,
) -> PairedTiming:
    """Time_t and Time_s of eq. 13 in alternation, in one exclusive hold of the host's gate, on
    `threads` CPU threads (None: all cores, which no other worker of the host uses meanwhile):
    `runs` pairs, and `runs` more while their spread is above `NOISY_SPREAD`, `rounds` times at most."""
    with gate.timing(), torch_threads(threads or all_cores()):
        time_teacher, time_student = _run_timer(teacher, samples, clock), _run_timer(student, samples, clock)
        for _ in range(warmup):
            time_teacher(), time_student()
        pairs: list[tuple[float, float]] = []
        for round_ in range(1, rounds + 1):
            pairs += [(time_teacher(), time_student()) for _ in range(runs)]
            timing = PairedTiming(Timing(tuple(t for t, _ in pairs)), Timing(tuple(s for _, s in pairs)), round_)
            if not timing.noisy:
                break
    return timing


def time_calls(
    call: Callable[[], object],
    *,
    runs: int,
    warmup: int = 3,
    gate: Gate = OPEN,
    threads: int | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> Timing:
    """`runs` calls of `call` (a whole prediction, joints to joints) after `warmup` untimed ones, in
    one exclusive hold of the host's gate on `threads` CPU threads (None: all cores), as a deadline
    is met or missed on the host that will run it."""
    with gate.timing(), torch_threads(threads or all_cores()):
        for _ in range(warmup):
            call()
        seconds = []
        for _ in range(runs):
            start = clock()
            call()
            seconds.append(clock() - start)
    return Timing(tuple(seconds))

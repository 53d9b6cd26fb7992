"""What a trial records of a student: every term it is scored by (eq. 10-13) and how each was
obtained, and the study's value made of them. Light on purpose: reading a study (`status`, `best`)
needs these and no model."""

from dataclasses import asdict, dataclass
from typing import ClassVar

from swiftdiff.objectives import Weights, balance


@dataclass(frozen=True)
class TrialTerms:
    """Every quantity a student is scored by and how it was obtained; a trial records each as a
    user attribute of the same name. Times in seconds, accuracies in metres."""

    mse: float  # eq. 10
    ratio_err: float  # eq. 11
    ade_b: float  # Acc_s of eq. 12: best-of-K ADE on the validation windows
    teacher_ade_b: float  # Acc_t
    ratio_acc: float  # eq. 12
    inference_time: float  # Time_s of eq. 13: the median of the timed runs
    inference_time_mean: float  # the paper's statistic, recorded beside it
    teacher_inference_time: float  # Time_t, timed in alternation with Time_s
    teacher_inference_time_mean: float
    ratio_inf: float  # eq. 13 with the median of the paired ratios Time_s / Time_t
    ratio_inf_mean: float  # eq. 13 as the paper computes it, from the means
    timing_spread: float  # the paired ratios' IQR over their median
    timing_noisy: bool  # still above timing.NOISY_SPREAD after every round
    timing_ratios: tuple[float, ...]  # the paired ratios
    params: int
    epochs_run: int
    final_loss: float  # eq. 3 over the last epoch

    # What `best` and `status` show of a trial.
    SUMMARY: ClassVar[tuple[str, ...]] = (
        "mse", "ratio_err", "ratio_acc", "ratio_inf", "ade_b", "inference_time", "params", "epochs_run",
    )  # fmt: skip

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def objective(self, case: str, weights: Weights) -> tuple[float, ...]:
        """The study's values: eq. 10 (mse), eq. 14 (balance), (Ratio_err, Time_s in ms) (pareto),
        or Ratio_err (realtime, whose deadline is a constraint: swiftdiff/study/realtime.py)."""
        if case == "pareto":
            return self.ratio_err, self.inference_time * 1e3
        if case == "mse":
            return (self.mse,)
        if case == "realtime":
            return (self.ratio_err,)
        return (balance(self.ratio_err, self.ratio_acc, self.ratio_inf, weights),)

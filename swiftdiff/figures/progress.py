"""The Bayesian-optimisation progress of each study (the paper's Fig. 3): every completed trial's
objective by trial number with the best so far, or for a two-objective study the trials in the
objective plane with their Pareto front. What is drawn comes as `StudyProgress`, read from a study
by swiftdiff.study.reading.study_progress."""

from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from swiftdiff.records import Origin

STARTUP_COLOUR, PROPOSED_COLOUR, ENQUEUED_COLOUR, FRONT_COLOUR = "#9a9a9a", "#1f5fa8", "#2e8b57", "#c0392b"
COLOURS = {Origin.RANDOM_START: STARTUP_COLOUR, Origin.SAMPLER: PROPOSED_COLOUR, Origin.PRESET: ENQUEUED_COLOUR,
           Origin.ENQUEUED: ENQUEUED_COLOUR}  # fmt: skip


@dataclass(frozen=True)
class TrialOrigin:
    """Who chose a trial: its colour, and its legend entry ("random start", "GPSampler proposal",
    an enqueued trial's own label)."""

    origin: Origin
    label: str


@dataclass(frozen=True)
class StudyProgress:
    study: str
    case: str
    objectives: tuple[str, ...]
    numbers: np.ndarray  # (T,) completed trials, by number
    values: np.ndarray  # (T, n_objectives)
    origins: tuple[TrialOrigin, ...]  # (T,) who chose each trial
    front: np.ndarray  # (T,) True on the Pareto front (two objectives) or for the best trial (one)


def best_so_far(values: np.ndarray) -> np.ndarray:
    """The running minimum of a (T,) series."""
    return np.minimum.accumulate(values)


def _wide_range(values: np.ndarray) -> bool:
    return bool(np.all(values > 0) and values.max() / values.min() > 20)


def _draw_single(ax, progress: StudyProgress) -> None:
    values = progress.values[:, 0]
    for origin in dict.fromkeys(progress.origins):
        chosen = np.array([each == origin for each in progress.origins])
        ax.scatter(progress.numbers[chosen], values[chosen], s=18, color=COLOURS[origin.origin], label=origin.label)
    ax.step(progress.numbers, best_so_far(values), where="post", color=FRONT_COLOUR, label="best so far")
    ax.set_xlabel("trial")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # trial numbers, never 0.2 of one
    ax.set_ylabel(f"{progress.objectives[0]} (lower is better)")
    if _wide_range(values):
        ax.set_yscale("log")


def _draw_front(ax, progress: StudyProgress) -> None:
    x, y = progress.values[:, 0], progress.values[:, 1]
    ax.scatter(x[~progress.front], y[~progress.front], s=18, color=STARTUP_COLOUR, label="dominated")
    order = np.argsort(x[progress.front])
    ax.plot(x[progress.front][order], y[progress.front][order], "o-", ms=5, color=FRONT_COLOUR, label="Pareto front")
    for number, xi, yi in zip(progress.numbers[progress.front], x[progress.front], y[progress.front], strict=True):
        ax.annotate(str(number), (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xlabel(progress.objectives[0])
    ax.set_ylabel(progress.objectives[1])


def progress_figure(studies: list[StudyProgress]) -> Figure:
    """One panel a study, side by side."""
    figure = Figure(figsize=(4.6 * len(studies), 3.6), layout="constrained")
    for ax, progress in zip(figure.subplots(1, len(studies), squeeze=False)[0], studies, strict=True):
        (_draw_front if len(progress.objectives) > 1 else _draw_single)(ax, progress)
        ax.set_title(f"{progress.study} ({progress.case}, {len(progress.numbers)} trials)", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return figure

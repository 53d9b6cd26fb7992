"""What a study and each of its trials record, typed: the one place their keys are spelled.

A trial's record is a set of Optuna user attributes, one flat key a field, so that the dashboard
lists each term by its name; `TrialWriter` writes them as they become known (the question before
the trial runs, its timing, its terms, its checkpoint) and `read_trial` reads them back, the same
fields, into a `TrialRecord`. A study's record is one user attribute (`RECORD`) holding everything
a worker on any host needs: `StudyRecord`. Light on purpose: reading a study (`status`, `best`)
needs these and no model.
"""

import enum
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import ClassVar

from swiftdiff.objectives import Weights, balance

RECORD = "swiftdiff"  # the study user attribute holding its StudyRecord
RANDOM_STARTUP = "random (startup)"  # the proposed_by of a trial drawn before the GP or TPE takes over
SAMPLERS = ("GPSampler", "TPESampler", "RandomSampler")  # the product's GP, and the baselines it is measured against


class Origin(enum.Enum):
    """Who chose a trial's parameters."""

    PRESET = "preset"  # the preset's own student, enqueued first (`start_with_preset`)
    RANDOM_START = "random start"  # the GP's random start-up draws
    SAMPLER = "sampler"  # the study's sampler: the GP, or the TPE and random baselines
    ENQUEUED = "enqueued"  # another question put in the queue by hand (a benchmark's confirmations)


@dataclass(frozen=True)
class Gap:
    """Eq. 10 and 11 of a student's one-step outputs against the teacher's, on the validation pairs."""

    mse: float  # eq. 10
    ratio_err: float  # eq. 11


@dataclass(frozen=True)
class Accuracy:
    """Eq. 12 on the validation windows (metres)."""

    ade_b: float  # Acc_s: best-of-K ADE
    teacher_ade_b: float  # Acc_t
    ratio_acc: float  # eq. 12


@dataclass(frozen=True)
class StudentTiming:
    """Eq. 13 and its parts (seconds), as swiftdiff/timing.py's paired runs measure them."""

    inference_time: float  # Time_s: the median of the timed runs
    inference_time_mean: float  # the paper's statistic, recorded beside it
    teacher_inference_time: float  # Time_t, timed in alternation with Time_s
    teacher_inference_time_mean: float
    ratio_inf: float  # eq. 13 with the median of the paired ratios Time_s / Time_t
    ratio_inf_mean: float  # eq. 13 as the paper computes it, from the means
    timing_spread: float  # the paired ratios' IQR over their median
    timing_noisy: bool  # still above timing.NOISY_SPREAD after every round
    timing_ratios: tuple[float, ...]  # the paired ratios

    @classmethod
    def from_dict(cls, stored: Mapping[str, object]) -> "StudentTiming":
        """A timing as `as_dict` stored it (the latency table's JSON)."""
        return cls(**{name: stored[name] for name in _names(cls)} | {"timing_ratios": tuple(stored["timing_ratios"])})

    def as_dict(self) -> dict[str, object]:
        return {**asdict(self), "timing_ratios": list(self.timing_ratios)}


@dataclass(frozen=True)
class Latency:
    """The realtime case's measure of an architecture: the whole deployed prediction, in ms."""

    latency_ms: float  # at `latency_quantile` of the runs
    latency_p50_ms: float
    latency_quantile: float
    latency_runtime: str  # the runtime `predict` picks for that size: torch or onnx

    @classmethod
    def from_dict(cls, stored: Mapping[str, object]) -> "Latency":
        return cls(**{name: stored[name] for name in _names(cls)})

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class TrialTerms:
    """Every quantity a student is scored by and how it was obtained. Times in seconds,
    accuracies in metres."""

    mse: float  # eq. 10
    ratio_err: float  # eq. 11
    ade_b: float  # Acc_s of eq. 12: best-of-K ADE on the validation windows
    teacher_ade_b: float  # Acc_t
    ratio_acc: float  # eq. 12
    inference_time: float  # Time_s of eq. 13: the median of the timed runs
    inference_time_mean: float
    teacher_inference_time: float
    teacher_inference_time_mean: float
    ratio_inf: float
    ratio_inf_mean: float
    timing_spread: float
    timing_noisy: bool
    timing_ratios: tuple[float, ...]
    params: int
    epochs_run: int
    final_loss: float  # eq. 3 over the last epoch

    # What `best` and `status` show of a trial.
    SUMMARY: ClassVar[tuple[str, ...]] = (
        "mse", "ratio_err", "ratio_acc", "ratio_inf", "ade_b", "inference_time", "params", "epochs_run",
    )  # fmt: skip
    FRONT: ClassVar[tuple[str, ...]] = ("ade_b", "params")  # and beside a Pareto front's trials
    NOTED: ClassVar[tuple[str, ...]] = ("mse", "ratio_err", "ratio_acc", "ratio_inf", "ade_b", "inference_time")

    @classmethod
    def measured(
        cls, gap: Gap, accuracy: Accuracy, timing: StudentTiming, *, params: int, epochs_run: int, final_loss: float
    ) -> "TrialTerms":
        return cls(**asdict(gap), **asdict(accuracy), **asdict(timing), params=params, epochs_run=epochs_run,
                   final_loss=final_loss)  # fmt: skip

    @classmethod
    def from_dict(cls, stored: Mapping[str, object]) -> "TrialTerms":
        return cls(**{name: stored[name] for name in _names(cls)} | {"timing_ratios": tuple(stored["timing_ratios"])})

    def as_dict(self) -> dict[str, object]:
        return {**asdict(self), "timing_ratios": list(self.timing_ratios)}

    def summary(self) -> dict[str, object]:
        return {name: getattr(self, name) for name in self.SUMMARY}

    def objective(self, case: str, weights: Weights) -> tuple[float, ...]:
        """The study's values: eq. 10 (mse), eq. 14 (balance), (Ratio_err, Time_s in ms) (pareto),
        or Ratio_err (realtime, whose deadline is a constraint: swiftdiff/study/sampling.py)."""
        if case == "pareto":
            return self.ratio_err, self.inference_time * 1e3
        if case == "mse":
            return (self.mse,)
        if case == "realtime":
            return (self.ratio_err,)
        return (balance(self.ratio_err, self.ratio_acc, self.ratio_inf, weights),)


@dataclass(frozen=True)
class TrialRecord:
    """Everything swiftdiff records of a trial. Each field is a user attribute of its name, except
    `terms` and `latency`, whose fields are (flat, so the dashboard lists them)."""

    # The question, recorded before the trial runs and carried by its retries.
    origin: Origin = Origin.SAMPLER
    proposed_by: str | None = None  # who, in words: "GPSampler", "the tiny preset's own", RANDOM_STARTUP
    retry_of: int | None = None  # the trial whose run this one repeats
    # Where it runs, and its architecture's timing from the study's latency table.
    worker: str | None = None  # host:pid
    device: str | None = None
    latency_entry: str | None = None
    latency_timed_here: bool | None = None
    latency_drift: float | None = None  # a re-timing's Time_s / Time_t against the table's
    latency: Latency | None = None  # the realtime case
    latency_budget_ms: float | None = None
    feasible: bool | None = None  # within the realtime deadline
    # What it trained and how it ended.
    pruned_at_epoch: int | None = None
    terms: TrialTerms | None = None
    seconds: dict[str, float] | None = None  # wall clock of each phase
    artifact_id: str | None = None  # its student checkpoint
    objective: tuple[float, ...] | None = None  # its values before softening
    softened: str | None = None  # why the search was told a squashed value
    versus_preset: float | None = None  # its value minus the preset's own student's
    # Why it has no usable student, where it has none.
    surplus: str | None = None
    untrained: str | None = None
    diverged: str | None = None
    failure: str | None = None

    @property
    def host(self) -> str | None:
        return self.worker.rpartition(":")[0] if self.worker else None

    @property
    def trained(self) -> bool:
        """Whether a completed trial trained a student the study can hand back."""
        return self.diverged is None and self.untrained is None

    @property
    def is_preset(self) -> bool:
        return self.origin is Origin.PRESET

    def shown(self) -> dict[str, object]:
        """What `best` and `status` show of a trial beside its parameters."""
        shown = self.terms.summary() if self.terms else {}
        if self.device is not None:
            shown["device"] = self.device
        if self.latency is not None:
            shown |= {"latency_ms": self.latency.latency_ms, "latency_budget_ms": self.latency_budget_ms,
                      "feasible": self.feasible}  # fmt: skip
        return shown


# What `best` prints beside each parameter and term: its unit and meaning.
MEANINGS = {
    "lr": "stage-2 learning rate (AdamW, peak of the warm-up and cosine)",
    "num_layers": "the student's MLP blocks",
    "latent_dim": "their width",
    "mse": "eq. 10: the mean squared distance of the student's one-step output from the teacher's (validation)",
    "ratio_err": "eq. 11: the mean of that distance over the size of the teacher's output",
    "ratio_acc": "eq. 12: the student's validation ADE-B over the teacher's, minus 1",
    "ratio_inf": "eq. 13: the student's time over the teacher's, minus 1 (median of paired runs)",
    "ade_b": "m, validation ADE-B: the best of K futures' mean distance to the true one",
    "inference_time": "s, Time_s: the student predicting K futures of one observation (median)",
    "params": "the student's parameters",
    "epochs_run": "stage-2 epochs trained",
    "device": "where it trained and was timed",
    "latency_ms": "ms, the whole prediction at the realtime quantile",
    "latency_budget_ms": "ms, the realtime deadline",
    "feasible": "within the deadline",
}


_NESTED = {"terms": TrialTerms, "latency": Latency}


def _names(cls: type) -> tuple[str, ...]:
    return tuple(each.name for each in fields(cls))


def read_trial(trial: object) -> TrialRecord:
    """A trial's record from its user attributes (an Optuna FrozenTrial or Trial)."""
    attrs = trial.user_attrs
    given = {name: attrs[name] for name in _names(TrialRecord) if name in attrs and name not in _NESTED}
    for name, nested in _NESTED.items():
        if all(key in attrs for key in _names(nested)):
            given[name] = nested.from_dict(attrs)
    if "objective" in given:
        given["objective"] = tuple(given["objective"])
    given["origin"] = _origin(attrs)
    return TrialRecord(**given)


def _origin(attrs: Mapping[str, object]) -> Origin:
    if "origin" in attrs:
        return Origin(attrs["origin"])
    proposed_by = attrs.get("proposed_by")  # a trial written before origins were
    if attrs.get("preset_trial"):
        return Origin.PRESET
    if proposed_by == RANDOM_STARTUP:
        return Origin.RANDOM_START
    return Origin.SAMPLER if proposed_by is None or proposed_by in SAMPLERS else Origin.ENQUEUED


def attributes(**given: object) -> dict[str, object]:
    """The user attributes of the given TrialRecord fields (an unknown name is a programming error)."""
    out: dict[str, object] = {}
    for name, value in given.items():
        if name not in _names(TrialRecord):
            raise TypeError(f"a trial records no field '{name}'")
        if isinstance(value, (TrialTerms, Latency)):
            out |= value.as_dict()
        elif isinstance(value, Origin):
            out[name] = value.value
        else:
            out[name] = list(value) if isinstance(value, tuple) else value
    return out


def question(origin: Origin, proposed_by: str | None, retry_of: int | None = None) -> dict[str, object]:
    """The user attributes of a trial put in the queue: who asked, and which trial it repeats."""
    given = {"origin": origin, "proposed_by": proposed_by, "retry_of": retry_of}
    return attributes(**{name: value for name, value in given.items() if value is not None})


def carried_question(trial: object) -> dict[str, object]:
    """The user attributes of `trial` that a run of its parameters again carries: its question,
    not what the first run recorded (its terms, its checkpoint)."""
    record = read_trial(trial)
    return question(record.origin, record.proposed_by, record.retry_of)


class TrialWriter:
    """Writes a trial's record field by field, as each becomes known, through the storage session
    (swiftdiff/study/storage.py: its `set_user_attr` turns a database error into one line)."""

    def __init__(self, session: object, trial: object) -> None:
        self._session, self._trial = session, trial

    def __call__(self, **given: object) -> None:
        for key, value in attributes(**given).items():
            self._session.set_user_attr(self._trial, key, value)


@dataclass(frozen=True)
class Retiming:
    """A latency table entry's architecture timed again by a later trial of it."""

    trial: int
    at: str  # UTC, ISO 8601
    ratio_inf: float
    drift: float  # its Time_s / Time_t against the entry's, relative to the entry's
    latency_ms: float | None = None  # the realtime case


@dataclass(frozen=True)
class LatencyEntry:
    """One architecture's timing on one host and device: a study user attribute of its own
    (swiftdiff/study/latency.py), used by every trial of it there."""

    host: str
    device: str
    num_layers: int
    latent_dim: int
    timed_by: int  # the trial that timed it
    timed_at: str  # UTC, ISO 8601
    uses: int  # trials that took it
    timing: StudentTiming
    latency: Latency | None  # the realtime case
    retimed: tuple[Retiming, ...] = ()

    @classmethod
    def from_dict(cls, stored: Mapping[str, object]) -> "LatencyEntry":
        latency = stored.get("latency")
        return cls(**{
            **{name: stored[name] for name in _names(cls) if name in stored},
            "timing": StudentTiming.from_dict(stored["timing"]),
            "latency": Latency.from_dict(latency) if latency else None,
            "retimed": tuple(Retiming(**again) for again in stored.get("retimed", ())),
        })  # fmt: skip

    def as_dict(self) -> dict[str, object]:
        return {**asdict(self), "timing": self.timing.as_dict(), "retimed": [asdict(again) for again in self.retimed]}


@dataclass(frozen=True)
class StudyRecord:
    """Everything a worker needs of a study besides its name and the storage URL."""

    case: str  # mse, balance, pareto or realtime
    spec: dict  # the spec, as StudySpec.to_dict wrote it
    teacher_key: str
    version: str = ""  # of swiftdiff that created it
    created: str = ""  # UTC, ISO 8601
    sampler: dict = field(default_factory=dict)  # its name and settings
    data_fingerprint: str = ""  # "": recorded before studies checked each host's data
    validation: dict = field(default_factory=dict)  # the split, Acc_t and holding the last pose's ADE on it
    artifacts: str | None = None  # the object store every host's workers and readers use

    @classmethod
    def read(cls, user_attrs: Mapping[str, object]) -> "StudyRecord | None":
        """The study's record, or None for a study swiftdiff did not create (the fields with a
        default were added later: an older study's record lacks them)."""
        stored = user_attrs.get(RECORD)
        if not isinstance(stored, dict) or not all(name in stored for name in ("case", "spec", "teacher_key")):
            return None
        return cls(**{name: stored[name] for name in _names(cls) if name in stored})

    def as_attribute(self) -> dict[str, object]:
        stored = asdict(self)
        if self.artifacts is None:
            del stored["artifacts"]
        return stored

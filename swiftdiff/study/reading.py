"""Reading a study: counts, the best trial (or for a two-objective study the Pareto front) with its
terms, running trials, and exporting a trial's student checkpoint from the artifact store."""

import datetime
import statistics
from dataclasses import dataclass, replace
from pathlib import Path

import optuna
from optuna.trial import FrozenTrial, TrialState

from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import written_whole
from swiftdiff.records import TrialRecord, read_trial
from swiftdiff.study.artifacts import ArtifactStore, one_line, store_errors
from swiftdiff.study.latency import LatencyRow, latency_rows, read_table


@dataclass(frozen=True)
class RunningTrial:
    number: int
    worker: str
    device: str
    age_s: int | None
    params: dict


@dataclass(frozen=True)
class FrontTrial:
    number: int
    values: dict[str, float]
    params: dict


@dataclass(frozen=True)
class BestSoFar:
    number: int
    value: float
    params: dict


@dataclass(frozen=True)
class StudyStatus:
    """Where a study stands (`status`, and `launch`'s summary): its trials by state, those running,
    its latency table, and its best trial so far (one objective) or its Pareto front (two)."""

    study: str
    budget: int
    finished: int
    counts: dict[str, int]  # trials by state name
    diverged: int
    timing_noisy: list[int]  # the trials whose timing stayed noisy
    running: list[RunningTrial]
    latency_table: list[LatencyRow]
    front: list[FrontTrial] | None = None  # two objectives
    best: BestSoFar | None = None  # one objective
    versus_preset: "VersusPreset | PresetCut | None" = None
    no_feasible: str | None = None  # a realtime study none of whose students met the deadline


def status(study: optuna.Study, budget: int) -> StudyStatus:
    trials = study.get_trials(deepcopy=False)
    counts = {state.name: sum(t.state == state for t in trials) for state in TrialState}
    now = datetime.datetime.now()
    records = [read_trial(t) for t in trials]
    running = [
        RunningTrial(number=t.number, worker=record.worker or "?", device=record.device or "?",
                     age_s=round((now - t.datetime_start).total_seconds()) if t.datetime_start else None,
                     params=t.params)
        for t, record in zip(trials, records, strict=True) if t.state == TrialState.RUNNING
    ]  # fmt: skip
    diverged = sum(record.diverged is not None for record in records)
    where = StudyStatus(
        study=study.study_name, budget=budget, finished=counts["COMPLETE"] + counts["PRUNED"], counts=counts,
        diverged=diverged, timing_noisy=[t.number for t, record in zip(trials, records, strict=True) if noisy(record)],
        running=running, latency_table=latency_rows(read_table(study)),
    )  # fmt: skip
    if is_multi_objective(study):
        front = pareto_front(study) if counts["COMPLETE"] else []
        return replace(where, front=[FrontTrial(t.number, objective_values(study, t), t.params) for t in front])
    best, none = None, None
    try:
        best = best_trial(study) if counts["COMPLETE"] > diverged else None
    except NoFeasibleStudent as error:
        none = str(error)
    if best is None:
        return replace(where, no_feasible=none)
    return replace(where, best=BestSoFar(best.number, best.value, best.params), versus_preset=versus_preset(study))


def failure_reason(trial: FrozenTrial) -> str | None:
    """Why a trial trained no usable student: its training diverged (the trial completed, with the
    worst value), or it failed (out of memory, a checkpoint not stored); None for the others."""
    record = read_trial(trial)
    if record.diverged is not None:
        return record.diverged
    return record.failure if trial.state == TrialState.FAIL else None


def noisy(record: TrialRecord) -> bool:
    return record.terms is not None and record.terms.timing_noisy


def timing_note(trial: FrozenTrial) -> str | None:
    """What a reader of a trial must know when its timing stayed noisy after every round."""
    record = read_trial(trial)
    if not noisy(record):
        return None
    pairs, spread = len(record.terms.timing_ratios), record.terms.timing_spread
    return (f"trial {trial.number}'s timing stayed noisy (its {pairs} paired ratios spread {spread:.2f}): "
            "its Ratio_inf is a median of runs that disagreed; time it again on a quiet host")  # fmt: skip


def run_summary(study: optuna.Study, budget: int) -> list[str]:
    """What `launch` says when its workers are done: the trials by state, the best trial and its
    terms (or the Pareto front's size), and the commands that look further."""
    report = status(study, budget)
    counts = report.counts
    diverged = f" ({report.diverged} of them diverged)" if report.diverged else ""
    lines = [f"study {study.study_name}: {counts['COMPLETE']} complete{diverged}, {counts['FAIL']} failed, "
             f"{counts['PRUNED']} pruned of a budget of {budget}"]  # fmt: skip
    failures = [reason for t in study.get_trials(deepcopy=False) if (reason := failure_reason(t))]
    if failures:
        lines.append(f"  the last failure: {failures[-1]}")
    if report.timing_noisy:
        lines.append(f"  timing stayed noisy in trial(s) {', '.join(map(str, report.timing_noisy))}")
    if report.no_feasible:
        lines.append(f"  {report.no_feasible}")
    if report.best:
        best = report.best
        record = read_trial(best_trial(study))
        named = {}
        if record.terms is not None:
            named |= {"Ratio_err": record.terms.ratio_err, "Ratio_acc": record.terms.ratio_acc,
                      "Ratio_inf": record.terms.ratio_inf}  # fmt: skip
        if record.latency is not None:
            named["latency (ms)"] = record.latency.latency_ms
        shown = ", ".join(f"{name} {value:.4g}" for name, value in named.items())
        lines.append(f"best: trial {best.number}, value {best.value:.6g}, {best.params}" +
                     (f" ({shown})" if shown else ""))  # fmt: skip
        if report.versus_preset:
            lines.append(f"  {versus_preset_line(report.versus_preset)}")
    elif report.front:
        lines.append(f"Pareto front: {len(report.front)} trial(s)")
    if report.best or report.front:
        name = study.study_name
        lines += [
            "next:",
            f"  swiftdiff-study best --study {name}                   the best trial's parameters and terms",
            f"  swiftdiff-study export --study {name} --out best.pt   its checkpoint, for predict or ONNX",
            f"  swiftdiff-study report --study {name}                 the test table and figures",
            "  swiftdiff-study dashboard                              every trial in the browser",
        ]  # fmt: skip
    return lines


@dataclass(frozen=True)
class Side:
    """One side of `versus_preset`: a trial's value and terms, and the spread of the values of every
    trained trial of its parameters where the study has more than one (the seed's share of a gap)."""

    number: int
    params: dict
    value: float
    ade_b_m: float | None  # validation ADE-B
    time_s_ms: float | None  # Time_s from the latency table
    latency_ms: float | None  # the realtime case
    trained: int  # trials of these parameters that trained a student
    value_sd: float | None

    @classmethod
    def of(cls, trial: FrozenTrial, complete: list[FrozenTrial]) -> "Side":
        same = [t.value for t in complete if t.params == trial.params and read_trial(t).diverged is None]
        record = read_trial(trial)
        terms, latency = record.terms, record.latency
        return cls(
            number=trial.number, params=trial.params, value=trial.value, ade_b_m=terms.ade_b if terms else None,
            time_s_ms=1e3 * terms.inference_time if terms else None,
            latency_ms=latency.latency_ms if latency else None, trained=len(same),
            value_sd=statistics.stdev(same) if len(same) > 1 else None,
        )  # fmt: skip


@dataclass(frozen=True)
class VersusPreset:
    """The best trial beside the preset's own student, on the same terms (lower is better)."""

    metric: str
    best: Side
    preset: Side
    gain: float  # how much lower the best's value is
    preset_is_best: bool


@dataclass(frozen=True)
class PresetCut:
    """The preset's own student pruned: its value at the epoch it was cut at beside the best trial's
    there and at the end (lower is better)."""

    metric: str
    preset_number: int
    epoch: int
    preset_value: float
    best_number: int
    best_at_epoch: float | None  # None: the best trial reported no value at that epoch
    best_value: float


def versus_preset(study: optuna.Study) -> VersusPreset | PresetCut | None:
    """The best trial beside the preset's own student (the trial `start_with_preset` enqueued) on the
    same terms: the value, the validation ADE-B, Time_s from the latency table and, in the realtime
    case, the latency; where a pruner cut the preset's student, the two at the epoch it was cut.
    None where the study has no preset's student with a value (or it diverged), or no single best."""
    if is_multi_objective(study) or not has_completed(study):
        return None
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    preset = [t for t in complete if (record := read_trial(t)).is_preset and record.trained]
    best = best_trial(study)
    metric = (study.metric_names or ["value"])[0]
    if not preset:
        cut = [t for t in study.get_trials(deepcopy=False, states=(TrialState.PRUNED,))
               if read_trial(t).is_preset and t.intermediate_values]  # fmt: skip
        if not cut:
            return None
        first = min(cut, key=lambda t: t.number)
        epoch = max(first.intermediate_values)
        return PresetCut(metric=metric, preset_number=first.number, epoch=epoch,
                         preset_value=first.intermediate_values[epoch], best_number=best.number,
                         best_at_epoch=best.intermediate_values.get(epoch), best_value=best.value)  # fmt: skip
    reference = min(preset, key=lambda t: t.number)
    return VersusPreset(
        metric=metric, best=Side.of(best, complete), preset=Side.of(reference, complete),
        gain=reference.value - best.value, preset_is_best=best.number == reference.number,
    )  # fmt: skip


def versus_preset_line(comparison: VersusPreset | PresetCut) -> str:
    """What the search earned, in one line (lower values are better in every case)."""
    if isinstance(comparison, PresetCut):
        there = (f"the best (trial {comparison.best_number}) had {comparison.best_at_epoch:.4g} there"
                 if comparison.best_at_epoch is not None else f"the best (trial {comparison.best_number}) reported "
                 "no value there")  # fmt: skip
        return (f"the preset's own student (trial {comparison.preset_number}) was pruned at epoch {comparison.epoch} "
                f"with {comparison.metric} {comparison.preset_value:.4g}; {there} and finished at "
                f"{comparison.best_value:.4g} (a lead at epoch {comparison.epoch}: the preset's student was not "
                "trained to the end)")  # fmt: skip
    best, preset, metric = comparison.best, comparison.preset, comparison.metric
    if comparison.preset_is_best:
        return (f"the preset's own student (trial {preset.number}) is the best: the search found nothing better "
                f"({metric} {preset.value:.4g})")  # fmt: skip
    parts = [f"{metric} {best.value:.4g} against {preset.value:.4g}"]
    if best.ade_b_m is not None and preset.ade_b_m is not None:
        parts.append(f"validation ADE-B {best.ade_b_m:.4f} m against {preset.ade_b_m:.4f} m")
    if best.time_s_ms is not None and preset.time_s_ms is not None:
        parts.append(f"Time_s {best.time_s_ms:.3g} ms against {preset.time_s_ms:.3g} ms")
    if best.latency_ms is not None and preset.latency_ms is not None:
        parts.append(f"latency {best.latency_ms:.3g} ms against {preset.latency_ms:.3g} ms")
    spreads = [f"sd {side.value_sd:.3g} over {side.trained} trainings of trial {side.number}'s parameters"
               for side in (best, preset) if side.value_sd is not None]  # fmt: skip
    seeds = f"; seed spread: {', '.join(spreads)}" if spreads else "; the seed's spread is not measured in this study"
    return (f"the search gained {comparison.gain:.4g} over the preset's own student (trial {preset.number}): "
            f"{', '.join(parts)}{seeds}")


def is_multi_objective(study: optuna.Study) -> bool:
    return len(study.directions) > 1


def objective_values(study: optuna.Study, trial: FrozenTrial) -> dict[str, float]:
    names = study.metric_names or [f"objective {i}" for i in range(len(study.directions))]
    return dict(zip(names, trial.values, strict=True))


def format_values(values: dict[str, float]) -> str:
    return ", ".join(f"{name} {value:.6g}" for name, value in values.items())


def reported_trials(study: optuna.Study) -> list[FrozenTrial]:
    """The trials a report shows: the best one, or every trial of the Pareto front."""
    return pareto_front(study) if is_multi_objective(study) else [best_trial(study)]


def has_completed(study: optuna.Study) -> bool:
    return bool(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))


def _completed(study: optuna.Study) -> list[FrozenTrial]:
    completed = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not completed:
        raise SwiftDiffError(f"study '{study.study_name}' has no completed trial yet")
    return completed


class NoFeasibleStudent(SwiftDiffError):
    """A realtime study none of whose students met the deadline."""


def best_trial(study: optuna.Study) -> FrozenTrial:
    """The completed trial of the lowest value that trained a student; in a realtime study, of
    those that met the deadline."""
    if is_multi_objective(study):
        front = ", ".join(str(t.number) for t in pareto_front(study))
        raise SwiftDiffError(
            f"study '{study.study_name}' has two objectives and no single best; choose a trial of its Pareto front "
            f"with --trial N (front: {front})"
        )
    trained = [t for t in _completed(study) if read_trial(t).diverged is None]
    if not trained:
        raise SwiftDiffError(f"every completed trial of study '{study.study_name}' diverged; lower search_space.lr")
    timed = [(t, record) for t in trained if (record := read_trial(t)).feasible is not None]
    if timed:
        trained = [t for t, record in timed if record.feasible]
        if not trained:
            fastest, record = min(timed, key=lambda pair: pair[1].latency.latency_ms)
            raise NoFeasibleStudent(
                f"no student met {record.latency_budget_ms:g} ms: the fastest, trial {fastest.number} "
                f"({fastest.params['num_layers']} x {fastest.params['latent_dim']}), took "
                f"{record.latency.latency_ms:.3g} ms at quantile {record.latency.latency_quantile:g}; raise "
                "realtime.budget_ms or search smaller students"
            )
    return min(trained, key=lambda t: t.value)


def pareto_front(study: optuna.Study) -> list[FrozenTrial]:
    """The completed trials no other completed trial beats on every objective, by the first objective."""
    _completed(study)
    return sorted(study.best_trials, key=lambda t: (t.values, t.number))


@dataclass(frozen=True)
class TrialSummary:
    """What `best` shows of a trial (and, for each trial of a Pareto front, `best` of a pareto study)."""

    number: int
    value: float | None  # one objective
    values: dict[str, float]
    params: dict
    proposed_by: str | None
    terms: dict[str, object]  # TrialRecord.shown: its terms by name
    timing_note: str | None
    artifact_id: str | None
    versus_preset: "VersusPreset | PresetCut | None"


def trial_summary(study: optuna.Study, trial: FrozenTrial) -> TrialSummary:
    single = not is_multi_objective(study)
    record = read_trial(trial)
    return TrialSummary(
        number=trial.number, value=trial.value if single else None, values=objective_values(study, trial),
        params=trial.params, proposed_by=record.proposed_by, terms=record.shown(), timing_note=timing_note(trial),
        artifact_id=record.artifact_id, versus_preset=versus_preset(study) if single else None,
    )  # fmt: skip


def chosen_trial(study: optuna.Study, number: int | None) -> FrozenTrial:
    if number is None:
        return best_trial(study)
    trials = study.get_trials(deepcopy=False)
    if not 0 <= number < len(trials) or trials[number].state != TrialState.COMPLETE:
        raise SwiftDiffError(f"study '{study.study_name}' has no completed trial {number}")
    trial = trials[number]
    diverged = read_trial(trial).diverged
    if diverged is not None:
        raise SwiftDiffError(f"trial {number} of '{study.study_name}' has no student: {diverged}")
    return trial


def export_trial(study: optuna.Study, trial: FrozenTrial, store: ArtifactStore, out: Path) -> Path:
    """Write the trial's student checkpoint from `store` to `out` (checked to load before it is put
    in place)."""
    from swiftdiff.checkpoint import load_checkpoint  # torch: only where a model is read

    artifact_id = read_trial(trial).artifact_id
    if not artifact_id:
        raise SwiftDiffError(f"trial {trial.number} of '{study.study_name}' has no stored checkpoint")
    with written_whole(out) as partial:
        try:
            optuna.artifacts.download_artifact(artifact_store=store, file_path=str(partial), artifact_id=artifact_id)
        except store_errors() as error:
            raise SwiftDiffError(
                f"cannot read trial {trial.number}'s checkpoint from {store.url}: {one_line(error)}"
            ) from None
        load_checkpoint(partial)
    return out


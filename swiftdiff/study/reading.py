"""Reading a study: counts, the best trial (or for a two-objective study the Pareto front) with its
terms, running trials, and exporting a trial's student checkpoint from the artifact store."""

import datetime
import math
import statistics
from pathlib import Path

import optuna
from optuna.trial import FrozenTrial, TrialState

from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import written_whole
from swiftdiff.study.artifacts import ArtifactStore, one_line, store_errors
from swiftdiff.study.latency import latency_rows, read_table
from swiftdiff.terms import TrialTerms

TERMS = (*TrialTerms.SUMMARY, "device", "latency_ms", "latency_budget_ms", "feasible")  # the last three: realtime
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


def status(study: optuna.Study, budget: int) -> dict:
    trials = study.get_trials(deepcopy=False)
    counts = {state.name: sum(t.state == state for t in trials) for state in TrialState}
    now = datetime.datetime.now()
    running = [
        {"number": t.number, "worker": t.user_attrs.get("worker", "?"), "device": t.user_attrs.get("device", "?"),
         "age_s": round((now - t.datetime_start).total_seconds()) if t.datetime_start else None, "params": t.params}
        for t in trials if t.state == TrialState.RUNNING
    ]  # fmt: skip
    out = {
        "study": study.study_name,
        "budget": budget,
        "finished": counts["COMPLETE"] + counts["PRUNED"],
        "counts": counts,
        "diverged": sum("diverged" in t.user_attrs for t in trials),
        "timing_noisy": [t.number for t in trials if t.user_attrs.get("timing_noisy")],
        "running": running,
        "latency_table": latency_rows(read_table(study)),
    }
    if is_multi_objective(study):
        front = pareto_front(study) if counts["COMPLETE"] else []
        out["front"] = [{"number": t.number, "values": objective_values(study, t), "params": t.params} for t in front]
    else:
        trained = counts["COMPLETE"] > sum("diverged" in t.user_attrs for t in trials)
        try:
            best = best_trial(study) if trained else None
        except NoFeasibleStudent as none:
            best, out["no_feasible"] = None, str(none)
        out["best"] = None if best is None else {"number": best.number, "value": best.value, "params": best.params}
        out["versus_preset"] = versus_preset(study) if best is not None else None
    return out


def failure_reason(trial: FrozenTrial) -> str | None:
    """Why a trial trained no usable student: its training diverged (the trial completed, with the
    worst value), or it failed (out of memory, a checkpoint not stored); None for the others."""
    if "diverged" in trial.user_attrs:
        return trial.user_attrs["diverged"]
    return trial.user_attrs.get("failure") if trial.state == TrialState.FAIL else None


def timing_note(trial: FrozenTrial) -> str | None:
    """What a reader of a trial must know when its timing stayed noisy after every round."""
    if not trial.user_attrs.get("timing_noisy"):
        return None
    pairs, spread = len(trial.user_attrs.get("timing_ratios", ())), trial.user_attrs.get("timing_spread", math.nan)
    return (f"trial {trial.number}'s timing stayed noisy (its {pairs} paired ratios spread {spread:.2f}): "
            "its Ratio_inf is a median of runs that disagreed; time it again on a quiet host")  # fmt: skip


def run_summary(study: optuna.Study, budget: int) -> list[str]:
    """What `launch` says when its workers are done: the trials by state, the best trial and its
    terms (or the Pareto front's size), and the commands that look further."""
    report = status(study, budget)
    counts = report["counts"]
    diverged = f" ({report['diverged']} of them diverged)" if report["diverged"] else ""
    lines = [f"study {study.study_name}: {counts['COMPLETE']} complete{diverged}, {counts['FAIL']} failed, "
             f"{counts['PRUNED']} pruned of a budget of {budget}"]  # fmt: skip
    failures = [reason for t in study.get_trials(deepcopy=False) if (reason := failure_reason(t))]
    if failures:
        lines.append(f"  the last failure: {failures[-1]}")
    if report["timing_noisy"]:
        lines.append(f"  timing stayed noisy in trial(s) {', '.join(map(str, report['timing_noisy']))}")
    if report.get("no_feasible"):
        lines.append(f"  {report['no_feasible']}")
    if report.get("best"):
        best = report["best"]
        terms = trial_summary(study, best_trial(study))["terms"]
        named = ("ratio_err", "ratio_acc", "ratio_inf", "latency_ms")
        shown = ", ".join(f"{name} {terms[name]:.4g}" for name in named if name in terms)
        lines.append(f"best: trial {best['number']}, value {best['value']:.6g}, {best['params']}" +
                     (f" ({shown})" if shown else ""))  # fmt: skip
        if report.get("versus_preset"):
            lines.append(f"  {versus_preset_line(report['versus_preset'])}")
    elif report.get("front"):
        lines.append(f"Pareto front: {len(report['front'])} trial(s)")
    if report.get("best") or report.get("front"):
        name = study.study_name
        lines += [
            "next:",
            f"  swiftdiff-study best --study {name}                   the best trial's parameters and terms",
            f"  swiftdiff-study export --study {name} --out best.pt   its checkpoint, for predict or ONNX",
            f"  swiftdiff-study report --study {name}                 the test table and figures",
            "  swiftdiff-study dashboard                              every trial in the browser",
        ]  # fmt: skip
    return lines


def _side(trial: FrozenTrial, complete: list[FrozenTrial]) -> dict:
    """One side of `versus_preset`: the trial's terms, and the spread of the values of every trained
    trial of its parameters where the study has more than one (the seed's share of the gap)."""
    same = [t.value for t in complete if t.params == trial.params and "diverged" not in t.user_attrs]
    attrs = trial.user_attrs
    return {
        "number": trial.number, "params": trial.params, "value": trial.value, "ade_b_m": attrs.get("ade_b"),
        "time_s_ms": 1e3 * attrs["inference_time"] if "inference_time" in attrs else None,
        "latency_ms": attrs.get("latency_ms"), "trained": len(same),
        "value_sd": statistics.stdev(same) if len(same) > 1 else None,
    }  # fmt: skip


def versus_preset(study: optuna.Study) -> dict | None:
    """The best trial beside the preset's own student (the trial `start_with_preset` enqueued) on the
    same terms: the value, the validation ADE-B, Time_s from the latency table and, in the realtime
    case, the latency; `gain` is how much lower the best's value is. None where the study trained no
    preset's student to the end (or it diverged), or has no single best."""
    if is_multi_objective(study):
        return None
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    preset = [t for t in complete if t.user_attrs.get("preset_trial") and "diverged" not in t.user_attrs
              and "untrained" not in t.user_attrs]  # fmt: skip
    if not preset:
        return None
    best = best_trial(study)
    reference = min(preset, key=lambda t: t.number)
    return {"metric": (study.metric_names or ["value"])[0], "best": _side(best, complete),
            "preset": _side(reference, complete), "gain": reference.value - best.value,
            "preset_is_best": best.number == reference.number}  # fmt: skip


def versus_preset_line(comparison: dict) -> str:
    """What the search earned, in one line (lower values are better in every case)."""
    best, preset, metric = comparison["best"], comparison["preset"], comparison["metric"]
    if comparison["preset_is_best"]:
        return (f"the preset's own student (trial {preset['number']}) is the best: the search found nothing better "
                f"({metric} {preset['value']:.4g})")  # fmt: skip
    parts = [f"{metric} {best['value']:.4g} against {preset['value']:.4g}"]
    if best["ade_b_m"] is not None and preset["ade_b_m"] is not None:
        parts.append(f"validation ADE-B {best['ade_b_m']:.4f} m against {preset['ade_b_m']:.4f} m")
    if best["time_s_ms"] is not None and preset["time_s_ms"] is not None:
        parts.append(f"Time_s {best['time_s_ms']:.3g} ms against {preset['time_s_ms']:.3g} ms")
    if best["latency_ms"] is not None and preset["latency_ms"] is not None:
        parts.append(f"latency {best['latency_ms']:.3g} ms against {preset['latency_ms']:.3g} ms")
    spreads = [f"sd {side['value_sd']:.3g} over {side['trained']} trainings of trial {side['number']}'s parameters"
               for side in (best, preset) if side["value_sd"] is not None]  # fmt: skip
    seeds = f"; seed spread: {', '.join(spreads)}" if spreads else "; the seed's spread is not measured in this study"
    return (f"the search gained {comparison['gain']:.4g} over the preset's own student (trial {preset['number']}): "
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
    trained = [t for t in _completed(study) if "diverged" not in t.user_attrs]
    if not trained:
        raise SwiftDiffError(f"every completed trial of study '{study.study_name}' diverged; lower search_space.lr")
    timed = [t for t in trained if "feasible" in t.user_attrs]
    if timed:
        trained = [t for t in timed if t.user_attrs["feasible"]]
        if not trained:
            fastest = min(timed, key=lambda t: t.user_attrs["latency_ms"])
            budget, quantile = fastest.user_attrs["latency_budget_ms"], fastest.user_attrs["latency_quantile"]
            raise NoFeasibleStudent(
                f"no student met {budget:g} ms: the fastest, trial {fastest.number} ({fastest.params['num_layers']} x "
                f"{fastest.params['latent_dim']}), took {fastest.user_attrs['latency_ms']:.3g} ms at quantile "
                f"{quantile:g}; raise realtime.budget_ms or search smaller students"
            )
    return min(trained, key=lambda t: t.value)


def pareto_front(study: optuna.Study) -> list[FrozenTrial]:
    """The completed trials no other completed trial beats on every objective, by the first objective."""
    _completed(study)
    return sorted(study.best_trials, key=lambda t: (t.values, t.number))


def trial_summary(study: optuna.Study, trial: FrozenTrial) -> dict:
    single = {} if is_multi_objective(study) else {"value": trial.value}
    return {
        "number": trial.number,
        **single,
        "values": objective_values(study, trial),
        "params": trial.params,
        "proposed_by": trial.user_attrs.get("proposed_by"),
        "terms": {name: trial.user_attrs[name] for name in TERMS if name in trial.user_attrs},
        "timing_note": timing_note(trial),
        "artifact_id": trial.user_attrs.get("artifact_id"),
        "versus_preset": versus_preset(study) if not is_multi_objective(study) else None,
    }


def chosen_trial(study: optuna.Study, number: int | None) -> FrozenTrial:
    if number is None:
        return best_trial(study)
    trials = study.get_trials(deepcopy=False)
    if not 0 <= number < len(trials) or trials[number].state != TrialState.COMPLETE:
        raise SwiftDiffError(f"study '{study.study_name}' has no completed trial {number}")
    trial = trials[number]
    if "diverged" in trial.user_attrs:
        raise SwiftDiffError(f"trial {number} of '{study.study_name}' has no student: {trial.user_attrs['diverged']}")
    return trial


def export_trial(study: optuna.Study, trial: FrozenTrial, store: ArtifactStore, out: Path) -> Path:
    """Write the trial's student checkpoint from `store` to `out` (checked to load before it is put
    in place)."""
    from swiftdiff.checkpoint import load_checkpoint  # torch: only where a model is read

    artifact_id = trial.user_attrs.get("artifact_id")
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


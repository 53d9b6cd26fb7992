"""Reading a study: counts, the best trial with its terms, running trials, and exporting a trial's
student checkpoint from the artifact store."""

import datetime
import shutil
from pathlib import Path

import optuna
from optuna.trial import FrozenTrial, TrialState

from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.errors import SwiftDiffError
from swiftdiff.study.worker import artifact_store

TERMS = ("mse", "ratio_err", "ratio_acc", "ratio_inf", "ade_b", "inference_time", "params", "epochs_run", "device")


def status(study: optuna.Study, budget: int) -> dict:
    trials = study.get_trials(deepcopy=False)
    counts = {state.name: sum(t.state == state for t in trials) for state in TrialState}
    now = datetime.datetime.now()
    running = [
        {"number": t.number, "worker": t.user_attrs.get("worker", "?"), "device": t.user_attrs.get("device", "?"),
         "age_s": round((now - t.datetime_start).total_seconds()) if t.datetime_start else None, "params": t.params}
        for t in trials if t.state == TrialState.RUNNING
    ]  # fmt: skip
    completed = [t for t in trials if t.state == TrialState.COMPLETE]
    best = min(completed, key=lambda t: t.value) if completed else None
    return {
        "study": study.study_name,
        "budget": budget,
        "finished": counts["COMPLETE"] + counts["PRUNED"],
        "counts": counts,
        "best": None if best is None else {"number": best.number, "value": best.value, "params": best.params},
        "running": running,
    }


def best_trial(study: optuna.Study) -> FrozenTrial:
    completed = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not completed:
        raise SwiftDiffError(f"study '{study.study_name}' has no completed trial yet")
    return min(completed, key=lambda t: t.value)


def trial_summary(trial: FrozenTrial) -> dict:
    return {
        "number": trial.number,
        "value": trial.value,
        "params": trial.params,
        "proposed_by": trial.user_attrs.get("proposed_by"),
        "terms": {name: trial.user_attrs[name] for name in TERMS if name in trial.user_attrs},
        "artifact_id": trial.user_attrs.get("artifact_id"),
    }


def chosen_trial(study: optuna.Study, number: int | None) -> FrozenTrial:
    if number is None:
        return best_trial(study)
    trials = study.get_trials(deepcopy=False)
    if not 0 <= number < len(trials) or trials[number].state != TrialState.COMPLETE:
        raise SwiftDiffError(f"study '{study.study_name}' has no completed trial {number}")
    return trials[number]


def export_trial(study: optuna.Study, trial: FrozenTrial, home: Path, out: Path) -> Path:
    """Write the trial's student checkpoint to `out` (checked to load before it is put in place)."""
    artifact_id = trial.user_attrs.get("artifact_id")
    if not artifact_id:
        raise SwiftDiffError(f"trial {trial.number} of '{study.study_name}' has no stored checkpoint")
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(f".{out.name}.partial")
    try:
        optuna.artifacts.download_artifact(
            artifact_store=artifact_store(home), file_path=str(partial), artifact_id=artifact_id
        )
    except Exception as error:  # the store's own errors vary by backend
        partial.unlink(missing_ok=True)
        raise SwiftDiffError(
            f"cannot read trial {trial.number}'s checkpoint from {home / 'artifacts'}: {error}"
        ) from None
    load_checkpoint(partial)
    shutil.move(partial, out)
    return out

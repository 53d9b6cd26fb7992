"""The report of studies: the paper's table for the one-step teacher and each study's best (a
pareto study: its front), the search's progress (Fig. 3) and predicted motion (Fig. 4), as
`swiftdiff-study report`, `plot` and the demo make them."""

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import optuna
import torch
from optuna.trial import TrialState

from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.errors import SwiftDiffError
from swiftdiff.figures import save_figure
from swiftdiff.figures.predictions import most_multimodal_window, prediction_grid, sample_futures, write_gif
from swiftdiff.figures.progress import StudyProgress, TrialOrigin, progress_figure
from swiftdiff.prediction import Predictor
from swiftdiff.presets import get_preset
from swiftdiff.records import Origin, TrialRecord, read_trial
from swiftdiff.study.artifacts import study_artifacts
from swiftdiff.study.inputs import spec_data, study_teacher
from swiftdiff.study.reading import (
    VersusPreset,
    export_trial,
    has_completed,
    is_multi_objective,
    reported_trials,
    timing_note,
    versus_preset,
    versus_preset_line,
)
from swiftdiff.study.storage import StorageSession
from swiftdiff.study.studies import OpenStudy, StudyError, open_study
from swiftdiff.tables import model_row, write_tables


def safe_name(name: str) -> str:
    return re.sub(r"[^\w.-]", "_", name)


def swiftdiff_studies(session: StorageSession, names: list[str] | None) -> list[OpenStudy]:
    """The named studies, or every study of the storage that swiftdiff made."""
    found = []
    for name in names or session.study_names():
        try:
            found.append(open_study(name, session))
        except StudyError:
            if names:
                raise
            continue  # a study some other tool made in the same database
    return found


def draw_progress(studies: list[OpenStudy], out_dir: Path) -> list[Path]:
    done = [opened for opened in studies if has_completed(opened.study)]
    if not done:
        raise SwiftDiffError("no swiftdiff study with a completed trial to plot")
    return save_figure(progress_figure([study_progress(opened.study, opened.record.case) for opened in done]),
                       out_dir / "progress")  # fmt: skip


def study_progress(study: optuna.Study, case: str) -> StudyProgress:
    """What the progress figure draws of a study: its completed trials' values, who proposed each,
    and the best trial (one objective; diverged trials are never it) or the Pareto front."""
    complete = sorted(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)), key=lambda t: t.number)
    if not complete:
        raise SwiftDiffError(f"study '{study.study_name}' has no completed trial to plot")
    values = np.array([t.values for t in complete], dtype=float)
    if is_multi_objective(study):
        best = {t.number for t in study.best_trials}
    else:
        trained = [t for t in complete if read_trial(t).diverged is None]
        best = {min(trained, key=lambda t: t.value).number} if trained else set()
    return StudyProgress(
        study=study.study_name, case=case,
        objectives=tuple(study.metric_names or [f"objective {i}" for i in range(values.shape[1])]),
        numbers=np.array([t.number for t in complete]), values=values,
        origins=tuple(trial_origin(read_trial(t)) for t in complete),
        front=np.array([t.number in best for t in complete]),
    )  # fmt: skip


def trial_origin(record: TrialRecord) -> TrialOrigin:
    """Who chose a trial, as the progress figure's legend names and colours it."""
    if record.origin is Origin.RANDOM_START:
        return TrialOrigin(record.origin, "random start")
    if record.origin is Origin.SAMPLER:
        return TrialOrigin(record.origin, f"{record.proposed_by or 'sampler'} proposal")
    return TrialOrigin(record.origin, record.proposed_by or record.origin.value)  # as "the tiny preset's own"


def draw_predictions(
    opened: OpenStudy, trial: optuna.trial.FrozenTrial, home: Path, out_dir: Path, *,
    device: torch.device, window: int | None = None, samples: int = 3, seed: int = 0, gif: bool = False,
    progress: bool = True, view_deg: float | None = None, artifacts: str | None = None,
) -> list[Path]:  # fmt: skip
    """The teacher (S steps, where its checkpoint can be found), the one-step TransFusion and the
    trial's SwiftDiff on one test window. `artifacts`: a store URL overriding the study's."""
    if samples < 1:
        raise SwiftDiffError(f"--samples must be at least 1, got {samples}")
    study, record = opened.study, opened.record
    teacher = study_teacher(record, home, artifacts)
    data = spec_data(opened.spec, home)
    teacher.check_data(data)
    windows = data.windows("test")
    index = most_multimodal_window(data.multimodal_gt("test").sizes()) if window is None else window
    if not 0 <= index < len(windows):
        raise SwiftDiffError(f"--window {index} is out of range: the test split has {len(windows)} windows")
    predictors = {}
    multi_step = teacher.multi_step_checkpoint()
    if multi_step is not None:
        name = f"TransFusion ({multi_step.num_sampling_steps} steps)"
        predictors[name] = Predictor.from_checkpoint(multi_step, device)
    predictors["one-step TransFusion"] = teacher.predictor(device)
    with tempfile.TemporaryDirectory() as folder:
        path = export_trial(study, trial, study_artifacts(record, home, artifacts), Path(folder) / "chosen.pt")
        student = load_checkpoint(path)
    shape = f"{student.model_config.num_layers}x{student.model_config.latent_dim}"
    predictors[f"SwiftDiff {shape} (trial {trial.number})"] = Predictor.from_checkpoint(student, device)
    models = sample_futures(predictors, windows[index], data.config, samples=samples, seed=seed)
    stem = out_dir / f"predictions-{safe_name(study.study_name)}"
    title = f"{study.study_name} ({record.case}): {data.config.name} test window {index}"
    grid = prediction_grid(windows[index], data.config, models, title=title, view_deg=view_deg)
    paths = save_figure(grid, stem)
    if gif:
        gif_path = stem.with_suffix(".gif")
        paths.append(write_gif(windows[index], data.config, models, gif_path, progress=progress, view_deg=view_deg))
    return paths


@dataclass(frozen=True)
class StudyReport:
    results: list[dict]  # the table's rows
    tables: tuple[Path, Path]  # report.csv, report.md
    figures: list[Path]
    notes: list[str]  # what a reader must know first (a smoke-test preset), and what each search earned


def write_report(
    session: StorageSession, names: list[str] | None, *, home: Path, out_dir: Path, device: torch.device,
    samples: int = 50, progress: bool = True, artifacts: str | None = None,
) -> StudyReport:  # fmt: skip
    """The named studies (default: every swiftdiff study with a completed trial) evaluated on their
    test windows with K = `samples`, beside their one-step teachers, with the figures; their
    checkpoints from each study's artifact store, or from `artifacts` (a URL) where given."""
    if samples < 1:
        raise SwiftDiffError(f"--samples must be at least 1, got {samples}")
    studies = swiftdiff_studies(session, names)
    if not names:  # named studies must have a completed trial; of the rest, those that have one
        studies = [opened for opened in studies if has_completed(opened.study)]
    reported = {opened.study.study_name: reported_trials(opened.study) for opened in studies}  # refused before any work
    results, teacher_rows, drawn, noisy, searched = [], {}, [], [], []
    for opened in studies:
        study, record, spec = opened.study, opened.record, opened.spec
        teacher = study_teacher(record, home, artifacts)
        data = spec_data(spec, home)
        if teacher.key not in teacher_rows:
            name = f"One-step TransFusion ({teacher.key[:8]})"
            teacher_rows[teacher.key] = model_row(name, teacher.predictor(device), data, samples=samples,
                                                  progress=progress)  # fmt: skip
            results.append(teacher_rows[teacher.key])
        trials = reported[study.study_name]
        noisy += [f"{study.study_name}: {note}" for trial in trials if (note := timing_note(trial))]
        store = study_artifacts(record, home, artifacts)
        rows = {}
        for trial in trials:
            label = f"trial {trial.number}, " if is_multi_objective(study) else ""
            rows[f"SwiftDiff, {record.case} ({label}{study.study_name})"] = trial
        comparison = versus_preset(study)
        if comparison is not None:  # the search's winner beside the student it would have had without searching
            searched.append(f"{study.study_name}: {versus_preset_line(comparison)}")
            if isinstance(comparison, VersusPreset) and not comparison.preset_is_best:  # a pruned preset has no student
                preset = study.trials[comparison.preset.number]
                rows[f"SwiftDiff, the preset's own (trial {preset.number}, {study.study_name})"] = preset
        for name, trial in rows.items():
            with tempfile.TemporaryDirectory() as folder:
                path = export_trial(study, trial, store, Path(folder) / "chosen.pt")
                predictor = Predictor.from_checkpoint(load_checkpoint(path), device, spec.timing.precision)
            results.append(model_row(name, predictor, data, samples=samples, progress=progress))
        drawn += draw_predictions(opened, trials[0], home, out_dir, device=device, progress=progress,
                                  artifacts=artifacts)  # fmt: skip
    if not results:
        raise SwiftDiffError(f"no swiftdiff study with a completed trial in {session.masked}")
    figures = [path for path in draw_progress(studies, out_dir) + drawn if path.suffix == ".png"]
    presets = dict.fromkeys(opened.spec.preset for opened in studies)
    notes = [warning for name in presets if (warning := get_preset(name).warning())] + noisy + searched
    tables = write_tables(results, out_dir, stem="report", figures=figures, notes=notes)
    return StudyReport(results=results, tables=tables, figures=figures, notes=notes)

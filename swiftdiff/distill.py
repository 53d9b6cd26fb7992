"""Stage 2 as the search runs it: a SwiftDiff MLP timed against the cached one-step teacher, trained
against it (swiftdiff/training/stages.py), scored (swiftdiff/scoring.py) and wrapped as a
checkpoint. Used by every trial, `swiftdiff-study distill` and the tiny chain alike."""

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import torch

from swiftdiff.checkpoint import Checkpoint
from swiftdiff.data import MotionData
from swiftdiff.dct import N_PRE
from swiftdiff.models import SwiftDiffConfig, build_denoiser, parameter_count
from swiftdiff.prediction import Predictor
from swiftdiff.presets import Preset, StudentShape, TrainSettings
from swiftdiff.records import StudentTiming, TrialTerms
from swiftdiff.scoring import StudentScorer
from swiftdiff.teachers.entry import CachedTeacher
from swiftdiff.training.loop import Callback
from swiftdiff.training.stages import train_student

# Callbacks made once the student is built and timed: they may use its Ratio_inf (an estimate of
# the objective for a pruner needs it).
CallbackFactory = Callable[[StudentTiming], Sequence[Callback]]


@dataclass(frozen=True)
class StudentRun:
    """What one stage-2 run trains: the student's sizes and its schedule."""

    student: StudentShape
    settings: TrainSettings


def student_run(
    preset: Preset, *, num_layers: int | None = None, latent_dim: int | None = None, dropout: float | None = None,
    **schedule: object,
) -> StudentRun:  # fmt: skip
    """The preset's student and stage-2 schedule with what a trial's parameters, a study's `training`
    section or `distill`'s options change (None: the preset's). Every trial and `distill` make
    their run here, so `distill` trains what a trial of the same parameters trains."""
    sizes = {"num_layers": num_layers, "latent_dim": latent_dim, "dropout": dropout}
    student = replace(preset.student, **{name: value for name, value in sizes.items() if value is not None})
    return StudentRun(student=student, settings=preset.stage2.with_overrides(**schedule))


@dataclass
class StudentResult:
    checkpoint: Checkpoint
    predictor: Predictor
    terms: TrialTerms
    seconds: dict[str, float]  # wall-clock of each phase: timing, training, scoring


def distill_student(
    teacher: CachedTeacher,
    data: MotionData,
    run: StudentRun,
    *,
    device: torch.device,
    seed: int = 0,
    callbacks: Sequence[Callback] | CallbackFactory = (),
    progress: bool = True,
    scorer: StudentScorer | None = None,
    timing: StudentTiming | None = None,
) -> StudentResult:
    """Time a randomly initialised SwiftDiff MLP against the one-step teacher (unless `timing`
    gives its architecture's timing already), train it on eq. 3 against that frozen teacher, then
    measure it (every term through its timed form). A NaN or infinite loss raises `DivergedError`;
    a callback may raise to prune."""
    teacher.check_data(data)
    scorer = scorer or StudentScorer(teacher, device)
    settings, shape = run.settings, run.student
    model_config = SwiftDiffConfig(input_feats=data.config.input_feats, num_frames=N_PRE, **asdict(shape))
    torch.manual_seed(seed)
    student = build_denoiser(model_config).to(device)
    started = time.perf_counter()
    timing = timing if timing is not None else scorer.time(student)
    timed = time.perf_counter()
    state = train_student(
        student, scorer.one_step, data, settings, seed=seed,
        description=f"stage 2: SwiftDiff {shape.num_layers}x{shape.latent_dim}",
        callbacks=callbacks(timing) if callable(callbacks) else callbacks, progress=progress,
        step_context=scorer.gate.computing,
    )  # fmt: skip
    trained = time.perf_counter()
    predictor = scorer.final_predictor(student)
    gap, accuracy = scorer.terms(predictor)
    seconds = {"timing": timed - started, "training": trained - timed, "scoring": time.perf_counter() - trained}
    terms = TrialTerms.measured(
        gap, accuracy, timing, params=parameter_count(student), epochs_run=state.epoch, final_loss=state.epoch_loss
    )
    checkpoint = Checkpoint(
        role="student", model_config=model_config, dataset=data.config.name,
        teacher_steps=teacher.checkpoint.teacher_steps, state_dict=student.state_dict(),
        meta={"teacher_key": teacher.key, "data_fingerprint": data.fingerprint,
              "data_sources": [str(path) for path in data.sources], "lr": settings.lr,
              "epochs": settings.epochs, "seed": seed, "precision": scorer.precision, "terms": terms.as_dict()},
    )  # fmt: skip
    return StudentResult(checkpoint=checkpoint, predictor=predictor, terms=terms, seconds=seconds)

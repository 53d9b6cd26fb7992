"""Stage 2 as a library function: distil a SwiftDiff MLP against a cached one-step teacher and
measure what the search scores it by (eq. 10-13)."""

from collections.abc import Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass

import torch
from torch import nn

from swiftdiff.checkpoint import Checkpoint
from swiftdiff.data import MotionData
from swiftdiff.models import SwiftDiffDenoiser, parameter_count
from swiftdiff.objectives import distillation_mse, error_ratio, relative_change
from swiftdiff.prediction import Predictor, best_of_k_ade, inference_time, outputs_on_pairs
from swiftdiff.presets import TrainSettings
from swiftdiff.teacher_cache import CachedTeacher
from swiftdiff.training.loop import Callback
from swiftdiff.training.stages import distillation_loss, run_training


@dataclass
class StudentResult:
    checkpoint: Checkpoint
    predictor: Predictor
    terms: dict[str, float]  # every quantity of eq. 10-13, and how it was obtained


def validation_gap(teacher: CachedTeacher, predictor: Predictor) -> dict[str, float]:
    """Eq. 10 and 11 of a model against the cached teacher outputs."""
    validation = teacher.validation
    f_student = outputs_on_pairs(predictor, validation.x_obs, validation.eps, validation.inpaint_noise)
    f_teacher = validation.teacher_outputs
    return {"mse": distillation_mse(f_teacher, f_student), "ratio_err": error_ratio(f_teacher, f_student)}


def student_terms(
    teacher: CachedTeacher,
    predictor: Predictor,
    *,
    timing_samples: int,
    timing_runs: int = 10,
    timing_lock: AbstractContextManager | None = None,
) -> dict[str, float]:
    """Eq. 10-13: the output gap to the teacher, Acc (best-of-K ADE on the validation windows) and
    Time of the student against the teacher's, on the student's device."""
    validation = teacher.validation
    terms = validation_gap(teacher, predictor)
    acc = best_of_k_ade(predictor, validation.windows.numpy(), samples=validation.acc_samples, seed=validation.acc_seed)
    student_time = inference_time(predictor, samples=timing_samples, runs=timing_runs, lock=timing_lock)
    teacher_time = teacher.teacher_time(predictor.device, samples=timing_samples, runs=timing_runs, lock=timing_lock)
    return terms | {
        "ade_b": acc,
        "teacher_ade_b": teacher.acc_teacher,
        "ratio_acc": relative_change(acc, teacher.acc_teacher),
        "inference_time": student_time,
        "teacher_inference_time": teacher_time,
        "ratio_inf": relative_change(student_time, teacher_time),
    }


def train_student(
    teacher: CachedTeacher,
    data: MotionData,
    settings: TrainSettings,
    *,
    num_layers: int,
    latent_dim: int,
    dropout: float = 0.0,
    device: torch.device,
    seed: int = 0,
    callbacks: Sequence[Callback] = (),
    progress: bool = True,
    timing_samples: int = 50,
    timing_runs: int = 10,
    timing_lock: AbstractContextManager | None = None,
    precision: str = "float32",
) -> StudentResult:
    """Train a SwiftDiff MLP (random init) on eq. 3 against the frozen one-step teacher, then
    measure it (Acc and Time in `precision`). A NaN or infinite loss raises `DivergedError`; a
    callback may raise to prune."""
    teacher.check_data(data)
    one_step = teacher.predictor(device)
    model_config = {
        "input_feats": data.config.input_feats, "num_frames": 20,
        "num_layers": num_layers, "latent_dim": latent_dim, "dropout": dropout,
    }  # fmt: skip
    torch.manual_seed(seed)
    student: nn.Module = SwiftDiffDenoiser(**model_config).to(device)
    loss = distillation_loss(one_step.model, one_step.sampler, student, one_step.sampler, data, settings)
    run = run_training(
        student, settings, loss, seed=seed, description=f"stage 2: SwiftDiff {num_layers}x{latent_dim}",
        callbacks=callbacks, progress=progress,
    )  # fmt: skip
    predictor = Predictor(student.eval(), one_step.sampler, data.config, final=True, precision=precision)
    terms = student_terms(
        teacher, predictor, timing_samples=timing_samples, timing_runs=timing_runs, timing_lock=timing_lock
    )
    terms |= {"params": parameter_count(student), "epochs_run": run.state.epoch, "final_loss": run.state.epoch_loss}
    checkpoint = Checkpoint(
        kind="swiftdiff", role="student", model_config=model_config, dataset=data.config.name,
        teacher_steps=teacher.checkpoint.teacher_steps, state_dict=student.state_dict(),
        meta={"teacher_key": teacher.key, "data_fingerprint": data.fingerprint,
              "data_sources": [str(path) for path in data.sources], "lr": settings.lr,
              "epochs": settings.epochs, "seed": seed, "precision": precision, "terms": terms},
    )  # fmt: skip
    return StudentResult(checkpoint=checkpoint, predictor=predictor, terms=terms)

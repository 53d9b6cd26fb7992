"""Stage 2 as a library function: distil a SwiftDiff MLP against a cached one-step teacher and
measure what the search scores it by (eq. 10-13, swiftdiff/scoring.py)."""

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from swiftdiff.checkpoint import Checkpoint
from swiftdiff.data import MotionData
from swiftdiff.dct import N_PRE
from swiftdiff.models import SwiftDiffDenoiser, parameter_count
from swiftdiff.prediction import Predictor
from swiftdiff.presets import TrainSettings
from swiftdiff.scoring import StudentScorer
from swiftdiff.teacher_cache import CachedTeacher
from swiftdiff.training.loop import Callback
from swiftdiff.training.stages import distillation_loss, run_training

# Callbacks made once the student is built and timed: they may use its Ratio_inf (an estimate of
# the objective for a pruner needs it).
CallbackFactory = Callable[[dict[str, float]], Sequence[Callback]]


@dataclass
class StudentResult:
    checkpoint: Checkpoint
    predictor: Predictor
    terms: dict[str, float]  # every quantity of eq. 10-13, and how it was obtained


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
    callbacks: Sequence[Callback] | CallbackFactory = (),
    progress: bool = True,
    scorer: StudentScorer | None = None,
) -> StudentResult:
    """Time a randomly initialised SwiftDiff MLP against the one-step teacher, train it on eq. 3
    against that frozen teacher, then measure it (every term through its timed form). A NaN or
    infinite loss raises `DivergedError`; a callback may raise to prune."""
    teacher.check_data(data)
    scorer = scorer or StudentScorer(teacher, device)
    gate = scorer.gate
    model_config = {
        "input_feats": data.config.input_feats, "num_frames": N_PRE,
        "num_layers": num_layers, "latent_dim": latent_dim, "dropout": dropout,
    }  # fmt: skip
    torch.manual_seed(seed)
    student = SwiftDiffDenoiser(**model_config).to(device)
    timing = scorer.time(student)
    one_step = scorer.one_step
    loss = distillation_loss(one_step.model, one_step.sampler, student, one_step.sampler, data, settings)
    run = run_training(
        student, settings, loss, seed=seed, description=f"stage 2: SwiftDiff {num_layers}x{latent_dim}",
        callbacks=callbacks(timing) if callable(callbacks) else callbacks, progress=progress,
        step_context=gate.computing,
    )  # fmt: skip
    predictor = scorer.final_predictor(student)
    terms = scorer.terms(predictor) | timing
    terms |= {"params": parameter_count(student), "epochs_run": run.state.epoch, "final_loss": run.state.epoch_loss}
    checkpoint = Checkpoint(
        kind="swiftdiff", role="student", model_config=model_config, dataset=data.config.name,
        teacher_steps=teacher.checkpoint.teacher_steps, state_dict=student.state_dict(),
        meta={"teacher_key": teacher.key, "data_fingerprint": data.fingerprint,
              "data_sources": [str(path) for path in data.sources], "lr": settings.lr,
              "epochs": settings.epochs, "seed": seed, "precision": scorer.precision, "terms": terms},
    )  # fmt: skip
    return StudentResult(checkpoint=checkpoint, predictor=predictor, terms=terms)

"""Stage 2: a randomly initialised SwiftDiff MLP trained on eq. 3 against a frozen one-step
predictor (the cached teacher's, in the pipeline). Scoring it is swiftdiff/scoring.py's work, and
the whole stage as the search runs it (time, train, score, checkpoint) is swiftdiff/distill.py's."""

from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext

from torch import nn

from swiftdiff.data import MotionData
from swiftdiff.prediction import Predictor
from swiftdiff.presets import TrainSettings
from swiftdiff.training.loop import Callback, TrainState
from swiftdiff.training.stages import distillation_loss, run_training


def train_student(
    student: nn.Module,
    one_step: Predictor,
    data: MotionData,
    settings: TrainSettings,
    *,
    seed: int = 0,
    description: str = "stage 2: SwiftDiff",
    callbacks: Sequence[Callback] = (),
    progress: bool = True,
    step_context: Callable[[], AbstractContextManager] = nullcontext,
) -> TrainState:
    """Fit `student` in place, sharing x^O, eps and the inpainting noise with `one_step` (eq. 3). A
    NaN or infinite loss raises `DivergedError`; a callback may raise to prune."""
    loss = distillation_loss(one_step.model, one_step.sampler, student, one_step.sampler, data, settings)
    run = run_training(
        student, settings, loss, seed=seed, description=description,
        callbacks=callbacks, progress=progress, step_context=step_context,
    )  # fmt: skip
    return run.state

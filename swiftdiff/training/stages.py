"""Stage 0 (train the TransFusion teacher), stage 1 (distil it into a one-step TransFusion) and
stage 2 (a randomly initialised SwiftDiff MLP trained on eq. 3 against the frozen one-step
predictor), with the distillation loss stages 1 and 2 share. Scoring a student is
swiftdiff/scoring.py's work, and the whole of stage 2 as the search runs it (time, train, score,
checkpoint) is swiftdiff/distill.py's.

Shapes: B batch, N = t_his + t_pred frames, L = 20 coefficients, D = 3J features.
"""

import copy
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import asdict
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional

from swiftdiff.checkpoint import Checkpoint, CheckpointError, check_digest, load_weights, read_torch_file
from swiftdiff.data import MotionData
from swiftdiff.dct import N_PRE, DCTBasis
from swiftdiff.diffusion import DiffusionSampler, MotionDiffusion
from swiftdiff.models import TransFusionConfig, build_denoiser
from swiftdiff.prediction import Predictor
from swiftdiff.presets import Preset, TrainSettings
from swiftdiff.training.loop import Callback, ProgressBar, ResumeCheckpoint, TrainingRun, TrainState

LossFn = Callable[[TrainingRun], torch.Tensor]


def _observations(data: MotionData, run: TrainingRun, settings: TrainSettings, device: torch.device) -> torch.Tensor:
    windows = data.sample_train_windows(settings.batch_size, run.rng, augment_data=settings.augment)
    return torch.from_numpy(windows).to(device)  # (B, N, D)


def teacher_loss(
    model: nn.Module, diffusion: MotionDiffusion, data: MotionData, settings: TrainSettings, cond_drop: float
) -> LossFn:
    """Epsilon-prediction MSE at t ~ U{1..T-1}; the condition is dropped for a whole batch with
    probability `cond_drop`, as the reference does."""
    basis, device = diffusion.basis, diffusion.basis.dct.device

    def compute(run: TrainingRun) -> torch.Tensor:
        x = _observations(data, run, settings, device)
        y0 = basis.forward(x)  # (B, L, D)
        cond = basis.condition(x[:, : basis.t_his]) if run.rng.random() >= cond_drop else None
        t = torch.randint(1, diffusion.num_train_steps, (x.shape[0],), generator=run.torch_rng)
        noise = torch.randn(y0.shape, generator=run.torch_rng).to(device)
        eps_hat = model(diffusion.add_noise(y0, t.to(device), noise), t.to(device), cond)
        return functional.mse_loss(eps_hat, noise)

    return compute


def distillation_loss(
    teacher: nn.Module,
    teacher_sampler: DiffusionSampler,
    student: nn.Module,
    student_sampler: DiffusionSampler,
    data: MotionData,
    settings: TrainSettings,
) -> LossFn:
    """Eq. 3: MSE between F_teacher(x^O, eps) and F_student(x^O, eps), fresh eps every batch. The
    student's single inpainting uses the noise of the teacher's last step, so both outputs carry
    the same observed frames."""
    basis = teacher_sampler.diffusion.basis
    device = basis.dct.device
    teacher.eval().requires_grad_(False)

    def compute(run: TrainingRun) -> torch.Tensor:
        x_obs = _observations(data, run, settings, device)[:, : basis.t_his]
        cond = basis.condition(x_obs)
        eps = torch.randn(cond.shape, generator=run.torch_rng).to(device)
        noise = teacher_sampler.draw_inpaint_noise(cond.shape, run.torch_rng, device)  # (S, B, L, D)
        with torch.no_grad():
            target = teacher_sampler.sample(teacher, cond, eps, noise)
        prediction = student_sampler.sample(student, cond, eps, noise[-1:])
        return functional.mse_loss(prediction, target)

    return compute


def run_training(
    model: nn.Module,
    settings: TrainSettings,
    loss: LossFn,
    *,
    seed: int,
    description: str,
    ema_decay: float | None = None,
    resume_path: Path | None = None,
    signature: str = "",
    callbacks: Sequence[Callback] = (),
    progress: bool = True,
    step_context: Callable[[], AbstractContextManager] = nullcontext,
) -> TrainingRun:
    """Fit with a progress bar; with `resume_path`, continue from the run saved there when it was
    started with the same `signature`, and keep saving to it every epoch."""
    hooks = [ProgressBar(description, disable=not progress), *callbacks]
    if resume_path is not None:
        hooks.append(ResumeCheckpoint(resume_path, signature=signature))
    run = TrainingRun(
        model, settings, loss, seed=seed, ema_decay=ema_decay, callbacks=hooks, step_context=step_context
    )
    if resume_path is not None and resume_path.exists():
        saved = _resumable(resume_path)
        if isinstance(saved, dict) and saved.get("signature") == signature:
            run.load_state_dict({key: value for key, value in saved.items() if key != "digest"})
    run.fit()
    return run


def _resumable(path: Path) -> dict | None:
    """The run saved at `path`, or None where the file is damaged: the run then starts afresh."""
    try:
        saved = read_torch_file(path, "saved run")
        if isinstance(saved, dict):
            check_digest(path, saved, "saved run")
        return saved
    except CheckpointError:
        return None


def _provenance(data: MotionData, run: TrainingRun) -> dict:
    return {
        "data_fingerprint": data.fingerprint, "data_sources": [str(path) for path in data.sources],
        "epochs": run.state.epoch, "final_loss": run.state.epoch_loss,
    }  # fmt: skip


def train_teacher(
    data: MotionData,
    preset: Preset,
    *,
    device: torch.device,
    seed: int = 0,
    settings: TrainSettings | None = None,
    resume_path: Path | None = None,
    signature: str = "",
    progress: bool = True,
) -> Checkpoint:
    """Stage 0: TransFusion from scratch with eps-MSE, condition dropout, EMA and augmentation."""
    settings = settings or preset.teacher_training
    config = data.config
    model_config = TransFusionConfig(input_feats=config.input_feats, num_frames=N_PRE, **asdict(preset.teacher))
    torch.manual_seed(seed)
    model = build_denoiser(model_config).to(device)
    diffusion = MotionDiffusion(DCTBasis(config.t_his, config.t_pred, device=device))
    run = run_training(
        model, settings, teacher_loss(model, diffusion, data, settings, preset.cond_drop),
        seed=seed, description="stage 0: teacher", ema_decay=preset.ema_decay,
        resume_path=resume_path, signature=signature, progress=progress,
    )  # fmt: skip
    return Checkpoint(
        role="teacher", model_config=model_config, dataset=config.name,
        teacher_steps=preset.teacher_steps, state_dict=run.final_model.state_dict(),
        meta=_provenance(data, run),
    )  # fmt: skip


def distill_one_step(
    teacher: Checkpoint,
    data: MotionData,
    settings: TrainSettings,
    *,
    device: torch.device,
    seed: int = 0,
    resume_path: Path | None = None,
    signature: str = "",
    progress: bool = True,
) -> Checkpoint:
    """Stage 1: a one-step TransFusion, initialised from the teacher's weights, trained on eq. 3
    against the S-step teacher."""
    teacher_model = teacher.build(device)
    student = copy.deepcopy(teacher_model).requires_grad_(True)
    load_weights(student, teacher.state_dict, "teacher checkpoint")
    diffusion = MotionDiffusion(DCTBasis(data.config.t_his, data.config.t_pred, device=device))
    teacher_sampler = DiffusionSampler.ddim(diffusion, teacher.teacher_steps)
    student_sampler = DiffusionSampler.one_step(diffusion, teacher.teacher_steps)
    loss = distillation_loss(teacher_model, teacher_sampler, student, student_sampler, data, settings)
    run = run_training(
        student, settings, loss, seed=seed, description="stage 1: one-step TransFusion",
        resume_path=resume_path, signature=signature, progress=progress,
    )  # fmt: skip
    return Checkpoint(
        role="one-step", model_config=teacher.model_config, dataset=teacher.dataset,
        teacher_steps=teacher.teacher_steps, state_dict=run.final_model.state_dict(),
        meta=_provenance(data, run),
    )  # fmt: skip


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
    """Stage 2: fit `student` in place, sharing x^O, eps and the inpainting noise with `one_step`
    (eq. 3). A NaN or infinite loss raises `DivergedError`; a callback may raise to prune."""
    loss = distillation_loss(one_step.model, one_step.sampler, student, one_step.sampler, data, settings)
    run = run_training(
        student, settings, loss, seed=seed, description=description,
        callbacks=callbacks, progress=progress, step_context=step_context,
    )  # fmt: skip
    return run.state

"""The two losses of stages 0-2: eps-prediction MSE with whole-batch condition dropout (stage 0),
and eq. 3 with shared noise and a frozen teacher (stages 1 and 2)."""

import copy
import math

import numpy as np
import pytest
import torch
from torch import nn

from swiftdiff.dct import DCTBasis
from swiftdiff.diffusion import DiffusionSampler, MotionDiffusion
from swiftdiff.models import SwiftDiffDenoiser, TransFusionDenoiser
from swiftdiff.presets import TrainSettings
from swiftdiff.training.loop import TrainingRun
from swiftdiff.training.stages import distillation_loss, teacher_loss

SETTINGS = TrainSettings(epochs=1, lr=1e-3, batch_size=4, windows_per_epoch=4)


class Recording(nn.Module):
    """Predicts eps_hat = 0 and records what it was given."""

    def __init__(self) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(()))
        self.calls: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]] = []

    def forward(self, x, t, cond):
        self.calls.append((x.detach(), t, cond))
        return self.weight * x


def run_for(model: nn.Module, loss, seed: int = 0) -> TrainingRun:
    return TrainingRun(model, SETTINGS, loss, seed=seed)


def test_teacher_loss_is_the_noise_mse_at_t_in_1_to_999(micro_data):
    diffusion = MotionDiffusion(DCTBasis(25, 100))
    model = Recording()
    run = run_for(model, teacher_loss(model, diffusion, micro_data, SETTINGS, cond_drop=0.0))
    value = run.compute_loss(run)
    x_t, t, cond = model.calls[-1]
    assert cond is not None and cond.shape == (4, 20, 48)
    assert t.min() >= 1 and t.max() <= 999
    # With eps_hat = 0 the loss is the mean square of the noise; x_t = sqrt(abar) y0 + sqrt(1 - abar) noise.
    windows = torch.from_numpy(micro_data.sample_train_windows(4, np.random.default_rng(0), augment_data=False))
    y0 = diffusion.basis.forward(windows)
    abar = diffusion.alphas_cumprod[t].reshape(-1, 1, 1).float()
    noise = (x_t - abar.sqrt() * y0) / (1 - abar).sqrt()
    assert value.item() == pytest.approx(noise.pow(2).mean().item(), rel=1e-4)


def test_condition_is_dropped_for_whole_batches(micro_data):
    diffusion = MotionDiffusion(DCTBasis(25, 100))
    always, never = Recording(), Recording()
    for model, drop in ((always, 1.0), (never, 0.0)):
        run = run_for(model, teacher_loss(model, diffusion, micro_data, SETTINGS, cond_drop=drop))
        for _ in range(20):
            run.compute_loss(run)
    assert all(cond is None for _, _, cond in always.calls)
    assert all(cond is not None for _, _, cond in never.calls)
    sometimes = Recording()
    run = run_for(sometimes, teacher_loss(sometimes, diffusion, micro_data, SETTINGS, cond_drop=0.2))
    for _ in range(200):
        run.compute_loss(run)
    dropped = sum(cond is None for _, _, cond in sometimes.calls) / 200
    assert 0.12 < dropped < 0.28


def tiny_transfusion() -> TransFusionDenoiser:
    torch.manual_seed(0)
    model = TransFusionDenoiser(input_feats=48, num_frames=20, latent_dim=16, num_layers=1, num_heads=2, dropout=0.0)
    nn.init.normal_(model.out.weight, std=0.05)  # zero-initialised: make the network matter
    return model


def test_distillation_of_a_copy_through_the_same_sampler_is_exactly_zero(micro_data):
    """Teacher and student see the same x^O, eps and inpainting noise: identical networks and
    samplers give a loss of exactly 0 (separately drawn noise would not)."""
    diffusion = MotionDiffusion(DCTBasis(25, 100))
    teacher = tiny_transfusion()
    student = copy.deepcopy(teacher)
    sampler = DiffusionSampler.one_step(diffusion, 5)
    run = run_for(student, distillation_loss(teacher, sampler, student, sampler, micro_data, SETTINGS))
    assert run.compute_loss(run).item() == 0.0


def test_distillation_is_eq_3_and_trains_only_the_student(micro_data):
    diffusion = MotionDiffusion(DCTBasis(25, 100))
    teacher, student = tiny_transfusion(), SwiftDiffDenoiser(input_feats=48, num_frames=20, num_layers=1, latent_dim=8)
    teacher_sampler, student_sampler = DiffusionSampler.ddim(diffusion, 5), DiffusionSampler.one_step(diffusion, 5)
    loss = distillation_loss(teacher, teacher_sampler, student, student_sampler, micro_data, SETTINGS)
    assert not any(p.requires_grad for p in teacher.parameters()) and not teacher.training
    run = run_for(student, loss, seed=3)
    value = run.compute_loss(run)
    value.backward()
    assert all(p.grad is None for p in teacher.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in student.parameters())

    # eq. 3 by hand from the same draws: x^O from the run's rng, then eps and the inpainting noise
    # from its torch generator; the student inpaints with the teacher's last noise.
    x_obs = torch.from_numpy(micro_data.sample_train_windows(4, np.random.default_rng(3), augment_data=False))[:, :25]
    generator = torch.Generator().manual_seed(3)
    cond = diffusion.basis.condition(x_obs)
    eps = torch.randn(cond.shape, generator=generator)
    noise = torch.randn((5, *cond.shape), generator=generator)
    with torch.no_grad():
        target = teacher_sampler.sample(teacher, cond, eps, noise)
        prediction = student_sampler.sample(student, cond, eps, noise[-1:])
    by_hand = (target - prediction).pow(2).sum().item() / target.numel()
    assert math.isclose(value.item(), by_hand, rel_tol=1e-5)

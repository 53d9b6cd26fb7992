import math

import pytest
import torch

from swiftdiff.dct import DCTBasis, dct_matrix
from swiftdiff.diffusion import DiffusionSampler, MotionDiffusion, ScheduleError, cosine_betas, ddim_timesteps


def f(u: float) -> float:
    return math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2


def test_cosine_schedule_by_hand():
    diffusion = MotionDiffusion(DCTBasis(25, 100))
    abar = diffusion.alphas_cumprod
    # Unclipped betas telescope: abar_t = f((t + 1) / T) / f(0).
    for t in (0, 1, 500, 951, 990):
        assert math.isclose(abar[t].item(), f((t + 1) / 1000) / f(0.0), rel_tol=1e-9)
    assert cosine_betas()[-1].item() == 0.999  # the last beta is clipped


def test_reference_timestep_sequences():
    assert ddim_timesteps(20) == list(range(1, 1000, 50))
    assert ddim_timesteps(20)[-1] == 951 and ddim_timesteps(50)[-1] == 981 and ddim_timesteps(100)[-1] == 991
    sampler = DiffusionSampler.ddim(MotionDiffusion(DCTBasis(25, 100)), 20)
    assert sampler.prev_timesteps == [0, *range(1, 951, 50)]
    assert DiffusionSampler.one_step(MotionDiffusion(DCTBasis(25, 100)), 50).timesteps == [981]


def test_timestep_sequences_for_steps_that_do_not_divide_1000():
    # The reference's sequence range(0, 1000, 1000 // S) + 1 has 31 entries for S = 30 (1 ... 991),
    # and its loop `for i in reversed(range(S))` runs the first 30: from 958 = 1 + 33 * 29 down to 1.
    assert ddim_timesteps(30) == [1 + 33 * k for k in range(30)] and ddim_timesteps(30)[-1] == 958
    assert ddim_timesteps(7) == [1 + 142 * k for k in range(7)] and ddim_timesteps(7)[-1] == 853
    assert ddim_timesteps(3) == [1, 334, 667]  # the sequence's 1000 is never run
    diffusion = MotionDiffusion(DCTBasis(25, 100))
    assert DiffusionSampler.ddim(diffusion, 30).num_steps == 30
    assert DiffusionSampler.ddim(diffusion, 30).prev_timesteps == [0, *(1 + 33 * k for k in range(29))]
    assert DiffusionSampler.one_step(diffusion, 30).timesteps == [991]  # t*: the sequence's last entry, as before
    assert DiffusionSampler.one_step(diffusion, 7).timesteps == [995]
    with pytest.raises(ScheduleError, match="ends at t = 1000, past the schedule's last step 999"):
        DiffusionSampler.one_step(diffusion, 3)  # no t* inside the schedule
    with pytest.raises(ScheduleError, match="must lie in"):
        ddim_timesteps(0)
    with pytest.raises(ScheduleError, match="would start at t = 1000"):
        ddim_timesteps(1000)


def test_ddim_step_by_hand():
    diffusion = MotionDiffusion(DCTBasis(25, 100))
    x, eps_hat = torch.full((1, 20, 3), 2.0, dtype=torch.float64), torch.full((1, 20, 3), 0.5, dtype=torch.float64)
    a, a_prev = f(952 / 1000) / f(0), f(902 / 1000) / f(0)
    x0 = (2.0 - math.sqrt(1 - a) * 0.5) / math.sqrt(a)
    expected = math.sqrt(a_prev) * x0 + math.sqrt(1 - a_prev) * 0.5
    out = diffusion.ddim_update(eps_hat, x, 951, 901)
    torch.testing.assert_close(out, torch.full_like(x, expected))


def test_inpainting_by_hand():
    # t_his = 2, t_pred = 3, all 5 coefficients kept: the DCT is invertible and the merge exact.
    basis = DCTBasis(2, 3, n_pre=5, dtype=torch.float64)
    diffusion = MotionDiffusion(basis)
    d = dct_matrix(5, torch.float64)
    cond, x, noise = (torch.randn(1, 5, 2, dtype=torch.float64) for _ in range(3))
    a = f(52 / 1000) / f(0)
    known = d.T @ (math.sqrt(a) * cond[0] + math.sqrt(1 - a) * noise[0])
    current = d.T @ x[0]
    merged = torch.cat([known[:2], current[2:]])
    torch.testing.assert_close(diffusion.inpaint(x, cond, 51, noise)[0], d @ merged)


def constant_denoiser(eps_hat: torch.Tensor):
    return lambda x, timestep, cond: eps_hat.expand_as(x)


def test_one_step_output_is_x0_hat_inpainted_once_by_hand():
    """docs/method.md: x0_hat = (eps - sqrt(1 - abar_t*) eps_hat) / sqrt(abar_t*), then one inpainting
    at prev_t = 0 (not a DDIM update to t = 0, which adds sqrt(1 - abar_0) eps_hat)."""
    basis = DCTBasis(2, 3, n_pre=5, dtype=torch.float64)
    sampler = DiffusionSampler.one_step(MotionDiffusion(basis), 20)
    d = dct_matrix(5, torch.float64)
    cond, eps, eps_hat, z = (torch.randn(1, 5, 2, dtype=torch.float64) for _ in range(4))
    a_star, a_0 = f(952 / 1000) / f(0), f(1 / 1000) / f(0)
    x0_hat = (eps[0] - math.sqrt(1 - a_star) * eps_hat[0]) / math.sqrt(a_star)
    known = d.T @ (math.sqrt(a_0) * cond[0] + math.sqrt(1 - a_0) * z[0])
    expected = d @ torch.cat([known[:2], (d.T @ x0_hat)[2:]])
    out = sampler.sample(constant_denoiser(eps_hat), cond, eps, z[None])
    torch.testing.assert_close(out[0], expected, rtol=1e-12, atol=1e-12)


def test_two_step_teacher_by_hand():
    """S = 2: timesteps 1 and 501; DDIM 501 -> 1 and inpaint at 1, then DDIM 1 -> 0 and inpaint at 0."""
    basis = DCTBasis(2, 3, n_pre=5, dtype=torch.float64)
    sampler = DiffusionSampler.ddim(MotionDiffusion(basis), 2)
    d = dct_matrix(5, torch.float64)
    cond, eps, eps_hat = (torch.randn(1, 5, 2, dtype=torch.float64) for _ in range(3))
    z = torch.randn(2, 1, 5, 2, dtype=torch.float64)
    abar = {t: f((t + 1) / 1000) / f(0) for t in (0, 1, 501)}

    def by_hand(x, t, prev_t, noise):
        x0 = (x - math.sqrt(1 - abar[t]) * eps_hat[0]) / math.sqrt(abar[t])
        moved = math.sqrt(abar[prev_t]) * x0 + math.sqrt(1 - abar[prev_t]) * eps_hat[0]
        known = d.T @ (math.sqrt(abar[prev_t]) * cond[0] + math.sqrt(1 - abar[prev_t]) * noise)
        return d @ torch.cat([known[:2], (d.T @ moved)[2:]])

    expected = by_hand(by_hand(eps[0], 501, 1, z[0, 0]), 1, 0, z[1, 0])
    out = sampler.sample(constant_denoiser(eps_hat), cond, eps, z)
    torch.testing.assert_close(out[0], expected, rtol=1e-12, atol=1e-12)


def sample(sampler: DiffusionSampler, denoiser, x_obs: torch.Tensor, eps: torch.Tensor, generator: torch.Generator):
    """F(x^O, eps) with the inpainting noise drawn from `generator`: (B, t_his, D) -> (B, L, D)."""
    cond = sampler.diffusion.basis.condition(x_obs)
    return sampler.sample(denoiser, cond, eps, sampler.draw_inpaint_noise(eps.shape, generator, eps.device))


def test_inpainting_puts_the_observation_in_the_output():
    """An oracle that denoises towards a window shifted by 1 m everywhere: the sample's future
    follows the oracle, but the inpainting brings its observed frames back to the true ones."""
    basis = DCTBasis(25, 100, dtype=torch.float64)
    diffusion = MotionDiffusion(basis)
    t = torch.arange(125, dtype=torch.float64)[:, None] / 50
    window = torch.sin(t * torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)).unsqueeze(0)  # (1, N, 3)
    shifted = basis.forward(window + 1.0)

    def oracle(x, timestep, cond):
        abar = diffusion.alphas_cumprod[timestep].reshape(-1, 1, 1)
        return (x - abar.sqrt() * shifted) / (1 - abar).sqrt()

    for sampler in (DiffusionSampler.ddim(diffusion, 20), DiffusionSampler.one_step(diffusion, 20)):
        eps = torch.randn(1, 20, 3, dtype=torch.float64)
        motion = basis.inverse(sample(sampler, oracle, window[:, :25], eps, torch.Generator().manual_seed(0)))
        observed_error = (motion - window)[:, :25].abs().mean()
        future_shift = (motion - window)[:, 40:].mean()
        assert observed_error < 0.15, f"{sampler.num_steps} steps: observed frames off by {observed_error:.3f} m"
        assert 0.8 < future_shift < 1.2


def test_teacher_mapping_is_deterministic_bit_for_bit():
    from swiftdiff.models import TransFusionDenoiser

    torch.manual_seed(0)
    model = TransFusionDenoiser(input_feats=6, latent_dim=16, num_layers=3, num_heads=2).eval()
    torch.nn.init.normal_(model.out.weight, std=0.1)
    sampler = DiffusionSampler.ddim(MotionDiffusion(DCTBasis(25, 100)), 20)
    x_obs, eps = torch.randn(4, 25, 6), torch.randn(4, 20, 6)
    with torch.inference_mode():
        first = sample(sampler, model, x_obs, eps, torch.Generator().manual_seed(7))
        second = sample(sampler, model, x_obs, eps, torch.Generator().manual_seed(7))
        other = sample(sampler, model, x_obs, eps, torch.Generator().manual_seed(8))
    assert torch.equal(first, second)
    assert not torch.equal(first, other)  # the inpainting noise really comes from the generator

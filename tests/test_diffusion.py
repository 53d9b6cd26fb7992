import math

import torch

from swiftdiff.dct import DCTBasis, dct_matrix
from swiftdiff.diffusion import DiffusionSampler, MotionDiffusion, cosine_betas, ddim_timesteps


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


def test_oracle_denoiser_recovers_the_window():
    """With the true noise predicted at every step, DDIM + inpainting lands on the window's
    low-pass coefficients, up to the inpainted observation."""
    basis = DCTBasis(25, 100, dtype=torch.float64)
    diffusion = MotionDiffusion(basis)
    t = torch.arange(125, dtype=torch.float64)[:, None] / 50
    window = torch.sin(t * torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)).unsqueeze(0)  # (1, N, 3)
    y0 = basis.forward(window)

    def oracle(x, timestep, cond):
        abar = diffusion.alphas_cumprod[timestep].reshape(-1, 1, 1)
        return (x - abar.sqrt() * y0) / (1 - abar).sqrt()

    for sampler in (DiffusionSampler.ddim(diffusion, 20), DiffusionSampler.one_step(diffusion, 20)):
        out = sampler(
            oracle, window[:, :25], torch.randn(1, 20, 3, dtype=torch.float64), torch.Generator().manual_seed(0)
        )
        future_error = (basis.inverse(out) - basis.inverse(y0))[:, 25:].abs().max()
        assert future_error < 0.05


def test_teacher_mapping_is_deterministic_bit_for_bit():
    from swiftdiff.models import TransFusionDenoiser

    torch.manual_seed(0)
    model = TransFusionDenoiser(input_feats=6, latent_dim=16, num_layers=3, num_heads=2).eval()
    torch.nn.init.normal_(model.out.weight, std=0.1)
    sampler = DiffusionSampler.ddim(MotionDiffusion(DCTBasis(25, 100)), 20)
    x_obs, eps = torch.randn(4, 25, 6), torch.randn(4, 20, 6)
    with torch.inference_mode():
        first = sampler(model, x_obs, eps, torch.Generator().manual_seed(7))
        second = sampler(model, x_obs, eps, torch.Generator().manual_seed(7))
        other = sampler(model, x_obs, eps, torch.Generator().manual_seed(8))
    assert torch.equal(first, second)
    assert not torch.equal(first, other)  # the inpainting noise really comes from the generator

"""DCT-domain diffusion for motion: the cosine schedule, DDIM (eta = 0) with inpainting after every
step, and the one-step prediction of SwiftDiff. The sampler never owns the network: it is handed
a denoiser and calls it.

Notation (paper symbol -> code):
    T = 1000            num_train_steps
    abar_t              alphas_cumprod[t]
    S                   DDIM steps of the teacher: the first S entries of range(0, T, T // S) + 1,
                        as the reference iterates them (that sequence has more when S does not divide T)
    t*                  the single timestep of a one-step model, the last of that whole sequence
    x0_hat              (x_t - sqrt(1 - abar_t) eps_hat) / sqrt(abar_t), the predicted clean sample
    c                   cond, (B, L, D)   the DCT of the LastFrame-padded observation
    eps                 (B, L, D)         the starting noise
    z                   inpaint_noise, (S, B, L, D)  the noise that brings c to each step's level
    F(x^O, eps)         the final inpainted sample, (B, L, D)

The inpainting (eq. 1-2): noise c to level prev_t, take the first t_his frames of its time-domain
motion and the rest from the current sample's, return to the coefficient domain. Drawing z from a
generator the caller seeds is what makes F a deterministic function of its inputs.

An S-step sampler's every step is a DDIM update, the last one from t = 1 to prev_t = 0. A one-step
model's single step is not: it lands on x0_hat itself (no sqrt(1 - abar_0) eps_hat term, about
0.0064 eps_hat) and inpaints once at prev_t = 0, as docs/method.md and the reference evaluation do.
"""

import math
from collections.abc import Callable

import torch

from swiftdiff.dct import DCTBasis
from swiftdiff.errors import SwiftDiffError

Denoiser = Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None], torch.Tensor]

NUM_TRAIN_STEPS = 1000


class ScheduleError(SwiftDiffError, ValueError):
    """A number of sampling steps the schedule cannot run."""


def cosine_betas(num_steps: int = NUM_TRAIN_STEPS, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """beta_i = 1 - f((i + 1) / T) / f(i / T) with f(u) = cos((u + s) / (1 + s) * pi / 2)^2, clipped."""

    def f(u: float) -> float:
        return math.cos((u + s) / (1 + s) * math.pi / 2) ** 2

    betas = [min(1 - f((i + 1) / num_steps) / f(i / num_steps), max_beta) for i in range(num_steps)]
    return torch.tensor(betas, dtype=torch.float64)


def reference_sequence(num_steps: int, num_train_steps: int = NUM_TRAIN_STEPS) -> list[int]:
    """The reference's timestep sequence range(0, T, T // S) + 1: 1, 51, ..., 951 for S = 20, and
    more than S entries where S does not divide T (31, ending at 991, for S = 30)."""
    if not 1 <= num_steps <= num_train_steps:
        raise ScheduleError(f"DDIM steps must lie in [1, {num_train_steps}], got {num_steps}")
    return [t + 1 for t in range(0, num_train_steps, num_train_steps // num_steps)]


def ddim_timesteps(num_steps: int, num_train_steps: int = NUM_TRAIN_STEPS) -> list[int]:
    """The S timesteps an S-step teacher runs, as the reference iterates them (`for i in
    reversed(range(S))` over the sequence): its first S entries, so S = 30 starts at 958, not 991."""
    timesteps = reference_sequence(num_steps, num_train_steps)[:num_steps]
    if timesteps[-1] >= num_train_steps:
        raise ScheduleError(f"{num_steps} DDIM steps would start at t = {timesteps[-1]}, past the schedule's last "
                            f"step {num_train_steps - 1}; choose fewer steps")  # fmt: skip
    return timesteps


def one_step_timestep(teacher_steps: int, num_train_steps: int = NUM_TRAIN_STEPS) -> int:
    """t*, a one-step model's single timestep: the last entry of the teacher's reference sequence
    (951 for S = 20, 981 for S = 50, 991 for S = 30). An S whose sequence ends at T (S = 3: 1, 334,
    667, 1000) has no t* inside the schedule and is refused."""
    last = reference_sequence(teacher_steps, num_train_steps)[-1]
    if last >= num_train_steps:
        raise ScheduleError(
            f"{teacher_steps} DDIM steps: the reference sequence range(0, {num_train_steps}, "
            f"{num_train_steps // teacher_steps}) + 1 ends at t = {last}, past the schedule's last step "
            f"{num_train_steps - 1}, so a one-step model has no t*; choose another number of steps "
            f"(any divisor of {num_train_steps} works)"
        )
    return last


class MotionDiffusion:
    """Schedule, DDIM step and inpainting on one window length; used for training targets,
    S-step sampling and one-step prediction alike."""

    def __init__(self, basis: DCTBasis, num_train_steps: int = NUM_TRAIN_STEPS) -> None:
        self.basis = basis
        self.num_train_steps = num_train_steps
        self.alphas_cumprod = torch.cumprod(1.0 - cosine_betas(num_train_steps), dim=0)  # float64, (T,)
        # The same as Python floats for the steps' scalars: constants, also to a graph export.
        self._abar = self.alphas_cumprod.tolist()

    def to(self, device: torch.device | str) -> "MotionDiffusion":
        return MotionDiffusion(self.basis.to(device), self.num_train_steps)

    def add_noise(self, y0: torch.Tensor, t: torch.Tensor | int, noise: torch.Tensor) -> torch.Tensor:
        """q(y_t | y_0): sqrt(abar_t) y0 + sqrt(1 - abar_t) noise, for one t or one per batch row."""
        if isinstance(t, int):
            abar = self._abar[t]
            return math.sqrt(abar) * y0 + math.sqrt(1 - abar) * noise
        abar = self.alphas_cumprod[t.cpu()].to(y0.device, y0.dtype).reshape(-1, 1, 1)
        return abar.sqrt() * y0 + (1 - abar).sqrt() * noise

    def predict_x0(self, eps_hat: torch.Tensor, x: torch.Tensor, t: int) -> torch.Tensor:
        """x0_hat = (x_t - sqrt(1 - abar_t) eps_hat) / sqrt(abar_t)."""
        abar = self._abar[t]
        return (x - math.sqrt(1 - abar) * eps_hat) / math.sqrt(abar)

    def ddim_update(self, eps_hat: torch.Tensor, x: torch.Tensor, t: int, prev_t: int) -> torch.Tensor:
        """Deterministic DDIM (eta = 0) from t to prev_t."""
        abar_prev = self._abar[prev_t]
        return math.sqrt(abar_prev) * self.predict_x0(eps_hat, x, t) + math.sqrt(1 - abar_prev) * eps_hat

    def inpaint(self, x: torch.Tensor, cond: torch.Tensor, prev_t: int, noise: torch.Tensor) -> torch.Tensor:
        """Replace the observed frames of x by those of c noised to level prev_t (eq. 1-2)."""
        known = self.basis.inverse(self.add_noise(cond, prev_t, noise))  # (B, N, D)
        current = self.basis.inverse(x)
        t_his = self.basis.t_his
        merged = torch.cat([known[:, :t_his], current[:, t_his:]], dim=1)
        return self.basis.forward(merged)

    def step(
        self,
        denoiser: Denoiser,
        x: torch.Tensor,
        t: int,
        prev_t: int,
        cond: torch.Tensor,
        noise: torch.Tensor,
        *,
        to_x0: bool = False,
    ) -> torch.Tensor:
        """One denoising step: predict the noise at t, DDIM to prev_t (or, with to_x0, take x0_hat
        itself), inpaint at prev_t."""
        timestep = torch.full((x.shape[0],), t, dtype=torch.long, device=x.device)
        eps_hat = denoiser(x, timestep, cond)
        denoised = self.predict_x0(eps_hat, x, t) if to_x0 else self.ddim_update(eps_hat, x, t, prev_t)
        return self.inpaint(denoised, cond, prev_t, noise)


class DiffusionSampler:
    """F(x^O, eps): a fixed sequence of steps of one `MotionDiffusion`.

    `DiffusionSampler.ddim(diffusion, S)` is the S-step teacher; `DiffusionSampler.one_step(diffusion, S)`
    runs a one-step model at t* = the last timestep of the S-step sequence, straight to x0_hat
    (`lands_on_x0`), inpainted at prev_t = 0.
    """

    def __init__(self, diffusion: MotionDiffusion, timesteps: list[int], *, lands_on_x0: bool = False) -> None:
        self.diffusion = diffusion
        self.timesteps = list(timesteps)
        self.prev_timesteps = [0, *self.timesteps[:-1]]
        self.lands_on_x0 = lands_on_x0

    @classmethod
    def ddim(cls, diffusion: MotionDiffusion, num_steps: int) -> "DiffusionSampler":
        return cls(diffusion, ddim_timesteps(num_steps, diffusion.num_train_steps))

    @classmethod
    def one_step(cls, diffusion: MotionDiffusion, teacher_steps: int) -> "DiffusionSampler":
        return cls(diffusion, [one_step_timestep(teacher_steps, diffusion.num_train_steps)], lands_on_x0=True)

    @property
    def num_steps(self) -> int:
        return len(self.timesteps)

    def draw_inpaint_noise(self, shape: torch.Size, generator: torch.Generator, device: torch.device) -> torch.Tensor:
        """(S, B, L, D) drawn on the CPU from the caller's generator, so every device gets the same."""
        return torch.randn((self.num_steps, *shape), generator=generator, dtype=torch.float32).to(device)

    def sample(
        self, denoiser: Denoiser, cond: torch.Tensor, eps: torch.Tensor, inpaint_noise: torch.Tensor
    ) -> torch.Tensor:
        """Run every step from eps; inpaint_noise[k] serves the k-th step run (the last one reaches 0)."""
        x = eps
        for k, i in enumerate(reversed(range(self.num_steps))):
            t, prev_t = self.timesteps[i], self.prev_timesteps[i]
            x = self.diffusion.step(denoiser, x, t, prev_t, cond, inpaint_noise[k], to_x0=self.lands_on_x0 and i == 0)
        return x


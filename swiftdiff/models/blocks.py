"""Pieces both denoisers share."""

import math

import torch
from torch import nn

NUM_TOKENS = 21  # one condition (+ time) token and n_pre = 20 coefficient tokens


class SqueezeExcitation(nn.Module):
    """Rescales each token by a gate computed from every token's channel mean.

    (B, 21, D) -> (B, 21, D): mean over D -> Linear(21 -> 5) -> ReLU -> Linear(5 -> 21) -> sigmoid.
    """

    def __init__(self, *, num_tokens: int = NUM_TOKENS, reduction: int = 4) -> None:
        super().__init__()
        self.excitation = nn.Sequential(
            nn.Linear(num_tokens, num_tokens // reduction, bias=False),
            nn.ReLU(inplace=True),
            nn.Linear(num_tokens // reduction, num_tokens, bias=False),
            nn.Sigmoid(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = self.excitation(x.mean(dim=-1))  # (B, 21)
        return x * gate.unsqueeze(-1)


def zero_init(module: nn.Linear) -> nn.Linear:
    """Start a residual branch or output head at zero, as the reference does."""
    nn.init.zeros_(module.weight)
    if module.bias is not None:
        nn.init.zeros_(module.bias)
    return module


def timestep_embedding(timesteps: torch.Tensor, dim: int, max_period: float = 10_000.0) -> torch.Tensor:
    """Sinusoidal embedding (B,) -> (B, dim): cosines then sines of geometric frequencies."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=timesteps.device) / half)
    args = timesteps[:, None].float() * freqs[None]
    embedding = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        embedding = torch.cat([embedding, torch.zeros_like(embedding[:, :1])], dim=-1)
    return embedding

"""TransFusion's denoiser: a transformer over one condition token and 20 DCT-coefficient tokens,
with squeeze-excitation before every attention and U-Net-like long skips.

Shapes:
    x, cond   (B, L, D_in)  noisy coefficients and condition, L = n_pre = 20, D_in = 3J
    t         (B,)          integer timesteps
    tokens    (B, 21, D)    D = latent_dim
    returns   (B, L, D_in)  predicted noise

State-dict keys and shapes equal the reference implementation's, so released checkpoints load
with strict=True (tests/models/reference/ holds its listing).
"""

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional

from swiftdiff.models.blocks import NUM_TOKENS, SqueezeExcitation, timestep_embedding, zero_init


class SelfAttention(nn.Module):
    """Pre-LN multi-head self-attention with bias-free q, k, v sharing one LayerNorm, no output
    projection, and a residual connection."""

    def __init__(self, *, latent_dim: int, num_heads: int, dropout: float) -> None:
        super().__init__()
        if latent_dim % num_heads:
            raise ValueError(f"latent_dim {latent_dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.norm = nn.LayerNorm(latent_dim)
        self.query = nn.Linear(latent_dim, latent_dim, bias=False)
        self.key = nn.Linear(latent_dim, latent_dim, bias=False)
        self.value = nn.Linear(latent_dim, latent_dim, bias=False)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, tokens, dim = x.shape
        heads = self.num_heads
        h = self.norm(x)
        q = self.query(h).view(batch, tokens, heads, -1).transpose(1, 2)  # (B, H, N, D/H)
        k = self.key(h).view(batch, tokens, heads, -1).transpose(1, 2)
        v = self.value(h).view(batch, tokens, heads, -1).transpose(1, 2)
        weights = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(dim // heads), dim=-1)  # (B, H, N, N)
        y = (self.dropout(weights) @ v).transpose(1, 2).reshape(batch, tokens, dim)
        return x + y


class FeedForward(nn.Module):
    """Pre-LN D -> ff_size -> D with GELU and dropout; the second linear starts at zero."""

    def __init__(self, *, latent_dim: int, ff_size: int, dropout: float) -> None:
        super().__init__()
        self.linear1 = nn.Linear(latent_dim, ff_size)
        self.linear2 = zero_init(nn.Linear(ff_size, latent_dim))
        self.norm = nn.LayerNorm(latent_dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.linear2(self.dropout(functional.gelu(self.linear1(self.norm(x)))))


class TransformerBlock(nn.Module):
    """x + SE(x), then attention, then the feed-forward; out-blocks first merge the long skip."""

    def __init__(self, *, latent_dim: int, num_heads: int, ff_size: int, dropout: float, skip: bool) -> None:
        super().__init__()
        if skip:
            self.skip_linear = nn.Linear(2 * latent_dim, latent_dim)
        self.sa_block = SelfAttention(latent_dim=latent_dim, num_heads=num_heads, dropout=dropout)
        self.ffn = FeedForward(latent_dim=latent_dim, ff_size=ff_size, dropout=dropout)
        self.se = SqueezeExcitation()

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None = None) -> torch.Tensor:
        if skip is not None:
            x = self.skip_linear(torch.cat([x, skip], dim=-1))
        x = x + self.se(x)
        return self.ffn(self.sa_block(x))


@dataclass(frozen=True)
class TransFusionConfig:
    """What a checkpoint stores to rebuild a TransFusion denoiser."""

    input_feats: int  # 3J
    num_frames: int = 20  # the reference's name for L, the number of DCT coefficients (not frames)
    latent_dim: int = 512
    num_layers: int = 9
    num_heads: int = 8
    ff_size: int = 1024
    dropout: float = 0.2


class TransFusionDenoiser(nn.Module):
    def __init__(
        self,
        *,
        input_feats: int,
        num_frames: int = 20,
        latent_dim: int = 512,
        num_layers: int = 9,
        num_heads: int = 8,
        ff_size: int = 1024,
        dropout: float = 0.2,
    ) -> None:
        super().__init__()
        if num_frames + 1 != NUM_TOKENS:
            raise ValueError(f"the denoiser works on {NUM_TOKENS - 1} coefficients, got num_frames={num_frames}")
        self.config = TransFusionConfig(input_feats, num_frames, latent_dim, num_layers, num_heads, ff_size, dropout)
        self.input_feats, self.num_frames, self.latent_dim = input_feats, num_frames, latent_dim
        self.sequence_embedding = nn.Parameter(torch.randn(num_frames + 2, latent_dim))
        self.joint_embed = nn.Linear(input_feats, latent_dim)
        self.cond_embed = nn.Linear(input_feats * num_frames, latent_dim)
        self.time_embed = nn.Sequential(nn.Linear(latent_dim, latent_dim), nn.SiLU(), nn.Linear(latent_dim, latent_dim))
        block = dict(latent_dim=latent_dim, num_heads=num_heads, ff_size=ff_size, dropout=dropout)
        self.in_blocks = nn.ModuleList(TransformerBlock(**block, skip=False) for _ in range(num_layers // 2))
        self.mid_block = TransformerBlock(**block, skip=False)
        self.out_blocks = nn.ModuleList(TransformerBlock(**block, skip=True) for _ in range(num_layers // 2))
        self.out = zero_init(nn.Linear(latent_dim, input_feats))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
        """cond=None is the dropped condition of training (the token carries only the time)."""
        token = self.time_embed(timestep_embedding(t, self.latent_dim))  # (B, D)
        if cond is not None:
            token = token + self.cond_embed(cond.reshape(cond.shape[0], -1))
        h = torch.cat([token.unsqueeze(1), self.joint_embed(x)], dim=1)  # (B, 21, D)
        h = h + self.sequence_embedding[: h.shape[1]]
        skips = []
        for block in self.in_blocks:
            h = block(h)
            skips.append(h)
        h = self.mid_block(h)
        for block in self.out_blocks:
            h = block(h, skips.pop())
        return self.out(h[:, 1:])

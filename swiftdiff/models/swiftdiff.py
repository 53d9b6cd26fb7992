"""SwiftDiff's denoiser: an MLP-mixer over one condition token and 20 DCT-coefficient tokens, with
no attention, no time embedding and no positional embedding (it is only ever run at one timestep).

Shapes:
    x, cond   (B, L, D_in)  noisy coefficients and condition, L = n_pre = 20, D_in = 3J
    t         (B,)          accepted and ignored
    tokens    (B, 21, D)    D = latent_dim
    returns   (B, L, D_in)  predicted noise

State-dict keys and shapes equal the reference implementation's
(tests/models/reference/ holds its listing).
"""

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional

from swiftdiff.models.blocks import NUM_TOKENS, SqueezeExcitation, zero_init


class MLP(nn.Module):
    def __init__(self, *, dim: int, dropout: float) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, dim)
        self.fc2 = nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(self.fc2(self.dropout(functional.gelu(self.fc1(x)))))


class MixerBlock(nn.Module):
    """y = SE(token_mix(LN1(x))), x = x + y; then y = SE(channel_mix(LN2(x))), x = x + y."""

    def __init__(self, *, latent_dim: int, dropout: float) -> None:
        super().__init__()
        self.mlp_block_token_mixing = MLP(dim=NUM_TOKENS, dropout=dropout)
        self.mlp_block_channel_mixing = MLP(dim=latent_dim, dropout=dropout)
        self.se = SqueezeExcitation()
        self.LN1 = nn.LayerNorm(latent_dim)
        self.LN2 = nn.LayerNorm(latent_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.mlp_block_token_mixing(self.LN1(x).transpose(1, 2)).transpose(1, 2)  # mixes the 21 tokens
        x = x + self.se(y)
        y = self.mlp_block_channel_mixing(self.LN2(x))
        return x + self.se(y)


@dataclass(frozen=True)
class SwiftDiffConfig:
    """What a checkpoint stores to rebuild a SwiftDiff MLP."""

    input_feats: int  # 3J
    num_frames: int = 20  # the reference's name for L, the number of DCT coefficients (not frames)
    latent_dim: int = 768
    num_layers: int = 12
    dropout: float = 0.0


class SwiftDiffDenoiser(nn.Module):
    def __init__(
        self,
        *,
        input_feats: int,
        num_frames: int = 20,
        latent_dim: int = 768,
        num_layers: int = 12,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        if num_frames + 1 != NUM_TOKENS:
            raise ValueError(f"the denoiser works on {NUM_TOKENS - 1} coefficients, got num_frames={num_frames}")
        self.config = SwiftDiffConfig(input_feats, num_frames, latent_dim, num_layers, dropout)
        self.input_feats, self.num_frames, self.latent_dim = input_feats, num_frames, latent_dim
        self.joint_embed = nn.Linear(input_feats, latent_dim)
        self.cond_embed = nn.Linear(input_feats * num_frames, latent_dim)
        self.blocks = nn.ModuleList(MixerBlock(latent_dim=latent_dim, dropout=dropout) for _ in range(num_layers))
        self.out = zero_init(nn.Linear(latent_dim, input_feats))

    def forward(self, x: torch.Tensor, t: torch.Tensor | None, cond: torch.Tensor) -> torch.Tensor:
        token = self.cond_embed(cond.reshape(cond.shape[0], -1)).unsqueeze(1)  # (B, 1, D)
        h = torch.cat([token, self.joint_embed(x)], dim=1)  # (B, 21, D)
        for block in self.blocks:
            h = block(h)
        return self.out(h[:, 1:])

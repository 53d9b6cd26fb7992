"""SwiftDiff's denoiser packed for inference on the CPU: the function of `SwiftDiffDenoiser`, built
once from a trained one and scripted by the predictor.

What makes it faster than the module (benchmarks/RESULTS.md):
- the channel-mixing weights are reordered once into oneDNN's blocked layout, with the GELU fused
  into the first product where the CPU has AVX-512 (on AVX2-only CPUs oneDNN's fused GELU costs
  more than the product saves: there the GELU runs after it, `gelu_fuses`);
- token mixing is a batched product of the 21x21 weights with the (21, D) tokens, instead of two
  transposed copies around a Linear;
- the squeeze-excitation gate is applied inside the residual add (one `addcmul`);
- the embeddings and the output projection are oneDNN's packed products too, in float32.

With `precision="bfloat16"` the channel-mixing products (almost all of the arithmetic) run in
bfloat16 with float32 accumulation, on AMX or AVX-512 BF16 where the CPU has them; the residual
stream, the layer norms, token mixing and the gates stay float32, so the output of the paper's
10 x 768 moves by about 2e-3 of its size, where the whole network in bfloat16 moves it by 1e-2
(tests/models/test_packed.py).

Shapes as in swiftdiff/models/swiftdiff.py:
    h         (B, 21, D)    the residual stream
    z         (B * 21, D)   a normalised stream as the channel-mixing products take it
"""

import torch
from torch import nn
from torch.nn import functional

from swiftdiff.device import PRECISIONS
from swiftdiff.models.swiftdiff import MixerBlock, SwiftDiffDenoiser

# How a trained network may run: float32 reproduces the module, bfloat16 products are faster where
# the CPU has AMX or AVX-512 BF16.


def packing_available(precision: str) -> bool:
    """oneDNN is in every x86 build of torch; bfloat16 products need AVX-512 (AMX makes them fast)."""
    if not torch.backends.mkldnn.is_available():
        return False
    return precision == "float32" or torch.ops.mkldnn._is_mkldnn_bf16_supported()


def gelu_fuses() -> bool:
    """Whether to fuse oneDNN's GELU post-op into the first channel product: kept where the CPU has
    AVX-512, the form the packed path was built and measured with on AMX Xeons (not re-measured
    there without it); on an AVX2-only EPYC it made the whole packed network 1.14x slower at K = 10
    and 50 than the GELU after the product (benchmarks/RESULTS.md, "The packed path on AVX2")."""
    return torch.backends.cpu.get_cpu_capability() == "AVX512"


def _constant(tensor: torch.Tensor) -> torch.Tensor:
    return tensor.detach().clone()


def _packed(linear: nn.Linear, precision: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """The weight reordered into oneDNN's blocked layout, and the bias, both copies in `precision`."""
    weight = torch.ops.mkldnn._reorder_linear_weight(linear.weight.detach().to(precision, copy=True))
    return weight, linear.bias.detach().to(precision, copy=True)


class PackedMixerBlock(nn.Module):
    def __init__(self, block: MixerBlock, precision: torch.dtype, fuse_gelu: bool) -> None:
        super().__init__()
        token, channel, gate = block.mlp_block_token_mixing, block.mlp_block_channel_mixing, block.se.excitation
        self.dim = block.LN1.normalized_shape[0]
        self.eps = block.LN1.eps
        self.low_precision = precision != torch.float32
        self.fuse_gelu = fuse_gelu
        self.norm1_weight, self.norm1_bias = _constant(block.LN1.weight), _constant(block.LN1.bias)
        self.norm2_weight, self.norm2_bias = _constant(block.LN2.weight), _constant(block.LN2.bias)
        self.token1_weight, self.token1_bias = _constant(token.fc1.weight), _constant(token.fc1.bias[:, None])
        self.token2_weight, self.token2_bias = _constant(token.fc2.weight), _constant(token.fc2.bias[:, None])
        self.channel1_weight, self.channel1_bias = _packed(channel.fc1, precision)
        self.channel2_weight, self.channel2_bias = _packed(channel.fc2, precision)
        self.squeeze_weight, self.excite_weight = _constant(gate[0].weight), _constant(gate[2].weight)

    def gate(self, y: torch.Tensor) -> torch.Tensor:
        squeezed = torch.relu(functional.linear(y.mean(dim=-1), self.squeeze_weight))  # (B, 5)
        return torch.sigmoid(functional.linear(squeezed, self.excite_weight)).unsqueeze(-1)  # (B, 21, 1)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        z = functional.layer_norm(h, [self.dim], self.norm1_weight, self.norm1_bias, self.eps)
        y = torch.matmul(self.token1_weight, z).add_(self.token1_bias)  # mixes the 21 tokens
        y = torch.matmul(self.token2_weight, functional.gelu(y)).add_(self.token2_bias)
        h = torch.addcmul(h, y, self.gate(y))
        y = self.mix_channels(functional.layer_norm(h, [self.dim], self.norm2_weight, self.norm2_bias, self.eps))
        return torch.addcmul(h, y, self.gate(y))

    def mix_channels(self, z: torch.Tensor) -> torch.Tensor:
        """(B, 21, D) normalised -> the channel MLP's output (B, 21, D), float32."""
        batch = z.shape[0]
        z = z.reshape(-1, self.dim)
        if self.low_precision:
            z = z.to(torch.bfloat16)
        if self.fuse_gelu:
            y = torch.ops.mkldnn._linear_pointwise(z, self.channel1_weight, self.channel1_bias, "gelu", [], "none")
        else:
            y = functional.gelu(_linear(z, self.channel1_weight, self.channel1_bias))
        y = _linear(y, self.channel2_weight, self.channel2_bias)
        return y.reshape(batch, -1, self.dim).float()


class PackedSwiftDiff(nn.Module):
    """(x, t, cond) -> predicted noise, as `SwiftDiffDenoiser.forward`; inference only."""

    def __init__(self, model: SwiftDiffDenoiser, *, precision: str = "float32", fuse_gelu: bool | None = None) -> None:
        super().__init__()
        if precision not in PRECISIONS:
            raise ValueError(f"unknown precision {precision!r} (use {' or '.join(PRECISIONS)})")
        self.dim = model.latent_dim
        self.cond_weight, self.cond_bias = _packed(model.cond_embed, torch.float32)
        self.joint_weight, self.joint_bias = _packed(model.joint_embed, torch.float32)
        self.out_weight, self.out_bias = _packed(model.out, torch.float32)
        fuse_gelu = gelu_fuses() if fuse_gelu is None else fuse_gelu
        self.blocks = nn.ModuleList(
            PackedMixerBlock(block, getattr(torch, precision), fuse_gelu) for block in model.blocks
        )

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.embed(x, cond)
        for block in self.blocks:
            h = block(h)
        return self.project(h)

    def embed(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """The residual stream (B, 21, D): the condition's token, then the 20 coefficients'."""
        batch = x.shape[0]
        token = _linear(cond.reshape(batch, -1), self.cond_weight, self.cond_bias).unsqueeze(1)
        coefficients = _linear(x.reshape(-1, x.shape[-1]), self.joint_weight, self.joint_bias)
        return torch.cat([token, coefficients.reshape(batch, -1, self.dim)], dim=1)

    def project(self, h: torch.Tensor) -> torch.Tensor:
        """Every token projected (the condition's too: one row in 21, and h stays one contiguous
        matrix), then the 20 coefficients' kept."""
        out = _linear(h.reshape(-1, self.dim), self.out_weight, self.out_bias)
        return out.reshape(h.shape[0], h.shape[1], -1)[:, 1:].contiguous()


def _linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """x (rows, in) through a weight `_packed` reordered: oneDNN's product (MKL's took 1.6-3.2x as
    long for the embeddings and the projection at K = 10 and 50 on an AMD EPYC, 2026-12-24)."""
    return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "none", [], "")

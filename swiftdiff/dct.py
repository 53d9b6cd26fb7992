"""Discrete cosine transform of motion windows, as TransFusion uses it.

Notation (docs/method.md):
    N      frames in a window, t_his + t_pred
    L      kept coefficients, n_pre = 20
    D      features per frame, 3J

    x      (..., N, D)   motion in the time domain
    y      (..., L, D)   its first L DCT-II coefficients, y = DCT[:L] @ x
    x_obs  (..., t_his, D) observed frames
    c      (..., L, D)   condition, DCT[:L] @ pad(x_obs) with the LastFrame padding
"""

import math

import torch

N_PRE = 20


def dct_matrix(n: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The orthonormal DCT-II matrix (n, n): row k is w_k cos(pi (i + 1/2) k / n)."""
    if n < 1:
        raise ValueError(f"DCT size must be positive, got {n}")
    k = torch.arange(n, dtype=torch.float64)[:, None]
    i = torch.arange(n, dtype=torch.float64)[None, :]
    weights = torch.full((n, 1), math.sqrt(2.0 / n), dtype=torch.float64)
    weights[0] = math.sqrt(1.0 / n)
    return (weights * torch.cos(math.pi * (i + 0.5) * k / n)).to(dtype)


def idct_matrix(n: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The inverse of `dct_matrix(n)`, which is its transpose because the basis is orthonormal."""
    return dct_matrix(n, torch.float64).T.contiguous().to(dtype)


def pad_last_frame(x_obs: torch.Tensor, t_pred: int) -> torch.Tensor:
    """(..., t_his, D) -> (..., t_his + t_pred, D): the last observed frame repeated over the future."""
    last = x_obs[..., -1:, :]
    return torch.cat([x_obs, last.expand(*last.shape[:-2], t_pred, last.shape[-1])], dim=-2)


class DCTBasis:
    """The truncated DCT of one window length, built once and reused on every call.

    `forward` keeps the first `n_pre` coefficients, `inverse` maps them back to N frames, and
    `condition` is the LastFrame-padded observation in the coefficient domain.
    """

    def __init__(
        self,
        t_his: int,
        t_pred: int,
        n_pre: int = N_PRE,
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        n_frames = t_his + t_pred
        if not 1 <= n_pre <= n_frames:
            raise ValueError(f"n_pre must lie in [1, {n_frames}], got {n_pre}")
        self.t_his, self.t_pred, self.n_pre = t_his, t_pred, n_pre
        full = dct_matrix(n_frames, torch.float64)
        self.dct = full[:n_pre].to(device=device, dtype=dtype)  # (L, N)
        self.idct = full.T[:, :n_pre].contiguous().to(device=device, dtype=dtype)  # (N, L)
        self.future_weight = full[:n_pre, t_his:].sum(dim=1, keepdim=True).to(device=device, dtype=dtype)

    @property
    def n_frames(self) -> int:
        return self.t_his + self.t_pred

    def to(self, device: torch.device | str, dtype: torch.dtype | None = None) -> "DCTBasis":
        return DCTBasis(self.t_his, self.t_pred, self.n_pre, device=device, dtype=dtype or self.dct.dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., N, D) -> (..., L, D)."""
        return torch.matmul(self.dct, x)

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        """(..., L, D) -> (..., N, D); exact on signals that lie in the span of the kept rows."""
        return torch.matmul(self.idct, y)

    def condition(self, x_obs: torch.Tensor) -> torch.Tensor:
        """(..., t_his, D) -> (..., L, D), c = DCT[:L] @ pad(x_obs).

        The padding repeats the last frame, so the product splits into the observed columns plus
        the last frame times the sum of the future columns: no padded copy is built.
        """
        observed = torch.matmul(self.dct[:, : self.t_his], x_obs)
        return observed + self.future_weight * x_obs[..., -1:, :]  # future_weight: (L, 1)

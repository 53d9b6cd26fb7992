"""The paper's accuracy and diversity metrics, with the reference (DLow / TransFusion) conventions.

Notation:
    K   predictions per observation
    M   members of the multimodal ground truth
    T   predicted frames, t_pred
    D   features per frame, 3J (metres)

    pred      (K, T, D)
    gt        (T, D)
    gt_multi  (M, T, D)

A distance at a frame is the L2 norm over the whole D-vector. ADE averages it over frames, FDE takes
the last frame. The MM- variants do the same against every member of gt_multi and average over the
members. -B / -M / -W reduce over the K samples with min / median / max before any averaging; the
median is torch.median's, which for even K is the lower of the two middle values. APD is the mean
L2 distance between all pairs of flattened predictions (0 for K = 1).
"""

from collections.abc import Iterable

import numpy as np
import torch

METRIC_NAMES = (
    "APD",
    "ADE-B", "ADE-M", "ADE-W",
    "FDE-B", "FDE-M", "FDE-W",
    "MMADE-B", "MMADE-M", "MMADE-W",
    "MMFDE-B", "MMFDE-M", "MMFDE-W",
)  # fmt: skip

ArrayLike = np.ndarray | torch.Tensor


def _as_float64(a: ArrayLike, name: str, ndim: int) -> torch.Tensor:
    t = torch.as_tensor(a).detach().to("cpu", torch.float64)
    if t.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {tuple(t.shape)}")
    return t


def _best_median_worst(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Reduce over the sample axis 0: (K, ...) -> three (...) tensors."""
    return values.min(dim=0).values, values.median(dim=0).values, values.max(dim=0).values


def compute_all_metrics(pred: ArrayLike, gt: ArrayLike, gt_multi: ArrayLike) -> dict[str, float]:
    """All 13 metrics of one observation; see the module docstring for shapes and conventions."""
    pred = _as_float64(pred, "pred", 3)
    gt = _as_float64(gt, "gt", 2)
    gt_multi = _as_float64(gt_multi, "gt_multi", 3)
    if pred.shape[1:] != gt.shape or gt_multi.shape[1:] != gt.shape:
        raise ValueError(
            f"shapes disagree: pred {tuple(pred.shape)}, gt {tuple(gt.shape)}, gt_multi {tuple(gt_multi.shape)}"
        )
    if gt_multi.shape[0] == 0:
        raise ValueError("gt_multi needs at least one member")

    k = pred.shape[0]
    apd = torch.pdist(pred.reshape(k, -1)).mean().item() if k > 1 else 0.0

    dist = torch.linalg.vector_norm(pred - gt, dim=-1)  # (K, T)
    # frame by frame, each prediction against each member: the differences one at a time, not as a
    # (K, M, T, D) tensor (33 MB a window at K = 50, M = 17, T = 100: allocating it was most of the time)
    by_frame = torch.cdist(pred.transpose(0, 1), gt_multi.transpose(0, 1), compute_mode="donot_use_mm_for_euclid_dist")
    dist_multi = by_frame.permute(1, 2, 0)  # (K, M, T)

    metrics = {"APD": apd}
    for prefix, per_sample in (
        ("ADE", dist.mean(dim=-1)),  # (K,)
        ("FDE", dist[:, -1]),
        ("MMADE", dist_multi.mean(dim=-1)),  # (K, M)
        ("MMFDE", dist_multi[:, :, -1]),
    ):
        best, median, worst = _best_median_worst(per_sample)
        metrics[f"{prefix}-B"] = best.mean().item()
        metrics[f"{prefix}-M"] = median.mean().item()
        metrics[f"{prefix}-W"] = worst.mean().item()
    return {name: metrics[name] for name in METRIC_NAMES}


class MetricAverager:
    """Running mean of `compute_all_metrics` over the windows of a test set."""

    def __init__(self) -> None:
        self._sums = dict.fromkeys(METRIC_NAMES, 0.0)
        self.count = 0

    def update(self, pred: ArrayLike, gt: ArrayLike, gt_multi: ArrayLike) -> dict[str, float]:
        window = compute_all_metrics(pred, gt, gt_multi)
        for name, value in window.items():
            self._sums[name] += value
        self.count += 1
        return window

    def mean(self) -> dict[str, float]:
        if self.count == 0:
            raise ValueError("no windows were added")
        return {name: total / self.count for name, total in self._sums.items()}


def average_metrics(windows: Iterable[tuple[ArrayLike, ArrayLike, ArrayLike]]) -> dict[str, float]:
    """Mean of every metric over (pred, gt, gt_multi) triples, one per test window."""
    averager = MetricAverager()
    for pred, gt, gt_multi in windows:
        averager.update(pred, gt, gt_multi)
    return averager.mean()

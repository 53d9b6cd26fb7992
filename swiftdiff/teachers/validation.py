"""The validation sets students are scored on (eq. 10-12): M pairs (x^O_m, eps_m, the inpainting
noise) with the one-step teacher's outputs F_t on them, and its Acc_t, best-of-K on every window.

A study's set spreads its M pairs evenly over all V validation windows in file order (pair m
observes window floor(m V / M)), so that M < V pairs still see every subject and sequence instead
of the first M windows (one subject, where the split holds out whole subjects). It is named by its
own key (M, K, seed, the selection) and cached in the teacher's entry under `validation/`: a study
asking for another M or K makes a set in seconds and never trains stage 1 again.

Shapes: V windows of N = t_his + t_pred frames, D = 3J features, L = 20 coefficients.
"""

import contextlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from swiftdiff.checkpoint import CheckpointError, check_digest, read_torch_file, save_torch_file
from swiftdiff.host_gate import OPEN, Gate
from swiftdiff.prediction import Predictor, best_of_k_ade, outputs_on_pairs
from swiftdiff.teachers.keys import content_key

SPREAD = "spread over every window"  # how a study's pairs are chosen (the entry's validation.pt took the first M)
FOLDER = "validation"


@dataclass(frozen=True)
class ValidationSet:
    x_obs: torch.Tensor  # (M, t_his, D)
    eps: torch.Tensor  # (M, L, D)
    inpaint_noise: torch.Tensor  # (1, M, L, D), the one-step models' single inpainting
    teacher_outputs: torch.Tensor  # (M, L, D), F_t
    windows: torch.Tensor  # (V, N, D), the validation windows Acc is measured on
    acc_samples: int  # K of the best-of-K ADE
    acc_seed: int
    acc_teacher: float | None = None  # Acc_t with this K (absent from the sets entries were built with)


def spread_windows(pairs: int, windows: int) -> np.ndarray:
    """The window each of `pairs` pairs observes: floor(m V / M) for m = 0 .. M - 1, evenly spaced
    over all V windows from the first, each taken floor(M / V) or ceil(M / V) times where M > V."""
    return (np.arange(pairs) * windows) // pairs


def first_windows(pairs: int, windows: int) -> np.ndarray:
    """The windows the entry's own validation set observes: the first M, cycled where M > V."""
    return np.arange(pairs) % windows


def make_validation_set(
    one_step: Predictor, windows: torch.Tensor, *, pairs: int, acc_samples: int, seed: int,
    select=spread_windows, gate: Gate = OPEN,
) -> ValidationSet:  # fmt: skip
    """The pairs of eq. 10-11 on the windows `select` picks from `windows` (V, N, D), the teacher's
    outputs F_t (M, L, D) on them, and its Acc_t (eq. 12) with K = `acc_samples` on all V windows."""
    generator = torch.Generator().manual_seed(seed)
    t_his = one_step.config.t_his
    x_obs = windows[torch.from_numpy(select(pairs, len(windows))), :t_his]  # (M, t_his, D)
    eps = torch.randn(one_step.coefficient_shape(pairs), generator=generator)  # (M, L, D)
    noise = one_step.sampler.draw_inpaint_noise(eps.shape, generator, torch.device("cpu"))  # (1, M, L, D)
    acc = best_of_k_ade(one_step, windows.numpy(), samples=acc_samples, seed=seed + 1, gate=gate)
    return ValidationSet(
        x_obs=x_obs, eps=eps, inpaint_noise=noise, windows=windows, acc_samples=acc_samples, acc_seed=seed + 1,
        teacher_outputs=outputs_on_pairs(one_step, x_obs, eps, noise, gate=gate), acc_teacher=acc,
    )  # fmt: skip


def validation_key(pairs: int, acc_samples: int, seed: int) -> str:
    return content_key("validation", SPREAD, pairs, acc_samples, seed)


def study_validation(
    entry: Path, one_step: Predictor, windows: torch.Tensor, *, pairs: int, acc_samples: int, seed: int,
    gate: Gate = OPEN, keep: bool = True,
) -> ValidationSet:  # fmt: skip
    """The spread validation set of (M, K, seed) from the entry folder `entry`, made and kept there
    first where it is missing or damaged; with keep=False (a bundled entry inside the package), or
    where the entry cannot be written (a read-only shared home), made for this process alone."""
    path = entry / FOLDER / f"{validation_key(pairs, acc_samples, seed)}.pt"
    if path.is_file():
        try:
            saved = read_torch_file(path, "validation set")
            check_digest(path, saved, "validation set")
            return ValidationSet(**{key: value for key, value in saved.items() if key != "digest"})
        except (CheckpointError, TypeError):
            pass  # made again below, and written over
    made = make_validation_set(one_step, windows, pairs=pairs, acc_samples=acc_samples, seed=seed, gate=gate)
    if keep:
        with contextlib.suppress(OSError):
            save_torch_file(path, asdict(made))
    return made

"""The quantities the search scores a student by (paper eq. 10-14).

Shapes: F_t, F_s are (M, L, D), the teacher's and the student's outputs on the M cached
validation pairs (x^O_m, eps_m); a norm is over all L x D elements of one pair.
"""

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the tensors come from the caller: the objectives' module stays light for the CLI
    import torch


def distillation_mse(f_teacher: "torch.Tensor", f_student: "torch.Tensor") -> float:
    """Eq. 10: (1/M) sum_m ||F_t - F_s||^2."""
    return (f_teacher - f_student).double().pow(2).flatten(1).sum(dim=1).mean().item()


def error_ratio(f_teacher: "torch.Tensor", f_student: "torch.Tensor") -> float:
    """Eq. 11: (1/M) sum_m ||F_t - F_s|| / ||F_t||."""
    difference = (f_teacher - f_student).double().flatten(1).square().sum(dim=1).sqrt()
    return (difference / f_teacher.double().flatten(1).square().sum(dim=1).sqrt()).mean().item()


def relative_change(student: float, teacher: float) -> float:
    """Eq. 12 and 13: (student - teacher) / teacher, for Acc (best-of-K ADE) and Time."""
    if teacher <= 0:
        raise ValueError(f"the teacher's value must be positive, got {teacher}")
    return (student - teacher) / teacher


@dataclass(frozen=True)
class Weights:
    """a, b, c of eq. 14; the paper's by default."""

    a: float = 15.0
    b: float = 15.0
    c: float = 1.0


def balance(ratio_err: float, ratio_acc: float, ratio_inf: float, weights: Weights = Weights()) -> float:
    """Eq. 14: a Ratio_err + b Ratio_acc + c Ratio_inf, with the paper's a = b = 15, c = 1 by default."""
    return weights.a * ratio_err + weights.b * ratio_acc + weights.c * ratio_inf


def soften_above(value: float, ceiling: float, floor: float) -> float:
    """A trial's value as the search sees it: itself up to `ceiling` (what predicting the last
    observed pose scores), squashed above it into a band one tenth of the way from the floor to
    the ceiling wide: ceiling + w tanh((value - ceiling) / w), w = (ceiling - floor) / 10.

    The map never reverses an order (far above the band it saturates and exploded students tie) and
    is continuous with slope 1 at the ceiling. A student worse than holding the last pose is a
    failure of its configuration that the GP should learn to avoid, so it lands in [ceiling,
    ceiling + w], never far enough out (an exploded student scores 1e4 where the others lie within
    2-5) to stretch the scale the GP standardises every value by. `floor` is the least value the
    objective can take (0 for eq. 10-11, -(b + c) for eq. 14)."""
    if not ceiling > floor:
        raise ValueError(f"the ceiling {ceiling} must lie above the floor {floor}")
    if value <= ceiling:
        return value
    width = (ceiling - floor) / 10
    return ceiling + width * math.tanh((value - ceiling) / width)

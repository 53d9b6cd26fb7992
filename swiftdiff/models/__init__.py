"""The two denoisers: TransFusion (teacher and one-step TransFusion) and the SwiftDiff MLP."""

from torch import nn

from swiftdiff.models.swiftdiff import SwiftDiffDenoiser
from swiftdiff.models.transfusion import TransFusionDenoiser

__all__ = ["DENOISERS", "SwiftDiffDenoiser", "TransFusionDenoiser", "build_denoiser", "parameter_count"]

DENOISERS = {"transfusion": TransFusionDenoiser, "swiftdiff": SwiftDiffDenoiser}


def build_denoiser(kind: str, **kwargs: object) -> nn.Module:
    return DENOISERS[kind](**kwargs)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())

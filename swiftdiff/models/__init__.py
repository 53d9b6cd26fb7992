"""The two denoisers: TransFusion (teacher and one-step TransFusion) and the SwiftDiff MLP, each
with the frozen configuration a checkpoint stores."""

from dataclasses import asdict

from torch import nn

from swiftdiff.models.swiftdiff import SwiftDiffConfig, SwiftDiffDenoiser
from swiftdiff.models.transfusion import TransFusionConfig, TransFusionDenoiser

__all__ = [
    "CONFIGS",
    "DENOISERS",
    "ModelConfig",
    "SwiftDiffConfig",
    "SwiftDiffDenoiser",
    "TransFusionConfig",
    "TransFusionDenoiser",
    "build_denoiser",
    "parameter_count",
]

DENOISERS = {"transfusion": TransFusionDenoiser, "swiftdiff": SwiftDiffDenoiser}
CONFIGS = {"transfusion": TransFusionConfig, "swiftdiff": SwiftDiffConfig}
ModelConfig = TransFusionConfig | SwiftDiffConfig


def build_denoiser(config: ModelConfig) -> nn.Module:
    kind = next(kind for kind, config_class in CONFIGS.items() if isinstance(config, config_class))
    return DENOISERS[kind](**asdict(config))


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())

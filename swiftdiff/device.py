"""Choosing and describing the device a model runs on."""

import platform

import torch

from swiftdiff.errors import SwiftDiffError


def resolve_device(name: str | None = None) -> torch.device:
    """'auto' (or None) picks the first CUDA GPU if there is one, else the CPU."""
    if name in (None, "auto"):
        return torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise SwiftDiffError(f"unknown device '{name}' (use cpu, cuda, cuda:N or auto)") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise SwiftDiffError(f"device '{name}' asked for, but this machine has no CUDA GPU")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise SwiftDiffError(f"device '{name}' asked for, but this machine has {torch.cuda.device_count()} GPU(s)")
    return device


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()

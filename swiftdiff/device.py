"""Choosing and describing the device a model runs on, the number formats it may compute in and the
runtimes that may run it."""

import platform
from pathlib import Path
from typing import TYPE_CHECKING

from swiftdiff.errors import SwiftDiffError

if TYPE_CHECKING:  # torch is imported where a device is made: every command's parser reads this module
    import torch

PRECISIONS = ("float32", "bfloat16")
RUNTIMES = ("auto", "torch", "onnx")


def resolve_device(name: str | None = None) -> "torch.device":
    """'auto' (or None) picks the first CUDA GPU if there is one, else the CPU."""
    import torch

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


# The instruction sets that decide how fast the CPU multiplies matrices, as /proc/cpuinfo names them:
# timings from machines that differ in these are never one comparison.
CPU_FEATURES = {"avx2": "AVX2", "avx512f": "AVX-512", "avx512_bf16": "AVX-512 BF16", "amx_tile": "AMX"}


def _cpuinfo_field(name: str, cpuinfo: Path) -> str | None:
    try:
        with cpuinfo.open() as info:
            for line in info:
                key, _, value = line.partition(":")
                if key.strip() == name:
                    return value.strip()
    except OSError:
        pass
    return None


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    return _cpuinfo_field("model name", cpuinfo) or platform.processor() or platform.machine()


def cpu_features(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """'AVX2, AVX-512, AMX' and the like; 'no AVX2' where none is there."""
    flags = _cpuinfo_field("flags", cpuinfo)
    if flags is None:
        return "instruction sets unknown"
    found = [label for flag, label in CPU_FEATURES.items() if flag in flags.split()]
    return ", ".join(found) or "no AVX2"

"""The packed SwiftDiff network with the work between its channel products fused: two C++ kernels
(fused_kernels.cpp), built for this CPU on first use with the compiler that is here and cached.

Per mixer block, torch's packed form runs about 25 operators besides the two channel products: a
layer norm, token mixing's two batched products with their biases and GELU, the squeeze-excitation
gate (a mean, two small products, a ReLU, a sigmoid) and the residual add, twice. Here each half
block is one pass that adds its gated branch to the residual stream and normalises the result for
the next product (`gated_residual_norm`), and token mixing is one more (`mix_tokens`), each row of
channels staying in the cache between the steps. The channel products stay oneDNN's packed ones,
in float32 or bfloat16 as the packed form runs them.

Where no compiler (or ninja) is found or the build fails, `why_not_fused` says why and predictions
run the packed form. SWIFTDIFF_FUSED=0 turns the fused form off; SWIFTDIFF_KERNELS names the folder
the builds are cached in (default: ~/.cache/swiftdiff/kernels).
"""

import hashlib
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from filelock import FileLock
from torch import nn
from torch.nn import functional

from swiftdiff.models.packed import PackedMixerBlock, PackedSwiftDiff

SOURCE = Path(__file__).with_name("fused_kernels.cpp")
LIBRARY = "swiftdiff_fused"
AVX512_FLAGS = ["-mavx512f", "-mavx512bw", "-mavx512vl", "-mavx512dq", "-mfma"]
CAPABILITY_FLAGS = {  # ATen's vector types for this CPU, as torch's own kernels of that capability
    "AVX512": ["-DCPU_CAPABILITY=AVX512", "-DCPU_CAPABILITY_AVX512", *AVX512_FLAGS],
    "AVX2": ["-DCPU_CAPABILITY=AVX2", "-DCPU_CAPABILITY_AVX2", "-mavx2", "-mfma"],
}
LINK_FLAGS = ["-fopenmp"]  # the libgomp torch has loaded already: one OpenMP runtime in the process

_loaded: str | None = None  # the library file this process loaded
_unavailable: str | None = None  # why it could not, once tried


def kernel_cache() -> Path:
    if folder := os.environ.get("SWIFTDIFF_KERNELS"):
        return Path(folder)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "swiftdiff" / "kernels"


def build_flags() -> list[str]:
    """-fopenmp: at::parallel_for is inline OpenMP in ATen's headers, so a build without it ran
    every kernel on the calling thread alone (benchmarks/RESULTS.md, 2026-12-24 14:55)."""
    return ["-O3", "-std=c++17", "-fopenmp", *CAPABILITY_FLAGS.get(torch.backends.cpu.get_cpu_capability(), [])]


def library_path() -> Path:
    """The built library for this source, torch, CPU capability and flags: a new key for any change."""
    key = hashlib.sha256(
        SOURCE.read_bytes() + torch.__version__.encode() + " ".join(build_flags() + LINK_FLAGS).encode()
    ).hexdigest()[:16]
    return kernel_cache() / f"{LIBRARY}-{key}.so"


def load_fused_kernels() -> bool:
    """Whether the kernels are loaded into this process, built first where no build is cached;
    tried once per process (why not: `why_not_fused`)."""
    global _loaded, _unavailable
    if _loaded is None and _unavailable is None:
        if os.environ.get("SWIFTDIFF_FUSED", "1") == "0":
            _unavailable = "SWIFTDIFF_FUSED=0"
            return False
        try:
            path = library_path()
            if path.exists() or not _build(path):
                torch.ops.load_library(str(path))
            _loaded = str(path)
        except Exception as error:  # no compiler, a failed build, a read-only cache: the packed form runs
            said = str(error).strip().splitlines() or [type(error).__name__]
            _unavailable = f"the fused kernels could not be built or loaded: {said[-1][:200]}"
    return _loaded is not None


def why_not_fused() -> str | None:
    """Why `load_fused_kernels` found no kernels (None: loaded, or not tried yet)."""
    return _unavailable


def _build(path: Path) -> bool:
    """Builds into a folder of its own and moves the library into place: processes that build at
    once wait on one lock, and one killed mid-build leaves no half-written library behind. True
    when this process built it (torch's build has loaded it then), False when another had."""
    search = os.pathsep.join(folder for folder in [_ninja_folder(), *os.environ.get("PATH", "").split(os.pathsep)]
                             if folder)  # fmt: skip
    missing = [tool for tool in ("ninja", "c++") if shutil.which(tool, path=search) is None]
    if missing:
        raise RuntimeError(f"{' and '.join(missing)} not found")
    from torch.utils.cpp_extension import load

    path.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(path) + ".lock"), _path(search):
        if path.exists():  # another process built it while this one waited
            return False
        with tempfile.TemporaryDirectory(dir=path.parent) as folder, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            load(name=LIBRARY, sources=[str(SOURCE)], extra_cflags=build_flags(), extra_ldflags=LINK_FLAGS,
                 build_directory=folder, is_python_module=False, verbose=False)  # fmt: skip
            os.replace(Path(folder) / f"{LIBRARY}.so", path)
    return True


def _ninja_folder() -> str:
    """Where the ninja the project installs lies: beside the venv's python, off PATH unless activated."""
    try:
        import ninja
    except ImportError:
        return ""
    return ninja.BIN_DIR


@contextmanager
def _path(search: str) -> Iterator[None]:
    """PATH as torch's build reads it (it runs `ninja` by name)."""
    before = os.environ.get("PATH")
    os.environ["PATH"] = search
    try:
        yield
    finally:
        if before is None:
            del os.environ["PATH"]
        else:
            os.environ["PATH"] = before


class FusedMixerBlock(nn.Module):
    """A packed block whose work between products runs in the fused kernels. It takes the residual
    stream h (updated in place) and its normalised form z and returns the next block's z (after
    the last block: h)."""

    next_norm_weight: torch.Tensor | None
    next_norm_bias: torch.Tensor | None

    def __init__(self, block: PackedMixerBlock, following: PackedMixerBlock | None) -> None:
        super().__init__()
        self.block = block
        self.token1_bias, self.token2_bias = block.token1_bias.reshape(-1), block.token2_bias.reshape(-1)
        self.next_norm_weight = None if following is None else following.norm1_weight
        self.next_norm_bias = None if following is None else following.norm1_bias
        self.next_eps = block.eps if following is None else following.eps

    def forward(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        block = self.block
        kernels = torch.ops.swiftdiff_fused
        y = kernels.mix_tokens(z, block.token1_weight, self.token1_bias, block.token2_weight, self.token2_bias)
        z = kernels.gated_residual_norm(h, y, block.squeeze_weight, block.excite_weight, block.norm2_weight,
                                        block.norm2_bias, block.eps)  # fmt: skip
        y = block.mix_channels(z)
        weight, bias = self.next_norm_weight, self.next_norm_bias
        if weight is None or bias is None:  # the last block: nothing to normalise for
            kernels.gated_residual_(h, y, block.squeeze_weight, block.excite_weight)
            return h
        return kernels.gated_residual_norm(h, y, block.squeeze_weight, block.excite_weight, weight, bias, self.next_eps)


class FusedSwiftDiff(nn.Module):
    """(x, t, cond) -> predicted noise, as `PackedSwiftDiff` (whose packed weights it runs);
    inference only. Needs `load_fused_kernels()` to have loaded the kernels."""

    def __init__(self, packed: PackedSwiftDiff) -> None:
        super().__init__()
        self.packed = packed
        blocks = list(packed.blocks)
        self.first = blocks[0]
        self.blocks = nn.ModuleList(
            FusedMixerBlock(block, following) for block, following in zip(blocks, [*blocks[1:], None], strict=True)
        )

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        packed, first = self.packed, self.first
        h = packed.embed(x, cond)
        z = functional.layer_norm(h, [first.dim], first.norm1_weight, first.norm1_bias, first.eps)
        for block in self.blocks:
            z = block(h, z)  # h is updated in place
        return packed.project(h)


def fastest_form(packed: PackedSwiftDiff) -> Callable[..., torch.Tensor]:
    """`packed` scripted as it runs fastest here: through the fused kernels where they load (with
    AVX-512 and with AVX2 code they beat the packed form at every K measured, 1 to 50), else packed."""
    if not load_fused_kernels():
        return torch.jit.script(packed)
    return torch.jit.script(FusedSwiftDiff(packed))

"""The fused kernels compute what torch's operators do (hand-computed cases, then the whole network
against the module within float rounding, in float32 and bfloat16); the predictor runs the fused
form where the kernels load, and the packed form, with the reason, where they do not."""

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from swiftdiff.data import H36M_CONFIG
from swiftdiff.models import fused
from swiftdiff.models.fused import FusedSwiftDiff, load_fused_kernels, why_not_fused
from swiftdiff.models.packed import PackedSwiftDiff, packing_available
from tests.models.test_packed import (
    assert_equals_the_module,
    inputs,
    predictor_pair,
    reference,
    relative_error,
    trained_like,
)

pytestmark = [
    pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning"),
    pytest.mark.skipif(not packing_available("float32"), reason="this torch build has no oneDNN"),
]


@pytest.fixture(scope="module")
def kernels():
    if not load_fused_kernels():
        pytest.fail(why_not_fused())  # the project installs ninja and needs gcc: a build here must work
    return torch.ops.swiftdiff_fused


def test_token_mixing_by_hand(kernels):
    """Identity weights: y = gelu(z) + b2; gelu(0) = 0, gelu(1) = Phi(1) = 0.841345, gelu(-10) ~ -8e-23."""
    z = torch.tensor([[[0.0, 1.0, -10.0], [2.0, 0.0, 1.0]]])  # (1 batch, 2 tokens, 3 channels)
    eye, bias = torch.eye(2), torch.tensor([1.0, -1.0])
    y = kernels.mix_tokens(z, eye, torch.zeros(2), eye, bias)
    gelu_1, gelu_2 = 0.8413447, 2 * 0.9772499
    torch.testing.assert_close(y, torch.tensor([[[1.0, 1 + gelu_1, 1.0], [gelu_2 - 1, -1.0, gelu_1 - 1]]]))
    swapped = kernels.mix_tokens(z, eye, torch.zeros(2), eye.flip(0), torch.zeros(2))  # w2 swaps the tokens
    torch.testing.assert_close(swapped[0, 0], torch.tensor([gelu_2, 0.0, gelu_1]))


def test_the_gated_residual_and_its_norm_by_hand(kernels):
    """Zero squeeze weights: every gate is sigmoid(0) = 1/2, so h = 0 + y / 2 = [1, 2, 3, 4]; its
    norm: mean 2.5, variance 1.25 (+ eps), then times the weight and plus the bias; the zero row's
    norm is the bias alone."""
    h = torch.zeros(1, 2, 4)
    y = torch.tensor([[[2.0, 4.0, 6.0, 8.0], [0.0, 0.0, 0.0, 0.0]]])
    weight, bias = torch.full((4,), 2.0), torch.full((4,), 0.5)
    z = kernels.gated_residual_norm(h, y, torch.zeros(1, 2), torch.ones(2, 1), weight, bias, 1e-5)
    torch.testing.assert_close(h, torch.tensor([[[1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 0.0, 0.0]]]))  # in place
    scaled = [2 * (value - 2.5) / math.sqrt(1.25 + 1e-5) + 0.5 for value in (1, 2, 3, 4)]
    torch.testing.assert_close(z, torch.tensor([[scaled, [0.5] * 4]]))
    kernels.gated_residual_(h, y, torch.zeros(1, 2), torch.ones(2, 1))  # the last block's: no norm after it
    torch.testing.assert_close(h[0, 0], torch.tensor([2.0, 4.0, 6.0, 8.0]))  # another half of y added


def test_token_mixing_of_other_token_counts_and_widths_equals_torchs(kernels):
    """Any token count up to 32 (in tiles of 7 rows with AVX-512, 3 with AVX2, then single rows), a
    width of tiles of three vectors, single vectors and single channels, in one block of channels
    or several, against the batched products the packed form runs."""
    generator = torch.Generator().manual_seed(0)
    for tokens, dim in [(5, 40), (21, 19), (32, 33), (21, 69), (32, 69), (9, 400)]:
        z = torch.randn(3, tokens, dim, generator=generator)
        w1, w2 = torch.randn(2, tokens, tokens, generator=generator) / tokens**0.5
        b1, b2 = torch.randn(2, tokens, generator=generator)
        expected = torch.matmul(w2, torch.nn.functional.gelu(torch.matmul(w1, z) + b1[:, None])) + b2[:, None]
        torch.testing.assert_close(kernels.mix_tokens(z, w1, b1, w2, b2), expected, rtol=1e-5, atol=1e-5)
    with pytest.raises(RuntimeError, match="z has 33 tokens; the kernel takes at most 32"):
        kernels.mix_tokens(torch.zeros(1, 33, 4), torch.eye(33), torch.zeros(33), torch.eye(33), torch.zeros(33))


def thread_cpu_seconds() -> dict[str, float]:
    """Each thread of this process: the CPU seconds it has used (user + system)."""
    ticks = os.sysconf("SC_CLK_TCK")
    seconds = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except FileNotFoundError:  # a thread that ended meanwhile
            continue
        seconds[task.name] = (int(fields[11]) + int(fields[12])) / ticks
    return seconds


def gained(before: dict[str, float], after: dict[str, float]) -> dict[str, float]:
    return {task: after[task] - before.get(task, 0.0) for task in after}


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="no /proc")
def test_the_kernels_share_their_work_among_torchs_threads(kernels):
    """at::parallel_for is inline OpenMP: a build without -fopenmp ran every kernel on the calling
    thread alone. After a pause (torch's idle threads stop spinning), token mixing alone must keep
    another thread busy too, beyond what that thread used in an idle second before it."""
    if torch.get_num_threads() < 2:
        pytest.skip("torch runs one thread here")
    z = torch.randn(20, 21, 768)
    w, b = torch.randn(21, 21) / 5, torch.zeros(21)
    kernels.mix_tokens(z, w, b, w, b)
    time.sleep(0.2)
    start = thread_cpu_seconds()
    time.sleep(1.0)
    idle = gained(start, thread_cpu_seconds())
    main = str(threading.get_native_id())
    before = thread_cpu_seconds()
    for _ in range(200):  # until the calling thread has 0.2 s of it (seconds on a build with generic vectors)
        for _ in range(100):
            kernels.mix_tokens(z, w, b, w, b)
        if gained(before, thread_cpu_seconds())[main] > 0.2:
            break
    busy = gained(before, thread_cpu_seconds())
    others = max(seconds - idle.get(task, 0.0) for task, seconds in busy.items() if task != main)
    assert busy[main] > 0.2 and others > 0.3 * busy[main], (busy, idle)


def test_the_gate_follows_every_tokens_channel_mean(kernels):
    """squeeze = [1, 0]: the gate's hidden unit is token 0's mean (3); excite [1, -1]: gates
    sigmoid(3) and sigmoid(-3) on the two tokens."""
    y = torch.tensor([[[2.0, 4.0], [1.0, 1.0]]])
    h = torch.zeros_like(y)
    kernels.gated_residual_(h, y, torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0], [-1.0]]))
    sigmoid = [1 / (1 + math.exp(-3)), 1 / (1 + math.exp(3))]
    torch.testing.assert_close(h, torch.tensor([[[2 * sigmoid[0], 4 * sigmoid[0]], [sigmoid[1], sigmoid[1]]]]))


def test_a_stream_the_kernels_cannot_read_is_refused_in_words(kernels):
    h = torch.zeros(1, 2, 4)
    with pytest.raises(RuntimeError, match="y must be a contiguous float32"):
        kernels.gated_residual_(h, torch.zeros(1, 4, 2).transpose(1, 2), torch.zeros(1, 2), torch.ones(2, 1))
    with pytest.raises(RuntimeError, match="w1 must hold 2 x 2 float32 values"):
        kernels.mix_tokens(h, torch.eye(3), torch.zeros(2), torch.eye(2), torch.zeros(2))


@pytest.mark.parametrize(("layers", "dim", "batch"), [(2, 32, 1), (1, 100, 3), (3, 128, 7), (10, 768, 10)])
def test_float32_fused_equals_the_module(kernels, layers, dim, batch):
    """Widths that are and are not a multiple of the vector width; scripted as the predictor runs it."""
    assert_equals_the_module(lambda model: FusedSwiftDiff(PackedSwiftDiff(model)), layers, dim, batch)


@pytest.mark.skipif(not packing_available("bfloat16"), reason="no bfloat16 products on this CPU")
def test_bfloat16_fused_stays_as_close_as_the_packed_form(kernels):
    model = trained_like(10, 768)
    x, t, cond = inputs(10)
    expected = reference(model, x, t, cond)
    with torch.inference_mode():
        packed = PackedSwiftDiff(model, precision="bfloat16")
        packed_error = relative_error(packed(x, t, cond), expected)
        fused_error = relative_error(FusedSwiftDiff(packed)(x, t, cond), expected)
    assert 1e-5 < fused_error < 5e-3 and fused_error < 1.5 * packed_error


def test_the_predictor_runs_the_fused_form_where_the_kernels_load(kernels):
    final, training = predictor_pair(trained_like(3, 64))
    x_obs = torch.randn(2, H36M_CONFIG.t_his, 48, generator=torch.Generator().manual_seed(2))
    fast = final.predict(x_obs, 5, torch.Generator().manual_seed(3))
    plain = training.predict(x_obs, 5, torch.Generator().manual_seed(3))
    network = final._network
    assert network.original_name == "FusedSwiftDiff"
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-5)


def test_without_a_compiler_the_packed_form_runs_and_says_why(kernels, monkeypatch, tmp_path):
    monkeypatch.setattr(fused, "_loaded", None)
    monkeypatch.setattr(fused, "_unavailable", None)
    monkeypatch.setenv("SWIFTDIFF_KERNELS", str(tmp_path / "kernels"))  # nothing built there
    monkeypatch.setattr(fused.shutil, "which", lambda tool, path=None: None)
    final, _ = predictor_pair(trained_like(2, 32))
    final.predict(torch.zeros(1, H36M_CONFIG.t_his, 48), 2, torch.Generator().manual_seed(0))
    assert final._network.original_name == "PackedSwiftDiff"
    assert why_not_fused() == "the fused kernels could not be built or loaded: ninja and c++ not found"
    assert not (tmp_path / "kernels").exists() or not list((tmp_path / "kernels").glob("*.so"))


def test_swiftdiff_fused_0_turns_the_fused_form_off(kernels, monkeypatch):
    monkeypatch.setattr(fused, "_loaded", None)
    monkeypatch.setattr(fused, "_unavailable", None)
    monkeypatch.setenv("SWIFTDIFF_FUSED", "0")
    assert not load_fused_kernels() and why_not_fused() == "SWIFTDIFF_FUSED=0"


def test_a_build_is_cached_under_a_key_of_its_source_torch_and_flags(monkeypatch, tmp_path):
    monkeypatch.setenv("SWIFTDIFF_KERNELS", str(tmp_path))
    here = fused.library_path()
    assert here.parent == tmp_path and here.name.startswith("swiftdiff_fused-") and here.suffix == ".so"
    monkeypatch.setattr(torch, "__version__", "2.13.1")
    assert fused.library_path() != here
    monkeypatch.undo()
    monkeypatch.setenv("SWIFTDIFF_KERNELS", str(tmp_path))
    other = "AVX2" if torch.backends.cpu.get_cpu_capability() != "AVX2" else "AVX512"
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: other)
    assert fused.library_path() != here  # another CPU's vector flags


@pytest.mark.slow  # builds the kernels again for each vector width and runs this module's tests on them
@pytest.mark.parametrize("capability", ["AVX2", "DEFAULT"])
def test_the_kernels_of_every_vector_width_this_cpu_runs_pass_these_tests(capability, tmp_path):
    """The kernels as an AVX2-only host builds them (or one whose vector unit torch does not know:
    the generic vector code), tested here: ATen told to take that capability, this module's other
    tests run again in a process of their own, the library built anew into its own folder."""
    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    if capability == "AVX2" and " avx2" not in flags:
        pytest.skip("this CPU has no AVX2")
    if capability == torch.backends.cpu.get_cpu_capability():
        pytest.skip(f"the tests above ran on {capability} already")
    env = {**os.environ, "ATEN_CPU_CAPABILITY": capability.lower(), "SWIFTDIFF_KERNELS": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "not slow", __file__],
        env=env, capture_output=True, text=True, timeout=900, cwd=Path(__file__).parents[2],
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert " passed" in done.stdout and " failed" not in done.stdout
    assert [path.name for path in tmp_path.glob("swiftdiff_fused-*.so")]  # built for that capability

"""Observations in, sampled futures out: the path `evaluate`, the teacher cache and the search all
predict through (its timing: swiftdiff/timing.py).

Shapes:
    x_obs     (V, t_his, D)        V observations
    futures   (V, K, t_pred, D)    K sampled futures of each
"""

import warnings
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from swiftdiff.checkpoint import Checkpoint
from swiftdiff.data import DatasetConfig, MotionData, dataset_config
from swiftdiff.dct import DCTBasis
from swiftdiff.device import PRECISIONS
from swiftdiff.diffusion import DiffusionSampler, MotionDiffusion
from swiftdiff.errors import SwiftDiffError
from swiftdiff.host_gate import OPEN, Gate
from swiftdiff.metrics import MetricAverager
from swiftdiff.models import SwiftDiffDenoiser
from swiftdiff.models.fused import fastest_form
from swiftdiff.models.packed import PackedSwiftDiff, packing_available
from swiftdiff.progress import progress_bar


class Predictor:
    """A denoiser (in eval mode) with its sampler: S DDIM steps for a teacher, one step otherwise.

    With final=True (the weights will not change: a loaded checkpoint, a trained student) `predict`
    runs the network in its fastest form on the CPU: a SwiftDiff MLP packed for oneDNN
    (swiftdiff/models/packed.py), the work between its products in fused kernels where they build
    here (swiftdiff/models/fused.py), scripted; any other denoiser as a TorchScript trace frozen and
    optimised for inference. Both equal the module's output within float rounding
    (benchmarks/RESULTS.md has the times). A model still in training must stay final=False: both
    forms hold its weights as constants.

    precision="bfloat16" runs the packed MLP's products in bfloat16: about 2e-3 of the output's size
    for 1.2-2.2x the speed on CPUs with AMX or AVX-512 BF16. Only there: TransFusion under autocast
    moved the demo teacher's test ADE-B by 16 % (benchmarks/RESULTS.md), and no GPU path is measured.
    """

    def __init__(
        self,
        model: nn.Module,
        sampler: DiffusionSampler,
        config: DatasetConfig,
        *,
        final: bool = False,
        precision: str = "float32",
    ) -> None:
        self.model, self.sampler, self.config = model, sampler, config
        self.basis = sampler.diffusion.basis
        self.device = self.basis.dct.device
        self.final, self.precision = final, precision
        check_precision(precision, self.device, model)
        assert final or precision == "float32", "bfloat16 is a packed form: only a final predictor has one"
        self._network: Callable[..., torch.Tensor] | None = None

    def network(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        if self._network is None:
            with warnings.catch_warnings():  # torch 2.13 marks TorchScript deprecated; the project pins 2.13
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                warnings.simplefilter("ignore", DeprecationWarning)
                self._network = self._inference_network(x, t, cond)
        return self._network(x, t, cond)

    def _inference_network(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> Callable[..., torch.Tensor]:
        on_cpu = self.device.type == "cpu"
        if self.final and on_cpu and isinstance(self.model, SwiftDiffDenoiser) and packing_available(self.precision):
            return fastest_form(PackedSwiftDiff(self.model, precision=self.precision))
        if self.final and on_cpu:
            return torch.jit.optimize_for_inference(torch.jit.trace(self.model.eval(), (x, t, cond), check_trace=False))
        return self.model

    @classmethod
    def for_model(
        cls,
        model: nn.Module,
        config: DatasetConfig,
        *,
        num_steps: int,
        teacher_steps: int,
        device: torch.device,
        precision: str = "float32",
    ) -> "Predictor":
        diffusion = MotionDiffusion(DCTBasis(config.t_his, config.t_pred, device=device))
        if num_steps == 1:
            sampler = DiffusionSampler.one_step(diffusion, teacher_steps)
        else:
            sampler = DiffusionSampler.ddim(diffusion, num_steps)
        return cls(model.to(device).eval(), sampler, config, final=True, precision=precision)

    @classmethod
    def from_checkpoint(cls, checkpoint: Checkpoint, device: torch.device, precision: str = "float32") -> "Predictor":
        return cls.for_model(
            checkpoint.build(device), dataset_config(checkpoint.dataset), num_steps=checkpoint.num_sampling_steps,
            teacher_steps=checkpoint.teacher_steps, device=device, precision=precision,
        )  # fmt: skip

    def coefficient_shape(self, batch: int) -> tuple[int, int, int]:
        return (batch, self.basis.n_pre, self.config.input_feats)

    @torch.inference_mode()
    def predict(self, x_obs: torch.Tensor, samples: int, generator: torch.Generator) -> torch.Tensor:
        """(V, t_his, D) -> (V, K, t_pred, D); the noise comes from `generator`, drawn on the CPU."""
        views = x_obs.shape[0]
        eps = torch.randn(self.coefficient_shape(views * samples), generator=generator)
        noise = self.sampler.draw_inpaint_noise(eps.shape, generator, torch.device("cpu"))
        eps, noise = eps.unflatten(0, (views, samples)), noise.unflatten(1, (views, samples))  # row v*K + k: (v, k)
        return self.futures(x_obs.to(self.device), eps.to(self.device), noise.to(self.device))

    def outputs(
        self, x_obs: torch.Tensor, eps: torch.Tensor, inpaint_noise: torch.Tensor, network: Callable | None = None
    ) -> torch.Tensor:
        """The sampler's result y (V, K, L, D) for V observations (V, t_his, D), eps (V, K, L, D) and
        inpaint_noise (S, V, K, L, D): the DCT condition, then the sampler's steps through `network`
        (default: its fastest form). The one step every prediction takes: `futures`, the validation
        pairs (`outputs_on_pairs`, F of eq. 10-11), the API and the ONNX graph it exports."""
        cond = self.basis.condition(x_obs)  # (V, L, D)
        cond = (cond.unsqueeze(1) + torch.zeros_like(eps)).flatten(0, 1)  # (V*K, L, D): K stays dynamic in ONNX
        network = self.network if network is None else network
        y = self.sampler.sample(network, cond, eps.flatten(0, 1), inpaint_noise.flatten(1, 2))
        return y.unflatten(0, eps.shape[:2])

    def futures(
        self, x_obs: torch.Tensor, eps: torch.Tensor, inpaint_noise: torch.Tensor, network: Callable | None = None
    ) -> torch.Tensor:
        """(V, t_his, D) -> (V, K, t_pred, D): `outputs`, then the inverse DCT."""
        y = self.outputs(x_obs, eps, inpaint_noise, network)
        motion = self.basis.inverse(y.flatten(0, 1))  # (V*K, N, D)
        return motion[:, self.config.t_his :].unflatten(0, eps.shape[:2])


def check_precision(precision: str, device: torch.device, model: nn.Module | None = None) -> None:
    """Refuses a precision this device cannot run a trained `model` in (None: a SwiftDiff student)."""
    if precision not in PRECISIONS:
        raise SwiftDiffError(f"unknown precision '{precision}' (use {' or '.join(PRECISIONS)})")
    if precision == "float32":
        return
    if model is not None and not isinstance(model, SwiftDiffDenoiser):
        raise SwiftDiffError(f"bfloat16 runs SwiftDiff students only, not a {type(model).__name__}")
    if device.type != "cpu" or not packing_available(precision):
        where = f"device {device}" if device.type != "cpu" else "this CPU (no AVX-512 BF16, or torch without oneDNN)"
        raise SwiftDiffError(f"bfloat16 inference is the CPU's packed SwiftDiff path; {where} cannot run it")


@torch.inference_mode()
def outputs_on_pairs(
    predictor: Predictor,
    x_obs: torch.Tensor,
    eps: torch.Tensor,
    inpaint_noise: torch.Tensor,
    *,
    chunk: int = 256,
    gate: Gate = OPEN,
) -> torch.Tensor:
    """F(x^O_m, eps_m) for fixed pairs and their inpainting noise (S, M, L, D): (M, L, D) on the CPU,
    through the same form of the network that `predict` runs (packed, bfloat16 where asked)."""
    device, outputs = predictor.device, []
    for begin in range(0, len(eps), chunk):
        part = slice(begin, begin + chunk)
        with gate.computing():
            pairs = x_obs[part].to(device), eps[part, None].to(device), inpaint_noise[:, part, None].to(device)
            outputs.append(predictor.outputs(*pairs)[:, 0].cpu())  # each pair its own eps: K = 1
    return torch.cat(outputs)


def best_of_k_ade(
    predictor: Predictor, windows: np.ndarray, *, samples: int, seed: int, chunk: int = 64, gate: Gate = OPEN
) -> float:
    """Acc of eq. 12: the mean over windows of the best-of-K ADE. Noise is drawn window by window
    from one seeded generator, so teacher and student see the same noise."""
    t_his = predictor.config.t_his
    generator = torch.Generator().manual_seed(seed)
    errors = []
    for begin in range(0, len(windows), chunk):
        part = torch.from_numpy(windows[begin : begin + chunk])
        with gate.computing():
            futures = predictor.predict(part[:, :t_his], samples, generator).cpu()  # (W, K, T, D)
        distance = torch.linalg.vector_norm(futures - part[:, None, t_his:], dim=-1)  # (W, K, T)
        errors.append(distance.mean(dim=-1).min(dim=1).values.double())
    return torch.cat(errors).mean().item()


def evaluate(
    predictor: Predictor,
    data: MotionData,
    *,
    samples: int = 50,
    seed: int = 0,
    split: str = "test",
    progress: bool = True,
) -> dict[str, float]:
    """The paper's metrics averaged over every window of a split, K = `samples`."""
    windows = data.windows(split)
    gt_multi = data.multimodal_gt(split)
    t_his = data.config.t_his
    generator = torch.Generator().manual_seed(seed)
    averager = MetricAverager()
    chunk = max(1, 2048 // samples)
    with progress_bar(total=len(windows), desc="evaluate", unit="window", disable=not progress, leave=False) as bar:
        for begin in range(0, len(windows), chunk):
            part = torch.from_numpy(windows[begin : begin + chunk])
            futures = predictor.predict(part[:, :t_his], samples, generator).cpu()
            for offset, prediction in enumerate(futures):
                index = begin + offset
                averager.update(prediction, part[offset, t_his:], gt_multi[index])
            bar.update(len(part))
    return averager.mean()


def _extrapolation_metrics(data: MotionData, split: str, velocity: bool) -> dict[str, float]:
    windows = data.windows(split)
    gt_multi = data.multimodal_gt(split)
    t_his, steps = data.config.t_his, np.arange(1, data.config.t_pred + 1)[None, :, None]  # (1, T, 1)
    averager = MetricAverager()
    for index, window in enumerate(windows):
        last = window[None, t_his - 1 : t_his]  # (1, 1, D)
        motion = window[None, t_his - 1 : t_his] - window[None, t_his - 2 : t_his - 1] if velocity else 0.0
        averager.update(last + steps * motion, window[t_his:], gt_multi[index])  # (1, T, D)
    return averager.mean()


def last_pose_metrics(data: MotionData, split: str = "test") -> dict[str, float]:
    """The trivial predictor: the last observed pose held over the whole future (K = 1)."""
    return _extrapolation_metrics(data, split, velocity=False)


def constant_velocity_metrics(data: MotionData, split: str = "test") -> dict[str, float]:
    """The last observed pose carried on at the velocity of the last two observed frames (K = 1):
    frame k of the future is x_(t_his-1) + k (x_(t_his-1) - x_(t_his-2)), joint by joint."""
    return _extrapolation_metrics(data, split, velocity=True)

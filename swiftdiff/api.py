"""The Python API of a trained model: joint positions in metres in, sampled futures out.

    predictor = swiftdiff.load_predictor("best.pt")
    futures = predictor.predict(history, samples=10, seed=0)   # (10, t_pred, J, 3)

`MotionPredictor` checks what it is given, draws the noise and picks a runtime for each call:
`TorchRuntime` here, ONNX Runtime in swiftdiff/export/onnx_runtime.py. Both run the one prediction
graph (swiftdiff/export/graph.py).

Shapes: B observations, K samples, J joints of the layout, S the sampler's steps (1 for a
one-step model), L = 20 DCT coefficients, D = 3 x (the joints a model sees).
"""

from pathlib import Path

import numpy as np
import torch

from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.data import DatasetConfig, dataset_config
from swiftdiff.data.layouts import LAYOUTS, JointLayout
from swiftdiff.device import RUNTIMES, resolve_device
from swiftdiff.errors import SwiftDiffError
from swiftdiff.export.graph import PredictionGraph, noise_shapes
from swiftdiff.export.onnx_runtime import ONNX_FASTER_UP_TO, OnnxRuntime, onnx_unavailable
from swiftdiff.prediction import Predictor


class TorchRuntime:
    """The prediction graph on the network's fastest form (packed, scripted) on the predictor's device."""

    def __init__(self, predictor: Predictor) -> None:
        self.predictor = predictor

    def run(self, layout: JointLayout, history: np.ndarray, eps: np.ndarray, noise: np.ndarray) -> np.ndarray:
        device = self.predictor.device
        graph = PredictionGraph(self.predictor, layout, self.predictor.network)
        tensors = (torch.from_numpy(array).to(device) for array in (history, eps, noise))
        with torch.inference_mode():
            return graph(*tensors).cpu().numpy()


class MotionPredictor:
    """A trained model (a SwiftDiff student, an exported trial, a one-step or an S-step teacher) and
    the joint layouts of the data it was trained on.

    runtime="auto" predicts with whichever runtime was measured faster for the call's size: on the
    CPU in float32, a one-step model runs as its ONNX graph in ONNX Runtime for B x K <= 2 (where
    the onnx extra is installed), the packed torch path otherwise. The graph is exported on the
    first call that uses it (seconds, once: it is kept in `onnx_cache`, default
    `onnx_cache_folder()`) and checked against the torch path before it is used: futures further
    than 1e-4 m apart keep "auto" on torch. "torch" and "onnx" force one runtime."""

    def __init__(
        self, predictor: Predictor, dataset: str, *, runtime: str = "torch", onnx_cache: Path | None = None
    ) -> None:
        if runtime not in RUNTIMES:
            raise SwiftDiffError(f"runtime must be one of {', '.join(RUNTIMES)}, got '{runtime}'")
        self._predictor = predictor
        self.config: DatasetConfig = dataset_config(dataset)
        self.layouts = {layout.num_joints: layout for layout in LAYOUTS[dataset]}
        self.runtime = runtime
        self._torch = TorchRuntime(predictor)
        self._onnx = OnnxRuntime(predictor, self._torch.run, cache=onnx_cache, strict=runtime == "onnx")
        if runtime == "onnx":
            reason = onnx_unavailable(predictor)
            if reason:
                raise SwiftDiffError(f"runtime 'onnx' is not available here: {reason}")

    @property
    def t_his(self) -> int:
        return self.config.t_his

    @property
    def t_pred(self) -> int:
        return self.config.t_pred

    @property
    def fps(self) -> int:
        return self.config.fps

    @property
    def joints(self) -> tuple[int, ...]:
        """The joint counts `predict` accepts: H36M 32 (DLow's file) or 17 (the kept ones); AMASS 22."""
        return tuple(self.layouts)

    @property
    def sampling_steps(self) -> int:
        """S: the network evaluations of one prediction."""
        return self._predictor.sampler.num_steps

    def noise_shapes(self, batch: int, samples: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """The shapes of `eps`, (B, K, L, D), and of `inpaint_noise`, (S, B, K, L, D)."""
        return noise_shapes(self._predictor, batch, samples)

    def predict(
        self,
        history: np.ndarray,
        samples: int | None = None,
        seed: int | None = None,
        eps: np.ndarray | None = None,
        inpaint_noise: np.ndarray | None = None,
    ) -> np.ndarray:
        """K sampled futures of each observed history.

        history: positions in metres, (t_his, J, 3) or (B, t_his, J, 3), in the layout of the data the
        model was trained on: H36M the DLow 32 joints or the 17 kept ones, world frame; AMASS the
        BeLFusion 22 joints (the root trajectory in joint 0, the others relative to it). Returns
        (K, t_pred, J, 3) or (B, K, t_pred, J, 3) in the same layout and frame. The method predicts
        the pose relative to the root, so the future poses are placed at the last observed root
        position (the root does not move in the future), and a joint the model does not see (DLow's
        15 dropped ones) keeps its last observed offset from the kept joint nearest to it.

        eps (B, K, 20, D) and inpaint_noise (S, B, K, 20, D), without B for a single history, make a
        prediction exactly reproducible (`noise_shapes` gives them); `seed` makes a prediction
        repeatable, and draws whichever of the two is not given. `samples` (K) defaults to the K of
        the `eps` given, else 1.
        """
        history = np.asarray(history, dtype=np.float32)
        single = history.ndim == 3
        batch_history = history[None] if single else history
        if batch_history.ndim != 4 or batch_history.shape[1] != self.t_his or batch_history.shape[3] != 3:
            raise SwiftDiffError(
                f"history must be (t_his, J, 3) or (B, t_his, J, 3) with t_his = {self.t_his}, got shape "
                f"{tuple(history.shape)}"
            )
        layout = self.layouts.get(batch_history.shape[2])
        if layout is None:
            accepted = " or ".join(str(count) for count in self.layouts)
            raise SwiftDiffError(
                f"history has {batch_history.shape[2]} joints; a {self.config.name} model takes {accepted}"
            )
        if not np.isfinite(batch_history).all():
            raise SwiftDiffError("history holds NaN or infinite positions")
        if samples is None:
            samples = np.shape(eps)[0 if single else 1] if eps is not None and np.ndim(eps) >= 3 else 1
        if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
            raise SwiftDiffError(f"samples must be a whole number of at least 1, got {samples!r}")
        batch = len(batch_history)
        eps_shape, noise_shape = self.noise_shapes(batch, samples)
        generator = torch.Generator()
        if seed is None:
            generator.seed()  # a fresh, non-deterministic seed
        else:
            generator.manual_seed(seed)
        eps = self._noise("eps", eps, eps_shape, single, generator)
        noise = self._noise("inpaint_noise", inpaint_noise, noise_shape, single, generator)
        runtime = self._onnx if self.runtime_for(batch, samples, layout.num_joints) == "onnx" else self._torch
        positions = runtime.run(layout, batch_history, eps.numpy(), noise.numpy())
        return positions[0] if single else positions

    def runtime_for(self, batch: int, samples: int, joints: int | None = None) -> str:
        """'torch' or 'onnx': what `predict` runs B histories of `joints` with K samples on."""
        if self.runtime == "torch" or (self.runtime == "auto" and batch * samples > ONNX_FASTER_UP_TO):
            return "torch"
        if self.runtime == "auto" and onnx_unavailable(self._predictor):
            return "torch"
        layout = self.layouts[joints or max(self.layouts)]
        return "onnx" if self._onnx.session(layout) is not None else "torch"

    @staticmethod
    def _noise(
        name: str, given: np.ndarray | None, shape: tuple[int, ...], single: bool, generator: torch.Generator
    ) -> torch.Tensor:
        if given is None:
            return torch.randn(shape, generator=generator)
        given = np.asarray(given, dtype=np.float32)
        expected = shape[:-4] + shape[-3:] if single else shape  # without B for a single history
        if given.shape != expected:
            raise SwiftDiffError(f"{name} must have shape {expected}, got {tuple(given.shape)}")
        if not np.isfinite(given).all():
            raise SwiftDiffError(f"{name} holds NaN or infinite values")
        return torch.from_numpy(given.reshape(shape))


def load_predictor(
    path: str | Path,
    device: str = "cpu",
    precision: str = "float32",
    runtime: str = "auto",
    onnx_cache: str | Path | None = None,
) -> MotionPredictor:
    """Any checkpoint this project writes (a student, an exported trial, a one-step or an S-step
    teacher) ready to predict on `device`, in `precision` (bfloat16: SwiftDiff students on CPUs
    with AMX or AVX-512 BF16), with `runtime` "auto" (the faster for each call's size, see
    `MotionPredictor`), "torch" or "onnx"."""
    checkpoint = load_checkpoint(Path(path))
    predictor = Predictor.from_checkpoint(checkpoint, resolve_device(device), precision)
    cache = Path(onnx_cache) if onnx_cache is not None else None
    return MotionPredictor(predictor, checkpoint.dataset, runtime=runtime, onnx_cache=cache)

"""The Python API of a trained model: joint positions in metres in, sampled futures out.

    predictor = swiftdiff.load_predictor("best.pt")
    futures = predictor.predict(history, samples=10, seed=0)   # (10, t_pred, J, 3)

Shapes: B observations, K samples, J joints of the layout, S the sampler's steps (1 for a
one-step model), L = 20 DCT coefficients, D = 3 x (the joints a model sees).
"""

import contextlib
import io
import logging
import os
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from swiftdiff.checkpoint import Checkpoint, load_checkpoint, weights_digest
from swiftdiff.data import DatasetConfig, dataset_config
from swiftdiff.data.layouts import LAYOUTS, JointLayout
from swiftdiff.device import RUNTIMES, resolve_device
from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import written_whole
from swiftdiff.prediction import Predictor


class PredictionGraph(nn.Module):
    """The whole prediction as one function of tensors, for one joint layout: the layout's features
    (swiftdiff/data/layouts.py), `Predictor.futures` through `network`, the layout's positions back.
    `MotionPredictor.predict` runs it with the network's fastest form; the ONNX export traces it
    with the plain module.

        history (B, t_his, J, 3), eps (B, K, L, D), inpaint_noise (S, B, K, L, D) -> (B, K, t_pred, J, 3)
    """

    def __init__(self, predictor: Predictor, layout: JointLayout, network: Callable[..., torch.Tensor]) -> None:
        super().__init__()
        self.predictor, self.layout, self.network = predictor, layout, network

    def forward(self, history: torch.Tensor, eps: torch.Tensor, inpaint_noise: torch.Tensor) -> torch.Tensor:
        futures = self.predictor.futures(self.layout.features(history), eps, inpaint_noise, self.network)
        return self.layout.positions(futures, history)




# B x K up to which ONNX Runtime's whole graph beat the packed torch path on the 2-core CPU (paper-size
# balance student: K = 1 4.8-5.2 against 8.0-10.0 ms, K = 2 8.6-9.1 against 10.6-12.2, K = 3 even,
# K >= 5 torch ahead; `python -m benchmarks.latency --runtimes`, benchmarks/RESULTS.md).
ONNX_FASTER_UP_TO = 2
ONNX_AGREEMENT_M = 1e-4  # ONNX Runtime is used only where its futures are the torch path's within this


def onnx_cache_folder() -> Path:
    """Where exported graphs are kept between runs: $XDG_CACHE_HOME/swiftdiff/onnx (~/.cache)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "swiftdiff" / "onnx"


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
        self._onnx_cache = onnx_cache
        self._sessions: dict[int, object | None] = {}  # joints -> ONNX Runtime session; None: not usable
        if runtime == "onnx":
            reason = self._onnx_unavailable()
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
        coefficients = self._predictor.coefficient_shape(1)[1:]
        return (batch, samples, *coefficients), (self.sampling_steps, batch, samples, *coefficients)

    def predict(
        self,
        history: np.ndarray,
        samples: int = 1,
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
        repeatable, and draws whichever of the two is not given.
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
        if self.runtime_for(batch, samples, layout.num_joints) == "onnx":
            feeds = {"history": batch_history, "eps": eps.numpy(), "inpaint_noise": noise.numpy()}
            positions = self._session(layout).run(None, feeds)[0]
        else:
            positions = self._torch_futures(layout, batch_history, eps, noise)
        return positions[0] if single else positions

    def runtime_for(self, batch: int, samples: int, joints: int | None = None) -> str:
        """'torch' or 'onnx': what `predict` runs B histories of `joints` with K samples on."""
        if self.runtime == "torch" or (self.runtime == "auto" and batch * samples > ONNX_FASTER_UP_TO):
            return "torch"
        if self.runtime == "auto" and self._onnx_unavailable():
            return "torch"
        layout = self.layouts[joints or max(self.layouts)]
        return "onnx" if self._session(layout) is not None else "torch"

    def _torch_futures(
        self, layout: JointLayout, history: np.ndarray, eps: torch.Tensor, noise: torch.Tensor
    ) -> np.ndarray:
        device = self._predictor.device
        graph = PredictionGraph(self._predictor, layout, self._predictor.network)
        with torch.inference_mode():
            positions = graph(torch.from_numpy(history).to(device), eps.to(device), noise.to(device))
        return positions.cpu().numpy()

    def _onnx_unavailable(self) -> str | None:
        """Why this model cannot run in ONNX Runtime here, or None."""
        if self.sampling_steps != 1:
            return f"the ONNX graph is for one-step models; this one takes {self.sampling_steps} steps"
        if self._predictor.device.type != "cpu" or self._predictor.precision != "float32":
            return "ONNX Runtime runs here on the CPU in float32"
        try:
            import onnxruntime  # noqa: F401
            import onnxscript  # noqa: F401
        except ImportError:
            return "it needs the onnx extra: pip install 'swiftdiff[onnx]'"
        return None

    def _session(self, layout: JointLayout):
        """The layout's ONNX Runtime session, exported (or found in the cache) and checked against
        the torch path on first use; None where auto found them apart."""
        if layout.num_joints in self._sessions:
            return self._sessions[layout.num_joints]
        import onnxruntime

        model = self._predictor.model
        digest = weights_digest(model.state_dict())[:20]
        name = f"{digest}-{layout.num_joints}j-opset{ONNX_OPSET}-torch{torch.__version__}.onnx"
        path = (self._onnx_cache or onnx_cache_folder()) / name
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads, options.inter_op_num_threads = torch.get_num_threads(), 1
        cpu = ["CPUExecutionProvider"]
        try:
            session = onnxruntime.InferenceSession(path.read_bytes(), options, providers=cpu)
        except Exception:  # not exported yet, or a damaged cache file (ONNX Runtime's errors have no common base)
            session = onnxruntime.InferenceSession(self._exported(layout, path), options, providers=cpu)
        apart = self._onnx_disagreement(session, layout)
        if apart > ONNX_AGREEMENT_M:
            message = f"ONNX Runtime's futures are {apart:.2g} m from the torch path's (more than {ONNX_AGREEMENT_M:g})"
            if self.runtime == "onnx":
                raise SwiftDiffError(message)
            warnings.warn(f"{message}: predicting with torch", RuntimeWarning, stacklevel=3)
            session = None
        self._sessions[layout.num_joints] = session
        return session

    def _exported(self, layout: JointLayout, path: Path) -> bytes:
        """The layout's graph, exported to `path`, or only for this process where that cannot be written."""
        try:
            return write_onnx_graph(self._predictor, layout, path).read_bytes()
        except OSError:
            with tempfile.TemporaryDirectory() as folder:
                return write_onnx_graph(self._predictor, layout, Path(folder) / path.name).read_bytes()

    def _onnx_disagreement(self, session, layout: JointLayout) -> float:
        """The largest distance, in metres, between both runtimes' futures of one fixed probe."""
        rng = np.random.default_rng(0)
        history = rng.normal(0.0, 0.3, (1, self.t_his, layout.num_joints, 3)).astype(np.float32)
        eps_shape, noise_shape = self.noise_shapes(1, ONNX_FASTER_UP_TO)
        eps = rng.standard_normal(eps_shape, dtype=np.float32)
        noise = rng.standard_normal(noise_shape, dtype=np.float32)
        expected = self._torch_futures(layout, history, torch.from_numpy(eps), torch.from_numpy(noise))
        got = session.run(None, {"history": history, "eps": eps, "inpaint_noise": noise})[0]
        return float(np.abs(got - expected).max())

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


ONNX_OPSET = 20  # what torch 2.13's exporter emits for this graph, and ONNX Runtime 1.32 runs
ONNX_EXAMPLE = (2, 3)  # B and K of the traced example; both stay dynamic in the graph


def export_onnx(checkpoint: Checkpoint, out: Path, *, joints: int | None = None) -> Path:
    """One ONNX graph of the whole one-step prediction, inputs `history` (B, t_his, J, 3), `eps`
    (B, K, 20, D) and `inpaint_noise` (1, B, K, 20, D), output `futures` (B, K, t_pred, J, 3), with B
    and K dynamic; `joints` picks the layout (default: H36M's 32, AMASS's 22)."""
    if checkpoint.num_sampling_steps != 1:
        raise SwiftDiffError(
            f"ONNX export is for one-step models (students, one-step teachers); this is a "
            f"{checkpoint.num_sampling_steps}-step teacher"
        )
    try:
        import onnxscript  # noqa: F401  (the exporter needs it; imported here to name the missing extra)
    except ImportError:
        raise SwiftDiffError("ONNX export needs the onnx extra: pip install 'swiftdiff[onnx]'") from None
    layouts = {layout.num_joints: layout for layout in LAYOUTS[checkpoint.dataset]}
    joints = joints or max(layouts)
    if joints not in layouts:
        raise SwiftDiffError(f"a {checkpoint.dataset} model has no {joints}-joint layout (choose {sorted(layouts)})")
    return write_onnx_graph(Predictor.from_checkpoint(checkpoint, torch.device("cpu")), layouts[joints], out)


def write_onnx_graph(predictor: Predictor, layout: JointLayout, out: Path) -> Path:
    """`export_onnx` of a one-step CPU predictor's plain module, for one layout."""
    graph = PredictionGraph(predictor, layout, predictor.model).eval()
    batch, samples = ONNX_EXAMPLE
    eps_shape = (batch, samples, *predictor.coefficient_shape(1)[1:])
    example = (
        torch.zeros(batch, predictor.config.t_his, layout.num_joints, 3),
        torch.zeros(eps_shape),
        torch.zeros(1, *eps_shape),
    )
    dims = {"batch": torch.export.Dim("batch"), "samples": torch.export.Dim("samples")}
    dynamic = {
        "history": {0: dims["batch"]},
        "eps": {0: dims["batch"], 1: dims["samples"]},
        "inpaint_noise": {1: dims["batch"], 2: dims["samples"]},
    }
    exporter_log = logging.getLogger("torch.onnx")
    level = exporter_log.level
    with written_whole(out) as partial, warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")  # the exporter's notes on its own internals, here and in its log
        exporter_log.setLevel(logging.ERROR)
        torch.onnx.export(
            graph, example, str(partial), input_names=["history", "eps", "inpaint_noise"], output_names=["futures"],
            dynamic_shapes=dynamic, opset_version=ONNX_OPSET, dynamo=True, external_data=False,
        )  # fmt: skip
        exporter_log.setLevel(level)
    return out

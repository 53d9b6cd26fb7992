"""ONNX Runtime as a runtime of the API: one session per joint layout of a one-step model's graph,
exported on first use (seconds, once: kept in a cache folder between runs) and checked against the
torch path before it serves."""

import os
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from swiftdiff.checkpoint import weights_digest
from swiftdiff.data.layouts import JointLayout
from swiftdiff.errors import SwiftDiffError
from swiftdiff.export.graph import ONNX_OPSET, noise_shapes, write_onnx_graph
from swiftdiff.prediction import Predictor

# B x K up to which ONNX Runtime's whole graph beat the packed torch path on the 2-core CPU (paper-size
# balance student: K = 1 4.8-5.2 against 8.0-10.0 ms, K = 2 8.6-9.1 against 10.6-12.2, K = 3 even,
# K >= 5 torch ahead; `python -m benchmarks.latency --runtimes`, benchmarks/RESULTS.md).
ONNX_FASTER_UP_TO = 2
ONNX_AGREEMENT_M = 1e-4  # ONNX Runtime is used only where its futures are the torch path's within this

# layout, history (B, t_his, J, 3), eps, inpaint_noise -> futures (B, K, t_pred, J, 3)
Futures = Callable[[JointLayout, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def onnx_cache_folder() -> Path:
    """Where exported graphs are kept between runs: $XDG_CACHE_HOME/swiftdiff/onnx (~/.cache)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "swiftdiff" / "onnx"


def onnx_unavailable(predictor: Predictor) -> str | None:
    """Why this model cannot run in ONNX Runtime here, or None."""
    if predictor.sampler.num_steps != 1:
        return f"the ONNX graph is for one-step models; this one takes {predictor.sampler.num_steps} steps"
    if predictor.device.type != "cpu" or predictor.precision != "float32":
        return "ONNX Runtime runs here on the CPU in float32"
    try:
        import onnxruntime  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError:
        return "it needs the onnx extra: pip install 'swiftdiff[onnx]'"
    return None


class OnnxRuntime:
    """The sessions of one predictor's graph. `reference` is the torch path the probe compares
    with; `strict` (the runtime was asked for by name) makes a disagreement an error, else the
    layout is served by torch with a warning."""

    def __init__(self, predictor: Predictor, reference: Futures, *, cache: Path | None, strict: bool) -> None:
        self.predictor, self.reference, self.cache, self.strict = predictor, reference, cache, strict
        self._sessions: dict[int, object | None] = {}  # joints -> session; None: not usable

    def run(self, layout: JointLayout, history: np.ndarray, eps: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return self.session(layout).run(None, {"history": history, "eps": eps, "inpaint_noise": noise})[0]

    def session(self, layout: JointLayout):
        """The layout's session, exported (or found in the cache) and checked on first use; None
        where it disagrees with torch and the runtime is not strict."""
        if layout.num_joints in self._sessions:
            return self._sessions[layout.num_joints]
        import onnxruntime

        digest = weights_digest(self.predictor.model.state_dict())[:20]
        name = f"{digest}-{layout.num_joints}j-opset{ONNX_OPSET}-torch{torch.__version__}.onnx"
        path = (self.cache or onnx_cache_folder()) / name
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads, options.inter_op_num_threads = torch.get_num_threads(), 1
        cpu = ["CPUExecutionProvider"]
        try:
            session = onnxruntime.InferenceSession(path.read_bytes(), options, providers=cpu)
        except Exception:  # not exported yet, or a damaged cache file (ONNX Runtime's errors have no common base)
            session = onnxruntime.InferenceSession(self._exported(layout, path), options, providers=cpu)
        apart = self._disagreement(session, layout)
        if apart > ONNX_AGREEMENT_M:
            message = f"ONNX Runtime's futures are {apart:.2g} m from the torch path's (more than {ONNX_AGREEMENT_M:g})"
            if self.strict:
                raise SwiftDiffError(message)
            warnings.warn(f"{message}: predicting with torch", RuntimeWarning, stacklevel=3)
            session = None
        self._sessions[layout.num_joints] = session
        return session

    def _exported(self, layout: JointLayout, path: Path) -> bytes:
        """The layout's graph, exported to `path`, or only for this process where that cannot be written."""
        print(f"notice: building this model's ONNX graph for {layout.num_joints} joints, once (tens of seconds; "
              f"kept in {path.parent})", file=sys.stderr, flush=True)  # fmt: skip
        try:
            return write_onnx_graph(self.predictor, layout, path).read_bytes()
        except OSError:
            with tempfile.TemporaryDirectory() as folder:
                return write_onnx_graph(self.predictor, layout, Path(folder) / path.name).read_bytes()

    def _disagreement(self, session, layout: JointLayout) -> float:
        """The largest distance, in metres, between both runtimes' futures of one fixed probe."""
        rng = np.random.default_rng(0)
        history = rng.normal(0.0, 0.3, (1, self.predictor.config.t_his, layout.num_joints, 3)).astype(np.float32)
        eps_shape, noise_shape = noise_shapes(self.predictor, 1, ONNX_FASTER_UP_TO)
        eps = rng.standard_normal(eps_shape, dtype=np.float32)
        noise = rng.standard_normal(noise_shape, dtype=np.float32)
        expected = self.reference(layout, history, eps, noise)
        got = session.run(None, {"history": history, "eps": eps, "inpaint_noise": noise})[0]
        return float(np.abs(got - expected).max())

"""The whole prediction as one function of tensors, and its ONNX export.

Shapes: B observations, K samples, J joints of the layout, S the sampler's steps (1 for a
one-step model), L = 20 DCT coefficients, D = 3 x (the joints a model sees).
"""

import contextlib
import io
import logging
import warnings
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from swiftdiff.checkpoint import Checkpoint
from swiftdiff.data.layouts import LAYOUTS, JointLayout
from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import written_whole
from swiftdiff.prediction import Predictor

ONNX_OPSET = 20  # what torch 2.13's exporter emits for this graph, and ONNX Runtime 1.32 runs
ONNX_EXAMPLE = (2, 3)  # B and K of the traced example; both stay dynamic in the graph


class PredictionGraph(nn.Module):
    """The whole prediction for one joint layout: the layout's features (swiftdiff/data/layouts.py),
    `Predictor.futures` through `network`, the layout's positions back. The API's torch runtime
    runs it with the network's fastest form; the ONNX export traces it with the plain module.

        history (B, t_his, J, 3), eps (B, K, L, D), inpaint_noise (S, B, K, L, D) -> (B, K, t_pred, J, 3)
    """

    def __init__(self, predictor: Predictor, layout: JointLayout, network: Callable[..., torch.Tensor]) -> None:
        super().__init__()
        self.predictor, self.layout, self.network = predictor, layout, network

    def forward(self, history: torch.Tensor, eps: torch.Tensor, inpaint_noise: torch.Tensor) -> torch.Tensor:
        futures = self.predictor.futures(self.layout.features(history), eps, inpaint_noise, self.network)
        return self.layout.positions(futures, history)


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
    return write_onnx(graph, example, out, dynamic, outputs=["futures"])


def write_onnx(
    module: nn.Module, example: tuple[torch.Tensor, ...], out: Path, dynamic: dict, *, outputs: list[str]
) -> Path:
    """`module` exported at ONNX_OPSET by torch's dynamo exporter, its inputs named as `dynamic`
    names them, written whole to `out`; the exporter's notes on its own internals kept quiet."""
    exporter_log = logging.getLogger("torch.onnx")
    level = exporter_log.level
    with written_whole(out) as partial, warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")  # here and in its log
        exporter_log.setLevel(logging.ERROR)
        try:
            torch.onnx.export(
                module, example, str(partial), input_names=list(dynamic), output_names=outputs,
                dynamic_shapes=dynamic, opset_version=ONNX_OPSET, dynamo=True, external_data=False,
            )  # fmt: skip
        finally:
            exporter_log.setLevel(level)
    return out


def noise_shapes(predictor: Predictor, batch: int, samples: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The shapes of the graph's `eps`, (B, K, L, D), and `inpaint_noise`, (S, B, K, L, D)."""
    coefficients = predictor.coefficient_shape(1)[1:]
    return (batch, samples, *coefficients), (predictor.sampler.num_steps, batch, samples, *coefficients)

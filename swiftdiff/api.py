"""The Python API of a trained model: joint positions in metres in, sampled futures out.

    predictor = swiftdiff.load_predictor("best.pt")
    futures = predictor.predict(history, samples=10, seed=0)   # (10, t_pred, J, 3)

Shapes: B observations, K samples, J joints of the layout, S the sampler's steps (1 for a
one-step model), L = 20 DCT coefficients, D = 3 x (the joints a model sees).
"""

import contextlib
import io
import logging
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from swiftdiff.checkpoint import Checkpoint, load_checkpoint
from swiftdiff.data import DatasetConfig, dataset_config
from swiftdiff.data.skeleton import H36M_DROPPED_ANCHORS, H36M_FILE_JOINTS, H36M_KEPT_JOINTS
from swiftdiff.device import resolve_device
from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import written_whole
from swiftdiff.prediction import Predictor


@dataclass(frozen=True)
class JointLayout:
    """How positions of one layout become a model's features, and its futures positions again."""

    name: str
    num_joints: int
    kept: tuple[int, ...]  # the joints the model sees, root first
    relative: bool  # True: the layout stores the non-root joints relative to the root already
    anchors: dict[int, int]  # a joint the model does not see -> the kept joint it moves with

    def features(self, history: torch.Tensor) -> torch.Tensor:
        """(B, t_his, J, 3) -> the model's (B, t_his, D)."""
        kept = history[:, :, list(self.kept)]
        pose = kept[:, :, 1:] if self.relative else kept[:, :, 1:] - kept[:, :, :1]
        return pose.flatten(2)

    def positions(self, futures: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """(B, K, T, D) root-relative futures -> (B, K, T, J, 3) in the layout: the root held at its
        last observed position, each unseen joint at its last observed offset from its anchor."""
        pose = futures.unflatten(-1, (-1, 3))  # (B, K, T, J_kept - 1, 3)
        last = history[:, -1][:, None, None]  # (B, 1, 1, J, 3)
        root = last[..., self.kept[0], :]
        joints: dict[int, torch.Tensor] = {self.kept[0]: root.expand_as(pose[..., 0, :])}
        for index, joint in enumerate(self.kept[1:]):
            joints[joint] = pose[..., index, :] if self.relative else pose[..., index, :] + root
        for joint, anchor in self.anchors.items():
            joints[joint] = joints[anchor] + (last[..., joint, :] - last[..., anchor, :])
        return torch.stack([joints[joint] for joint in range(self.num_joints)], dim=-2)


class PredictionGraph(nn.Module):
    """The whole prediction as one function of tensors, for one joint layout: features from the
    joints, the DCT condition, the sampler's steps through `network`, the inverse DCT, joints back.
    `MotionPredictor.predict` runs it with the network's fastest form; the ONNX export traces it
    with the plain module.

        history (B, t_his, J, 3), eps (B, K, L, D), inpaint_noise (S, B, K, L, D) -> (B, K, t_pred, J, 3)
    """

    def __init__(self, predictor: Predictor, layout: JointLayout, network: Callable[..., torch.Tensor]) -> None:
        super().__init__()
        self.predictor, self.layout, self.network = predictor, layout, network

    def forward(self, history: torch.Tensor, eps: torch.Tensor, inpaint_noise: torch.Tensor) -> torch.Tensor:
        basis, t_his = self.predictor.basis, self.predictor.config.t_his
        cond = basis.condition(self.layout.features(history))  # (B, L, D)
        cond = (cond.unsqueeze(1) + torch.zeros_like(eps)).flatten(0, 1)  # (B*K, L, D), row b*K + k
        y = self.predictor.sampler.sample(self.network, cond, eps.flatten(0, 1), inpaint_noise.flatten(1, 2))
        futures = basis.inverse(y)[:, t_his:]  # (B*K, t_pred, D)
        return self.layout.positions(futures.unflatten(0, (eps.shape[0], eps.shape[1])), history)


H36M_LAYOUTS = (
    JointLayout("h36m (DLow, 32 joints)", H36M_FILE_JOINTS, H36M_KEPT_JOINTS, False, H36M_DROPPED_ANCHORS),
    JointLayout("h36m (17 kept joints)", len(H36M_KEPT_JOINTS), tuple(range(len(H36M_KEPT_JOINTS))), False, {}),
)
AMASS_LAYOUTS = (JointLayout("amass (BeLFusion, 22 joints)", 22, tuple(range(22)), True, {}),)
LAYOUTS = {"h36m": H36M_LAYOUTS, "amass": AMASS_LAYOUTS}


class MotionPredictor:
    """A trained model (a SwiftDiff student, an exported trial, a one-step or an S-step teacher) and
    the joint layouts of the data it was trained on."""

    def __init__(self, predictor: Predictor, dataset: str) -> None:
        self._predictor = predictor
        self.config: DatasetConfig = dataset_config(dataset)
        self.layouts = {layout.num_joints: layout for layout in LAYOUTS[dataset]}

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
        if samples < 1:
            raise SwiftDiffError(f"samples must be at least 1, got {samples}")
        batch = len(batch_history)
        eps_shape, noise_shape = self.noise_shapes(batch, samples)
        generator = torch.Generator()
        if seed is None:
            generator.seed()  # a fresh, non-deterministic seed
        else:
            generator.manual_seed(seed)
        eps = self._noise("eps", eps, eps_shape, single, generator)
        noise = self._noise("inpaint_noise", inpaint_noise, noise_shape, single, generator)
        device = self._predictor.device
        graph = PredictionGraph(self._predictor, layout, self._predictor.network)
        with torch.inference_mode():
            positions = graph(torch.from_numpy(batch_history).to(device), eps.to(device), noise.to(device))
        positions = positions.cpu().numpy()
        return positions[0] if single else positions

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


def load_predictor(path: str | Path, device: str = "cpu", precision: str = "float32") -> MotionPredictor:
    """Any checkpoint this project writes (a student, an exported trial, a one-step or an S-step
    teacher) ready to predict on `device`, in `precision` (bfloat16: SwiftDiff students on CPUs
    with AMX or AVX-512 BF16)."""
    checkpoint = load_checkpoint(Path(path))
    predictor = Predictor.from_checkpoint(checkpoint, resolve_device(device), precision)
    return MotionPredictor(predictor, checkpoint.dataset)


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
    predictor = Predictor.from_checkpoint(checkpoint, torch.device("cpu"))
    layouts = {layout.num_joints: layout for layout in LAYOUTS[checkpoint.dataset]}
    joints = joints or max(layouts)
    if joints not in layouts:
        raise SwiftDiffError(f"a {checkpoint.dataset} model has no {joints}-joint layout (choose {sorted(layouts)})")
    graph = PredictionGraph(predictor, layouts[joints], predictor.model).eval()
    batch, samples = ONNX_EXAMPLE
    eps_shape = (batch, samples, *predictor.coefficient_shape(1)[1:])
    example = (
        torch.zeros(batch, predictor.config.t_his, joints, 3), torch.zeros(eps_shape), torch.zeros(1, *eps_shape)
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

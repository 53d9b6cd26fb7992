"""The Python API of a trained model: joint positions in metres in, sampled futures out.

    predictor = swiftdiff.load_predictor("best.pt")
    futures = predictor.predict(history, samples=10, seed=0)   # (10, t_pred, J, 3)

Shapes: B observations, K samples, J joints of the layout, S the sampler's steps (1 for a
one-step model), L = 20 DCT coefficients, D = 3 x (the joints a model sees).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.data import DatasetConfig, dataset_config
from swiftdiff.data.skeleton import H36M_DROPPED_ANCHORS, H36M_FILE_JOINTS, H36M_KEPT_JOINTS
from swiftdiff.device import resolve_device
from swiftdiff.errors import SwiftDiffError
from swiftdiff.prediction import Predictor


@dataclass(frozen=True)
class JointLayout:
    """How positions of one layout become a model's features and its futures positions again."""

    name: str
    num_joints: int
    kept: tuple[int, ...]  # the joints the model sees, root first
    relative: bool  # True: the file stores the non-root joints relative to the root already
    anchors: dict[int, int]  # a joint the model does not see -> the kept joint it moves with

    def features(self, history: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, t_his, J, 3) -> the model's (B, t_his, D) and the last observed root (B, 3)."""
        kept = history[:, :, list(self.kept)]
        pose = kept[:, :, 1:] if self.relative else kept[:, :, 1:] - kept[:, :, :1]
        return pose.reshape(*pose.shape[:2], -1), history[:, -1, self.kept[0]]

    def positions(self, futures: np.ndarray, history: np.ndarray) -> np.ndarray:
        """(B, K, T, D) root-relative futures -> (B, K, T, J, 3) in the layout, the root held at
        its last observed position and each unseen joint at its last observed offset from its anchor."""
        batch, samples, frames = futures.shape[:3]
        pose = futures.reshape(batch, samples, frames, -1, 3)
        root = history[:, -1, self.kept[0]][:, None, None, None]  # (B, 1, 1, 1, 3)
        out = np.zeros((batch, samples, frames, self.num_joints, 3), dtype=np.float32)
        out[..., self.kept[0], :] = root[..., 0, :]
        out[..., list(self.kept[1:]), :] = pose if self.relative else pose + root
        last = history[:, -1]  # (B, J, 3)
        for joint, anchor in self.anchors.items():
            offset = (last[:, joint] - last[:, anchor])[:, None, None]
            out[..., joint, :] = out[..., anchor, :] + offset
        return out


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
        features, _ = layout.features(batch_history)
        futures = self._predictor.futures(
            torch.from_numpy(features), eps.reshape(batch * samples, *eps_shape[2:]),
            noise.reshape(self.sampling_steps, batch * samples, *eps_shape[2:]),
        ).cpu().numpy()  # fmt: skip
        positions = layout.positions(futures, batch_history)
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

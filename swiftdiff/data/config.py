"""The fixed settings of each benchmark dataset (docs/method.md, "Symbols and shapes" and "Evaluation conventions")."""

from dataclasses import dataclass

from swiftdiff.data.skeleton import AMASS, H36M, Skeleton
from swiftdiff.errors import SwiftDiffError


@dataclass(frozen=True)
class DatasetConfig:
    name: str
    skeleton: Skeleton
    t_his: int
    t_pred: int
    fps: int
    multimodal_threshold: float  # metres, on the last observed pose
    test_step: int  # frames between consecutive test windows of one sequence
    vertical_axis: int  # coordinate index of "up", the axis of the rotation augmentation

    @property
    def t_total(self) -> int:
        return self.t_his + self.t_pred

    @property
    def num_joints(self) -> int:
        """J: joints a model sees, the root dropped."""
        return self.skeleton.num_joints - 1

    @property
    def input_feats(self) -> int:
        """3J: features per frame."""
        return 3 * self.num_joints


H36M_CONFIG = DatasetConfig(
    name="h36m", skeleton=H36M, t_his=25, t_pred=100, fps=50,
    multimodal_threshold=0.5, test_step=25, vertical_axis=2,
)  # fmt: skip
AMASS_CONFIG = DatasetConfig(
    name="amass", skeleton=AMASS, t_his=30, t_pred=120, fps=60,
    multimodal_threshold=0.4, test_step=30, vertical_axis=2,
)  # fmt: skip

DATASETS = {config.name: config for config in (H36M_CONFIG, AMASS_CONFIG)}


def dataset_config(name: str) -> DatasetConfig:
    try:
        return DATASETS[name]
    except KeyError:
        raise SwiftDiffError(f"unknown dataset '{name}' (choose from: {', '.join(DATASETS)})") from None

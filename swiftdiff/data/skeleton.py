"""Skeleton topologies of the two benchmark layouts, as the loaders deliver them.

Joint indices are those of the full layout (root included); the loaders drop the root, so a model
sees joints 1..J of these lists. `parents[j]` is -1 for the root.
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class Skeleton:
    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]

    @property
    def num_joints(self) -> int:
        return len(self.parents)

    def bones(self) -> list[tuple[int, int]]:
        """(parent, child) pairs, root excluded as a child."""
        return [(parent, child) for child, parent in enumerate(self.parents) if parent >= 0]


# The 17 joints DLow keeps of the 32 in `data_3d_h36m.npz`, in the order it keeps them.
H36M_KEPT_JOINTS = (0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27)
H36M_FILE_JOINTS = 32
# Each of the 15 joints DLow drops, with the kept joint nearest to it (toes and foot sites by the
# ankles, the hand sites by the wrists, the collars by the thorax, the lower spine by the pelvis),
# as the synthetic dataset writes them: a predicted future carries a dropped joint along with it.
H36M_DROPPED_ANCHORS = {
    4: 3, 5: 3, 9: 8, 10: 8, 11: 0, 16: 13, 20: 19, 21: 19, 22: 19, 23: 19, 24: 13, 28: 27, 29: 27, 30: 27, 31: 27,
}  # fmt: skip

H36M = Skeleton(
    name="h36m",
    joint_names=(
        "pelvis", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle",
        "spine", "thorax", "nose", "head",
        "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist",
    ),
    parents=(-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15),
)  # fmt: skip

AMASS = Skeleton(
    name="amass",
    joint_names=(
        "pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle",
        "spine3", "l_foot", "r_foot", "neck", "l_collar", "r_collar", "head",
        "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
    ),
    parents=(-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19),
)  # fmt: skip

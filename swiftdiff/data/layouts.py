"""The joint layouts a dataset's files come in, and the one mapping between a layout's positions
and the pose a model sees: the kept joints relative to the root, the root dropped. The loaders
read files through it, and predictions go back through it (the root held at its last observed
position, each joint the model does not see at its last observed offset from its anchor).

`pose` and `features` work on numpy arrays (the loaders) and torch tensors (the prediction, and the
ONNX graph traced from it) alike, `positions` on tensors; none imports torch, so the data layer
stays light."""

from dataclasses import dataclass

from swiftdiff.data.skeleton import H36M_DROPPED_ANCHORS, H36M_FILE_JOINTS, H36M_KEPT_JOINTS


@dataclass(frozen=True)
class JointLayout:
    name: str
    num_joints: int
    kept: tuple[int, ...]  # the joints the model sees, root first
    relative: bool  # True: the layout stores the non-root joints relative to the root already
    anchors: dict[int, int]  # a joint the model does not see -> the kept joint it moves with

    def pose(self, positions):
        """(..., J, 3) -> (..., J_kept - 1, 3): the kept joints relative to the root, root dropped."""
        kept = positions[..., list(self.kept), :]
        return kept[..., 1:, :] if self.relative else kept[..., 1:, :] - kept[..., :1, :]

    def features(self, positions):
        """(..., J, 3) -> the model's (..., D), D = 3 (J_kept - 1)."""
        pose = self.pose(positions)
        return pose.reshape(*pose.shape[:-2], -1)

    def positions(self, futures, history):
        """(B, K, T, D) futures -> (B, K, T, J, 3) in the layout, placed by `history` (B, t_his, J, 3):
        the root at its last observed position, each unseen joint at its last observed offset from
        its anchor."""
        pose = futures.reshape(*futures.shape[:-1], -1, 3)  # (B, K, T, J_kept - 1, 3)
        last = history[:, -1][:, None, None]  # (B, 1, 1, J, 3)
        root = last[..., self.kept[0], :]
        out = futures.new_empty((*pose.shape[:-2], self.num_joints, 3))
        out[..., self.kept[0], :] = root
        out[..., list(self.kept[1:]), :] = pose if self.relative else pose + root[..., None, :]
        for joint, anchor in self.anchors.items():
            out[..., joint, :] = out[..., anchor, :] + (last[..., joint, :] - last[..., anchor, :])
        return out


H36M_LAYOUTS = (
    JointLayout("h36m (DLow, 32 joints)", H36M_FILE_JOINTS, H36M_KEPT_JOINTS, False, H36M_DROPPED_ANCHORS),
    JointLayout("h36m (17 kept joints)", len(H36M_KEPT_JOINTS), tuple(range(len(H36M_KEPT_JOINTS))), False, {}),
)
AMASS_LAYOUTS = (JointLayout("amass (BeLFusion, 22 joints)", 22, tuple(range(22)), True, {}),)
LAYOUTS = {"h36m": H36M_LAYOUTS, "amass": AMASS_LAYOUTS}
H36M_FILE_LAYOUT, AMASS_FILE_LAYOUT = H36M_LAYOUTS[0], AMASS_LAYOUTS[0]  # as the benchmark files store them

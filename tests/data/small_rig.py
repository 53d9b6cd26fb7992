"""A small BVH rig with hand-checkable geometry, written as a file for the importer's tests.

The rig, Y up, in centimetres (legs 45 + 40 = 85 cm, so `--units auto` finds cm):

    Hips            root, channels Xposition Yposition Zposition Zrotation Xrotation Yrotation
      UpperLeg_L    (10, 0, 0)  -> LowerLeg_L (0, -45, 0) -> Foot_L (0, -40, 0) -> end (0, 0, 10)
      UpperLeg_R    (-10, 0, 0) -> LowerLeg_R (0, -45, 0) -> Foot_R (0, -40, 0) -> end (0, 0, 10)
      Spine         (0, 10, 0)  -> Chest (0, 15, 0) -> Neck (0, 20, 0) -> Head (0, 10, 0) -> end (0, 15, 0)
        Chest -> Shoulder_L (5, 15, 0) -> UpperArm_L (10, 0, 0) -> LowerArm_L (25, 0, 0) -> Hand_L (25, 0, 0)
        Chest -> Shoulder_R (-5, 15, 0) -> UpperArm_R (-10, 0, 0) -> LowerArm_R (-25, 0, 0) -> Hand_R (-25, 0, 0)
"""

from pathlib import Path

import numpy as np

# (name, parent, offset, channels, end site)
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
ROT = ("Zrotation", "Xrotation", "Yrotation")
SMALL_RIG = (
    ("Hips", None, (0, 0, 0), ROOT_CHANNELS, None),
    ("UpperLeg_L", "Hips", (10, 0, 0), ROT, None),
    ("LowerLeg_L", "UpperLeg_L", (0, -45, 0), ROT, None),
    ("Foot_L", "LowerLeg_L", (0, -40, 0), ROT, (0, 0, 10)),
    ("UpperLeg_R", "Hips", (-10, 0, 0), ROT, None),
    ("LowerLeg_R", "UpperLeg_R", (0, -45, 0), ROT, None),
    ("Foot_R", "LowerLeg_R", (0, -40, 0), ROT, (0, 0, 10)),
    ("Spine", "Hips", (0, 10, 0), ROT, None),
    ("Chest", "Spine", (0, 15, 0), ROT, None),
    ("Neck", "Chest", (0, 20, 0), ROT, None),
    ("Head", "Neck", (0, 10, 0), ROT, (0, 15, 0)),
    ("Shoulder_L", "Chest", (5, 15, 0), ROT, None),
    ("UpperArm_L", "Shoulder_L", (10, 0, 0), ROT, None),
    ("LowerArm_L", "UpperArm_L", (25, 0, 0), ROT, None),
    ("Hand_L", "LowerArm_L", (25, 0, 0), ROT, None),
    ("Shoulder_R", "Chest", (-5, 15, 0), ROT, None),
    ("UpperArm_R", "Shoulder_R", (-10, 0, 0), ROT, None),
    ("LowerArm_R", "UpperArm_R", (-25, 0, 0), ROT, None),
    ("Hand_R", "LowerArm_R", (-25, 0, 0), ROT, None),
)


def renamed(rig, names: dict[str, str]):
    return tuple(
        (names.get(name, name), names.get(parent, parent), offset, channels, end)
        for name, parent, offset, channels, end in rig
    )


def write_bvh(path: Path, rig, motion: np.ndarray, frame_time: float) -> Path:
    """A BVH file of `rig` with `motion` (frames, channels): the channels in the rig's order."""
    children: dict[str | None, list] = {}
    for joint in rig:
        children.setdefault(joint[1], []).append(joint)
    lines = ["HIERARCHY"]

    def emit(joint, depth: int) -> None:
        name, parent, offset, channels, end = joint
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if parent is None else 'JOINT'} {name}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in offset)}")
        lines.append(f"{pad}  CHANNELS {len(channels)} {' '.join(channels)}")
        for child in children.get(name, []):
            emit(child, depth + 1)
        if end is not None:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {' '.join(map(str, end))}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit(children[None][0], 0)
    lines += ["MOTION", f"Frames: {len(motion)}", f"Frame Time: {frame_time}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in motion]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def channel_count(rig) -> int:
    return sum(len(joint[3]) for joint in rig)


def standing(rig, frames: int, height: float = 90.0) -> np.ndarray:
    """`frames` frames of the rest pose, the root `height` up (Y), walking slowly along X."""
    motion = np.zeros((frames, channel_count(rig)))
    motion[:, 0] = np.arange(frames) * 0.5
    motion[:, 1] = height
    return motion


def column(rig, joint: str, channel: str) -> int:
    """The motion column of `joint`'s `channel` (the rig lists joints in file order)."""
    before = 0
    for name, _, _, channels, _ in rig:
        if name == joint:
            return before + channels.index(channel)
        before += len(channels)
    raise KeyError(joint)

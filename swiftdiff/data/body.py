"""The body a clip describes, in metres: the measures `data info` prints and the checks `data import`
makes before anything is written, so a wrong unit or a rig read with doubled bones is seen at once.

Notation:
    F   frames      roles: those of rigs.LAYOUT_ROLES

    landmarks   role -> (F, 3) metres
"""

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from swiftdiff.data.bvh import BvhClip
from swiftdiff.errors import DataError

STRETCH_TOLERANCE = 0.05  # a bone's animated length may differ from its rest length by 5 % ...
STRETCH_FLOOR = 0.01  # ... plus 1 % of the leg, so that millimetre bones do not count
PLAUSIBLE_HEIGHT_M = (1.0, 2.3)


@dataclass(frozen=True)
class Body:
    """Medians over frames, metres. height: the standing height above the ankle, measured along
    the body: ankle to knee to hip (the mean of the sides), then pelvis to spine to neck to head to
    head top, so that a bow, a crouch or a dash leaning forward does not shrink it."""

    leg: float  # hip to knee to ankle, mean of the sides
    torso: float  # pelvis to neck
    arm_span: float  # wrist to elbow to shoulder, across to the other shoulder, to its elbow and wrist
    height: float
    head_top_above_head: float | None  # None where the layout has no head top


def _length(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a - b, axis=-1)


def _chain(landmarks: dict[str, np.ndarray], *roles: str) -> np.ndarray:
    return sum(_length(landmarks[a], landmarks[b]) for a, b in pairwise(roles))


def measure_body(landmarks: dict[str, np.ndarray]) -> Body:
    leg = (_chain(landmarks, "hip_l", "knee_l", "ankle_l") + _chain(landmarks, "hip_r", "knee_r", "ankle_r")) / 2
    span = _chain(landmarks, "wrist_l", "elbow_l", "shoulder_l", "shoulder_r", "elbow_r", "wrist_r")
    head_top = landmarks.get("head_top")
    upper = ("pelvis", "spine", "neck", "head") + (("head_top",) if head_top is not None else ())
    return Body(
        leg=float(np.median(leg)),
        torso=float(np.median(_length(landmarks["pelvis"], landmarks["neck"]))),
        arm_span=float(np.median(span)),
        height=float(np.median(leg + _chain(landmarks, *upper))),
        head_top_above_head=None if head_top is None else float(np.median(_length(head_top, landmarks["head"]))),
    )


def measure_sequences(frames: list[np.ndarray], roles: tuple[str, ...]) -> Body:
    """The body of a loader's (F, J, 3) root-relative frames, the root dropped (as `MotionData`
    holds them), `roles` the layout's joints root first (`rigs.LAYOUT_ROLES`)."""
    stacked = np.concatenate(frames).astype(np.float64)  # (sum F, J, 3)
    root = np.zeros((len(stacked), 1, 3))
    joints = np.concatenate([root, stacked], axis=1).transpose(1, 0, 2)
    return measure_body(dict(zip(roles, joints, strict=True)))


def descendants(clip: BvhClip, ancestor: int) -> list[int]:
    """The joints below `ancestor` (not itself); parents precede children in a BVH file."""
    below = {ancestor}
    for index, joint in enumerate(clip.joints):
        if joint.parent in below:
            below.add(index)
    return sorted(below - {ancestor})


def check_bones(clip: BvhClip, positions: np.ndarray, pelvis: int, metres_per_unit: float, leg_m: float) -> None:
    """Every bone below the pelvis keeps its rest-pose length (the norm of its OFFSET) in the
    animation: per bone the median over frames, within 5 % plus 1 % of the leg. The bones above
    the pelvis are left out: a rig's root often carries the walk itself.

    A refused clip is one line naming the clip, the bone and both lengths."""
    for child in descendants(clip, pelvis):
        joint = clip.joints[child]
        rest = float(np.linalg.norm(joint.offset)) * metres_per_unit
        moving = float(np.median(_length(positions[:, child], positions[:, joint.parent]))) * metres_per_unit
        if abs(moving - rest) > STRETCH_TOLERANCE * rest + STRETCH_FLOOR * leg_m:
            parent = clip.joints[joint.parent].name
            raise DataError(
                f"{clip.path}: bone {parent} -> {joint.name} is {moving:.3f} m in the animation against "
                f"{rest:.3f} m in the rest pose (more than {STRETCH_TOLERANCE:.0%} apart); pass --allow-stretch "
                "if the rig really stretches"
            )


def check_height(clip: BvhClip, body: Body, units: str) -> None:
    low, high = PLAUSIBLE_HEIGHT_M
    if not low <= body.height <= high:
        raise DataError(
            f"{clip.path}: the person is {body.height:.2f} m tall ({units}; standing, along the body), outside "
            f"{low}-{high} m: pass the right --units (or --allow-stretch for a body this size)"
        )

"""BVH motion capture: the hierarchy, forward kinematics and resampling.

Notation:
    F   frames          N   joints of the file (end sites not counted)

    local rotations    (F, N) scipy Rotation, each joint relative to its parent
    local translations (F, N, 3) in the file's unit: the OFFSET, each axis that has a position
                       channel replaced by that channel
    global positions   (F, N, 3) in the file's unit and axes

A joint's channels apply in the order the file lists them: `Zrotation Yrotation Xrotation` is the
intrinsic rotation Rz @ Ry @ Rx. A joint's position channels are its whole local translation: they
replace its OFFSET, on every joint, the root included. That is how Blender's importer reads them
(its pose location is the channel minus the rest offset) and what rigs with six channels on every
joint mean (MotionBuilder-style exports, whose channels below the root equal the OFFSET in every
frame: adding them would double every bone). Where only the root has position channels and its
OFFSET is zero (the CMU conversion) replacing and adding agree. End sites are kept as the offset of
the joint's first `End Site`; they carry no channels.
"""

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from swiftdiff.errors import DataError

POSITION_CHANNELS = {"xposition": 0, "yposition": 1, "zposition": 2}
ROTATION_CHANNELS = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}


@dataclass(frozen=True)
class BvhJoint:
    name: str
    parent: int  # -1 for the root
    offset: np.ndarray  # (3,)
    channels: tuple[str, ...]  # lower-case channel names, in file order
    end_site: np.ndarray | None  # (3,) offset of the joint's End Site, if it has one


@dataclass(frozen=True)
class BvhClip:
    path: Path
    joints: tuple[BvhJoint, ...]
    frame_time: float  # seconds
    motion: np.ndarray  # (F, channels) float64, as in the file

    @property
    def frames(self) -> int:
        return len(self.motion)

    @property
    def rate(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        return next(i for i, joint in enumerate(self.joints) if joint.name == name)

    def local_transforms(self) -> tuple[Rotation, np.ndarray]:
        """Each frame's local rotations, (F * N,) flattened frame-major, and translations (F, N, 3)."""
        frames, count = self.frames, len(self.joints)
        translations = np.broadcast_to(np.stack([j.offset for j in self.joints]), (frames, count, 3)).copy()
        quaternions = np.zeros((frames, count, 4))
        quaternions[..., 3] = 1.0
        column = 0
        for index, joint in enumerate(self.joints):
            values = self.motion[:, column : column + len(joint.channels)]
            column += len(joint.channels)
            rotation_columns = [k for k, channel in enumerate(joint.channels) if channel in ROTATION_CHANNELS]
            for k, channel in enumerate(joint.channels):
                if channel in POSITION_CHANNELS:
                    translations[:, index, POSITION_CHANNELS[channel]] = values[:, k]
            if rotation_columns:
                order = "".join(ROTATION_CHANNELS[joint.channels[k]] for k in rotation_columns)
                angles = values[:, rotation_columns]
                quaternions[:, index] = Rotation.from_euler(order, angles, degrees=True).as_quat()
        return Rotation.from_quat(quaternions.reshape(-1, 4)), translations

    def resampled(self, rate: float) -> tuple[Rotation, np.ndarray]:
        """Local rotations and translations at `rate` frames per second over the clip's duration:
        rotations by spherical interpolation (slerp) joint by joint, translations linearly."""
        rotations, translations = self.local_transforms()
        count = len(self.joints)
        source = np.arange(self.frames) * self.frame_time
        target = np.arange(0.0, source[-1] + 1e-9, 1.0 / rate)
        if self.frames == 1 or abs(rate - self.rate) < 1e-6 * rate:
            return rotations, translations
        per_joint = rotations.as_quat().reshape(self.frames, count, 4)
        out = np.empty((len(target), count, 4))
        for index in range(count):
            out[:, index] = Slerp(source, Rotation.from_quat(per_joint[:, index]))(target).as_quat()
        moved = np.stack(
            [[np.interp(target, source, translations[:, j, axis]) for axis in range(3)] for j in range(count)]
        )  # (N, 3, F')
        return Rotation.from_quat(out.reshape(-1, 4)), moved.transpose(2, 0, 1)


def forward_kinematics(
    joints: tuple[BvhJoint, ...], rotations: Rotation, translations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Global joint positions (F, N, 3) and end-site positions (F, N, 3), NaN where a joint has none.

    A joint's global transform is its parent's composed with its own local one:
    G_j = G_parent(j) [R_j | t_j], so p_j = p_parent + R_parent t_j. Parents precede their children
    in a BVH file, so one pass in file order composes them all."""
    frames, count = translations.shape[:2]
    local = rotations.as_matrix().reshape(frames, count, 3, 3)
    world = np.empty_like(local)
    positions = np.empty((frames, count, 3))
    ends = np.full((frames, count, 3), np.nan)
    for index, joint in enumerate(joints):
        if joint.parent < 0:
            world[:, index], positions[:, index] = local[:, index], translations[:, index]
        else:
            parent_world = world[:, joint.parent]
            world[:, index] = parent_world @ local[:, index]
            moved = np.einsum("fij,fj->fi", parent_world, translations[:, index])
            positions[:, index] = positions[:, joint.parent] + moved
        if joint.end_site is not None:
            ends[:, index] = positions[:, index] + world[:, index] @ joint.end_site
    return positions, ends


def rest_pose(joints: tuple[BvhJoint, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Joint and end-site positions (N, 3) with every rotation zero and no position channels."""
    translations = np.stack([joint.offset for joint in joints])[None]
    positions, ends = forward_kinematics(joints, Rotation.identity(len(joints)), translations)
    return positions[0], ends[0]


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _numbers(path: Path, line_number: int, text: str, count: int, what: str) -> np.ndarray:
    values = text.split()
    if len(values) != count or not all(re.fullmatch(_NUMBER, value) for value in values):
        raise DataError(f"{path}: line {line_number}: {what} needs {count} numbers, found '{text.strip()}'")
    return np.array(values, dtype=np.float64)


def read_bvh(path: Path) -> BvhClip:
    """Parse a BVH file; every problem is a `DataError` naming the file and, where it has one, the line."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as error:
        raise DataError(f"{path}: cannot be read ({error.strerror or error})") from None
    lines = text.splitlines()
    if not lines or lines[0].strip().upper() != "HIERARCHY":
        raise DataError(f"{path}: not a BVH file (it does not start with HIERARCHY)")
    joints: list[dict] = []
    stack: list[int | None] = []  # joint index per open brace; None for an End Site
    pending: dict | None = None
    number = 1
    for number, raw in enumerate(lines[1:], start=2):
        line = raw.strip()
        keyword, _, rest = line.partition(" ")
        word = keyword.upper()
        if not line:
            continue
        if word in ("ROOT", "JOINT"):
            if (word == "ROOT") != (not stack) or not rest.strip():
                raise DataError(f"{path}: line {number}: unexpected '{line}'")
            parent = stack[-1] if stack else -1
            if parent is None:
                raise DataError(f"{path}: line {number}: a joint inside an End Site")
            pending = {"name": rest.strip(), "parent": parent, "offset": None, "channels": (), "end_site": None}
        elif word == "END":
            if not stack or stack[-1] is None:
                raise DataError(f"{path}: line {number}: an End Site outside a joint")
            pending = {"end_of": stack[-1]}
        elif word == "{":
            if pending is None:
                raise DataError(f"{path}: line {number}: '{{' without a joint")
            if "end_of" in pending:
                stack.append(None)
                pending = {"end_of_open": pending["end_of"]}
            else:
                joints.append(pending)
                stack.append(len(joints) - 1)
                pending = None
        elif word == "}":
            if not stack:
                raise DataError(f"{path}: line {number}: '}}' closes nothing")
            stack.pop()
            pending = None
            if not stack:
                break
        elif word == "OFFSET":
            offset = _numbers(path, number, rest, 3, "OFFSET")
            if pending is not None and "end_of_open" in pending:
                owner = joints[pending["end_of_open"]]
                if owner["end_site"] is None:
                    owner["end_site"] = offset
            elif stack and stack[-1] is not None:
                joints[stack[-1]]["offset"] = offset
            else:
                raise DataError(f"{path}: line {number}: OFFSET outside a joint")
        elif word == "CHANNELS":
            parts = rest.split()
            if not stack or stack[-1] is None or not parts or not parts[0].isdigit():
                raise DataError(f"{path}: line {number}: malformed CHANNELS line")
            channels = tuple(part.lower() for part in parts[1:])
            known = POSITION_CHANNELS.keys() | ROTATION_CHANNELS.keys()
            if int(parts[0]) != len(channels) or not set(channels) <= known:
                expected = "a count and X/Y/Z position/rotation names"
                raise DataError(f"{path}: line {number}: CHANNELS '{rest}' (expected {expected})")
            joints[stack[-1]]["channels"] = channels
        else:
            raise DataError(f"{path}: line {number}: unexpected '{line}'")
    if not joints or stack:
        raise DataError(f"{path}: the HIERARCHY is incomplete")
    for joint in joints:
        if joint["offset"] is None:
            raise DataError(f"{path}: joint '{joint['name']}' has no OFFSET")
    names = [joint["name"] for joint in joints]
    if len(set(names)) != len(names):
        repeated = sorted({name for name in names if names.count(name) > 1})
        raise DataError(f"{path}: joint names repeat: {', '.join(repeated)}")
    return BvhClip(
        path=path,
        joints=tuple(BvhJoint(**joint) for joint in joints),
        **_motion(path, lines[number:], number, sum(len(joint["channels"]) for joint in joints)),
    )


def _motion(path: Path, lines: list[str], first: int, channels: int) -> dict:
    header = [(first + 1 + i, line.strip()) for i, line in enumerate(lines) if line.strip()]
    if len(header) < 3 or header[0][1].upper() != "MOTION":
        raise DataError(f"{path}: no MOTION section after the HIERARCHY")
    frames_match = re.fullmatch(r"frames:\s*(\d+)", header[1][1], re.IGNORECASE)
    time_match = re.fullmatch(rf"frame time:\s*({_NUMBER})", header[2][1], re.IGNORECASE)
    if not frames_match or not time_match:
        raise DataError(f"{path}: line {header[1][0]}: expected 'Frames: N' and 'Frame Time: seconds'")
    frames, frame_time = int(frames_match.group(1)), float(time_match.group(1))
    if frames < 1 or not frame_time > 0:
        raise DataError(f"{path}: {frames} frames at a frame time of {frame_time} s: nothing to import")
    rows = header[3:]
    if len(rows) < frames:
        raise DataError(f"{path}: the header says {frames} frames but the file holds {len(rows)} (truncated?)")
    for number, line in rows[:frames]:
        values = line.split()
        if len(values) != channels:
            found = f"{len(values)} values where the hierarchy's channels need {channels}"
            raise DataError(f"{path}: line {number}: {found}")
    try:
        motion = np.array([line.split() for _, line in rows[:frames]], dtype=np.float64)
    except ValueError:
        number, token = next((n, v) for n, line in rows[:frames] for v in line.split() if not re.fullmatch(_NUMBER, v))
        raise DataError(f"{path}: line {number}: '{token}' is not a number") from None
    if not np.isfinite(motion).all():
        raise DataError(f"{path}: frame {int(np.argmax(~np.isfinite(motion).all(axis=1)))} holds NaN or inf values")
    return {"frame_time": frame_time, "motion": motion}

"""Rigs: which joints of a BVH hierarchy are which body landmarks.

A rig file (YAML, the built-in ones in `swiftdiff/assets/rigs/`, a user's given with `--rig`) maps
landmark roles to the rig's joint names:

    name: cmu
    joints:
      pelvis: Hips
      shoulder_l: LeftArm          # where the upper arm starts, not the clavicle
      head_top: {end_site: Head}   # the End Site of a joint

Names match whatever their spelling of the side and separators: `UpperArm_L`, `LeftUpperArm`,
`upperarm_l`, `L_UpperArm` and `mixamorig:UpperArm.L` are one joint. The roles each layout needs are
placed from the rig; the optional ones a rig lacks are derived as `derive_missing` says.
"""

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swiftdiff.data.bvh import BvhClip
from swiftdiff.errors import DataError
from swiftdiff.files import read_yaml

SIDES = ("l", "r")
_SIDED = ("collar", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "toe")
REQUIRED_ROLES = ("pelvis", "neck", "head", *(f"{part}_{side}" for side in SIDES for part in _SIDED[1:7]))
OPTIONAL_ROLES = ("spine", "chest", "upper_chest", "head_top", *(f"{p}_{s}" for s in SIDES for p in ("collar", "toe")))
ROLES = REQUIRED_ROLES + OPTIONAL_ROLES

# Each layout's joints (the skeleton's order, root first) as roles.
LAYOUT_ROLES = {
    "h36m": (
        "pelvis", "hip_r", "knee_r", "ankle_r", "hip_l", "knee_l", "ankle_l",
        "spine", "neck", "head", "head_top",  # H36M's spine, thorax, nose, head (top)
        "shoulder_l", "elbow_l", "wrist_l", "shoulder_r", "elbow_r", "wrist_r",
    ),
    "amass": (
        "pelvis", "hip_l", "hip_r", "spine", "knee_l", "knee_r", "chest", "ankle_l", "ankle_r",
        "upper_chest", "toe_l", "toe_r", "neck", "collar_l", "collar_r", "head",  # spine1, spine2, spine3
        "shoulder_l", "shoulder_r", "elbow_l", "elbow_r", "wrist_l", "wrist_r",
    ),
}  # fmt: skip
BUILTIN_RIG_FOLDER = Path(__file__).resolve().parent.parent / "assets" / "rigs"
NOMINAL_LEG_M = 0.85  # hip to ankle of an adult, for --units auto
# A derived head top's distance from the head joint, as a share of the hip-to-ankle length: where
# the Bandai Namco studio rig gives its head an End Site of its own, it lies 10 cm beyond the head
# joint on a 0.80 m leg; in its clips whose head End Site has zero length the derived one matches it.
HEAD_TOP_OF_LEG = 0.125


def canonical(name: str) -> str:
    """A joint name without namespace, case, separators or the spelling of its side: 'l:upperarm'."""
    name = name.rsplit(":", 1)[-1].removeprefix("mixamorig")
    tokens = re.findall(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+", name)
    side = ""
    for position in (0, -1):
        if len(tokens) > 1 and tokens[position].lower() in ("l", "left", "r", "right"):
            side = tokens.pop(position).lower()[0]
            break
    return f"{side}:{''.join(tokens).lower()}"


@dataclass(frozen=True)
class Source:
    joint: str
    end_site: bool = False  # the joint's End Site rather than the joint


@dataclass(frozen=True)
class Rig:
    name: str
    joints: dict[str, Source]  # role -> where it is


def parse_rig(raw: object, where: str, default_name: str) -> Rig:
    if not isinstance(raw, dict) or not isinstance(raw.get("joints"), dict):
        raise DataError(f"{where}: a rig file is a mapping with 'joints: {{role: joint name}}'")
    unknown = sorted(set(raw["joints"]) - set(ROLES))
    if unknown:
        raise DataError(f"{where}: unknown roles {', '.join(map(str, unknown))} (roles: {', '.join(ROLES)})")
    joints = {}
    for role, value in raw["joints"].items():
        if isinstance(value, str) and value:
            joints[role] = Source(value)
        elif isinstance(value, dict) and set(value) == {"end_site"} and isinstance(value["end_site"], str):
            joints[role] = Source(value["end_site"], end_site=True)
        else:
            raise DataError(f"{where}: {role}: expected a joint name or {{end_site: joint name}}, got {value!r}")
    return Rig(name=str(raw.get("name", default_name)), joints=joints)


def load_rig(path: Path) -> Rig:
    return parse_rig(read_yaml(path, "rig file", DataError), f"rig file {path}", path.stem)


def builtin_rigs() -> tuple[Rig, ...]:
    return tuple(load_rig(path) for path in sorted(BUILTIN_RIG_FOLDER.glob("*.yaml")))


@dataclass(frozen=True)
class PlacedRig:
    """A rig matched to one clip's hierarchy: role -> (joint index, whether its end site)."""

    rig: Rig
    places: dict[str, tuple[int, bool]]

    def positions(self, positions: np.ndarray, ends: np.ndarray, roles: tuple[str, ...]) -> np.ndarray:
        """(F, len(roles), 3) landmark positions from the forward kinematics' joints and end sites."""
        placed = {role: (ends if end else positions)[:, index] for role, (index, end) in self.places.items()}
        derive_missing(placed)
        return np.stack([placed[role] for role in roles], axis=1)

    def describe(self, clip: BvhClip, roles: tuple[str, ...]) -> dict[str, str]:
        """Where each of `roles` comes from, in words: a joint, a joint's end site, or derived."""
        out = {}
        for role in roles:
            index, end = self.places.get(role, (None, False))
            out[role] = "derived" if index is None else clip.joints[index].name + (" end site" if end else "")
        return out


def derive_missing(placed: dict[str, np.ndarray]) -> None:
    """The optional roles a rig does not place, from those it does (in place):
    spine and chest a third and two thirds of the way from the pelvis to the neck, the upper chest
    halfway from the chest to the neck, the head top along neck -> head, `HEAD_TOP_OF_LEG` times
    the median hip-to-ankle length beyond the head, a collar halfway from the neck to its shoulder."""
    pelvis, neck, head = placed["pelvis"], placed["neck"], placed["head"]
    placed.setdefault("spine", pelvis + (neck - pelvis) / 3)
    placed.setdefault("chest", pelvis + 2 * (neck - pelvis) / 3)
    placed.setdefault("upper_chest", (placed["chest"] + neck) / 2)
    if "head_top" not in placed:
        legs = [
            np.linalg.norm(placed[f"knee_{s}"] - placed[f"hip_{s}"], axis=-1)
            + np.linalg.norm(placed[f"ankle_{s}"] - placed[f"knee_{s}"], axis=-1)
            for s in SIDES
        ]
        along = head - neck
        along = along / np.maximum(np.linalg.norm(along, axis=-1, keepdims=True), 1e-12)
        placed["head_top"] = head + HEAD_TOP_OF_LEG * float(np.median(legs)) * along
    for side in SIDES:
        placed.setdefault(f"collar_{side}", (neck + placed[f"shoulder_{side}"]) / 2)


def has_end_site(clip: BvhClip, index: int) -> bool:
    """Whether the joint ends in an End Site that is a point of its own: one of zero length (a
    rig that ends every chain with `OFFSET 0 0 0`) sits on the joint and places nothing."""
    end = clip.joints[index].end_site
    return end is not None and bool(np.any(end != 0))


def _place(rig: Rig, clip: BvhClip) -> tuple[dict[str, tuple[int, bool]], list[str]]:
    exact = {joint.name: index for index, joint in enumerate(clip.joints)}
    loose: dict[str, int] = {}
    for index, joint in enumerate(clip.joints):
        loose.setdefault(canonical(joint.name), index)
    places, missing = {}, []
    for role, source in rig.joints.items():
        index = exact.get(source.joint, loose.get(canonical(source.joint)))
        if index is not None and (not source.end_site or has_end_site(clip, index)):
            places[role] = (index, source.end_site)
        elif role in REQUIRED_ROLES:
            missing.append(f"{role} ({source.joint}{' end site' if source.end_site else ''})")
    missing += [role for role in REQUIRED_ROLES if role not in rig.joints]
    head = places.get("head")
    if "head_top" not in places and head and has_end_site(clip, head[0]):
        places["head_top"] = (head[0], True)
    for side in SIDES:
        ankle = places.get(f"ankle_{side}")
        if f"toe_{side}" not in places and ankle and has_end_site(clip, ankle[0]):
            places[f"toe_{side}"] = (ankle[0], True)
    return places, missing


def place_rig(clip: BvhClip, layout: str, rig: Rig | None = None) -> PlacedRig:
    """Match `rig`, or the built-in rig that places every required role and the most optional ones,
    to the clip; an error names the roles (and joints) the closest rig could not place."""
    candidates = (rig,) if rig else builtin_rigs()
    best: tuple[int, PlacedRig] | None = None
    closest: tuple[int, Rig, list[str]] | None = None
    for candidate in candidates:
        places, missing = _place(candidate, clip)
        unplaced = [role for role in LAYOUT_ROLES[layout] if role.startswith("toe_") and role not in places]
        missing += [f"{role} (no joint or End Site below the ankle)" for role in unplaced]
        if not missing and (best is None or len(places) > best[0]):
            best = (len(places), PlacedRig(candidate, places))
        if closest is None or len(missing) < len(closest[2]):
            closest = (len(missing), candidate, missing)
    if best is not None:
        return best[1]
    assert closest is not None
    _, nearest, missing = closest
    names = ", ".join(candidate.name for candidate in candidates)
    which = f"rig '{nearest.name}'" if rig else f"no built-in rig ({names}) fits; the closest, {nearest.name},"
    raise DataError(f"{clip.path}: {which} cannot place {', '.join(missing)}; map them in a --rig FILE.yaml")


def leg_length(placed: PlacedRig, rest: np.ndarray, rest_ends: np.ndarray) -> float:
    """Hip to knee to ankle in the rest pose (file units), averaged over the sides."""

    def point(role: str) -> np.ndarray:
        index, end = placed.places[role]
        return (rest_ends if end else rest)[index]

    def bone(start: str, end: str) -> float:
        return float(np.linalg.norm(point(end) - point(start)))

    lengths = [bone(f"hip_{s}", f"knee_{s}") + bone(f"knee_{s}", f"ankle_{s}") for s in SIDES]
    return float(np.mean(lengths))

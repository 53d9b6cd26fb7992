"""`data import`: a folder of BVH clips to a benchmark layout the loaders read unchanged.

SRC's first-level subfolders are the subjects (files directly in SRC are one subject named after
SRC); each `.bvh` file is one sequence named after its stem. Every clip is resampled to the layout's
rate (slerp of the local rotations), taken through forward kinematics, reduced to the layout's
joints by its rig, scaled to metres and turned Z up:

    h36m    data_3d_h36m.npz, positions_3d subject -> sequence -> (F, 32, 3) at 50 Hz, the 17
            joints DLow keeps placed and each dropped one at its nearest kept joint
    amass   data_3d_amass.npz / data_3d_amass_test.npz, (windows, 150, 22, 3) at 60 Hz, a window
            every 30 frames, the root trajectory in joint 0 and the others relative to it

The split (test subjects) and everything decided on the way go into `swiftdiff-import.json`.
"""

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from swiftdiff import __version__
from swiftdiff.data import load_dataset
from swiftdiff.data.amass import AMASS_KEY, AMASS_TEST_FILE, AMASS_TRAIN_FILE, load_amass
from swiftdiff.data.body import (
    PLAUSIBLE_HEIGHT_M,
    STRETCH_FLOOR,
    STRETCH_TOLERANCE,
    check_bones,
    check_height,
    measure_body,
)
from swiftdiff.data.bvh import BvhClip, forward_kinematics, read_bvh, rest_pose
from swiftdiff.data.config import dataset_config
from swiftdiff.data.h36m import H36M_FILE, H36M_KEY, load_h36m
from swiftdiff.data.imported import IMPORT_MANIFEST, MANIFEST_FORMAT, with_digest
from swiftdiff.data.motion import (
    DEFAULT_VAL_CLIPS,
    DEFAULT_VAL_FRACTION,
    MotionData,
    check_held_out,
    file_digest,
    pick_clips,
)  # fmt: skip
from swiftdiff.data.rigs import HEAD_TOP_OF_LEG, LAYOUT_ROLES, NOMINAL_LEG_M, PlacedRig, Rig, leg_length, place_rig
from swiftdiff.data.skeleton import H36M_DROPPED_ANCHORS, H36M_FILE_JOINTS, H36M_KEPT_JOINTS
from swiftdiff.data.units import UNITS, UP_TO_Z
from swiftdiff.errors import DataError
from swiftdiff.progress import progress_bar

LAYOUTS = tuple(LAYOUT_ROLES)
LOADERS = {"h36m": load_h36m, "amass": load_amass}
PLAUSIBLE_LEG_M = (0.6, 1.1)


@dataclass(frozen=True)
class ImportSettings:
    layout: str
    units: str = "auto"  # auto, a name in UNITS, or metres per unit
    up: str = "auto"
    rig: Rig | None = None  # None: the built-in rig that fits
    test_subjects: tuple[str, ...] | None = None  # None: a deterministic fifth of the subjects
    val_subjects: tuple[str, ...] | None = None  # None: clips of every training subject (val_clips)
    val_clips: float | None = None  # the share of each training subject's clips held out; None: DEFAULT_VAL_CLIPS
    val_fraction: float | None = None  # recorded for every later load; None: DEFAULT_VAL_FRACTION
    allow_stretch: bool = False  # skip the skeleton's checks (bone lengths, height)


def given_scale(units: str) -> tuple[float, str] | None:
    """The scale `--units` names, None for auto; an error for anything else."""
    if units == "auto":
        return None
    if units in UNITS:
        return UNITS[units], units
    try:
        scale = float(units)
    except ValueError:
        scale = float("nan")
    if not scale > 0 or not np.isfinite(scale):
        raise DataError(f"--units '{units}': expected auto, {', '.join(UNITS)} or metres per unit (a positive number)")
    return scale, f"{scale:g} m per unit"


def metres_per_unit(units: str, legs: list[float], paths: list[Path]) -> list[tuple[float, str]]:
    """Each file's scale to metres and how it was chosen, from its rig's hip-to-ankle length (file
    units). `auto` takes the named unit that makes a file's leg an adult's; the files no named unit
    fits share one scale, the one that makes their median leg 0.85 m, so their people keep their
    sizes relative to each other."""
    given = given_scale(units)
    if given is not None:
        return [given] * len(legs)
    for leg, path in zip(legs, paths, strict=True):
        if not leg > 0:
            raise DataError(f"{path}: the rig's legs have no length in its rest pose; pass --units")
    low, high = PLAUSIBLE_LEG_M
    named = [next((name for name, s in UNITS.items() if low <= leg * s <= high), None) for leg in legs]
    unnamed = [leg for leg, name in zip(legs, named, strict=True) if name is None]
    shared = NOMINAL_LEG_M / float(np.median(unnamed)) if unnamed else 0.0
    fitted = (shared, f"auto: {shared:.4g} m per unit (median leg to {NOMINAL_LEG_M} m)")
    return [(UNITS[name], f"auto: {name}") if name else fitted for name in named]


def up_axis(up: str, landmarks: np.ndarray, roles: tuple[str, ...], where: Path) -> str:
    """`up`, or with auto the file axis along which the head stands over the feet."""
    if up != "auto":
        return up
    feet = (landmarks[:, roles.index("ankle_l")] + landmarks[:, roles.index("ankle_r")]) / 2
    rise = (landmarks[:, roles.index("head")] - feet).mean(axis=0)
    axis = int(np.argmax(np.abs(rise)))
    if abs(rise[axis]) < 0.8 * np.linalg.norm(rise):
        raise DataError(f"{where}: cannot tell which axis is up (the head is not over the feet); pass --up")
    return ("-" if rise[axis] < 0 else "") + "xyz"[axis]


def convert_clip(
    clip: BvhClip, placed: PlacedRig, scale: tuple[float, str], settings: ImportSettings
) -> tuple[np.ndarray, dict]:
    """The clip's layout joints (F', L, 3) in metres, Z up, at the layout's rate, and a record of
    how they were made."""
    config = dataset_config(settings.layout)
    roles = LAYOUT_ROLES[settings.layout]
    positions, ends = forward_kinematics(clip.joints, *clip.resampled(config.fps))
    landmarks = placed.positions(positions, ends, roles) * scale[0]
    up = up_axis(settings.up, landmarks, roles, clip.path)
    landmarks = landmarks @ np.array(UP_TO_Z[up], dtype=np.float64).T
    body = measure_body(dict(zip(roles, landmarks.transpose(1, 0, 2), strict=True)))
    if not settings.allow_stretch:
        check_bones(clip, positions, placed.places["pelvis"][0], scale[0], body.leg)
        check_height(clip, body, scale[1])
    record = {
        "rig": placed.rig.name,
        "head_top": placed.describe(clip, ("head_top",))["head_top"],
        "units": scale[1],
        "metres_per_unit": scale[0],
        "up": up if settings.up == up else f"auto: {up}",
        "rate": round(clip.rate, 4),
        "frames": clip.frames,
        "frames_out": len(landmarks),
        "body_m": {key: None if value is None else round(value, 4) for key, value in asdict(body).items()},
    }
    return landmarks.astype(np.float32), record


def find_clips(src: Path) -> list[tuple[str, str, Path]]:
    """(subject, sequence, path) of every clip under SRC, sorted."""
    if not src.is_dir():
        raise DataError(f"{src}: not a folder of .bvh files")
    clips = []
    for entry in sorted(src.iterdir()):
        if entry.is_file() and entry.suffix.lower() == ".bvh":
            clips.append((src.resolve().name, entry.stem, entry))
        elif entry.is_dir():
            files = sorted(p for p in entry.rglob("*") if p.is_file() and p.suffix.lower() == ".bvh")
            clips.extend((entry.name, path.stem, path) for path in files)
    if not clips:
        raise DataError(f"{src}: no .bvh files in it or its subject folders")
    seen: dict[tuple[str, str], Path] = {}
    for subject, sequence, path in clips:
        if (subject, sequence) in seen:
            other = seen[subject, sequence]
            raise DataError(f"{path} and {other} are both sequence '{sequence}' of subject '{subject}'")
        seen[subject, sequence] = path
    return clips


def by_name_hash(subjects: list[str]) -> list[str]:
    return sorted(subjects, key=lambda s: hashlib.sha256(s.encode()).hexdigest())


def choose_test_subjects(subjects: list[str], given: tuple[str, ...] | None) -> tuple[str, ...]:
    """The given test subjects, checked, or a fifth of the subjects (at least one) picked by a hash
    of their names: the same subjects whatever order the files were found in."""
    if len(subjects) < 2:
        raise DataError(
            f"only one subject ({subjects[0]}): a test split needs at least two; put each person's clips "
            "in a subfolder of SRC named after them"
        )
    if given is None:
        count = max(1, round(len(subjects) / 5))
        return tuple(sorted(by_name_hash(subjects)[:count]))
    unknown = [name for name in given if name not in subjects]
    if unknown:
        raise DataError(f"--test-subjects: no subject {', '.join(unknown)} (subjects: {', '.join(subjects)})")
    if set(given) == set(subjects):
        raise DataError("--test-subjects: every subject is a test subject; leave some to train on")
    return tuple(sorted(set(given)))


def choose_validation_clips(
    lengths: dict[tuple[str, str], int], training: list[str], share: float, t_total: int
) -> tuple[str, ...]:
    """`share` of every training subject's clips long enough for a window (SUBJECT/SEQUENCE; at
    least one, never a subject's last), picked by name hash; none where no subject has two such."""
    by_subject: dict[str, list[str]] = {}
    for (subject, sequence), frames in lengths.items():
        if subject in training and frames >= t_total:
            by_subject.setdefault(subject, []).append(f"{subject}/{sequence}")
    return tuple(sorted(pick_clips(by_subject, share)))


def choose_validation_subjects(training: list[str], given: tuple[str, ...] | None) -> tuple[str, ...]:
    """The given validation subjects, checked to be training subjects, or, where three or more
    subjects train, one of them held out whole (the first by name hash); with fewer, none (the
    loaders then hold out each sequence's tail)."""
    if given is None:
        return tuple(by_name_hash(training)[:1]) if len(training) >= 3 else ()
    check_held_out("--val-subjects", given, training)
    return tuple(sorted(set(given)))


def layout_positions(layout: str, landmarks: np.ndarray) -> np.ndarray:
    """(F, L, 3) layout joints to the layout's file form: H36M's 32 joints, the 17 kept ones placed
    and each dropped one on its nearest kept joint; AMASS's 22 with the root trajectory in joint 0
    and the others relative to it."""
    if layout == "h36m":
        full = np.empty((len(landmarks), H36M_FILE_JOINTS, 3), np.float32)
        full[:, H36M_KEPT_JOINTS] = landmarks
        for dropped, anchor in H36M_DROPPED_ANCHORS.items():
            full[:, dropped] = full[:, anchor]
        return full
    relative = landmarks.copy()
    relative[:, 1:] -= relative[:, :1]
    return relative


def convert_file(path: Path, settings: ImportSettings) -> tuple[np.ndarray, dict]:
    """One BVH file in the layout's file form (`layout_positions`), with its record."""
    clip = read_bvh(path)
    placed = place_rig(clip, settings.layout, settings.rig)
    scales = metres_per_unit(settings.units, [leg_length(placed, *rest_pose(clip.joints))], [path])
    landmarks, record = convert_clip(clip, placed, scales[0], settings)
    return layout_positions(settings.layout, landmarks), record


def _write_layout(folder: Path, layout: str, converted: dict, test: tuple[str, ...], manifest: dict) -> None:
    if layout == "h36m":
        content: dict[str, dict[str, np.ndarray]] = {}
        for (subject, sequence), landmarks in converted.items():
            content.setdefault(subject, {})[sequence] = layout_positions(layout, landmarks)
        np.savez_compressed(folder / H36M_FILE, **{H36M_KEY: content})
        return
    config = dataset_config(layout)
    windows: dict[str, list[np.ndarray]] = {"train": [], "test": []}
    sources: dict[str, list[list]] = {"train": [], "test": []}
    for (subject, sequence), landmarks in converted.items():
        split = "test" if subject in test else "train"
        relative = layout_positions(layout, landmarks)
        for start in range(0, len(relative) - config.t_total + 1, config.t_his):
            windows[split].append(relative[start : start + config.t_total])
            sources[split].append([f"{subject}/{sequence}", start])
    for split, name in (("train", AMASS_TRAIN_FILE), ("test", AMASS_TEST_FILE)):
        stacked = np.stack(windows[split]) if windows[split] else np.zeros((0, config.t_total, 22, 3), np.float32)
        np.savez_compressed(folder / name, **{AMASS_KEY: stacked})
    manifest["windows"] = sources


def import_mocap(
    src: Path, out: Path, settings: ImportSettings, *, progress: bool = True,
    check: Callable[[MotionData, ImportSettings], None] | None = None,
) -> dict:  # fmt: skip
    """Convert every clip under `src` into `out` in the layout; returns the manifest written.

    The files are written to a folder beside `out` and renamed onto it when all are done and the
    data loads (and passes `check`, e.g. `require_validation`), so a failed import leaves `out` as
    it was; an `out` that holds anything already is refused."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DataError(f"--out {out}: exists and is not an empty folder; choose a new one")
    given_scale(settings.units)
    clips = find_clips(src)
    subjects = sorted({subject for subject, _, _ in clips})
    test = choose_test_subjects(subjects, settings.test_subjects)
    training = [s for s in subjects if s not in test]
    if settings.val_clips is not None and settings.val_subjects is not None:
        raise DataError("--val-clips and --val-subjects each choose the validation; give one")
    if settings.val_clips is not None and not 0.0 < settings.val_clips < 1.0:
        raise DataError(f"--val-clips: a share of each subject's clips, between 0 and 1 (not {settings.val_clips:g})")
    val = choose_validation_subjects(training, settings.val_subjects) if settings.val_subjects is not None else ()
    clips_read = [
        (subject, sequence, path, read_bvh(path))
        for subject, sequence, path in progress_bar(clips, desc="read bvh", unit="clip", disable=not progress)
    ]
    placed = [place_rig(clip, settings.layout, settings.rig) for *_, clip in clips_read]
    legs = [leg_length(rig, *rest_pose(clip.joints)) for rig, (*_, clip) in zip(placed, clips_read, strict=True)]
    scales = metres_per_unit(settings.units, legs, [path for _, _, path, _ in clips_read])
    converted, files, rigs = {}, [], {}
    jobs = list(zip(clips_read, placed, scales, strict=True))
    for (subject, sequence, path, clip), rig, scale in progress_bar(
        jobs, desc=f"convert to {settings.layout}", unit="clip", disable=not progress
    ):
        landmarks, record = convert_clip(clip, rig, scale, settings)
        rigs.setdefault(record["rig"], rig.describe(clip, LAYOUT_ROLES[settings.layout]))
        converted[subject, sequence] = landmarks
        files.append({
            "file": str(path.relative_to(src)), "subject": subject, "sequence": sequence,
            "sha256": file_digest(path), **record,
        })  # fmt: skip
    share, held_clips = settings.val_clips or DEFAULT_VAL_CLIPS, ()
    if settings.val_subjects is None:
        lengths = {key: len(landmarks) for key, landmarks in converted.items()}
        held_clips = choose_validation_clips(lengths, training, share, dataset_config(settings.layout).t_total)
        if not held_clips and settings.val_clips is not None:
            raise DataError("--val-clips: no training subject has two clips long enough for a window "
                            f"({dataset_config(settings.layout).t_total} frames); hold out --val-subjects NAME, or "
                            "leave both out for the tail of each training sequence")  # fmt: skip
        val = () if held_clips else choose_validation_subjects(training, None)
    for record in files:
        held = record["subject"] in val or f"{record['subject']}/{record['sequence']}" in held_clips
        record["split"] = "test" if record["subject"] in test else "val" if held else "train"
    manifest = {
        "format": MANIFEST_FORMAT,
        "layout": settings.layout,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "swiftdiff": __version__,
        "source": str(src.resolve()),
        "rate": dataset_config(settings.layout).fps,
        "split": {
            "train": [s for s in subjects if s not in test and s not in val],
            "val": list(val),
            "test": list(test),
            "chosen": "given" if settings.test_subjects else "default: a fifth of the subjects by name hash",
            **({"val_fraction": settings.val_fraction} if settings.val_fraction is not None else {}),
            **({"val_clips": list(held_clips)} if held_clips else {}),
            "val_chosen": validation_chosen(settings, share, held_clips, val),
        },
        "conventions": {
            "position_channels": "the joint's whole local translation: they replace its OFFSET (Blender's reading)",
            "head_top": f"where the rig has no head End Site of non-zero length: along neck -> head, "
            f"{HEAD_TOP_OF_LEG} of the median hip-to-ankle length beyond the head joint",
            "skeleton_checks": "skipped (--allow-stretch)" if settings.allow_stretch else (
                f"bones below the pelvis within {STRETCH_TOLERANCE:.0%} (+{STRETCH_FLOOR:.0%} of the leg) of "
                f"their rest length; height {PLAUSIBLE_HEIGHT_M[0]}-{PLAUSIBLE_HEIGHT_M[1]} m"
            ),
        },
        "rigs": rigs,
        "files": files,
    }
    work = out.with_name(f".{out.name}.{os.getpid()}.partial")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    try:
        _write_layout(work, settings.layout, converted, test, manifest)  # adds what it wrote to the manifest
        manifest = with_digest(manifest)
        (work / IMPORT_MANIFEST).write_text(json.dumps(manifest, indent=2))
        data = LOADERS[settings.layout](work / H36M_FILE if settings.layout == "h36m" else work)  # or says why not
        if check is not None:
            check(data, settings)
        if out.exists():
            out.rmdir()
        work.rename(out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return manifest


def validation_chosen(settings: ImportSettings, share: float, clips: tuple[str, ...], val: tuple[str, ...]) -> str:
    """How the import chose its validation, in words, for the manifest."""
    if settings.val_subjects is not None:
        return "given"
    if clips:
        chosen = "given" if settings.val_clips else "default"
        return f"{chosen}: {share:g} of every training subject's clips by name hash"
    fallback = "default: no training subject has two clips long enough for a window, so "
    if val:
        return fallback + "one training subject by name hash"
    return fallback + "(fewer than three training subjects) the tail of each training sequence"


def require_validation(data: MotionData, settings: ImportSettings) -> None:
    """`data import`'s check: data whose validation comes out empty cannot be trained on, so the
    import is refused, naming what fixes it there (the smallest tail fraction that gives validation
    windows, or a training subject held out whole)."""
    if len(data.windows("val")):
        return
    folder = data.sources[0].parent  # the layout's files in the folder being written
    fraction = settings.val_fraction if settings.val_fraction is not None else DEFAULT_VAL_FRACTION
    larger = [share for share in (0.15, 0.2, 0.25, 0.3, 0.4, 0.5) if share > fraction]
    works = next((share for share in larger if len(load_dataset(settings.layout, folder, share).windows("val"))), None)
    fixes = [f"--val-fraction {works} (the smallest that gives validation windows)"] if works else []
    training = sorted({sequence.group for sequence in data.sequences("train")})
    if len(training) > 1:
        fixes.append(f"a training subject held out whole (--val-subjects NAME; the training subjects: "
                     f"{', '.join(training)})")  # fmt: skip
    remedy = f"import again with {' or '.join(fixes)}" if fixes else "add recordings"
    raise DataError(f"at validation fraction {fraction} this data has no validation windows (the tail of each "
                    f"training sequence is shorter than a window), so nothing could be trained on it: {remedy}; "
                    "nothing was written")  # fmt: skip

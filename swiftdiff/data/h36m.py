"""Human3.6M in the DLow layout: `data_3d_h36m.npz`, key `positions_3d`,
dict subject -> dict action -> (frames, 32, 3) float array in metres.

The standard file trains on S1 S5 S6 S7 S8 and tests on S9 S11; a folder `data import` wrote
carries its own split in its manifest."""

import hashlib
from pathlib import Path

import numpy as np

from swiftdiff.data.config import H36M_CONFIG
from swiftdiff.data.imported import (
    IMPORT_MANIFEST,
    read_import_manifest,
    training_pool,
    validation_clips,
    validation_fraction,
    validation_identity,
    validation_subjects,
)
from swiftdiff.data.layouts import H36M_FILE_LAYOUT
from swiftdiff.data.motion import (
    MotionData,
    MotionSequence,
    check_frames,
    file_digest,
    long_enough,
    split_validation,
)
from swiftdiff.data.npz import read_npz
from swiftdiff.data.skeleton import H36M_FILE_JOINTS
from swiftdiff.errors import DataError

H36M_FILE = "data_3d_h36m.npz"
H36M_KEY = "positions_3d"
TRAIN_SUBJECTS = ("S1", "S5", "S6", "S7", "S8")
TEST_SUBJECTS = ("S9", "S11")


def read_h36m_file(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """The raw subject -> action -> (F, 32, 3) arrays, checked."""
    content = read_npz(path, H36M_KEY)
    if not isinstance(content, dict) or not all(isinstance(actions, dict) for actions in content.values()):
        raise DataError(f"{path}: '{H36M_KEY}' must hold a dict subject -> dict action -> array")
    for subject, actions in content.items():
        for action, frames in actions.items():
            check_frames(path, f"{subject}/{action}", frames, H36M_FILE_JOINTS)
    return content


def root_relative(frames: np.ndarray) -> np.ndarray:
    """(F, 32, 3) -> (F, 16, 3): the 17 kept joints, made relative to the root, root dropped."""
    return H36M_FILE_LAYOUT.pose(frames.astype(np.float32))


def load_h36m(path: Path, val_fraction: float | None = None, val_subjects: tuple[str, ...] | None = None) -> MotionData:
    """Train on the training subjects (minus the held-out validation: whole subjects where named
    or the import chose them, else each sequence's tail), test on the test subjects; sequences
    shorter than a window are left out and counted."""
    content = read_h36m_file(path)
    manifest = read_import_manifest(path.parent, "h36m")
    subjects = {"train": TRAIN_SUBJECTS, "test": TEST_SUBJECTS}
    if manifest is not None:
        subjects = {"train": training_pool(manifest), "test": tuple(manifest["split"]["test"])}
    splits: dict[str, list[MotionSequence]] = {}
    skipped: dict[str, int] = {}
    for split, names in subjects.items():
        present = [subject for subject in content if subject in names]
        if not present:
            found = ", ".join(content) or "none"
            raise DataError(f"{path}: no {split} subjects ({', '.join(names)}) in the file; subjects found: {found}")
        sequences = [
            MotionSequence(f"{subject}/{action}", subject, root_relative(frames))
            for subject in present
            for action, frames in content[subject].items()
        ]
        splits[split], skipped[split] = long_enough(sequences, H36M_CONFIG, split, path)
    held = validation_subjects(manifest, val_subjects)
    val_fraction = validation_fraction(manifest, val_fraction)
    clips = validation_clips(manifest, val_subjects)
    splits["train"], splits["val"], how = split_validation(splits["train"], H36M_CONFIG, val_fraction, held, clips)
    identity = f"h36m|{file_digest(path)}|val={validation_identity(val_fraction, held, clips)}"
    if manifest is not None:
        identity += f"|split={subjects}"
    fingerprint = hashlib.sha256(identity.encode()).hexdigest()
    sources = [path] if manifest is None else [path, path.parent / IMPORT_MANIFEST]
    return MotionData(H36M_CONFIG, splits, sources, fingerprint, skipped, validation=how)

"""AMASS in the BeLFusion layout: `data_3d_amass.npz` (train) and `data_3d_amass_test.npz` (test),
key `arr_0`, (windows, 150, 22, 3) float arrays in metres with the root trajectory in joint 0 and
the other joints relative to it. A folder `data import` wrote names each window's recording in
its manifest, so validation holds out whole recordings and training draws subjects uniformly."""

import hashlib
import json
from pathlib import Path

import numpy as np

from swiftdiff.data.config import AMASS_CONFIG
from swiftdiff.data.imported import (
    IMPORT_MANIFEST,
    read_import_manifest,
    validation_clips,
    validation_fraction,
    validation_identity,
    validation_subjects,
)  # fmt: skip
from swiftdiff.data.layouts import AMASS_FILE_LAYOUT
from swiftdiff.data.motion import MotionData, MotionSequence, check_frames, file_digest, split_validation
from swiftdiff.data.npz import read_npz
from swiftdiff.errors import DataError

AMASS_TRAIN_FILE = "data_3d_amass.npz"
AMASS_TEST_FILE = "data_3d_amass_test.npz"
AMASS_KEY = "arr_0"
AMASS_FILE_JOINTS = 22


def read_amass_file(path: Path) -> np.ndarray:
    """The (windows, 150, 22, 3) array, checked."""
    windows = read_npz(path, AMASS_KEY)
    shape = (AMASS_CONFIG.t_total, AMASS_FILE_JOINTS, 3)
    if not isinstance(windows, np.ndarray) or windows.ndim != 4 or windows.shape[1:] != shape:
        found = tuple(windows.shape) if isinstance(windows, np.ndarray) else type(windows).__name__
        raise DataError(f"{path}: '{AMASS_KEY}' has shape {found}; expected (windows, {', '.join(map(str, shape))})")
    if len(windows) == 0:
        raise DataError(f"{path}: '{AMASS_KEY}' holds no windows")
    for index, window in enumerate(windows):
        check_frames(path, f"window {index}", window, AMASS_FILE_JOINTS)
    return windows


def _windows_of(windows: np.ndarray, recordings: list | None, path: Path) -> list[MotionSequence]:
    if recordings is None:
        return [MotionSequence(f"window {i}", "all", window) for i, window in enumerate(windows)]
    if len(recordings) != len(windows):
        raise DataError(f"{path}: {len(windows)} windows but the import manifest names {len(recordings)}")
    return [
        MotionSequence(f"{recording} @{start}", recording.split("/")[0], window, recording=recording)
        for (recording, start), window in zip(recordings, windows, strict=True)
    ]


def load_amass(
    directory: Path, val_fraction: float | None = None, val_subjects: tuple[str, ...] | None = None
) -> MotionData:
    """Train windows from the train file (minus the held-out validation windows: whole subjects
    where named or the import chose them, else whole recordings), test windows from the test file."""
    manifest = read_import_manifest(directory, "amass")
    splits: dict[str, list[MotionSequence]] = {}
    digests = []
    for split, name in (("train", AMASS_TRAIN_FILE), ("test", AMASS_TEST_FILE)):
        path = directory / name
        windows = AMASS_FILE_LAYOUT.pose(read_amass_file(path).astype(np.float32))
        recordings = None if manifest is None else manifest.get("windows", {}).get(split)
        splits[split] = _windows_of(windows, recordings, path)
        digests.append(file_digest(path))
    held = validation_subjects(manifest, val_subjects)
    val_fraction = validation_fraction(manifest, val_fraction)
    clips = validation_clips(manifest, val_subjects)
    splits["train"], splits["val"], how = split_validation(splits["train"], AMASS_CONFIG, val_fraction, held, clips)
    sources = [directory / AMASS_TRAIN_FILE, directory / AMASS_TEST_FILE]
    if manifest is not None:
        digests.append(hashlib.sha256(json.dumps(manifest.get("windows")).encode()).hexdigest())
        sources.append(directory / IMPORT_MANIFEST)
    validation = validation_identity(val_fraction, held, clips)
    fingerprint = hashlib.sha256(f"amass|{'|'.join(digests)}|val={validation}".encode()).hexdigest()
    return MotionData(AMASS_CONFIG, splits, sources, fingerprint, validation=how)

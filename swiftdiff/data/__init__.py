"""Motion data: the H36M and AMASS loaders, windows and multimodal ground truth, and the synthetic
default dataset."""

from pathlib import Path

from swiftdiff.data.amass import AMASS_TEST_FILE, AMASS_TRAIN_FILE, load_amass
from swiftdiff.data.config import AMASS_CONFIG, DATASETS, H36M_CONFIG, DatasetConfig, dataset_config
from swiftdiff.data.h36m import H36M_FILE, load_h36m
from swiftdiff.data.motion import (
    DEFAULT_VAL_CLIPS,
    DEFAULT_VAL_FRACTION,
    MotionData,
    MotionSequence,
    MultimodalGT,
    multimodal_ground_truth,
)
from swiftdiff.errors import DataError, SwiftDiffError
from swiftdiff.presets import Preset

__all__ = [
    "AMASS_CONFIG",
    "DATASETS",
    "DEFAULT_VAL_CLIPS",
    "DEFAULT_VAL_FRACTION",
    "H36M_CONFIG",
    "DatasetConfig",
    "MotionData",
    "MotionSequence",
    "MultimodalGT",
    "dataset_config",
    "load_dataset",
    "multimodal_ground_truth",
    "preset_data",
]



def load_dataset(
    name: str, path: str | Path, val_fraction: float | None = None, val_subjects: tuple[str, ...] | None = None
) -> MotionData:
    """Load dataset `name` ('h36m' or 'amass') from a folder holding its standard file names, or,
    for H36M, from the `.npz` file itself. Validation holds out `val_subjects` whole (None: the
    subjects the import chose, if any; an empty tuple: none), else the `val_fraction` tail (None:
    the fraction the import recorded, else DEFAULT_VAL_FRACTION)."""
    dataset_config(name)
    path = Path(path)
    if not path.exists():
        raise DataError(f"data path not found: {path}")
    expected = path / (H36M_FILE if name == "h36m" else AMASS_TRAIN_FILE)
    if path.is_dir() and not expected.exists() and next(path.rglob("*.bvh"), None) is not None:
        raise DataError(f"{path} holds BVH clips, not a dataset: `swiftdiff-study data import {path} --out NEW "
                        "--layout h36m` converts them, then give NEW")  # fmt: skip
    if name == "h36m":
        return load_h36m(path / H36M_FILE if path.is_dir() else path, val_fraction, val_subjects)
    if not path.is_dir():
        raise DataError(f"{path}: AMASS needs the folder holding {AMASS_TRAIN_FILE} and {AMASS_TEST_FILE}")
    return load_amass(path, val_fraction, val_subjects)


def preset_data(
    preset: Preset,
    path: Path | None,
    val_fraction: float | None = None,
    val_subjects: tuple[str, ...] | None = None,
    *,
    home: Path,
) -> MotionData:
    """The data a preset trains on: `path`, or the preset's synthetic dataset in the home folder,
    generated if absent (the same files on every host: a seeded generator)."""
    if path is None and preset.synthetic_data is None:
        raise SwiftDiffError(f"preset '{preset.name}' needs --data: the folder holding the {preset.dataset} files")
    synthetic = Path(home) / preset.synthetic_data if preset.synthetic_data else None
    path = path or synthetic
    if path == synthetic and not (path / H36M_FILE).is_file():
        from swiftdiff.data.synthetic import write_synthetic  # scipy.signal: imported only to generate

        write_synthetic(path, preset.dataset)
    return load_dataset(preset.dataset, path, val_fraction, val_subjects)

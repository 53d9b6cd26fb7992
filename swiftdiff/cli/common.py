"""Arguments and look-ups several commands share."""

import argparse
import os
from pathlib import Path

import torch

from swiftdiff.data import MotionData, load_dataset
from swiftdiff.data.h36m import H36M_FILE
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.device import resolve_device
from swiftdiff.errors import SwiftDiffError
from swiftdiff.presets import Preset

DEFAULT_HOME = "storage"


def add_home(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--home", type=Path, default=Path(os.environ.get("SWIFTDIFF_HOME", DEFAULT_HOME)),
        help="folder of cached teachers, artifacts and reports (default: $SWIFTDIFF_HOME or storage)",
    )  # fmt: skip


def add_device(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (default: auto)")


def add_data(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data", type=Path, default=None,
        help="dataset folder (or H36M .npz); the tiny preset generates the synthetic dataset when omitted",
    )  # fmt: skip


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def device_from(args: argparse.Namespace) -> torch.device:
    return resolve_device(args.device)


def preset_data(preset: Preset, path: Path | None) -> MotionData:
    """The data a preset trains on: `path`, or the preset's synthetic dataset, generated if absent."""
    if path is None:
        if preset.synthetic_data is None:
            raise SwiftDiffError(f"preset '{preset.name}' needs --data: the folder holding the {preset.dataset} files")
        path = Path(preset.synthetic_data)
        if not (path / H36M_FILE).is_file():
            write_synthetic(path, preset.dataset)
    return load_dataset(preset.dataset, path)

"""Arguments and look-ups several commands share.

The command modules import only light modules at the top (argparse, constants) and the heavy ones
(torch, Optuna, the models) inside the actions that use them, so that `--help` and the commands that
train nothing start in well under a second (docs/development.md)."""

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from swiftdiff.data import DEFAULT_VAL_FRACTION
from swiftdiff.data.units import UNITS, UP_CHOICES
from swiftdiff.device import PRECISIONS, resolve_device
from swiftdiff.errors import SwiftDiffError
from swiftdiff.locations import ARTIFACTS_ENV, DEFAULT_HOME, DEFAULT_STORAGE, HOME_ENV, STORAGE_ENV

if TYPE_CHECKING:
    import torch

    from swiftdiff.data import MotionData
    from swiftdiff.data.importer import ImportSettings
    from swiftdiff.study.storage import StorageSession


def whole_number(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: a whole number from `low` (to `high`), so that a count, a seed or a port
    out of range is refused with the usage line instead of failing deep inside the command."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: '{text}'") from None
        if value < low or (high is not None and value > high):
            wanted = f"from {low} to {high}" if high is not None else f"of at least {low}"
            raise argparse.ArgumentTypeError(f"must be a whole number {wanted}, got {value}")
        return value

    return parse


POSITIVE, NON_NEGATIVE = whole_number(1), whole_number(0)  # counts; seeds and indices


def check_paths(args: argparse.Namespace) -> None:
    """Folders and files the command will write, checked before it does anything: a home or an
    output folder that is a file, an output file that is a folder."""
    for option in ("home", "out_dir"):
        path = getattr(args, option, None)
        if isinstance(path, Path) and path.exists() and not path.is_dir():
            raise SwiftDiffError(f"--{option.replace('_', '-')} {path} is a file, not a folder")


def check_output_file(path: Path, option: str = "--out") -> None:
    """An output file the command will write: not a folder, and in a folder that exists."""
    if path.is_dir():
        raise SwiftDiffError(f"{option} {path} is a folder: give a file name in it")
    if not path.parent.is_dir():
        raise SwiftDiffError(f"{option} {path}: the folder {path.parent} does not exist")


def check_output_folder(path: Path, option: str = "--out") -> None:
    if path.exists() and not path.is_dir():
        raise SwiftDiffError(f"{option} {path} is a file, not a folder")


def default_home() -> Path:
    return Path(os.environ.get(HOME_ENV, DEFAULT_HOME))


def add_home(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--home", type=Path, default=default_home(),
        help=f"folder of cached teachers, artifacts and reports (default: ${HOME_ENV} or {DEFAULT_HOME})",
    )  # fmt: skip


def add_artifacts(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--artifacts", metavar="URL",
        help=f"where trial checkpoints live: s3://BUCKET/PREFIX or file:///PATH (default: ${ARTIFACTS_ENV}, else the "
        "study's own, else HOME/artifacts)",
    )  # fmt: skip


def add_storage(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--storage", help=f"database URL (default: ${STORAGE_ENV} or {DEFAULT_STORAGE})")


def session_from(args: argparse.Namespace) -> "StorageSession":
    """The process's one storage session, on --storage, else $SWIFTDIFF_STORAGE, else the default."""
    from swiftdiff.study.storage import StorageSession, storage_url

    return StorageSession(storage_url(args.storage))


def add_device(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (default: auto)")


def add_precision(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--precision", choices=PRECISIONS, default="float32",
        help=f"{what}: float32 (the module's outputs) or bfloat16 (faster on CPUs with AMX or AVX-512 BF16, "
        "outputs within about 2e-3; default: float32)",
    )  # fmt: skip


def add_data(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data", type=Path, default=None,
        help="dataset folder (or H36M .npz); the tiny preset generates the synthetic dataset when omitted",
    )  # fmt: skip


def add_val_fraction(parser: argparse.ArgumentParser) -> None:
    """--val-fraction and --val-subjects: how validation is held out of the training subjects."""
    parser.add_argument(
        "--val-fraction", type=float, default=None,
        help="share of each training sequence's end (or, for short clips, of whole sequences) held out "
        f"for validation where no subject is (default: the one `data import` recorded, else {DEFAULT_VAL_FRACTION})",
    )
    parser.add_argument(
        "--val-subjects", nargs="+", metavar="NAME",
        help="training subjects held out whole for validation (default: the import's choice, its clips or "
        "subjects, if any; 'none': the tail of each training sequence)",
    )  # fmt: skip


def named_subjects(names: list[str] | None) -> tuple[str, ...] | None:
    """--val-subjects as the loaders take it: None where not given, () for 'none'."""
    if names is None:
        return None
    return () if names == ["none"] else tuple(names)


def add_mocap_options(parser: argparse.ArgumentParser) -> None:
    """How BVH files are read: their rig, length unit and up axis."""
    parser.add_argument("--rig", type=Path, help="YAML mapping of roles to the rig's joints (default: a built-in rig)")
    parser.add_argument(
        "--units", default="auto",
        help=f"the BVH length unit: auto (from the legs), {', '.join(UNITS)}, or metres per unit (default: auto)",
    )  # fmt: skip
    parser.add_argument("--up", choices=UP_CHOICES, default="auto", help="the BVH up axis (default: auto)")
    parser.add_argument(
        "--allow-stretch", action="store_true",
        help="accept bones whose animated length differs from the rest pose's, and any height (skips those checks)",
    )  # fmt: skip


def mocap_settings(args: argparse.Namespace, layout: str) -> "ImportSettings":
    from swiftdiff.data.importer import ImportSettings
    from swiftdiff.data.rigs import load_rig

    rig = load_rig(args.rig) if args.rig else None
    return ImportSettings(layout=layout, units=args.units, up=args.up, rig=rig, allow_stretch=args.allow_stretch)


def print_notices(data: "MotionData") -> None:
    for notice in data.notices():
        print(f"notice: {notice}", file=sys.stderr)


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def device_from(args: argparse.Namespace) -> "torch.device":
    return resolve_device(args.device)

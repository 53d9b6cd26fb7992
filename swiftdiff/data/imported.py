"""The manifest `data import` writes beside a layout's files: what was converted, how, and the
split. The loaders read it for the split; a folder without one is a standard benchmark file."""

from pathlib import Path

from swiftdiff.errors import DataError
from swiftdiff.files import read_json

IMPORT_MANIFEST = "swiftdiff-import.json"
MANIFEST_FORMAT = 1


def read_import_manifest(directory: Path, layout: str) -> dict | None:
    """The manifest in `directory`, checked to be of `layout`, or None where there is none."""
    path = directory / IMPORT_MANIFEST
    if not path.exists():
        return None
    manifest = read_json(path, "import manifest", DataError)
    split = manifest.get("split") if isinstance(manifest, dict) else None
    if not isinstance(split, dict) or not all(isinstance(split.get(name), list) for name in ("train", "test")):
        raise DataError(f"{path}: an import manifest needs split.train and split.test lists of subjects")
    if manifest.get("layout") != layout:
        raise DataError(f"{path}: the folder was imported as {manifest.get('layout')}, not {layout}")
    return manifest

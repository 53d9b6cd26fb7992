"""The manifest `data import` writes beside a layout's files: what was converted, how, and the
split. The loaders read it for the split; a folder without one is a standard benchmark file."""

from pathlib import Path

from swiftdiff.data.motion import DEFAULT_VAL_FRACTION
from swiftdiff.errors import DataError
from swiftdiff.files import content_digest, read_json

IMPORT_MANIFEST = "swiftdiff-import.json"
MANIFEST_FORMAT = 1


def with_digest(manifest: dict) -> dict:
    """The manifest as `data import` writes it: with the digest of the rest, so that a changed byte
    is found when it is read."""
    return {**manifest, "digest": content_digest(manifest)}


def read_import_manifest(directory: Path, layout: str) -> dict | None:
    """The manifest in `directory`, checked to be whole and of `layout`, or None where there is none.
    One written before manifests had a digest is read without that check."""
    path = directory / IMPORT_MANIFEST
    if not path.exists():
        return None
    manifest = read_json(path, "import manifest", DataError)
    split = manifest.get("split") if isinstance(manifest, dict) else None
    if not isinstance(split, dict) or not all(_subjects(split.get(name)) for name in ("train", "test")):
        raise DataError(f"{path}: an import manifest needs split.train and split.test lists of subjects")
    recorded = manifest.get("digest")
    if recorded is not None and recorded != content_digest({k: v for k, v in manifest.items() if k != "digest"}):
        raise DataError(f"{path}: the import manifest was changed since the import wrote it; import the clips again")
    if manifest.get("layout") != layout:
        raise DataError(f"{path}: the folder was imported as {manifest.get('layout')}, not {layout}")
    if not _subjects(split.get("val", [])):
        raise DataError(f"{path}: split.val of an import manifest is a list of subjects")
    if not _subjects(split.get("val_clips", [])):
        raise DataError(f"{path}: split.val_clips of an import manifest is a list of clips (SUBJECT/SEQUENCE)")
    return manifest


def _subjects(value: object) -> bool:
    return isinstance(value, list) and all(isinstance(name, str) and name for name in value)


def training_pool(manifest: dict) -> tuple[str, ...]:
    """The subjects a model may learn from: the training subjects and the validation ones."""
    return (*manifest["split"]["train"], *manifest["split"].get("val", []))


def validation_subjects(manifest: dict | None, given: tuple[str, ...] | None) -> tuple[str, ...]:
    """The subjects validation holds out whole: those given (an empty tuple: none, the tail split),
    else the manifest's, else none."""
    if given is not None:
        return tuple(given)
    if manifest is None:
        return ()
    return tuple(manifest["split"].get("val", []))


def validation_clips(manifest: dict | None, given_subjects: tuple[str, ...] | None) -> tuple[str, ...]:
    """The clips validation holds out whole (SUBJECT/SEQUENCE): the manifest's, unless subjects are
    given (those, or the tail split for an empty tuple, replace the import's choice)."""
    if given_subjects is not None or manifest is None:
        return ()
    return tuple(manifest["split"].get("val_clips", []))


def validation_identity(fraction: float, subjects: tuple[str, ...], clips: tuple[str, ...]) -> str:
    """How validation was held out, as a data fingerprint holds it: another split is other data."""
    if subjects:
        return "subjects " + ",".join(subjects)
    if clips:
        return "clips " + content_digest(sorted(clips))[:16]
    return f"{fraction}"


def validation_fraction(manifest: dict | None, given: float | None) -> float:
    """The share of each training sequence's end held out where no subject is: the one given,
    else the one the import recorded (`data import --val-fraction`), else the default."""
    if given is not None:
        return given
    if manifest is None:
        return DEFAULT_VAL_FRACTION
    return float(manifest["split"].get("val_fraction", DEFAULT_VAL_FRACTION))

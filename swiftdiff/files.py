"""Files that appear whole or not at all, and files read with every kind of damage one clear line."""

import hashlib
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import yaml

from swiftdiff.errors import SwiftDiffError


@contextmanager
def written_whole(path: Path) -> Iterator[Path]:
    """A temporary name beside `path` (same suffix, so writers that go by it still work) to write
    to; renamed onto `path` when the block ends, removed if it fails. A reader sees the old file or
    the new one, never half of one, and a failed write leaves nothing behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    try:
        yield partial
        partial.replace(path)
    finally:
        partial.unlink(missing_ok=True)


def read_text(path: Path, what: str, error: type[SwiftDiffError] = SwiftDiffError) -> str:
    """The UTF-8 text of the file `what` names; missing, a folder, unreadable or not UTF-8 is one
    `error` line naming it."""
    if path.is_dir():
        raise error(f"{what} {path}: a folder, not a file")
    if not path.is_file():
        raise error(f"{what} not found: {path}")
    try:
        return path.read_bytes().decode("utf-8")
    except OSError as failure:
        raise error(f"{what} {path}: cannot be read ({failure.strerror or failure})") from None
    except UnicodeDecodeError as failure:
        byte = failure.object[failure.start]
        raise error(f"{what} {path}: not UTF-8 text (byte {failure.start} is 0x{byte:02x})") from None


def read_yaml(path: Path, what: str, error: type[SwiftDiffError] = SwiftDiffError) -> object:
    """`yaml.safe_load` of the file, its failures (nesting too deep for the parser included) one line."""
    text = read_text(path, what, error)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as failure:
        mark = getattr(failure, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(failure, "problem", None) or str(failure).splitlines()[0]
        raise error(f"{what} {path}: not valid YAML{where} ({problem})") from None
    except RecursionError:
        raise error(f"{what} {path}: nested too deeply to be a {what}") from None


def read_json(path: Path, what: str, error: type[SwiftDiffError] = SwiftDiffError) -> object:
    """`json.loads` of the file, its failures (nesting too deep included) one line."""
    text = read_text(path, what, error)
    try:
        return json.loads(text)
    except json.JSONDecodeError as failure:
        raise error(f"{what} {path}: not valid JSON at line {failure.lineno} ({failure.msg})") from None
    except RecursionError:
        raise error(f"{what} {path}: nested too deeply to be a {what}") from None


def content_digest(value: object) -> str:
    """sha256 of a JSON-able value in canonical form (sorted keys): what a file records of itself
    so that a changed byte is found on reading."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=repr).encode()).hexdigest()

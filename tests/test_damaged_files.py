"""Every file the program reads, damaged: real files of each kind (a checkpoint, a cached teacher's
validation set and manifest, a saved training run, a data file, a study spec, an import manifest,
a rig) mutated by Hypothesis (emptied, replaced by text or random bytes, truncated anywhere, bytes
changed anywhere) must either read as what was written or be refused with one `SwiftDiffError`
line; never another exception, never damaged content used. The command line turns the refusals into
exit code 2."""

import io
import json
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swiftdiff.checkpoint import load_checkpoint, payload_digest, weights_digest
from swiftdiff.cli import main
from swiftdiff.data import load_dataset
from swiftdiff.data.imported import IMPORT_MANIFEST, read_import_manifest, with_digest
from swiftdiff.data.rigs import ROLES, load_rig
from swiftdiff.errors import SwiftDiffError
from swiftdiff.study.spec import load_spec, spec_from_dict
from swiftdiff.teachers.entry import BUNDLED_TEACHERS, MANIFEST, ONE_STEP, VALIDATION, CachedTeacher, Manifest
from swiftdiff.training.stages import _resumable

ROOT = Path(__file__).parents[1]
TEACHER = next(path for path in BUNDLED_TEACHERS.iterdir() if path.is_dir())
FUZZ = settings(
    max_examples=40, deadline=None, database=None, derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)  # fmt: skip


def damaged(original: bytes) -> st.SearchStrategy[bytes]:
    """The file emptied, replaced by text or random bytes, truncated, or with 1-8 bytes changed."""
    last = len(original) - 1

    def changed(edits: list[tuple[int, int]]) -> bytes:
        data = bytearray(original)
        for position, flip in edits:
            data[position] ^= flip
        return bytes(data)

    return st.one_of(
        st.just(b""),
        st.text(max_size=40).map(str.encode),
        st.binary(min_size=1, max_size=200),
        st.integers(0, last).map(lambda end: original[:end]),
        st.lists(st.tuples(st.integers(0, last), st.integers(1, 255)), min_size=1, max_size=8).map(changed),
    )


def refused_in_one_line(read, path: Path):
    """What `read(path)` gives, or None where it refused in one line."""
    try:
        return read(path)
    except SwiftDiffError as error:
        assert "\n" not in str(error) and str(error), repr(error)
        return None


def fuzz(original: Path, read, same):
    """Hypothesis over damaged copies of `original`: refused, or read as `same` says it was."""
    content, expected = original.read_bytes(), read(original)

    @FUZZ
    @given(damaged(content))
    def check(mutated: bytes) -> None:
        path = scratch / original.name
        path.write_bytes(mutated)
        got = refused_in_one_line(read, path)
        assert got is None or same(got, expected), "damage was read as different content"

    scratch = Path(tempfile.mkdtemp())
    try:
        check()
    finally:
        shutil.rmtree(scratch)


def same_checkpoint(got, expected) -> bool:
    return (weights_digest(got.state_dict), got.meta, got.model_config, got.role) == (
        weights_digest(expected.state_dict), expected.meta, expected.model_config, expected.role)  # fmt: skip


def test_a_damaged_checkpoint_is_refused():
    fuzz(TEACHER / ONE_STEP, load_checkpoint, same_checkpoint)


def test_a_damaged_validation_set_is_refused():
    def validation(path: Path):
        if not (path.parent / MANIFEST).exists():
            shutil.copyfile(TEACHER / MANIFEST, path.parent / MANIFEST)
        return CachedTeacher(path.parent).validation

    def same(got, expected) -> bool:
        return all(torch.equal(getattr(got, name), getattr(expected, name)) for name in ("x_obs", "eps", "windows"))

    fuzz(TEACHER / VALIDATION, validation, same)


def test_a_damaged_teacher_manifest_is_refused():
    fuzz(TEACHER / MANIFEST, Manifest.read, lambda got, expected: got == expected)


def test_a_damaged_saved_run_is_started_afresh(tmp_path):
    """A resume file is the one file whose damage is not an error: the run starts over."""
    run = {"epoch": 3, "model": {"w": torch.arange(6.0)}, "signature": "s"}
    path = tmp_path / "run.resume.pt"
    torch.save({**run, "digest": payload_digest(run)}, path)

    def read(path: Path):
        saved = _resumable(path)
        if saved is None:
            raise SwiftDiffError("started afresh")
        return saved

    fuzz(path, read, lambda got, expected: torch.equal(got["model"]["w"], expected["model"]["w"]) and got["epoch"] == 3)


def test_a_damaged_data_file_is_refused(tmp_path):
    rng = np.random.default_rng(0)
    content = {subject: {"Walking": rng.normal(size=(130, 32, 3)).astype(np.float32)}
               for subject in ("S1", "S5", "S9", "S11")}  # fmt: skip
    for save in (np.savez, np.savez_compressed):
        path = tmp_path / save.__name__ / "data_3d_h36m.npz"
        path.parent.mkdir()
        save(path, positions_3d=content)
        fuzz(path, lambda path: load_dataset("h36m", path), same_windows)


def same_windows(got, expected) -> bool:
    return all(np.array_equal(got.windows(split), expected.windows(split)) for split in ("train", "test"))


def test_a_damaged_study_spec_is_refused():
    """A spec has no digest (people write them): damage reads as the spec, or as another spec that
    is whole (it writes out and reads back as itself, every check passed again), or is refused."""

    def whole(got, expected) -> bool:
        return got == expected or spec_from_dict(got.to_dict()) == got

    fuzz(ROOT / "studies" / "demo.yaml", load_spec, whole)


def test_a_damaged_import_manifest_is_refused(tmp_path):
    """`data import` writes the manifest with its digest: damage that parses is still found."""
    manifest = with_digest({"format": 1, "layout": "h36m", "split": {"train": ["a", "b"], "test": ["c"]}})
    (tmp_path / IMPORT_MANIFEST).write_text(json.dumps(manifest, indent=2))
    fuzz(tmp_path / IMPORT_MANIFEST, lambda path: read_import_manifest(path.parent, "h36m"),
         lambda got, expected: got == expected)  # fmt: skip


def test_an_import_manifest_changed_by_hand_is_refused_in_one_line(tmp_path):
    manifest = with_digest({"format": 1, "layout": "h36m", "split": {"train": ["a", "b"], "test": ["c"]}})
    manifest["split"]["test"] = ["b"]  # valid JSON, a valid manifest's shape, not what the import wrote
    (tmp_path / IMPORT_MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(SwiftDiffError, match="changed since the import wrote it; import the clips again"):
        read_import_manifest(tmp_path, "h36m")


def test_a_damaged_rig_is_refused():
    """A rig has no digest (people write them): damage reads as the rig, or as another rig whose
    every role is one the importer knows, placed on a named joint, or is refused."""

    def whole(got, expected) -> bool:
        placed = all(role in ROLES and isinstance(source.joint, str) and source.joint
                     for role, source in got.joints.items())  # fmt: skip
        return got == expected or (placed and isinstance(got.name, str))

    fuzz(BUNDLED_TEACHERS.parent / "rigs" / "cmu.yaml", load_rig, whole)


def _zip_holding(path: Path, name: str, content: bytes) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr(name, content)
    return path


def _tensor_bytes_changed(path: Path) -> Path:
    """The bundled one-step teacher with 4 bytes inside its largest tensor changed."""
    content = bytearray((TEACHER / ONE_STEP).read_bytes())
    state = load_checkpoint(TEACHER / ONE_STEP).state_dict
    largest = max(state.values(), key=lambda tensor: tensor.numel())
    buffer = io.BytesIO(largest.numpy().tobytes())
    at = bytes(content).find(buffer.getvalue()[:64])
    assert at > 0
    for offset in range(200, 204):
        content[at + offset] ^= 0x5A
    path.write_bytes(bytes(content))
    return path


DAMAGED_INPUTS = {
    "5-byte text": lambda folder: _write(folder / "model.pt", b"hello"),
    "empty": lambda folder: _write(folder / "model.pt", b""),
    "tensor bytes changed": lambda folder: _tensor_bytes_changed(folder / "model.pt"),
    "a zip of other things": lambda folder: _zip_holding(folder / "model.pt", "notes.txt", b"not a model"),
    "a folder": lambda folder: _folder(folder / "model.pt"),
}


def _write(path: Path, content: bytes) -> Path:
    path.write_bytes(content)
    return path


def _folder(path: Path) -> Path:
    path.mkdir()
    return path


@pytest.mark.parametrize("damage", DAMAGED_INPUTS)
@pytest.mark.parametrize(
    "command",
    [
        ["evaluate", "--checkpoint", "{file}", "--samples", "2", "--home", "{out}-home"],
        ["teacher", "import", "--checkpoint", "{file}", "--dataset", "h36m", "--out", "{out}"],
        ["predict", "--checkpoint", "{file}", "--input", "{out}", "--out", "{out}.npz"],
        ["export", "--checkpoint", "{file}", "--out", "{out}.onnx"],
    ],
    ids=["evaluate", "teacher import", "predict", "export"],
)
def test_the_commands_refuse_a_damaged_checkpoint_with_exit_2(tmp_path, capsys, damage, command):
    path = DAMAGED_INPUTS[damage](tmp_path)
    out = tmp_path / "out"
    arguments = [part.format(file=path, out=out) for part in command]
    code = main(arguments)
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1, error
    assert not list(tmp_path.glob("out*")) and not list(tmp_path.glob(".*partial*"))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xff\xfe study: demo\n", "not UTF-8 text"),
        (b"search_space: " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested too deeply"),
        (b"case: [balance\n", "not valid YAML"),
    ],
    ids=["not UTF-8", "nested 5000 deep", "broken YAML"],
)
def test_create_refuses_a_damaged_spec_with_exit_2(tmp_path, capsys, content, message):
    spec = _write(tmp_path / "spec.yaml", content)
    code = main(["create", "--spec", str(spec), "--storage", f"sqlite:///{tmp_path}/s.db", "--home", str(tmp_path)])
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1 and message in error, error
    assert not (tmp_path / "s.db").exists()


def test_a_folder_where_a_file_belongs_is_one_line(tmp_path):
    entry = tmp_path / "entry"
    shutil.copytree(TEACHER, entry)
    (entry / MANIFEST).unlink()
    (entry / MANIFEST).mkdir()
    for read, path in (
        (CachedTeacher, entry),
        (load_spec, _folder(tmp_path / "spec.yaml")),
        (load_rig, _folder(tmp_path / "rig.yaml")),
        (lambda folder: read_import_manifest(folder, "h36m"), _folder(tmp_path / "imported")),
    ):
        if path.name == "imported":
            (path / IMPORT_MANIFEST).mkdir()
        with pytest.raises(SwiftDiffError, match="a folder, not a file"):
            read(path)

"""A study's inputs on this host: its data (the spec's, or the preset's synthetic default), and
its cached one-step teacher, found, built, or fetched from the study's object store.

Finding one needs no model: the teacher cache (and torch under it) is imported by the functions
that build or open a teacher, so that `status` and `best` start fast."""

from pathlib import Path
from typing import TYPE_CHECKING

from swiftdiff.data import MotionData, preset_data
from swiftdiff.presets import get_preset
from swiftdiff.records import StudyRecord
from swiftdiff.study.artifacts import S3ArtifactStore, fetch_teacher, study_artifacts
from swiftdiff.study.spec import StudySpec

if TYPE_CHECKING:
    import torch

    from swiftdiff.teachers.entry import CachedTeacher


def spec_data(spec: StudySpec, home: Path) -> MotionData:
    """The spec's data, or without one the preset's synthetic dataset in `home`."""
    preset = get_preset(spec.preset)
    validation = spec.validation
    path = Path(spec.data) if spec.data else None
    return preset_data(preset, path, validation.fraction, validation.subjects, home=home)


def build_command(spec: StudySpec) -> str:
    """The command that builds the spec's teacher (its validation M and K need none: a study makes
    its validation set from any teacher of its data in seconds)."""
    parts = ["swiftdiff-study", "teacher", "build", "--preset", spec.preset]
    if spec.data:
        parts += ["--data", spec.data]
    if spec.teacher.checkpoint:
        parts += ["--teacher", str(spec.teacher.checkpoint)]
    if spec.teacher.seed:
        parts += ["--seed", str(spec.teacher.seed)]
    if spec.validation.fraction is not None:
        parts += ["--val-fraction", str(spec.validation.fraction)]
    if spec.validation.subjects is not None:
        parts += ["--val-subjects", *(spec.validation.subjects or ["none"])]
    return " ".join(parts)


def ensure_teacher(
    spec: StudySpec, data: MotionData, home: Path, *, device: "torch.device", build: bool, progress: bool
) -> "CachedTeacher":
    """The spec's cached teacher: built (stages 0-1 as needed), or with build=False the one a build
    would have made, or an error saying what the cached ones differ in and how to build it."""
    from swiftdiff.teachers.build import build_teacher
    from swiftdiff.teachers.entry import TeacherCacheError, find_teacher

    checkpoint = spec.teacher.checkpoint
    preset, seed = get_preset(spec.preset), spec.teacher.seed
    teacher_checkpoint = Path(checkpoint) if checkpoint else None
    if not build:
        try:
            return find_teacher(home, preset, data, seed=seed, teacher_checkpoint=teacher_checkpoint)
        except TeacherCacheError as error:
            raise TeacherCacheError(f"{error}; build it with: {build_command(spec)}") from None
    teacher, _ = build_teacher(
        preset, data, home, device=device, seed=seed, teacher_checkpoint=teacher_checkpoint, progress=progress
    )
    return teacher


def study_teacher(record: StudyRecord, home: Path, artifacts: str | None = None) -> "CachedTeacher":
    """The study's cached teacher from HOME/teachers, fetched there first from the study's object
    store where it is missing (once per host: the entry's lock makes a second fetch wait for the
    first, then find it)."""
    from swiftdiff.teachers.build import building
    from swiftdiff.teachers.entry import TeacherCacheError, open_teacher, teacher_folder

    key = record.teacher_key
    try:
        return open_teacher(home, key)
    except TeacherCacheError:
        store = study_artifacts(record, home, artifacts)
        if not isinstance(store, S3ArtifactStore):
            raise TeacherCacheError(
                f"the study's teacher {key} is not in {teacher_folder(home)}; on another host, copy that folder there, "
                "point --home at a shared one, or create the study with --artifacts s3://... so hosts fetch it"
            ) from None
    with building(teacher_folder(home), f"fetch-{key}", f"the fetch of teacher {key}", progress=True):
        if not (teacher_folder(home) / key).is_dir():
            fetch_teacher(key, store, teacher_folder(home))
    return open_teacher(home, key)

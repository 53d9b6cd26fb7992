"""Making a cached teacher: stage 0 (or a given S-step checkpoint), stage 1, the validation set and
Acc_t, under a per-entry lock, in a folder that appears only when complete."""

import shutil
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import torch
from filelock import FileLock, Timeout

from swiftdiff import __version__
from swiftdiff.checkpoint import (
    Checkpoint,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
    save_torch_file,
    weights_digest,
)
from swiftdiff.data import MotionData
from swiftdiff.errors import SwiftDiffError
from swiftdiff.prediction import Predictor, last_pose_metrics
from swiftdiff.presets import Preset, TrainSettings
from swiftdiff.teachers import keys
from swiftdiff.teachers.entry import (
    BUNDLED_TEACHERS,
    MANIFEST,
    ONE_STEP,
    VALIDATION,
    CachedTeacher,
    Manifest,
    TeacherCacheError,
    teacher_folder,
)
from swiftdiff.teachers.validation import ValidationSet, first_windows, make_validation_set
from swiftdiff.training.stages import distill_one_step, train_teacher


def check_teacher_checkpoint(teacher: Checkpoint, data: MotionData, source: str) -> None:
    if teacher.role != "teacher" or teacher.kind != "transfusion":
        what = f"a {teacher.role} {teacher.kind} checkpoint"
        raise CheckpointError(f"{source}: {what}, not an S-step TransFusion teacher")
    if teacher.dataset != data.config.name or teacher.model_config.input_feats != data.config.input_feats:
        raise CheckpointError(f"{source}: a teacher for {teacher.dataset}, but the data is {data.config.name}")


def stage0_teacher(
    preset: Preset, data: MotionData, home: Path, *, device: torch.device, seed: int,
    settings: TrainSettings, progress: bool,
) -> tuple[Checkpoint, str]:  # fmt: skip
    """The S-step teacher trained from scratch, cached like the one-step one (and resumable), or
    the bundled one when the inputs are exactly those it was made from."""
    key = keys.stage0_key(preset, data, settings=settings, seed=seed)
    folder = teacher_folder(home) / "trained" / key
    path = folder / "teacher.pt"
    bundled = BUNDLED_TEACHERS / f"{key}.pt"
    if not path.is_file() and bundled.is_file():
        return load_checkpoint(bundled), f"bundled:{key}"
    with building(teacher_folder(home), f"stage0-{key}", f"the stage-0 teacher {key}", progress):
        if not path.is_file():  # (another process may have trained it while this one waited)
            teacher = train_teacher(
                data, preset, device=device, seed=seed, settings=settings,
                resume_path=folder / "teacher.resume.pt", signature=key, progress=progress,
            )  # fmt: skip
            teacher.meta["stage0_key"] = key
            save_checkpoint(path, teacher)
            (folder / "teacher.resume.pt").unlink(missing_ok=True)
    return load_checkpoint(path), f"trained:{key}"


@contextmanager
def building(root: Path, name: str, what: str, progress: bool) -> Iterator[None]:
    """Held while one process builds `what`: a second build of the same entry, in this process or
    another on this host or a shared file system, waits for the first and then finds it built.
    The operating system lets go of the lock when its holder dies, even by SIGKILL."""
    root.mkdir(parents=True, exist_ok=True)
    lock = FileLock(root / f".{name}.lock")
    try:
        lock.acquire(timeout=0)
    except Timeout:
        if progress:
            print(f"waiting for another build of {what} to finish ...", file=sys.stderr, flush=True)
        lock.acquire()
    try:
        yield
    finally:
        lock.release()


def validation_set(
    one_step: Predictor, data: MotionData, *, pairs: int, acc_samples: int, seed: int, split: str = "val"
) -> tuple[ValidationSet, float]:
    """The pairs of eq. 10-11 on the first M windows of `split` with the teacher's outputs on them,
    and its Acc (eq. 12): an entry's own set, made as it always was so that entries keep their keys
    (studies score on swiftdiff/teachers/validation.py's spread sets), and the test split's pairs."""
    windows = torch.from_numpy(data.windows(split))
    made = make_validation_set(one_step, windows, pairs=pairs, acc_samples=acc_samples, seed=seed, select=first_windows)
    return made, made.acc_teacher


def build_teacher(
    preset: Preset,
    data: MotionData,
    home: Path,
    *,
    device: torch.device,
    teacher_checkpoint: Path | None = None,
    seed: int = 0,
    teacher_settings: TrainSettings | None = None,
    stage1_settings: TrainSettings | None = None,
    progress: bool = True,
) -> tuple[CachedTeacher, bool]:
    """Stages 0 (unless a teacher checkpoint is given) and 1, the validation set and Acc_t.
    Returns the cached teacher and whether it was already there. A disk that is full or read-only
    is one `TeacherCacheError`; nothing half-built is ever taken for a cached teacher."""
    try:
        return _build_teacher(
            preset, data, home, device=device, teacher_checkpoint=teacher_checkpoint, seed=seed,
            teacher_settings=teacher_settings, stage1_settings=stage1_settings, progress=progress,
        )  # fmt: skip
    except OSError as error:
        raise TeacherCacheError(f"cannot write the teacher cache in {teacher_folder(home)}: "
                                f"{error.strerror or error}") from None  # fmt: skip


def _build_teacher(
    preset: Preset, data: MotionData, home: Path, *, device: torch.device, teacher_checkpoint: Path | None,
    seed: int, teacher_settings: TrainSettings | None, stage1_settings: TrainSettings | None, progress: bool,
) -> tuple[CachedTeacher, bool]:  # fmt: skip
    if preset.dataset != data.config.name:
        raise SwiftDiffError(f"preset '{preset.name}' is for {preset.dataset}, but the data is {data.config.name}")
    data.check_trainable()  # before stage 0 or 1 spends any time
    stage1 = stage1_settings or preset.stage1
    if teacher_checkpoint is not None:
        teacher = load_checkpoint(teacher_checkpoint)
        check_teacher_checkpoint(teacher, data, str(teacher_checkpoint))
        source = f"checkpoint:{teacher_checkpoint}"
    else:
        teacher, source = stage0_teacher(
            preset, data, home, device=device, seed=seed,
            settings=teacher_settings or preset.teacher_training, progress=progress,
        )  # fmt: skip
    digest = weights_digest(teacher.state_dict)
    validation_config = {"pairs": preset.validation_pairs, "acc_samples": preset.acc_samples, "seed": seed}
    key = keys.one_step_key(data, teacher, stage1, validation_config)
    with building(teacher_folder(home), key, f"the cached teacher {key}", progress):
        folder = teacher_folder(home) / key
        if (folder / MANIFEST).exists():  # built before, or by the build this one waited for
            return CachedTeacher(folder), True
        work = teacher_folder(home) / f".building-{key}"
        bundled = BUNDLED_TEACHERS / key
        if (bundled / MANIFEST).is_file():  # the shipped result of exactly these inputs
            shutil.rmtree(work, ignore_errors=True)
            shutil.copytree(bundled, work)
            work.rename(folder)
            return CachedTeacher(folder), True
        _build_one_step(
            preset, data, teacher, stage1, work, key, source=source, digest=digest,
            validation_config=validation_config, device=device, seed=seed, progress=progress,
        )  # fmt: skip
        work.rename(folder)
        (folder / "stage1.resume.pt").unlink(missing_ok=True)
    return CachedTeacher(folder), False


def _build_one_step(
    preset: Preset, data: MotionData, teacher: Checkpoint, stage1: TrainSettings, work: Path, key: str, *,
    source: str, digest: str, validation_config: dict, device: torch.device, seed: int, progress: bool,
) -> None:  # fmt: skip
    """Stage 1 in `work` (resumed from its last epoch when an earlier build was interrupted), the
    validation set and the manifest; each file written whole, the manifest last."""
    work.mkdir(parents=True, exist_ok=True)
    started = time.time()
    one_step = distill_one_step(
        teacher, data, stage1, device=device, seed=seed,
        resume_path=work / "stage1.resume.pt", signature=key, progress=progress,
    )  # fmt: skip
    save_checkpoint(work / ONE_STEP, one_step)
    validation, acc = validation_set(
        Predictor.from_checkpoint(one_step, device), data,
        pairs=preset.validation_pairs, acc_samples=preset.acc_samples, seed=seed,
    )  # fmt: skip
    save_torch_file(work / VALIDATION, asdict(validation))
    Manifest(
        key=key,
        created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        swiftdiff=__version__,
        algorithm={"stage0": keys.STAGE0_ALGORITHM, "one_step": keys.ONE_STEP_ALGORITHM},
        preset=preset.name,
        dataset=data.config.name,
        data_fingerprint=data.fingerprint,
        data_sources=[str(path) for path in data.sources],
        teacher={"source": source, "digest": digest, "steps": teacher.teacher_steps, **asdict(teacher.model_config)},
        stage1={**stage1.recorded(), "seed": seed, "final_loss": one_step.meta.get("final_loss")},
        validation={**validation_config, "windows": len(validation.windows)},
        acc_teacher=acc,
        last_pose_val=float(last_pose_metrics(data, "val")["ADE-B"]),
        build_seconds=round(time.time() - started, 1),
    ).write(work)

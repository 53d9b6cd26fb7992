"""The cached one-step teacher: stage 1's result, built once and shared by every study worker.

    HOME/teachers/<key>/    (the home folder: storage/ unless --home says otherwise)
        manifest.json     what went in (data fingerprint, teacher weights digest, stage-1 settings)
                          and Acc_t, the teacher's best-of-K ADE on the validation windows (eq. 12)
        one_step.pt       the one-step TransFusion checkpoint
        validation.pt     M fixed pairs (x^O_m, eps_m) with their inpainting noise and the
                          teacher's outputs F_t on them (eq. 10-11), and the validation windows

Time_t (eq. 13) is not cached: every trial times the teacher beside its student (scoring.py).

The key is a content hash of (the algorithm's version, data fingerprint, teacher weights, stage-1
and validation settings): the same inputs give the same folder, so a second build is a cache hit
that trains nothing, and a change of any input builds anew. The versions stand for the code: a
change that alters what a stage produces from the same inputs bumps its version, and every entry
made before, bundled or not, becomes a miss (tests/test_bundled_teachers.py recomputes the bundled
outputs with today's code, so a change that forgets the bump fails there). A folder appears only
when complete (it is built under a temporary name and renamed). Loading it needs neither the S-step
teacher nor stage 0.

The package ships the results of the tiny preset on the default synthetic dataset under
`swiftdiff/assets/teachers/` (the stage-0 checkpoint as `<stage-0 key>.pt`, the cached one-step
teacher as `<key>/`), made by `teacher build --preset tiny` itself: stages 0 and 1 take about 50
and 30 minutes on a 2-core CPU, the rest of the pipeline minutes. Only exactly those inputs hit them.
"""

import hashlib
import json
import shutil
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from filelock import FileLock, Timeout

from swiftdiff import __version__
from swiftdiff.checkpoint import (
    Checkpoint,
    CheckpointError,
    check_digest,
    load_checkpoint,
    read_torch_file,
    save_checkpoint,
    save_torch_file,
    weights_digest,
)
from swiftdiff.data import MotionData
from swiftdiff.diffusion import NUM_TRAIN_STEPS
from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import content_digest, read_json, written_whole
from swiftdiff.prediction import Predictor, best_of_k_ade, last_pose_metrics, outputs_on_pairs
from swiftdiff.presets import Preset, TrainSettings
from swiftdiff.training.stages import distill_one_step, train_teacher

BUNDLED_TEACHERS = Path(__file__).parent / "assets" / "teachers"
MANIFEST = "manifest.json"
ONE_STEP = "one_step.pt"
VALIDATION = "validation.pt"

# What stage 0 (teacher training: its loss, model, data sampling, DCT) and the one-step teacher
# (stage 1's loss, the samplers, the validation set) compute; bump on any change of their outputs.
STAGE0_ALGORITHM = 1
ONE_STEP_ALGORITHM = 2  # 2: a one-step model's output is x0_hat, no longer a DDIM update to t = 0


class TeacherCacheError(SwiftDiffError):
    """A cached teacher that is missing, incomplete, or does not match the data in hand."""


def content_key(*parts: object) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class ValidationSet:
    x_obs: torch.Tensor  # (M, t_his, D)
    eps: torch.Tensor  # (M, L, D)
    inpaint_noise: torch.Tensor  # (1, M, L, D), the one-step models' single inpainting
    teacher_outputs: torch.Tensor  # (M, L, D), F_t
    windows: torch.Tensor  # (V, N, D), the validation windows Acc is measured on
    acc_samples: int  # K of the best-of-K ADE
    acc_seed: int


class CachedTeacher:
    """A complete teacher folder, read lazily."""

    def __init__(self, folder: Path) -> None:
        manifest_path = folder / MANIFEST
        if not manifest_path.exists():
            raise TeacherCacheError(f"no cached teacher at {folder} (build one with `swiftdiff-study teacher build`)")
        self.manifest = read_manifest(manifest_path)
        self.folder = folder
        self.key = self.manifest["key"]
        self._checkpoint: Checkpoint | None = None
        self._validation: ValidationSet | None = None
        self._predictors: dict[torch.device, Predictor] = {}

    @property
    def dataset(self) -> str:
        return self.manifest["dataset"]

    @property
    def acc_teacher(self) -> float:
        """Acc_t of eq. 12."""
        return float(self.manifest["acc_teacher"])

    @property
    def checkpoint(self) -> Checkpoint:
        if self._checkpoint is None:
            self._checkpoint = load_checkpoint(self.folder / ONE_STEP)
        return self._checkpoint

    @property
    def validation(self) -> ValidationSet:
        if self._validation is None:
            path = self.folder / VALIDATION
            saved = read_torch_file(path, "validation set")
            if not isinstance(saved, dict):
                raise TeacherCacheError(f"{path}: not a validation set")
            check_digest(path, saved, "validation set")
            try:
                self._validation = ValidationSet(**{key: value for key, value in saved.items() if key != "digest"})
            except TypeError as error:
                raise TeacherCacheError(f"{path}: malformed validation set ({error})") from None
        return self._validation

    def predictor(self, device: torch.device) -> Predictor:
        """The frozen one-step model on `device`, built once: trials, pruning reports and timing share it."""
        if device not in self._predictors:
            self._predictors[device] = Predictor.from_checkpoint(self.checkpoint, device)
        return self._predictors[device]

    def multi_step_checkpoint(self) -> Checkpoint | None:
        """The S-step teacher stage 1 started from, where it can still be found (the bundled or
        trained stage-0 checkpoint, or the file it was built with), else None."""
        kind, _, where = self.manifest["teacher"]["source"].partition(":")
        path = {
            "bundled": BUNDLED_TEACHERS / f"{where}.pt",
            "trained": self.folder.parent / "trained" / where / "teacher.pt",
            "checkpoint": Path(where),
        }.get(kind)  # fmt: skip
        return load_checkpoint(path) if path is not None and path.is_file() else None

    def check_data(self, data: MotionData) -> None:
        if data.fingerprint != self.manifest["data_fingerprint"]:
            raise TeacherCacheError(
                f"cached teacher {self.key} was built on other data (fingerprint "
                f"{self.manifest['data_fingerprint'][:16]}, the data given has {data.fingerprint[:16]}); "
                "rebuild it with `swiftdiff-study teacher build`"
            )


MANIFEST_FIELDS = {"key": str, "created": str, "preset": str, "dataset": str, "data_fingerprint": str,
                   "teacher": dict, "stage1": dict, "validation": dict, "acc_teacher": (int, float)}  # fmt: skip


def read_manifest(path: Path) -> dict:
    """A cached teacher's manifest, refused in one line when damaged: unreadable, a field missing or
    of the wrong type, or content that no longer matches the digest it was written with."""
    manifest = read_json(path, "teacher manifest", TeacherCacheError)
    advice = f"remove {path.parent} and build it again"
    if not isinstance(manifest, dict):
        raise TeacherCacheError(f"{path}: not a teacher manifest ({advice})")
    wrong = [name for name, kind in MANIFEST_FIELDS.items() if not isinstance(manifest.get(name), kind)]
    if wrong:
        raise TeacherCacheError(f"{path}: damaged: {', '.join(wrong)} missing or malformed ({advice})")
    recorded = manifest.get("digest")
    if recorded is not None and recorded != content_digest({k: v for k, v in manifest.items() if k != "digest"}):
        raise TeacherCacheError(f"{path}: damaged: its content does not match its digest ({advice})")
    return manifest


def teacher_folder(home: Path) -> Path:
    return home / "teachers"


def list_teachers(home: Path) -> list[CachedTeacher]:
    root = teacher_folder(home)
    if not root.is_dir():
        return []
    entries = [folder for folder in sorted(root.iterdir()) if not folder.name.startswith(".")]  # not builds
    return [CachedTeacher(folder) for folder in entries if (folder / MANIFEST).exists()]


def open_teacher(home: Path, key: str) -> CachedTeacher:
    matches = [teacher for teacher in list_teachers(home) if teacher.key.startswith(key)]
    if len(matches) != 1:
        known = ", ".join(t.key for t in list_teachers(home)) or "none"
        what = "no" if not matches else "more than one"
        raise TeacherCacheError(f"{what} cached teacher matches '{key}' in {teacher_folder(home)} (cached: {known})")
    return matches[0]


def find_teacher(
    home: Path, preset: Preset, data: MotionData, *, seed: int = 0, teacher_checkpoint: Path | None = None
) -> CachedTeacher:
    """The newest cached teacher that `build_teacher` with these arguments would have made, without
    building: same algorithm, data, preset, stage-1 and validation settings, seed, and teacher (the
    given checkpoint's weights, or stage 0's result). An error names what the closest one differs in."""
    wanted = {
        "algorithm": ONE_STEP_ALGORITHM,
        "preset": preset.name,
        "stage-1 settings": preset.stage1.recorded(),
        "validation pairs": preset.validation_pairs,
        "validation acc_samples": preset.acc_samples,
        "seed": seed,
        "teacher": f"stage 0 {stage0_key(preset, data, settings=preset.teacher_training, seed=seed)}",
    }
    if teacher_checkpoint is not None:
        wanted["teacher"] = weights_digest(load_checkpoint(teacher_checkpoint).state_dict)

    def cached(manifest: dict) -> dict:
        stage1 = {name: value for name, value in manifest["stage1"].items() if name not in ("seed", "final_loss")}
        kind, _, key = manifest["teacher"]["source"].partition(":")
        return {
            "algorithm": manifest.get("algorithm", {}).get("one_step", 1),
            "preset": manifest["preset"],
            "stage-1 settings": stage1,
            "validation pairs": manifest["validation"]["pairs"],
            "validation acc_samples": manifest["validation"]["acc_samples"],
            "seed": manifest["validation"]["seed"],
            "teacher": manifest["teacher"]["digest"] if kind == "checkpoint" else f"stage 0 {key}",
        }

    differences = []
    for teacher in list_teachers(home):
        if teacher.manifest["data_fingerprint"] != data.fingerprint:
            continue
        have = cached(teacher.manifest)
        differing = [name for name in wanted if have[name] != wanted[name]]
        differences.append((len(differing), teacher.manifest["created"], teacher, differing, have))
    exact = [entry for entry in differences if entry[0] == 0]
    if exact:
        return max(exact, key=lambda entry: entry[1])[2]
    if not differences:
        raise TeacherCacheError(f"no cached teacher for this data in {teacher_folder(home)}")
    _, _, closest, differing, have = min(differences, key=lambda entry: (entry[0], entry[1]))
    detail = "; ".join(f"{name} {have[name]} (wanted {wanted[name]})" for name in differing)
    raise TeacherCacheError(f"no cached teacher matches: the closest for this data, {closest.key}, differs in {detail}")


def check_teacher_checkpoint(teacher: Checkpoint, data: MotionData, source: str) -> None:
    if teacher.role != "teacher" or teacher.kind != "transfusion":
        what = f"a {teacher.role} {teacher.kind} checkpoint"
        raise CheckpointError(f"{source}: {what}, not an S-step TransFusion teacher")
    if teacher.dataset != data.config.name or teacher.model_config.input_feats != data.config.input_feats:
        raise CheckpointError(f"{source}: a teacher for {teacher.dataset}, but the data is {data.config.name}")


def stage0_key(preset: Preset, data: MotionData, *, settings: TrainSettings, seed: int) -> str:
    """Names the S-step teacher stage 0 trains from these inputs with today's algorithm."""
    return content_key("stage0", STAGE0_ALGORITHM, data.fingerprint, preset.teacher, preset.teacher_steps,
                       settings.recorded(), preset.cond_drop, preset.ema_decay, seed)  # fmt: skip


def one_step_key(data: MotionData, teacher: Checkpoint, stage1: TrainSettings, validation_config: dict) -> str:
    """Names the cached one-step teacher stage 1 makes from these inputs with today's algorithm. An S
    that does not divide T is marked: its teacher now runs the reference's first S timesteps (it ran
    them all before), so entries built then are other teachers; every other key is as it was."""
    parts = [ONE_STEP_ALGORITHM, data.fingerprint, weights_digest(teacher.state_dict),
             teacher.teacher_steps, stage1.recorded(), validation_config]  # fmt: skip
    if NUM_TRAIN_STEPS % teacher.teacher_steps:
        parts.append("the reference's first S timesteps")
    return content_key(*parts)


def stage0_teacher(
    preset: Preset, data: MotionData, home: Path, *, device: torch.device, seed: int,
    settings: TrainSettings, progress: bool,
) -> tuple[Checkpoint, str]:  # fmt: skip
    """The S-step teacher trained from scratch, cached like the one-step one (and resumable), or
    the bundled one when the inputs are exactly those it was made from."""
    key = stage0_key(preset, data, settings=settings, seed=seed)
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


def _validation_set(
    one_step: Predictor, data: MotionData, *, pairs: int, acc_samples: int, seed: int
) -> tuple[ValidationSet, float]:
    windows = torch.from_numpy(data.windows("val"))
    generator = torch.Generator().manual_seed(seed)
    x_obs = windows[torch.arange(pairs) % len(windows), : data.config.t_his]
    eps = torch.randn(one_step.coefficient_shape(pairs), generator=generator)
    noise = one_step.sampler.draw_inpaint_noise(eps.shape, generator, torch.device("cpu"))
    acc = best_of_k_ade(one_step, windows.numpy(), samples=acc_samples, seed=seed + 1)
    validation = ValidationSet(
        x_obs=x_obs, eps=eps, inpaint_noise=noise, teacher_outputs=outputs_on_pairs(one_step, x_obs, eps, noise),
        windows=windows, acc_samples=acc_samples, acc_seed=seed + 1,
    )  # fmt: skip
    return validation, acc


CLEARLY_BETTER = 0.10  # Acc_t at least 10 % below holding the last pose, or validation cannot rank


@dataclass(frozen=True)
class ValidationCheck:
    """Whether a validation split can tell a model from standing still: the one-step teacher's
    Acc_t (best-of-K ADE, eq. 12) beside the ADE of holding the last pose on the same windows."""

    acc_teacher: float
    last_pose: float

    @property
    def gain(self) -> float:
        return 1.0 - self.acc_teacher / self.last_pose

    @property
    def can_rank(self) -> bool:
        return self.gain >= CLEARLY_BETTER

    def describe(self) -> str:
        return (f"Acc_t {self.acc_teacher:.4f} m against {self.last_pose:.4f} m for holding the last pose on the "
                f"validation windows (the teacher {100 * self.gain:.0f} % better)")  # fmt: skip

    def advice(self, data: MotionData) -> str:
        remedy = ("hold out other or more subjects" if data.validation.startswith("whole subjects")
                  else "hold out whole subjects")  # fmt: skip
        return (f"the validation split ({data.validation}) cannot rank students: {self.describe()}, less than "
                f"{CLEARLY_BETTER:.0%}; {remedy} (--val-subjects, or validation.subjects in a spec) "
                "or a larger --val-fraction")  # fmt: skip


def check_validation(teacher: "CachedTeacher", data: MotionData) -> ValidationCheck:
    still = last_pose_metrics(data, "val")["ADE-B"]
    return ValidationCheck(acc_teacher=teacher.acc_teacher, last_pose=float(still))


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
    key = one_step_key(data, teacher, stage1, validation_config)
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
    validation, acc = _validation_set(
        Predictor.from_checkpoint(one_step, device), data,
        pairs=preset.validation_pairs, acc_samples=preset.acc_samples, seed=seed,
    )  # fmt: skip
    save_torch_file(work / VALIDATION, asdict(validation))
    manifest = {
        "key": key,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "swiftdiff": __version__,
        "algorithm": {"stage0": STAGE0_ALGORITHM, "one_step": ONE_STEP_ALGORITHM},
        "preset": preset.name,
        "dataset": data.config.name,
        "data_fingerprint": data.fingerprint,
        "data_sources": [str(path) for path in data.sources],
        "teacher": {"source": source, "digest": digest, "steps": teacher.teacher_steps, **asdict(teacher.model_config)},
        "stage1": {**stage1.recorded(), "seed": seed, "final_loss": one_step.meta.get("final_loss")},
        "validation": {**validation_config, "windows": len(validation.windows)},
        "acc_teacher": acc,
        "last_pose_val": float(last_pose_metrics(data, "val")["ADE-B"]),
        "build_seconds": round(time.time() - started, 1),
    }
    manifest["digest"] = content_digest(manifest)
    with written_whole(work / MANIFEST) as partial:
        partial.write_text(json.dumps(manifest, indent=2))

"""A cached one-step teacher as it lies in the home: its manifest (read and written here only), its
one-step checkpoint and validation set, read lazily; finding one by key or by its inputs; and
whether its validation split can rank students."""

import json
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import torch

from swiftdiff.checkpoint import Checkpoint, check_digest, load_checkpoint, read_torch_file, weights_digest
from swiftdiff.data import MotionData
from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import content_digest, read_json, written_whole
from swiftdiff.host_gate import OPEN, Gate
from swiftdiff.prediction import Predictor, last_pose_metrics
from swiftdiff.presets import Preset
from swiftdiff.teachers import keys
from swiftdiff.teachers.validation import ValidationSet, study_validation

BUNDLED_TEACHERS = Path(__file__).parents[1] / "assets" / "teachers"
MANIFEST = "manifest.json"
ONE_STEP = "one_step.pt"
VALIDATION = "validation.pt"


class TeacherCacheError(SwiftDiffError):
    """A cached teacher that is missing, incomplete, or does not match the data in hand."""


@dataclass(frozen=True)
class Manifest:
    """What went into a cached teacher and what it scored. The fields after `acc_teacher` are
    absent from entries older than them (the bundled ones included) and written only when set, so
    the digest of every earlier manifest still holds."""

    key: str
    created: str
    preset: str
    dataset: str
    data_fingerprint: str
    teacher: dict  # source ("bundled:KEY", "trained:KEY", "checkpoint:PATH"), weights digest, steps, model
    stage1: dict  # the stage-1 settings, their seed and final loss
    validation: dict  # pairs, acc_samples, seed, windows
    acc_teacher: float  # Acc_t of eq. 12 on the validation windows
    swiftdiff: str | None = None  # the version that built it
    algorithm: dict | None = None  # {"stage0": N, "one_step": N}: keys.py's versions
    data_sources: list | None = None
    last_pose_val: float | None = None  # ADE of holding the last pose on the same windows
    build_seconds: float | None = None
    revalidated: str | None = None  # the entry whose weights this one re-scored on another split
    digest: str | None = None  # of every other field, checked on reading

    @classmethod
    def read(cls, path: Path) -> "Manifest":
        """Refused in one line when damaged: unreadable, a field missing or of the wrong type, or
        content that no longer matches the digest it was written with."""
        raw = read_json(path, "teacher manifest", TeacherCacheError)
        advice = f"remove {path.parent} and build it again"
        if not isinstance(raw, dict):
            raise TeacherCacheError(f"{path}: not a teacher manifest ({advice})")
        wrong = [field.name for field in fields(cls) if not _has_type(raw.get(field.name, field.default), field.type)]
        if wrong:
            raise TeacherCacheError(f"{path}: damaged: {', '.join(wrong)} missing or malformed ({advice})")
        recorded = raw.get("digest")
        if recorded is not None and recorded != content_digest({k: v for k, v in raw.items() if k != "digest"}):
            raise TeacherCacheError(f"{path}: damaged: its content does not match its digest ({advice})")
        return cls(**{field.name: raw[field.name] for field in fields(cls) if field.name in raw})

    def as_dict(self) -> dict:
        return {name: value for name, value in asdict(self).items() if value is not None}

    def write(self, folder: Path) -> "Manifest":
        """Written whole, with the digest of its content; returns the manifest as written."""
        content = {name: value for name, value in self.as_dict().items() if name != "digest"}
        written = replace(self, digest=content_digest(content))
        with written_whole(folder / MANIFEST) as partial:
            partial.write_text(json.dumps(written.as_dict(), indent=2))
        return written


_JSON_TYPES = {str: str, float: (int, float), dict: dict, list: list}


def _has_type(value: object, annotation: object) -> bool:
    optional = isinstance(annotation, type(str | None))
    if value is None:
        return optional
    kind = annotation.__args__[0] if optional else annotation
    return isinstance(value, _JSON_TYPES[kind]) and not isinstance(value, bool)


class CachedTeacher:
    """A complete teacher folder, read lazily."""

    def __init__(self, folder: Path) -> None:
        manifest_path = folder / MANIFEST
        if not manifest_path.exists():
            raise TeacherCacheError(f"no cached teacher at {folder} (build one with `swiftdiff-study teacher build`)")
        self.manifest = Manifest.read(manifest_path)
        self.folder = folder
        self.key = self.manifest.key
        self._checkpoint: Checkpoint | None = None
        self._validation: ValidationSet | None = None
        self._predictors: dict[torch.device, Predictor] = {}

    @property
    def dataset(self) -> str:
        return self.manifest.dataset

    @property
    def acc_teacher(self) -> float:
        """Acc_t of eq. 12."""
        return float(self.manifest.acc_teacher)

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

    def study_validation(
        self, device: torch.device, *, pairs: int | None = None, acc_samples: int | None = None, gate: Gate = OPEN
    ) -> ValidationSet:
        """The validation set students are scored on (swiftdiff/teachers/validation.py): M pairs
        spread over every validation window, Acc_t with K samples; M and K the given ones, else those
        the entry was built with. Made once per (M, K) and kept in the entry."""
        built = self.manifest.validation
        return study_validation(
            self.folder, self.predictor(device), self.validation.windows, pairs=pairs or built["pairs"],
            acc_samples=acc_samples or built["acc_samples"], seed=built["seed"], gate=gate,
            keep=not self.folder.is_relative_to(BUNDLED_TEACHERS),  # the package's own files stay as shipped
        )  # fmt: skip

    def predictor(self, device: torch.device) -> Predictor:
        """The frozen one-step model on `device`, built once: trials, pruning reports and timing share it."""
        if device not in self._predictors:
            self._predictors[device] = Predictor.from_checkpoint(self.checkpoint, device)
        return self._predictors[device]

    def multi_step_checkpoint(self) -> Checkpoint | None:
        """The S-step teacher stage 1 started from, where it can still be found (the bundled or
        trained stage-0 checkpoint, or the file it was built with), else None."""
        kind, _, where = self.manifest.teacher["source"].partition(":")
        path = {
            "bundled": BUNDLED_TEACHERS / f"{where}.pt",
            "trained": self.folder.parent / "trained" / where / "teacher.pt",
            "checkpoint": Path(where),
        }.get(kind)  # fmt: skip
        return load_checkpoint(path) if path is not None and path.is_file() else None

    def check_data(self, data: MotionData) -> None:
        if data.fingerprint != self.manifest.data_fingerprint:
            raise TeacherCacheError(
                f"cached teacher {self.key} was built on other data (fingerprint "
                f"{self.manifest.data_fingerprint[:16]}, the data given has {data.fingerprint[:16]}); "
                "rebuild it with `swiftdiff-study teacher build`"
            )


def teacher_folder(home: Path) -> Path:
    return home / "teachers"


def list_teachers(home: Path) -> list[CachedTeacher]:
    root = teacher_folder(home)
    if not root.is_dir():
        return []
    entries = [folder for folder in sorted(root.iterdir()) if not folder.name.startswith(".")]  # not builds
    return [CachedTeacher(folder) for folder in entries if (folder / MANIFEST).exists()]


def bundled_teachers() -> list[CachedTeacher]:
    """The one-step teachers the package ships (`teacher build` and `create` copy one into the
    home when its inputs are exactly those it was built from)."""
    return [CachedTeacher(folder) for folder in sorted(BUNDLED_TEACHERS.iterdir()) if (folder / MANIFEST).is_file()]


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
        "algorithm": keys.ONE_STEP_ALGORITHM,
        "preset": preset.name,
        "stage-1 settings": preset.stage1.recorded(),
        "validation pairs": preset.validation_pairs,
        "validation acc_samples": preset.acc_samples,
        "seed": seed,
        "teacher": f"stage 0 {keys.stage0_key(preset, data, settings=preset.teacher_training, seed=seed)}",
    }
    if teacher_checkpoint is not None:
        wanted["teacher"] = weights_digest(load_checkpoint(teacher_checkpoint).state_dict)

    def cached(manifest: Manifest) -> dict:
        stage1 = {name: value for name, value in manifest.stage1.items() if name not in ("seed", "final_loss")}
        kind, _, key = manifest.teacher["source"].partition(":")
        return {
            "algorithm": (manifest.algorithm or {}).get("one_step", 1),
            "preset": manifest.preset,
            "stage-1 settings": stage1,
            "validation pairs": manifest.validation["pairs"],
            "validation acc_samples": manifest.validation["acc_samples"],
            "seed": manifest.validation["seed"],
            "teacher": manifest.teacher["digest"] if kind == "checkpoint" else f"stage 0 {key}",
        }

    differences = []
    for teacher in list_teachers(home):
        if teacher.manifest.data_fingerprint != data.fingerprint:
            continue
        have = cached(teacher.manifest)
        differing = [name for name in wanted if have[name] != wanted[name]]
        differences.append((len(differing), teacher.manifest.created, teacher, differing, have))
    exact = [entry for entry in differences if entry[0] == 0]
    if exact:
        return max(exact, key=lambda entry: entry[1])[2]
    if not differences:
        raise TeacherCacheError(f"no cached teacher for this data in {teacher_folder(home)}")
    _, _, closest, differing, have = min(differences, key=lambda entry: (entry[0], entry[1]))
    detail = "; ".join(f"{name} {have[name]} (wanted {wanted[name]})" for name in differing)
    raise TeacherCacheError(f"no cached teacher matches: the closest for this data, {closest.key}, differs in {detail}")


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


def check_validation(teacher: CachedTeacher, data: MotionData) -> ValidationCheck:
    still = last_pose_metrics(data, "val")["ADE-B"]
    return ValidationCheck(acc_teacher=teacher.acc_teacher, last_pose=float(still))

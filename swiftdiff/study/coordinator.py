"""Creating and opening studies. A study records its spec, case, sampler settings and teacher key
as a user attribute, so a worker needs nothing but the study's name and the storage URL.

Opening a study needs no model: the teacher cache (and torch under it) is imported by the functions
that build or open a teacher, so that `status` and `best` start fast."""

import os
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import optuna
from optuna.trial import FrozenTrial, TrialState

from swiftdiff import __version__
from swiftdiff.data import DEFAULT_VAL_FRACTION, MotionData, preset_data
from swiftdiff.data.motion import SPEC_REMEDY
from swiftdiff.errors import SwiftDiffError
from swiftdiff.locations import ARTIFACTS_ENV
from swiftdiff.presets import get_preset
from swiftdiff.study.artifacts import (
    ArtifactStore,
    ArtifactStoreError,
    S3ArtifactStore,
    artifacts_url,
    fetch_teacher,
    open_artifact_store,
    publish_teacher,
    study_artifacts,
)
from swiftdiff.study.spec import StudySpec, preset_label, spec_from_dict
from swiftdiff.study.storage import StorageSession

if TYPE_CHECKING:
    import torch

    from swiftdiff.teachers.entry import CachedTeacher

RECORD = "swiftdiff"  # the study user attribute holding everything a worker needs


class StudyError(SwiftDiffError):
    """A study that does not exist, already exists, or was not made by swiftdiff."""


def trial_seed(seed: int, number: int) -> int:
    """A seed of its own for each (study seed, trial number): independent streams, so seed 1 is
    not seed 0 shifted by one trial."""
    return int(np.random.SeedSequence([seed, number]).generate_state(1)[0])


class TrialSeededSampler(optuna.samplers.BaseSampler):
    """A sampler made afresh for each trial, seeded by the spec's seed and the trial's number.

    Every worker process loads the study with the same spec, so samplers seeded once per process
    would draw the same random start in every worker: with 5 workers the first 5 trials would
    share their parameters. Seeding by trial number gives each trial its own draw, and the same
    one again when a study is rerun.
    """

    def __init__(self, make: Callable[[int], optuna.samplers.BaseSampler], seed: int) -> None:
        self._make, self._seed = make, seed
        self._sampler = make(seed)

    def before_trial(self, study: optuna.Study, trial: FrozenTrial) -> None:
        self._sampler = self._make(trial_seed(self._seed, trial.number))
        self._sampler.before_trial(study, trial)

    def infer_relative_search_space(self, study: optuna.Study, trial: FrozenTrial) -> dict:
        return self._sampler.infer_relative_search_space(study, trial)

    def sample_relative(self, study: optuna.Study, trial: FrozenTrial, search_space: dict) -> dict:
        return self._sampler.sample_relative(study, trial, search_space)

    def sample_independent(self, study: optuna.Study, trial: FrozenTrial, name: str, distribution) -> object:
        return self._sampler.sample_independent(study, trial, name, distribution)

    def after_trial(self, study: optuna.Study, trial: FrozenTrial, state: TrialState, values) -> None:
        self._sampler.after_trial(study, trial, state, values)

    def reseed_rng(self) -> None:
        self._sampler.reseed_rng()


def latency_constraint(budget_ms: float) -> Callable[[FrozenTrial], tuple[float]]:
    """The realtime case's constraint (<= 0: met): the trial's measured latency minus the budget.
    Every trial that completes has it: it is measured before training."""

    def constraint(trial: FrozenTrial) -> tuple[float]:
        return (float(trial.user_attrs["latency_ms"]) - budget_ms,)

    return constraint


def make_sampler(spec: StudySpec) -> optuna.samplers.BaseSampler:
    """Optuna's GPSampler (ARD Matern 5/2; log-EI, or for two objectives log-EHVI, each in its
    q-batch form over the running trials; for the realtime case log-EI plus the log probability
    of meeting the deadline), or for comparison TPE or random search with the same number of
    startup trials; seeded per trial.

    The constraint goes in as `constraints_func`, which Optuna 5 deprecates for
    `Trial.set_constraint`: the list it writes is what optuna-dashboard 0.21 shows, and the new
    per-key form it does not."""
    sampler = spec.sampler
    startup = sampler.n_startup_trials
    constraints = latency_constraint(spec.realtime.budget_ms) if spec.case == "realtime" else None
    if sampler.type == "TPESampler":
        return TrialSeededSampler(
            lambda seed: _constrained(
                optuna.samplers.TPESampler, constraints, seed=seed, n_startup_trials=startup, constant_liar=True
            ),
            sampler.seed,
        )
    if sampler.type == "RandomSampler":
        return TrialSeededSampler(lambda seed: optuna.samplers.RandomSampler(seed=seed), sampler.seed)
    return TrialSeededSampler(
        lambda seed: _constrained(
            optuna.samplers.GPSampler, constraints, seed=seed, n_startup_trials=startup,
            deterministic_objective=sampler.deterministic_objective,
        ),
        sampler.seed,
    )


def _constrained(sampler: type, constraints: Callable | None, **settings: object) -> optuna.samplers.BaseSampler:
    if constraints is None:
        return sampler(**settings)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # constraints_func's deprecation (see make_sampler)
        return sampler(constraints_func=constraints, **settings)


def make_pruner(spec: StudySpec) -> optuna.pruners.BasePruner:
    if spec.pruner is None:
        return optuna.pruners.NopPruner()
    settings = dict(spec.pruner)
    name = settings.pop("type")
    pruner_class = getattr(optuna.pruners, name, None)
    if not isinstance(pruner_class, type) or not issubclass(pruner_class, optuna.pruners.BasePruner):
        raise StudyError(f"pruner: '{name}' is not an optuna.pruners class")
    try:
        return pruner_class(**settings)
    except TypeError as error:
        raise StudyError(f"pruner: {name}: {error}") from None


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
    if spec.validation.fraction != DEFAULT_VAL_FRACTION:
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


def create_study(
    spec: StudySpec,
    *,
    case: str,
    session: StorageSession,
    name: str,
    resume: bool,
    home: Path,
    device: "torch.device",
    build: bool = True,
    progress: bool = True,
    on_data: Callable[[MotionData], None] | None = None,
    weak_validation: bool = False,
    artifacts: str | None = None,
) -> tuple[optuna.Study, bool]:
    """Create the study (or reopen it with resume=True). Everything that can fail is checked before
    the storage is written to, the data's windows first; `on_data` sees the data once it is loaded
    (the CLI prints its notices). A validation split on which the teacher is not clearly better than
    holding the last pose is refused unless `weak_validation` (or the preset is a smoke test, which
    learns nothing anyway). `artifacts` (a store URL, or $SWIFTDIFF_ARTIFACTS) is checked and
    recorded for every host's workers and readers. Returns the study and whether it already existed."""
    from swiftdiff.teachers.entry import check_validation

    spec = spec.with_case(case)
    if name in session.study_names():
        if not resume:
            raise StudyError(f"study '{name}' already exists in {session.masked}; add --resume to reopen it")
        return open_study(name, session).study, True
    artifacts = artifacts or os.environ.get(ARTIFACTS_ENV)
    store = open_artifact_store(artifacts) if artifacts else None
    if store is not None:
        store.check()
    data = spec_data(spec, home)
    if on_data is not None:
        on_data(data)
    data.check_trainable(SPEC_REMEDY)
    teacher = ensure_teacher(spec, data, home, device=device, build=build, progress=progress)
    check = check_validation(teacher, data)
    if not check.can_rank and not weak_validation and not get_preset(spec.preset).smoke_test:
        raise StudyError(f"{check.advice(data)}; or pass --weak-validation to search on it anyway")
    if store is not None:
        publish_teacher(teacher.folder, teacher.key, store)  # hosts without the entry fetch it from there
    with session.failures("create a study in"):  # the first write: everything that can fail has been checked
        study = optuna.create_study(
            storage=session.storage, study_name=name, directions=["minimize"] * len(spec.objectives),
            sampler=make_sampler(spec), pruner=make_pruner(spec),
        )  # fmt: skip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.set_metric_names(list(spec.objectives))
    if spec.sampler.start_with_preset:
        with session.failures("enqueue a trial in"):
            study.enqueue_trial(
                spec.preset_params(), user_attrs={"proposed_by": preset_label(spec.preset), "preset_trial": True}
            )
    session.set_user_attr(study, RECORD, {
        "version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "case": case,
        "spec": spec.to_dict(),
        "sampler": {"name": spec.sampler.type, **asdict(spec.sampler)},
        "teacher_key": teacher.key,
        "data_fingerprint": data.fingerprint,
        "validation": {"split": data.validation, "acc_teacher": check.acc_teacher, "last_pose": check.last_pose},
        **({"artifacts": artifacts} if artifacts else {}),
    })  # fmt: skip
    return study, False


@dataclass(frozen=True)
class OpenStudy:
    """A loaded study with its record and the spec parsed from it, and the session it came through."""

    study: optuna.Study
    spec: StudySpec
    record: dict
    session: StorageSession


def open_study(name: str, session: StorageSession, *, heartbeat: bool = False) -> OpenStudy:
    """Load a study with the sampler and pruner its record describes, through `session`'s one
    storage; heartbeat=True turns on Optuna's RDB heartbeat and the retry of trials whose worker
    died, with the spec's settings (workers need it)."""
    names = session.study_names()
    if name not in names:
        known = ", ".join(names) or "none"
        raise StudyError(f"no study named '{name}' in {session.masked} (studies there: {known})")
    with session.failures("read"):
        record = session.storage.get_study_user_attrs(session.storage.get_study_id_from_name(name)).get(RECORD)
    if not isinstance(record, dict):
        raise StudyError(f"study '{name}' was not created by swiftdiff-study create")
    spec = spec_from_dict(record["spec"])
    if heartbeat:
        session.enable_heartbeat(**asdict(spec.heartbeat))
    with session.failures("load a study from"):
        study = optuna.load_study(
            study_name=name, storage=session.storage, sampler=make_sampler(spec), pruner=make_pruner(spec)
        )
    return OpenStudy(study=study, spec=spec, record=record, session=session)


def study_teacher(record: dict, home: Path, artifacts: str | None = None) -> "CachedTeacher":
    """The study's cached teacher from HOME/teachers, fetched there first from the study's object
    store where it is missing (once per host: the entry's lock makes a second fetch wait for the
    first, then find it)."""
    from swiftdiff.teachers.build import building
    from swiftdiff.teachers.entry import TeacherCacheError, open_teacher, teacher_folder

    key = record["teacher_key"]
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


def dashboard_artifacts(session: StorageSession, home: Path, given: str | None = None) -> ArtifactStore:
    """The one store the dashboard serves: --artifacts, else $SWIFTDIFF_ARTIFACTS, else the one
    the storage's studies record, else HOME/artifacts; studies recording different ones must be
    told apart with --artifacts."""
    recorded = set()
    for study in session.storage.get_all_studies():
        record = study.user_attrs.get(RECORD)
        if isinstance(record, dict) and record.get("artifacts"):
            recorded.add(record["artifacts"])
    if len(recorded) > 1 and not (given or os.environ.get(ARTIFACTS_ENV)):
        raise ArtifactStoreError(
            f"the studies of {session.masked} record {len(recorded)} artifact stores ({', '.join(sorted(recorded))}): "
            "choose one with --artifacts"
        )
    return open_artifact_store(artifacts_url(given, next(iter(recorded), None), home))

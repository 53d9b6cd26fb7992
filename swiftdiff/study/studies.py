"""Creating and opening studies. A study records its spec, case, sampler settings and teacher key
(its `StudyRecord`), so a worker needs nothing but the study's name and the storage URL."""

import os
import re
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import optuna

from swiftdiff import __version__
from swiftdiff.data import MotionData
from swiftdiff.data.motion import SPEC_REMEDY
from swiftdiff.errors import SwiftDiffError
from swiftdiff.locations import ARTIFACTS_ENV
from swiftdiff.presets import get_preset
from swiftdiff.records import RECORD, Origin, StudyRecord, question
from swiftdiff.study.artifacts import open_artifact_store, publish_teacher
from swiftdiff.study.inputs import ensure_teacher, spec_data
from swiftdiff.study.sampling import make_pruner, make_sampler
from swiftdiff.study.spec import StudySpec, preset_label, spec_from_dict
from swiftdiff.study.storage import StorageSession

if TYPE_CHECKING:
    import torch


STUDY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
NEIGHBOUR = "a smaller neighbour of the preset's student"  # the proposed_by of `start_with_neighbours`


class StudyError(SwiftDiffError):
    """A study that does not exist, already exists, or was not made by swiftdiff."""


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

    if not STUDY_NAME.fullmatch(name):
        raise StudyError(f"study name {name!r}: use letters, digits, '.', '_' and '-' (it names its log folder)")
    spec = spec.with_case(case)
    if name in session.study_names():
        if not resume:
            raise StudyError(f"study '{name}' already exists in {session.masked}; add --resume to reopen it")
        opened = open_study(name, session)
        stored, given = opened.spec.to_dict(), spec.to_dict()
        differing = sorted(field for field in stored.keys() | given.keys() if stored.get(field) != given.get(field))
        if differing:
            raise StudyError(f"study '{name}' exists with another spec (it differs in {', '.join(differing)}): "
                             "--resume reopens a study as it was created; give another --study name to search "
                             "with this spec")  # fmt: skip
        return opened.study, True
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
    with session.failures("enqueue a trial in"):
        if spec.sampler.start_with_preset:
            study.enqueue_trial(spec.preset_params(), user_attrs=question(Origin.PRESET, preset_label(spec.preset)))
        if spec.sampler.start_with_neighbours:
            for params in smaller_neighbours(spec):
                study.enqueue_trial(params, user_attrs=question(Origin.ENQUEUED, NEIGHBOUR))
    record = StudyRecord(
        version=__version__, created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), case=case,
        spec=spec.to_dict(), sampler={"name": spec.sampler.type, **asdict(spec.sampler)}, teacher_key=teacher.key,
        data_fingerprint=data.fingerprint,
        validation={"split": data.validation, "acc_teacher": check.acc_teacher, "last_pose": check.last_pose},
        artifacts=artifacts or None,
    )  # fmt: skip
    session.set_user_attr(study, RECORD, record.as_attribute())
    return study, False


@dataclass(frozen=True)
class OpenStudy:
    """A loaded study with its record and the spec parsed from it, and the session it came through."""

    study: optuna.Study
    spec: StudySpec
    record: StudyRecord
    session: StorageSession


def open_study(name: str, session: StorageSession, *, heartbeat: bool = False) -> OpenStudy:
    """Load a study with the sampler and pruner its record describes, through `session`'s one
    storage; heartbeat=True turns on Optuna's RDB heartbeat and the retry of trials whose worker
    died, with the spec's settings (workers need it)."""
    names = session.study_names()
    if name not in names:
        known = f"studies there: {', '.join(names)}" if names else session.nothing_there()
        raise StudyError(f"no study named '{name}' in {session.masked} ({known})")
    with session.failures("read"):
        record = StudyRecord.read(session.storage.get_study_user_attrs(session.storage.get_study_id_from_name(name)))
    if record is None:
        raise StudyError(f"study '{name}' was not created by swiftdiff-study create")
    spec = spec_from_dict(record.spec)
    if heartbeat:
        session.enable_heartbeat(**asdict(spec.heartbeat))
    with session.failures("load a study from"):
        study = optuna.load_study(
            study_name=name, storage=session.storage, sampler=make_sampler(spec), pruner=make_pruner(spec)
        )
    return OpenStudy(study=study, spec=spec, record=record, session=session)


def smaller_neighbours(spec: StudySpec) -> list[dict]:
    """The preset's student with one layer fewer, and half as wide (on the space's step), where the
    space holds them, at the preset's learning rate: the full-length headroom tables of both
    corpora favoured students smaller and faster than the preset's (benchmarks/RESULTS.md,
    "Headroom"), which random starts in a space of many architectures rarely draw."""
    preset, space = spec.preset_params(), spec.search_space
    fewer = {**preset, "num_layers": preset["num_layers"] - 1}
    step = space["latent_dim"].step or 1
    narrower = {**preset, "latent_dim": max(step, round(preset["latent_dim"] / 2 / step) * step)}
    sizes = ("num_layers", "latent_dim")
    inside = [params for params in (fewer, narrower) if all(space[n].low <= params[n] <= space[n].high for n in sizes)]
    return [params for params in inside if params != preset]  # a width at the space's step may round back

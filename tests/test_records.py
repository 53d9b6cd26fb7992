"""A study's and a trial's records: written and read through swiftdiff/records.py alone, each field
back as it went in, the trial's origin told apart without matching words, and older studies'
attributes still read."""

import ast
from dataclasses import fields
from pathlib import Path

import optuna
import pytest

from swiftdiff.records import (
    RANDOM_STARTUP,
    Latency,
    Origin,
    StudentTiming,
    StudyRecord,
    TrialRecord,
    TrialTerms,
    TrialWriter,
    carried_question,
    question,
    read_trial,
)

PACKAGE = Path(__file__).parents[1] / "swiftdiff"
# Where Optuna's user attributes are touched: the record module, the storage boundary it writes
# through, opening and creating a study (its StudyRecord) and the latency table (its LatencyEntry).
TOUCHING_ATTRIBUTES = {"records.py", "storage.py", "studies.py", "latency.py"}
# Field names that are also other things' names: a CLI command (worker), a checkpoint's or an
# evaluation row's own keys (params, inference_time, final_loss), a study's case and metric names
# (mse, ratio_err), a device argument.
SHARED_WORDS = {"worker", "device", "params", "inference_time", "final_loss", "mse", "ratio_err"}
TIMING = StudentTiming(
    inference_time=0.002, inference_time_mean=0.0021, teacher_inference_time=0.01, teacher_inference_time_mean=0.011,
    ratio_inf=-0.8, ratio_inf_mean=-0.809, timing_spread=0.05, timing_noisy=False, timing_ratios=(0.19, 0.2, 0.21),
)  # fmt: skip
TERMS = TrialTerms(
    mse=1.5, ratio_err=0.06, ade_b=0.56, teacher_ade_b=0.57, ratio_acc=-0.0175, **vars(TIMING), params=1234,
    epochs_run=80, final_loss=0.002,
)  # fmt: skip


class Session:
    """The storage session's one write, as TrialWriter uses it."""

    def set_user_attr(self, target, key, value):
        target.set_user_attr(key, value)


def trial_keys() -> set[str]:
    nested = {"terms", "latency"}
    return {f.name for kind in (TrialRecord, TrialTerms, Latency, StudentTiming) for f in fields(kind)} - nested


def test_no_module_but_the_record_module_spells_a_trial_key():
    distinctive = trial_keys() - SHARED_WORDS
    spelled = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "records.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in distinctive:
                spelled.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.value!r}")
            touches = isinstance(node, ast.Attribute) and "user_attr" in node.attr
            if touches and path.name not in TOUCHING_ATTRIBUTES:
                spelled.append(f"{path.relative_to(PACKAGE)}:{node.lineno} .{node.attr}")
    assert not spelled, spelled


def test_a_trial_reads_back_what_was_written_field_by_field():
    study = optuna.create_study()
    trial = study.ask()
    write = TrialWriter(Session(), trial)
    write(origin=Origin.SAMPLER, proposed_by="GPSampler", worker="host-a:41", device="cpu")
    write(latency=Latency(latency_ms=12.5, latency_p50_ms=11.0, latency_quantile=0.99, latency_runtime="torch"),
          latency_budget_ms=20.0, feasible=True)  # fmt: skip
    write(terms=TERMS, objective=(0.19,), artifact_id="abc", seconds={"training": 3.0})
    # flat in the storage, one key a term, as the dashboard lists them
    assert trial.user_attrs["ratio_inf"] == -0.8 and trial.user_attrs["timing_ratios"] == [0.19, 0.2, 0.21]
    assert trial.user_attrs["origin"] == "sampler" and trial.user_attrs["latency_ms"] == 12.5
    record = read_trial(study.tell(trial, 0.19))
    assert record.terms == TERMS and record.latency.latency_ms == 12.5 and record.feasible is True
    assert record.origin is Origin.SAMPLER and record.host == "host-a" and record.objective == (0.19,)
    assert record.trained and not record.is_preset
    assert record.shown()["latency_ms"] == 12.5 and record.shown()["ratio_inf"] == -0.8


def test_a_field_no_record_has_is_refused():
    trial = optuna.create_study().ask()
    with pytest.raises(TypeError, match="no field 'ratio'"):
        TrialWriter(Session(), trial)(ratio=1.0)
    assert trial.user_attrs == {}


def test_a_retry_carries_the_question_not_the_first_run():
    study = optuna.create_study()
    study.enqueue_trial({"x": 1.0}, user_attrs=question(Origin.PRESET, "the tiny preset's own"))
    trial = study.ask()
    TrialWriter(Session(), trial)(terms=TERMS, artifact_id="first-run")
    carried = carried_question(trial)
    assert carried == {"origin": "preset", "proposed_by": "the tiny preset's own"}
    again = question(Origin.PRESET, "the tiny preset's own", retry_of=trial.number)
    assert read_trial(_asked(again)).retry_of == trial.number


def _asked(attributes: dict) -> optuna.trial.FrozenTrial:
    study = optuna.create_study()
    study.enqueue_trial({}, user_attrs=attributes)
    return study.tell(study.ask(), 1.0)


@pytest.mark.parametrize(
    ("attributes", "origin"),
    [
        ({"proposed_by": "the tiny preset's own", "preset_trial": True}, Origin.PRESET),
        ({"proposed_by": RANDOM_STARTUP}, Origin.RANDOM_START),
        ({"proposed_by": "GPSampler"}, Origin.SAMPLER),
        ({"proposed_by": "the confirmation of a leading architecture"}, Origin.ENQUEUED),
    ],
    ids=["the preset's", "a random start", "the GP's", "another enqueued one"],
)
def test_studies_written_before_origins_were_recorded_still_tell_them(attributes, origin):
    assert read_trial(_asked(attributes)).origin is origin


def test_a_trial_without_every_term_has_none():
    """A trial that failed before scoring has some of the timing's keys, not the terms."""
    record = read_trial(_asked({"ratio_inf": -0.5, "diverged": "training diverged at epoch 3"}))
    assert record.terms is None and not record.trained and record.diverged.startswith("training diverged")


def test_a_study_record_reads_back_and_another_tools_study_has_none():
    record = StudyRecord(version="1", created="2026-12-22T00:00:00Z", case="balance", spec={"preset": "tiny"},
                         sampler={"name": "GPSampler"}, teacher_key="c227d6ac", data_fingerprint="f" * 16,
                         validation={"split": "whole subjects"})  # fmt: skip
    stored = record.as_attribute()
    assert "artifacts" not in stored  # no store recorded: each host's own HOME/artifacts
    assert StudyRecord.read({"swiftdiff": stored}) == record
    assert StudyRecord.read({"something": "else"}) is None
    older = {"case": "balance", "spec": {"preset": "tiny"}, "teacher_key": "c227d6ac"}  # before the later fields
    assert StudyRecord.read({"swiftdiff": older}).data_fingerprint == ""

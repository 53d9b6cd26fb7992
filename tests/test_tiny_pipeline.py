"""The tiny preset on the default synthetic dataset, end to end as the README's chain runs it: the
bundled teachers are cache hits, and a stage-2 run with the preset's settings gives a SwiftDiff
student whose ADE-B on the test windows is within 3 % of its one-step teacher's, as diverse within
20 %, and far better than holding the last observed pose."""


import pytest
import torch

from swiftdiff.data import load_dataset
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.distill import distill_student
from swiftdiff.prediction import evaluate, last_pose_metrics
from swiftdiff.presets import TINY
from swiftdiff.scoring import StudentScorer
from swiftdiff.teachers.build import build_teacher
from tests.conftest import finite_terms

pytestmark = pytest.mark.slow  # trains the tiny preset's student for minutes

CPU = torch.device("cpu")


def test_tiny_chain_on_the_default_dataset(tmp_path):
    write_synthetic(tmp_path / "data", "h36m", seed=0)  # the default dataset: the bundled teachers apply
    data = load_dataset("h36m", tmp_path / "data")
    teacher, hit = build_teacher(TINY, data, tmp_path / "home", device=CPU, progress=False)
    assert hit and teacher.manifest.teacher["source"].startswith("bundled:")
    student = distill_student(
        teacher, data, TINY.stage2, **TINY.student, device=CPU, progress=False,
        scorer=StudentScorer(teacher, CPU, timing_samples=10, timing_runs=3),
    )
    assert finite_terms(student.terms)
    assert student.terms.epochs_run == TINY.stage2.epochs
    # Acc_t of the study's spread validation set: the entry's K, seed and windows, computed again here
    assert student.terms.teacher_ade_b == pytest.approx(teacher.acc_teacher, rel=1e-5)

    metrics = {
        "one-step teacher": evaluate(teacher.predictor(CPU), data, samples=TINY.eval_samples, progress=False),
        "SwiftDiff": evaluate(student.predictor, data, samples=TINY.eval_samples, progress=False),
        "last pose": last_pose_metrics(data),
    }
    ade = {name: values["ADE-B"] for name, values in metrics.items()}
    measured = ", ".join(f"{name} {value:.4f}" for name, value in ade.items())
    # measured 2026-12-15: teacher 0.4235, SwiftDiff 0.4136 (0.977x), APD 5.36 against 5.59 m
    assert ade["SwiftDiff"] <= 1.03 * ade["one-step teacher"], f"ADE-B on the test windows: {measured}"
    apd = metrics["SwiftDiff"]["APD"] / metrics["one-step teacher"]["APD"]
    assert apd >= 0.8, f"APD of the student / the teacher's: {apd:.3f}"
    assert ade["SwiftDiff"] <= 0.90 * ade["last pose"], f"ADE-B on the test windows: {measured}"
    assert ade["one-step teacher"] <= 0.85 * ade["last pose"], f"ADE-B on the test windows: {measured}"

"""The tiny preset on the default synthetic dataset, end to end: the bundled teachers are cache hits,
the one-step teacher predicts better than holding the last observed pose, and a stage-2 run gives
a student with every term of eq. 10-13."""

import math

import torch

from swiftdiff.data import load_dataset
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.prediction import evaluate, last_pose_metrics
from swiftdiff.presets import TINY
from swiftdiff.teacher_cache import build_teacher
from swiftdiff.training.student import train_student

CPU = torch.device("cpu")


def test_tiny_chain_on_the_default_dataset(tmp_path):
    write_synthetic(tmp_path / "data", "h36m", seed=0)  # the default dataset: the bundled teachers apply
    data = load_dataset("h36m", tmp_path / "data")
    teacher, hit = build_teacher(TINY, data, tmp_path / "home", device=CPU, progress=False)
    assert hit and teacher.manifest["teacher"]["source"].startswith("bundled:")
    teacher_ade = evaluate(teacher.predictor(CPU), data, samples=TINY.eval_samples, progress=False)["ADE-B"]
    still_ade = last_pose_metrics(data)["ADE-B"]
    assert teacher_ade < 0.95 * still_ade, (
        f"ADE-B on the test windows: one-step {teacher_ade:.4f}, last pose {still_ade:.4f}"
    )
    short = TINY.stage2.with_overrides(epochs=4)
    student = train_student(
        teacher, data, short, **TINY.student, device=CPU, progress=False, timing_samples=10, timing_runs=3
    )
    assert all(math.isfinite(value) for value in student.terms.values())
    assert student.terms["epochs_run"] == 4 and student.terms["teacher_ade_b"] == teacher.acc_teacher

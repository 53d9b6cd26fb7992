"""The tiny preset on the default synthetic dataset, end to end: the distilled SwiftDiff matches its
one-step teacher and is far better than holding the last observed pose."""

import torch

from swiftdiff.data import load_dataset
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.prediction import evaluate, last_pose_metrics
from swiftdiff.presets import TINY
from swiftdiff.teacher_cache import build_teacher
from swiftdiff.training.student import train_student

CPU = torch.device("cpu")


def test_tiny_swiftdiff_matches_its_one_step_teacher(tmp_path):
    write_synthetic(tmp_path / "data", "h36m", seed=0)  # the default dataset: the bundled stage 0 applies
    data = load_dataset("h36m", tmp_path / "data")
    teacher, _ = build_teacher(TINY, data, tmp_path / "home", device=CPU, progress=False)
    assert teacher.manifest["teacher"]["source"].startswith("bundled:")
    student = train_student(
        teacher, data, TINY.stage2, **TINY.student, device=CPU, progress=False, timing_samples=10, timing_runs=3
    )
    teacher_ade = evaluate(teacher.predictor(CPU), data, samples=TINY.eval_samples, progress=False)["ADE-B"]
    student_ade = evaluate(student.predictor, data, samples=TINY.eval_samples, progress=False)["ADE-B"]
    still_ade = last_pose_metrics(data)["ADE-B"]
    numbers = (
        f"ADE-B on the test windows: SwiftDiff {student_ade:.4f}, "
        f"one-step teacher {teacher_ade:.4f}, last pose {still_ade:.4f}"
    )
    assert student_ade <= 1.10 * teacher_ade, numbers
    assert student_ade <= 0.8 * still_ade, numbers

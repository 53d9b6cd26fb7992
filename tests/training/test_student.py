import math
from dataclasses import replace

import pytest
import torch

from swiftdiff.teacher_cache import build_teacher
from swiftdiff.training.loop import DivergedError
from swiftdiff.training.student import train_student

CPU = torch.device("cpu")
TERMS = {"mse", "ratio_err", "ade_b", "teacher_ade_b", "ratio_acc", "inference_time", "teacher_inference_time",
         "ratio_inf", "params", "epochs_run", "final_loss"}  # fmt: skip


@pytest.fixture(scope="module")
def teacher(tmp_path_factory, micro_data, micro_preset):
    return build_teacher(micro_preset, micro_data, tmp_path_factory.mktemp("home"), device=CPU, progress=False)[0]


def test_stage2_returns_the_student_and_every_term(teacher, micro_data, micro_preset):
    result = train_student(
        teacher, micro_data, micro_preset.stage2, num_layers=2, latent_dim=16, device=CPU,
        progress=False, timing_samples=4, timing_runs=2,
    )  # fmt: skip
    assert set(result.terms) == TERMS and all(math.isfinite(v) for v in result.terms.values())
    assert result.terms["params"] == sum(p.numel() for p in result.predictor.model.parameters())
    assert result.checkpoint.role == "student" and result.checkpoint.meta["teacher_key"] == teacher.key
    assert result.terms["ratio_acc"] == pytest.approx(
        (result.terms["ade_b"] - teacher.acc_teacher) / teacher.acc_teacher
    )


def test_divergence_stops_the_run(teacher, micro_data, micro_preset):
    exploding = replace(micro_preset.stage2, lr=1e12, epochs=3, warmup_fraction=0.0)
    with pytest.raises(DivergedError, match="training diverged"):
        train_student(teacher, micro_data, exploding, num_layers=1, latent_dim=16, device=CPU, progress=False)

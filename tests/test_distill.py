import math
from contextlib import contextmanager
from dataclasses import replace

import optuna
import pytest
import torch

from swiftdiff.dct import dct_matrix
from swiftdiff.diffusion import DiffusionSampler
from swiftdiff.distill import StudentRun, distill_student, student_run
from swiftdiff.models.packed import packing_available
from swiftdiff.objectives import Weights, error_ratio
from swiftdiff.prediction import Predictor, evaluate, last_pose_metrics, outputs_on_pairs
from swiftdiff.presets import StudentShape, TimingSettings
from swiftdiff.records import Gap
from swiftdiff.scoring import LastPose, StudentScorer
from swiftdiff.teachers.build import build_teacher
from swiftdiff.training.loop import DivergedError
from tests.conftest import finite_terms

CPU = torch.device("cpu")
TERMS = {"mse", "ratio_err", "ade_b", "teacher_ade_b", "ratio_acc", "inference_time", "inference_time_mean",
         "teacher_inference_time", "teacher_inference_time_mean", "ratio_inf", "ratio_inf_mean", "timing_spread",
         "timing_noisy", "timing_ratios", "params", "epochs_run", "final_loss"}  # fmt: skip


@pytest.fixture(scope="module")
def teacher(tmp_path_factory, micro_data, micro_preset):
    return build_teacher(micro_preset, micro_data, tmp_path_factory.mktemp("home"), device=CPU, progress=False)[0]


def swiftdiff_params(feats: int, layers: int, dim: int, tokens: int = 21, coefficients: int = 20) -> int:
    """The SwiftDiff MLP of docs/method.md counted by hand: condition and input projections, per block
    two layer norms, the token MLP (21 -> 21 -> 21), the SE (21 -> 5 -> 21, no bias) and the
    channel MLP (D -> D -> D), then the output projection."""
    block = 2 * 2 * dim + 2 * (tokens * tokens + tokens) + 2 * tokens * 5 + 2 * (dim * dim + dim)
    return (coefficients * feats * dim + dim) + (feats * dim + dim) + layers * block + (dim * feats + feats)


def test_parameter_count_by_hand_matches_the_paper():
    assert round(swiftdiff_params(48, 12, 768) / 1e6, 2) == 15.04  # docs/method.md, the paper's Table I
    assert round(swiftdiff_params(48, 10, 768) / 1e6, 2) == 12.67


def test_stage2_returns_the_student_and_every_term(teacher, micro_data, micro_preset):
    result = distill_student(
        teacher, micro_data, student_run(micro_preset, num_layers=2, latent_dim=16), device=CPU, progress=False,
        scorer=StudentScorer(teacher, CPU, timing=TimingSettings(samples=4, runs=3)),
    )  # fmt: skip
    terms = result.terms
    assert set(terms.as_dict()) == TERMS and finite_terms(terms)
    assert terms.params == swiftdiff_params(48, 2, 16)
    assert set(result.seconds) == {"timing", "training", "scoring"} and min(result.seconds.values()) > 0
    assert result.checkpoint.role == "student" and result.checkpoint.meta["teacher_key"] == teacher.key

    # Acc of eq. 12 is ADE-B on the validation windows with the cached K and seed: measured here by
    # the evaluation path (one chunk: the same noise), for the student and the teacher.
    validation = teacher.validation
    assert len(validation.windows) <= 64

    def ade_b(predictor):
        return evaluate(predictor, micro_data, samples=validation.acc_samples, seed=validation.acc_seed, split="val",
                        progress=False)["ADE-B"]  # fmt: skip

    student_acc, teacher_acc = ade_b(result.predictor), ade_b(teacher.predictor(CPU))
    assert terms.ade_b == pytest.approx(student_acc, rel=1e-6)
    assert terms.teacher_ade_b == pytest.approx(teacher_acc, rel=1e-6)
    assert terms.ratio_acc == pytest.approx(student_acc / teacher_acc - 1, abs=1e-6)
    assert terms.inference_time_mean > 0 and terms.teacher_inference_time_mean > 0


class RecordingGate:
    """A gate that records which hold is open: every network evaluation must happen inside one."""

    def __init__(self) -> None:
        self.held: str | None = None
        self.log: list[str] = []

    @contextmanager
    def _hold(self, kind: str):
        outer = self.held
        assert outer in (None, kind), f"{kind} inside {outer}"
        self.held = kind
        if outer is None:
            self.log.append(kind)
        try:
            yield
        finally:
            self.held = outer

    def timing(self):
        return self._hold("timing")

    def computing(self):
        return self._hold("computing")


def test_every_evaluation_runs_inside_the_gate_and_timing_comes_first(teacher, micro_data, micro_preset, monkeypatch):
    gate, samples = RecordingGate(), []
    original = DiffusionSampler.sample

    def sample(self, denoiser, cond, eps, noise):
        assert gate.held is not None, "a network evaluation outside the host gate"
        samples.append(gate.held)
        return original(self, denoiser, cond, eps, noise)

    monkeypatch.setattr(DiffusionSampler, "sample", sample)
    scorer = StudentScorer(teacher, CPU, timing=TimingSettings(samples=4, runs=3), gate=gate)
    distill_student(teacher, micro_data, student_run(micro_preset, num_layers=1, latent_dim=16), device=CPU,
                    progress=False, scorer=scorer)  # fmt: skip
    # Teacher and student are timed in alternation in one exclusive hold (3 warm-up pairs and 3
    # timed pairs a round, up to three rounds while the pairs disagree), before the student trains;
    # everything after computes under shared holds.
    assert gate.log[0] == "timing" and "timing" not in gate.log[1:]
    timed = samples.index("computing")
    assert set(samples[:timed]) == {"timing"} and timed in (12, 18, 24) and set(samples[timed:]) == {"computing"}
    steps = micro_preset.stage2.steps_per_epoch * micro_preset.stage2.epochs
    assert len(gate.log) >= 1 + steps + 2


@pytest.mark.skipif(not packing_available("bfloat16"), reason="this CPU has no bfloat16 packed path")
def test_bfloat16_trial_measures_every_term_in_bfloat16(teacher, micro_data, micro_preset):
    scorer = StudentScorer(teacher, CPU, timing=TimingSettings(samples=4, runs=2, precision="bfloat16"))
    result = distill_student(
        teacher, micro_data, student_run(micro_preset, num_layers=2, latent_dim=32), device=CPU, progress=False,
        scorer=scorer,
    )  # fmt: skip
    validation = scorer.validation  # the pairs spread over every validation window, as trials score on
    float32 = Predictor(result.predictor.model, result.predictor.sampler, result.predictor.config)
    module_outputs = outputs_on_pairs(float32, validation.x_obs, validation.eps, validation.inpaint_noise)
    packed_outputs = outputs_on_pairs(result.predictor, validation.x_obs, validation.eps, validation.inpaint_noise)
    assert not torch.equal(module_outputs, packed_outputs)
    assert result.terms.ratio_err == pytest.approx(error_ratio(validation.teacher_outputs, packed_outputs))
    assert result.terms.ratio_err != pytest.approx(error_ratio(validation.teacher_outputs, module_outputs), rel=1e-9)


def test_the_pruner_sees_the_objective_itself(teacher, micro_data, micro_preset):
    """A balance trial's intermediate value is eq. 14 estimated (all micro validation windows fit
    in the estimate): at the last epoch it is the trial's final value."""
    from swiftdiff.objectives import balance
    from swiftdiff.study.callbacks import ReportObjective
    from swiftdiff.study.spec import parse_spec

    space = {"lr": {"low": 1e-3, "high": 1e-2}, "num_layers": {"low": 1, "high": 2},
             "latent_dim": {"low": 16, "high": 32}}  # fmt: skip
    spec = parse_spec({"name": "p", "dataset": "h36m", "preset": "micro", "case": "balance", "search_space": space,
                       "budget": {"trials": 1, "parallel": 1}})  # fmt: skip
    trial = optuna.create_study().ask()
    scorer = StudentScorer(teacher, CPU, timing=TimingSettings(samples=4, runs=2))
    settings = replace(micro_preset.stage2, epochs=2)
    result = distill_student(
        teacher, micro_data, StudentRun(StudentShape(num_layers=1, latent_dim=16), settings), device=CPU,
        progress=False, scorer=scorer,
        callbacks=lambda timing: [ReportObjective(trial, scorer, spec, timing, every=1, record=lambda *_, **__: None)],
    )  # fmt: skip
    values = trial.storage.get_trial(trial._trial_id).intermediate_values
    assert sorted(values) == [1, 2]
    terms = result.terms
    final = balance(terms.ratio_err, terms.ratio_acc, terms.ratio_inf)
    assert values[2] == pytest.approx(final, rel=1e-4)
    assert values[2] != pytest.approx(15 * terms.ratio_err, rel=1e-3)


def test_divergence_stops_the_run(teacher, micro_data, micro_preset):
    exploding = replace(micro_preset.stage2, lr=1e12, epochs=3, warmup_fraction=0.0)
    with pytest.raises(DivergedError, match="training diverged"):
        distill_student(teacher, micro_data, StudentRun(StudentShape(num_layers=1, latent_dim=16), exploding),
                        device=CPU, progress=False)  # fmt: skip


def test_the_search_sees_values_softened_above_the_last_pose(teacher, micro_data):
    scorer = StudentScorer(teacher, CPU, timing=TimingSettings(samples=4, runs=3))
    last = scorer.last_pose_terms()
    # the last pose's Acc is its ADE on the validation windows, as the evaluation measures it
    still = last_pose_metrics(micro_data, split="val")["ADE-B"]
    acc_teacher = scorer.validation.acc_teacher  # the entry's Acc_t, computed again with its K and seed
    assert last.ratio_acc == pytest.approx((still - acc_teacher) / acc_teacher, rel=1e-6)
    # its outputs are the DCT of the observation padded with its last frame, built here by hand
    validation, t_his = scorer.validation, micro_data.config.t_his
    padded = torch.cat([validation.x_obs, validation.x_obs[:, -1:].expand(-1, micro_data.config.t_pred, -1)], dim=1)
    by_hand = torch.matmul(dct_matrix(t_his + micro_data.config.t_pred)[:20], padded)
    assert last.gap.ratio_err == pytest.approx(error_ratio(validation.teacher_outputs, by_hand), rel=1e-5)
    weights = Weights()
    ceiling = 15 * last.gap.ratio_err + 15 * last.ratio_acc - 1
    assert scorer.searched_values((ceiling - 0.5,), "balance", weights) == (ceiling - 0.5,)
    (softened,) = scorer.searched_values((1e5,), "balance", weights)
    assert softened == pytest.approx(ceiling + (ceiling + 16) / 10)
    (mse,) = scorer.searched_values((2 * last.gap.mse,), "mse", weights)
    assert mse == pytest.approx(last.gap.mse * (1 + math.tanh(10) / 10))
    assert scorer.searched_values((9.0, 3.5), "pareto", weights)[1] == 3.5


def test_nothing_is_softened_where_the_last_pose_scores_the_floor(teacher, monkeypatch):
    scorer = StudentScorer(teacher, CPU, timing=TimingSettings(samples=4, runs=3))
    monkeypatch.setattr(scorer, "last_pose_terms", lambda: LastPose(gap=Gap(mse=0.0, ratio_err=0.0), ratio_acc=-1.0))
    assert scorer.searched_values((5.0,), "mse", Weights()) == (5.0,)
    assert scorer.searched_values((5.0,), "balance", Weights()) == (5.0,)  # ceiling -16 = the floor

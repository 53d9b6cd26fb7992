"""What the search scores a student by (eq. 10-13), measured against the cached one-step teacher.

Every term comes through the one form of the student's network that is timed (packed, in the
trial's precision): F_s for eq. 10-11, the futures of Acc for eq. 12 and Time_s for eq. 13. The
teacher's and the student's times are taken in alternation in one exclusive hold of the host's gate
in every trial, and Ratio_inf is the median of their paired ratios (swiftdiff/timing.py), so a
busy host does not choose the winner; a student's time depends only on its architecture, so it is
timed before its training starts (a study times each architecture once per host:
swiftdiff/study/latency.py), and Ratio_inf is known from the first epoch on.

While training, the objective can be estimated (`estimate`): Ratio_err on all M validation pairs,
Ratio_acc on `ESTIMATE_WINDOWS` evenly spaced validation windows (the teacher's Acc on the same
windows, with the same K and noise), Ratio_inf as timed. That is what a pruner sees.

The search sees a trial's value through `searched_values`: unchanged up to what predicting the last
observed pose would score (F = the condition c, which holds the last pose; Acc its ADE; no time),
squashed into a narrow band above (objectives.soften_above), so one exploded student cannot
flatten the scale the GP standardises every other value by.
"""

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from swiftdiff.data.layouts import LAYOUTS
from swiftdiff.host_gate import OPEN, Gate
from swiftdiff.models import SwiftDiffConfig, build_denoiser
from swiftdiff.objectives import Weights, balance, distillation_mse, error_ratio, relative_change, soften_above
from swiftdiff.prediction import Predictor, best_of_k_ade, outputs_on_pairs
from swiftdiff.presets import TimingSettings
from swiftdiff.records import Accuracy, Gap, Latency, StudentTiming
from swiftdiff.teachers.entry import CachedTeacher
from swiftdiff.teachers.validation import ValidationSet
from swiftdiff.timing import PairedTiming, time_against_teacher, time_calls

ESTIMATE_WINDOWS = 32
DEFAULT_TIMING = TimingSettings()  # a study's, unless its `timing` section says otherwise


def student_timing(timing: PairedTiming) -> StudentTiming:
    """Eq. 13's terms of a paired timing."""
    teacher, student = timing.teacher, timing.student
    return StudentTiming(
        inference_time=student.median, inference_time_mean=student.mean, teacher_inference_time=teacher.median,
        teacher_inference_time_mean=teacher.mean, ratio_inf=timing.ratio - 1.0,
        ratio_inf_mean=relative_change(student.mean, teacher.mean), timing_spread=timing.spread,
        timing_noisy=timing.noisy, timing_ratios=tuple(timing.ratios),
    )  # fmt: skip


@dataclass(frozen=True)
class LastPose:
    """Eq. 10-12 of holding the last observed pose: what a student must beat to have learnt anything."""

    gap: Gap
    ratio_acc: float


def estimate_windows(windows: torch.Tensor, count: int = ESTIMATE_WINDOWS) -> np.ndarray:
    """`count` evenly spaced windows of the validation set (all of them when it has fewer)."""
    index = np.unique(np.linspace(0, len(windows) - 1, num=min(count, len(windows))).round().astype(int))
    return windows.numpy()[index]


class StudentScorer:
    """Scores the students of one worker against its cached teacher on one device."""

    def __init__(
        self,
        teacher: CachedTeacher,
        device: torch.device,
        *,
        timing: TimingSettings = DEFAULT_TIMING,
        gate: Gate = OPEN,
        validation: ValidationSet | None = None,
    ) -> None:
        """`validation`: the set students are scored on; default: the teacher's own M and K, spread
        over every validation window (swiftdiff/teachers/validation.py)."""
        self.teacher, self.device, self.gate = teacher, device, gate
        self.timing, self.precision = timing, timing.precision
        self.one_step = teacher.predictor(device)
        self.validation = validation or teacher.study_validation(device, gate=gate)
        self._estimate_windows: np.ndarray | None = None
        self._estimated_acc_teacher: float | None = None
        self._last_pose: LastPose | None = None

    def final_predictor(self, model: nn.Module) -> Predictor:
        """The form of a trained student that is timed, measured and deployed."""
        sampler, config = self.one_step.sampler, self.one_step.config
        return Predictor(model.eval(), sampler, config, final=True, precision=self.precision)

    def untrained(self, num_layers: int, latent_dim: int) -> nn.Module:
        """A randomly initialised student of this architecture: what its time is measured on."""
        config = self.one_step.config
        architecture = SwiftDiffConfig(input_feats=config.input_feats, num_frames=self.one_step.basis.n_pre,
                                       num_layers=num_layers, latent_dim=latent_dim)  # fmt: skip
        return build_denoiser(architecture).to(self.device)

    def time(self, model: nn.Module) -> StudentTiming:
        """Eq. 13 and its parts: Time = the median of the runs, Ratio_inf from the median of the
        paired ratios (the paper's means recorded beside them)."""
        timing = time_against_teacher(
            self.one_step, self.final_predictor(model), samples=self.timing.samples, runs=self.timing.runs,
            gate=self.gate, threads=self.timing.threads,
        )  # fmt: skip
        return student_timing(timing)

    def latency(self, num_layers: int, latent_dim: int, *, samples: int, runs: int, quantile: float) -> Latency:
        """The realtime case's measure of an architecture: the whole prediction a deployed student
        makes (swiftdiff.api: joints to joints, K = `samples` futures of one history of the data's
        file layout, on the runtime `predict` picks for that size), timed `runs` times in the gate's
        exclusive hold; its `quantile` and median in ms. Untrained weights: the time depends on the
        architecture alone, so it is known before training and for a student that diverges."""
        from swiftdiff.api import MotionPredictor  # the API's runtimes, measured as deployed

        config = self.one_step.config
        model = self.untrained(num_layers, latent_dim)
        joints = max(layout.num_joints for layout in LAYOUTS[config.name])
        history = np.random.default_rng(0).normal(0.0, 0.3, (config.t_his, joints, 3)).astype(np.float32)
        with tempfile.TemporaryDirectory() as cache:  # a graph exported for untrained weights is not kept
            api = MotionPredictor(self.final_predictor(model), config.name, runtime="auto", onnx_cache=Path(cache))
            runtime = api.runtime_for(1, samples)  # exports and checks an ONNX graph, where it serves, untimed
            timing = time_calls(lambda: api.predict(history, samples, seed=0), runs=runs, gate=self.gate,
                                threads=self.timing.threads)  # fmt: skip
        return Latency(latency_ms=1e3 * timing.quantile(quantile), latency_p50_ms=1e3 * timing.median,
                       latency_quantile=quantile, latency_runtime=runtime)  # fmt: skip

    def validation_gap(self, predictor: Predictor) -> Gap:
        """Eq. 10 and 11 against the cached teacher outputs."""
        validation = self.validation
        f_student = outputs_on_pairs(
            predictor, validation.x_obs, validation.eps, validation.inpaint_noise, gate=self.gate
        )
        f_teacher = validation.teacher_outputs
        return Gap(mse=distillation_mse(f_teacher, f_student), ratio_err=error_ratio(f_teacher, f_student))

    def _acc(self, predictor: Predictor, windows: np.ndarray) -> float:
        validation = self.validation
        return best_of_k_ade(
            predictor, windows, samples=validation.acc_samples, seed=validation.acc_seed, gate=self.gate
        )

    def accuracy(self, predictor: Predictor) -> Accuracy:
        """Eq. 12 on every validation window."""
        acc = self._acc(predictor, self.validation.windows.numpy())
        acc_teacher = self.validation.acc_teacher
        return Accuracy(ade_b=acc, teacher_ade_b=acc_teacher, ratio_acc=relative_change(acc, acc_teacher))

    def estimated_ratio_acc(self, predictor: Predictor) -> float:
        """Eq. 12 on the estimation windows, against the teacher's Acc on the same windows."""
        if self._estimate_windows is None:
            self._estimate_windows = estimate_windows(self.validation.windows)
            self._estimated_acc_teacher = self._acc(self.one_step, self._estimate_windows)
        return relative_change(self._acc(predictor, self._estimate_windows), self._estimated_acc_teacher)

    def last_pose_terms(self) -> LastPose:
        """Eq. 10-12 of holding the last observed pose: its outputs are the condition c, its Acc
        the ADE of the last pose (every sample alike)."""
        if self._last_pose is None:
            validation, t_his = self.validation, self.one_step.config.t_his
            f_last = self.one_step.basis.condition(validation.x_obs.to(self.device)).cpu()
            windows = validation.windows.double()
            still = torch.linalg.vector_norm(windows[:, t_his:] - windows[:, t_his - 1 : t_his], dim=-1).mean(dim=-1)
            f_teacher = validation.teacher_outputs
            self._last_pose = LastPose(
                gap=Gap(mse=distillation_mse(f_teacher, f_last), ratio_err=error_ratio(f_teacher, f_last)),
                ratio_acc=relative_change(still.mean().item(), self.validation.acc_teacher),
            )
        return self._last_pose

    def searched_values(self, values: tuple[float, ...], case: str, weights: Weights) -> tuple[float, ...]:
        """The values the search is told: each objective softened above the last pose's score (its
        time counted as nothing, Ratio_inf = -1); the pareto case's time is left as measured."""
        last = self.last_pose_terms()
        if case == "mse":
            return (_soften(values[0], last.gap.mse, 0.0),)
        if case == "realtime":
            return (_soften(values[0], last.gap.ratio_err, 0.0),)
        if case == "pareto":
            return _soften(values[0], last.gap.ratio_err, 0.0), values[1]
        ceiling = balance(last.gap.ratio_err, last.ratio_acc, -1.0, weights)
        return (_soften(values[0], ceiling, -(weights.b + weights.c)),)

    def terms(self, predictor: Predictor) -> tuple[Gap, Accuracy]:
        """Eq. 10-12 of a trained student, through its final form."""
        return self.validation_gap(predictor), self.accuracy(predictor)

    def estimate(self, model: nn.Module, *, case: str, weights: Weights, timing: StudentTiming) -> float:
        """The objective of `case` for a student still in training (its float32 module), with the
        acc term estimated on fewer windows."""
        training = model.training
        predictor = Predictor(model.eval(), self.one_step.sampler, self.one_step.config)
        try:
            gap = self.validation_gap(predictor)
            if case in ("mse", "realtime"):
                return gap.mse if case == "mse" else gap.ratio_err
            ratio_acc = self.estimated_ratio_acc(predictor)
        finally:
            model.train(training)
        return balance(gap.ratio_err, ratio_acc, timing.ratio_inf, weights)


def _soften(value: float, ceiling: float, floor: float) -> float:
    """soften_above, or the value itself where the last pose scores the objective's floor (a
    teacher whose outputs are its condition: nothing lies between)."""
    return soften_above(value, ceiling, floor) if ceiling > floor else value

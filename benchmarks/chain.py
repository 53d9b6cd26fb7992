"""The tiny preset on the default synthetic dataset, end to end as the README's chain runs it: the
bundled teachers are cache hits, and a stage-2 run with the preset's settings gives a SwiftDiff
student whose test ADE-B is within 3 % of its one-step teacher's, as diverse within 20 %, and far
better than holding the last observed pose. The whole schedule takes about 9 minutes on 2 cores,
so CI runs a shortened one (tests/test_tiny_pipeline.py, the bounds SHORT_BOUNDS) and this
benchmark the full one, recording its numbers and failing (exit 1) when a bound is missed.

    python -m benchmarks.chain [--epochs N] [--threads N] [--smoke]
"""

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from benchmarks.machine import RESULTS, append_results, markdown_table
from swiftdiff.data import load_dataset
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.distill import distill_student, student_run
from swiftdiff.prediction import evaluate, last_pose_metrics
from swiftdiff.presets import TINY, TimingSettings
from swiftdiff.records import TrialTerms
from swiftdiff.scoring import StudentScorer
from swiftdiff.teachers.build import build_teacher

CPU = torch.device("cpu")


@dataclass(frozen=True)
class Bounds:
    """What the chain's student must reach on the test windows (K = the preset's 50)."""

    ade_of_teacher: float  # its ADE-B at most this times the one-step teacher's
    apd_of_teacher: float  # its APD at least this times the teacher's
    ade_of_last_pose: float  # its ADE-B at most this times holding the last pose's


FULL_BOUNDS = Bounds(ade_of_teacher=1.03, apd_of_teacher=0.8, ade_of_last_pose=0.90)
# The schedule CI trains (a whole one: warm-up over its first 10 %, then cosine) and what it must
# reach: measured 2026-12-22 at 12 epochs at 1.095x the teacher's test ADE-B, 0.881x the last
# pose's and 0.873x the teacher's APD (16 epochs: 1.063x, 0.856x, 0.885x; 8: 1.124x, 0.905x,
# 0.821x; RESULTS.md, "The tiny chain"); the bounds leave room for another CPU's seeds, and a
# stage 2 that stopped learning (at the last pose: 1.24x the teacher's ADE-B) misses them.
SHORT_EPOCHS = 12
SHORT_BOUNDS = Bounds(ade_of_teacher=1.15, apd_of_teacher=0.8, ade_of_last_pose=0.92)
TEACHER_OF_LAST_POSE = 0.85  # the bundled one-step teacher's ADE-B at most this times the last pose's


@dataclass(frozen=True)
class ChainResult:
    epochs: int
    seconds: float  # stage 2's wall clock
    teacher_ade: float
    student_ade: float
    last_pose_ade: float
    apd_ratio: float  # the student's APD over the teacher's
    teacher_hit: bool  # the bundled teachers were found, not built
    terms: TrialTerms  # what a trial of the student would record
    acc_teacher: float  # the teacher entry's Acc_t on the study's validation set

    @property
    def ade_ratio(self) -> float:
        return self.student_ade / self.teacher_ade

    def misses(self, bounds: Bounds) -> list[str]:
        """Each bound the chain missed, in words (none: it passed)."""
        measured = (f"test ADE-B: teacher {self.teacher_ade:.4f} m, SwiftDiff {self.student_ade:.4f} m, "
                    f"last pose {self.last_pose_ade:.4f} m")  # fmt: skip
        checks = [
            (self.teacher_hit, "the bundled teachers were not cache hits"),
            (self.ade_ratio <= bounds.ade_of_teacher, f"ADE-B {self.ade_ratio:.3f}x the teacher's ({measured})"),
            (self.apd_ratio >= bounds.apd_of_teacher, f"APD {self.apd_ratio:.3f}x the teacher's"),
            (self.student_ade <= bounds.ade_of_last_pose * self.last_pose_ade,
             f"ADE-B {self.student_ade / self.last_pose_ade:.3f}x the last pose's ({measured})"),
            (self.teacher_ade <= TEACHER_OF_LAST_POSE * self.last_pose_ade,
             f"the teacher's ADE-B {self.teacher_ade / self.last_pose_ade:.3f}x the last pose's"),
        ]  # fmt: skip
        return [what for held, what in checks if not held]


def run_chain(folder: Path, epochs: int | None = None) -> ChainResult:
    """The chain in `folder` (the default dataset written there, a fresh home): the bundled teachers
    found, the preset's student distilled with `epochs` (default: the preset's schedule)."""
    write_synthetic(folder / "data", "h36m", seed=0)  # the default dataset: the bundled teachers apply
    data = load_dataset("h36m", folder / "data")
    teacher, hit = build_teacher(TINY, data, folder / "home", device=CPU, progress=False)
    scorer = StudentScorer(teacher, CPU, timing=TimingSettings(samples=10, runs=3))
    started = time.perf_counter()
    student = distill_student(teacher, data, student_run(TINY, epochs=epochs), device=CPU, progress=False,
                              scorer=scorer)  # fmt: skip
    seconds = time.perf_counter() - started
    teacher_test = evaluate(teacher.predictor(CPU), data, samples=TINY.eval_samples, progress=False)
    student_test = evaluate(student.predictor, data, samples=TINY.eval_samples, progress=False)
    return ChainResult(
        epochs=student.terms.epochs_run, seconds=seconds, teacher_ade=teacher_test["ADE-B"],
        student_ade=student_test["ADE-B"], last_pose_ade=last_pose_metrics(data)["ADE-B"],
        apd_ratio=student_test["APD"] / teacher_test["APD"], teacher_hit=hit, terms=student.terms,
        acc_teacher=teacher.acc_teacher,
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--epochs", type=int, help=f"stage-2 epochs (default: the preset's {TINY.stage2.epochs})")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--smoke", action="store_true", help=f"CI's shortened chain ({SHORT_EPOCHS} epochs)")
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    epochs = SHORT_EPOCHS if args.smoke else args.epochs
    bounds = FULL_BOUNDS if epochs in (None, TINY.stage2.epochs) else SHORT_BOUNDS
    with tempfile.TemporaryDirectory() as folder:
        result = run_chain(Path(folder), epochs)
    misses = result.misses(bounds)
    row = [str(result.epochs), f"{result.seconds:.0f}", f"{result.teacher_ade:.4f}", f"{result.student_ade:.4f}",
           f"{result.ade_ratio:.3f}", f"{result.apd_ratio:.3f}", f"{result.last_pose_ade:.4f}",
           "yes" if not misses else "no: " + "; ".join(misses)]  # fmt: skip
    table = markdown_table(["stage-2 epochs", "seconds", "teacher ADE-B (m)", "SwiftDiff ADE-B (m)",
                            "ADE-B / teacher", "APD / teacher", "last pose ADE-B (m)", "within the bounds"], [row])
    print(table)
    smoke = " (smoke)" if args.smoke else ""
    given = " --smoke" if args.smoke else f" --epochs {args.epochs}" if args.epochs else ""
    notes = (f"`python -m benchmarks.chain{given} --threads {args.threads}`: the bundled "
             f"tiny teachers, the preset's 2 x 256 student, seed 0, test split K = {TINY.eval_samples}; bounds: "
             f"ADE-B at most {bounds.ade_of_teacher}x the teacher's and {bounds.ade_of_last_pose}x the last pose's, "
             f"APD at least {bounds.apd_of_teacher}x the teacher's.")  # fmt: skip
    append_results(f"The tiny chain{smoke}", table, notes, args.results)
    for miss in misses:
        print(f"missed: {miss}", file=sys.stderr)
    return 1 if misses else 0


if __name__ == "__main__":
    sys.exit(main())

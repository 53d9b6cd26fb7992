"""Which validation split ranks students as the test does: whole held-out subjects, or the tail of
each training sequence. For each split the tiny preset's teacher is built (cached in --home), the
same students are distilled against it as the search's trials are (stage 2, 25 epochs by default), scored on
that split's validation set as the search scores them (balance, eq. 14) and evaluated on the test
split (new people, K = 50). The Spearman rank correlation of the validation balance with the test
ADE-B says which split the search can trust; holding the last pose on each validation set beside
the teacher's Acc_t says whether that split can tell a model from standing still.

    python -m benchmarks.validation --data DIR [--val-subjects NAME ...] [--home DIR] [--own-teachers]
                                    [--splits subjects tail] [--threads N] [--smoke]

DIR is a folder `data import` wrote (its manifest names the validation subjects) or any H36M
layout with --val-subjects naming training subjects. By default the one-step teacher is built
once, on the subject split, and the tail split gets its own validation set (pairs, F_t, Acc_t)
of that same teacher: stages 0 and 1 then saw the tails the tail split validates on, which can
only flatter the tail split; its students still train without the tails. --own-teachers builds
each split's teacher from scratch instead (stages 0 and 1 twice). `--splits tail` alone still
builds (or finds cached) the subject split's teacher first, so two processes of one thread each,
`--splits subjects` and `--splits tail` on one home, measure the two splits side by side.
"""

import argparse
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import torch
from scipy.stats import spearmanr

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from swiftdiff.checkpoint import save_torch_file
from swiftdiff.data import preset_data
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.distill import distill_student, student_run
from swiftdiff.errors import SwiftDiffError
from swiftdiff.objectives import balance
from swiftdiff.prediction import evaluate, last_pose_metrics
from swiftdiff.presets import MICRO, TINY
from swiftdiff.scoring import StudentScorer
from swiftdiff.teachers.build import build_teacher, validation_set
from swiftdiff.teachers.entry import MANIFEST, ONE_STEP, VALIDATION, CachedTeacher, teacher_folder
from swiftdiff.teachers.keys import content_key

CPU = torch.device("cpu")
# (layers, width, lr): the demo's search space, corners and middle, the preset's student first
STUDENTS = (
    (2, 256, 2e-2), (1, 64, 3e-3), (1, 256, 1.5e-2), (4, 256, 5e-3),
    (3, 128, 1e-2), (2, 128, 2.5e-2), (4, 64, 4e-2), (1, 128, 5e-2),
)  # fmt: skip
EPOCHS = 25
SMOKE_STUDENTS = ((1, 16, 1e-3), (2, 16, 1e-3), (1, 32, 3e-3))
SPLITS = ("subjects", "tail")


def revalidated(teacher: CachedTeacher, preset, data, home: Path) -> CachedTeacher:
    """`teacher`'s one-step model as a cached entry for another validation split of its data: the
    weights as they are, the validation set and Acc_t of that split."""
    key = content_key("revalidated", teacher.key, data.fingerprint)
    folder = teacher_folder(home) / key
    if not (folder / MANIFEST).exists():
        work = folder.with_name(f".building-{key}")
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True)
        shutil.copyfile(teacher.folder / ONE_STEP, work / ONE_STEP)
        validation, acc = validation_set(teacher.predictor(CPU), data, pairs=preset.validation_pairs,
                                         acc_samples=preset.acc_samples, seed=0)  # fmt: skip
        save_torch_file(work / VALIDATION, asdict(validation))
        manifest = teacher.manifest
        replace(
            manifest, key=key, data_fingerprint=data.fingerprint, acc_teacher=acc, revalidated=teacher.key,
            validation={**manifest.validation, "windows": len(validation.windows)},
            last_pose_val=float(last_pose_metrics(data, "val")["ADE-B"]),
        ).write(work)  # fmt: skip
        work.rename(folder)
    return CachedTeacher(folder)


def measure_split(
    preset, data, teacher: CachedTeacher, built: str, students, epochs: int
) -> tuple[list[list[str]], float, str]:
    """Rows for one validation split, the Spearman correlation over the students that trained, and
    the split's line on holding the last pose."""
    still = last_pose_metrics(data, "val")["ADE-B"]
    line = (f"{data.validation}: {len(data.windows('val'))} validation windows, last pose ADE {still:.4f} m "
            f"against the teacher's Acc_t {teacher.acc_teacher:.4f} m; {built}")  # fmt: skip
    print(line, flush=True)
    rows, values, tests = [], [], []
    for layers, width, lr in students:
        run = student_run(preset, num_layers=layers, latent_dim=width, lr=lr, epochs=epochs)
        begun = time.perf_counter()
        try:
            result = distill_student(teacher, data, run, device=CPU, progress=False, scorer=StudentScorer(teacher, CPU))
        except SwiftDiffError as error:  # a diverged student: no value to rank
            rows.append([data.validation, f"{layers} x {width}", f"{lr:g}", "-", "-", "-", str(error)[:60]])
            continue
        terms = result.terms
        value = balance(terms.ratio_err, terms.ratio_acc, terms.ratio_inf)
        test = evaluate(result.predictor, data, samples=preset.eval_samples, progress=False)["ADE-B"]
        values.append(value)
        tests.append(test)
        rows.append([data.validation, f"{layers} x {width}", f"{lr:g}", f"{time.perf_counter() - begun:.0f}",
                     f"{value:.3f}", f"{terms.ratio_acc:.4f}", f"{test:.4f}"])  # fmt: skip
        print(" | ".join(rows[-1]), flush=True)
    correlation = spearmanr(values, tests).statistic if len(values) > 2 else float("nan")
    return rows, float(correlation), line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, help="the dataset folder (required unless --smoke)")
    parser.add_argument("--val-subjects", nargs="+", metavar="NAME", help="default: those the import chose")
    parser.add_argument("--home", type=Path, help="where the teachers are cached (default: a temporary folder)")
    parser.add_argument("--epochs", type=int, default=EPOCHS, help=f"stage-2 epochs a student (default: {EPOCHS})")
    parser.add_argument("--own-teachers", action="store_true", help="build each split's teacher (stages 0-1 twice)")
    parser.add_argument("--splits", nargs="+", choices=SPLITS, default=list(SPLITS),
                        help="which validation splits to measure (default: both)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default: 2)")
    parser.add_argument("--smoke", action="store_true", help="the micro preset on a small synthetic dataset")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    if not args.smoke and args.data is None:
        parser.error("--data is required (or --smoke)")
    torch.set_num_threads(args.threads)
    print(describe(), flush=True)
    started = time.perf_counter()
    preset, students, epochs = (MICRO, SMOKE_STUDENTS, 1) if args.smoke else (TINY, STUDENTS, args.epochs)
    with tempfile.TemporaryDirectory() as scratch:
        home = args.home or Path(scratch) / "home"
        path, subjects = args.data, tuple(args.val_subjects) if args.val_subjects else None
        if args.smoke:
            path, subjects = Path(scratch) / "data", ("S8",)
            write_synthetic(path, "h36m", seconds=26, per_subject=1)
        rows, lines, correlations, first = [], [], [], None
        for split, split_subjects in zip(SPLITS, (subjects, ()), strict=True):  # whole subjects, then sequence tails
            if split not in args.splits and first is not None:
                continue
            data = preset_data(preset, path, val_subjects=split_subjects, home=home)
            if split_subjects is None and not data.validation.startswith("whole subjects"):
                parser.error(f"{path}: its import chose no validation subject; name some with --val-subjects")
            begun = time.perf_counter()
            if first is None or args.own_teachers:
                teacher, hit = build_teacher(preset, data, home, device=CPU, progress=False)
                built = f"teacher {teacher.key[:8]} ({'cached' if hit else 'built'})"
                first = first or teacher
            else:
                teacher = revalidated(first, preset, data, home)
                built = f"teacher {first.key[:8]}'s one-step model, validated on this split"
            if split not in args.splits:  # only its teacher was wanted, for the tail split
                continue
            built += f", {time.perf_counter() - begun:.0f} s"
            split_rows, correlation, line = measure_split(preset, data, teacher, built, students, epochs)
            rows += split_rows
            lines.append(line)
            correlations.append(f"{data.validation}: {correlation:.3f}")
    headers = ["validation", "student", "lr", "seconds", "validation balance", "Ratio_acc", "test ADE-B (m)"]
    table = markdown_table(headers, rows)
    print("\n" + table + "\nSpearman, validation balance vs test ADE-B: " + "; ".join(correlations))
    if not args.no_record:
        start = (" --own-teachers" if args.own_teachers else "") + (f" --epochs {epochs}" if epochs != EPOCHS else "")
        start += f" --splits {' '.join(args.splits)}" if len(args.splits) < len(SPLITS) else ""
        notes = (f"`python -m benchmarks.validation --data {path if not args.smoke else 'SYNTHETIC'}{start}`; "
                 f"{preset.name} preset, {epochs} stage-2 epochs a student, test split K = {preset.eval_samples}. "
                 + " ".join(f"{line}." for line in lines)
                 + f" Spearman rank correlation of the validation balance and the test ADE-B: "
                 f"{'; '.join(correlations)}. {time.perf_counter() - started:.0f} s in all.")  # fmt: skip
        append_results("Validation splits" + (" (smoke)" if args.smoke else ""), table, notes, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

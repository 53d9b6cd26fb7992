"""Which validation split ranks students as the test does. One teacher and one set of students serve
every split, so the splits differ in their validation windows alone: the training sequences lose the
windows of every candidate (the import's validation subject; one more subject beside it; the tail
of each sequence; a share of the clips of every subject left), the tiny preset's teacher is built
on what is left, each student trains once on it for the preset's whole stage 2, and is then scored
on each split's validation set as a trial is (balance, eq. 14: M pairs spread over every window,
Acc_t with the study's K; Ratio_inf from one timing of its architecture, as the latency table
gives it) and on the test split (new people: the test balance, its Ratio_err on as many test pairs
drawn the same way, the test ADE-B and APD at K = 50), reported only. The Spearman correlation of
each split's validation balance with the test balance, of their accuracy terms alone (the balance
without Ratio_inf, which both share) and of the validation balance with the test ADE-B, over the
same students, says which split the search can trust.

    python -m benchmarks.validation --data DIR [--home DIR] [--students N] [--jobs N] [--log FILE]
                                    [--smoke]

DIR is a folder `data import --val-subjects NAME` wrote (one whole validation subject) with at
least four training subjects. Each student's scores
are appended to --log as it finishes (default: validation-students-KEY.jsonl in --home, KEY naming
the teacher and the settings; without --home, in a temporary folder), and a rerun with the same
log trains only the students missing from it.
"""

import argparse
import json
import math
import multiprocessing
import sys
import tempfile
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.stats import qmc, spearmanr

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from swiftdiff.data import DEFAULT_VAL_CLIPS, DEFAULT_VAL_FRACTION, preset_data
from swiftdiff.data.importer import by_name_hash
from swiftdiff.data.motion import MotionData, MotionSequence, hold_out_validation, pick_clips
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.distill import distill_student, student_run
from swiftdiff.errors import SwiftDiffError
from swiftdiff.objectives import Weights, balance, error_ratio, relative_change
from swiftdiff.prediction import evaluate, outputs_on_pairs
from swiftdiff.presets import MICRO, TINY
from swiftdiff.scoring import StudentScorer
from swiftdiff.teachers.build import build_teacher
from swiftdiff.teachers.keys import content_key
from swiftdiff.teachers.validation import make_validation_set
from swiftdiff.training.loop import DivergedError

CPU = torch.device("cpu")
WEIGHTS = Weights(a=15.0, b=15.0, c=1.0)  # studies/mocap.yaml's
SPACE = {"lr": (3e-3, 5e-2), "num_layers": (1, 4), "latent_dim": (64, 384, 64)}  # studies/mocap.yaml's
PAIRS, ACC_SAMPLES, TEST_SAMPLES = 128, 10, 50  # studies/mocap.yaml's validation, the test's K
TAIL_FRACTION, CLIP_SHARE = DEFAULT_VAL_FRACTION, DEFAULT_VAL_CLIPS
STUDENTS = 20
SPLITS = ("one subject", "two subjects", "tails", "clips of every subject")


@dataclass(frozen=True)
class Splits:
    train: list[MotionSequence]
    validation: dict[str, list[MotionSequence]]  # split name -> its validation sequences
    described: dict[str, str]  # split name -> what it holds out, in words


def held_out_clips(sequences: list[MotionSequence], share: float) -> list[MotionSequence]:
    """The sequences of `share` of every subject's recordings (`pick_clips`, as `data import`
    picks its validation clips): a recording cut into windows (imported AMASS) goes with all of them."""
    by_subject: dict[str, list[str]] = defaultdict(list)
    for sequence in sequences:
        if sequence.source not in by_subject[sequence.group]:
            by_subject[sequence.group].append(sequence.source)
    held = set(pick_clips(by_subject, share))
    return [sequence for sequence in sequences if sequence.source in held]


def candidate_splits(data: MotionData, first: tuple[str, ...]) -> Splits:
    """The training sequences carved in turn: the subjects `first` whole, the next training subject
    by name hash whole, each remaining sequence's tail (`hold_out_validation`), then a share of the
    clips of every subject left; what remains trains the teacher and every student."""
    training = data.sequences("train") + data.sequences("val")
    subjects = list(dict.fromkeys(sequence.group for sequence in training))
    second = next((s for s in by_name_hash(subjects) if s not in first), None)
    if second is None or len(subjects) - len(first) < 3:
        needed = len(first) + 3
        raise SwiftDiffError(f"the data has {len(subjects)} training subjects; the splits need at least {needed}")
    one = [s for s in training if s.group in first]
    other = [s for s in training if s.group == second]
    rest = [s for s in training if s.group not in first and s.group != second]
    rest, tails = hold_out_validation(rest, data.config, TAIL_FRACTION)
    clips = held_out_clips(rest, CLIP_SHARE)
    held = {id(s) for s in clips}
    train = [s for s in rest if id(s) not in held]
    return Splits(
        train=train,
        validation=dict(zip(SPLITS, (one, one + other, tails, clips), strict=True)),
        described={
            SPLITS[0]: f"subjects {', '.join(first)} whole",
            SPLITS[1]: f"subjects {', '.join(first)} and {second} whole",
            SPLITS[2]: tails_described(tails, rest),
            SPLITS[3]: f"{CLIP_SHARE:g} of every other subject's clips ({len(clips)}), picked by name hash",
        },
    )  # fmt: skip


def tails_described(tails: list[MotionSequence], kept: list[MotionSequence]) -> str:
    """What `hold_out_validation` took, in words: tails cut off sequences still training, and the
    recordings too short for that held out whole (by subject)."""
    training = {sequence.name for sequence in kept}
    whole = [sequence for sequence in tails if sequence.name not in training]
    subjects = ", ".join(sorted({sequence.group for sequence in whole}))
    return (f"the last {TAIL_FRACTION:g} of {len(tails) - len(whole)} sequences long enough, and of the other "
            f"recordings {len(whole)} whole" + (f" (subjects {subjects})" if whole else ""))


def training_data(data: MotionData, splits: Splits) -> MotionData:
    """The data the teacher and the students train on: the carved training sequences, the first
    split's validation (the teacher's own Acc_t), the test as it was; a fingerprint of its own."""
    fingerprint = content_key("validation splits", data.fingerprint, TAIL_FRACTION, CLIP_SHARE,
                              sorted(s.name for s in splits.train))  # fmt: skip
    return MotionData(
        data.config, {"train": splits.train, "val": splits.validation[SPLITS[0]], "test": data.sequences("test")},
        data.sources, fingerprint, data.skipped, validation=splits.described[SPLITS[0]],
    )  # fmt: skip


def windows_of(data: MotionData, sequences: list[MotionSequence]) -> np.ndarray:
    """Every window of `sequences`, cut as a split's are."""
    return MotionData(data.config, {"train": [], "val": sequences, "test": []}, data.sources, "").windows("val")


def students(count: int) -> list[tuple[int, int, float]]:
    """The preset's student first, then `count - 1` points of a scrambled Sobol sequence over the
    mocap spec's space (layers, width, log lr)."""
    points = qmc.Sobol(d=3, scramble=True, seed=0).random_base2(math.ceil(math.log2(max(count, 2))))
    (lr_low, lr_high), (layers_low, layers_high), (width_low, width_high, step) = SPACE.values()
    chosen = [(2, 256, 2e-2)]
    for u_lr, u_layers, u_width in points[: count - 1]:
        lr = float(np.exp(np.log(lr_low) + u_lr * (np.log(lr_high) - np.log(lr_low))))
        layers = layers_low + min(int(u_layers * (layers_high - layers_low + 1)), layers_high - layers_low)
        widths = (width_high - width_low) // step + 1
        chosen.append((layers, width_low + step * min(int(u_width * widths), widths - 1), float(f"{lr:.3g}")))
    return chosen


@dataclass
class Scored:
    """One trained student on every split and on the test split (ratios to the teacher's)."""

    student: str
    lr: float
    minutes: float
    ratio_inf: float
    validation: dict[str, float]  # split -> validation balance
    accuracy: dict[str, float]  # split -> a Ratio_err + b Ratio_acc: the balance without Ratio_inf
    test_balance: float
    test_accuracy: float
    ade_b: float
    apd: float


@dataclass
class Bench:
    """What every student is trained and scored with; made once, handed to each job."""

    preset: object
    data: MotionData
    teacher_folder: Path
    validation_sets: dict  # split -> ValidationSet
    test_pairs: object  # a ValidationSet on the test windows
    teacher_test: dict[str, float]  # the one-step teacher's test ADE-B and APD
    timings: dict  # (layers, width) -> StudentTiming
    epochs: int | None


_bench: Bench | None = None


def _start_job(bench: Bench) -> None:
    global _bench
    torch.set_num_threads(1)
    _bench = bench


def train_and_score(bench: Bench, layers: int, width: int, lr: float) -> Scored | str:
    """The student trained once on the carved data and scored on every split, or why it could not be."""
    from swiftdiff.teachers.entry import CachedTeacher

    teacher = CachedTeacher(bench.teacher_folder)
    schedule = {"lr": lr} | ({"epochs": bench.epochs} if bench.epochs else {})
    run = student_run(bench.preset, num_layers=layers, latent_dim=width, **schedule)
    scorers = {split: StudentScorer(teacher, CPU, validation=v) for split, v in bench.validation_sets.items()}
    begun = time.perf_counter()
    timing = bench.timings[(layers, width)]
    try:
        result = distill_student(teacher, bench.data, run, device=CPU, progress=False, scorer=scorers[SPLITS[0]],
                                 timing=timing)  # fmt: skip
    except DivergedError as error:  # no value to rank
        return str(error)
    predictor, ratio_inf = result.predictor, result.terms.ratio_inf
    terms = {SPLITS[0]: (result.terms.ratio_err, result.terms.ratio_acc)}
    for split, scorer in scorers.items():
        if split not in terms:
            gap, acc = scorer.terms(predictor)
            terms[split] = gap.ratio_err, acc.ratio_acc
    accuracy = {split: balance(err, acc, 0.0, WEIGHTS) for split, (err, acc) in terms.items()}
    validation = {split: value + WEIGHTS.c * ratio_inf for split, value in accuracy.items()}
    pairs = bench.test_pairs
    test = evaluate(predictor, bench.data, samples=TEST_SAMPLES, progress=False)
    f_student = outputs_on_pairs(predictor, pairs.x_obs, pairs.eps, pairs.inpaint_noise)
    test_err = error_ratio(pairs.teacher_outputs, f_student)
    test_accuracy = balance(test_err, relative_change(test["ADE-B"], bench.teacher_test["ADE-B"]), 0.0, WEIGHTS)
    return Scored(
        f"{layers} x {width}", lr, (time.perf_counter() - begun) / 60, ratio_inf, validation, accuracy,
        test_accuracy + WEIGHTS.c * ratio_inf, test_accuracy,
        test["ADE-B"] / bench.teacher_test["ADE-B"], test["APD"] / bench.teacher_test["APD"],
    )  # fmt: skip


def _train_in_job(layers: int, width: int, lr: float) -> Scored | str:
    return train_and_score(_bench, layers, width, lr)


def prepare(
    preset, path: Path, home: Path, epochs: int | None, val_subjects: tuple[str, ...] | None = None
) -> tuple[Bench, dict[str, str]]:
    """The carved data, its teacher (built, or found in `home`), every split's validation set, the
    test pairs and the latency table: what the students are scored with, and a line on each split."""
    data = preset_data(preset, path, val_subjects=val_subjects, home=home)
    if not data.validation.startswith("whole subjects"):
        raise SwiftDiffError(f"{path}: its import held out no whole validation subject, which the splits start "
                             "from; import it with --val-subjects NAME")  # fmt: skip
    splits = candidate_splits(data, tuple(dict.fromkeys(s.group for s in data.sequences("val"))))
    carved = training_data(data, splits)
    teacher, hit = build_teacher(preset, carved, home, device=CPU, progress=False)
    print(f"teacher {teacher.key[:16]} ({'cached' if hit else 'built'}), Acc_t {teacher.acc_teacher:.4f} m", flush=True)
    one_step = teacher.predictor(CPU)
    sets, lines = {}, {}
    for split, sequences in splits.validation.items():
        windows = torch.from_numpy(windows_of(data, sequences))
        sets[split] = make_validation_set(one_step, windows, pairs=PAIRS, acc_samples=ACC_SAMPLES, seed=0)
        t_his = data.config.t_his
        still = torch.linalg.vector_norm(windows[:, t_his:] - windows[:, t_his - 1 : t_his], dim=-1).mean().item()
        lines[split] = (f"{split} ({splits.described[split]}): {len(windows)} windows, holding the last pose "
                        f"{still:.4f} m against the teacher's Acc_t {sets[split].acc_teacher:.4f} m")  # fmt: skip
        print(lines[split], flush=True)
    test_windows = torch.from_numpy(data.windows("test"))
    test_pairs = make_validation_set(one_step, test_windows, pairs=PAIRS, acc_samples=1, seed=0)
    teacher_test = evaluate(one_step, carved, samples=TEST_SAMPLES, progress=False)
    return Bench(preset, carved, teacher.folder, sets, test_pairs, teacher_test, {}, epochs), lines


def time_architectures(bench: Bench, architectures: set[tuple[int, int]]) -> None:
    """Each architecture timed once against the teacher, on both threads, before any training."""
    from swiftdiff.teachers.entry import CachedTeacher

    scorer = StudentScorer(CachedTeacher(bench.teacher_folder), CPU, validation=bench.validation_sets[SPLITS[0]])
    for layers, width in sorted(architectures - set(bench.timings)):
        bench.timings[(layers, width)] = scorer.time(scorer.untrained(layers, width))


def labelled(student: tuple[int, int, float]) -> tuple[str, float]:
    layers, width, lr = student
    return f"{layers} x {width}", lr


def run_key(bench: Bench) -> str:
    """What a logged score depends on beyond its student: the teacher (its data and stages 0-1),
    stage 2's settings, the validation and test sizes, the weights."""
    return content_key("validation splits", bench.teacher_folder.name, bench.preset.stage2.recorded(), bench.epochs,
                       PAIRS, ACC_SAMPLES, TEST_SAMPLES, asdict(WEIGHTS))  # fmt: skip


def read_log(path: Path, run: str) -> tuple[dict[tuple[str, float], Scored], dict[tuple[str, float], str]]:
    """The students `path` holds for `run`: those scored, and those that diverged (with why); lines
    of another run, or cut short by an interruption, are passed over."""
    scored, diverged = {}, {}
    for line in path.read_text().splitlines() if path.is_file() else []:
        try:
            row = json.loads(line)
            if row.pop("run") != run:
                continue
            if "diverged" in row:
                diverged[(row["student"], row["lr"])] = row["diverged"]
            else:
                student = Scored(**row)
                scored[(student.student, student.lr)] = student
        except (ValueError, TypeError, KeyError, AttributeError):
            continue
    return scored, diverged


def append_log(path: Path, run: str, student: tuple[int, int, float], result: Scored | str) -> None:
    name, lr = labelled(student)
    row = asdict(result) if isinstance(result, Scored) else {"student": name, "lr": lr, "diverged": result}
    with path.open("a") as out:
        out.write(json.dumps({"run": run, **row}) + "\n")


def spearman(first: list[float], second: list[float]) -> str:
    value = spearmanr(first, second).statistic if len(first) > 2 else float("nan")
    return "-" if not np.isfinite(value) else f"{value:.3f}"


def tables(scored: list[Scored], windows: dict[str, int]) -> tuple[str, str]:
    """The students' table and the splits' Spearman table."""
    headers = ["student", "lr", "minutes", "Ratio_inf", *(f"validation balance: {s}" for s in SPLITS),
               "test balance", "test ADE-B / teacher", "test APD / teacher"]  # fmt: skip
    rows = [[s.student, f"{s.lr:.3g}", f"{s.minutes:.1f}", f"{s.ratio_inf:+.3f}",
             *(f"{s.validation[split]:.3f}" for split in SPLITS),
             f"{s.test_balance:.3f}", f"{s.ade_b:.3f}", f"{s.apd:.3f}"] for s in scored]  # fmt: skip
    ranks = []
    for split in SPLITS:
        values = [s.validation[split] for s in scored]
        ranks.append([split, str(windows[split]), spearman(values, [s.test_balance for s in scored]),
                      spearman([s.accuracy[split] for s in scored], [s.test_accuracy for s in scored]),
                      spearman(values, [s.ade_b for s in scored])])  # fmt: skip
    rank_headers = ["validation split", "windows", "Spearman: balance with the test balance",
                    "Spearman: accuracy terms with the test's", "Spearman: balance with the test ADE-B"]  # fmt: skip
    return markdown_table(headers, rows), markdown_table(rank_headers, ranks)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, help="the folder `data import` wrote (required unless --smoke)")
    parser.add_argument("--home", type=Path, help="where the teacher is cached (default: a temporary folder)")
    parser.add_argument("--students", type=int, default=STUDENTS, help=f"students trained (default: {STUDENTS})")
    parser.add_argument("--jobs", type=int, default=2, help="students trained at once, one thread each (default: 2)")
    parser.add_argument("--log", type=Path,
                        help="each student's scores, one JSON line each (default: in --home)")  # fmt: skip
    parser.add_argument("--smoke", action="store_true", help="the micro preset on a small synthetic dataset")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    if not args.smoke and args.data is None:
        parser.error("--data is required (or --smoke)")
    torch.set_num_threads(2)
    print(describe(), flush=True)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as scratch:
        home = args.home or Path(scratch) / "home"
        path, preset, epochs, subjects = args.data, TINY, None, None
        if args.smoke:
            path, preset, epochs, subjects = Path(scratch) / "data", MICRO, 1, ("S8",)
            write_synthetic(path, "h36m", seconds=26, per_subject=2)
        bench, lines = prepare(preset, path, home, epochs, subjects)
        chosen = students(3 if args.smoke else args.students)
        run = run_key(bench)
        log = args.log or home / f"validation-students-{run[:16]}.jsonl"
        done, failed = read_log(log, run)
        todo = [student for student in chosen if labelled(student) not in done | failed]
        time_architectures(bench, {(layers, width) for layers, width, _ in todo})
        spawn = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(args.jobs, mp_context=spawn, initializer=_start_job, initargs=(bench,)) as jobs:
            futures = {jobs.submit(_train_in_job, *student): student for student in todo}
            for future in as_completed(futures):
                result = future.result()
                append_log(log, run, futures[future], result)
                if isinstance(result, str):
                    failed[labelled(futures[future])] = result
                    print(f"diverged: {result}", flush=True)
                    continue
                done[labelled(futures[future])] = result
                print(f"{result.student}, lr {result.lr:.3g}: {result.minutes:.1f} min, validation "
                      + ", ".join(f"{result.validation[s]:.3f}" for s in SPLITS)
                      + f"; test {result.test_balance:.3f}, ADE-B {result.ade_b:.3f}x", flush=True)  # fmt: skip
        scored = [done[labelled(student)] for student in chosen if labelled(student) in done]
        failures = [f"{key[0]}, lr {key[1]:.3g}: {failed[key]}" for key in map(labelled, chosen) if key in failed]
    students_table, splits_table = tables(scored, {split: len(v.windows) for split, v in bench.validation_sets.items()})
    print("\n" + students_table + "\n\n" + splits_table)
    if not args.no_record:
        data_arg = "SYNTHETIC" if args.smoke else path
        command = f"python -m benchmarks.validation --data {data_arg} --students {len(chosen)}"
        notes = (f"`{command}`; {preset.name} preset, the teacher and every student trained on the data left once "
                 f"every split is held out ({len(bench.data.windows('train'))} training windows), each student "
                 f"once, for the preset's whole stage 2{' (1 epoch)' if epochs else ''}, {args.jobs} at a time, one "
                 f"thread each; validation {PAIRS} pairs, Acc_t K = {ACC_SAMPLES}; test K = {TEST_SAMPLES}, Ratio_err "
                 f"on {PAIRS} test pairs; Ratio_inf from one timing of each architecture on 2 threads before any "
                 f"training. " + " ".join(f"{line}." for line in lines.values())
                 + (f" Diverged: {'; '.join(failures)}." if failures else "")
                 + f" {len(scored)} students; {time.perf_counter() - started:.0f} s in all (this run).")  # fmt: skip
        append_results("Validation splits" + (" (smoke)" if args.smoke else ""), students_table + "\n\n" + splits_table,
                       notes, args.results)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())

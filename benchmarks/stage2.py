"""Stage-2 settings for a small SwiftDiff on the tiny preset: each configuration is one real
stage-2 distillation against a cached one-step teacher (swiftdiff.distill, as every trial runs
it), scored on the validation set as the search scores it (balance, eq. 14) and evaluated on the
test split (K = 50) as ratios to the teacher's ADE-B and APD. The rank correlation between the two
says whether what the search rewards on validation is what the test shows.

    python -m benchmarks.stage2 [--smoke] [--configs NAME ...]
    python -m benchmarks.stage2 --grid [--data DIR --home HOME] [--archs LxW ...] [--lr ...]
                                [--grad-clip ...] [--dropout ...] [--seeds ...] [--epochs N]
    python -m benchmarks.stage2 --timing --archs LxW ... [--data DIR --home HOME]

`--timing` trains nothing: it times each architecture as a study's latency table does (an
untrained student against the one-step teacher, alternated pairs in one exclusive hold, K = 50, on
every core), twice, so that a quiet host's Ratio_inf can stand beside the students trained on a
busy one. `--grid` runs every combination of the listed settings (each defaults to the tiny preset's own);
without `--data` it runs on the synthetic default against the bundled teacher, with it against
the teacher `teacher build --preset tiny --data DIR --home HOME` cached.
"""

import argparse
import itertools
import multiprocessing
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch
from scipy.stats import spearmanr
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from swiftdiff.data import DEFAULT_VAL_FRACTION, preset_data
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.distill import StudentRun, distill_student
from swiftdiff.objectives import Weights, balance
from swiftdiff.prediction import evaluate
from swiftdiff.presets import MICRO, TINY, StudentShape
from swiftdiff.records import StudentTiming
from swiftdiff.scoring import StudentScorer
from swiftdiff.teachers.build import build_teacher
from swiftdiff.teachers.entry import BUNDLED_TEACHERS, CachedTeacher, find_teacher
from swiftdiff.training.loop import Callback, DivergedError, TrainingRun

CPU = torch.device("cpu")


@dataclass(frozen=True)
class Configuration:
    layers: int
    width: int
    lr: float
    epochs: int
    batch: int
    augment: bool = False
    seed: int = 0
    grad_clip: float | None = None
    dropout: float = 0.0


CONFIGS = {
    "batch 128": Configuration(2, 256, 4e-2, 20, 128),
    "batch 128, augmented": Configuration(2, 256, 4e-2, 20, 128, augment=True),
    "batch 128, 4 x 128": Configuration(4, 128, 4e-2, 20, 128),
    "batch 64, lr 2e-2": Configuration(2, 256, 2e-2, 20, 64),
    "batch 32": Configuration(2, 256, 4e-2, 20, 32),
    "batch 32, seed 1": Configuration(2, 256, 4e-2, 20, 32, seed=1),
    "batch 32, lr 1e-2": Configuration(2, 256, 1e-2, 20, 32),
    "batch 32, lr 5e-2": Configuration(2, 256, 5e-2, 20, 32),
    "batch 32, lr 8e-2": Configuration(2, 256, 8e-2, 20, 32),
    "batch 32, 1 x 128": Configuration(1, 128, 4e-2, 20, 32),
    "batch 32, 1 x 256, lr 1e-2": Configuration(1, 256, 1e-2, 20, 32),
    "batch 32, 4 x 128, lr 1e-2": Configuration(4, 128, 1e-2, 20, 32),
    "batch 32, 3 x 256": Configuration(3, 256, 4e-2, 20, 32),
    "batch 16": Configuration(2, 256, 4e-2, 20, 16),
    "batch 16, lr 8e-2": Configuration(2, 256, 8e-2, 20, 16),
    "tiny chain (80 epochs, batch 32)": Configuration(2, 256, 4e-2, 80, 32),
}
# The epochs at which a study's pruner could judge a trial (the tiny preset warms up for 8 of 80).
RUNGS = (8, 16, 24, 32, 48, 56, 64, 72)


class RungEstimates(Callback):
    """The estimated objective a pruner sees (StudentScorer.estimate), recorded at each rung epoch;
    with `ema_decay`, also that of an exponential moving average of the weights (updated every step),
    the candidate for ranking students early when their learning rates differ."""

    def __init__(self, scorer: StudentScorer, timing: StudentTiming, rungs: tuple[int, ...],
                 ema_decay: float | None = None) -> None:  # fmt: skip
        self.scorer, self.timing, self.rungs, self.ema_decay = scorer, timing, rungs, ema_decay
        self.values: dict[int, float] = {}
        self.ema_values: dict[int, float] = {}
        self.ema: AveragedModel | None = None

    def on_train_start(self, run: TrainingRun) -> None:
        if self.ema_decay is not None:
            self.ema = AveragedModel(run.model, multi_avg_fn=get_ema_multi_avg_fn(self.ema_decay))

    def on_step(self, run: TrainingRun) -> None:
        if self.ema is not None:
            self.ema.update_parameters(run.model)

    def on_epoch_end(self, run: TrainingRun) -> None:
        if run.state.epoch in self.rungs:
            self.values[run.state.epoch] = self._estimate(run.model)
            if self.ema is not None:
                self.ema_values[run.state.epoch] = self._estimate(self.ema.module)

    def _estimate(self, model: torch.nn.Module) -> float:
        return self.scorer.estimate(model, case="balance", weights=Weights(), timing=self.timing)


SMOKE = {"micro": Configuration(1, 16, 1e-3, 1, 16), "micro, 2 layers": Configuration(2, 16, 1e-3, 1, 16)}


def grid(args: argparse.Namespace, preset) -> dict[str, Configuration]:
    """Every combination of the listed settings, named by what differs from the preset."""
    stage2, student = preset.stage2, preset.student
    archs = args.archs or [(student.num_layers, student.latent_dim)]
    lrs = args.lr or [stage2.lr]
    clips = args.grad_clip or [stage2.grad_clip]
    dropouts = args.dropout or [student.dropout]
    runs = {}
    for (layers, width), lr, clip, dropout, seed in itertools.product(archs, lrs, clips, dropouts, args.seeds):
        run = Configuration(layers, width, lr, args.epochs or stage2.epochs,
                         stage2.batch_size, seed=seed, grad_clip=clip, dropout=dropout)  # fmt: skip
        name = f"lr {lr:g}, clip {clip if clip is not None else 'none'}, dropout {dropout:g}, seed {seed}"
        runs[f"{layers} x {width}, {name}" if args.archs else name] = run
    return runs


def architecture_arg(text: str) -> tuple[int, int]:
    """'2x256': (layers, width)."""
    layers, _, width = text.lower().partition("x")
    if not (layers.isdigit() and width.isdigit() and int(layers) > 0 and int(width) > 0):
        raise argparse.ArgumentTypeError(f"'{text}' is not LAYERSxWIDTH (e.g. 2x256)")
    return int(layers), int(width)


def grad_clip_arg(text: str) -> float | None:
    return None if text == "none" else float(text)


def teacher_and_data(preset, args: argparse.Namespace, scratch: Path, *, build: bool = True):
    """The teacher and data the configurations train against; `build=False` in the processes of
    `--jobs`, which load the smoke's micro teacher the first process built."""
    if args.smoke:
        if build:
            write_synthetic(scratch / "data", "h36m", seconds=26, per_subject=1)
        data = preset_data(preset, scratch / "data", home=scratch / "home")
        if build:
            return build_teacher(preset, data, scratch / "home", device=CPU, progress=False)[0], data
        return find_teacher(scratch / "home", preset, data), data
    data = preset_data(preset, args.data, args.val_fraction, home=args.home)
    if args.data is None:
        return CachedTeacher(next(BUNDLED_TEACHERS.glob("*/manifest.json")).parent), data
    return find_teacher(args.home, preset, data), data


@dataclass
class Student:
    """One configuration's outcome: its table row, and where it did not diverge its validation
    balance, test ADE-B ratio and estimated objective at each rung it reached."""

    row: list[str]
    remark: str = ""
    value: float | None = None
    ade_ratio: float | None = None
    estimates: dict[int, float] = field(default_factory=dict)
    ema_estimates: dict[int, float] = field(default_factory=dict)
    configuration: str = ""  # what it trained, the training seed left out
    seed: int = 0


class Bench:
    """Trains and scores configurations against one teacher, in this process."""

    def __init__(self, preset, args: argparse.Namespace, scratch: Path, *, build: bool = True,
                 reference: dict | None = None) -> None:  # fmt: skip
        self.preset, self.ema_decay = preset, args.ema_decay
        self.teacher, self.data = teacher_and_data(preset, args, scratch, build=build)
        self.reference = reference or evaluate(
            self.teacher.predictor(CPU), self.data, samples=preset.eval_samples, progress=False
        )
        self.scorer = StudentScorer(self.teacher, CPU)

    def train(self, name: str, run: Configuration) -> Student:
        rungs = tuple(epoch for epoch in RUNGS if epoch < run.epochs)
        recorders: list[RungEstimates] = []

        def recorder(timing: StudentTiming) -> list[Callback]:
            recorders.append(RungEstimates(self.scorer, timing, rungs, self.ema_decay))
            return recorders
        settings = replace(self.preset.stage2, lr=run.lr, epochs=run.epochs, batch_size=run.batch,
                           augment=run.augment, grad_clip=run.grad_clip)  # fmt: skip
        begun = time.perf_counter()
        try:
            shape = StudentShape(num_layers=run.layers, latent_dim=run.width, dropout=run.dropout)
            result = distill_student(
                self.teacher, self.data, StudentRun(shape, settings), device=CPU, seed=run.seed, progress=False,
                scorer=self.scorer, callbacks=recorder,
            )  # fmt: skip
        except DivergedError as error:
            row = [name, f"{run.layers} x {run.width}", f"{time.perf_counter() - begun:.0f}", "diverged", "-",
                   "-", "-", "-", "-", "-"]  # fmt: skip
            return Student(row, f"({error})")
        seconds = time.perf_counter() - begun
        test = evaluate(result.predictor, self.data, samples=self.preset.eval_samples, progress=False)
        terms = result.terms
        value = balance(terms.ratio_err, terms.ratio_acc, terms.ratio_inf)
        ade, apd = test["ADE-B"] / self.reference["ADE-B"], test["APD"] / self.reference["APD"]
        row = [name, f"{run.layers} x {run.width}", f"{seconds:.0f}", f"{value:.3f}", f"{terms.ratio_err:.4f}",
               f"{terms.ratio_acc:.4f}", f"{terms.ratio_inf:.3f}",
               f"{terms.ade_b:.4f}", f"{ade:.3f}", f"{apd:.3f}"]  # fmt: skip
        recorded = recorders[0]
        listed = {"estimated at": recorded.values, "moving average at": recorded.ema_values}
        remark = " ".join(f"({what} {', '.join(f'epoch {epoch}: {at:.3f}' for epoch, at in values.items())})"
                          for what, values in listed.items() if values)  # fmt: skip
        if value >= 100:  # exploded students are left out of the correlation
            return Student(row, remark)
        unseeded = replace(run, seed=0)
        return Student(row, remark, value, ade, recorded.values, recorded.ema_values, repr(unseeded), run.seed)


_BENCH: Bench | None = None


def _start_job(preset, args: argparse.Namespace, scratch: Path, reference: dict) -> None:
    global _BENCH
    torch.set_num_threads(args.threads)
    _BENCH = Bench(preset, args, scratch, build=False, reference=reference)


def _train_in_job(name: str, run: Configuration) -> Student:
    return _BENCH.train(name, run)


def measure(preset, args: argparse.Namespace, scratch: Path) -> list[Student]:
    """Every configuration trained and scored, in the listed order; with `--jobs N`, N at a time
    in their own processes (`--threads` each)."""
    bench = Bench(preset, args, scratch)
    if args.smoke:
        configs = SMOKE
    elif args.grid:
        configs = grid(args, preset)
    else:
        configs = {name: CONFIGS[name] for name in args.configs} if args.configs else CONFIGS
    still = (1 + bench.scorer.last_pose_terms().ratio_acc) * bench.teacher.acc_teacher
    print(f"teacher {bench.teacher.key}: test ADE-B {bench.reference['ADE-B']:.4f} m, APD "
          f"{bench.reference['APD']:.4f} m; validation Acc_t {bench.teacher.acc_teacher:.4f} m, holding the "
          f"last pose {still:.4f} m", flush=True)  # fmt: skip

    def said(student: Student) -> Student:
        print(" | ".join(student.row), student.remark, flush=True)
        return student
    if args.jobs == 1:
        return [said(bench.train(name, run)) for name, run in configs.items()]
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(args.jobs, mp_context=spawn, initializer=_start_job,
                             initargs=(preset, args, scratch, bench.reference)) as jobs:  # fmt: skip
        futures = [jobs.submit(_train_in_job, name, run) for name, run in configs.items()]
        for future in futures:
            future.add_done_callback(lambda done: said(done.result()))
        return [future.result() for future in futures]


def rung_table(students: list[Student]) -> str:
    """How each rung's estimate ranks the students against their full-length validation balance
    and test ADE-B ratio (only rungs every student reached), and with `--ema-decay` how the moving
    average's estimate ranks them."""
    finished = [student for student in students if student.value is not None]
    balances = [student.value for student in finished]
    ade_ratios = [student.ade_ratio for student in finished]
    with_ema = any(student.ema_estimates for student in finished)
    rows = []
    for epoch in RUNGS:
        if len(finished) < 3 or any(epoch not in student.estimates for student in finished):
            continue
        estimates = [student.estimates[epoch] for student in finished]
        row = [str(epoch), str(len(finished)), f"{spearmanr(estimates, balances).statistic:.3f}",
               f"{spearmanr(estimates, ade_ratios).statistic:.3f}"]  # fmt: skip
        if with_ema:
            averaged = [student.ema_estimates[epoch] for student in finished]
            row += [f"{spearmanr(averaged, balances).statistic:.3f}",
                    f"{spearmanr(averaged, ade_ratios).statistic:.3f}"]  # fmt: skip
        rows.append(row)
    headers = ["rung epoch", "students", "Spearman with the final validation balance",
               "Spearman with the test ADE-B ratio"]  # fmt: skip
    if with_ema:
        headers += ["the moving average's, with the final validation balance", "with the test ADE-B ratio"]
    return markdown_table(headers, rows) if rows else ""


def common_random_numbers(students: list[Student]) -> str:
    """How much quieter a comparison of two configurations is when both train with one seed (common
    random numbers, `training.seed` in a spec) than with a seed each (a study's default): over every
    pair of configurations trained with the same two or more seeds, the variance over the seeds of
    their difference, against the sum of their own variances (what independent seeds give); for the
    validation balance and the test ADE-B ratio."""
    by_configuration: dict[str, dict[int, Student]] = {}
    for student in students:
        if student.value is not None:
            by_configuration.setdefault(student.configuration, {})[student.seed] = student
    rows = []
    for measure, read in (("validation balance", lambda s: s.value), ("test ADE-B ratio", lambda s: s.ade_ratio)):
        paired = independent = 0.0
        pairs, seeds = 0, set()
        for first, second in itertools.combinations(by_configuration.values(), 2):
            common = sorted(set(first) & set(second))
            if len(common) < 2:
                continue
            a, b = [read(first[seed]) for seed in common], [read(second[seed]) for seed in common]
            paired += statistics.variance([x - y for x, y in zip(a, b, strict=True)])
            independent += statistics.variance(a) + statistics.variance(b)
            pairs += 1
            seeds |= set(common)
        if pairs and independent > 0:
            rows.append([measure, str(pairs), str(len(seeds)), f"{paired / pairs:.4g}", f"{independent / pairs:.4g}",
                         f"{paired / independent:.3f}"])  # fmt: skip
    headers = ["measure", "pairs of configurations", "seeds", "variance of a difference, one seed for both",
               "with a seed each", "ratio"]  # fmt: skip
    return markdown_table(headers, rows) if rows else ""


def timing_table(preset, args: argparse.Namespace, scratch: Path) -> str:
    """Each architecture's timing as the latency table records it, taken twice (the second shows the drift)."""
    teacher, _ = teacher_and_data(preset, args, scratch)
    scorer = StudentScorer(teacher, CPU)
    rows = []
    for layers, width in args.archs:
        first, again = (scorer.time(scorer.untrained(layers, width)) for _ in range(2))
        drift = (1 + again.ratio_inf) / (1 + first.ratio_inf) - 1
        rows.append([f"{layers} x {width}", f"{1e3 * first.inference_time:.3f}",
                     f"{1e3 * first.teacher_inference_time:.3f}", f"{first.ratio_inf:.3f}",
                     f"{again.ratio_inf:.3f}", f"{drift:+.1%}", "yes" if first.timing_noisy else "no"])  # fmt: skip
        print(" | ".join(rows[-1]), flush=True)
    headers = ["student", "Time_s (ms)", "Time_t (ms)", "Ratio_inf", "timed again", "drift", "noisy"]
    return markdown_table(headers, rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="one micro configuration on the micro preset")
    parser.add_argument("--configs", nargs="+", choices=sorted(CONFIGS), help="default: all")
    parser.add_argument("--grid", action="store_true", help="every combination of the settings below")
    parser.add_argument("--timing", action="store_true", help="time --archs untrained, as the latency table does")
    parser.add_argument("--data", type=Path, help="an imported dataset folder (default: the synthetic default)")
    parser.add_argument("--home", type=Path, default=Path("storage"), help="where its tiny teacher is cached")
    parser.add_argument("--val-fraction", type=float, default=DEFAULT_VAL_FRACTION,
                        help="as `teacher build --val-fraction` built that teacher with")  # fmt: skip
    parser.add_argument("--archs", type=architecture_arg, nargs="+", help="students as LAYERSxWIDTH")
    parser.add_argument("--lr", type=float, nargs="+")
    parser.add_argument("--grad-clip", type=grad_clip_arg, nargs="+", help="norms, or 'none'")
    parser.add_argument("--dropout", type=float, nargs="+")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--threads", type=int, default=2, help="torch threads in each job")
    parser.add_argument("--jobs", type=int, default=1, help="configurations trained at once, each in its own process")
    parser.add_argument("--ema-decay", type=float,
                        help="also estimate each rung from a moving average of the weights (decay a step)")  # fmt: skip
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(describe(), flush=True)
    started = time.perf_counter()
    preset = MICRO if args.smoke else TINY
    if args.timing:
        if not args.archs:
            parser.error("--timing needs --archs")
        with tempfile.TemporaryDirectory() as scratch:
            table = timing_table(preset, args, Path(scratch))
        print("\n" + table)
        if not args.no_record:
            command = " ".join(argv if argv is not None else sys.argv[1:])
            notes = (f"{preset.name} preset's one-step teacher, K = 50 futures of one observation, untrained "
                     f"students, {args.threads} threads. `python -m benchmarks.stage2 {command}`.")  # fmt: skip
            append_results("Latency table" + (" (smoke)" if args.smoke else ""), table, notes, args.results)
        return 0
    with tempfile.TemporaryDirectory() as scratch:
        students = measure(preset, args, Path(scratch))
    rows = [student.row for student in students]
    balances = [student.value for student in students if student.value is not None]
    ade_ratios = [student.ade_ratio for student in students if student.value is not None]
    headers = ["configuration", "student", "seconds", "validation balance", "Ratio_err", "Ratio_acc", "Ratio_inf",
               "validation ADE-B (m)",
               "test ADE-B / teacher", "test APD / teacher"]  # fmt: skip
    table = markdown_table(headers, rows)
    rungs = rung_table(students)
    if rungs:
        table += f"\n\nThe estimated objective a pruner sees at each rung epoch, against the full length:\n\n{rungs}"
    common = common_random_numbers(students)
    if common:
        table += f"\n\nCommon random numbers, two configurations compared with one seed or a seed each:\n\n{common}"
    correlation = spearmanr(balances, ade_ratios).statistic if len(balances) > 2 else float("nan")
    print("\n" + table + f"\nSpearman rank correlation, validation balance vs test ADE-B ratio: {correlation:.3f}")
    if not args.no_record:
        dataset = args.data or ("a micro synthetic set" if args.smoke else "the synthetic default")
        notes = (f"{preset.name} preset on {dataset}, {'a micro teacher' if args.smoke else 'its one-step teacher'}, "
                 f"{preset.stage2.windows_per_epoch:,} windows an epoch, {args.threads} threads, "
                 f"{'one run after another' if args.jobs == 1 else f'{args.jobs} runs at a time'}; "
                 f"test split K = {preset.eval_samples}. `python -m benchmarks.stage2 "
                 f"{' '.join(argv if argv is not None else sys.argv[1:])}`. "
                 f"Spearman rank correlation of validation balance and test ADE-B ratio over the "
                 f"{len(balances)} students that did not diverge: {correlation:.3f}. "
                 f"{time.perf_counter() - started:.0f} s in all.")  # fmt: skip
        append_results("Stage-2 settings" + (" (smoke)" if args.smoke else ""), table, notes, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

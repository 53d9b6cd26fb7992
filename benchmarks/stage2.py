"""Stage-2 settings for a small SwiftDiff on the tiny preset: each configuration is one real
stage-2 distillation against a cached one-step teacher (swiftdiff.distill, as every trial runs
it), scored on the validation set as the search scores it (balance, eq. 14) and evaluated on the
test split (K = 50) as ratios to the teacher's ADE-B and APD. The rank correlation between the two
says whether what the search rewards on validation is what the test shows.

    python -m benchmarks.stage2 [--smoke] [--configs NAME ...]
    python -m benchmarks.stage2 --grid [--data DIR --home HOME] [--lr ...] [--grad-clip ...]
                                [--dropout ...] [--seeds ...] [--epochs N]

`--grid` runs every combination of the listed settings (each defaults to the tiny preset's own);
without `--data` it runs on the synthetic default against the bundled teacher, with it against
the teacher `teacher build --preset tiny --data DIR --home HOME` cached.
"""

import argparse
import itertools
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from scipy.stats import spearmanr

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from swiftdiff.data import DEFAULT_VAL_FRACTION, preset_data
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.distill import distill_student
from swiftdiff.objectives import balance
from swiftdiff.prediction import evaluate
from swiftdiff.presets import MICRO, TINY
from swiftdiff.scoring import StudentScorer
from swiftdiff.teachers.build import build_teacher
from swiftdiff.teachers.entry import BUNDLED_TEACHERS, CachedTeacher, find_teacher
from swiftdiff.training.loop import DivergedError

CPU = torch.device("cpu")


@dataclass(frozen=True)
class StudentRun:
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
    "batch 128": StudentRun(2, 256, 4e-2, 20, 128),
    "batch 128, augmented": StudentRun(2, 256, 4e-2, 20, 128, augment=True),
    "batch 128, 4 x 128": StudentRun(4, 128, 4e-2, 20, 128),
    "batch 64, lr 2e-2": StudentRun(2, 256, 2e-2, 20, 64),
    "batch 32": StudentRun(2, 256, 4e-2, 20, 32),
    "batch 32, seed 1": StudentRun(2, 256, 4e-2, 20, 32, seed=1),
    "batch 32, lr 1e-2": StudentRun(2, 256, 1e-2, 20, 32),
    "batch 32, lr 5e-2": StudentRun(2, 256, 5e-2, 20, 32),
    "batch 32, lr 8e-2": StudentRun(2, 256, 8e-2, 20, 32),
    "batch 32, 1 x 128": StudentRun(1, 128, 4e-2, 20, 32),
    "batch 32, 1 x 256, lr 1e-2": StudentRun(1, 256, 1e-2, 20, 32),
    "batch 32, 4 x 128, lr 1e-2": StudentRun(4, 128, 1e-2, 20, 32),
    "batch 32, 3 x 256": StudentRun(3, 256, 4e-2, 20, 32),
    "batch 16": StudentRun(2, 256, 4e-2, 20, 16),
    "batch 16, lr 8e-2": StudentRun(2, 256, 8e-2, 20, 16),
    "tiny chain (80 epochs, batch 32)": StudentRun(2, 256, 4e-2, 80, 32),
}
SMOKE = {"micro": StudentRun(1, 16, 1e-3, 1, 16), "micro, 2 layers": StudentRun(2, 16, 1e-3, 1, 16)}


def grid(args: argparse.Namespace, preset) -> dict[str, StudentRun]:
    """Every combination of the listed settings, named by what differs from the preset."""
    stage2, student = preset.stage2, preset.student
    lrs = args.lr or [stage2.lr]
    clips = args.grad_clip or [stage2.grad_clip]
    dropouts = args.dropout or [student["dropout"]]
    runs = {}
    for lr, clip, dropout, seed in itertools.product(lrs, clips, dropouts, args.seeds):
        run = StudentRun(student["num_layers"], student["latent_dim"], lr, args.epochs or stage2.epochs,
                         stage2.batch_size, seed=seed, grad_clip=clip, dropout=dropout)  # fmt: skip
        name = f"lr {lr:g}, clip {clip if clip is not None else 'none'}, dropout {dropout:g}, seed {seed}"
        runs[name] = run
    return runs


def grad_clip_arg(text: str) -> float | None:
    return None if text == "none" else float(text)


def teacher_and_data(preset, args: argparse.Namespace, scratch: Path):
    if args.smoke:
        write_synthetic(scratch / "data", "h36m", seconds=26, per_subject=1)
        data = preset_data(preset, scratch / "data", home=scratch / "home")
        return build_teacher(preset, data, scratch / "home", device=CPU, progress=False)[0], data
    data = preset_data(preset, args.data, args.val_fraction, home=args.home)
    if args.data is None:
        return CachedTeacher(next(BUNDLED_TEACHERS.glob("*/manifest.json")).parent), data
    return find_teacher(args.home, preset, data), data


def measure(preset, args: argparse.Namespace, scratch: Path) -> tuple[list[list[str]], list[float], list[float]]:
    """Table rows, and the validation balance and test ADE-B ratio of every student that did not diverge."""
    teacher, data = teacher_and_data(preset, args, scratch)
    if args.smoke:
        configs = SMOKE
    elif args.grid:
        configs = grid(args, preset)
    else:
        configs = {name: CONFIGS[name] for name in args.configs} if args.configs else CONFIGS
    reference = evaluate(teacher.predictor(CPU), data, samples=preset.eval_samples, progress=False)
    scorer = StudentScorer(teacher, CPU)
    still = (1 + scorer.last_pose_terms()["ratio_acc"]) * teacher.acc_teacher
    print(f"teacher {teacher.key}: test ADE-B {reference['ADE-B']:.4f} m, APD {reference['APD']:.4f} m; "
          f"validation Acc_t {teacher.acc_teacher:.4f} m, holding the last pose {still:.4f} m", flush=True)
    rows, balances, ade_ratios = [], [], []
    for name, run in configs.items():
        settings = replace(preset.stage2, lr=run.lr, epochs=run.epochs, batch_size=run.batch, augment=run.augment,
                           grad_clip=run.grad_clip)  # fmt: skip
        begun = time.perf_counter()
        try:
            result = distill_student(
                teacher, data, settings, num_layers=run.layers, latent_dim=run.width, dropout=run.dropout,
                device=CPU, seed=run.seed, progress=False, scorer=scorer,
            )  # fmt: skip
        except DivergedError as error:
            rows.append([name, f"{run.layers} x {run.width}", f"{time.perf_counter() - begun:.0f}", "diverged", "-",
                         "-", "-", "-"])  # fmt: skip
            print(" | ".join(rows[-1]), f"({error})", flush=True)
            continue
        seconds = time.perf_counter() - begun
        test = evaluate(result.predictor, data, samples=preset.eval_samples, progress=False)
        terms = result.terms
        value = balance(terms.ratio_err, terms.ratio_acc, terms.ratio_inf)
        ade, apd = test["ADE-B"] / reference["ADE-B"], test["APD"] / reference["APD"]
        if value < 100:  # exploded students are left out of the correlation
            balances.append(value)
            ade_ratios.append(ade)
        rows.append([name, f"{run.layers} x {run.width}", f"{seconds:.0f}", f"{value:.3f}", f"{terms.ratio_acc:.4f}",
                     f"{terms.ade_b:.4f}", f"{ade:.3f}", f"{apd:.3f}"])  # fmt: skip
        print(" | ".join(rows[-1]), flush=True)
    return rows, balances, ade_ratios


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="one micro configuration on the micro preset")
    parser.add_argument("--configs", nargs="+", choices=sorted(CONFIGS), help="default: all")
    parser.add_argument("--grid", action="store_true", help="every combination of the settings below")
    parser.add_argument("--data", type=Path, help="an imported dataset folder (default: the synthetic default)")
    parser.add_argument("--home", type=Path, default=Path("storage"), help="where its tiny teacher is cached")
    parser.add_argument("--val-fraction", type=float, default=DEFAULT_VAL_FRACTION,
                        help="as `teacher build --val-fraction` built that teacher with")  # fmt: skip
    parser.add_argument("--lr", type=float, nargs="+")
    parser.add_argument("--grad-clip", type=grad_clip_arg, nargs="+", help="norms, or 'none'")
    parser.add_argument("--dropout", type=float, nargs="+")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(describe(), flush=True)
    started = time.perf_counter()
    preset = MICRO if args.smoke else TINY
    with tempfile.TemporaryDirectory() as scratch:
        rows, balances, ade_ratios = measure(preset, args, Path(scratch))
    headers = ["configuration", "student", "seconds", "validation balance", "Ratio_acc", "validation ADE-B (m)",
               "test ADE-B / teacher", "test APD / teacher"]  # fmt: skip
    table = markdown_table(headers, rows)
    correlation = spearmanr(balances, ade_ratios).statistic if len(balances) > 2 else float("nan")
    print("\n" + table + f"\nSpearman rank correlation, validation balance vs test ADE-B ratio: {correlation:.3f}")
    if not args.no_record:
        dataset = args.data or ("a micro synthetic set" if args.smoke else "the synthetic default")
        notes = (f"{preset.name} preset on {dataset}, {'a micro teacher' if args.smoke else 'its one-step teacher'}, "
                 f"{preset.stage2.windows_per_epoch:,} windows an epoch, {args.threads} threads, "
                 "one run after another; "
                 f"test split K = {preset.eval_samples}. `python -m benchmarks.stage2 "
                 f"{' '.join(argv if argv is not None else sys.argv[1:])}`. "
                 f"Spearman rank correlation of validation balance and test ADE-B ratio over the "
                 f"{len(balances)} students that did not diverge: {correlation:.3f}. "
                 f"{time.perf_counter() - started:.0f} s in all.")  # fmt: skip
        append_results("Stage-2 settings" + (" (smoke)" if args.smoke else ""), table, notes, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Stage-2 settings for a small SwiftDiff on the tiny preset: each configuration is one real
stage-2 distillation against the bundled one-step teacher (swiftdiff.distill, as every trial runs
it), scored on the validation set as the search scores it (balance, eq. 14) and evaluated on the
test split (K = 50) as ratios to the teacher's ADE-B and APD. The rank correlation between the two
says whether what the search rewards on validation is what the test shows.

    python -m benchmarks.stage2 [--smoke] [--configs NAME ...]
"""

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch
from scipy.stats import spearmanr

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from swiftdiff.data import preset_data
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.distill import distill_student
from swiftdiff.objectives import balance
from swiftdiff.prediction import evaluate
from swiftdiff.presets import MICRO, TINY
from swiftdiff.scoring import StudentScorer
from swiftdiff.teacher_cache import BUNDLED_TEACHERS, CachedTeacher, build_teacher

CPU = torch.device("cpu")
# name: (layers, width, lr, epochs, batch, augment, seed)
CONFIGS = {
    "batch 128": (2, 256, 4e-2, 20, 128, False, 0),
    "batch 128, augmented": (2, 256, 4e-2, 20, 128, True, 0),
    "batch 128, 4 x 128": (4, 128, 4e-2, 20, 128, False, 0),
    "batch 64, lr 2e-2": (2, 256, 2e-2, 20, 64, False, 0),
    "batch 32": (2, 256, 4e-2, 20, 32, False, 0),
    "batch 32, seed 1": (2, 256, 4e-2, 20, 32, False, 1),
    "batch 32, lr 1e-2": (2, 256, 1e-2, 20, 32, False, 0),
    "batch 32, lr 5e-2": (2, 256, 5e-2, 20, 32, False, 0),
    "batch 32, lr 8e-2": (2, 256, 8e-2, 20, 32, False, 0),
    "batch 32, 1 x 128": (1, 128, 4e-2, 20, 32, False, 0),
    "batch 32, 1 x 256, lr 1e-2": (1, 256, 1e-2, 20, 32, False, 0),
    "batch 32, 4 x 128, lr 1e-2": (4, 128, 1e-2, 20, 32, False, 0),
    "batch 32, 3 x 256": (3, 256, 4e-2, 20, 32, False, 0),
    "batch 16": (2, 256, 4e-2, 20, 16, False, 0),
    "batch 16, lr 8e-2": (2, 256, 8e-2, 20, 16, False, 0),
    "tiny chain (80 epochs, batch 32)": (2, 256, 4e-2, 80, 32, False, 0),
}
SMOKE = {"micro": (1, 16, 1e-3, 1, 16, False, 0), "micro, 2 layers": (2, 16, 1e-3, 1, 16, False, 0)}


def measure(preset, args: argparse.Namespace, scratch: Path) -> tuple[list[list[str]], list[float], list[float]]:
    """Table rows, and the validation balance and test ADE-B ratio of every student that did not explode."""
    if args.smoke:
        write_synthetic(scratch / "data", "h36m", seconds=26, per_subject=1)
        data = preset_data(preset, scratch / "data")
        teacher = build_teacher(preset, data, scratch / "home", device=CPU, progress=False)[0]
        configs = SMOKE
    else:
        data = preset_data(preset, None)
        teacher = CachedTeacher(next(BUNDLED_TEACHERS.glob("*/manifest.json")).parent)
        configs = {name: CONFIGS[name] for name in args.configs} if args.configs else CONFIGS
    reference = evaluate(teacher.predictor(CPU), data, samples=preset.eval_samples, progress=False)
    rows, balances, ade_ratios = [], [], []
    for name, (layers, width, lr, epochs, batch, augment, seed) in configs.items():
        settings = replace(preset.stage2, lr=lr, epochs=epochs, batch_size=batch, augment=augment)
        begun = time.perf_counter()
        result = distill_student(teacher, data, settings, num_layers=layers, latent_dim=width, device=CPU,
                                 seed=seed, progress=False, scorer=StudentScorer(teacher, CPU))  # fmt: skip
        seconds = time.perf_counter() - begun
        test = evaluate(result.predictor, data, samples=preset.eval_samples, progress=False)
        terms = result.terms
        value = balance(terms.ratio_err, terms.ratio_acc, terms.ratio_inf)
        ade, apd = test["ADE-B"] / reference["ADE-B"], test["APD"] / reference["APD"]
        if value < 100:  # exploded students are left out of the correlation
            balances.append(value)
            ade_ratios.append(ade)
        rows.append([name, f"{layers} x {width}", f"{lr:g}", str(epochs), str(batch), f"{seconds:.0f}",
                     f"{value:.3f}", f"{terms.ratio_acc:.4f}", f"{ade:.3f}", f"{apd:.3f}"])  # fmt: skip
        print(" | ".join(rows[-1]), flush=True)
    return rows, balances, ade_ratios


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="one micro configuration on the micro preset")
    parser.add_argument("--configs", nargs="+", choices=sorted(CONFIGS), help="default: all")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    print(describe(), flush=True)
    torch.set_num_threads(2)
    started = time.perf_counter()
    preset = MICRO if args.smoke else TINY
    with tempfile.TemporaryDirectory() as scratch:
        rows, balances, ade_ratios = measure(preset, args, Path(scratch))
    headers = ["configuration", "student", "lr", "epochs", "batch", "seconds", "validation balance",
               "Ratio_acc", "test ADE-B / teacher", "test APD / teacher"]  # fmt: skip
    table = markdown_table(headers, rows)
    correlation = spearmanr(balances, ade_ratios).statistic if len(balances) > 2 else float("nan")
    print("\n" + table + f"\nSpearman rank correlation, validation balance vs test ADE-B ratio: {correlation:.3f}")
    if not args.no_record:
        notes = (f"{preset.name} preset, {'a micro teacher' if args.smoke else 'the bundled one-step teacher'}, "
                 f"{preset.stage2.windows_per_epoch:,} windows an epoch, 2 threads, one run at a time; "
                 f"test split K = {preset.eval_samples}. "
                 f"Spearman rank correlation of validation balance and test ADE-B ratio over the "
                 f"{len(balances)} students that did not explode: {correlation:.3f}. "
                 f"{time.perf_counter() - started:.0f} s in all.")  # fmt: skip
        append_results("Stage-2 settings" + (" (smoke)" if args.smoke else ""), table, notes, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Whether a busy host can choose the search's winner: the same tiny-preset student (2 x 256, random
weights: time does not depend on them) against its one-step teacher, timed `--repeats` times as a
trial times it, quiet and beside processes that take the CPU in bursts (50 ms busy, 150 ms idle,
one per core), two ways in turn:
- the paper's way, as trials timed before: the teacher's runs, then the student's, on the threads a
  worker gets (cores / N, for N = `--workers` and N = 1), Ratio_inf from the two means;
- as trials time now (swiftdiff/timing.py): alternated pairs on every core, the median of the
  paired ratios, more pairs while they disagree.
Each row gives Time_s / Time_t over the repeats: median, the range (max / min) and how many repeats
lie more than 10 % from the quiet median of the same way.

    python -m benchmarks.timing [--smoke] [--repeats 20] [--workers 2]
"""

import argparse
import statistics
import subprocess
import sys
from dataclasses import asdict
from functools import partial
from pathlib import Path

import torch

from benchmarks.latency import Case, build
from benchmarks.machine import RESULTS, append_results, markdown_table
from swiftdiff.data import H36M_CONFIG
from swiftdiff.presets import MICRO, TINY
from swiftdiff.timing import all_cores, time_against_teacher, time_predictions, torch_threads

BURST = """
import time
deadline = time.monotonic() + {seconds}
while time.monotonic() < deadline:
    busy = time.monotonic() + 0.050
    while time.monotonic() < busy:
        pass
    time.sleep(0.150)
"""


def paper_ratio(teacher, student, *, samples: int, runs: int, threads: int) -> float:
    """Time_s / Time_t as the paper computes it: two blocks of runs, the ratio of their means."""
    with torch_threads(threads):
        teacher_time = time_predictions(teacher, samples=samples, runs=runs).mean
        return time_predictions(student, samples=samples, runs=runs).mean / teacher_time


def robust_ratio(teacher, student, *, samples: int, runs: int) -> float:
    return time_against_teacher(teacher, student, samples=samples, runs=runs).ratio


def row(name: str, ratios: list[float], quiet: float) -> list[str]:
    far = sum(abs(ratio / quiet - 1) > 0.10 for ratio in ratios)
    return [name, f"{statistics.median(ratios):.4f}", f"{max(ratios) / min(ratios):.2f}x", f"{far} of {len(ratios)}"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="micro models, two repeats: checks the script works")
    parser.add_argument("--repeats", type=int, default=20, help="timings of each way and condition (default: 20)")
    parser.add_argument("--workers", type=int, default=2, help="workers the paper's way splits the cores among")
    parser.add_argument("--results", type=Path, default=RESULTS, help=f"file to append to (default: {RESULTS})")
    args = parser.parse_args(argv)
    preset = MICRO if args.smoke else TINY
    repeats = 2 if args.smoke else args.repeats
    cpu = torch.device("cpu")
    teacher = build(Case("one-step", "transfusion", {**asdict(preset.teacher), "dropout": 0.0}, 1), H36M_CONFIG,
                    preset.teacher_steps, cpu)  # fmt: skip
    student = build(Case("student", "swiftdiff", asdict(preset.student), 1), H36M_CONFIG, preset.teacher_steps, cpu)
    samples, runs = preset.eval_samples, 10
    ways = {
        f"means of two blocks, {threads} thread(s) (as 1 of {n} worker(s))": partial(paper_ratio, threads=threads)
        for n, threads in ((args.workers, max(1, all_cores() // args.workers)), (1, all_cores()))
    }
    ways[f"median of alternated pairs, {all_cores()} threads (any number of workers)"] = robust_ratio
    measured: dict[tuple[str, str], list[float]] = {}
    for condition in ("quiet", "busy"):
        stealers = []
        if condition == "busy":
            code = BURST.format(seconds=600)
            stealers = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(all_cores())]
        try:
            for _ in range(repeats):  # the ways in turn, so all meet the same bursts
                for way, ratio in ways.items():
                    measured.setdefault((way, condition), []).append(
                        ratio(teacher, student, samples=samples, runs=runs)
                    )
        finally:
            for stealer in stealers:
                stealer.kill()
                stealer.wait()
    rows = [
        row(f"{way}, {condition}", measured[way, condition], statistics.median(measured[way, "quiet"]))
        for way in ways for condition in ("quiet", "busy")
    ]  # fmt: skip
    header = ["timing, host", "Time_s / Time_t (median)", "max / min", "repeats > 10 % from quiet"]
    table = markdown_table(header, rows)
    print(table)
    title = f"Timing on a busy host ({preset.name} sizes)"
    notes = (f"`python -m benchmarks.timing{' --smoke' if args.smoke else ''} --repeats {repeats} --workers "
             f"{args.workers}`; K = {samples}, {runs} runs (pairs) a timing; busy: {all_cores()} processes of "
             "50 ms busy / 150 ms idle.")  # fmt: skip
    append_results(title + (" (smoke)" if args.smoke else ""), table, notes, path=args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

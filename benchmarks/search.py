"""Search quality on the demo study, measured on the test split: for each approach, sampler and seed
a real study (create, then launch with the demo's workers, real stage-2 trials), and after n
completed trials the best trial by the study's objective with its test ADE-B and APD (K = 50) as
ratios to the one-step teacher's, against the wall-clock minutes the study had run.

Approaches:
    now      studies/demo.yaml as shipped
    before   the demo as it was before the search-quality work: stage-2 batches of 128 (the tiny
             preset's old setting), learning rates up to 0.1, no preset first trial. The value
             softening above the last pose is in the code, so both run with it.

    python -m benchmarks.search [--smoke] [--approaches now before] [--samplers GPSampler ...]
                                [--seeds 0 1] [--trials 8]
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import optuna
import torch
import yaml
from optuna.trial import TrialState

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from benchmarks.service import micro_setup, micro_study, swiftdiff
from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.prediction import Predictor, evaluate
from swiftdiff.study.artifacts import study_artifacts
from swiftdiff.study.coordinator import spec_data, study_teacher
from swiftdiff.study.reading import export_trial
from swiftdiff.study.spec import SAMPLERS, spec_from_dict
from swiftdiff.study.storage import open_storage

DEMO = Path("studies/demo.yaml")
CPU = torch.device("cpu")
SAMPLES = 50


def approach_spec(base: dict, approach: str) -> dict:
    if approach == "now":
        return base
    space = {**base["search_space"], "lr": {"low": 1.0e-3, "high": 1.0e-1, "log": True}}
    return {**base, "search_space": space, "training": {**base.get("training", {}), "batch_size": 128},
            "sampler": {**base["sampler"], "start_with_preset": False}}  # fmt: skip


def run_study(root: Path, spec: dict, name: str, home: Path) -> optuna.Study:
    path = root / f"{name}.yaml"
    path.write_text(yaml.safe_dump({**spec, "name": name}))
    url = f"sqlite:///{root / 'search.db'}"
    common = ["--storage", url, "--home", str(home)]
    swiftdiff("create", "--spec", str(path), "--quiet", *common)
    swiftdiff("launch", "--study", name, "-n", str(spec["budget"]["parallel"]), "--quiet", *common)
    return optuna.load_study(study_name=name, storage=open_storage(url))


class TestScores:
    """Test ADE-B and APD of trials' students and of their teacher, each evaluated once."""

    def __init__(self, home: Path) -> None:
        self.home, self.cache, self.teachers = home, {}, {}

    def ratios(self, study: optuna.Study, trial) -> tuple[float, float]:
        record = study.user_attrs["swiftdiff"]
        data = spec_data(spec_from_dict(record["spec"]), self.home)
        if record["teacher_key"] not in self.teachers:
            teacher = study_teacher(record, self.home).predictor(CPU)
            self.teachers[record["teacher_key"]] = evaluate(teacher, data, samples=SAMPLES, progress=False)
        key = (study.study_name, trial.number)
        if key not in self.cache:
            with tempfile.TemporaryDirectory() as folder:
                path = export_trial(study, trial, study_artifacts(record, self.home), Path(folder) / "trial.pt")
                predictor = Predictor.from_checkpoint(load_checkpoint(path), CPU)
            self.cache[key] = evaluate(predictor, data, samples=SAMPLES, progress=False)
        student, teacher = self.cache[key], self.teachers[record["teacher_key"]]
        return student["ADE-B"] / teacher["ADE-B"], student["APD"] / teacher["APD"]


def curve(study: optuna.Study, checkpoints: list[int], scores: TestScores) -> list[tuple[float, float, float, float]]:
    """(minutes since the first trial started, best value, its test ADE-B ratio, APD ratio) after
    the first n completed trials, for each n."""
    done = sorted(study.get_trials(states=(TrialState.COMPLETE,)), key=lambda t: t.datetime_complete)
    start = min(t.datetime_start for t in study.get_trials() if t.datetime_start)
    points = []
    for n in checkpoints:
        best = min(done[:n], key=lambda t: t.value)
        minutes = (done[n - 1].datetime_complete - start).total_seconds() / 60
        points.append((minutes, best.value, *scores.ratios(study, best)))
    return points


def _mean(values: list[float], digits: int) -> str:
    spread = f" ± {statistics.stdev(values):.{digits}f}" if len(values) > 1 else ""
    return f"{statistics.mean(values):.{digits}f}{spread}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="3 micro trials per study, one seed")
    parser.add_argument("--approaches", nargs="+", choices=("now", "before"), default=["now", "before"])
    parser.add_argument("--samplers", nargs="+", choices=SAMPLERS, help="default: all three (--smoke: GPSampler)")
    parser.add_argument("--trials", type=int, help="trials per study (default: the demo spec's)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--home", type=Path, default=Path("storage"), help="where the demo's teacher is cached")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    print(describe(), flush=True)
    rows, started = [], time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        if args.smoke:  # the micro preset's trials, so the script's whole path runs in seconds
            home = micro_setup(root)
            base = yaml.safe_load(micro_study(root, "search", 3, parallel=2).read_text())
            seeds = [0]
        else:
            home, base, seeds = args.home, yaml.safe_load(DEMO.read_text()), args.seeds
        trials = 3 if args.smoke else args.trials or base["budget"]["trials"]
        checkpoints = sorted({max(1, trials // 2), trials})
        scores = TestScores(home)
        samplers = args.samplers or (["GPSampler"] if args.smoke else list(SAMPLERS))
        for approach in args.approaches:
            for sampler in samplers:
                curves = []
                for seed in seeds:
                    spec = approach_spec(base, approach)
                    spec = {**spec, "sampler": {**spec["sampler"], "type": sampler, "seed": seed},
                            "budget": {**spec["budget"], "trials": trials}}  # fmt: skip
                    study = run_study(root, spec, f"{approach}-{sampler}-{seed}", home)
                    curves.append(curve(study, checkpoints, scores))
                    print(approach, sampler, seed, [tuple(round(v, 3) for v in p) for p in curves[-1]], flush=True)
                for index, n in enumerate(checkpoints):
                    points = [c[index] for c in curves]
                    rows.append([
                        approach, sampler, str(n), _mean([p[0] for p in points], 1), _mean([p[1] for p in points], 3),
                        _mean([p[2] for p in points], 3), _mean([p[3] for p in points], 3),
                        " ".join(f"{p[2]:.3f}/{p[3]:.2f}" for p in points),
                    ])  # fmt: skip
    headers = ["approach", "sampler", "after n trials", "minutes", "best balance", "its test ADE-B / teacher",
               "its test APD / teacher", "per seed (ADE-B / APD ratios)"]  # fmt: skip
    table = markdown_table(headers, rows)
    print("\n" + table)
    if not args.no_record:
        what = "micro study" if args.smoke else f"demo study ({DEMO}), real stage-2 trials"
        notes = (f"{what}, {trials} trials, seeds {' '.join(map(str, seeds))}, {base['budget']['parallel']} workers, "
                 f"test split K = {SAMPLES}; {time.perf_counter() - started:.0f} s in all.")  # fmt: skip
        append_results("Search quality on the test split" + (" (smoke)" if args.smoke else ""), table, notes,
                       args.results)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())

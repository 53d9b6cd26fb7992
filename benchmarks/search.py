"""Search quality on the demo study: the best objective after 8, 16 and 24 trials for GPSampler,
random search and TPE, at the same budget and parallelism, over several seeds. Each run is a real
study (create, then launch with the demo's number of workers), differing only in sampler.type and
sampler.seed.

    python -m benchmarks.search [--smoke] [--epochs E] [--seeds 0 1 2] [--trials 24]
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import optuna
import yaml
from optuna.trial import TrialState

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from benchmarks.service import micro_setup, micro_study, swiftdiff
from swiftdiff.study.spec import SAMPLERS
from swiftdiff.study.storage import open_storage

DEMO = Path("studies/demo.yaml")


def best_so_far(study: optuna.Study, checkpoints: list[int]) -> list[float]:
    """The best value among the first n completed trials (in order of completion), for each n."""
    done = sorted(study.get_trials(states=(TrialState.COMPLETE,)), key=lambda t: t.datetime_complete)
    return [min(t.value for t in done[:n]) for n in checkpoints]


def demo_spec(epochs: int | None) -> dict:
    spec = yaml.safe_load(DEMO.read_text())
    if epochs:
        spec["training"] = {**spec.get("training", {}), "epochs": epochs}
    return spec


def run_study(root: Path, spec: dict, sampler: str, seed: int, trials: int, home: Path) -> optuna.Study:
    name = f"search-{sampler}-{seed}"
    spec = {**spec, "name": name, "sampler": {**spec["sampler"], "type": sampler, "seed": seed},
            "budget": {**spec["budget"], "trials": trials}}  # fmt: skip
    path = root / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    url = f"sqlite:///{root / 'search.db'}"
    common = ["--storage", url, "--home", str(home)]
    swiftdiff("create", "--spec", str(path), "--quiet", *common)
    swiftdiff("launch", "--study", name, "-n", str(spec["budget"]["parallel"]), "--quiet", *common)
    return optuna.load_study(study_name=name, storage=open_storage(url))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="3 micro trials per study, one seed")
    parser.add_argument("--epochs", type=int, help="stage-2 epochs per trial (default: the demo spec's)")
    parser.add_argument("--trials", type=int, default=24)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--home", type=Path, default=Path("storage"), help="where the demo's teacher is cached")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    trials, seeds = (3, [0]) if args.smoke else (args.trials, args.seeds)
    checkpoints = [n for n in (8, 16, 24) if n <= trials] or [trials]
    print(describe(), flush=True)
    rows, started = [], time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        if args.smoke:  # the micro preset's trials, so the script's whole path runs in seconds
            home = micro_setup(root)
            spec = yaml.safe_load(micro_study(root, "search", trials, parallel=2).read_text())
        else:
            home, spec = args.home, demo_spec(args.epochs)
        for sampler in SAMPLERS:
            curves = []
            for seed in seeds:
                study = run_study(root, spec, sampler, seed, trials, home)
                curves.append(best_so_far(study, checkpoints))
                print(sampler, seed, [f"{value:.4f}" for value in curves[-1]], flush=True)
            for index, n in enumerate(checkpoints):
                values = [curve[index] for curve in curves]
                spread = f" ± {statistics.stdev(values):.4f}" if len(values) > 1 else ""
                rows.append([sampler, str(n), f"{statistics.mean(values):.4f}{spread}",
                             " ".join(f"{value:.4f}" for value in values)])  # fmt: skip
    table = markdown_table(["sampler", "after n trials", "best balance (mean ± sd over seeds)", "per seed"], rows)
    print("\n" + table)
    if not args.no_record:
        what = "micro study" if args.smoke else f"demo study, {spec['training']['epochs']} stage-2 epochs per trial"
        notes = f"{what}, {trials} trials, {len(seeds)} seed(s), {spec['budget']['parallel']} workers; " \
                f"{time.perf_counter() - started:.0f} s in all."  # fmt: skip
        append_results("Search quality" + (" (smoke)" if args.smoke else ""), table, notes, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

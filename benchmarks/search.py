"""The search's gain, measured on the test split: for each arm and seed a real study (create, then
launch with the spec's workers, real stage-2 trials); each arm's winner is its best trial by the
study's validation objective, reported with its test ADE-B and APD (K = 50) as ratios to the
one-step teacher's and the wall-clock minutes the study had run.

Arms (the spec is studies/demo.yaml on the synthetic default, studies/mocap.yaml with --data):
    preset     the preset's own student alone, trained with 5 seeds (5 trials of the same
               parameters): its spread is the noise floor every search must beat
    shipped    the spec as shipped: the preset's student first, then the GP
    no-preset  the spec without the preset's first trial (start_with_preset: false)
    random     the spec with random search in place of the GP
    tpe        the spec with TPE in place of the GP
    before     the demo as it was before the search-quality work: stage-2 batches of 128, learning
               rates up to 0.1, no preset first trial

    python -m benchmarks.search [--smoke] [--arms preset shipped ...] [--seeds 0 1] [--trials 8]
                                [--data DIR --home DIR [--weak-validation]]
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
from benchmarks.service import micro_setup, micro_study, swiftdiff, trial_span
from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.prediction import Predictor, evaluate
from swiftdiff.study.artifacts import study_artifacts
from swiftdiff.study.coordinator import spec_data, study_teacher
from swiftdiff.study.reading import export_trial
from swiftdiff.study.spec import preset_label, spec_from_dict
from swiftdiff.study.storage import open_storage

DEMO, MOCAP = Path("studies/demo.yaml"), Path("studies/mocap.yaml")
CPU = torch.device("cpu")
SAMPLES = 50
ARMS = ("preset", "shipped", "no-preset", "random", "tpe", "before")
PRESET_SEEDS = 5


def arm_spec(base: dict, arm: str, seed: int, trials: int) -> dict:
    """The spec `arm` runs with sampler seed `seed`; `trials` for a searching arm."""
    sampler = {**base["sampler"], "seed": seed}
    spec = {**base, "budget": {**base["budget"], "trials": trials}}
    if arm == "preset":  # its trials are enqueued: the sampler proposes nothing
        return {**spec, "budget": {**spec["budget"], "trials": PRESET_SEEDS},
                "sampler": {**sampler, "start_with_preset": False}}  # fmt: skip
    if arm == "no-preset":
        sampler["start_with_preset"] = False
    if arm in ("random", "tpe"):
        sampler["type"] = {"random": "RandomSampler", "tpe": "TPESampler"}[arm]
    if arm == "before":
        space = {**base["search_space"], "lr": {"low": 1.0e-3, "high": 1.0e-1, "log": True}}
        training = {**base.get("training", {}), "batch_size": 128}
        return {**spec, "search_space": space, "training": training, "sampler": {**sampler, "start_with_preset": False}}
    return {**spec, "sampler": sampler}


def run_study(root: Path, spec: dict, name: str, home: Path, create_args: list[str], arm: str) -> optuna.Study:
    path = root / f"{name}.yaml"
    path.write_text(yaml.safe_dump({**spec, "name": name}))
    url = f"sqlite:///{root / 'search.db'}"
    common = ["--storage", url, "--home", str(home)]
    swiftdiff("create", "--spec", str(path), "--quiet", *common, *create_args)
    if arm == "preset":
        study = optuna.load_study(study_name=name, storage=open_storage(url))
        parsed = spec_from_dict(spec)
        for _ in range(PRESET_SEEDS):  # each trial number draws its own training seed
            study.enqueue_trial(parsed.preset_params(), user_attrs={"proposed_by": preset_label(parsed.preset)})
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


def _mean(values: list[float], digits: int) -> str:
    spread = f" ± {statistics.stdev(values):.{digits}f}" if len(values) > 1 else ""
    return f"{statistics.mean(values):.{digits}f}{spread}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="3 micro trials per study, one seed")
    parser.add_argument("--arms", nargs="+", choices=ARMS, help="default: all but before (--smoke: preset, shipped)")
    parser.add_argument("--trials", type=int, help="trials per searching study (default: the spec's)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--data", type=Path, help="an imported dataset: studies/mocap.yaml on it (default: the demo)")
    parser.add_argument("--home", type=Path, default=Path("storage"), help="where the spec's teacher is cached")
    parser.add_argument("--weak-validation", action="store_true", help="passed to create: a validation split that "
                        "barely separates the teacher from holding still")  # fmt: skip
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    print(describe(), flush=True)
    rows, started = [], time.perf_counter()
    create_args = ["--weak-validation"] if args.weak_validation else []
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        if args.smoke:  # the micro preset's trials, so the script's whole path runs in seconds
            home = micro_setup(root)
            base = yaml.safe_load(micro_study(root, "search", 3, parallel=2).read_text())
            base["sampler"] |= {"start_with_preset": True}
            seeds, source = [0], "micro study"
        elif args.data is not None:
            home, base, seeds = args.home, yaml.safe_load(MOCAP.read_text()), args.seeds
            base["data"], source = str(args.data.resolve()), f"{MOCAP} on {args.data}"
        else:
            home, base, seeds, source = args.home, yaml.safe_load(DEMO.read_text()), args.seeds, str(DEMO)
        trials = 3 if args.smoke else args.trials or base["budget"]["trials"]
        scores = TestScores(home)
        arms = args.arms or (["preset", "shipped"] if args.smoke else [arm for arm in ARMS if arm != "before"])
        for arm in arms:
            points = []
            for seed in seeds:
                spec = arm_spec(base, arm, seed, trials)
                study = run_study(root, spec, f"{arm}-{seed}", home, create_args, arm)
                added = seed_points(study, arm, scores)
                points += added
                print(arm, seed, [tuple(round(v, 3) for v in p) for p in added], flush=True)
                if arm == "preset":  # the preset's student is the same whatever the sampler's seed
                    break
            rows.append(arm_row(arm, points))
    headers = ["arm", "studies", "minutes", "winner's validation value", "its test ADE-B / teacher",
               "its test APD / teacher", "each (ADE-B / APD ratios)"]  # fmt: skip
    table = markdown_table(headers, rows)
    print("\n" + table)
    if not args.no_record:
        notes = (f"{source}, {trials} trials a searching study ({PRESET_SEEDS} for the preset arm), seeds "
                 f"{' '.join(map(str, seeds))}, {base['budget']['parallel']} workers, test split K = {SAMPLES}; "
                 f"{time.perf_counter() - started:.0f} s in all.")  # fmt: skip
        append_results("The search's gain on the test split" + (" (smoke)" if args.smoke else ""), table, notes,
                       args.results)  # fmt: skip
    return 0


def seed_points(study: optuna.Study, arm: str, scores: "TestScores") -> list[tuple[float, float, float, float]]:
    """(minutes, validation value, test ADE-B ratio, APD ratio): the study's winner by validation,
    or for the preset arm every trial (each one seed of the same student)."""
    done = study.get_trials(states=(TrialState.COMPLETE,))
    minutes = trial_span(done) / 60
    chosen = done if arm == "preset" else [min(done, key=lambda t: t.value)]
    return [(minutes, trial.value, *scores.ratios(study, trial)) for trial in chosen]


def arm_row(arm: str, points: list[tuple[float, float, float, float]]) -> list[str]:
    studies = f"{len(points)} stud{'y' if len(points) == 1 else 'ies'}"
    what = f"{len(points)} seeds of one student" if arm == "preset" else studies
    return [
        arm, what, _mean([p[0] for p in points], 1), _mean([p[1] for p in points], 3),
        _mean([p[2] for p in points], 3), _mean([p[3] for p in points], 3),
        " ".join(f"{p[2]:.3f}/{p[3]:.2f}" for p in points),
    ]  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())

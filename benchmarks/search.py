"""The search's gain, measured on the test split: for each arm and seed a real study (create, then
launch with the spec's workers, real stage-2 trials); each arm's winner is its best trial by the
study's validation objective, reported with its test ADE-B and APD (K = 50) as ratios to the
one-step teacher's, its balance on the test split (eq. 14 with Ratio_err on test pairs built as the
validation pairs are, Ratio_acc from the test ADE-B at K = 50, Ratio_inf as the trial timed it: a
student's time does not depend on the split) and the minutes its trials ran.

Arms (the spec is studies/demo.yaml on the synthetic default, studies/mocap.yaml with --data):
    preset     the preset's own student alone, trained with 5 seeds (5 trials of the same
               parameters): its spread is the noise floor every search must beat
    shipped    the spec as shipped: the preset's student first, then the GP
    no-preset  the spec without the preset's first trial (start_with_preset: false)
    random     the spec with random search in place of the GP
    tpe        the spec with TPE in place of the GP (multivariate, as BOHB uses it)
    before     the demo as it was before the search-quality work: stage-2 batches of 128, learning
               rates up to 0.1, no preset first trial
    narrow     the shipped spec in the part of its space where the searching arms' students scored
               well on validation (NARROW): the GP's proposals no longer spent on its corners
    neighbours the shipped spec with the preset's two smaller neighbours after its own trial (one
               layer fewer; half as wide: `sampler.start_with_neighbours`, which studies/demo.yaml
               now ships with), then the spec's sampler
    gp-pruned  the shipped spec with its GP shown the pruned trials at their last rung's value
               (`sampler.consider_pruned_trials`): under successive halving the GP otherwise waits
               for n_startup_trials completed trials, which a short study may never have
    confirm    the shipped spec, then its CONFIRM_TOP best architectures by validation trained again
               with CONFIRM_SEEDS fresh seeds each; the winner is the architecture with the best mean
               validation balance, and its best-validated seed the student reported (a study of
               trials + CONFIRM_TOP x CONFIRM_SEEDS trials: more wall clock than the other arms)

    python -m benchmarks.search [--smoke] [--arms preset shipped ...] [--seeds 0 1] [--trials 8]
                                [--data DIR --home DIR [--weak-validation]] [--db FILE] [--every-trial]
                                [--equal-compute]

Every study is charged in core-minutes: the minutes in which any of its trials was running, times
the host's cores (its workers use them all; the teacher is built before and is not charged, nor are
the workers' start-ups between the rounds of a study launched more than once).
--equal-compute gives the preset arm the searching arms' mean charge instead of its 5 seeds: the
preset's student is trained in rounds of the spec's workers for as long as another round fits that
charge (one round at least), and reported twice, as the mean of its seeds and as its best-validated
seed (the one a user who trained that many seeds would keep).

--db FILE keeps the studies (named ARM-SEED) in that SQLite file: a run stopped early goes on where
it stopped, and a finished one is scored again without training anything. --every-trial scores
every trained student of those studies on the test split too and reports how well the validation
balance ranks them (Spearman against the test balance and the test ADE-B ratio).
"""

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import optuna
import torch
import yaml
from optuna.trial import TrialState
from scipy.stats import spearmanr

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from benchmarks.service import micro_setup, micro_study, swiftdiff
from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.objectives import balance, error_ratio, relative_change
from swiftdiff.prediction import Predictor, evaluate, outputs_on_pairs
from swiftdiff.records import RECORD, Origin, StudyRecord, question, read_trial
from swiftdiff.study.artifacts import study_artifacts
from swiftdiff.study.inputs import spec_data, study_teacher
from swiftdiff.study.reading import export_trial
from swiftdiff.study.spec import preset_label, spec_from_dict
from swiftdiff.study.storage import open_storage
from swiftdiff.teachers.validation import ValidationSet, make_validation_set

DEMO, MOCAP = Path("studies/demo.yaml"), Path("studies/mocap.yaml")
CPU = torch.device("cpu")
SAMPLES = 50
DEFAULT_ARMS = ("preset", "shipped", "no-preset", "random", "tpe")
ARMS = (*DEFAULT_ARMS, "before", "narrow", "neighbours", "gp-pruned", "confirm")
# From the validation balance of the 64 trials of the eight searching studies (four arms, seeds 0
# and 1) on the synthetic default (RESULTS.md, "The search's gain on the synthetic default, seeds 0
# and 1"): 22 of the 23 that scored under 1.9 were 128 wide or more (the other a 3 x 96), all at lr
# 5.1e-3 to 3.0e-2; all 12 of width 64 scored 2.28-3.62, 9 of the 10 below lr 6e-3 2.30-3.72, and
# all 12 above lr 3.5e-2 2.28-8.53.
NARROW = {
    "lr": {"low": 6.0e-3, "high": 3.5e-2, "log": True},
    "num_layers": {"low": 1, "high": 4},
    "latent_dim": {"low": 128, "high": 256, "step": 32},
}
PRESET_SEEDS = 5
# One student's training seed moves its validation balance as much as the gaps between
# architectures (RESULTS.md, both corpora): the confirm arm averages that out over the leaders.
CONFIRM_TOP, CONFIRM_SEEDS = 2, 2
CONFIRMATION = "the confirmation of a leading architecture"


def arm_spec(base: dict, arm: str, seed: int, trials: int, equal_compute: bool = False) -> dict:
    """The spec `arm` runs with sampler seed `seed`; `trials` for a searching arm (the preset arm
    starts with PRESET_SEEDS, or with one round of its workers where its charge buys the rest)."""
    sampler = {**base["sampler"], "seed": seed}
    spec = {**base, "budget": {**base["budget"], "trials": trials}}
    if arm == "preset":  # its trials are enqueued: the sampler proposes nothing
        seeds = base["budget"]["parallel"] if equal_compute else PRESET_SEEDS
        unpruned = {name: value for name, value in spec.items() if name != "pruner"}  # seeds run to the end
        return {**unpruned, "budget": {**spec["budget"], "trials": seeds},
                "sampler": {**sampler, "start_with_preset": False, "start_with_neighbours": False}}  # fmt: skip
    if arm == "no-preset":
        sampler["start_with_preset"] = False
    if arm in ("random", "tpe"):
        sampler["type"] = {"random": "RandomSampler", "tpe": "TPESampler"}[arm]
    if arm == "before":
        space = {**base["search_space"], "lr": {"low": 1.0e-3, "high": 1.0e-1, "log": True}}
        training = {**base.get("training", {}), "batch_size": 128}
        before = {**sampler, "start_with_preset": False, "start_with_neighbours": False}
        return {**spec, "search_space": space, "training": training, "sampler": before}
    if arm == "neighbours":
        sampler["start_with_neighbours"] = True
    if arm == "gp-pruned":
        sampler["consider_pruned_trials"] = True
    if arm == "narrow":
        return {**spec, "search_space": NARROW, "sampler": sampler}
    return {**spec, "sampler": sampler}


def run_study(
    root: Path, url: str, spec: dict, name: str, home: Path, create_args: list[str], arm: str,
    preset_budget: float | None = None,
) -> optuna.Study:  # fmt: skip
    """The study `name` run to its budget: created first unless the database holds it (then it is
    resumed; a complete one is only read). `preset_budget`: the preset arm's core-minutes, its
    seeds bought with them (buy_preset_seeds) instead of PRESET_SEEDS."""
    common = ["--storage", url, "--home", str(home)]
    if name not in optuna.get_all_study_names(storage=open_storage(url)):
        path = root / f"{name}.yaml"
        path.write_text(yaml.safe_dump({**spec, "name": name}))
        swiftdiff("create", "--spec", str(path), "--quiet", *common, *create_args)
        if arm == "preset":
            study = optuna.load_study(study_name=name, storage=open_storage(url))
            parsed = spec_from_dict(spec)
            preset_question = question(Origin.PRESET, preset_label(parsed.preset))
            for _ in range(spec["budget"]["trials"]):  # each trial number draws its own training seed
                study.enqueue_trial(parsed.preset_params(), user_attrs=preset_question)
    launch = ["launch", "--study", name, "-n", str(spec["budget"]["parallel"]), "--quiet", *common]
    study = optuna.load_study(study_name=name, storage=open_storage(url))
    if len(study.get_trials(states=FINISHED)) < StudyRecord.read(study.user_attrs).spec["budget"]["trials"]:
        swiftdiff(*launch)
        study = optuna.load_study(study_name=name, storage=open_storage(url))
    if arm == "confirm" and not any(read_trial(t).proposed_by == CONFIRMATION for t in study.trials):
        enqueue_confirmation(study)
        swiftdiff(*launch)
        study = optuna.load_study(study_name=name, storage=open_storage(url))
    if arm == "preset" and preset_budget is not None:
        buy_preset_seeds(study, launch, preset_budget)
        study = optuna.load_study(study_name=name, storage=open_storage(url))
    return study


def architecture(trial) -> tuple:
    return tuple(sorted(trial.params.items()))


CORES = os.cpu_count() or 1
FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)


def busy_minutes(trials: list) -> float:
    """Minutes in which at least one of `trials` was running (the union of their runs)."""
    seconds, end = 0.0, None
    for trial in sorted(trials, key=lambda t: t.datetime_start):
        start, stop = trial.datetime_start, trial.datetime_complete
        if end is None or start > end:
            seconds, end = seconds + (stop - start).total_seconds(), stop
        elif stop > end:
            seconds, end = seconds + (stop - end).total_seconds(), stop
    return seconds / 60


def core_minutes(study: optuna.Study) -> float:
    """The study's charge: the minutes its finished trials ran in, times the host's cores."""
    return busy_minutes(study.get_trials(states=FINISHED)) * CORES


def buy_preset_seeds(study: optuna.Study, launch: list[str], budget: float) -> None:
    """More seeds of the preset's student, a round of `parallel` at a time, while another round
    fits in `budget` core-minutes (the study's first round measured what a round costs)."""
    parsed = spec_from_dict(StudyRecord.read(study.user_attrs).spec)
    parallel = parsed.budget.parallel
    while True:
        done = study.get_trials(states=FINISHED)
        spent = core_minutes(study)
        per_round = spent / max(1, math.ceil(len(done) / parallel))
        if spent + per_round > budget:
            return
        for _ in range(parallel):
            study.enqueue_trial(parsed.preset_params(), user_attrs=question(Origin.PRESET, preset_label(parsed.preset)))
        grow_budget(study, parallel)
        swiftdiff(*launch)


def grow_budget(study: optuna.Study, trials: int) -> None:
    """`trials` more in the study's budget, so that its workers run what was enqueued."""
    record = StudyRecord.read(study.user_attrs)
    budget = {**record.spec["budget"], "trials": record.spec["budget"]["trials"] + trials}
    study.set_user_attr(RECORD, replace(record, spec={**record.spec, "budget": budget}).as_attribute())


def trained(study: optuna.Study) -> list:
    return [t for t in study.get_trials(states=(TrialState.COMPLETE,)) if read_trial(t).diverged is None]


def enqueue_confirmation(study: optuna.Study) -> None:
    """The finished search's CONFIRM_TOP best architectures, each enqueued CONFIRM_SEEDS more times
    (a trial's training seed follows its number), and the study's budget grown to hold them."""
    leaders = []
    for trial in sorted(trained(study), key=lambda t: t.value):
        if architecture(trial) not in map(architecture, leaders):
            leaders.append(trial)
    for trial in leaders[:CONFIRM_TOP]:
        for _ in range(CONFIRM_SEEDS):
            study.enqueue_trial(trial.params, user_attrs=question(Origin.ENQUEUED, CONFIRMATION))
    grow_budget(study, CONFIRM_SEEDS * len(leaders[:CONFIRM_TOP]))


def confirmed_winner(study: optuna.Study):
    """The best-validated trial of the confirmed architecture whose seeds score the best mean."""
    seeds: dict[tuple, list] = {}
    for trial in trained(study):
        seeds.setdefault(architecture(trial), []).append(trial)
    confirmed = [group for group in seeds.values() if len(group) > 1]
    best = min(confirmed, key=lambda group: statistics.mean(t.value for t in group))
    return min(best, key=lambda t: t.value)


@dataclass(frozen=True)
class Point:
    """One winner (or, for the preset arm, one seed) as the table reports it."""

    minutes: float
    core_minutes: float
    student: str
    validation: float
    ratio_inf: float
    test_balance: float
    ade_b: float  # test ADE-B / the teacher's
    apd: float  # test APD / the teacher's


class TestScores:
    """Test ADE-B, APD and Ratio_err of trials' students and of their teacher, each evaluated once."""

    def __init__(self, home: Path) -> None:
        self.home, self.cache, self.teachers, self.data = home, {}, {}, {}

    def _teacher(self, record: StudyRecord, data) -> tuple[dict, ValidationSet]:
        """The teacher's test metrics and its outputs on test pairs drawn as its validation pairs are
        (as many, spread over every test window)."""
        if record.teacher_key not in self.teachers:
            cached = study_teacher(record, self.home)
            teacher = cached.predictor(CPU)
            metrics = evaluate(teacher, data, samples=SAMPLES, progress=False)
            size = spec_from_dict(record.spec).validation.pairs or cached.manifest.validation["pairs"]
            test = torch.from_numpy(data.windows("test"))
            pairs = make_validation_set(teacher, test, pairs=size, acc_samples=1, seed=0)
            self.teachers[record.teacher_key] = metrics, pairs
        return self.teachers[record.teacher_key]

    def point(self, study: optuna.Study, trial, minutes: float) -> Point:
        """`minutes`: the study's wall clock, charged as `minutes` x the host's cores."""
        record = StudyRecord.read(study.user_attrs)
        spec = spec_from_dict(record.spec)
        if record.teacher_key not in self.data:  # a teacher key names its data
            self.data[record.teacher_key] = spec_data(spec, self.home)
        data = self.data[record.teacher_key]
        teacher, pairs = self._teacher(record, data)
        key = (study.study_name, trial.number)
        if key not in self.cache:
            with tempfile.TemporaryDirectory() as folder:
                path = export_trial(study, trial, study_artifacts(record, self.home), Path(folder) / "trial.pt")
                predictor = Predictor.from_checkpoint(load_checkpoint(path), CPU)
            metrics = evaluate(predictor, data, samples=SAMPLES, progress=False)
            f_student = outputs_on_pairs(predictor, pairs.x_obs, pairs.eps, pairs.inpaint_noise)
            self.cache[key] = metrics, error_ratio(pairs.teacher_outputs, f_student)
        student, ratio_err = self.cache[key]
        ratio_inf = read_trial(trial).terms.ratio_inf
        ratio_acc = relative_change(student["ADE-B"], teacher["ADE-B"])
        return Point(
            minutes, minutes * CORES,
            f"{trial.params['num_layers']} x {trial.params['latent_dim']}, lr {trial.params['lr']:.2g}",
            trial.value, ratio_inf, balance(ratio_err, ratio_acc, ratio_inf, spec.weights),
            student["ADE-B"] / teacher["ADE-B"], student["APD"] / teacher["APD"],
        )  # fmt: skip


def _mean(values: list[float], digits: int) -> str:
    spread = f" ± {statistics.stdev(values):.{digits}f}" if len(values) > 1 else ""
    return f"{statistics.mean(values):.{digits}f}{spread}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="3 micro trials per study, one seed")
    parser.add_argument("--arms", nargs="+", choices=ARMS,
                        help=f"default: {' '.join(DEFAULT_ARMS)} (--smoke: preset, shipped)")  # fmt: skip
    parser.add_argument("--trials", type=int, help="trials per searching study (default: the spec's)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--data", type=Path, help="an imported dataset: studies/mocap.yaml on it (default: the demo)")
    parser.add_argument("--home", type=Path, default=Path("storage"), help="where the spec's teacher is cached")
    parser.add_argument("--weak-validation", action="store_true", help="passed to create: a validation split that "
                        "barely separates the teacher from holding still")  # fmt: skip
    parser.add_argument("--db", type=Path, help="the studies' SQLite file, kept (default: a temporary one); "
                        "a study ARM-SEED it already holds is resumed, or only scored when complete")  # fmt: skip
    parser.add_argument("--every-trial", action="store_true", help="also score every trained student on the "
                        "test split: how validation ranks them")  # fmt: skip
    parser.add_argument("--equal-compute", action="store_true", help="give the preset arm the searching arms' mean "
                        "core-minutes and report its best-validated seed too")  # fmt: skip
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    print(describe(), flush=True)
    rows, studies, started = [], [], time.perf_counter()
    create_args = ["--weak-validation"] if args.weak_validation else []
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        url = f"sqlite:///{(args.db or root / 'search.db').resolve()}"
        if args.smoke:  # the micro preset's trials, so the script's whole path runs in seconds
            work = root if args.db is None else args.db.with_suffix(".smoke")  # kept beside a kept database
            home = work / "home" if (work / "home").is_dir() else micro_setup(work)
            base = yaml.safe_load(micro_study(work, "search", 3, parallel=2).read_text())
            base["sampler"] |= {"start_with_preset": True}
            seeds, source = [0], "micro study"
        elif args.data is not None:
            home, base, seeds = args.home, yaml.safe_load(MOCAP.read_text()), args.seeds
            base["data"], source = str(args.data.resolve()), f"{MOCAP} on {args.data}"
        else:
            home, base, seeds, source = args.home, yaml.safe_load(DEMO.read_text()), args.seeds, str(DEMO)
        trials = 3 if args.smoke else args.trials or base["budget"]["trials"]
        scores = TestScores(home)
        arms = args.arms or (["preset", "shipped"] if args.smoke else list(DEFAULT_ARMS))
        if args.equal_compute:  # the preset arm last: it is charged what the searching arms spent
            arms = [arm for arm in arms if arm != "preset"] + ["preset"]
        charges = []
        for arm in arms:
            points = []
            for seed in seeds:
                budget = statistics.mean(charges) if args.equal_compute and arm == "preset" and charges else None
                spec = arm_spec(base, arm, seed, trials, equal_compute=budget is not None)
                study = run_study(root, url, spec, f"{arm}-{seed}", home, create_args, arm, preset_budget=budget)
                studies.append(study)
                if arm != "preset":
                    charges.append(core_minutes(study))
                added = seed_points(study, arm, scores)
                points += added
                print(arm, seed, *(f"{p.student}: {p.validation:.3f} / {p.test_balance:.3f} / {p.ade_b:.3f}"
                                   for p in added), flush=True)  # fmt: skip
                if arm == "preset":  # the preset's student is the same whatever the sampler's seed
                    break
            rows.append(arm_row(arm, points))
            if arm == "preset" and args.equal_compute:
                rows.append(arm_row("preset, best-validated seed", [min(points, key=lambda p: p.validation)]))
        ranking = validation_ranking(studies, scores) if args.every_trial else ""
    headers = ["arm", "studies", "minutes", "core-minutes", "winner's validation balance", "its test balance",
               "its Ratio_inf", "its test ADE-B / teacher", "its test APD / teacher",
               "each winner (ADE-B / APD ratios)"]  # fmt: skip
    table = markdown_table(headers, rows)
    print("\n" + table + (f"\n\n{ranking}" if ranking else ""))
    if not args.no_record:
        confirming = f", {trials + CONFIRM_TOP * CONFIRM_SEEDS} for the confirm arm" if "confirm" in arms else ""
        preset_seeds = "as many as the searching arms' mean core-minutes buy" if args.equal_compute else PRESET_SEEDS
        notes = (f"{source}, {trials} trials a searching study ({preset_seeds} for the preset arm{confirming}), seeds "
                 f"{' '.join(map(str, seeds))}, {base['budget']['parallel']} workers, test split K = {SAMPLES}; "
                 f"{time.perf_counter() - started:.0f} s in all.{' ' + ranking if ranking else ''}")  # fmt: skip
        append_results("The search's gain on the test split" + (" (smoke)" if args.smoke else ""), table, notes,
                       args.results)  # fmt: skip
    return 0


def seed_points(study: optuna.Study, arm: str, scores: TestScores) -> list[Point]:
    """The study's winner by validation, or for the preset arm every trial (each one seed of the
    same student)."""
    done = study.get_trials(states=(TrialState.COMPLETE,))
    minutes = busy_minutes(study.get_trials(states=FINISHED))
    if arm == "preset":
        chosen = done
    else:
        chosen = [confirmed_winner(study) if arm == "confirm" else min(done, key=lambda t: t.value)]
    return [scores.point(study, trial, minutes) for trial in chosen]


def validation_ranking(studies: list[optuna.Study], scores: TestScores) -> str:
    """How the validation balance ranks every trained student of `studies` on the test split."""
    points = [scores.point(study, trial, 0.0) for study in studies for trial in trained(study)]
    validation = [p.validation for p in points]
    if len(points) < 3:
        return f"Too few trained students ({len(points)}) to rank."
    balance = spearmanr(validation, [p.test_balance for p in points]).statistic
    ade_b = spearmanr(validation, [p.ade_b for p in points]).statistic
    return (f"Over all {len(points)} trained students of these studies, the Spearman rank correlation of the "
            f"validation balance with the test balance is {balance:.2f}, with the test ADE-B ratio "
            f"{ade_b:.2f}.")  # fmt: skip


def arm_row(arm: str, points: list[Point]) -> list[str]:
    studies = f"{len(points)} stud{'y' if len(points) == 1 else 'ies'}"
    what = {"preset": f"{len(points)} seeds of one student", "preset, best-validated seed": "1 of those seeds"}
    what = what.get(arm, studies)

    def column(name: str, digits: int) -> str:
        return _mean([getattr(p, name) for p in points], digits)

    each = "; ".join(f"{p.student}: {p.ade_b:.3f}/{p.apd:.2f}" for p in points)
    if arm == "preset":
        each = f"{points[0].student}: " + " ".join(f"{p.ade_b:.3f}/{p.apd:.2f}" for p in points)
    return [arm, what, column("minutes", 1), column("core_minutes", 1), column("validation", 3),
            column("test_balance", 3), column("ratio_inf", 3), column("ade_b", 3), column("apd", 3), each]  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())

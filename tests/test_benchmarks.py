"""Each benchmark in its smoke mode, as CI runs them: it finishes and appends its section. (Speed
is what they measure; nothing here asserts on it.)"""

import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
import torch
from optuna.trial import TrialState

from benchmarks.search import CONFIRMATION
from benchmarks.service import trial_span
from benchmarks.stage2 import Student, common_random_numbers, rung_table
from swiftdiff.checkpoint import Checkpoint, save_checkpoint
from swiftdiff.models import SwiftDiffConfig, build_denoiser

pytestmark = pytest.mark.slow  # the benchmarks run as subprocesses, training and spawning workers


def trained_student(folder: Path) -> Path:
    """A 1 x 16 student checkpoint as `export` writes one (random weights: the replay times it)."""
    torch.manual_seed(0)
    config = SwiftDiffConfig(input_feats=48, num_layers=1, latent_dim=16)
    model = build_denoiser(config)
    return save_checkpoint(folder / "student.pt", Checkpoint("student", config, "h36m", 20, model.state_dict()))


@pytest.mark.parametrize(
    ("name", "extra"),
    [("latency", ["--datasets", "h36m"]), ("latency", ["--breakdown"]), ("service", []), ("realtime", []),
     ("realtime", ["--student", "{student}"]), ("stage2", ["--jobs", "2", "--ema-decay", "0.99"]),
     ("stage2", ["--timing", "--archs", "1x16", "2x16"]),
     ("validation", []), ("timing", []), ("int8", []), ("fusion", [])],
)  # fmt: skip
def test_benchmark_smoke(name, extra, tmp_path):
    results = tmp_path / "RESULTS.md"
    extra = [argument.format(student=trained_student(tmp_path)) for argument in extra]
    done = subprocess.run(
        [sys.executable, "-m", f"benchmarks.{name}", "--smoke", "--results", str(results), *extra],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert_recorded(results.read_text())


NUMBER = re.compile(r"[+-]?\d+(?:\.\d+)?(?:e[+-]?\d+)?")
TIMED = re.compile(r"\((?:ms|s)\)")  # a measured time: above zero
DURATION = re.compile(r"^seconds|^minutes")  # a wall clock, rounded: a micro run's can be 0


def table_cells(text: str) -> list[tuple[str, str]]:
    """(column header, cell) of every Markdown table in `text`."""
    cells, header = [], None
    for line in text.splitlines():
        if not line.startswith("|"):
            header = None
            continue
        row = [cell.strip() for cell in line.strip("|").split("|")]
        if header is None:
            header = row
        elif not all(set(cell) <= set("-: ") for cell in row):
            cells += list(zip(header, row, strict=False))
    return cells


def assert_recorded(text: str) -> None:
    """A smoke run's RESULTS file: its heading, the machine, and tables of measurements: numbers, all
    finite (no nan or inf anywhere), every measured time above zero, no duration below it."""
    assert text.startswith("# Benchmark results") and "(smoke)" in text and "Machine: " in text
    cells = table_cells(text)
    assert len({header for header, _ in cells}) >= 2 and len(cells) >= 4, cells
    assert not [cell for _, cell in cells if re.search(r"\b(?:nan|inf)\b", cell, re.IGNORECASE)], cells
    numbers = [(header, float(found.group())) for header, cell in cells if (found := NUMBER.match(cell))]
    assert numbers, "a table of words alone"
    wrong = [(header, value) for header, value in numbers
             if (TIMED.search(header) and value <= 0) or (DURATION.search(header) and value < 0)]  # fmt: skip
    assert not wrong, f"times at or below zero: {wrong}"


def test_the_rung_table_ranks_each_rung_and_the_moving_average_against_the_full_length():
    # epoch 8 ranks the four finished students backwards, epoch 48 in order, the moving average in
    # order at both; epoch 16, which one student never reached, and the diverged student are left out
    finished = [Student([], "", value, ade_ratio=value, estimates={8: 5.0 - value, 16: value, 48: value},
                        ema_estimates={8: value, 16: value, 48: 10.0 * value})
                for value in (1.0, 2.0, 3.0, 4.0)]  # fmt: skip
    del finished[0].estimates[16]
    table = rung_table([*finished, Student(["diverged"], "(loss nan)")])
    cells = [cell for _, cell in table_cells(table)]
    assert [cells[start : start + 6] for start in range(0, len(cells), 6)] == [
        ["8", "4", "-1.000", "-1.000", "1.000", "1.000"],
        ["48", "4", "1.000", "1.000", "1.000", "1.000"],
    ], table


def test_common_random_numbers_compare_the_variance_of_a_difference_with_one_seed_and_with_two():
    # A and B move together with the seed (their difference never changes), C against them:
    # differences' variances 0, 2, 2 (mean 4/3) against 0.5 + 0.5 for each pair with a seed each;
    # D trained with one seed only and the diverged student are left out
    def trained(configuration: str, seed: int, value: float | None) -> Student:
        return Student([], "", value, ade_ratio=value, configuration=configuration, seed=seed)

    students = [trained("A", 0, 1.0), trained("A", 1, 2.0), trained("B", 0, 1.5), trained("B", 1, 2.5),
                trained("C", 0, 3.0), trained("C", 1, 2.0), trained("D", 0, 9.0), trained("E", 1, None)]  # fmt: skip
    cells = [cell for _, cell in table_cells(common_random_numbers(students))]
    assert cells == ["validation balance", "3", "2", "1.333", "1", "1.333",
                     "test ADE-B ratio", "3", "2", "1.333", "1", "1.333"]  # fmt: skip


def test_search_goes_on_from_its_database_and_charges_the_preset_what_the_search_spent(tmp_path):
    """A second run on the same --db trains nothing: every study is complete, and is only scored
    (the second time with every trained student ranked too). The confirm arm trains its two best
    architectures again, twice each, and reports one of them (its search is the shipped arm's). The
    preset arm runs last, in rounds of the spec's two workers, while another round fits in what the
    searching study was charged (one round at least), and reports its best-validated seed. Each run
    records its table."""
    database, results = tmp_path / "search.db", tmp_path / "RESULTS.md"
    command = [sys.executable, "-m", "benchmarks.search", "--smoke", "--home", str(tmp_path / "home"),
               "--db", str(database), "--results", str(results), "--arms", "preset", "confirm",
               "--equal-compute"]  # fmt: skip
    tables, storage = [], f"sqlite:///{database}"
    for extra in ([], ["--every-trial"]):
        done = subprocess.run([*command, *extra], capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-6000:]  # with the failed workers' log tails
        table, _, ranking = done.stdout[done.stdout.index("| arm") :].strip().partition("\n\n")
        tables.append(table)
        studies = {name: optuna.load_study(study_name=name, storage=storage).trials
                   for name in optuna.get_all_study_names(storage)}  # fmt: skip
        # two workers can both start a study's last slot: the later one ends at once as a failed surplus
        surplus = [t for trials in studies.values() for t in trials if "surplus" in t.user_attrs]
        assert all(t.state == TrialState.FAIL and not t.params for t in surplus)
        counts = {name: sum("surplus" not in t.user_attrs for t in trials) for name, trials in studies.items()}
        if not extra:
            first_counts = counts
        assert counts == first_counts  # the second run trained nothing
        assert set(counts) == {"confirm-0", "preset-0"} and counts["confirm-0"] == 7
    # the same trials, scored the same
    assert tables[0] == tables[1]
    assert_recorded(results.read_text())
    assert results.read_text().count(tables[0]) == 2
    assert re.fullmatch(r"Over all \d+ trained students of these studies, the Spearman rank correlation of the "
                        r"validation balance with the test balance is -?[\d.]+, with the test ADE-B ratio -?[\d.]+\.",
                        ranking), done.stdout  # fmt: skip
    confirm = optuna.load_study(study_name="confirm-0", storage=storage).trials
    confirmations = [t for t in confirm if t.user_attrs.get("proposed_by") == CONFIRMATION]
    searched = sorted((t for t in confirm[: confirm.index(confirmations[0])]
                       if t.state == TrialState.COMPLETE and "diverged" not in t.user_attrs),
                      key=lambda t: t.value)  # fmt: skip
    leaders = [t.params for t in searched[:2]]  # draws of a continuous lr: each its own architecture
    assert [t.params for t in confirmations] == [leaders[0], leaders[0], leaders[1], leaders[1]]
    means = [statistics.mean(t.value for t in confirm if t.params == params and "diverged" not in t.user_attrs)
             for params in leaders]  # fmt: skip
    winner = leaders[means.index(min(means))]
    row = next(line for line in tables[0].splitlines() if line.startswith("| confirm |"))
    assert f"{winner['num_layers']} x {winner['latent_dim']}, lr {winner['lr']:.2g}" in row, row

    # the charge: the minutes trials ran, times the cores: each launch's span (a launch's trials run
    # back to back), the workers' start-up between launches left out
    def charge(launches: list[list]) -> float:
        return sum(trial_span(trials) for trials in launches) / 60 * (os.cpu_count() or 1)

    def finished(name: str) -> list:
        study = optuna.load_study(study_name=name, storage=storage)
        return sorted(study.get_trials(states=(TrialState.COMPLETE, TrialState.PRUNED)), key=lambda t: t.number)

    confirming = [t.user_attrs.get("proposed_by") == CONFIRMATION for t in finished("confirm-0")]
    budget = charge([[t for t, again in zip(finished("confirm-0"), confirming, strict=True) if again is wanted]
                     for wanted in (False, True)])  # fmt: skip
    preset = finished("preset-0")
    rounds = [preset[begin : begin + 2] for begin in range(0, len(preset), 2)]  # the spec's two workers
    assert len(preset) == counts["preset-0"] and all(len(trials) == 2 for trials in rounds)
    for bought in range(1, len(rounds) + 1):  # a round more while the rounds so far say it fits
        estimate = charge(rounds[:bought]) * (bought + 1) / bought
        if abs(estimate - budget) > 0.01 * budget:  # clear of the milliseconds these spans and the union differ by
            assert (estimate <= budget) == (bought < len(rounds)), (bought, estimate, budget)
    rows = [line for line in tables[0].splitlines() if line.startswith("| preset")]
    assert [row.split(" | ")[0] for row in rows] == ["| preset", "| preset, best-validated seed"]
    assert f"| {len(preset)} seeds of one student |" in rows[0] and "| core-minutes |" in tables[0]


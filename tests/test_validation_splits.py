"""The validation-split benchmark's carving (benchmarks/validation.py): each candidate split holds
out its own windows, none of them is trained on, and the subjects and clips picked by hash do not
depend on file order (the tails' whole recordings do: `hold_out_validation` takes the last ones)."""

import numpy as np
import pytest

from benchmarks.validation import (
    SPLITS,
    Scored,
    append_log,
    candidate_splits,
    held_out_clips,
    read_log,
    students,
    tables,
    training_data,
    windows_of,
)  # fmt: skip
from swiftdiff.data.config import H36M_CONFIG
from swiftdiff.data.motion import MotionData, MotionSequence
from swiftdiff.errors import SwiftDiffError

T = H36M_CONFIG.t_total


def clip(subject: str, number: int, frames: int) -> MotionSequence:
    """Frames of their own: every window of every clip differs from every other."""
    rng = np.random.default_rng([ord(subject), number])
    return MotionSequence(f"{subject}/clip{number}", subject, rng.normal(size=(frames, 17, 3)).astype(np.float32))


def data_of(train: list[MotionSequence], val: list[MotionSequence]) -> MotionData:
    test = [clip("T", 0, 2 * T)]
    splits = {"train": train, "val": val, "test": test}
    return MotionData(H36M_CONFIG, splits, [], "base", validation="whole subjects V")


def test_every_split_holds_out_its_own_windows_and_none_is_trained_on():
    # V is the import's subject; by SHA-256 the subjects order D, A, C, V, B, so D is the second
    # subject. Left: A, B, C. A's long clip (20 windows' length) gives its last 10 % as a tail; the
    # 21 short clips are too short for a tail, and the last round(2.1) = 2 of them in order (C's
    # clips 5 and 6) are held out whole; then round(0.15 n) = 1 clip of each subject left
    train = [clip(s, n, 2 * T) for s in "ABCD" for n in range(7)]
    train.insert(7, clip("A", 7, 20 * T))
    val = [clip("V", n, 2 * T) for n in range(7)]
    splits = candidate_splits(data_of(train, val), ("V",))
    one, two, tails, clips = (splits.validation[name] for name in SPLITS)
    assert [s.name for s in one] == [f"V/clip{n}" for n in range(7)]
    assert [s.name for s in two] == [s.name for s in one] + [f"D/clip{n}" for n in range(7)]
    assert [(s.name, len(s.frames)) for s in tails] == [("A/clip7", 2 * T), ("C/clip5", 2 * T), ("C/clip6", 2 * T)]
    assert sorted(s.group for s in clips) == ["A", "B", "C"]
    trained = {s.name: len(s.frames) for s in splits.train}
    assert len(trained) == 8 + 7 + 7 - 2 - 3 and trained["A/clip7"] == 18 * T  # the long clip's head trains
    held_whole = {s.name for s in one + two + clips} | {"C/clip5", "C/clip6"}
    assert not held_whole & set(trained)
    seen = {window.tobytes() for window in windows_of(data_of(train, val), splits.train)}
    for name in SPLITS:  # no validation window is trained on, frame for frame
        held = windows_of(data_of(train, val), splits.validation[name])
        assert len(held) and not seen & {window.tobytes() for window in held}
    assert "of 1 sequences long enough" in splits.described[SPLITS[2]]
    assert "2 whole (subjects C)" in splits.described[SPLITS[2]]
    assert splits.described[SPLITS[1]] == "subjects V and D whole"


def test_the_carving_is_the_same_whatever_order_the_files_came_in():
    train = [clip(s, n, 2 * T) for s in "ABCD" for n in range(7)]
    val = [clip("V", n, 2 * T) for n in range(3)]
    forward = candidate_splits(data_of(train, val), ("V",))
    backward = candidate_splits(data_of(train[::-1], val), ("V",))
    names = lambda sequences: sorted(s.name for s in sequences)  # noqa: E731
    assert names(forward.validation[SPLITS[3]]) == names(backward.validation[SPLITS[3]])
    assert names(forward.validation[SPLITS[1]]) == names(backward.validation[SPLITS[1]])
    # the trained data has a fingerprint of its own, which follows what it trains on (and so does
    # the teacher's cache key)
    fewer = candidate_splits(data_of(train[1:], val), ("V",))  # A's first clip gone
    fingerprints = {training_data(data_of(train, val), forward).fingerprint,
                    training_data(data_of(train[1:], val), fewer).fingerprint, "base"}  # fmt: skip
    assert len(fingerprints) == 3


def test_a_subject_with_one_clip_keeps_it_and_the_others_give_a_share():
    picked = held_out_clips([clip("A", 0, T)] + [clip("B", n, T) for n in range(20)], 0.15)
    assert [s.group for s in picked] == ["B"] * 3


def test_too_few_subjects_is_said_in_words():
    train = [clip(s, n, 2 * T) for s in "AB" for n in range(3)]
    with pytest.raises(SwiftDiffError, match="3 training subjects; the splits need at least 4"):
        candidate_splits(data_of(train, [clip("V", 0, 2 * T)]), ("V",))


def test_the_students_start_with_the_preset_and_stay_inside_the_space():
    chosen = students(20)
    assert chosen[0] == (2, 256, 2e-2) and len(chosen) == 20
    assert all(1 <= layers <= 4 and width in range(64, 385, 64) and 3e-3 <= lr <= 5e-2 for layers, width, lr in chosen)
    assert {layers for layers, _, _ in chosen} == {1, 2, 3, 4} and len({width for _, width, _ in chosen}) == 6


def scored(student: str, lr: float, values: list[float], test: float, ade_b: float) -> Scored:
    """A student whose balance is `values` on the four splits (Ratio_inf 0.5 in each and in the test's)."""
    by_split = dict(zip(SPLITS, values, strict=True))
    accuracy = {split: value - 0.5 for split, value in by_split.items()}
    return Scored(student, lr, 1.0, 0.5, by_split, accuracy, test, test - 0.5, ade_b, 1.0)


def test_the_splits_table_ranks_each_split_against_the_test():
    # the test orders the students a < b < c; split 1 agrees, split 2 reverses it, splits 3 and 4
    # swap the last two (rho = 1 - 6 * 2 / (3 * 8) = 0.5); the test ADE-B agrees with the test balance
    students = [scored("1 x 64", 1e-2, [1.0, 3.0, 1.0, 1.0], 1.0, 1.01),
                scored("2 x 64", 1e-2, [2.0, 2.0, 3.0, 3.0], 2.0, 1.02),
                scored("3 x 64", 1e-2, [3.0, 1.0, 2.0, 2.0], 3.0, 1.03)]  # fmt: skip
    _, ranks = tables(students, dict(zip(SPLITS, (10, 20, 30, 40), strict=True)))
    rows = [line.strip("|").split("|") for line in ranks.splitlines()[2:]]
    assert [[cell.strip() for cell in row] for row in rows] == [
        [SPLITS[0], "10", "1.000", "1.000", "1.000"],
        [SPLITS[1], "20", "-1.000", "-1.000", "-1.000"],
        [SPLITS[2], "30", "0.500", "0.500", "0.500"],
        [SPLITS[3], "40", "0.500", "0.500", "0.500"],
    ]


def test_the_log_gives_back_this_run_s_students_and_passes_over_the_rest(tmp_path):
    log = tmp_path / "log.jsonl"
    first = scored("1 x 64", 1e-2, [1.0, 2.0, 3.0, 4.0], 1.0, 1.01)
    append_log(log, "run A", (1, 64, 1e-2), first)
    append_log(log, "run A", (4, 384, 5e-2), "stage 2 diverged at epoch 3 (loss nan)")
    append_log(log, "run B", (2, 64, 1e-2), scored("2 x 64", 1e-2, [1.0] * 4, 1.0, 1.0))
    with log.open("a") as out:
        out.write('{"run": "run A", "student": "3 x 64", "lr": 0.0')  # cut off mid-line
    done, diverged = read_log(log, "run A")
    assert done == {("1 x 64", 1e-2): first}
    assert diverged == {("4 x 384", 5e-2): "stage 2 diverged at epoch 3 (loss nan)"}
    assert read_log(tmp_path / "none.jsonl", "run A") == ({}, {})

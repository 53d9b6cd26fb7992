"""The validation-split benchmark's carving (benchmarks/validation.py): each candidate split holds
out its own windows, none of them is trained on, and the subjects and clips picked by hash do not
depend on file order (the tails' whole recordings do: `hold_out_validation` takes the last ones)."""

import numpy as np
import pytest

from benchmarks.validation import SPLITS, candidate_splits, held_out_clips, students, training_data
from swiftdiff.data.config import H36M_CONFIG
from swiftdiff.data.motion import MotionData, MotionSequence
from swiftdiff.errors import SwiftDiffError

T = H36M_CONFIG.t_total


def clip(subject: str, number: int, frames: int) -> MotionSequence:
    return MotionSequence(f"{subject}/clip{number}", subject, np.full((frames, 17, 3), number, np.float32))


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
    # the trained data has a fingerprint of its own (the teacher's cache key follows it)
    carved = training_data(data_of(train, val), forward)
    again = training_data(data_of(train, val), forward)
    assert carved.fingerprint != "base" and carved.fingerprint == again.fingerprint
    assert [s.name for s in carved.sequences("train")] == [s.name for s in forward.train]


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

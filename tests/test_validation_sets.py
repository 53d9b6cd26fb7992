"""The validation set students are scored on: M pairs spread over every validation window, kept in
the teacher's entry under a key of its own, so another M or K trains nothing again."""

import numpy as np
import pytest
import torch

import swiftdiff.teachers.validation as validation_module
from swiftdiff.teachers.build import build_teacher
from swiftdiff.teachers.validation import FOLDER, first_windows, spread_windows

CPU = torch.device("cpu")


def test_pairs_are_spread_over_every_window_in_file_order():
    assert spread_windows(4, 10).tolist() == [0, 2, 5, 7]  # floor(m * 10 / 4)
    assert spread_windows(5, 2).tolist() == [0, 0, 0, 1, 1]  # more pairs than windows: each about M / V times
    assert spread_windows(3, 3).tolist() == [0, 1, 2]
    assert first_windows(4, 10).tolist() == [0, 1, 2, 3]  # what an entry's own set takes
    covered = spread_windows(128, 1000)
    assert covered[0] == 0 and covered[-1] == 992 and np.all(np.diff(covered) >= 7)


@pytest.fixture(scope="module")
def teacher(tmp_path_factory, micro_data, micro_preset):
    return build_teacher(micro_preset, micro_data, tmp_path_factory.mktemp("home"), device=CPU, progress=False)[0]


def test_a_study_s_set_observes_the_spread_windows_and_is_kept_in_the_entry(teacher, micro_preset, monkeypatch):
    windows = teacher.validation.windows
    assert len(windows) == 5  # the micro data's: 3 pairs take windows 0, 1 and 3, not the first three
    made = teacher.study_validation(CPU, pairs=3)
    torch.testing.assert_close(made.x_obs, windows[[0, 1, 3], : made.x_obs.shape[1]], rtol=0, atol=0)
    assert made.acc_samples == micro_preset.acc_samples
    assert made.acc_teacher == pytest.approx(teacher.acc_teacher, rel=1e-5)  # the same K and seed: the entry's Acc_t
    (kept,) = (teacher.folder / FOLDER).glob("*.pt")

    def no_making(*args, **kwargs):
        raise AssertionError("a kept set is read, not made again")

    monkeypatch.setattr(validation_module, "make_validation_set", no_making)
    again = teacher.study_validation(CPU, pairs=3)
    torch.testing.assert_close(again.teacher_outputs, made.teacher_outputs, rtol=0, atol=0)
    monkeypatch.undo()
    other = teacher.study_validation(CPU, pairs=5, acc_samples=3)
    assert other.x_obs.shape[0] == 5 and other.acc_samples == 3
    assert len(list((teacher.folder / FOLDER).glob("*.pt"))) == 2
    kept.write_bytes(b"damaged")  # a damaged set is made again, and written over
    torch.testing.assert_close(teacher.study_validation(CPU, pairs=3).teacher_outputs, made.teacher_outputs)


def test_a_bundled_entry_inside_the_package_is_never_written_to():
    from swiftdiff.teachers.entry import BUNDLED_TEACHERS, CachedTeacher

    bundled = CachedTeacher(next(BUNDLED_TEACHERS.glob("*/manifest.json")).parent)
    made = bundled.study_validation(CPU, pairs=4, acc_samples=1)
    assert made.x_obs.shape[0] == 4 and not (bundled.folder / FOLDER).exists()

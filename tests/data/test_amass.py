import numpy as np
import pytest

from swiftdiff.data import AMASS_CONFIG, load_dataset
from swiftdiff.errors import DataError
from tests.conftest import write_amass


def test_windows_root_dropped_and_validation_held_out(tmp_path):
    folder = write_amass(tmp_path / "amass", train=20, test=7)
    data = load_dataset("amass", folder, val_fraction=0.1)
    raw = np.load(folder / "data_3d_amass_test.npz")["arr_0"]
    test = data.windows("test")
    assert test.shape == (7, 150, 63)
    np.testing.assert_array_equal(test, raw[:, :, 1:].reshape(7, 150, 63))
    assert len(data.windows("train")) == 18 and len(data.windows("val")) == 2
    train_raw = np.load(folder / "data_3d_amass.npz")["arr_0"][:, :, 1:].reshape(20, 150, 63)
    np.testing.assert_array_equal(data.windows("val"), train_raw[18:])
    batch = data.sample_train_windows(5, np.random.default_rng(0), augment_data=False)
    assert batch.shape == (5, AMASS_CONFIG.t_total, 63)
    assert all(any(np.array_equal(window, candidate) for candidate in train_raw[:18]) for window in batch)


def _error(folder) -> str:
    with pytest.raises(DataError) as caught:
        load_dataset("amass", folder)
    return str(caught.value)


def test_missing_test_file(tmp_path):
    folder = write_amass(tmp_path / "amass", train=3, test=3)
    (folder / "data_3d_amass_test.npz").unlink()
    assert "data_3d_amass_test.npz" in _error(folder) and "not found" in _error(folder)


def test_needs_a_folder(tmp_path):
    folder = write_amass(tmp_path / "amass", train=3, test=3)
    assert "needs the folder" in _error(folder / "data_3d_amass.npz")


def test_wrong_shape(tmp_path):
    folder = write_amass(tmp_path / "amass", train=3, test=3)
    np.savez(folder / "data_3d_amass.npz", arr_0=np.zeros((3, 125, 22, 3)))
    assert "(3, 125, 22, 3)" in _error(folder) and "expected (windows, 150, 22, 3)" in _error(folder)


def test_wrong_key_and_nan(tmp_path):
    folder = write_amass(tmp_path / "amass", train=3, test=3)
    np.savez(folder / "data_3d_amass.npz", positions_3d=np.zeros((3, 150, 22, 3)))
    assert "no key 'arr_0'" in _error(folder)
    windows = np.zeros((3, 150, 22, 3))
    windows[1, 7, 0, 0] = np.inf
    np.savez(folder / "data_3d_amass.npz", arr_0=windows)
    assert "window 1" in _error(folder) and "frame 7" in _error(folder)


def test_unknown_dataset(tmp_path):
    from swiftdiff.errors import SwiftDiffError

    with pytest.raises(SwiftDiffError, match="unknown dataset 'kitti'"):
        load_dataset("kitti", tmp_path)

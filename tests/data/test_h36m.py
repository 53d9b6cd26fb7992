import numpy as np
import pytest

from swiftdiff.data import H36M_CONFIG, load_dataset
from swiftdiff.data.skeleton import H36M_KEPT_JOINTS
from swiftdiff.errors import DataError
from tests.conftest import write_h36m


def test_subject_split_and_root_relative_joints(small_h36m):
    data = load_dataset("h36m", small_h36m, val_fraction=0.0)
    assert [s.name for s in data.sequences("train")] == ["S1/Walking", "S1/Sitting", "S5/Walking"]
    assert [s.name for s in data.sequences("test")] == ["S9/Walking", "S11/Eating"]
    assert data.sequences("val") == []
    raw = np.load(small_h36m, allow_pickle=True)["positions_3d"].item()["S9"]["Walking"]
    expected = raw[:, list(H36M_KEPT_JOINTS[1:])] - raw[:, :1]
    np.testing.assert_allclose(data.sequences("test")[0].frames, expected, rtol=0, atol=1e-6)
    assert data.config.input_feats == 48


def test_window_counts_follow_the_reference_iteration(small_h36m):
    data = load_dataset("h36m", small_h36m, val_fraction=0.0)
    # range(0, F - 125, 25): F = 200 -> 0, 25, 50; F = 151 -> 0, 25
    windows = data.windows("test")
    assert windows.shape == (5, 125, 48)
    frames = data.sequences("test")[0].frames.reshape(200, 48)
    np.testing.assert_array_equal(windows[1], frames[25:150])
    # train: F = 300 -> 7 windows, 200 -> 3, 126 -> 1
    assert len(data.windows("train")) == 11


def test_validation_is_held_out_from_training(small_h36m):
    data = load_dataset("h36m", small_h36m, val_fraction=0.45)
    # only S1/Walking (300 frames) is long enough to give 135 frames away and keep a window; of the
    # two too short for that, the last is held out whole (round(2 * 0.45) = 1)
    val = data.sequences("val")
    assert [s.name for s in val] == ["S1/Walking", "S5/Walking"] and [len(s.frames) for s in val] == [135, 126]
    assert [s.name for s in data.sequences("train")] == ["S1/Walking", "S1/Sitting"]
    train = {s.name: s.frames for s in data.sequences("train")}
    assert len(train["S1/Walking"]) == 165
    full = load_dataset("h36m", small_h36m, val_fraction=0.0).sequences("train")[0].frames
    np.testing.assert_array_equal(np.concatenate([train["S1/Walking"], val[0].frames]), full)
    assert data.fingerprint != load_dataset("h36m", small_h36m, val_fraction=0.0).fingerprint


def test_training_samples_are_reproducible_and_shaped(small_h36m):
    data = load_dataset("h36m", small_h36m)
    first = data.sample_train_windows(8, np.random.default_rng(1))
    again = data.sample_train_windows(8, np.random.default_rng(1))
    assert first.shape == (8, H36M_CONFIG.t_total, 48)
    np.testing.assert_array_equal(first, again)


def test_reads_a_file_given_as_folder_or_path(small_h36m):
    assert load_dataset("h36m", small_h36m.parent).fingerprint == load_dataset("h36m", small_h36m).fingerprint


def _error(path, **kwargs) -> str:
    with pytest.raises(DataError) as caught:
        load_dataset("h36m", path, **kwargs)
    message = str(caught.value)
    assert "\n" not in message
    return message


def test_missing_file(tmp_path):
    assert "not found" in _error(tmp_path / "nothing.npz")
    assert "data_3d_h36m.npz" in _error(tmp_path)  # a folder without the file


def test_wrong_key(tmp_path):
    path = tmp_path / "x.npz"
    np.savez(path, arr_0=np.zeros((1, 150, 22, 3)))
    assert "no key 'positions_3d'" in _error(path) and "arr_0" in _error(path)


def test_not_a_dict(tmp_path):
    path = tmp_path / "x.npz"
    np.savez(path, positions_3d=np.zeros((10, 32, 3)))
    assert "must hold a dict" in _error(path)


def test_wrong_joint_count(tmp_path):
    path = tmp_path / "x.npz"
    np.savez(path, positions_3d={"S1": {"Walking": np.zeros((200, 17, 3))}})
    message = _error(path)
    assert "S1/Walking" in message and "(200, 17, 3)" in message and str(path) in message


def test_nan_values(tmp_path):
    frames = np.zeros((200, 32, 3))
    frames[42, 3, 1] = np.nan
    path = tmp_path / "x.npz"
    np.savez(path, positions_3d={"S1": {"Walking": frames}, "S9": {"Walking": np.zeros((200, 32, 3))}})
    assert "NaN" in _error(path) and "frame 42" in _error(path)


def test_sequences_shorter_than_a_window_are_skipped_and_counted(tmp_path):
    path = write_h36m(tmp_path / "x.npz", {"S1": {"Walking": 300, "Clip": 62}, "S9": {"Walking": 200, "Clip": 124}})
    data = load_dataset("h36m", path)
    assert [s.name for s in data.sequences("train")] == ["S1/Walking"]
    assert [s.name for s in data.sequences("test")] == ["S9/Walking"]
    assert data.skipped == {"train": 1, "val": 0, "test": 1}
    assert data.notices() == ["skipped 1 train, 1 test sequence(s) shorter than a window (125 frames)"]


def test_nothing_left_after_skipping_is_an_error(tmp_path):
    path = write_h36m(tmp_path / "x.npz", {"S1": {"Walking": 100}, "S9": {"Walking": 200}})
    message = _error(path)
    assert "no train sequence" in message and "125 frames" in message and "1 shorter" in message


def test_missing_test_subjects(tmp_path):
    path = write_h36m(tmp_path / "x.npz", {"S1": {"Walking": 200}})
    assert "no test subjects" in _error(path)


def test_corrupted_file(tmp_path):
    path = tmp_path / "x.npz"
    path.write_bytes(b"not a zip archive")
    assert "not a readable .npz" in _error(path)


def test_refuses_to_unpickle_code(tmp_path):
    import os

    class Payload:
        def __reduce__(self):
            return (os.system, ("echo unsafe",))

    path = tmp_path / "x.npz"
    np.savez(path, positions_3d=np.array(Payload(), dtype=object))
    assert "refusing to load" in _error(path)


def test_bad_validation_fraction(small_h36m):
    assert "validation fraction" in _error(small_h36m, val_fraction=1.0)

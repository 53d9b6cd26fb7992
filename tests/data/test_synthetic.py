import numpy as np
import pytest

from swiftdiff.data import load_dataset, preset_data
from swiftdiff.data.skeleton import AMASS, H36M, H36M_KEPT_JOINTS
from swiftdiff.data.synthetic import generate_amass, generate_h36m, write_synthetic
from swiftdiff.errors import SwiftDiffError
from swiftdiff.presets import TINY


def bone_lengths(joints: np.ndarray, skeleton) -> np.ndarray:
    """(F, J, 3) -> (F, bones)."""
    return np.stack([np.linalg.norm(joints[:, c] - joints[:, p], axis=-1) for p, c in skeleton.bones()], axis=-1)


def test_h36m_bones_keep_their_length_and_subjects_differ():
    content = generate_h36m(seed=0, seconds=10, per_subject=2)
    assert sorted(content) == sorted(["S1", "S5", "S6", "S7", "S8", "S9", "S11"])
    per_subject = {}
    for subject, actions in content.items():
        for frames in actions.values():
            assert frames.shape == (500, 32, 3) and frames.dtype == np.float32
            lengths = bone_lengths(frames[:, H36M_KEPT_JOINTS].astype(np.float64), H36M)
            assert np.ptp(lengths, axis=0).max() < 1e-5  # rigid up to float32 rounding
            per_subject.setdefault(subject, lengths[0])
    first = np.stack(list(per_subject.values()))
    assert np.ptp(first, axis=0).min() > 0.005  # every bone length varies across subjects


def test_amass_bones_keep_their_length():
    train, test = generate_amass(seed=0, seconds=6, per_subject=1)
    assert train.shape[1:] == (150, 22, 3) and len(train) > 0 and len(test) > 0
    absolute = train.astype(np.float64).copy()
    absolute[:, :, 1:] += absolute[:, :, :1]
    for window in absolute:
        assert np.ptp(bone_lengths(window, AMASS), axis=0).max() < 1e-5


def test_deterministic_for_a_seed():
    a, b = generate_h36m(seed=5, seconds=4, per_subject=1), generate_h36m(seed=5, seconds=4, per_subject=1)
    c = generate_h36m(seed=6, seconds=4, per_subject=1)
    for subject in a:
        for action in a[subject]:
            np.testing.assert_array_equal(a[subject][action], b[subject][action])
    assert not np.array_equal(a["S1"]["Walking"], c["S1"]["Walking"])


def test_motion_is_smooth_and_varied():
    subject = generate_h36m(seed=0, seconds=36, per_subject=3)["S5"]
    for frames in subject.values():
        speed = np.linalg.norm(np.diff(frames[:, H36M_KEPT_JOINTS].astype(float), axis=0), axis=-1) * 50  # m/s
        assert speed.max() < 12.0  # no jumps: a swinging ankle peaks near 8 m/s at the fastest gait
    pelvis_height = subject["Sitting"][:, 0, 2]
    assert pelvis_height.max() - pelvis_height.min() > 0.3  # the "Sitting" sequence sits down


def test_the_default_dataset_is_multimodal_and_read_by_the_h36m_loader(synthetic_h36m):
    data = load_dataset("h36m", synthetic_h36m)
    assert len(data.windows("train")) > 500 and len(data.windows("val")) > 20 and len(data.windows("test")) > 300
    sizes = data.multimodal_gt("test").sizes()
    assert (sizes > 1).mean() > 0.8, f"only {(sizes > 1).mean():.0%} of test windows have more than one future"
    size_mb = (synthetic_h36m / "data_3d_h36m.npz").stat().st_size / 1e6
    assert size_mb < 15, f"default dataset is {size_mb:.1f} MB"


def test_amass_files_are_read_by_the_amass_loader(tmp_path):
    write_synthetic(tmp_path, "amass", seed=0, seconds=8, per_subject=1)
    data = load_dataset("amass", tmp_path)
    assert data.windows("test").shape[1:] == (150, 63) and len(data.windows("train")) > 0


def test_bad_settings(tmp_path):
    with pytest.raises(SwiftDiffError, match="unknown format"):
        write_synthetic(tmp_path, "bvh")
    with pytest.raises(SwiftDiffError, match="fewer than the 126 frames"):
        write_synthetic(tmp_path, "h36m", seconds=1.0)
    assert list(tmp_path.iterdir()) == []


def test_the_tiny_preset_generates_its_data_in_the_home_it_is_given(tmp_path, synthetic_h36m, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing is written relative to the working folder
    data = preset_data(TINY, None, home=tmp_path / "home")
    written = tmp_path / "home" / "data" / "synthetic" / "data_3d_h36m.npz"
    assert data.sources == (written,) and sorted(path.name for path in tmp_path.iterdir()) == ["home"]
    assert data.fingerprint == load_dataset("h36m", synthetic_h36m).fingerprint  # the default, as bundled
    assert preset_data(TINY, None, home=tmp_path / "home").sources == (written,)  # generated once

import numpy as np

from swiftdiff.data.motion import augment, multimodal_ground_truth, window_starts


def test_window_starts():
    assert list(window_starts(200, 125, 25)) == [0, 25, 50]
    assert list(window_starts(150, 150, 30)) == [0]  # one stored AMASS window


def test_multimodal_ground_truth_on_a_constructed_case():
    # Four windows with t_his = 2; only the last observed frame (index 1) decides membership.
    windows = np.zeros((4, 4, 3))
    windows[:, 1, 0] = [0.0, 0.3, 0.5, 2.0]  # distances from window 0: 0.3, 0.5 (not < 0.5), 2.0
    windows[:, 2:, 1] = np.arange(4)[:, None]  # each future is marked by its window index
    gt = multimodal_ground_truth(windows, t_his=2, threshold=0.5, chunk=3)
    assert [list(members) for members in gt.neighbours] == [[0, 1], [0, 1, 2], [1, 2], [3]]
    np.testing.assert_array_equal(gt[1][:, 0, 1], [0, 1, 2])
    assert gt[1].shape == (3, 2, 3)
    np.testing.assert_array_equal(gt.sizes(), [2, 3, 2, 1])


def test_augmentation_is_a_rigid_motion_about_the_vertical_axis():
    rng = np.random.default_rng(0)
    windows = rng.normal(size=(64, 5, 16, 3))
    out = augment(windows, np.random.default_rng(1), vertical_axis=2)
    pairwise = lambda w: np.linalg.norm(w[:, :, :, None] - w[:, :, None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(pairwise(out), pairwise(windows), atol=1e-9)
    np.testing.assert_array_equal(out[..., 2], windows[..., 2])  # heights never change
    np.testing.assert_allclose(np.linalg.norm(out[..., :2], axis=-1), np.linalg.norm(windows[..., :2], axis=-1))
    changed = ~np.isclose(out, windows).all(axis=(1, 2, 3))
    assert 0.7 < changed.mean() < 0.95  # each of the three transforms with p = 0.5: 7/8 change on average
    np.testing.assert_array_equal(out, augment(windows, np.random.default_rng(1), vertical_axis=2))

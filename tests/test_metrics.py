import math

import numpy as np
import pytest
import torch

from swiftdiff.metrics import METRIC_NAMES, average_metrics, compute_all_metrics


def close(a, b):
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)


# Three samples over two frames of a 2-D "pose"; the ground truth stays at the origin.
PRED = np.array(
    [
        [[3.0, 4.0], [3.0, 4.0]],  # distances 5, 5
        [[0.0, 1.0], [0.0, 3.0]],  # distances 1, 3
        [[0.0, 0.0], [6.0, 8.0]],  # distances 0, 10
    ]
)
GT = np.zeros((2, 2))


def test_every_key_by_hand_with_odd_k_and_one_member():
    m = compute_all_metrics(PRED, GT, GT[None])
    assert list(m) == list(METRIC_NAMES)
    # per-sample ADE 5, 2, 5 and FDE 5, 3, 10
    assert close(m["ADE-B"], 2.0) and close(m["ADE-M"], 5.0) and close(m["ADE-W"], 5.0)
    assert close(m["FDE-B"], 3.0) and close(m["FDE-M"], 5.0) and close(m["FDE-W"], 10.0)
    # with M = 1 and the member equal to gt, the MM- metrics equal the plain ones
    for name in ("B", "M", "W"):
        assert close(m[f"MMADE-{name}"], m[f"ADE-{name}"]) and close(m[f"MMFDE-{name}"], m[f"FDE-{name}"])
    # APD: mean of the pairwise distances of the flattened samples
    assert close(m["APD"], (math.sqrt(28) + math.sqrt(50) + math.sqrt(62)) / 3)


def test_even_k_takes_the_lower_median():
    # four samples with constant distances 1, 2, 3, 4 from the ground truth
    pred = np.array([[[d, 0.0]] * 3 for d in (4.0, 1.0, 3.0, 2.0)])
    m = compute_all_metrics(pred, np.zeros((3, 2)), np.zeros((1, 3, 2)))
    assert close(m["ADE-M"], 2.0) and close(m["FDE-M"], 2.0) and close(m["MMADE-M"], 2.0)
    assert close(m["ADE-B"], 1.0) and close(m["ADE-W"], 4.0)


def test_multimodal_members_are_averaged_after_the_reduction_over_samples():
    pred = np.array([[[0.0], [0.0]], [[1.0], [4.0]]])  # K = 2, T = 2, D = 1
    gt_multi = np.array([[[0.0], [0.0]], [[2.0], [2.0]]])  # M = 2
    m = compute_all_metrics(pred, gt_multi[0], gt_multi)
    # ADE against member 0: 0, 2.5; against member 1: 2, 1.5.  FDE: 0, 4 and 2, 2.
    assert close(m["MMADE-B"], (0 + 1.5) / 2) and close(m["MMADE-W"], (2.5 + 2) / 2)
    assert close(m["MMADE-M"], m["MMADE-B"])  # K = 2: the lower median is the minimum
    assert close(m["MMFDE-B"], (0 + 2) / 2) and close(m["MMFDE-W"], (4 + 2) / 2)
    assert close(m["APD"], math.sqrt(1 + 16))


def test_the_multimodal_distances_at_a_real_shape_match_a_loop_over_every_pair():
    """K = 50 predictions, M = 17 members, T = 100 frames of 48 features (a synthetic test window's
    shape), at a few metres from the origin as joint positions are."""
    rng = np.random.default_rng(3)
    pred = 3.0 + rng.normal(scale=0.2, size=(50, 100, 48))
    gt_multi = 3.0 + rng.normal(scale=0.2, size=(17, 100, 48))
    m = compute_all_metrics(pred, gt_multi[0], gt_multi)
    ade = np.array([[np.mean([np.sqrt(np.sum((p[t] - g[t]) ** 2)) for t in range(100)]) for g in gt_multi]
                    for p in pred])  # fmt: skip
    fde = np.array([[np.sqrt(np.sum((p[-1] - g[-1]) ** 2)) for g in gt_multi] for p in pred])
    for name, per_pair in (("MMADE", ade), ("MMFDE", fde)):
        lower_median = np.sort(per_pair, axis=0)[(50 - 1) // 2]
        assert math.isclose(m[f"{name}-B"], per_pair.min(axis=0).mean(), rel_tol=1e-12)
        assert math.isclose(m[f"{name}-M"], lower_median.mean(), rel_tol=1e-12)
        assert math.isclose(m[f"{name}-W"], per_pair.max(axis=0).mean(), rel_tol=1e-12)


def test_single_sample_has_no_diversity_and_equal_reductions():
    m = compute_all_metrics(PRED[:1], GT, GT[None])
    assert m["APD"] == 0.0
    assert m["ADE-B"] == m["ADE-M"] == m["ADE-W"] == 5.0


def test_numpy_and_torch_agree():
    rng = np.random.default_rng(0)
    pred, gt, gt_multi = rng.normal(size=(10, 100, 48)), rng.normal(size=(100, 48)), rng.normal(size=(4, 100, 48))
    from_numpy = compute_all_metrics(pred, gt, gt_multi)
    from_torch = compute_all_metrics(torch.from_numpy(pred).float(), torch.from_numpy(gt), torch.from_numpy(gt_multi))
    for name in METRIC_NAMES:
        assert math.isclose(from_numpy[name], from_torch[name], rel_tol=1e-6)


def test_average_over_windows():
    first = compute_all_metrics(PRED, GT, GT[None])
    second = compute_all_metrics(PRED[:1], GT, GT[None])
    mean = average_metrics([(PRED, GT, GT[None]), (PRED[:1], GT, GT[None])])
    for name in METRIC_NAMES:
        assert close(mean[name], (first[name] + second[name]) / 2)


def test_shape_errors_are_clear():
    with pytest.raises(ValueError, match="pred must have 3 dimensions"):
        compute_all_metrics(GT, GT, GT[None])
    with pytest.raises(ValueError, match="shapes disagree"):
        compute_all_metrics(PRED, np.zeros((3, 2)), GT[None])
    with pytest.raises(ValueError, match="at least one member"):
        compute_all_metrics(PRED, GT, np.zeros((0, 2, 2)))
    with pytest.raises(ValueError, match="no windows"):
        average_metrics([])


def test_the_extrapolating_baselines_on_a_steady_walk_by_hand():
    from swiftdiff.data import H36M_CONFIG, MotionData, MotionSequence
    from swiftdiff.prediction import constant_velocity_metrics, last_pose_metrics

    # every joint moves 3 mm a frame along x and 4 mm along y: 5 mm a frame, and the whole pose
    # vector (16 joints) 5 * 4 = 20 mm a frame
    frames = 400
    t = np.arange(frames, dtype=np.float32)[:, None, None]
    walk = np.zeros((frames, 16, 3), np.float32) + t * np.array([0.003, 0.004, 0.0], np.float32)
    sequence = MotionSequence("S9/walk", "S9", walk)
    data = MotionData(H36M_CONFIG, {"train": [sequence], "val": [], "test": [sequence]}, [], "hand")
    # holding still, future frame k is k * 20 mm off: ADE the mean over k = 1..100, 1.01 m; FDE 2 m
    still = last_pose_metrics(data)
    assert still["ADE-B"] == pytest.approx(0.02 * 101 / 2, rel=1e-4)
    assert still["FDE-B"] == pytest.approx(0.02 * 100, rel=1e-4)
    moving = constant_velocity_metrics(data)
    assert moving["ADE-B"] == pytest.approx(0.0, abs=1e-4) and moving["FDE-B"] == pytest.approx(0.0, abs=1e-4)

"""The figures: the math under them against hand-computed values, and each figure drawn to files."""

import itertools

import numpy as np
import optuna
import pytest
from PIL import Image

from swiftdiff.data import AMASS_CONFIG, H36M_CONFIG
from swiftdiff.figures import save_figure
from swiftdiff.figures.predictions import (
    FRONT_TURN_DEG,
    ModelFutures,
    facing_view,
    joints,
    prediction_grid,
    project,
    write_gif,
)
from swiftdiff.figures.progress import best_so_far, progress_figure
from swiftdiff.records import RANDOM_STARTUP, Origin, question
from swiftdiff.study.report import study_progress


def test_best_so_far_is_the_running_minimum():
    assert best_so_far(np.array([5.0, 7.0, 3.0, 4.0, 1.0])).tolist() == [5.0, 5.0, 3.0, 3.0, 1.0]


def test_joints_put_the_root_back_at_the_origin():
    flat = np.arange(2 * 6, dtype=float).reshape(2, 6)  # two frames of two joints
    points = joints(flat)
    assert points.shape == (2, 3, 3)
    assert points[:, 0].tolist() == [[0, 0, 0], [0, 0, 0]] and points[1, 2].tolist() == [9, 10, 11]


def test_projection_by_hand():
    point = np.array([1.0, 2.0, 3.0])  # x forward, y left, z up
    assert project(point, vertical_axis=2, view_deg=0).tolist() == [2.0, 3.0]  # seen from the front: y across
    assert project(point, vertical_axis=2, view_deg=90) == pytest.approx([-1.0, 3.0])  # from the side
    assert project(point, vertical_axis=2, view_deg=45) == pytest.approx([(2 - 1) / np.sqrt(2), 3.0])


@pytest.mark.parametrize("turned_deg", [0.0, 60.0, 145.0, -100.0])
def test_the_view_faces_the_person(turned_deg):
    # a person facing +x with the left side along +y (x forward, y left, z up), turned about z:
    # from the front their left is the image's right, and a point ahead of them is on the centre line
    names = H36M_CONFIG.skeleton.joint_names
    turn = np.deg2rad(turned_deg)
    rotation = np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]])
    pose = np.zeros((len(names), 3))
    for side, sign in (("l", 1.0), ("r", -1.0)):
        pose[names.index(f"{side}_hip")] = [0.0, 0.12 * sign, 0.0]
        pose[names.index(f"{side}_shoulder")] = [0.0, 0.18 * sign, 0.5]
    pose = pose @ rotation.T
    window = np.repeat(pose[None, 1:].reshape(1, -1), H36M_CONFIG.t_total, axis=0)
    front = facing_view(window, H36M_CONFIG) - FRONT_TURN_DEG
    left, ahead = rotation @ [0.0, 1.0, 0.0], rotation @ [1.0, 0.0, 0.0]
    assert project(left, 2, front) == pytest.approx([1.0, 0.0], abs=1e-9)
    assert project(ahead, 2, front) == pytest.approx([0.0, 0.0], abs=1e-9)


ORIGINS = [(Origin.PRESET, "the tiny preset's own"), (Origin.RANDOM_START, RANDOM_STARTUP)]  # then the GP


def _study(directions: list[str], values: list[list[float]]) -> optuna.Study:
    study = optuna.create_study(directions=directions)
    for number, trial_values in enumerate(values):
        trial = optuna.trial.create_trial(
            params={}, distributions={}, values=trial_values,
            user_attrs=question(*ORIGINS[number]) if number < len(ORIGINS) else question(Origin.SAMPLER, "GPSampler"),
        )  # fmt: skip
        study.add_trial(trial)
    return study


def test_progress_marks_the_best_and_the_front(tmp_path):
    single = study_progress(_study(["minimize"], [[3.0], [1.0], [2.0]]), "balance")
    assert single.front.tolist() == [False, True, False]
    labels = [origin.label for origin in single.origins]
    assert labels == ["the tiny preset's own", "random start", "GPSampler proposal"]
    assert [origin.origin for origin in single.origins] == [Origin.PRESET, Origin.RANDOM_START, Origin.SAMPLER]
    pareto = study_progress(_study(["minimize"] * 2, [[1.0, 5.0], [2.0, 2.0], [3.0, 3.0], [4.0, 1.0]]), "pareto")
    assert pareto.front.tolist() == [True, True, False, True]  # (3, 3) is beaten by (2, 2)
    figure = progress_figure([single, pareto])
    paths = save_figure(figure, tmp_path / "figures" / "progress")
    left, right = figure.axes
    assert (left.get_xlabel(), left.get_ylabel()) == ("trial", "objective 0 (lower is better)")  # no metric names
    assert sum(len(points.get_offsets()) for points in left.collections) == 3  # every completed trial, once
    ticks = [tick for tick in left.get_xticks() if left.get_xlim()[0] <= tick <= left.get_xlim()[1]]
    assert ticks and all(float(tick).is_integer() for tick in ticks), ticks  # trial numbers, not 0.2 of one
    (dominated,) = right.collections
    (front,) = [line for line in right.get_lines() if line.get_label() == "Pareto front"]
    assert dominated.get_offsets().tolist() == [[3.0, 3.0]] and front.get_xdata().tolist() == [1.0, 2.0, 4.0]
    assert [path.name for path in paths] == ["progress.png", "progress.svg"]
    assert Image.open(paths[0]).size[0] > Image.open(paths[0]).size[1]  # two panels side by side
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == ["progress.png", "progress.svg"]


@pytest.mark.parametrize("config", [H36M_CONFIG, AMASS_CONFIG], ids=["h36m", "amass"])
def test_prediction_grid_and_gif(tmp_path, config):
    rng = np.random.default_rng(0)
    window = rng.normal(scale=0.3, size=(config.t_total, config.input_feats))
    models = [ModelFutures(name, rng.normal(scale=0.3, size=(2, config.t_pred, config.input_feats))) for name in "ab"]
    figure = prediction_grid(window, config, models, title="grid")
    rows = ["ground truth", "a, sample 1", "a, sample 2", "b, sample 1", "b, sample 2"]
    (ax,) = figure.axes
    assert [label.get_text() for label in ax.get_yticklabels()] == rows  # the truth, then each sample of each model
    bones = len(list(config.skeleton.bones()))
    assert [len(row.get_segments()) for row in ax.collections] == [bones * (3 + 6)] * len(rows)  # 3 observed, 6 futures
    tops = [row.get_segments()[0][:, 1].max() for row in ax.collections]
    assert all(upper > lower for upper, lower in itertools.pairwise(tops))  # each row below the one before
    seconds = [label.get_text() for label in ax.get_xticklabels()]
    assert seconds[-1] == f"+{config.t_pred / config.fps:.1f}s"  # the horizon, last
    assert figure.get_suptitle() == "grid"
    assert [path.suffix for path in save_figure(figure, tmp_path / "grid")] == [".png", ".svg"]
    gif = write_gif(window, config, models, tmp_path / "motion.gif", samples_each=1, every=25, progress=False)
    image = Image.open(gif)
    assert image.n_frames == len(range(0, config.t_total, 25)) and image.size[0] > image.size[1]
    assert not list(tmp_path.glob(".*partial*"))

"""Sampled futures as stick figures (the paper's Fig. 4): for one test window, the observed poses,
the ground truth, and several futures from each model, as a grid and as an animated GIF.

Shapes:
    window    (T, D)        one test window, T = t_his + t_pred frames, D = 3J (root dropped)
    futures   (K, t_pred, D)
    joints    (..., J + 1, 3)  the root put back at the origin (the data is root-relative)
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure

from swiftdiff.data import DatasetConfig
from swiftdiff.files import written_whole
from swiftdiff.prediction import Predictor
from swiftdiff.progress import progress_bar

OBSERVED_COLOUR, TRUTH_COLOUR = "#7f7f7f", "#2e2e2e"
MODEL_COLOURS = ("#1f5fa8", "#e08214", "#2ca02c", "#9467bd", "#c0392b")
# The camera looks at the person from the front, turned this far about the vertical axis towards
# their left: a raised arm shows its length, and a step forward still shows as one.
FRONT_TURN_DEG = 30.0


@dataclass(frozen=True)
class ModelFutures:
    name: str
    futures: np.ndarray  # (K, t_pred, D)


def sample_futures(
    predictors: dict[str, Predictor], window: np.ndarray, config: DatasetConfig, *, samples: int, seed: int
) -> list[ModelFutures]:
    """K futures of each model from the window's observation, every model drawing the same noise."""
    x_obs = torch.from_numpy(window[None, : config.t_his])
    return [
        ModelFutures(name, predictor.predict(x_obs, samples, torch.Generator().manual_seed(seed))[0].cpu().numpy())
        for name, predictor in predictors.items()
    ]


def most_multimodal_window(sizes: np.ndarray) -> int:
    """The test window whose observation is followed by the most distinct ground-truth futures."""
    return int(np.argmax(sizes))


def joints(flat: np.ndarray) -> np.ndarray:
    """(..., 3J) -> (..., J + 1, 3), the root at the origin."""
    points = flat.reshape(*flat.shape[:-1], -1, 3)
    root = np.zeros((*points.shape[:-2], 1, 3), dtype=points.dtype)
    return np.concatenate([root, points], axis=-2)


def facing_view(window: np.ndarray, config: DatasetConfig) -> float:
    """The view angle (for `project`) that faces the person in the window's last observed frame,
    turned by FRONT_TURN_DEG: the body's left, from the right hip and shoulder to the left ones,
    becomes the image's rightward axis, as when one stands in front of someone."""
    names = config.skeleton.joint_names
    pose = joints(window[config.t_his - 1])  # (J + 1, 3)
    across = sum(pose[names.index(f"l_{part}")] - pose[names.index(f"r_{part}")] for part in ("hip", "shoulder"))
    ground = [axis for axis in range(3) if axis != config.vertical_axis]
    # project's image x is (-sin a, cos a) on the ground axes: make it point along `across`
    front = np.rad2deg(np.arctan2(-across[ground[0]], across[ground[1]]))
    return float(front + FRONT_TURN_DEG)


def project(points: np.ndarray, vertical_axis: int, view_deg: float) -> np.ndarray:
    """(..., 3) -> (..., 2): the two ground axes seen at `view_deg` about the vertical axis (the
    image's x is cos(a) along the second ground axis minus sin(a) along the first), and the vertical."""
    ground = [axis for axis in range(3) if axis != vertical_axis]
    angle = np.deg2rad(view_deg)
    horizontal = np.cos(angle) * points[..., ground[1]] - np.sin(angle) * points[..., ground[0]]
    return np.stack([horizontal, points[..., vertical_axis]], axis=-1)


def _segments(pose: np.ndarray, bones: list[tuple[int, int]], shift: float = 0.0, rise: float = 0.0) -> np.ndarray:
    """(J + 1, 2) projected joints -> (bones, 2, 2): each bone from its parent to its child, moved
    by `shift` along the image's x and `rise` along its y."""
    parents, children = np.array(bones).T
    segments = np.stack([pose[parents], pose[children]], axis=1)
    segments[..., 0] += shift
    segments[..., 1] += rise
    return segments


def _bone_colours(colour: str, config: DatasetConfig) -> np.ndarray:
    """(bones, 4): the left side lighter, so the figure's facing shows."""
    names = config.skeleton.joint_names
    return np.array([to_rgba(colour, 0.45 if names[child].startswith("l_") else 1.0)
                     for _, child in config.skeleton.bones()])  # fmt: skip


def _draw_pose(ax, pose: np.ndarray, config: DatasetConfig, colour: str) -> LineCollection:
    """One projected pose (J + 1, 2), one collection of its bones (one artist, not one a bone:
    a figure of many poses draws in a fraction of the time)."""
    bones = LineCollection(_segments(pose, config.skeleton.bones()), colors=_bone_colours(colour, config),
                           linewidths=1.6, capstyle="round")  # fmt: skip
    ax.add_collection(bones)
    return bones


def _frames_shown(config: DatasetConfig, future_frames: int) -> tuple[list[int], list[int]]:
    observed = [0, config.t_his // 2, config.t_his - 1]
    future = np.linspace(config.t_pred / future_frames, config.t_pred, future_frames).round().astype(int) - 1
    return observed, future.tolist()


def prediction_grid(
    window: np.ndarray, config: DatasetConfig, models: list[ModelFutures], *, title: str, future_frames: int = 6,
    view_deg: float | None = None,
) -> Figure:  # fmt: skip
    """Rows: the ground truth, then each sample of each model; in every row three observed poses
    (grey) then `future_frames` future poses at even steps to the horizon; every row seen from
    `view_deg` (None: facing the person, `facing_view`). One axes holds every row, each row one
    collection of its poses' bones: drawn and saved in two thirds the time of an axes a row."""
    observed_frames, future_frames_shown = _frames_shown(config, future_frames)
    view = facing_view(window, config) if view_deg is None else view_deg
    truth = project(joints(window), config.vertical_axis, view)  # (T, J + 1, 2)
    rows = [("ground truth", TRUTH_COLOUR, truth[config.t_his :])]
    for index, model in enumerate(models):
        colour = MODEL_COLOURS[index % len(MODEL_COLOURS)]
        for k, future in enumerate(model.futures):
            rows.append((f"{model.name}, sample {k + 1}", colour, project(joints(future), config.vertical_axis, view)))
    everything = np.concatenate([truth.reshape(-1, 2), *(row[2].reshape(-1, 2) for row in rows)])
    width = np.ptp(everything[:, 0]) + 0.15
    low, high = everything[:, 1].min() - 0.05, everything[:, 1].max() + 0.05
    height = high - low
    columns = len(observed_frames) + len(future_frames_shown)
    figure = Figure(figsize=(0.9 * columns + 1.6, 1.05 * len(rows) + 0.6), layout="constrained")
    ax = figure.subplots()
    bones = config.skeleton.bones()
    for row, (_, colour, future) in enumerate(rows):
        poses = [(truth[frame], OBSERVED_COLOUR) for frame in observed_frames]
        poses += [(future[frame], colour) for frame in future_frames_shown]
        segments = [_segments(pose, bones, column * width, -row * height) for column, (pose, _) in enumerate(poses)]
        colours = [_bone_colours(pose_colour, config) for _, pose_colour in poses]
        ax.add_collection(LineCollection(np.concatenate(segments), colors=np.concatenate(colours), linewidths=1.6,
                                         capstyle="round"))  # fmt: skip
    ax.set_xlim(-width, columns * width)
    ax.set_ylim(low - (len(rows) - 1) * height, high)
    ax.set_aspect("equal")
    ax.set_yticks([(low + high) / 2 - row * height for row in range(len(rows))], [row[0] for row in rows], fontsize=8)
    seconds = [f"+{(frame + 1) / config.fps:.1f}s" for frame in future_frames_shown]
    ax.set_xticks(np.arange(columns) * width,
                  [f"{(frame - config.t_his + 1) / config.fps:.1f}s" for frame in observed_frames] + seconds,
                  fontsize=7)  # fmt: skip
    ax.tick_params(length=0)
    for side in ax.spines.values():
        side.set_visible(False)
    figure.suptitle(title, fontsize=10)
    return figure


def write_gif(
    window: np.ndarray, config: DatasetConfig, models: list[ModelFutures], path: Path, *,
    samples_each: int = 1, every: int = 2, progress: bool = True, view_deg: float | None = None,
) -> Path:  # fmt: skip
    """An animation of the whole window: the ground truth and the first `samples_each` samples
    of each model side by side, the observed frames in grey, every `every`-th frame, seen as
    `prediction_grid` sees them."""
    view = facing_view(window, config) if view_deg is None else view_deg
    truth = project(joints(window), config.vertical_axis, view)
    panels = [("ground truth", TRUTH_COLOUR, truth[config.t_his :])]
    for index, model in enumerate(models):
        colour = MODEL_COLOURS[index % len(MODEL_COLOURS)]
        for k, future in enumerate(model.futures[:samples_each]):
            panels.append((f"{model.name} #{k + 1}", colour, project(joints(future), config.vertical_axis, view)))
    everything = np.concatenate([truth.reshape(-1, 2), *(panel[2].reshape(-1, 2) for panel in panels)])
    (x_low, y_low), (x_high, y_high) = everything.min(axis=0) - 0.05, everything.max(axis=0) + 0.05
    figure = Figure(figsize=(1.7 * len(panels), 2.6), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(panels), squeeze=False)[0]
    frames = list(range(0, config.t_total, every))
    clock = figure.suptitle("", fontsize=9)
    bones = config.skeleton.bones()
    drawn = []
    for ax, (label, _, _) in zip(axes, panels, strict=True):
        ax.set(xlim=(x_low, x_high), ylim=(y_low, y_high), xticks=[], yticks=[], aspect="equal")
        ax.set_title(label, fontsize=7)
        drawn.append(_draw_pose(ax, truth[0], config, OBSERVED_COLOUR))

    def draw(frame: int) -> list:
        observed = frame < config.t_his
        for pose_bones, (_, colour, future) in zip(drawn, panels, strict=True):
            pose = truth[frame] if observed else future[frame - config.t_his]
            pose_bones.set_segments(_segments(pose, bones))
            pose_bones.set_color(_bone_colours(OBSERVED_COLOUR if observed else colour, config))
        seconds = (frame - config.t_his + 1) / config.fps
        clock.set_text(f"{'observed' if observed else 'predicted'}, t = {seconds:+.2f} s")
        return [clock, *drawn]

    animation = FuncAnimation(figure, draw, frames=frames, blit=False)
    bar = progress_bar(total=len(frames), desc="gif", unit="frame", disable=not progress, leave=False)
    with bar, written_whole(path) as partial:
        animation.save(partial, writer=PillowWriter(fps=config.fps // every),
                       progress_callback=lambda *_: bar.update())  # fmt: skip
    return path

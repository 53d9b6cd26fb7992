"""Motion windows for training, validation and test, and the multimodal ground truth.

Notation:
    F   frames of a sequence            T   frames of a window, t_his + t_pred
    J   joints, root dropped            D   features per frame, 3J

    sequence frames   (F, J, 3)  float32, metres, root-relative
    windows           (N, T, D)
"""

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from swiftdiff.data.config import DatasetConfig
from swiftdiff.errors import DataError

SPLITS = ("train", "val", "test")
DEFAULT_VAL_FRACTION = 0.1  # the tail of each training sequence held out, where no subject is
# Validation from every training subject: on bandai1, 15 % of every style's clips held out ranked 20
# students' test balance at Spearman 0.91, one whole style at 0.65 (benchmarks/RESULTS.md,
# "Validation splits", 2026-12-24)
DEFAULT_VAL_CLIPS = 0.15
# What fixes an empty validation split, by where the split is chosen.
COMMAND_LINE_REMEDY = "hold out a whole subject (--val-subjects NAME), raise --val-fraction or add sequences"
SPEC_REMEDY = "hold out a whole subject (validation.subjects in the spec), raise validation.fraction or add sequences"


@dataclass(frozen=True)
class MotionSequence:
    name: str  # "S1/Walking" for H36M, "window 17" for AMASS
    group: str  # the subject; training draws a group uniformly, then one of its sequences
    frames: np.ndarray  # (F, J, 3)
    recording: str | None = None  # what it was cut from, where that is not itself (imported AMASS windows)

    @property
    def source(self) -> str:
        return self.recording or self.name


def window_starts(num_frames: int, t_total: int, step: int) -> range:
    """Start frames of the windows cut from one sequence.

    The reference iterates `range(0, F - T, step)`, which leaves out the window ending on the last
    frame; a sequence exactly one window long (AMASS) still gives its one window.
    """
    return range(0, max(num_frames - t_total, 1), step)


def file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def augment(windows: np.ndarray, rng: np.random.Generator, vertical_axis: int) -> np.ndarray:
    """The reference augmentation of (B, T, J, 3) windows, drawn per window, each with p = 0.5:
    a rotation about the vertical axis by a uniform angle, mirroring of x, mirroring of y."""
    out = windows.copy()
    batch = out.shape[0]
    plane = [axis for axis in range(3) if axis != vertical_axis]
    rotate = rng.random(batch) < 0.5
    angle = rng.uniform(0.0, 2.0 * np.pi, batch) * rotate
    cos, sin = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    a, b = out[..., plane[0]].copy(), out[..., plane[1]].copy()
    out[..., plane[0]] = cos * a - sin * b
    out[..., plane[1]] = sin * a + cos * b
    for axis in (0, 1):
        flip = rng.random(batch) < 0.5
        out[flip, ..., axis] *= -1.0
    return out


@dataclass(frozen=True)
class MultimodalGT:
    """gt_multi of each window: the futures of every window whose last observed pose lies closer
    than the threshold to its own (the window itself included)."""

    futures: np.ndarray  # (N, t_pred, D)
    neighbours: tuple[np.ndarray, ...]  # N index arrays

    def __len__(self) -> int:
        return len(self.neighbours)

    def __getitem__(self, index: int) -> np.ndarray:
        return self.futures[self.neighbours[index]]  # (M_i, t_pred, D)

    def sizes(self) -> np.ndarray:
        return np.array([len(members) for members in self.neighbours])


def multimodal_ground_truth(windows: np.ndarray, t_his: int, threshold: float, chunk: int = 1024) -> MultimodalGT:
    """The reference rule: L2 distance of the flattened pose at frame t_his - 1, strictly below the
    threshold. Distances are taken in chunks so the full N x N matrix is never held."""
    last_pose = windows[:, t_his - 1].astype(np.float64)  # (N, D)
    squared = (last_pose**2).sum(axis=1)
    neighbours = []
    for begin in range(0, len(last_pose), chunk):
        rows = last_pose[begin : begin + chunk]
        d2 = squared[begin : begin + chunk, None] + squared[None, :] - 2.0 * rows @ last_pose.T
        within = np.sqrt(np.maximum(d2, 0.0)) < threshold
        for offset, row in enumerate(within):
            row[begin + offset] = True
            neighbours.append(np.flatnonzero(row))
    return MultimodalGT(futures=windows[:, t_his:], neighbours=tuple(neighbours))


class MotionData:
    """The train / val / test sequences of one dataset file (or pair of files), with their windows."""

    def __init__(
        self,
        config: DatasetConfig,
        splits: dict[str, list[MotionSequence]],
        sources: Sequence[Path],
        fingerprint: str,
        skipped: dict[str, int] | None = None,
        validation: str = "",
    ) -> None:
        self.config = config
        self.validation = validation  # how the validation split was made, in words
        self.splits = splits
        self.sources = tuple(sources)
        self.fingerprint = fingerprint
        self.skipped = {split: 0 for split in SPLITS} | (skipped or {})  # sequences shorter than a window
        groups: dict[str, list[MotionSequence]] = {}
        for sequence in splits["train"]:
            groups.setdefault(sequence.group, []).append(sequence)
        self._train_groups = list(groups.values())

    def sequences(self, split: str) -> list[MotionSequence]:
        if split not in SPLITS:
            raise ValueError(f"unknown split '{split}' (choose from: {', '.join(SPLITS)})")
        return self.splits[split]

    def windows(self, split: str, step: int | None = None) -> np.ndarray:
        """Every window of a split, deterministic, in file order: (N, T, D)."""
        t_total, step = self.config.t_total, step or self.config.test_step
        cut = [
            sequence.frames[start : start + t_total]
            for sequence in self.sequences(split)
            for start in window_starts(len(sequence.frames), t_total, step)
        ]
        if not cut:
            return np.zeros((0, t_total, self.config.input_feats), dtype=np.float32)
        return np.stack(cut).reshape(len(cut), t_total, -1)

    def sample_train_windows(self, count: int, rng: np.random.Generator, *, augment_data: bool = True) -> np.ndarray:
        """`count` random training windows drawn the reference way: a subject uniformly, one of its
        sequences uniformly, a start frame uniformly; then the augmentation if asked. (count, T, D)."""
        t_total = self.config.t_total
        group_index = rng.integers(len(self._train_groups), size=count)
        picked = []
        for g in group_index:
            group = self._train_groups[g]
            sequence = group[rng.integers(len(group))]
            start = rng.integers(max(len(sequence.frames) - t_total, 1))
            picked.append(sequence.frames[start : start + t_total])
        batch = np.stack(picked)  # (count, T, J, 3)
        if augment_data:
            batch = augment(batch, rng, self.config.vertical_axis)
        return batch.reshape(count, t_total, -1)

    def multimodal_gt(self, split: str) -> MultimodalGT:
        return multimodal_ground_truth(self.windows(split), self.config.t_his, self.config.multimodal_threshold)

    def summary(self) -> dict[str, object]:
        counts = {split: len(self.windows(split)) for split in SPLITS}
        return {
            "dataset": self.config.name,
            "sources": [str(path) for path in self.sources],
            "fingerprint": self.fingerprint[:16],
            "sequences": {split: len(self.splits[split]) for split in SPLITS},
            "frames": {split: sum(len(s.frames) for s in self.splits[split]) for split in SPLITS},
            "windows": counts,
            "validation": self.validation,
            "skipped_short": self.skipped,
        }

    def notices(self) -> list[str]:
        """What a user should know before training on this data: sequences left out."""
        skipped = {split: count for split, count in self.skipped.items() if count}
        if not skipped:
            return []
        where = ", ".join(f"{count} {split}" for split, count in skipped.items())
        return [f"skipped {where} sequence(s) shorter than a window ({self.config.t_total} frames)"]

    def check_trainable(self, remedy: str = COMMAND_LINE_REMEDY) -> None:
        """Training needs windows in every split; an error saying which is empty and, for an empty
        validation, `remedy`: what the command at hand offers to fix it."""
        counts = {split: len(self.windows(split)) for split in SPLITS}
        if counts["train"] == 0 or counts["test"] == 0:
            empty = "train" if counts["train"] == 0 else "test"
            raise DataError(f"the data ({self.sources[0]}) has no {empty} windows; nothing to train or test on")
        if counts["val"] == 0:
            raise DataError(
                f"the data ({self.sources[0]}) has no validation windows (validation: {self.validation}, "
                f"too short for a window of {self.config.t_total} frames); {remedy}"
            )


def hold_out_validation(
    sequences: list[MotionSequence], config: DatasetConfig, fraction: float
) -> tuple[list[MotionSequence], list[MotionSequence]]:
    """Split training sequences into (train, val) without overlap.

    A sequence gives its last `fraction` of frames to validation when both parts still hold a
    window. The sequences too short for that (AMASS windows, short clips) are held out whole, by
    recording: the last `fraction` of their recordings in order, at least one where validation
    would otherwise be empty. Test windows come from other subjects or another file, so
    validation never touches them.
    """
    if not 0.0 <= fraction < 1.0:
        raise DataError(f"validation fraction must lie in [0, 1), got {fraction}")
    t_total = config.t_total
    train, val, whole = [], [], []
    for sequence in sequences:
        held = round(len(sequence.frames) * fraction)
        if held >= t_total and len(sequence.frames) - held > t_total:
            cut = len(sequence.frames) - held
            train.append(replace(sequence, frames=sequence.frames[:cut]))
            val.append(replace(sequence, frames=sequence.frames[cut:]))
        else:
            whole.append(sequence)
    recordings = list(dict.fromkeys(sequence.source for sequence in whole))
    count = round(len(recordings) * fraction)
    if count == 0 and not val and fraction > 0 and len(recordings) >= 2:
        count = 1
    held_out = set(recordings[len(recordings) - count :])
    train.extend(sequence for sequence in whole if sequence.source not in held_out)
    val.extend(sequence for sequence in whole if sequence.source in held_out)
    return train, val


def check_held_out(where: str, held: tuple[str, ...], training: list[str]) -> None:
    """Subjects to hold out for validation must be training subjects, and leave one to train on."""
    unknown = [name for name in held if name not in training]
    if unknown:
        raise DataError(f"{where}: no training subject {', '.join(unknown)} (training subjects: {', '.join(training)})")
    if set(held) == set(training):
        raise DataError(f"{where}: every training subject is held out; leave some to train on")


def pick_clips(by_subject: dict[str, list[str]], share: float) -> list[str]:
    """`share` of each subject's clips (at least one, never a subject's last), picked by a hash of
    their names: the same clips whatever order the files were found in, spread over every subject."""
    picked = []
    for clips in by_subject.values():
        ordered = sorted(clips, key=lambda name: hashlib.sha256(name.encode()).hexdigest())
        picked += ordered[: min(max(1, round(share * len(clips))), len(clips) - 1)]
    return picked


def split_validation(
    sequences: list[MotionSequence], config: DatasetConfig, fraction: float, subjects: tuple[str, ...],
    clips: tuple[str, ...] = (),
) -> tuple[list[MotionSequence], list[MotionSequence], str]:  # fmt: skip
    """(train, val, how) from the training sequences: the named subjects held out whole, so that
    validation, like the test, is of people the model has not seen; else the named clips (their
    recordings' every window) held out whole, from every subject; else the tail of each sequence
    (`hold_out_validation`)."""
    if not subjects and clips:
        held = set(clips)
        train = [sequence for sequence in sequences if sequence.source not in held]
        val = [sequence for sequence in sequences if sequence.source in held]
        subjects_held = len({sequence.group for sequence in val})
        return train, val, f"{len(held)} clips of {subjects_held} training subjects held out whole"
    if not subjects:
        train, val = hold_out_validation(sequences, config, fraction)
        return train, val, f"the last {fraction:g} of each training sequence"
    check_held_out("validation subjects", subjects, list(dict.fromkeys(sequence.group for sequence in sequences)))
    train = [sequence for sequence in sequences if sequence.group not in subjects]
    val = [sequence for sequence in sequences if sequence.group in subjects]
    return train, val, f"whole subjects {', '.join(subjects)}"


def long_enough(
    sequences: list[MotionSequence], config: DatasetConfig, split: str, where: Path
) -> tuple[list[MotionSequence], int]:
    """The sequences holding at least one window, and how many were shorter; an error when none is left."""
    kept = [sequence for sequence in sequences if len(sequence.frames) >= config.t_total]
    skipped = len(sequences) - len(kept)
    if not kept:
        raise DataError(
            f"{where}: no {split} sequence is as long as a window ({config.t_total} frames at {config.fps} Hz); "
            f"{skipped} shorter one(s) skipped"
        )
    return kept, skipped


def check_frames(path: Path, name: str, frames: np.ndarray, joints: int) -> None:
    """The checks every loader makes on one (F, joints, 3) array, each a `DataError` naming it."""
    if not isinstance(frames, np.ndarray) or frames.ndim != 3 or frames.shape[1:] != (joints, 3):
        shape = tuple(frames.shape) if isinstance(frames, np.ndarray) else type(frames).__name__
        raise DataError(f"{path}: {name} has shape {shape}; expected (frames, {joints}, 3)")
    if not np.issubdtype(frames.dtype, np.floating):
        raise DataError(f"{path}: {name} holds {frames.dtype} values; expected floats (metres)")
    if len(frames) == 0:
        raise DataError(f"{path}: {name} has no frames")
    bad = ~np.isfinite(frames).all(axis=(1, 2))
    if bad.any():
        raise DataError(f"{path}: {name} contains NaN or inf values (first at frame {int(np.argmax(bad))})")

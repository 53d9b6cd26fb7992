"""The synthetic body's kinematics: rotations about the axes (angles in radians, one per frame),
and the direction a limb points when swung by its joint angles."""

import numpy as np


def rot_z(angle: np.ndarray) -> np.ndarray:
    c, s, zero, one = np.cos(angle), np.sin(angle), np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1), np.stack([zero, zero, one], -1)], -2)


def rot_y(angle: np.ndarray) -> np.ndarray:
    """Positive angles tip +z towards +x: a forward lean."""
    c, s, zero, one = np.cos(angle), np.sin(angle), np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1), np.stack([-s, zero, c], -1)], -2)


def rot_x(angle: np.ndarray) -> np.ndarray:
    c, s, zero, one = np.cos(angle), np.sin(angle), np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([one, zero, zero], -1), np.stack([zero, c, -s], -1), np.stack([zero, s, c], -1)], -2)


def rotate(rotation: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """(F, 3, 3) x (F, 3) or (3,) -> (F, 3)."""
    return np.einsum("fij,fj->fi", rotation, np.broadcast_to(vectors, (rotation.shape[0], 3)))


def limb(flexion: np.ndarray, abduction: np.ndarray, side: float) -> np.ndarray:
    """Unit direction of a limb hanging down, swung forward by `flexion` and outward by `abduction`."""
    return np.stack(
        [np.sin(flexion) * np.cos(abduction), side * np.sin(abduction), -np.cos(flexion) * np.cos(abduction)], -1
    )


def smooth_max(a: np.ndarray, b: np.ndarray, sharpness: float = 0.01) -> np.ndarray:
    return np.logaddexp(a / sharpness, b / sharpness) * sharpness

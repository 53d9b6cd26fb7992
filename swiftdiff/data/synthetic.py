"""The built-in synthetic dataset: procedural, human-like skeletal motion.

A rigid body (per-subject bone lengths) is driven by a small behaviour model: a locomotion track
(stand, walk at a chosen speed with quarter or half turns, sit down, sit, stand up) and an
independent gesture track (wave, reach, point), each switching at random times. Every joint
angle follows its target through a second-order low-pass filter, so the motion is smooth, and a
0.5 s history can be followed by several distinct 2 s futures: the person may start walking, sit
down, wave, or keep standing. That is what gives APD and the multimodal metrics meaning.

Joint positions come from forward kinematics: each joint is its parent plus bone length times a
unit direction, so every bone keeps its length exactly. One internal skeleton is written into
either benchmark layout: the 32-joint H36M file (DLow format; the 15 joints DLow drops are filled
with their nearest kept neighbour) or 150-frame AMASS windows (BeLFusion format).

Frames of reference: x forward, y left, z up, metres. Angles in radians.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import lfilter, lfilter_zi

from swiftdiff.data.amass import AMASS_FILE_JOINTS, AMASS_KEY, AMASS_TEST_FILE, AMASS_TRAIN_FILE
from swiftdiff.data.config import AMASS_CONFIG, H36M_CONFIG
from swiftdiff.data.h36m import H36M_FILE, H36M_KEY, TEST_SUBJECTS, TRAIN_SUBJECTS
from swiftdiff.data.kinematics import limb, rot_x, rot_y, rot_z, rotate, smooth_max
from swiftdiff.data.skeleton import AMASS, H36M, H36M_FILE_JOINTS, H36M_KEPT_JOINTS
from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import written_whole
from swiftdiff.progress import progress_bar

SUBJECTS = TRAIN_SUBJECTS + TEST_SUBJECTS
STYLES = ("Walking", "Sitting", "Greeting")
FORMATS = ("h36m", "amass")


@dataclass(frozen=True)
class Body:
    """Bone lengths and fixed offsets of one subject, metres."""

    hip_half_width: float
    thigh: float
    shin: float
    ankle_height: float
    foot: float
    spine1: float
    spine2: float
    spine3: float
    neck: float
    collar_up: float
    collar_out: float
    shoulder_out: float
    upper_arm: float
    forearm: float
    nose_forward: float
    nose_up: float
    head_forward: float
    head_up: float


_MEAN_BODY = Body(
    hip_half_width=0.13, thigh=0.44, shin=0.45, ankle_height=0.08, foot=0.14,
    spine1=0.10, spine2=0.13, spine3=0.12, neck=0.14, collar_up=0.09, collar_out=0.04,
    shoulder_out=0.11, upper_arm=0.28, forearm=0.25,
    nose_forward=0.05, nose_up=0.11, head_forward=-0.02, head_up=0.11,
)  # fmt: skip


def sample_body(rng: np.random.Generator) -> Body:
    """A subject: overall size within +-12 %, each length jittered by +-5 %."""
    scale = rng.uniform(0.88, 1.12)
    lengths = {name: value * scale * rng.uniform(0.95, 1.05) for name, value in vars(_MEAN_BODY).items()}
    return Body(**lengths)


@dataclass(frozen=True)
class Style:
    """How a subject moves: preferences that stay fixed across their sequences."""

    speed: float  # walking speed factor
    cadence: float  # steps per second factor
    arm_swing: float  # radians


def sample_style(rng: np.random.Generator) -> Style:
    return Style(speed=rng.uniform(0.85, 1.15), cadence=rng.uniform(0.9, 1.1), arm_swing=rng.uniform(0.18, 0.35))


# ---------------------------------------------------------------------------------------------
# Behaviour: two tracks of timed segments, turned into per-frame targets.

# Target channels, all smoothed before use. Arm poses are (upper arm flexion, upper arm abduction,
# forearm flexion, forearm abduction) of one side; "g_" channels belong to the gesture track.
CHANNELS = (
    "speed", "turn", "gait", "hip", "knee", "lean", "head_pitch", "head_yaw",
    "rest_psi", "rest_beta", "rest_psif", "rest_betaf",
    "g_w_l", "g_psi_l", "g_beta_l", "g_psif_l", "g_betaf_l", "g_wave_l",
    "g_w_r", "g_psi_r", "g_beta_r", "g_psif_r", "g_betaf_r", "g_wave_r",
)  # fmt: skip
_SMOOTHING_S = {"speed": 0.35, "turn": 0.25, "gait": 0.3, "g_w_l": 0.15, "g_w_r": 0.15}
_DEFAULT_SMOOTHING_S = 0.2

_LOCOMOTION_NEXT = {
    "stand": {"walk": 0.45, "sit_down": 0.25, "stand": 0.30},
    "walk": {"walk": 0.45, "stand": 0.55},
    "sit_down": {"sit": 1.0},
    "sit": {"stand_up": 0.7, "sit": 0.3},
    "stand_up": {"stand": 1.0},
}
_LOCOMOTION_SECONDS = {
    "stand": (0.8, 3.0), "walk": (1.2, 4.0), "sit_down": (0.9, 1.4), "sit": (1.0, 4.0), "stand_up": (0.8, 1.2),
}  # fmt: skip
_STYLE_BIAS = {
    "Walking": {"walk": 2.5},
    "Sitting": {"sit_down": 3.0, "sit": 2.0},
    "Greeting": {"stand": 1.5},
}
_POSTURES = {  # hip flexion, knee flexion, trunk lean, head pitch
    "stand": (0.0, 0.05, 0.03, 0.05),
    "walk": (0.05, 0.12, 0.08, 0.1),
    "sit_down": (1.45, 1.55, 0.55, 0.3),
    "sit": (1.5, 1.5, 0.15, 0.15),
    "stand_up": (0.45, 0.45, 0.65, 0.25),
}
_REST_ARMS = {"stand": (0.05, 0.12, 0.25, 0.12), "sit": (0.35, 0.15, 1.25, 0.10)}

_GESTURES = ("none", "wave_l", "wave_r", "reach", "point_l", "point_r")
_GESTURE_POSES = {  # side -> arm pose
    "wave": (0.2, 1.35, 0.3, 2.5),
    "reach": (1.35, 0.15, 1.45, 0.1),
    "point": (1.45, 0.5, 1.5, 0.45),
}


def _choose(rng: np.random.Generator, weights: dict[str, float]) -> str:
    names = list(weights)
    p = np.array([weights[name] for name in names])
    return names[rng.choice(len(names), p=p / p.sum())]


def _locomotion_targets(rng: np.random.Generator, frames: int, fps: int, style_name: str, style: Style) -> dict:
    targets = {name: np.zeros(frames) for name in ("speed", "turn", "gait", "hip", "knee", "lean", "head_pitch")}
    targets |= {name: np.zeros(frames) for name in ("head_yaw", "rest_psi", "rest_beta", "rest_psif", "rest_betaf")}
    bias = _STYLE_BIAS[style_name]
    state, frame = _choose(rng, {"stand": 2.0, "walk": 1.0 * bias.get("walk", 1.0), "sit": 0.5}), 0
    while frame < frames:
        low, high = _LOCOMOTION_SECONDS[state]
        length = max(1, round(rng.uniform(low, high) * fps))
        span = slice(frame, frame + length)
        hip, knee, lean, head_pitch = _POSTURES[state]
        targets["hip"][span], targets["knee"][span], targets["lean"][span] = hip, knee, lean
        targets["head_pitch"][span] = head_pitch
        targets["head_yaw"][span] = rng.uniform(-0.5, 0.5) if rng.random() < 0.4 else 0.0
        arms = _REST_ARMS["sit" if state in ("sit", "sit_down") else "stand"]
        for name, value in zip(("rest_psi", "rest_beta", "rest_psif", "rest_betaf"), arms, strict=True):
            targets[name][span] = value
        if state == "walk":
            speed = rng.uniform(0.7, 1.5) * style.speed
            targets["speed"][span], targets["gait"][span] = speed, 1.0
            targets["lean"][span] = lean + 0.04 * speed
            if rng.random() < 0.5:
                turn = rng.choice([np.pi / 2, -np.pi / 2, np.pi], p=[0.4, 0.4, 0.2])
                targets["turn"][span] = turn / (length / fps)
        frame += length
        weights = {name: p * bias.get(name, 1.0) for name, p in _LOCOMOTION_NEXT[state].items()}
        state = _choose(rng, weights)
    return targets


def _gesture_targets(rng: np.random.Generator, frames: int, fps: int, style_name: str) -> dict:
    targets = {f"g_{name}_{side}": np.zeros(frames) for side in "lr" for name in ("w", "wave")}
    poses = {side: np.tile(_REST_ARMS["stand"], (frames, 1)) for side in "lr"}
    busy = 1.6 if style_name == "Greeting" else 0.7
    held = {side: _REST_ARMS["stand"] for side in "lr"}  # a fading gesture keeps its pose
    frame = 0
    while frame < frames:
        gesture = _choose(rng, {"none": 1.0, **{name: busy / 5 for name in _GESTURES[1:]}})
        seconds = rng.uniform(0.5, 3.0) if gesture == "none" else rng.uniform(0.8, 2.5)
        span = slice(frame, frame + max(1, round(seconds * fps)))
        kind = gesture.split("_")[0]
        sides = "lr" if gesture == "reach" else gesture[-1] if gesture != "none" else ""
        for side in "lr":
            if side in sides:
                held[side] = _GESTURE_POSES[kind]
                targets[f"g_w_{side}"][span] = 1.0
                targets[f"g_wave_{side}"][span] = rng.uniform(0.25, 0.45) if kind == "wave" else 0.0
            poses[side][span] = held[side]
        frame = span.stop
    for side in "lr":
        for index, name in enumerate(("psi", "beta", "psif", "betaf")):
            targets[f"g_{name}_{side}"] = poses[side][:, index]
    return targets


def _smooth(targets: dict[str, np.ndarray], fps: int) -> dict[str, np.ndarray]:
    """Two passes of a first-order low-pass filter: continuous values and velocities."""
    smoothed = {}
    for name in CHANNELS:
        a = np.exp(-1.0 / (_SMOOTHING_S.get(name, _DEFAULT_SMOOTHING_S) * fps))
        b, den = [1.0 - a], [1.0, -a]
        value = targets[name]
        for _ in range(2):
            value, _ = lfilter(b, den, value, zi=lfilter_zi(b, den) * value[0])
        smoothed[name] = value
    return smoothed


def _wobble(rng: np.random.Generator, frames: int, fps: int, amplitude: float) -> np.ndarray:
    """Small smooth noise: three low-frequency sinusoids with random phases."""
    t = np.arange(frames) / fps
    freqs = rng.uniform(0.1, 0.8, 3)
    phases = rng.uniform(0, 2 * np.pi, 3)
    return amplitude / 3 * np.sin(2 * np.pi * freqs[:, None] * t[None] + phases[:, None]).sum(axis=0)


def simulate(rng: np.random.Generator, body: Body, style: Style, style_name: str, frames: int, fps: int) -> dict:
    """Positions (F, 3) of every joint of the internal skeleton over one sequence."""
    targets = _locomotion_targets(rng, frames, fps, style_name, style) | _gesture_targets(rng, frames, fps, style_name)
    ch = _smooth(targets, fps)
    t = np.arange(frames) / fps

    gait, speed = np.clip(ch["gait"], 0.0, 1.0), np.maximum(ch["speed"], 0.0)
    cadence = (0.75 + 0.45 * speed) * style.cadence  # strides per second
    phase = 2 * np.pi * np.cumsum(cadence) / fps + rng.uniform(0, 2 * np.pi)
    hip_amp, knee_amp = 0.22 + 0.12 * speed, 0.55 + 0.35 * speed
    hip_base = ch["hip"] + _wobble(rng, frames, fps, 0.02)
    knee_base = ch["knee"] + _wobble(rng, frames, fps, 0.02)
    abduction = 0.05 + _wobble(rng, frames, fps, 0.02)
    legs = {}
    for side, offset in (("l", 0.0), ("r", np.pi)):
        hip = hip_base + gait * hip_amp * np.sin(phase + offset)
        knee = np.maximum(knee_base + gait * knee_amp * np.maximum(np.sin(phase + offset + 0.75 * np.pi), 0.0) ** 2, 0)
        legs[side] = (hip, knee)

    heading = rng.choice(4) * np.pi / 2 + rng.normal(0, 0.15) + np.cumsum(ch["turn"]) / fps
    heading = heading + _wobble(rng, frames, fps, 0.03)
    r_heading = rot_z(heading)
    leg_height = {
        side: (body.thigh * np.cos(hip) + body.shin * np.cos(hip - knee)) * np.cos(abduction)
        for side, (hip, knee) in legs.items()
    }
    forward = np.stack([np.cos(heading), np.sin(heading)], -1)
    settle = body.thigh * np.sin(hip_base) + body.shin * np.sin(hip_base - knee_base)  # feet stay put when sitting
    ground = np.cumsum(speed[:, None] * forward, axis=0) / fps - settle[:, None] * forward
    pelvis = np.concatenate([ground, (smooth_max(leg_height["l"], leg_height["r"]) + body.ankle_height)[:, None]], -1)

    j = {"pelvis": pelvis}
    sway = 0.04 * gait * np.sin(phase)
    r_trunk = r_heading @ rot_y(ch["lean"] + _wobble(rng, frames, fps, 0.02)) @ rot_x(sway)
    r_head = r_trunk @ rot_z(ch["head_yaw"] + _wobble(rng, frames, fps, 0.05)) @ rot_y(ch["head_pitch"])
    for side, sign in (("l", 1.0), ("r", -1.0)):
        hip, knee = legs[side]
        j[f"{side}_hip"] = pelvis + rotate(r_heading, np.array([0.0, sign * body.hip_half_width, 0.0]))
        j[f"{side}_knee"] = j[f"{side}_hip"] + body.thigh * rotate(r_heading, limb(hip, abduction, sign))
        j[f"{side}_ankle"] = j[f"{side}_knee"] + body.shin * rotate(r_heading, limb(hip - knee, abduction, sign))
        foot_pitch = 0.3 * (hip - knee)
        foot = np.stack([np.cos(foot_pitch), np.zeros(frames), -np.sin(foot_pitch)], -1)
        j[f"{side}_toe"] = j[f"{side}_ankle"] + body.foot * rotate(r_heading, foot)

    up = np.array([0.0, 0.0, 1.0])
    j["spine1"] = pelvis + body.spine1 * rotate(r_trunk, up)
    j["spine2"] = j["spine1"] + body.spine2 * rotate(r_trunk, up)
    j["spine3"] = j["spine2"] + body.spine3 * rotate(r_trunk, up)
    j["thorax"] = j["spine3"] + body.neck * rotate(r_trunk, up)
    j["nose"] = j["thorax"] + rotate(r_head, np.array([body.nose_forward, 0.0, body.nose_up]))
    j["head"] = j["nose"] + rotate(r_head, np.array([body.head_forward, 0.0, body.head_up]))

    for side, sign, swing_offset in (("l", 1.0, np.pi), ("r", -1.0, 0.0)):
        swing = gait * style.arm_swing * np.sin(phase + swing_offset)
        walking_arm = (
            ch["rest_psi"] + swing,
            ch["rest_beta"],
            ch["rest_psif"] + 0.5 * swing + 0.15 * gait,
            ch["rest_betaf"],
        )
        weight = np.clip(ch[f"g_w_{side}"], 0.0, 1.0)
        wave = ch[f"g_wave_{side}"] * np.sin(2 * np.pi * 2.0 * t + (0.0 if side == "l" else 1.3))
        gesture_arm = (ch[f"g_psi_{side}"], ch[f"g_beta_{side}"], ch[f"g_psif_{side}"], ch[f"g_betaf_{side}"] + wave)
        psi, beta, psif, betaf = (
            (1 - weight) * w + weight * g + _wobble(rng, frames, fps, 0.04)
            for w, g in zip(walking_arm, gesture_arm, strict=True)
        )
        j[f"{side}_collar"] = j["spine3"] + rotate(r_trunk, np.array([0.0, sign * body.collar_out, body.collar_up]))
        j[f"{side}_shoulder"] = j[f"{side}_collar"] + rotate(r_trunk, np.array([0.0, sign * body.shoulder_out, 0.0]))
        j[f"{side}_elbow"] = j[f"{side}_shoulder"] + body.upper_arm * rotate(r_trunk, limb(psi, beta, sign))
        j[f"{side}_wrist"] = j[f"{side}_elbow"] + body.forearm * rotate(r_trunk, limb(psif, betaf, sign))
    return j


# ---------------------------------------------------------------------------------------------
# The benchmark layouts.

_H36M_SOURCES = (
    "pelvis", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle", "spine2", "thorax", "nose", "head",
    "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist",
)  # fmt: skip
# The 15 joints DLow drops, filled with the internal joint nearest to where H36M has them.
_H36M_DROPPED_SOURCES = {
    4: "r_toe", 5: "r_toe", 9: "l_toe", 10: "l_toe", 11: "spine1", 16: "l_collar",
    20: "l_wrist", 21: "l_wrist", 22: "l_wrist", 23: "l_wrist", 24: "r_collar",
    28: "r_wrist", 29: "r_wrist", 30: "r_wrist", 31: "r_wrist",
}  # fmt: skip
_AMASS_SOURCES = (
    "pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle", "spine3",
    "l_toe", "r_toe", "thorax", "l_collar", "r_collar", "head", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow",
    "l_wrist", "r_wrist",
)  # fmt: skip
assert len(_H36M_SOURCES) == H36M.num_joints and len(_AMASS_SOURCES) == AMASS.num_joints


def to_h36m_layout(joints: dict[str, np.ndarray]) -> np.ndarray:
    """(F, 32, 3) float32, the 17 kept joints where DLow reads them."""
    frames = len(joints["pelvis"])
    out = np.zeros((frames, H36M_FILE_JOINTS, 3), dtype=np.float32)
    for index, name in zip(H36M_KEPT_JOINTS, _H36M_SOURCES, strict=True):
        out[:, index] = joints[name]
    for index, name in _H36M_DROPPED_SOURCES.items():
        out[:, index] = joints[name]
    return out


def to_amass_layout(joints: dict[str, np.ndarray]) -> np.ndarray:
    """(F, 22, 3) float32: the root trajectory in joint 0, the other joints relative to it."""
    out = np.stack([joints[name] for name in _AMASS_SOURCES], axis=1)
    out[:, 1:] -= out[:, :1]
    return out.astype(np.float32)


def _sequences(seed: int, fps: int, seconds: float, per_subject: int, desc: str):
    """(subject, name, joints) for every synthetic sequence, deterministic from the seed."""
    frames = round(seconds * fps)
    jobs = [(s, k) for s in range(len(SUBJECTS)) for k in range(per_subject)]
    for subject_index, k in progress_bar(jobs, desc=desc, unit="seq", leave=False):
        subject_rng = np.random.default_rng([seed, subject_index])
        body, style = sample_body(subject_rng), sample_style(subject_rng)
        style_name = STYLES[k % len(STYLES)]
        rng = np.random.default_rng([seed, subject_index, k, fps])
        name = style_name if k < len(STYLES) else f"{style_name} {k // len(STYLES)}"
        yield SUBJECTS[subject_index], name, simulate(rng, body, style, style_name, frames, fps)


def generate_h36m(seed: int = 0, seconds: float = 36.0, per_subject: int = 3) -> dict[str, dict[str, np.ndarray]]:
    """subject -> action -> (F, 32, 3), the content of a DLow `positions_3d`."""
    content: dict[str, dict[str, np.ndarray]] = {}
    for subject, name, joints in _sequences(seed, H36M_CONFIG.fps, seconds, per_subject, "synth h36m"):
        content.setdefault(subject, {})[name] = to_h36m_layout(joints)
    return content


def generate_amass(seed: int = 0, seconds: float = 36.0, per_subject: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(train windows, test windows), each (N, 150, 22, 3); windows start every t_his frames and
    the test subjects are the H36M test subjects' synthetic counterparts."""
    config = AMASS_CONFIG
    split: dict[str, list[np.ndarray]] = {"train": [], "test": []}
    for subject, _, joints in _sequences(seed, config.fps, seconds, per_subject, "synth amass"):
        layout = to_amass_layout(joints)
        starts = range(0, len(layout) - config.t_total + 1, config.t_his)
        split["test" if subject in TEST_SUBJECTS else "train"].extend(layout[s : s + config.t_total] for s in starts)
    empty = np.zeros((0, config.t_total, AMASS_FILE_JOINTS, 3), np.float32)
    return tuple(np.stack(split[name]) if split[name] else empty for name in ("train", "test"))


def write_synthetic(
    out: Path, fmt: str = "h36m", seed: int = 0, seconds: float = 36.0, per_subject: int = 3
) -> list[Path]:
    """Write the synthetic dataset in `fmt` under the folder `out`; returns the files written.

    Each file is written to a temporary name first and renamed, so an interrupted run leaves no
    half-written dataset behind.
    """
    if fmt not in FORMATS:
        raise SwiftDiffError(f"unknown format '{fmt}' (choose from: {', '.join(FORMATS)})")
    minimum = (H36M_CONFIG if fmt == "h36m" else AMASS_CONFIG).t_total + 1
    fps = (H36M_CONFIG if fmt == "h36m" else AMASS_CONFIG).fps
    if round(seconds * fps) < minimum:
        raise SwiftDiffError(f"--seconds {seconds} gives fewer than the {minimum} frames one window needs")
    if per_subject < 1:
        raise SwiftDiffError(f"sequences per subject must be at least 1, got {per_subject}")
    out.mkdir(parents=True, exist_ok=True)
    if fmt == "h36m":
        payload = {H36M_FILE: {H36M_KEY: generate_h36m(seed, seconds, per_subject)}}
    else:
        train, test = generate_amass(seed, seconds, per_subject)
        payload = {AMASS_TRAIN_FILE: {AMASS_KEY: train}, AMASS_TEST_FILE: {AMASS_KEY: test}}
    written = []
    for name, arrays in payload.items():
        with written_whole(out / name) as partial:
            np.savez_compressed(partial, **arrays)
        written.append(out / name)
    return written

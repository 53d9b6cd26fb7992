"""The names of cached teachers: content hashes of everything that went into them."""

import hashlib
import json
from dataclasses import asdict

from swiftdiff.checkpoint import Checkpoint, weights_digest
from swiftdiff.data import MotionData
from swiftdiff.diffusion import NUM_TRAIN_STEPS
from swiftdiff.presets import Preset, TrainSettings

# What stage 0 (teacher training: its loss, model, data sampling, DCT) and the one-step teacher
# (stage 1's loss, the samplers, the validation set) compute; bump on any change of their outputs.
STAGE0_ALGORITHM = 1
ONE_STEP_ALGORITHM = 2  # 2: a one-step model's output is x0_hat, no longer a DDIM update to t = 0


def content_key(*parts: object) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def stage0_key(preset: Preset, data: MotionData, *, settings: TrainSettings, seed: int) -> str:
    """Names the S-step teacher stage 0 trains from these inputs with today's algorithm."""
    return content_key("stage0", STAGE0_ALGORITHM, data.fingerprint, asdict(preset.teacher), preset.teacher_steps,
                       settings.recorded(), preset.cond_drop, preset.ema_decay, seed)  # fmt: skip


def one_step_key(data: MotionData, teacher: Checkpoint, stage1: TrainSettings, validation_config: dict) -> str:
    """Names the cached one-step teacher stage 1 makes from these inputs with today's algorithm. An S
    that does not divide T is marked: its teacher now runs the reference's first S timesteps (it ran
    them all before), so entries built then are other teachers; every other key is as it was."""
    parts = [ONE_STEP_ALGORITHM, data.fingerprint, weights_digest(teacher.state_dict),
             teacher.teacher_steps, stage1.recorded(), validation_config]  # fmt: skip
    if NUM_TRAIN_STEPS % teacher.teacher_steps:
        parts.append("the reference's first S timesteps")
    return content_key(*parts)

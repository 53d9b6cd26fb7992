"""Checkpoints: the model's configuration, its weights and a format version in one file.

Files are written to a temporary name and renamed, so a crash never leaves half a checkpoint, and
read with `torch.load(weights_only=True)`, so a file can carry tensors and plain values but never
code. Each records a digest of its whole content (weights and description), checked on loading:
a changed byte is refused, not used. A plain state dict (the authors' released TransFusion files)
is recognised and pointed to `teacher import`.
"""

import hashlib
import io
import pickle
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn

from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import content_digest, written_whole
from swiftdiff.models import CONFIGS, DENOISERS, ModelConfig, build_denoiser

FORMAT = "swiftdiff-checkpoint"
VERSION = 1
ROLES = ("teacher", "one-step", "student")


class CheckpointError(SwiftDiffError):
    """A checkpoint file that is missing, corrupted, foreign or inconsistent."""


@dataclass
class Checkpoint:
    role: str  # teacher (S-step sampling), one-step (stage 1) or student (stage 2)
    model_config: ModelConfig  # rebuilds the denoiser; its class names the kind
    dataset: str  # 'h36m' or 'amass': fixes t_his, t_pred and the joints
    teacher_steps: int  # S of the teacher this model is (or was distilled from)
    state_dict: dict[str, torch.Tensor]
    meta: dict = field(default_factory=dict)  # provenance: data fingerprint, settings, metrics

    @property
    def kind(self) -> str:
        """A key of swiftdiff.models.DENOISERS."""
        return next(kind for kind, config in CONFIGS.items() if isinstance(self.model_config, config))

    def build(self, device: torch.device | str = "cpu") -> nn.Module:
        """The denoiser with these weights, in eval mode."""
        model = build_denoiser(self.model_config)
        load_weights(model, self.state_dict, f"{self.role} checkpoint")
        return model.to(device).eval()

    @property
    def num_sampling_steps(self) -> int:
        return self.teacher_steps if self.role == "teacher" else 1


def load_weights(model: nn.Module, state_dict: dict[str, torch.Tensor], what: str) -> None:
    """`load_state_dict(strict=True)` whose mismatch is one clear line."""
    expected = model.state_dict()
    missing = [key for key in expected if key not in state_dict]
    unexpected = [key for key in state_dict if key not in expected]
    wrong = [key for key in expected if key in state_dict and state_dict[key].shape != expected[key].shape]
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (first: {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (first: {unexpected[0]})")
        if wrong:
            key = wrong[0]
            got, want = tuple(state_dict[key].shape), tuple(expected[key].shape)
            parts.append(f"{len(wrong)} of another shape (first: {key} is {got}, expected {want})")
        raise CheckpointError(f"{what} does not fit the {type(model).__name__}: {'; '.join(parts)} weights")
    model.load_state_dict(state_dict, strict=True)


def weights_digest(state_dict: dict[str, torch.Tensor]) -> str:
    """sha256 over every tensor's name, shape, dtype and bytes, in name order: equal for equal
    weights however they were saved, different when one byte of one tensor differs. (It names the
    teacher in cache keys: a change of its formula would miss every cached and bundled teacher.)"""
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().cpu().contiguous()
        digest.update(f"{name}:{tuple(tensor.shape)}:{tensor.dtype}".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def save_checkpoint(path: Path, checkpoint: Checkpoint) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "kind": checkpoint.kind,
        "role": checkpoint.role,
        "model_config": asdict(checkpoint.model_config),
        "dataset": checkpoint.dataset,
        "teacher_steps": checkpoint.teacher_steps,
        "state_dict": {key: value.detach().cpu() for key, value in checkpoint.state_dict.items()},
        "meta": checkpoint.meta,
    }
    return save_torch_file(path, payload)


def save_torch_file(path: Path, payload: dict) -> Path:
    """`torch.save` of `payload` with its digest, written whole. Serialised in memory first: torch's
    own file writer reports a full disk as a bare RuntimeError, a plain write as the OSError it is."""
    buffer = io.BytesIO()
    torch.save({**payload, "digest": payload_digest(payload)}, buffer)
    with written_whole(path) as partial:
        partial.write_bytes(buffer.getbuffer())
    return path


def payload_digest(payload: dict) -> str:
    """What a saved dict (a checkpoint, a validation set) records of its whole content, tensors at
    any depth and everything else, to find damage on reading."""
    tensors: dict[str, torch.Tensor] = {}

    def described(value: object, name: str) -> object:
        if isinstance(value, torch.Tensor):
            tensors[name] = value
            return "tensor"
        if isinstance(value, dict):
            return {str(key): described(item, f"{name}/{key}") for key, item in value.items()}
        return value

    rest = described({key: value for key, value in payload.items() if key != "digest"}, "")
    return content_digest([rest, weights_digest(tensors)])


def read_torch_file(path: Path, what: str = "checkpoint") -> object:
    """`torch.load(weights_only=True)` with every failure a `CheckpointError` naming the file."""
    if path.is_dir():
        raise CheckpointError(f"{what} {path}: a folder, not a file")
    if not path.is_file():
        raise CheckpointError(f"{what} not found: {path}")
    with path.open("rb") as file:
        start = file.read(4)
    if not start:
        raise CheckpointError(f"{path}: an empty file, not a {what}")
    if not start.startswith((b"PK\x03\x04", b"\x80")):  # torch's zip format, or its older plain pickle
        raise CheckpointError(f"{path}: not a PyTorch file, so not a {what} (it starts with {start!r})")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about pickle protocols before refusing anyway
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        after = str(error).split("WeightsUnpickler error:", 1)[-1]
        reason = next((line.strip() for line in after.splitlines() if line.strip()), "not a weights-only file")
        raise CheckpointError(f"{path}: refused to load: not a weights-only {what} ({reason})") from None
    except Exception as error:  # damaged bytes reach torch's unpickler and zip reader as any error at all
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise CheckpointError(f"{path}: not a readable {what} ({type(error).__name__}: {reason})") from None


def check_digest(path: Path, payload: dict, what: str) -> None:
    """Refuse a file whose content no longer matches the digest it was written with (files from
    before digests were recorded have none, and are read as they are)."""
    recorded = payload.get("digest")
    if recorded is None:
        return
    try:
        actual = payload_digest(payload)
    except Exception:  # a damaged description may not even be hashable the way it was written
        actual = None
    if actual != recorded:
        raise CheckpointError(f"{path}: damaged: its content does not match the digest it was saved with ({what})")


def load_checkpoint(path: Path) -> Checkpoint:
    payload = read_torch_file(path)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        if isinstance(payload, dict) and payload and all(isinstance(v, torch.Tensor) for v in payload.values()):
            raise CheckpointError(
                f"{path}: a plain state dict, not a swiftdiff checkpoint; "
                "import a TransFusion file with `swiftdiff-study teacher import`"
            )
        raise CheckpointError(f"{path}: not a swiftdiff checkpoint")
    if payload.get("version") != VERSION:
        found = payload.get("version")
        raise CheckpointError(f"{path}: checkpoint format version {found}; this swiftdiff reads version {VERSION}")
    kind, role = payload.get("kind"), payload.get("role")
    if kind not in DENOISERS or role not in ROLES:
        raise CheckpointError(f"{path}: unknown model kind '{kind}' or role '{role}'")
    state_dict = payload.get("state_dict")
    if not isinstance(state_dict, dict) or not all(isinstance(v, torch.Tensor) for v in state_dict.values()):
        raise CheckpointError(f"{path}: the checkpoint's weights are malformed")
    check_digest(path, payload, "checkpoint")
    try:
        model_config = CONFIGS[kind](**dict(payload.get("model_config") or {}))
        build_denoiser(model_config)
        return Checkpoint(
            role=role,
            model_config=model_config,
            dataset=str(payload.get("dataset")),
            teacher_steps=int(payload.get("teacher_steps") or 0),
            state_dict=state_dict,
            meta=dict(payload.get("meta") or {}),
        )
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: the model configuration is invalid ({error})") from None

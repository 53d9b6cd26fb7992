import os
import pickle
from dataclasses import asdict, replace

import pytest
import torch

from swiftdiff.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from swiftdiff.models import SwiftDiffConfig, SwiftDiffDenoiser

CONFIG = SwiftDiffConfig(input_feats=48, num_frames=20, num_layers=2, latent_dim=32, dropout=0.0)


def student() -> Checkpoint:
    torch.manual_seed(0)
    model = SwiftDiffDenoiser(**asdict(CONFIG))
    torch.nn.init.normal_(model.out.weight)  # zero-initialised: give it values a scramble would change
    return Checkpoint("student", CONFIG, "h36m", 20, model.state_dict(), {"note": "test"})


def test_round_trip(tmp_path):
    original = student()
    path = save_checkpoint(tmp_path / "a.pt", original)
    loaded = load_checkpoint(path)
    assert loaded.model_config == CONFIG and loaded.meta == {"note": "test"} and loaded.num_sampling_steps == 1
    assert (loaded.kind, loaded.role, loaded.dataset, loaded.teacher_steps) == ("swiftdiff", "student", "h36m", 20)
    rebuilt = loaded.build().state_dict()
    assert list(rebuilt) == list(original.state_dict)
    for key, tensor in original.state_dict.items():
        assert torch.equal(rebuilt[key], tensor), key
    x, cond = torch.randn(2, 20, 48), torch.randn(2, 20, 48)
    t = torch.full((2,), 951)
    model = SwiftDiffDenoiser(**asdict(CONFIG))
    model.load_state_dict(original.state_dict)
    assert torch.equal(loaded.build().eval()(x, t, cond), model.eval()(x, t, cond))
    assert [p.name for p in tmp_path.iterdir()] == ["a.pt"]  # no partial file left behind


def error_of(path) -> str:
    with pytest.raises(CheckpointError) as caught:
        load_checkpoint(path)
    assert "\n" not in str(caught.value)
    return str(caught.value)


def test_missing_and_corrupted(tmp_path):
    assert "not found" in error_of(tmp_path / "none.pt")
    path = save_checkpoint(tmp_path / "a.pt", student())
    path.write_bytes(path.read_bytes()[:200])
    assert "not a readable checkpoint" in error_of(path)


def test_code_in_a_file_is_refused(tmp_path):
    class Payload:
        def __reduce__(self):
            return (os.system, ("echo unsafe",))

    path = tmp_path / "evil.pt"
    with path.open("wb") as handle:
        pickle.dump({"format": "swiftdiff-checkpoint", "payload": Payload()}, handle)
    assert "refused to load: not a weights-only checkpoint" in error_of(path)


def test_foreign_files(tmp_path):
    plain = tmp_path / "plain.pt"
    torch.save(SwiftDiffDenoiser(**asdict(CONFIG)).state_dict(), plain)
    assert "plain state dict" in error_of(plain) and "teacher import" in error_of(plain)
    other = tmp_path / "other.pt"
    torch.save({"epoch": 3}, other)
    assert "not a swiftdiff checkpoint" in error_of(other)
    newer = tmp_path / "newer.pt"
    torch.save({"format": "swiftdiff-checkpoint", "version": 99}, newer)
    assert "version 99" in error_of(newer)


def test_weights_that_do_not_fit(tmp_path):
    checkpoint = student()
    checkpoint.model_config = replace(CONFIG, latent_dim=64)
    path = save_checkpoint(tmp_path / "a.pt", checkpoint)
    with pytest.raises(CheckpointError, match="of another shape"):
        load_checkpoint(path).build()

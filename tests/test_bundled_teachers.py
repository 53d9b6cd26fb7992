"""The tiny preset's teachers shipped in swiftdiff/assets/teachers/ are what today's code makes:
their names are today's cache keys for the default synthetic dataset, and the stored outputs F_t
and Acc_t equal a recomputation from the stored one-step checkpoint. A change to the sampler, the
DCT, the models or the losses that alters the outputs without bumping the algorithm version (and
rebuilding the assets with `swiftdiff-study teacher build --preset tiny`) fails here."""

import pytest
import torch

from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.data import load_dataset
from swiftdiff.prediction import Predictor, best_of_k_ade, outputs_on_pairs
from swiftdiff.presets import TINY
from swiftdiff.teachers.entry import BUNDLED_TEACHERS, CachedTeacher
from swiftdiff.teachers.keys import one_step_key, stage0_key

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def bundled() -> CachedTeacher:
    folders = [path for path in BUNDLED_TEACHERS.iterdir() if path.is_dir()]
    assert len(folders) == 1, folders
    return CachedTeacher(folders[0])


def test_the_bundled_files_carry_todays_keys(bundled, synthetic_h36m):
    data = load_dataset("h36m", synthetic_h36m)
    assert bundled.manifest.data_fingerprint == data.fingerprint
    key = stage0_key(TINY, data, settings=TINY.teacher_training, seed=0)
    assert bundled.manifest.teacher["source"] == f"bundled:{key}"
    teacher = load_checkpoint(BUNDLED_TEACHERS / f"{key}.pt")
    validation = {"pairs": TINY.validation_pairs, "acc_samples": TINY.acc_samples, "seed": 0}
    assert bundled.key == bundled.folder.name == one_step_key(data, teacher, TINY.stage1, validation)


def test_the_stored_outputs_equal_todays_computation(bundled):
    validation = bundled.validation
    predictor = Predictor.from_checkpoint(bundled.checkpoint, CPU)
    pairs = slice(0, 32)
    recomputed = outputs_on_pairs(predictor, validation.x_obs[pairs], validation.eps[pairs],
                                  validation.inpaint_noise[:, pairs])  # fmt: skip
    stored = validation.teacher_outputs[pairs]
    # The frozen, optimised trace that predicts rounds differently from the module (2e-5 at most here);
    # the old one-step formula was 2.5e-2 off.
    scale = stored.abs().mean()
    assert (recomputed - stored).abs().max() < 1e-3 * scale, "the bundled F_t are not what today's code computes"
    acc = best_of_k_ade(predictor, validation.windows.numpy(), samples=validation.acc_samples, seed=validation.acc_seed)
    assert acc == pytest.approx(bundled.acc_teacher, rel=1e-5)

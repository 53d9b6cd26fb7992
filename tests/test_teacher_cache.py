import json
import shutil
from dataclasses import replace

import pytest
import torch

from swiftdiff.teacher_cache import CachedTeacher, TeacherCacheError, build_teacher, list_teachers, open_teacher

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def built(tmp_path_factory, micro_data, micro_preset):
    home = tmp_path_factory.mktemp("home")
    teacher, hit = build_teacher(micro_preset, micro_data, home, device=CPU, progress=False)
    return home, teacher, hit


def test_first_build_trains_and_stores_everything(built, micro_data, micro_preset):
    home, teacher, hit = built
    assert not hit
    assert sorted(p.name for p in teacher.folder.iterdir()) == ["manifest.json", "one_step.pt", "validation.pt"]
    assert teacher.manifest["data_fingerprint"] == micro_data.fingerprint
    validation = teacher.validation
    pairs, t_his, feats = micro_preset.validation_pairs, micro_data.config.t_his, micro_data.config.input_feats
    assert validation.x_obs.shape == (pairs, t_his, feats) and validation.eps.shape == (pairs, 20, feats)
    assert validation.teacher_outputs.shape == (pairs, 20, feats) and validation.inpaint_noise.shape == (
        1,
        pairs,
        20,
        feats,
    )
    assert teacher.acc_teacher > 0
    assert not any(p.name.startswith(".building") for p in (home / "teachers").iterdir())


def test_second_build_is_a_cache_hit_that_trains_nothing(built, micro_data, micro_preset, monkeypatch):
    home, first, _ = built

    def no_training(*args, **kwargs):
        raise AssertionError("a cache hit must not train")

    monkeypatch.setattr("swiftdiff.teacher_cache.distill_one_step", no_training)
    monkeypatch.setattr("swiftdiff.teacher_cache.train_teacher", no_training)
    again, hit = build_teacher(micro_preset, micro_data, home, device=CPU, progress=False)
    assert hit and again.key == first.key and again.manifest["created"] == first.manifest["created"]


def test_any_changed_input_is_a_miss(built, micro_data, micro_preset):
    home, first, _ = built
    longer = replace(micro_preset, stage1=replace(micro_preset.stage1, epochs=2))
    other, hit = build_teacher(longer, micro_data, home, device=CPU, progress=False)
    assert not hit and other.key != first.key
    reseeded, hit = build_teacher(micro_preset, micro_data, home, device=CPU, seed=1, progress=False)
    assert not hit and reseeded.key not in (first.key, other.key)
    assert len(list_teachers(home)) == 3


def test_loading_needs_neither_the_multi_step_teacher_nor_stage_0(built, tmp_path):
    _, teacher, _ = built
    copy = tmp_path / teacher.key  # a folder with no stage-0 teacher anywhere near it
    shutil.copytree(teacher.folder, copy)
    loaded = CachedTeacher(copy)
    predictor = loaded.predictor(CPU)
    assert predictor.sampler.timesteps == [801]  # t* of S = 5: range(0, 1000, 200) + 1 ends at 801
    x_obs = loaded.validation.x_obs[:2]
    assert predictor.predict(x_obs, 3, torch.Generator().manual_seed(0)).shape == (2, 3, 100, 48)


def test_data_fingerprint_mismatch_is_a_clear_error(built, tmp_path):
    from swiftdiff.data import load_dataset
    from swiftdiff.data.synthetic import write_synthetic

    _, teacher, _ = built
    write_synthetic(tmp_path, "h36m", seed=9, seconds=26, per_subject=1)
    with pytest.raises(TeacherCacheError, match="built on other data"):
        teacher.check_data(load_dataset("h36m", tmp_path))


def test_teacher_time_is_measured_once_per_device_kind(built, monkeypatch):
    _, teacher, _ = built
    first = teacher.teacher_time(CPU, samples=4, runs=2)
    assert first > 0 and len(teacher.timings()) == 1

    def no_timing(*args, **kwargs):
        raise AssertionError("a cached timing must not be measured again")

    monkeypatch.setattr("swiftdiff.teacher_cache.inference_time", no_timing)
    assert teacher.teacher_time(CPU, samples=4, runs=2) == first
    assert json.loads((teacher.folder / "timing.json").read_text())


def test_open_by_key_prefix(built):
    home, teacher, _ = built
    assert open_teacher(home, teacher.key[:6]).key == teacher.key
    with pytest.raises(TeacherCacheError, match="no cached teacher matches"):
        open_teacher(home, "zzzz")

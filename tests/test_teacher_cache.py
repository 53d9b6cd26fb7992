import json
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from swiftdiff.teachers.build import build_teacher
from swiftdiff.teachers.entry import (
    BUNDLED_TEACHERS,
    MANIFEST,
    CachedTeacher,
    Manifest,
    TeacherCacheError,
    find_teacher,
    list_teachers,
    open_teacher,
)
from swiftdiff.training.loop import TrainingRun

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
    assert teacher.manifest.data_fingerprint == micro_data.fingerprint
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

    monkeypatch.setattr("swiftdiff.teachers.build.distill_one_step", no_training)
    monkeypatch.setattr("swiftdiff.teachers.build.train_teacher", no_training)
    again, hit = build_teacher(micro_preset, micro_data, home, device=CPU, progress=False)
    assert hit and again.key == first.key and again.manifest.created == first.manifest.created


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


def test_stages_0_and_1_produce_what_the_cache_records(built, micro_data, micro_preset):
    """Stage 0 ran (no bundled teacher for the micro data) and left its S-step checkpoint where the
    manifest says; stage 1 started from its weights and changed them; the stored F_t and Acc_t are
    what the stored one-step checkpoint gives today."""
    from swiftdiff.prediction import Predictor, best_of_k_ade, outputs_on_pairs
    from swiftdiff.teachers.keys import ONE_STEP_ALGORITHM, STAGE0_ALGORITHM, stage0_key

    _, teacher, _ = built
    key = stage0_key(micro_preset, micro_data, settings=micro_preset.teacher_training, seed=0)
    assert teacher.manifest.teacher["source"] == f"trained:{key}"
    assert teacher.manifest.algorithm == {"stage0": STAGE0_ALGORITHM, "one_step": ONE_STEP_ALGORITHM}
    multi_step = teacher.multi_step_checkpoint()
    assert multi_step.role == "teacher" and multi_step.teacher_steps == 5 and multi_step.meta["epochs"] == 1
    one_step = teacher.checkpoint
    assert one_step.role == "one-step" and one_step.num_sampling_steps == 1
    assert one_step.state_dict.keys() == multi_step.state_dict.keys()
    assert any(not torch.equal(one_step.state_dict[k], multi_step.state_dict[k]) for k in one_step.state_dict)

    validation = teacher.validation
    predictor = Predictor.from_checkpoint(one_step, CPU)
    recomputed = outputs_on_pairs(predictor, validation.x_obs, validation.eps, validation.inpaint_noise)
    torch.testing.assert_close(recomputed, validation.teacher_outputs, rtol=1e-5, atol=1e-6)
    acc = best_of_k_ade(predictor, validation.windows.numpy(), samples=validation.acc_samples, seed=validation.acc_seed)
    assert acc == pytest.approx(teacher.acc_teacher, rel=1e-6)


def test_a_changed_algorithm_version_is_a_miss(built, micro_data, micro_preset, monkeypatch):
    home, first, _ = built
    monkeypatch.setattr("swiftdiff.teachers.keys.ONE_STEP_ALGORITHM", 99)
    other, hit = build_teacher(micro_preset, micro_data, home, device=CPU, progress=False)
    assert not hit and other.key != first.key and other.manifest.algorithm["one_step"] == 99
    shutil.rmtree(other.folder)
    monkeypatch.setattr("swiftdiff.teachers.keys.STAGE0_ALGORITHM", 99)
    retrained, hit = build_teacher(micro_preset, micro_data, home, device=CPU, progress=False)
    assert not hit and retrained.manifest.teacher["source"] != first.manifest.teacher["source"]
    shutil.rmtree(retrained.folder)


def test_find_teacher_matches_every_input_or_says_what_differs(built, micro_data, micro_preset):
    home, teacher, _ = built
    assert find_teacher(home, micro_preset, micro_data).key == teacher.key
    fewer_pairs = replace(micro_preset, validation_pairs=8)
    with pytest.raises(TeacherCacheError, match=r"differs in validation pairs 16 \(wanted 8\)"):
        find_teacher(home, fewer_pairs, micro_data)
    with pytest.raises(TeacherCacheError, match=r"validation acc_samples 2 \(wanted 5\)"):
        find_teacher(home, replace(micro_preset, acc_samples=5), micro_data)
    with pytest.raises(TeacherCacheError, match=r"seed 0 \(wanted 3\)"):
        find_teacher(home, micro_preset, micro_data, seed=3)
    imported = home.parent / "imported.pt"
    from swiftdiff.checkpoint import save_checkpoint

    save_checkpoint(imported, teacher.multi_step_checkpoint())
    with pytest.raises(TeacherCacheError, match="teacher stage 0"):
        find_teacher(home, micro_preset, micro_data, teacher_checkpoint=imported)
    longer_stage0 = replace(micro_preset, teacher_training=replace(micro_preset.teacher_training, epochs=3))
    with pytest.raises(TeacherCacheError, match="differs in teacher stage 0"):
        find_teacher(home, longer_stage0, micro_data)  # a teacher trained longer is another teacher


def test_open_by_key_prefix(built):
    home, teacher, _ = built
    assert open_teacher(home, teacher.key[:6]).key == teacher.key
    with pytest.raises(TeacherCacheError, match="no cached teacher matches"):
        open_teacher(home, "zzzz")


def _teacher_build(home: Path, data: Path, *more: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "swiftdiff", "teacher", "build", "--preset", "micro", "--data", str(data),
               "--home", str(home), *more]  # fmt: skip
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow  # kills a training process
def test_an_interrupted_build_leaves_nothing_and_the_next_resumes(tmp_path, micro_data, micro_preset, monkeypatch):
    """SIGKILL in the middle of stage 1: no cache entry appears (a later create or worker finds
    none), and the next build resumes from the last epoch saved instead of starting over."""
    home, data = tmp_path / "home", micro_data.sources[0].parent
    build = _teacher_build(home, data, "--stage1-epochs", "150")
    resume = wait_for_file(home / "teachers", ".building-*/stage1.resume.pt", build)
    time.sleep(0.5)
    build.send_signal(signal.SIGKILL)
    build.wait(timeout=30)
    assert list_teachers(home) == []
    with pytest.raises(TeacherCacheError, match="no cached teacher"):
        find_teacher(home, micro_preset, micro_data)
    saved_epoch = torch.load(resume, weights_only=True)["epoch"]
    assert 0 < saved_epoch < 150

    resumed_from = []
    load = TrainingRun.load_state_dict
    monkeypatch.setattr(TrainingRun, "load_state_dict", lambda run, saved: (resumed_from.append(saved["epoch"]),
                                                                            load(run, saved))[1])  # fmt: skip
    longer = replace(micro_preset, stage1=replace(micro_preset.stage1, epochs=150))
    teacher, hit = build_teacher(micro_preset, micro_data, home, device=CPU, stage1_settings=longer.stage1,
                                 progress=False)  # fmt: skip
    assert not hit and resumed_from and resumed_from[-1] >= saved_epoch
    assert [entry.key for entry in list_teachers(home)] == [teacher.key]
    assert not any(path.name.startswith(".building") for path in (home / "teachers").iterdir())
    assert sorted(path.name for path in teacher.folder.iterdir()) == ["manifest.json", "one_step.pt", "validation.pt"]


@pytest.mark.slow  # two building processes
def test_two_builds_at_once_one_builds_and_the_other_waits_for_it(tmp_path, micro_data):
    home, data = tmp_path / "home", micro_data.sources[0].parent
    builds = [_teacher_build(home, data, "--stage1-epochs", "100") for _ in range(2)]
    outputs = [build.communicate(timeout=300) for build in builds]
    assert [build.returncode for build in builds] == [0, 0], outputs
    said = sorted(out + err for out, err in outputs)
    assert sum("built: teacher" in text for text in said) == 1 and sum("cache hit" in text for text in said) == 1
    assert any("waiting for another build" in text for text in said), said
    (entry,) = list_teachers(home)
    assert all(entry.key in text for text in said)


def wait_for_file(root: Path, pattern: str, process: subprocess.Popen, timeout: float = 120) -> Path:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = list(root.glob(pattern)) if root.is_dir() else []
        if found:
            return found[0]
        assert process.poll() is None, process.communicate()
        time.sleep(0.05)
    raise AssertionError(f"no {pattern} under {root} after {timeout} s")


def test_the_manifest_reads_every_field_a_bundled_entry_wrote(tmp_path):
    for path in BUNDLED_TEACHERS.glob(f"*/{MANIFEST}"):
        written = json.loads(path.read_text())
        manifest = Manifest.read(path)
        assert manifest.as_dict() == written  # nothing dropped, nothing added: its digest still holds
        assert manifest.last_pose_val is None and manifest.acc_teacher == written["acc_teacher"]


def test_a_written_manifest_reads_back_and_a_changed_field_is_refused(tmp_path):
    manifest = Manifest.read(next(BUNDLED_TEACHERS.glob(f"*/{MANIFEST}")))
    rewritten = replace(manifest, key="0123456789abcdef", last_pose_val=0.7375).write(tmp_path)
    assert Manifest.read(tmp_path / MANIFEST) == rewritten and rewritten.digest != manifest.digest
    raw = json.loads((tmp_path / MANIFEST).read_text())
    (tmp_path / MANIFEST).write_text(json.dumps({**raw, "acc_teacher": 0.1}))
    with pytest.raises(TeacherCacheError, match="does not match its digest"):
        Manifest.read(tmp_path / MANIFEST)
    (tmp_path / MANIFEST).write_text(json.dumps({**raw, "last_pose_val": "far"}))
    with pytest.raises(TeacherCacheError, match="last_pose_val missing or malformed"):
        Manifest.read(tmp_path / MANIFEST)

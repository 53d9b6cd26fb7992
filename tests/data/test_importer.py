import json

import numpy as np
import pytest

from swiftdiff.data import load_dataset
from swiftdiff.data.importer import IMPORT_MANIFEST, ImportSettings, import_mocap
from swiftdiff.data.npz import read_npz
from swiftdiff.errors import DataError
from tests.data.small_rig import ROOT_CHANNELS, SMALL_RIG, column, standing, write_bvh

# H36M file joints (of 32) of some kept joints
L_HIP, THORAX, HEAD_TOP, L_ELBOW, L_WRIST = 6, 13, 15, 18, 19


def _posed(frames: int) -> np.ndarray:
    """Frame 0 the rest pose; from frame 1 the root turned 90 degrees about Y and the left elbow bent up."""
    motion = standing(SMALL_RIG, frames)
    motion[1:, column(SMALL_RIG, "Hips", "Yrotation")] = 90
    motion[1:, column(SMALL_RIG, "LowerArm_L", "Zrotation")] = 90
    return motion


def _subjects(src, names, frames=150, frame_time=0.02, rig=SMALL_RIG, motion=None):
    for name in names:
        write_bvh(src / name / "walk.bvh", rig, _posed(frames) if motion is None else motion, frame_time)
    return src


def _positions(out, subject="A", sequence="walk"):
    return read_npz(out / "data_3d_h36m.npz", "positions_3d")[subject][sequence]


def test_h36m_positions_against_hand_computed_kinematics(tmp_path):
    src = _subjects(tmp_path / "src", ["A", "B"])
    manifest = import_mocap(src, tmp_path / "out", ImportSettings("h36m", test_subjects=("B",)), progress=False)
    frames = _positions(tmp_path / "out")
    assert frames.shape == (150, 32, 3) and frames.dtype == np.float32
    # Y up in cm -> Z up in metres: (x, y, z) -> (x, -z, y) / 100. Frame 1 by hand (see small_rig):
    # hip (0.5, 90, -10), elbow (0.5, 130, -40), wrist (0.5, 155, -40), head top (0.5, 160, 0), neck (0.5, 135, 0)
    np.testing.assert_allclose(frames[1, L_HIP], [0.005, 0.10, 0.90], atol=1e-6)
    np.testing.assert_allclose(frames[1, L_ELBOW], [0.005, 0.40, 1.30], atol=1e-6)
    np.testing.assert_allclose(frames[1, L_WRIST], [0.005, 0.40, 1.55], atol=1e-6)
    np.testing.assert_allclose(frames[1, HEAD_TOP], [0.005, 0.0, 1.60], atol=1e-6)
    np.testing.assert_allclose(frames[1, THORAX], [0.005, 0.0, 1.35], atol=1e-6)
    np.testing.assert_array_equal(frames[:, 16], frames[:, THORAX])  # a dropped joint sits on its anchor
    record = manifest["files"][0]
    assert (record["rig"], record["units"], record["up"]) == ("generic", "auto: cm", "auto: y")
    assert record["frames"] == record["frames_out"] == 150 and record["split"] == "train"
    assert manifest["split"] == {
        "train": ["A"], "val": [], "test": ["B"], "chosen": "given",
        "val_chosen": "default: no training subject has two clips long enough for a window, so (fewer than three "
        "training subjects) the tail of each training sequence",
    }  # fmt: skip
    assert "replace its OFFSET" in manifest["conventions"]["position_channels"]
    assert record["body_m"]["leg"] == pytest.approx(0.85) and record["body_m"]["head_top_above_head"] == 0.15
    assert record["head_top"] == "Head end site"
    assert manifest["rigs"]["generic"]["shoulder_l"] == "UpperArm_L"
    assert json.loads((tmp_path / "out" / IMPORT_MANIFEST).read_text()) == manifest


def test_the_same_motion_in_mm_and_z_up_gives_the_same_file(tmp_path):
    reference = _subjects(tmp_path / "cm", ["A", "B"])
    import_mocap(reference, tmp_path / "out-cm", ImportSettings("h36m"), progress=False)
    # the rig in millimetres with Z up: every offset and the root's path (x, y, z) -> (x, -z, y), times 10
    z_up = tuple(
        (name, parent, (10 * o[0], -10 * o[2], 10 * o[1]), channels, end and (10 * end[0], -10 * end[2], 10 * end[1]))
        for name, parent, o, channels, end in SMALL_RIG
    )
    motion = _posed(150)
    motion[:, :3] = np.stack([10 * motion[:, 0], -10 * motion[:, 2], 10 * motion[:, 1]], axis=1)
    # the same turn about the new up axis: the root's Yrotation channel becomes a turn about Z (its
    # channels are Z X Y), and the elbow's Z axis (forward in Y-up) is now -Y
    motion[:, column(SMALL_RIG, "Hips", "Zrotation")] = motion[:, column(SMALL_RIG, "Hips", "Yrotation")]
    motion[:, column(SMALL_RIG, "Hips", "Yrotation")] = 0
    elbow_z, elbow_y = column(SMALL_RIG, "LowerArm_L", "Zrotation"), column(SMALL_RIG, "LowerArm_L", "Yrotation")
    motion[:, elbow_y] = -motion[:, elbow_z]
    motion[:, elbow_z] = 0
    z_src = _subjects(tmp_path / "mm", ["A", "B"], rig=z_up, motion=motion)
    manifest = import_mocap(z_src, tmp_path / "out-mm", ImportSettings("h36m"), progress=False)
    assert (manifest["files"][0]["units"], manifest["files"][0]["up"]) == ("auto: mm", "auto: z")
    np.testing.assert_allclose(_positions(tmp_path / "out-mm"), _positions(tmp_path / "out-cm"), atol=1e-5)
    explicit = import_mocap(
        z_src, tmp_path / "out-given", ImportSettings("h36m", units="0.001", up="z"), progress=False
    )
    assert (explicit["files"][0]["units"], explicit["files"][0]["up"]) == ("0.001 m per unit", "z")
    np.testing.assert_array_equal(_positions(tmp_path / "out-given"), _positions(tmp_path / "out-mm"))


def test_resampled_to_the_layout_rate(tmp_path):
    src = _subjects(tmp_path / "src", ["A", "B"], frames=360, frame_time=1 / 120)
    manifest = import_mocap(src, tmp_path / "out", ImportSettings("h36m"), progress=False)
    record = manifest["files"][0]
    assert record["rate"] == 120.0 and record["frames"] == 360 and record["frames_out"] == 150  # 2.99 s at 50 Hz
    frames = _positions(tmp_path / "out")
    # the root walks 0.5 cm a source frame: 1.2 cm a 50 Hz frame
    np.testing.assert_allclose(np.diff(frames[:, 0, 0]), 0.012, atol=1e-6)


@pytest.mark.parametrize(("count", "tests"), [(2, 1), (6, 1), (8, 2), (13, 3)])
def test_default_test_subjects_a_fifth_at_least_one(tmp_path, count, tests):
    names = [f"P{i:02d}" for i in range(count)]
    src = _subjects(tmp_path / "src", names)
    manifest = import_mocap(src, tmp_path / "out", ImportSettings("h36m"), progress=False)
    chosen = manifest["split"]["test"]
    split = manifest["split"]
    assert len(chosen) == tests and set(chosen) | set(split["train"]) | set(split["val"]) == set(names)
    data = load_dataset("h36m", tmp_path / "out")
    assert sorted({s.group for s in data.sequences("test")}) == chosen
    again = import_mocap(src, tmp_path / "again", ImportSettings("h36m"), progress=False)
    assert again["split"]["test"] == chosen


def test_validation_holds_out_a_whole_training_subject_where_three_or_more_train(tmp_path):
    src = _subjects(tmp_path / "src", ["A", "B", "C", "D"], frames=300)
    manifest = import_mocap(src, tmp_path / "out", ImportSettings("h36m", test_subjects=("D",)), progress=False)
    split = manifest["split"]
    assert len(split["val"]) == 1 and split["val"][0] in "ABC" and split["val"][0] not in split["train"]
    assert split["val_chosen"] == (
        "default: no training subject has two clips long enough for a window, so one training subject by name hash"
    )
    held = split["val"][0]
    assert [r["split"] for r in manifest["files"] if r["subject"] == held] == ["val"]
    data = load_dataset("h36m", tmp_path / "out")
    assert {s.group for s in data.sequences("val")} == {held}
    assert {s.group for s in data.sequences("train")} == set("ABC") - {held}
    assert len(data.sequences("val")[0].frames) == 300  # the whole sequence, not a tail
    assert data.validation == f"whole subjects {held}"
    # the tail split instead (as --val-subjects none says), and another subject named
    tail = load_dataset("h36m", tmp_path / "out", val_fraction=0.5, val_subjects=())
    assert {s.group for s in tail.sequences("val")} == set("ABC") and tail.fingerprint != data.fingerprint
    other = next(name for name in "ABC" if name != held)
    assert {s.group for s in load_dataset("h36m", tmp_path / "out", val_subjects=(other,)).sequences("val")} == {other}
    with pytest.raises(DataError, match="no training subject D"):
        load_dataset("h36m", tmp_path / "out", val_subjects=("D",))
    given = import_mocap(src, tmp_path / "given", ImportSettings("h36m", test_subjects=("D",), val_subjects=("A", "B")),
                         progress=False)  # fmt: skip
    assert given["split"]["val"] == ["A", "B"] and given["split"]["train"] == ["C"]
    assert "no training subject D" in _error(
        tmp_path, src, ImportSettings("h36m", test_subjects=("D",), val_subjects=("D",)), out="bad"
    )


def _clips(src, subjects, count, frames=150):
    for subject in subjects:
        for number in range(count):
            write_bvh(src / subject / f"clip{number}.bvh", SMALL_RIG, _posed(frames), 0.02)
    return src


def test_validation_holds_out_clips_of_every_training_subject_by_default(tmp_path):
    # A, B, C: seven clips a window long and one shorter (never picked), round(0.15 x 7) = 1 held
    # out each; E has a single clip and keeps it; D is the test subject
    src = _clips(_clips(tmp_path / "src", "ABC", 7), "DE", 1)
    for subject in "ABC":
        write_bvh(src / subject / "short.bvh", SMALL_RIG, _posed(100), 0.02)
    manifest = import_mocap(src, tmp_path / "out", ImportSettings("h36m", test_subjects=("D",)), progress=False)
    split = manifest["split"]
    assert split["val"] == [] and split["train"] == ["A", "B", "C", "E"]
    assert [clip.split("/")[0] for clip in split["val_clips"]] == ["A", "B", "C"]
    assert not any(clip.endswith("/short") for clip in split["val_clips"])
    assert split["val_chosen"] == "default: 0.15 of every training subject's clips by name hash"
    held = set(split["val_clips"])
    assert {f"{r['subject']}/{r['sequence']}" for r in manifest["files"] if r["split"] == "val"} == held
    data = load_dataset("h36m", tmp_path / "out")
    assert {s.name for s in data.sequences("val")} == held and len(data.sequences("val")[0].frames) == 150
    assert {s.name for s in data.sequences("train")} == {f"{s}/clip{n}" for s in "ABC" for n in range(7)} - held | {
        "E/clip0"}  # the short clips are shorter than a window (125 frames): left out of every split
    assert data.validation == "3 clips of 3 training subjects held out whole"
    # subjects named at load time replace the import's clips, and so does the tail split
    whole = load_dataset("h36m", tmp_path / "out", val_subjects=("A",))
    assert {s.group for s in whole.sequences("val")} == {"A"} and whole.validation == "whole subjects A"
    tail = load_dataset("h36m", tmp_path / "out", val_subjects=())
    assert tail.validation.startswith("the last 0.1")
    assert len({data.fingerprint, whole.fingerprint, tail.fingerprint}) == 3
    # another share: round(0.3 x 7) = 2 of each subject's seven clips a window long
    more = import_mocap(src, tmp_path / "more", ImportSettings("h36m", test_subjects=("D",), val_clips=0.3),
                        progress=False)  # fmt: skip
    assert len(more["split"]["val_clips"]) == 6 and more["split"]["val_chosen"].startswith("given: 0.3 of every")
    assert load_dataset("h36m", tmp_path / "more").fingerprint != data.fingerprint
    for settings, message in ((ImportSettings("h36m", val_clips=1.0), "--val-clips: a share of each subject's"),
                              (ImportSettings("h36m", val_clips=0.2, val_subjects=("A",)), "give one")):  # fmt: skip
        assert message in _error(tmp_path, src, settings, out=f"bad-{len(message)}")
    # a share asked for where no subject has two clips a window long is refused, not passed over
    single = _clips(tmp_path / "single", "ABCD", 1)
    assert "--val-clips: no training subject has two clips long enough for a window (125 frames)" in _error(
        tmp_path, single, ImportSettings("h36m", test_subjects=("D",), val_clips=0.3), out="bad-single")


def test_clips_of_the_amass_layout_hold_out_every_window_of_their_recording(tmp_path):
    src = _clips(_clips(tmp_path / "src", "ABC", 7, frames=300), "D", 1, frames=300)
    manifest = import_mocap(src, tmp_path / "out", ImportSettings("amass", test_subjects=("D",)), progress=False)
    held = set(manifest["split"]["val_clips"])
    data = load_dataset("amass", tmp_path / "out")
    assert {s.recording for s in data.sequences("val")} == held and len(data.sequences("val")) > len(held)
    assert not held & {s.recording for s in data.sequences("train")}


def _six_channel_rig(scale: float):
    """SMALL_RIG with position channels on every joint holding `scale` times its OFFSET."""
    six = tuple((name, parent, offset, ROOT_CHANNELS, end) for name, parent, offset, _, end in SMALL_RIG)
    motion = np.zeros((150, 6 * len(six)))
    for index, (_, parent, offset, _, _) in enumerate(six):
        motion[:, 6 * index : 6 * index + 3] = np.asarray(offset) * (1.0 if parent is None else scale)
    motion[:, 1] = 90.0  # the root 90 cm up
    return six, motion


def test_a_rig_with_position_channels_on_every_joint_keeps_its_bones(tmp_path):
    six, motion = _six_channel_rig(1.0)
    src = _subjects(tmp_path / "src", ["A", "B"], rig=six, motion=motion)
    manifest = import_mocap(src, tmp_path / "out", ImportSettings("h36m"), progress=False)
    body = manifest["files"][0]["body_m"]
    assert body["leg"] == pytest.approx(0.85) and body["torso"] == pytest.approx(0.45)  # 10 + 15 + 20 cm
    assert body["height"] == pytest.approx(0.85 + 0.45 + 0.10 + 0.15)


def test_a_doubled_skeleton_or_a_giant_is_refused_in_one_line(tmp_path):
    six, doubled = _six_channel_rig(2.0)  # the animation says every bone is twice its rest length
    src = _subjects(tmp_path / "src", ["A", "B"], rig=six, motion=doubled)
    message = _error(tmp_path, src)
    assert "A/walk.bvh: bone Hips -> UpperLeg_L is 0.200 m in the animation against 0.100 m in the rest pose" in message
    assert "--allow-stretch" in message and not (tmp_path / "out").exists()
    stretched = import_mocap(src, tmp_path / "stretched", ImportSettings("h36m", allow_stretch=True), progress=False)
    assert stretched["conventions"]["skeleton_checks"] == "skipped (--allow-stretch)"
    plain = _subjects(tmp_path / "plain", ["A", "B"])
    assert "the person is 155.00 m tall (m; standing, along the body), outside 1.0-2.3 m" in _error(
        tmp_path, plain, ImportSettings("h36m", units="m")
    )


def test_files_directly_in_src_are_one_subject_named_after_it(tmp_path):
    src = tmp_path / "lab"
    write_bvh(src / "one.bvh", SMALL_RIG, _posed(150), 0.02)
    write_bvh(src / "P2" / "two.bvh", SMALL_RIG, _posed(150), 0.02)
    manifest = import_mocap(src, tmp_path / "out", ImportSettings("h36m", test_subjects=("P2",)), progress=False)
    assert [(r["subject"], r["sequence"]) for r in manifest["files"]] == [("P2", "two"), ("lab", "one")]


def _error(tmp_path, src, settings=None, out="out") -> str:
    with pytest.raises(DataError) as caught:
        import_mocap(src, tmp_path / out, settings or ImportSettings("h36m"), progress=False)
    assert "\n" not in str(caught.value)
    return str(caught.value)


def test_bad_imports_say_why_and_leave_nothing_behind(tmp_path):
    src = _subjects(tmp_path / "src", ["A", "B"])
    assert "only one subject" in _error(tmp_path, _subjects(tmp_path / "single", ["A"]))
    assert "no subject C" in _error(tmp_path, src, ImportSettings("h36m", test_subjects=("C",)))
    assert "every subject" in _error(tmp_path, src, ImportSettings("h36m", test_subjects=("A", "B")))
    assert "--units 'furlong'" in _error(tmp_path, src, ImportSettings("h36m", units="furlong"))
    (tmp_path / "empty").mkdir()
    assert "no .bvh files" in _error(tmp_path, tmp_path / "empty")
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "mine.txt").write_text("keep")
    assert "not an empty folder" in _error(tmp_path, src, out="taken")
    assert (tmp_path / "taken" / "mine.txt").read_text() == "keep"
    broken = _subjects(tmp_path / "broken", ["A", "B", "C"])
    (broken / "C" / "walk.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    assert "C/walk.bvh" in _error(tmp_path, broken)
    short = _subjects(tmp_path / "short", ["A", "B"], frames=100)  # no window anywhere: refused before writing
    assert "no train sequence is as long as a window" in _error(tmp_path, short)
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out*"))


def test_amass_windows_root_trajectory_and_whole_recordings_for_validation(tmp_path):
    src = tmp_path / "src"
    for subject, clips in {"A": 2, "B": 1, "C": 1}.items():
        for k in range(clips):
            write_bvh(src / subject / f"clip{k}.bvh", SMALL_RIG, _posed(200), 1 / 60)
    tails = ImportSettings("amass", test_subjects=("C",), val_subjects=())  # the tail split, not A's clips
    manifest = import_mocap(src, tmp_path / "out", tails, progress=False)
    train = read_npz(tmp_path / "out" / "data_3d_amass.npz", "arr_0")
    assert train.shape == (6, 150, 22, 3)  # 3 clips of 200 frames: windows at 0 and 30
    assert manifest["windows"]["train"][:3] == [["A/clip0", 0], ["A/clip0", 30], ["A/clip1", 0]]
    np.testing.assert_allclose(train[0, 0, 0], [0.0, 0.0, 0.90], atol=1e-6)  # the root trajectory, metres
    np.testing.assert_allclose(train[1, 0, 0, 0], 0.15, atol=1e-6)  # 30 frames of 0.5 cm on
    np.testing.assert_allclose(train[0, 0, 1], [0.10, 0.0, 0.0], atol=1e-6)  # l_hip relative to the root
    np.testing.assert_allclose(train[0, 1, 1], [0.0, 0.10, 0.0], atol=1e-6)  # and once the body has turned
    data = load_dataset("amass", tmp_path / "out", val_fraction=0.34)  # round(3 * 0.34) = 1 recording of 3
    assert {s.source for s in data.sequences("val")} == {"B/clip0"}
    assert "B/clip0" not in {s.source for s in data.sequences("train")}
    assert sorted({s.group for s in data.sequences("train")}) == ["A"]
    assert len(data.windows("test")) == 2


def test_the_real_cmu_clips(tmp_path, cmu_clips):
    src = tmp_path / "src"
    for clip, subject in (("01_01", "01"), ("12_01", "12")):
        (src / subject).mkdir(parents=True)
        (src / subject / f"{clip}.bvh").write_bytes((cmu_clips / f"{clip}.bvh").read_bytes())
    settings = ImportSettings("h36m", test_subjects=("12",), val_fraction=0.2)  # recorded for every load
    manifest = import_mocap(src, tmp_path / "out", settings, progress=False)
    assert [(r["rig"], r["up"], r["frames_out"]) for r in manifest["files"]] == [
        ("cmu", "auto: y", 1147), ("cmu", "auto: y", 218),
    ]  # fmt: skip
    scale = manifest["files"][0]["metres_per_unit"]
    assert 0.05 < scale < 0.065  # the conversion's unit is about 5.6 cm
    walk = _positions(tmp_path / "out", "12", "12_01")
    assert (walk[:, HEAD_TOP, 2] > walk[:, 0, 2] + 0.3).all() and (walk[:, 0, 2] > 0.7).all()
    speed = np.linalg.norm(np.diff(walk[:, 0, :2], axis=0), axis=1).mean() * 50
    assert 0.6 < speed < 1.6  # a steady walk, m/s
    data = load_dataset("h36m", tmp_path / "out")  # the import's 20 %
    assert [len(data.windows(split)) for split in ("train", "val", "test")] == [32, 5, 4]

import numpy as np
import pytest

from swiftdiff.data.bvh import forward_kinematics, read_bvh, rest_pose
from swiftdiff.errors import DataError
from tests.data.small_rig import SMALL_RIG, column, standing, write_bvh

ARM = (
    ("Root", None, (0, 0, 0), ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"), None),
    ("Upper", "Root", (1, 0, 0), ("Xrotation", "Yrotation", "Zrotation"), None),
    ("Lower", "Upper", (1, 0, 0), ("Yrotation", "Xrotation"), None),
    ("Slider", "Lower", (1, 0, 0), ("Xposition", "Yposition"), (0, 0, 1)),
)


def _positions(tmp_path, rig, motion, frame_time=0.02):
    clip = read_bvh(write_bvh(tmp_path / "clip.bvh", rig, np.atleast_2d(motion), frame_time))
    return forward_kinematics(clip.joints, *clip.local_transforms())


def test_forward_kinematics_by_hand_with_channel_orders_position_channels_and_end_sites(tmp_path):
    # Upper: X 90 then Y 90, intrinsic Rx(90) Ry(90). Lower: Y 90 then X 90 (the other order).
    # Slider: its position channels (0.5, 2) replace x and y of its offset (1, 0, 0); z stays 0.
    motion = [[3, 0, 0, 0, 0, 0, 90, 90, 0, 90, 90, 0.5, 2]]
    positions, ends = _positions(tmp_path, ARM, motion)
    upper_rotation = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]])  # Rx(90) @ Ry(90), worked out by hand
    lower_rotation = np.array([[0, 1, 0], [0, 0, -1], [-1, 0, 0]])  # Ry(90) @ Rx(90)
    expected_upper = np.array([4, 0, 0])
    expected_lower = expected_upper + upper_rotation @ [1, 0, 0]  # (4, 1, 0)
    both = upper_rotation @ lower_rotation
    expected_slider = expected_lower + both @ [0.5, 2, 0]
    np.testing.assert_allclose(positions[0, 1], expected_upper, atol=1e-9)
    np.testing.assert_allclose(positions[0, 2], [4, 1, 0], atol=1e-9)
    np.testing.assert_allclose(positions[0, 2], expected_lower, atol=1e-9)
    np.testing.assert_allclose(positions[0, 3], expected_slider, atol=1e-9)
    np.testing.assert_allclose(ends[0, 3], expected_slider + both @ [0, 0, 1], atol=1e-9)
    assert np.isnan(ends[0, :3]).all()


def test_small_rig_pose_by_hand(tmp_path):
    motion = standing(SMALL_RIG, 2)
    motion[1, column(SMALL_RIG, "Hips", "Yrotation")] = 90
    motion[1, column(SMALL_RIG, "LowerArm_L", "Zrotation")] = 90
    clip = read_bvh(write_bvh(tmp_path / "rig.bvh", SMALL_RIG, motion, 0.02))
    positions, ends = forward_kinematics(clip.joints, *clip.local_transforms())
    at = {joint.name: positions[:, i] for i, joint in enumerate(clip.joints)}
    np.testing.assert_allclose(at["LowerArm_L"][0], [40, 130, 0], atol=1e-9)  # 5 + 10 + 25 out, 10 + 15 + 15 up
    np.testing.assert_allclose(at["Hand_L"][0], [65, 130, 0], atol=1e-9)
    # frame 1: the root 0.5 further along X and turned 90 degrees about Y (x -> -z), the elbow bent up
    np.testing.assert_allclose(at["UpperLeg_L"][1], [0.5, 90, -10], atol=1e-9)
    np.testing.assert_allclose(at["LowerArm_L"][1], [0.5, 130, -40], atol=1e-9)
    np.testing.assert_allclose(at["Hand_L"][1], [0.5, 155, -40], atol=1e-9)
    np.testing.assert_allclose(ends[1, clip.index("Head")], [0.5, 160, 0], atol=1e-9)
    rest, _ = rest_pose(clip.joints)
    np.testing.assert_allclose(rest[clip.index("Foot_L")], [10, -85, 0])


SIX_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")


def _with_position_channels_everywhere(rig):
    return tuple((name, parent, offset, SIX_CHANNELS, end) for name, parent, offset, _, end in rig)


def _spread(rotations_only_rig, motion, six_rig):
    """The same motion in the six-channel rig: each joint's position channels hold its OFFSET."""
    out, source = [], 0
    for (_, _, offset, channels, _), _six in zip(rotations_only_rig, six_rig, strict=True):
        values = dict(zip(channels, motion[:, source : source + len(channels)].T, strict=True))
        source += len(channels)
        for axis, name in enumerate(("Xposition", "Yposition", "Zposition")):
            out.append(values.get(name, np.full(len(motion), float(offset[axis]))))
        out.extend(values.get(name, np.zeros(len(motion))) for name in SIX_CHANNELS[3:])
    return np.stack(out, axis=1)


def test_position_channels_on_every_joint_equal_to_the_offsets_read_as_rotations_only(tmp_path):
    motion = standing(SMALL_RIG, 3)
    motion[1:, column(SMALL_RIG, "Hips", "Yrotation")] = 90
    motion[2, column(SMALL_RIG, "LowerArm_L", "Zrotation")] = 45
    motion[2, column(SMALL_RIG, "UpperLeg_R", "Xrotation")] = -30
    six = _with_position_channels_everywhere(SMALL_RIG)
    plain, _ = _positions(tmp_path / "plain", SMALL_RIG, motion)
    everywhere, _ = _positions(tmp_path / "six", six, _spread(SMALL_RIG, motion, six))
    np.testing.assert_allclose(everywhere, plain, atol=1e-9)
    # the bones keep their rest lengths (a reader adding the channels to the OFFSETs doubles them)
    clip = read_bvh(tmp_path / "six" / "clip.bvh")
    knee, ankle = clip.index("LowerLeg_L"), clip.index("Foot_L")
    np.testing.assert_allclose(np.linalg.norm(everywhere[:, ankle] - everywhere[:, knee], axis=1), 40, atol=1e-9)


def test_a_child_whose_position_channels_move_stretches_its_bone(tmp_path):
    rig = (
        ("Root", None, (5, 5, 5), SIX_CHANNELS, None),
        ("Arm", "Root", (2, 0, 0), SIX_CHANNELS, (1, 0, 0)),
    )
    # frame 0: the root at (0, 1, 0), the arm at its rest translation (2, 0, 0);
    # frame 1: the root turned 90 degrees about Z (x -> y), the arm's channels say (3, 0, 1)
    motion = np.array([[0, 1, 0, 0, 0, 0, 2, 0, 0, 0, 0, 0], [0, 1, 0, 90, 0, 0, 3, 0, 1, 0, 0, 0]], dtype=float)
    positions, ends = _positions(tmp_path, rig, motion)
    np.testing.assert_allclose(positions[:, 0], [[0, 1, 0], [0, 1, 0]], atol=1e-9)  # the OFFSET (5, 5, 5) replaced
    np.testing.assert_allclose(positions[0, 1], [2, 1, 0], atol=1e-9)
    np.testing.assert_allclose(positions[1, 1], [0, 4, 1], atol=1e-9)  # (0, 1, 0) + Rz(90) (3, 0, 1)
    np.testing.assert_allclose(ends[1, 1], [0, 5, 1], atol=1e-9)


def test_resampling_slerps_rotations_the_short_way(tmp_path):
    rig = (("Root", None, (0, 0, 0), ("Xposition", "Yposition", "Zposition", "Yrotation"), None),
           ("Tip", "Root", (1, 0, 0), ("Yrotation",), None))  # fmt: skip
    motion = np.array([[0, 0, 0, 170, 0], [2, 0, 0, -170, 0]])  # 20 degrees apart across 180
    clip = read_bvh(write_bvh(tmp_path / "turn.bvh", rig, motion, 0.1))
    rotations, translations = clip.resampled(20.0)
    positions, _ = forward_kinematics(clip.joints, rotations, translations)
    assert len(positions) == 3  # 0, 0.05, 0.1 s
    # halfway: the root at x = 1 and turned 180 degrees, so the tip is back at the origin
    # (interpolating the angles would pass through 0 degrees and put it at x = 2)
    np.testing.assert_allclose(positions[1, 0], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(positions[1, 1], [0, 0, 0], atol=1e-9)
    angle = np.radians(-170)
    np.testing.assert_allclose(positions[2, 1] - positions[2, 0], [np.cos(angle), 0, -np.sin(angle)], atol=1e-9)


def test_the_real_cmu_clips_parse(cmu_clips):
    play, walk = read_bvh(cmu_clips / "01_01.bvh"), read_bvh(cmu_clips / "12_01.bvh")
    assert walk.frames == 524 and len(walk.joints) == 31 and abs(walk.rate - 120) < 1e-2
    assert walk.joints[0].name == "Hips" and walk.joints[0].channels[:3] == ("xposition", "yposition", "zposition")
    assert play.frames == 2752 and len(play.joints) == 31 and play.motion.shape[1] == 96
    head = play.joints[play.index("Head")]
    np.testing.assert_allclose(head.end_site, [0.03720, 1.77044, -0.06241])


def _error(path) -> str:
    with pytest.raises(DataError) as caught:
        read_bvh(path)
    assert "\n" not in str(caught.value)
    return str(caught.value)


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda text: text.replace("HIERARCHY", "HIERARCH"), "not a BVH file"),
        (
            lambda text: text.replace("OFFSET 10.000000 0.000000 0.000000", "OFFSET 10 0"),
            "line 8: OFFSET needs 3 numbers",
        ),
        (
            lambda text: text.replace(
                "CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Wrotation Yrotation", 1
            ),
            "line 9: CHANNELS",
        ),
        (lambda text: text.replace("Frames: 3", "Frames: 5"), "says 5 frames but the file holds 3"),
        (lambda text: text.rstrip("\n") + " 1.0\n", "61 values where the hierarchy's channels need 60"),
        (lambda text: text.rstrip("\n")[:-1] + "x\n", "is not a number"),
        (lambda text: text.split("MOTION")[0], "no MOTION section"),
        (lambda text: text.replace("Frame Time: 0.02", "Frame Time: 0"), "nothing to import"),
        (lambda text: text.replace("JOINT LowerLeg_L", "JOINT UpperLeg_L"), "joint names repeat: UpperLeg_L"),
    ],
)
def test_malformed_files_are_one_line_naming_the_file(tmp_path, change, fragment):
    path = write_bvh(tmp_path / "rig.bvh", SMALL_RIG, standing(SMALL_RIG, 3), 0.02)
    path.write_text(change(path.read_text()))
    message = _error(path)
    assert fragment in message and str(path) in message


def test_nan_frames_are_refused(tmp_path):
    motion = standing(SMALL_RIG, 3)
    path = write_bvh(tmp_path / "rig.bvh", SMALL_RIG, motion, 0.02)
    lines = path.read_text().splitlines()
    lines[-2] = "nan" + lines[-2][len("0.000000") :]
    path.write_text("\n".join(lines))
    assert "frame 1 holds NaN" in _error(path)

import numpy as np
import pytest

from swiftdiff.data.bvh import forward_kinematics, read_bvh
from swiftdiff.data.rigs import BUILTIN_RIG_FOLDER, LAYOUT_ROLES, canonical, load_rig, place_rig
from swiftdiff.errors import DataError
from tests.data.small_rig import SMALL_RIG, renamed, standing, write_bvh

MIXAMO_NAMES = {
    "UpperLeg_L": "LeftUpLeg", "LowerLeg_L": "LeftLeg", "Foot_L": "LeftFoot",
    "UpperLeg_R": "RightUpLeg", "LowerLeg_R": "RightLeg", "Foot_R": "RightFoot",
    "Spine": "Spine1", "Chest": "Spine2", "Shoulder_L": "LeftShoulder", "UpperArm_L": "LeftArm",
    "LowerArm_L": "LeftForeArm", "Hand_L": "LeftHand", "Shoulder_R": "RightShoulder", "UpperArm_R": "RightArm",
    "LowerArm_R": "RightForeArm", "Hand_R": "RightHand",
}  # fmt: skip


def _clip(tmp_path, rig, name="rig.bvh"):
    return read_bvh(write_bvh(tmp_path / name, rig, standing(rig, 2), 0.02))


@pytest.mark.parametrize(
    "spelling", ["UpperArm_L", "LeftUpperArm", "upperarm_l", "L_UpperArm", "mixamorig:UpperArm.L", "upperArm-left"]
)
def test_one_joint_whatever_the_spelling_of_its_side(spelling):
    assert canonical(spelling) == "l:upperarm"


def test_sides_and_lookalikes_stay_apart():
    assert canonical("LowerBack") == ":lowerback"  # 'Lower' is not 'L'
    assert canonical("LHipJoint") == "l:hipjoint"
    assert canonical("RightHand") == "r:hand" != canonical("LeftHand")
    assert canonical("Spine1") == ":spine1" != canonical("Spine2")


def test_the_cmu_rig_is_recognised_and_the_shoulder_is_the_upper_arm(cmu_clips):
    placed = place_rig(read_bvh(cmu_clips / "12_01.bvh"), "h36m")
    clip = read_bvh(cmu_clips / "12_01.bvh")
    names = placed.describe(clip, ("shoulder_l", "hip_r", "head_top", "neck"))
    assert placed.rig.name == "cmu"
    assert names == {"shoulder_l": "LeftArm", "hip_r": "RightUpLeg", "head_top": "Head end site", "neck": "Neck1"}


def test_the_generic_rig_with_other_side_spellings(tmp_path):
    # the left side as LeftUpperArm, the right as upperarm.r
    spelled = {
        name: f"Left{name[:-2]}" if name.endswith("_L") else name.lower().replace("_r", ".r") for name, *_ in SMALL_RIG
    }
    clip = _clip(tmp_path, renamed(SMALL_RIG, spelled))
    placed = place_rig(clip, "h36m")
    assert placed.rig.name == "generic"
    assert placed.describe(clip, ("elbow_l", "ankle_r", "pelvis")) == {
        "elbow_l": "LeftLowerArm",
        "ankle_r": "foot.r",
        "pelvis": "hips",
    }


def test_the_mixamo_rig_with_its_prefix(tmp_path):
    names = {name: f"mixamorig:{MIXAMO_NAMES.get(name, name)}" for name, *_ in SMALL_RIG}
    clip = _clip(tmp_path, renamed(SMALL_RIG, names))
    placed = place_rig(clip, "amass")
    assert placed.rig.name == "mixamo"
    described = placed.describe(clip, ("shoulder_r", "chest", "head_top", "toe_l"))
    # mixamo's Spine2 is its chest; this rig has no HeadTop_End, so the Head's end site stands in;
    # the toe is the foot's end site
    assert described == {"shoulder_r": "mixamorig:RightArm", "chest": "mixamorig:Spine2",
                         "head_top": "mixamorig:Head end site", "toe_l": "mixamorig:LeftFoot end site"}  # fmt: skip


def test_an_unknown_rig_is_one_line_naming_what_it_could_not_place(tmp_path):
    names = {"LowerArm_L": "Bone12", "Hand_L": "Bone13", "UpperLeg_R": "Bone4"}
    with pytest.raises(DataError) as caught:
        place_rig(_clip(tmp_path, renamed(SMALL_RIG, names)), "h36m")
    message = str(caught.value)
    assert "\n" not in message and "--rig" in message and "closest, generic" in message
    assert "elbow_l (LowerArm_L)" in message and "wrist_l (Hand_L)" in message and "hip_r (UpperLeg_R)" in message


def test_a_rig_file_maps_any_names(tmp_path):
    names = {name: f"b{i}" for i, (name, *_) in enumerate(SMALL_RIG)}
    clip = _clip(tmp_path, renamed(SMALL_RIG, names))
    generic = load_rig(BUILTIN_RIG_FOLDER / "generic.yaml")
    lines = ["name: lab", "joints:"] + [
        f"  {role}: {names[source.joint]}" for role, source in generic.joints.items() if source.joint in names
    ]
    (tmp_path / "lab.yaml").write_text("\n".join(lines) + "\n  head_top: {end_site: b10}\n")
    placed = place_rig(clip, "h36m", load_rig(tmp_path / "lab.yaml"))
    assert placed.rig.name == "lab" and placed.describe(clip, ("head_top",)) == {"head_top": "b10 end site"}
    reference = _clip(tmp_path, SMALL_RIG, "reference.bvh")
    np.testing.assert_allclose(
        _landmarks(placed, clip, "h36m"), _landmarks(place_rig(reference, "h36m"), reference, "h36m")
    )


def _landmarks(placed, clip, layout):
    return placed.positions(*forward_kinematics(clip.joints, *clip.local_transforms()), LAYOUT_ROLES[layout])


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("joints: [Hips]", "a mapping with 'joints"),
        ("joints: {pelvis: Hips, elbow: Arm}", "unknown roles elbow"),
        ("joints: {pelvis: {bone: Hips}}", "pelvis: expected a joint name or {end_site"),
        ("joints: {pelvis: [", "not valid YAML"),
    ],
)
def test_bad_rig_files(tmp_path, text, fragment):
    (tmp_path / "rig.yaml").write_text(text)
    with pytest.raises(DataError) as caught:
        load_rig(tmp_path / "rig.yaml")
    assert fragment in str(caught.value) and "\n" not in str(caught.value)


def test_derived_roles_where_a_rig_has_none(tmp_path):
    without_chest = tuple(
        (name, "Spine" if parent == "Chest" else parent, offset, channels, end)
        for name, parent, offset, channels, end in SMALL_RIG
        if name != "Chest"
    )
    clip = _clip(tmp_path, without_chest)
    at = dict(zip(LAYOUT_ROLES["amass"], _landmarks(place_rig(clip, "amass"), clip, "amass")[0], strict=True))
    # pelvis at (0, 90, 0); the neck, now on the spine, at (0, 120, 0): the chest two thirds of the way
    np.testing.assert_allclose(at["chest"], [0, 110, 0])
    np.testing.assert_allclose(at["upper_chest"], [0, 115, 0])


def test_a_zero_length_end_site_is_no_head_top(tmp_path):
    # the head's End Site at OFFSET 0 0 0, as in rigs that end every chain so: it sits on the head
    # joint, so the head top is derived along neck -> head, 0.125 of the leg (85 cm) beyond the head
    flat_head = tuple(
        (name, parent, offset, channels, (0, 0, 0) if name == "Head" else end)
        for name, parent, offset, channels, end in SMALL_RIG
    )
    clip = _clip(tmp_path, flat_head)
    placed = place_rig(clip, "h36m")
    assert placed.describe(clip, ("head_top",)) == {"head_top": "derived"}
    at = dict(zip(LAYOUT_ROLES["h36m"], _landmarks(placed, clip, "h36m")[0], strict=True))
    np.testing.assert_allclose(at["head"], [0, 145, 0])  # the root 90 up, then 10 + 15 + 20 + 10
    np.testing.assert_allclose(at["head_top"], [0, 145 + 0.125 * 85, 0], atol=1e-9)

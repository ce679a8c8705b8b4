"""The automatic joint map: rigs of other naming conventions, refusals, batches, every known rig."""

import collections
import json

import numpy as np
import pytest
from test_mocap_rigs import MIXAMO_NAMES, TARGET_JOINTS, humanoid_bvh, map_file

from ego_msgs_py.fisheye import FisheyeCamera
from ego_msgs_py.skeleton import JOINT_INDEX
from egomocap.cli import main
from egomocap.cli.dataset import print_map
from egomocap.mocap.automap import name_role
from egomocap.mocap.clip import MocapError
from egomocap.mocap.load import find_mocap_files, load_clip, read_motion
from egomocap.mocap.rigs import detect_rig
from egomocap.synth.dataset import build_dataset, egocentric_clip

from data_files import CALIBRATIONS, FULL_DATA, needs_full_data

# The test humanoid's joints under the names of public rig conventions (written by these tests).
XSENS_NAMES = {  # Xsens MVN BVH export: "Shoulder" is the upper arm there, "Collar" the clavicle
    "pelvis": "Hips", "spine": "Chest", "chest": "Chest2", "neckbase": "Neck", "skull": "Head",
    "lclav": "LeftCollar", "lupper": "LeftShoulder", "llower": "LeftElbow", "lhand": "LeftWrist",
    "rclav": "RightCollar", "rupper": "RightShoulder", "rlower": "RightElbow", "rhand": "RightWrist",
    "lthigh": "LeftHip", "lshin": "LeftKnee", "lankle": "LeftAnkle", "ltoe": "LeftToe",
    "rthigh": "RightHip", "rshin": "RightKnee", "rankle": "RightAnkle", "rtoe": "RightToe",
}
ROKOKO_NAMES = {**MIXAMO_NAMES, "lthigh": "LeftThigh", "rthigh": "RightThigh", "lshin": "LeftShin",
                "rshin": "RightShin", "ltoe": "LeftToe", "rtoe": "RightToe"}
BLENDER_NAMES = {  # Rigify-style suffixes; "shoulder.L" is the clavicle
    "pelvis": "torso", "spine": "spine", "chest": "chest", "neckbase": "neck", "skull": "head",
    "lclav": "shoulder.L", "lupper": "upper_arm.L", "llower": "forearm.L", "lhand": "hand.L",
    "rclav": "shoulder.R", "rupper": "upper_arm.R", "rlower": "forearm.R", "rhand": "hand.R",
    "lthigh": "thigh.L", "lshin": "shin.L", "lankle": "foot.L", "ltoe": "toe.L",
    "rthigh": "thigh.R", "rshin": "shin.R", "rankle": "foot.R", "rtoe": "toe.R",
}
BIPED_NAMES = {  # 3ds Max Biped as its BVH export writes the names (no spaces)
    "pelvis": "Bip01_Pelvis", "spine": "Bip01_Spine", "chest": "Bip01_Spine1", "neckbase": "Bip01_Neck",
    "skull": "Bip01_Head", "lclav": "Bip01_L_Clavicle", "lupper": "Bip01_L_UpperArm", "llower": "Bip01_L_Forearm",
    "lhand": "Bip01_L_Hand", "rclav": "Bip01_R_Clavicle", "rupper": "Bip01_R_UpperArm",
    "rlower": "Bip01_R_Forearm", "rhand": "Bip01_R_Hand", "lthigh": "Bip01_L_Thigh", "lshin": "Bip01_L_Calf",
    "lankle": "Bip01_L_Foot", "ltoe": "Bip01_L_Toe0", "rthigh": "Bip01_R_Thigh", "rshin": "Bip01_R_Calf",
    "rankle": "Bip01_R_Foot", "rtoe": "Bip01_R_Toe0",
}
TURNING = tuple((yaw, pitch) for yaw, pitch in zip(np.linspace(0, 90, 12), np.linspace(-20, 30, 12)))


def _renamed_map(tmp_path, names):
    """A hand-written map file of the humanoid under ``names``."""
    return map_file(tmp_path, joints={target: names[joint] for target, joint in TARGET_JOINTS.items()})


@pytest.mark.parametrize("name, expected", [
    ("mixamorig:LeftUpLeg", ("L", "hip")), ("LeftShoulder", ("L", "shoulder")), ("RightForeArm", ("R", "elbow")),
    ("CC_Base_R_Upperarm", ("R", "shoulder")), ("CC_Base_L_UpperarmTwist01", ("L", None)),
    ("CC_Base_L_ToeBaseShareBone", ("L", None)), ("CC_Base_NeckTwist01", (None, "neck")),
    ("lfemur", ("L", "hip")), ("lhipjoint", (None, None)), ("rtoes", ("R", "toe")), ("rShldr", ("R", "shoulder")),
    ("rButtock", ("R", None)), ("thigh.L", ("L", "hip")), ("foot_r", ("R", "ankle")), ("ball_l", ("L", "toe")),
    ("Bip01 R Calf", ("R", "knee")), ("right_lower_arm", ("R", "elbow")), ("LeftHandThumb1", ("L", None)),
    ("HeadTop_End", (None, None)), ("Head", (None, "head")), ("lowerneck", (None, "neck")), ("root", (None, None)),
])
def test_joint_names_give_side_and_role(name, expected):
    assert name_role(name)[:2] == expected


@pytest.mark.parametrize("names", [XSENS_NAMES, ROKOKO_NAMES, BLENDER_NAMES, BIPED_NAMES,
                                   {k: f"mixamorig:{v}" for k, v in MIXAMO_NAMES.items()}],
                         ids=["xsens", "rokoko", "blender", "biped", "mixamo"])
def test_a_rig_of_another_convention_maps_as_its_hand_written_map(tmp_path, names):
    path = humanoid_bvh(tmp_path / "rig.bvh", names=names, frames=TURNING)
    automatic = load_clip(path, rig="automatic")
    by_hand = load_clip(path, map_file=_renamed_map(tmp_path, names))
    assert automatic.rig == "automatic"
    np.testing.assert_array_equal(automatic.joints, by_hand.joints)
    np.testing.assert_array_equal(automatic.head_position, by_hand.head_position)
    np.testing.assert_array_equal(automatic.head_rotation, by_hand.head_rotation)


def test_a_rig_no_builtin_map_fits_is_mapped_automatically_and_printed(tmp_path, capsys):
    path = humanoid_bvh(tmp_path / "xsens.bvh", names=XSENS_NAMES, frames=TURNING)
    with pytest.raises(MocapError, match="unknown rig"):
        detect_rig(read_motion(path).joint_names, path)
    clip = load_clip(path)
    assert clip.rig == "automatic"
    assert main(["dataset", "--print-map", str(path), "--out", str(tmp_path / "maps")]) == 0
    printed, err = capsys.readouterr()
    written = tmp_path / "maps" / "xsens_joint_map.yaml"
    assert f"wrote {written}" in err and written.read_text() == printed
    assert "  R_shoulder: RightShoulder\n" in printed and "  L_foot: LeftToe\n" in printed
    np.testing.assert_array_equal(load_clip(path, map_file=written).joints, clip.joints)


def test_sides_swapped_in_the_names_are_refused_naming_the_joints(tmp_path):
    swapped = {k: v.replace("Left", "@").replace("Right", "Left").replace("@", "Right") for k, v in XSENS_NAMES.items()}
    path = humanoid_bvh(tmp_path / "swapped.bvh", names=swapped, frames=TURNING)
    with pytest.raises(MocapError) as error:
        load_clip(path)
    message = str(error.value)
    assert "names and geometry disagree: the joint named left, L_hip (LeftHip), lies on the body's right of " \
           "R_hip (RightHip)" in message
    assert "L_shoulder (LeftShoulder)" in message and "the sides are not swapped silently" in message
    assert len(message.splitlines()) == 1


def test_a_missing_joint_is_refused_naming_it(tmp_path):
    path = humanoid_bvh(tmp_path / "no_elbow.bvh", names={**XSENS_NAMES, "llower": "LeftSegment"}, frames=TURNING)
    with pytest.raises(MocapError, match=r"automatic joint map found none: no joint found for L_elbow "
                                         r"\(forearm/lowerarm/elbow/radius/ulna\) among the rig's joints"):
        load_clip(path)


def test_a_chain_out_of_order_is_refused(tmp_path):
    path = humanoid_bvh(tmp_path / "knee_ankle.bvh", frames=TURNING,
                        names={**XSENS_NAMES, "lshin": "LeftAnkle", "lankle": "LeftKnee"})
    with pytest.raises(MocapError, match=r"L_ankle \(LeftAnkle\) does not hang below L_knee \(LeftKnee\)"):
        load_clip(path)


def test_a_batch_skips_the_unknown_rigs_only_when_asked(tmp_path, capsys):
    mocap = tmp_path / "mocap"
    mocap.mkdir()
    humanoid_bvh(mocap / "xsens_walker.bvh", names=XSENS_NAMES, frames=TURNING * 3)
    unknown = humanoid_bvh(mocap / "plain_names.bvh", frames=TURNING * 3)  # "lupper", "llower": no role words
    with pytest.raises(MocapError, match="plain_names.bvh: unknown rig"):
        build_dataset([mocap], tmp_path / "stopped", progress=lambda line: None)
    assert main(["dataset", "--mocap", str(mocap), "--out", str(tmp_path / "ego"), "--skip-unknown"]) == 0
    printed = capsys.readouterr().out
    manifest = json.loads((tmp_path / "ego" / "manifest.json").read_text())
    assert len(manifest["clips"]) == 1 and manifest["clips"][0]["clip"].endswith("mocap_xsens_walker")
    assert manifest["clips"][0]["rig"] == "automatic"
    assert [s["source"] for s in manifest["skipped"]] == [str(unknown)]
    assert "no joint found for R_shoulder" in manifest["skipped"][0]["reason"]
    assert f"skipped: {unknown}: unknown rig" in printed


@needs_full_data
@pytest.mark.slow
def test_every_known_rig_maps_as_its_builtin_map():
    """The automatic map of one file per subject folder of every set equals the built-in map's
    clip exactly (joints, head position and rotation); all 381 files: docs/dataset.md."""
    files = find_mocap_files([FULL_DATA / "mocap", FULL_DATA / "mocap_more"])
    chosen = {}
    for path in files:
        chosen.setdefault(path.parent, path)
    rigs = collections.Counter()
    for path in chosen.values():
        try:
            builtin, _ = detect_rig(read_motion(path).joint_names, path)
        except MocapError:
            continue
        rigs[builtin.rig] += 1
        automatic, expected = load_clip(path, rig="automatic"), load_clip(path)
        for key in ("joints", "head_position", "head_rotation"):
            np.testing.assert_array_equal(getattr(automatic, key), getattr(expected, key), err_msg=f"{path} {key}")
    assert set(rigs) == {"cmu_asf", "character_creator", "daz_cgspeed", "amp_humanoid"}


@needs_full_data
def test_the_unmapped_cmu_subject_converts_without_a_map(tmp_path):
    camera = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    j = JOINT_INDEX
    for path in sorted((FULL_DATA / "mocap_more" / "unmapped_rigs" / "cmu_bvh_asfnames_16").glob("*.bvh")):
        clip, local, _ = egocentric_clip(path)
        assert clip.rig == "automatic" and clip.frames > 200
        text, written = print_map(path, tmp_path)
        assert "  Neck: {joint: lowerneck, frame: thorax, offset: [0, 0.09, 0]}\n" in text  # as cmu_asf places it
        np.testing.assert_array_equal(load_clip(path, map_file=written).joints, load_clip(path).joints)
        for a, b in [("R_shoulder", "R_elbow"), ("R_elbow", "R_wrist"), ("R_hip", "R_knee"), ("R_knee", "R_ankle"),
                     ("L_shoulder", "L_elbow"), ("L_elbow", "L_wrist"), ("L_hip", "L_knee"), ("L_knee", "L_ankle")]:
            length = np.linalg.norm(clip.joints[:, j[a]] - clip.joints[:, j[b]], axis=-1)
            assert length.std() < 1e-3 and 0.2 < length.mean() < 0.5, (path, a, b)
        height = clip.joints[..., 2]
        hips = 0.5 * (height[:, j["R_hip"]] + height[:, j["L_hip"]])
        ankles = np.maximum(height[:, j["R_ankle"]], height[:, j["L_ankle"]])
        assert np.mean((height[:, j["Neck"]] > hips) & (hips > ankles)) >= 0.9
        pixels = camera.project(local)
        assert np.mean(pixels[:, j["R_shoulder"], 0] > pixels[:, j["L_shoulder"], 0]) >= 0.95

"""Mocap readers on the real data (every clip of ../mocap, samples of ../mocap_more) and on small
hand-made files."""

import functools
from pathlib import Path

import numpy as np
import pytest

from ego_msgs_py.skeleton import BONES, JOINT_INDEX, LEFT_RIGHT_BONE_PAIRS, bone_lengths
from ego_msgs_py.transforms import axis_rotation
from egomocap.mocap.asfamc import read_asf_amc
from egomocap.mocap.bvh import read_bvh
from egomocap.mocap.clip import MocapError
from egomocap.mocap.load import clip_identity, find_mocap_files, load_clip, read_motion
from egomocap.mocap.rigs import set_override

from data_files import FULL_DATA, FULL_MOCAP, full_data_files, needs_full_data

MOCAP = FULL_MOCAP
MORE = FULL_DATA / "mocap_more"
MORE_SETS = ("hdm05_cuts", "cmu_bvh_daz")
# The new sets are checked in detail on samples: reading all their 324 clips takes over half a
# minute. One jog (in a circle) and one sneak per HDM05 actor (bk's sneak is the one .AMC file),
# one clip per CMU subject of cmu_bvh_daz; `egomocap dataset` converts every clip
# (docs/dataset.md) and test_every_new_clip_is_found_and_named checks them all without reading.
HDM05_LOCOMOTION = [f"hdm05_cuts/{actor}/HDM_{actor}_{motion}_120.{suffix}" for actor, motion, suffix in [
    ("bd", "jogLeftCircle4StepsRstart_001", "amc"), ("bd", "sneak2StepsLStart_001", "amc"),
    ("bk", "jogLeftCircle4StepsRstart_003", "amc"), ("bk", "sneak2StepsLStart_006", "AMC"),
    ("dg", "jogLeftCircle4StepsRstart_008", "amc"), ("dg", "sneak2StepsLStart_007", "amc"),
    ("mm", "jogLeftCircle4StepsRstart_011", "amc"), ("mm", "sneak2StepsLStart_011", "amc"),
    ("tr", "jogLeftCircle4StepsRstart_014", "amc"), ("tr", "sneak2StepsLStart_014", "amc")]]
DAZ_SAMPLES = ["cmu_bvh_daz/08/08_01.bvh", "cmu_bvh_daz/09/09_01.bvh", "cmu_bvh_daz/10/10_04.bvh",
               "cmu_bvh_daz/12/12_01.bvh", "cmu_bvh_daz/13/13_10.bvh", "cmu_bvh_daz/14/14_07.bvh"]
FILES = full_data_files(lambda: find_mocap_files([MOCAP]) + [MORE / name for name in HDM05_LOCOMOTION + DAZ_SAMPLES])
FILE_IDS = [str(path.relative_to(FULL_DATA)) for path in FILES]
RIG_OF_SET = {"cmu_asfamc": "cmu_asf", "cmu_bvh_iclone": "character_creator",
              "cmu_bvh_acrnn": "daz_cgspeed", "cmu_amp_npy": "amp_humanoid",
              "hdm05_cuts": "cmu_asf", "cmu_bvh_daz": "daz_cgspeed"}
# Bones between two points of one rigid body keep their length in every rig. The neck-shoulder
# bones also span the clavicles (which move in Character Creator), and the shoulder-hip bones the
# bending spine: those are checked for plausible size instead.
NOT_RIGID = {(JOINT_INDEX[f"{side}_shoulder"], JOINT_INDEX["Neck"]) for side in "RL"} \
    | {(JOINT_INDEX[f"{side}_hip"], JOINT_INDEX[f"{side}_shoulder"]) for side in "RL"}
LIMB_BONES = [bone for bone in BONES if bone not in NOT_RIGID]
WALKS = ["cmu_asfamc/subjects/02/02_01.amc", "cmu_asfamc/subjects/02/02_02.amc",
         "cmu_amp_npy/amp_humanoid_walk.npy"] + [f"cmu_bvh_iclone/subjects/007/007_{n:02d}.bvh" for n in range(1, 13)]


@functools.cache
def clip_of(path):
    return load_clip(path)


def set_of(path):
    """The set folder of a file of the full data: mocap/<set>/... or mocap_more/<set>/..."""
    return path.relative_to(FULL_DATA).parts[1]


def heading_error_deg(clip):
    """Angle between where the clip goes (the sum of the hip centre's steps) and where its head
    faces on average, both horizontal."""
    steps = np.diff(clip.joints[:, [JOINT_INDEX["R_hip"], JOINT_INDEX["L_hip"]]].mean(axis=1), axis=0)
    travel = steps[:, :2].sum(axis=0)
    facing = clip.head_rotation[:, :2, 0].mean(axis=0)
    cosine = travel @ facing / np.linalg.norm(travel) / np.linalg.norm(facing)
    return np.degrees(np.arccos(np.clip(cosine, -1, 1)))


def lowest_foot(clip):
    """Per frame, the height of the lowest ankle or toe."""
    feet = [JOINT_INDEX[name] for name in ("R_ankle", "R_foot", "L_ankle", "L_foot")]
    return clip.joints[:, feet, 2].min(axis=1)


@needs_full_data
def test_finds_every_clip_of_every_set():
    found = find_mocap_files([MOCAP, *(MORE / name for name in MORE_SETS)])
    sets = [set_of(path) for path in found]
    assert {name: sets.count(name) for name in RIG_OF_SET} == {
        "cmu_asfamc": 14, "cmu_bvh_iclone": 31, "cmu_bvh_acrnn": 6, "cmu_amp_npy": 6,
        "hdm05_cuts": 288, "cmu_bvh_daz": 36}   # the data's README counts 287 HDM05 clips: not the .AMC
    names = {path.name for path in found}
    assert "amp_humanoid_tpose.npy" not in names and "standard.bvh" not in names
    assert found == sorted(found)
    assert find_mocap_files([MOCAP / "cmu_asfamc" / "subjects" / "02" / "02_01.amc", MOCAP / "cmu_amp_npy"]) == \
        [MOCAP / "cmu_amp_npy" / f"amp_humanoid_{n}.npy"
         for n in ("backflip", "cartwheel", "dance", "hop", "run", "walk")] \
        + [MOCAP / "cmu_asfamc" / "subjects" / "02" / "02_01.amc"]


@needs_full_data
@pytest.mark.parametrize("path", FILES, ids=FILE_IDS)
def test_every_clip_converts_with_detected_rig(path):
    clip = clip_of(path)
    dataset = set_of(path)
    assert clip.rig == RIG_OF_SET[dataset] and clip.source_set == dataset
    assert clip.fps == 25.0 and clip.frames > 10
    assert clip.name.startswith(dataset + "_") and clip.name.replace("_", "").replace("-", "").isalnum()
    for array in (clip.joints, clip.head_position, clip.head_rotation):
        assert np.all(np.isfinite(array))
    rotation = clip.head_rotation
    assert np.allclose(rotation @ np.swapaxes(rotation, 1, 2), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(rotation), 1.0)


@needs_full_data
def test_names_and_subjects():
    names = {clip_of(path).name: clip_of(path).subject
             for path in [MOCAP / "cmu_asfamc/subjects/02/02_01.amc", MOCAP / "cmu_bvh_iclone/subjects/005/005_01.bvh",
                          MOCAP / "cmu_bvh_acrnn/salsa/01.bvh", MOCAP / "cmu_amp_npy/amp_humanoid_walk.npy",
                          MORE / "cmu_bvh_daz/08/08_01.bvh", MORE / HDM05_LOCOMOTION[3]]}
    assert names == {"cmu_asfamc_02_01": "02", "cmu_bvh_iclone_005_01": "005",
                     "cmu_bvh_acrnn_salsa_01": "salsa", "cmu_amp_npy_walk": "amp",
                     "cmu_bvh_daz_08_01": "08", "hdm05_cuts_bk_HDM_bk_sneak2StepsLStart_006_120": "bk"}
    assert len({clip_of(path).name for path in FILES}) == len(FILES)


@needs_full_data
def test_every_new_clip_is_found_and_named():
    """Every clip of the new sets is found (each AMC with its actor's ASF) and gets a unique name,
    its set and its performer from its place, without reading the motion."""
    files = find_mocap_files([MORE / name for name in MORE_SETS])
    identities = [clip_identity(path) for path in files]
    assert len({name for name, _, _ in identities}) == len(files) == 324
    subjects = {(set_name, subject) for _, subject, set_name in identities}
    assert subjects == {("hdm05_cuts", actor) for actor in ("bd", "bk", "dg", "mm", "tr")} | {
        ("cmu_bvh_daz", subject) for subject in ("08", "09", "10", "12", "13", "14")}


@needs_full_data
@pytest.mark.parametrize("path", FILES, ids=FILE_IDS)
def test_limb_lengths_constant_over_time(path):
    lengths = bone_lengths(clip_of(path).joints)
    for child, _ in LIMB_BONES:
        assert lengths[:, child].std() < 1e-3, f"bone to {child} varies by {lengths[:, child].std() * 1000:.2f} mm"


@needs_full_data
@pytest.mark.parametrize("path", FILES, ids=FILE_IDS)
def test_left_right_symmetric(path):
    lengths = bone_lengths(clip_of(path).joints).mean(axis=0)
    # Limbs within 5%. The neck point sits on the spine above the clavicles, so the neck-shoulder
    # pair also carries the performer's calibrated shoulder asymmetry (CMU subject 01: right
    # shoulder 1.5 cm higher, clavicles 3.45 vs 3.58 units: 7%). The torso sides (shoulder-hip)
    # differ for as long as the performer leans to one side. HDM05's skeletons (one ASF per actor)
    # are less even, as their ASF bone lengths say: bk's forearms 0.197 and 0.223 m (12%), dg's
    # neck-shoulder 0.244 and 0.274 m (11%), bd's and dg's feet 8%.
    limbs = 0.12 if set_of(path) == "hdm05_cuts" else 0.05
    tolerance = {JOINT_INDEX["R_shoulder"]: max(limbs, 0.1), JOINT_INDEX["R_hip"]: None}
    for right, left in LEFT_RIGHT_BONE_PAIRS:
        relative = tolerance.get(right, limbs)
        if relative is not None:
            assert abs(lengths[right] - lengths[left]) < relative * max(lengths[right], lengths[left])


@needs_full_data
@pytest.mark.parametrize("path", FILES, ids=FILE_IDS)
def test_plausible_scale_up_axis_and_floor(path):
    clip = clip_of(path)
    lengths = bone_lengths(clip.joints).mean(axis=0)
    for knee_or_ankle in ("R_knee", "L_knee", "R_ankle", "L_ankle"):      # thigh, shin
        assert 0.3 < lengths[JOINT_INDEX[knee_or_ankle]] < 0.55
    for elbow in ("R_elbow", "L_elbow"):                                 # upper arm
        assert 0.2 < lengths[JOINT_INDEX[elbow]] < 0.4
    for shoulder in ("R_shoulder", "L_shoulder"):   # half shoulder width (HDM05 bk, dg: up to 0.27 m)
        assert 0.08 < lengths[JOINT_INDEX[shoulder]] < 0.3
    for hip in ("R_hip", "L_hip"):                                       # torso side
        assert 0.35 < lengths[JOINT_INDEX[hip]] < 0.7
    floor = lowest_foot(clip)
    standing_height = np.percentile(clip.head_position[:, 2] - floor, 95)
    assert 1.2 < standing_height < 1.9
    ankles = clip.joints[:, [JOINT_INDEX["R_ankle"], JOINT_INDEX["L_ankle"]], 2].mean(axis=1)
    assert clip.head_position[:, 2].mean() > ankles.mean() + 0.5            # z is up
    # the floor: the lowest foot point touches z ~ 0 in both halves of the clip
    halves = np.array_split(floor, 2)
    assert all(-0.12 < np.percentile(half, 5) < 0.15 for half in halves)


@needs_full_data
@pytest.mark.parametrize("path", FILES, ids=FILE_IDS)
def test_resampled_to_25_fps_preserving_duration(path):
    captured = read_motion(path).frames - set_override(path).get("lead_in_frames", 0)
    clip = clip_of(path)
    source_duration = (captured - 1) / clip.source_fps
    assert abs((clip.frames - 1) / clip.fps - source_duration) < 1 / clip.fps
    assert clip.frames == int(np.floor(source_duration * 25 + 1e-9)) + 1


@needs_full_data
def test_frame_rates():
    assert clip_of(MOCAP / "cmu_asfamc/subjects/02/02_01.amc").source_fps == 120
    assert clip_of(MOCAP / "cmu_bvh_iclone/subjects/005/005_01.bvh").source_fps == 60
    assert clip_of(MOCAP / "cmu_bvh_acrnn/indian/13.bvh").source_fps == 120
    assert clip_of(MOCAP / "cmu_bvh_acrnn/salsa/01.bvh").source_fps == 60   # rigs/sets.yaml override
    assert clip_of(MOCAP / "cmu_amp_npy/amp_humanoid_backflip.npy").source_fps == 16
    # HDM05 cuts say so in their names (*_120.amc). Every cmu_bvh_daz header says 120 fps, as CMU's
    # index does for these trials, and at 120 the motion is human: the walks of subject 08 go at
    # 1.0-1.8 m/s, the runs of subject 09 at 3.1-3.5 m/s (median hip speed).
    assert {clip_of(MORE / name).source_fps for name in HDM05_LOCOMOTION + DAZ_SAMPLES} == {120}


@needs_full_data
def test_cgspeed_lead_in_is_dropped(tmp_path):
    """The daz clips open with a T-pose and a blend into the motion (rigs/sets.yaml): without it,
    their first frames move like the rest of the walk; the same file outside its set keeps it."""
    for name in ("08/08_01.bvh", "08/08_07.bvh"):
        clip = clip_of(MORE / "cmu_bvh_daz" / name)
        speeds = np.linalg.norm(np.diff(clip.joints, axis=0), axis=2).max(axis=1) * clip.fps
        assert speeds[:3].max() < 1.2 * np.percentile(speeds, 99), (name, speeds[:3])
        elsewhere = tmp_path / Path(name).name
        elsewhere.write_bytes((MORE / "cmu_bvh_daz" / name).read_bytes())
        kept = load_clip(elsewhere)
        kept_speeds = np.linalg.norm(np.diff(kept.joints, axis=0), axis=2).max(axis=1) * kept.fps
        assert kept_speeds[0] > 2 * np.percentile(speeds, 99), (name, kept_speeds[:3])


@needs_full_data
@pytest.mark.parametrize("walk", WALKS)
def test_head_frame_upright_and_facing_the_walk(walk):
    clip = clip_of(MOCAP / walk)
    forward, up = clip.head_rotation[:, :, 0], clip.head_rotation[:, :, 2]
    assert np.degrees(np.arccos(np.clip(up[:, 2], -1, 1))).mean() < 25
    velocity = np.diff(clip.joints[:, [JOINT_INDEX["R_hip"], JOINT_INDEX["L_hip"]]].mean(axis=1), axis=0)
    walk_direction = velocity[:, :2].sum(axis=0)
    mean_forward = forward[:, :2].mean(axis=0)
    cosine = walk_direction @ mean_forward / np.linalg.norm(walk_direction) / np.linalg.norm(mean_forward)
    assert cosine > np.cos(np.radians(30))


@needs_full_data
@pytest.mark.parametrize("name", HDM05_LOCOMOTION + DAZ_SAMPLES[:4])
def test_new_sets_upright_and_facing_where_they_go(name):
    """Sides not swapped (a mirrored skeleton would face backward: 180 degrees) and bodies upright.
    Jogging in a circle the head looks into the turn (up to 28 degrees off the path); sneaking,
    the torso leans forward by up to 30 degrees and the head by up to 29 (tr, dg)."""
    clip = clip_of(MORE / name)
    assert heading_error_deg(clip) < (40 if "jogLeftCircle" in name else 30)
    hips = clip.joints[:, [JOINT_INDEX["R_hip"], JOINT_INDEX["L_hip"]]].mean(axis=1)
    neck_over_hips = clip.joints[:, JOINT_INDEX["Neck"]] - hips
    torso_tilt = np.degrees(np.arccos(neck_over_hips[:, 2] / np.linalg.norm(neck_over_hips, axis=1)))
    head_tilt = np.degrees(np.arccos(np.clip(clip.head_rotation[:, 2, 2], -1, 1)))
    sneaking = "sneak" in name
    assert np.median(torso_tilt) < (35 if sneaking else 20)
    assert head_tilt.mean() < (35 if sneaking else 25)


@needs_full_data
def test_head_frame_left_matches_the_shoulders():
    clip = clip_of(MOCAP / "cmu_bvh_acrnn/salsa/01.bvh")
    shoulders = clip.joints[:, JOINT_INDEX["L_shoulder"]] - clip.joints[:, JOINT_INDEX["R_shoulder"]]
    assert np.mean(np.sum(shoulders * clip.head_rotation[:, :, 1], axis=1) > 0) > 0.95


# ---------------------------------------------------------------- hand-made files

CHAIN_BVH = """HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 3 Xposition Yposition Zposition
  JOINT arm
  {
    OFFSET 0 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 1 2 3
    }
  }
  JOINT slider
  {
    OFFSET 5 5 5
    CHANNELS 1 Yposition
  }
}
MOTION
Frames: 2
Frame Time: 0.5
10 20 30 90 90 90 7
0 0 0 0 0 0 -1
"""


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_bytes(text.encode())
    return path


def positions(motion):
    return {name: p for name, p in zip(motion.joint_names, np.moveaxis(motion.forward_kinematics()[1], 1, 0))}


def test_bvh_rotation_order_is_the_channel_order(tmp_path):
    motion = read_bvh(write(tmp_path, "chain.bvh", CHAIN_BVH))
    assert motion.joint_names == ["root", "arm", "arm_end", "slider"] and motion.fps == 2
    # "Zrotation Xrotation Yrotation" = Rz @ Rx @ Ry: the offset (1, 2, 3) turns by Ry(90) to
    # (3, 2, -1), by Rx(90) to (3, 1, 2), by Rz(90) to (-1, 3, 2); the root is at (10, 20, 30).
    np.testing.assert_allclose(positions(motion)["arm_end"][0], [9, 23, 32], atol=1e-12)
    np.testing.assert_allclose(positions(motion)["arm_end"][1], [1, 2, 3], atol=1e-12)


def test_bvh_position_channels_replace_the_offset(tmp_path):
    motion = read_bvh(write(tmp_path, "chain.bvh", CHAIN_BVH))
    # the root's position channels are its position; slider keeps OFFSET x, z and takes y
    np.testing.assert_allclose(positions(motion)["slider"], [[15, 27, 35], [5, -1, 5]], atol=1e-12)


def test_bvh_end_site_is_a_leaf_joint(tmp_path):
    motion = read_bvh(write(tmp_path, "chain.bvh", CHAIN_BVH))
    end = motion.joint_names.index("arm_end")
    assert motion.parents[end] == motion.joint_names.index("arm")
    np.testing.assert_allclose(motion.offsets[end], [1, 2, 3])


def test_bvh_tolerates_crlf_tabs_blank_lines_and_trailing_spaces(tmp_path):
    messy = "\r\n".join(line.replace("  ", "\t") + " \t" for line in CHAIN_BVH.splitlines()) + "\r\n\r\n"
    messy = messy.replace("MOTION", "\r\nMOTION\r\n")
    clean = read_bvh(write(tmp_path, "clean.bvh", CHAIN_BVH))
    tolerated = read_bvh(write(tmp_path, "messy.bvh", messy))
    np.testing.assert_allclose(tolerated.forward_kinematics()[1], clean.forward_kinematics()[1])


def rotating_bvh(frames, fps):
    """A root sliding along x at 2 m/s while turning about y at 90 deg/s, with a 1 m arm."""
    times = np.arange(frames) / fps
    rows = "\n".join(f"{2 * t:.10f} 0 0 {90 * t:.10f}" for t in times)
    return f"""HIERARCHY
ROOT root
{{
  OFFSET 0 0 0
  CHANNELS 4 Xposition Yposition Zposition Yrotation
  End Site
  {{
    OFFSET 1 0 0
  }}
}}
MOTION
Frames: {frames}
Frame Time: {1 / fps:.10f}
{rows}
"""


def test_resampling_a_120_fps_rotation_matches_the_analytic_motion(tmp_path):
    motion = read_bvh(write(tmp_path, "rotating.bvh", rotating_bvh(frames=301, fps=120)))   # 2.5 s
    resampled = motion.resample(25)
    assert resampled.frames == 63 and resampled.fps == 25
    times = np.arange(63) / 25
    rotations, points = resampled.forward_kinematics()
    expected_end = np.stack([2 * times, 0 * times, 0 * times], 1) + axis_rotation("y", np.radians(90 * times))[:, :, 0]
    np.testing.assert_allclose(points[:, 1], expected_end, atol=1e-9)
    np.testing.assert_allclose(rotations[:, 0], axis_rotation("y", np.radians(90 * times)), atol=1e-9)


def test_resampling_keeps_the_last_frame_and_the_duration(tmp_path):
    for frames, fps, expected in [(121, 120, 26), (29, 16, 44), (10, 60, 4), (1, 60, 1)]:
        motion = read_bvh(write(tmp_path, "rotating.bvh", rotating_bvh(frames, fps)))
        assert motion.resample(25).frames == expected


ASF = """# a hand-made Acclaim skeleton
:version 1.10
:name test
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name a
     direction 1 0 0
     length 2
     axis 0 0 90 XYZ
    dof rx
  end
  begin
     id 2
     name b
     direction 0 1 0
     length 1
     axis 0 0 0 XYZ
  end
  begin
     id 3
     name c
     direction 0 0 1
     length 1
     axis 0 0 0 XYZ
    dof rx rz
  end
:hierarchy
  begin
    root a
    a b
    b c
  end
"""
AMC = """#!OML:ASF test.asf
:FULLY-SPECIFIED
:DEGREES
1
root 1 2 3 0 0 0
a 90
c 90 90
"""


def test_asf_amc_axis_frames_and_dof_order(tmp_path):
    write(tmp_path, "07.asf", ASF)
    motion = read_asf_amc(tmp_path / "07.asf", write(tmp_path, "07_01.amc", AMC))
    assert motion.unit_m == pytest.approx(0.0254 / 0.45) and motion.up_axis == "y" and motion.fps == 120
    p = {name: value[0] for name, value in positions(motion).items()}
    # a: C = Rz(90), M = Rx(90): L = C M C^-1 turns 90 deg about C x = y, so (2, 0, 0) -> (0, 0, -2)
    np.testing.assert_allclose(p["a"], [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(p["a_end"], [1, 2, 1], atol=1e-12)
    # b has no dof and follows a: (0, 1, 0) stays (0, 1, 0) under Ry(90)
    np.testing.assert_allclose(p["b_end"], [1, 3, 1], atol=1e-12)
    # c: dof "rx rz" acts x first: Rz(90) Rx(90) (0, 0, 1) = (1, 0, 0), then b's Ry(90): (0, 0, -1)
    np.testing.assert_allclose(p["c_end"], [1, 3, 0], atol=1e-12)


def test_amc_radians(tmp_path):
    write(tmp_path, "07.asf", ASF)
    degrees = read_asf_amc(tmp_path / "07.asf", write(tmp_path, "07_01.amc", AMC))
    quarter = f"{np.pi / 2!r}"
    radians = AMC.replace(":DEGREES", ":RADIANS").replace("a 90", f"a {quarter}").replace("c 90 90", f"c {quarter} {quarter}")
    in_radians = read_asf_amc(tmp_path / "07.asf", write(tmp_path, "07_02.amc", radians))
    np.testing.assert_allclose(in_radians.forward_kinematics()[1], degrees.forward_kinematics()[1], atol=1e-12)


def test_amp_global_rotation_is_parent_times_local(tmp_path):
    quarter_turn_z = [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]          # (x, y, z, w)
    motion = {
        "rotation": {"arr": np.array([[quarter_turn_z, quarter_turn_z, [0, 0, 0, 1]]] * 2)},
        "root_translation": {"arr": np.array([[0, 0, 1.0], [1, 0, 1.0]])},
        "skeleton_tree": {"node_names": ["root", "middle", "tip"], "parent_indices": {"arr": np.array([-1, 0, 1])},
                          "local_translation": {"arr": np.array([[0, 0, 1.0], [1, 0, 0], [1, 0, 0]])}},
        "is_local": True, "fps": 30,
    }
    path = tmp_path / "motion.npy"
    np.save(path, np.array(motion, dtype=object), allow_pickle=True)
    amp = read_motion(path)
    assert amp.unit_m == 1 and amp.up_axis == "z" and amp.fps == 30
    # middle: root + Rz(90) (1, 0, 0) = root + (0, 1, 0); tip: + Rz(180) (1, 0, 0) = + (-1, 0, 0)
    np.testing.assert_allclose(amp.forward_kinematics()[1][:, 2], [[-1, 1, 1], [0, 1, 1]], atol=1e-12)


def test_amc_finds_the_only_asf_in_its_folder(tmp_path):
    write(tmp_path, "skeleton.asf", ASF)
    amc = write(tmp_path, "07_01.amc", AMC)
    assert find_mocap_files([tmp_path]) == [amc]


# ---------------------------------------------------------------- bad inputs

def test_truncated_bvh_names_the_frame_line(tmp_path):
    short_line = write(tmp_path, "short.bvh", CHAIN_BVH.replace("0 0 0 0 0 0 -1", "0 0 0 0 0"))
    with pytest.raises(MocapError, match=r"short\.bvh: line 25 \(frame 2 of 2\) has 5 values, expected 7"):
        load_clip(short_line)
    missing_frame = write(tmp_path, "cut.bvh", CHAIN_BVH.replace("0 0 0 0 0 0 -1\n", ""))
    with pytest.raises(MocapError, match=r"cut\.bvh: truncated: declares 2 frames but has 1 "
                                         r"\(the last frame line is 24\)"):
        load_clip(missing_frame)


def test_unknown_bvh_channel_names_it_and_the_joint(tmp_path):
    path = write(tmp_path, "odd.bvh", CHAIN_BVH.replace("Zrotation Xrotation", "Wrotation Xrotation"))
    with pytest.raises(MocapError, match=r"odd\.bvh: line 9: unknown channel 'Wrotation' on joint 'arm'"):
        load_clip(path)


def test_empty_clips(tmp_path):
    bvh = write(tmp_path, "empty.bvh", CHAIN_BVH.split("Frames:")[0] + "Frames: 0\nFrame Time: 0.01\n")
    with pytest.raises(MocapError, match=r"empty\.bvh: clip has no frames"):
        load_clip(bvh)
    write(tmp_path, "07.asf", ASF)
    amc = write(tmp_path, "07_02.amc", ":FULLY-SPECIFIED\n:DEGREES\n")
    with pytest.raises(MocapError, match=r"07_02\.amc: clip has no frames"):
        load_clip(amc)


def test_amc_without_asf(tmp_path):
    amc = write(tmp_path, "07_01.amc", AMC)
    for call in (lambda: load_clip(amc), lambda: find_mocap_files([tmp_path])):
        with pytest.raises(MocapError, match=r"07_01\.amc: no ASF skeleton found"):
            call()


def test_amc_bone_not_in_asf(tmp_path):
    write(tmp_path, "07.asf", ASF)
    amc = write(tmp_path, "07_01.amc", AMC + "tail 5\n")
    with pytest.raises(MocapError, match=r"07_01\.amc: line 8: bone 'tail' \(frame 1\) is not in the ASF"):
        load_clip(amc)


@needs_full_data
def test_unreadable_and_unsupported_files(tmp_path):
    with pytest.raises(MocapError, match=r"missing\.bvh: cannot read"):
        load_clip(tmp_path / "missing.bvh")
    with pytest.raises(MocapError, match=r"notes\.bvh: not a BVH file: no MOTION section"):
        load_clip(write(tmp_path, "notes.bvh", "hello\n"))
    with pytest.raises(MocapError, match=r"notes\.bvh: line 1: not a BVH file \(expected HIERARCHY, found 'hello'\)"):
        load_clip(write(tmp_path, "notes.bvh", "hello\nMOTION\n"))
    fbx = write(tmp_path, "walk.fbx", "binary")
    for call in (lambda: load_clip(fbx), lambda: find_mocap_files([fbx])):
        with pytest.raises(MocapError, match=r"walk\.fbx: unsupported file type '\.fbx'"):
            call()
    with pytest.raises(MocapError, match=r"amp_humanoid_tpose\.npy: not an AMP motion: no fps"):
        load_clip(MOCAP / "cmu_amp_npy" / "amp_humanoid_tpose.npy")

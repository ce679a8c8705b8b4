"""Joint maps: built-in rigs and their detection, map files for new rigs, units and up axes."""

import json

import numpy as np
import pytest
import yaml

from ego_msgs_py.skeleton import JOINT_NAMES
from egomocap.mocap.clip import MocapError
from egomocap.mocap.load import load_clip, read_motion
from egomocap.mocap.rigs import BUILTIN_RIGS, TARGETS, builtin_map, detect_rig, set_override, set_overrides

from data_files import FULL_DATA, FULL_MOCAP, WALK, needs_full_data

MOCAP = FULL_MOCAP

# A small humanoid, Y up, facing +z, left along +x; offsets in metres (the file scales them).
# (name, parent, offset)
HUMANOID = [
    ("pelvis", None, (0, 0, 0)),
    ("spine", "pelvis", (0, 0.25, 0)), ("chest", "spine", (0, 0.25, 0)),
    ("neckbase", "chest", (0, 0.1, 0)), ("skull", "neckbase", (0, 0.1, 0)),
    ("lclav", "chest", (0.03, 0.08, 0)), ("lupper", "lclav", (0.15, 0, 0)),
    ("llower", "lupper", (0.28, 0, 0)), ("lhand", "llower", (0.25, 0, 0)),
    ("rclav", "chest", (-0.03, 0.08, 0)), ("rupper", "rclav", (-0.15, 0, 0)),
    ("rlower", "rupper", (-0.28, 0, 0)), ("rhand", "rlower", (-0.25, 0, 0)),
    ("lthigh", "pelvis", (0.1, -0.05, 0)), ("lshin", "lthigh", (0, -0.45, 0)),
    ("lankle", "lshin", (0, -0.42, 0)), ("ltoe", "lankle", (0, -0.05, 0.15)),
    ("rthigh", "pelvis", (-0.1, -0.05, 0)), ("rshin", "rthigh", (0, -0.45, 0)),
    ("rankle", "rshin", (0, -0.42, 0)), ("rtoe", "rankle", (0, -0.05, 0.15)),
]
TARGET_JOINTS = {
    "Neck": "neckbase", "R_shoulder": "rupper", "R_elbow": "rlower", "R_wrist": "rhand",
    "L_shoulder": "lupper", "L_elbow": "llower", "L_wrist": "lhand",
    "R_hip": "rthigh", "R_knee": "rshin", "R_ankle": "rankle", "R_foot": "rtoe",
    "L_hip": "lthigh", "L_knee": "lshin", "L_ankle": "lankle", "L_foot": "ltoe", "head": "skull",
}
# World positions (z up, metres) at the all-zero pose with the pelvis 0.97 m up.
REST_WORLD = {
    "Neck": (0, 0, 1.57), "R_shoulder": (-0.18, 0, 1.55), "R_elbow": (-0.46, 0, 1.55),
    "R_wrist": (-0.71, 0, 1.55), "L_shoulder": (0.18, 0, 1.55), "L_elbow": (0.46, 0, 1.55),
    "L_wrist": (0.71, 0, 1.55), "R_hip": (-0.1, 0, 0.92), "R_knee": (-0.1, 0, 0.47),
    "R_ankle": (-0.1, 0, 0.05), "R_foot": (-0.1, -0.15, 0), "L_hip": (0.1, 0, 0.92),
    "L_knee": (0.1, 0, 0.47), "L_ankle": (0.1, 0, 0.05), "L_foot": (0.1, -0.15, 0),
}
MIXAMO_NAMES = {
    "pelvis": "Hips", "spine": "Spine", "chest": "Spine1", "neckbase": "Neck", "skull": "Head",
    "lclav": "LeftShoulder", "lupper": "LeftArm", "llower": "LeftForeArm", "lhand": "LeftHand",
    "rclav": "RightShoulder", "rupper": "RightArm", "rlower": "RightForeArm", "rhand": "RightHand",
    "lthigh": "LeftUpLeg", "lshin": "LeftLeg", "lankle": "LeftFoot", "ltoe": "LeftToeBase",
    "rthigh": "RightUpLeg", "rshin": "RightLeg", "rankle": "RightFoot", "rtoe": "RightToeBase",
}


def humanoid_bvh(path, unit_m=0.01, up="y", names=None, frames=((0, 0),), root_height=0.97):
    """Write the humanoid as BVH; each frame is (pelvis yaw about up, skull pitch about x), degrees.
    The file is Y up, or Z up with (x, y, z)_yup written as (x, -z, y)."""
    names = names or {}
    children = {name: [child for child, parent, _ in HUMANOID if parent == name] for name, _, _ in HUMANOID}
    offsets = {name: offset for name, _, offset in HUMANOID}

    def file_vector(v):
        x, y, z = (c / unit_m for c in v)
        return (x, y, z) if up == "y" else (x, -z, y)

    def block(name, depth):
        pad = "  " * depth
        channels = "6 Xposition Yposition Zposition" if depth == 0 else "3"
        lines = [f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {names.get(name, name)}", f"{pad}{{",
                 f"{pad}  OFFSET {' '.join(f'{c:.6f}' for c in file_vector(offsets[name]))}",
                 f"{pad}  CHANNELS {channels} Zrotation Xrotation Yrotation"]
        order = [name]
        for child in children[name]:
            child_lines, child_order = block(child, depth + 1)
            lines += child_lines
            order += child_order
        if not children[name]:
            lines += [f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 0 0", f"{pad}  }}"]
        return lines + [f"{pad}}}"], order

    hierarchy, order = block("pelvis", 0)
    rows = []
    for yaw, pitch in frames:
        values = []
        for name in order:
            if name == "pelvis":   # Zrotation Xrotation Yrotation values of a turn about up
                values += [*file_vector((0, root_height, 0)), *((0, 0, yaw) if up == "y" else (yaw, 0, 0))]
            else:
                values += [0, pitch, 0] if name == "skull" else [0, 0, 0]
        rows.append(" ".join(f"{v:.6f}" for v in values))
    text = ["HIERARCHY", *hierarchy, "MOTION", f"Frames: {len(frames)}", "Frame Time: 0.04", *rows]
    path.write_text("\n".join(text) + "\n")
    return path


def map_file(tmp_path, name="test_rig.yaml", joints=None, **settings):
    data = {"rig": "test_rig", **settings, "joints": joints or dict(TARGET_JOINTS)}
    path = tmp_path / name
    path.write_text(json.dumps(data) if name.endswith(".json") else yaml.safe_dump(data))
    return path


def world(clip, frame=0):
    """The clip's joints at ``frame`` by target name."""
    return dict(zip(JOINT_NAMES, clip.joints[frame]))


def test_builtin_maps_map_every_target():
    for rig in BUILTIN_RIGS:
        joint_map = builtin_map(rig)
        assert joint_map.rig == rig and list(joint_map.joints) == list(TARGETS)


@needs_full_data
@pytest.mark.parametrize("sample, rig", [
    ("mocap/cmu_asfamc/subjects/01/01_01.amc", "cmu_asf"),
    ("mocap/cmu_bvh_iclone/subjects/006/006_01.bvh", "character_creator"),
    ("mocap/cmu_bvh_acrnn/indian/13.bvh", "daz_cgspeed"),
    ("mocap/cmu_amp_npy/amp_humanoid_run.npy", "amp_humanoid"),
    ("mocap_more/hdm05_cuts/tr/HDM_tr_throwBasketball_012_120.amc", "cmu_asf"),
    ("mocap_more/cmu_bvh_daz/13/13_11.bvh", "daz_cgspeed"),
])
def test_detects_the_builtin_rig_of_each_set(sample, rig):
    joint_map, _ = detect_rig(read_motion(FULL_DATA / sample).joint_names, sample)
    assert joint_map.rig == rig


def test_unknown_rig_lists_its_joints_and_the_unmapped_targets(tmp_path):
    path = humanoid_bvh(tmp_path / "x.bvh")
    with pytest.raises(MocapError) as error:
        load_clip(path)
    message = str(error.value)
    assert message.startswith(f"{path}: unknown rig: no built-in joint map fits its 26 joints (pelvis, spine, chest, ")
    assert "rtoe, rtoe_end)" in message
    assert "pass a map file (--joint-map) mapping " + ", ".join(TARGETS) + "; the automatic joint map found none: " \
        "no joint found for R_shoulder (upperarm/arm/humerus/shldr/shoulder)" in message
    assert len(message.splitlines()) == 1


def test_unknown_rig_names_what_the_nearest_builtin_map_misses(tmp_path):
    """Mixamo names but toes called "Toe" (which the automatic map would take) and the sides swapped
    (which it refuses)."""
    names = {**MIXAMO_NAMES, "ltoe": "LeftToe", "rtoe": "RightToe"}
    names = {k: v.replace("Left", "@").replace("Right", "Left").replace("@", "Right") for k, v in names.items()}
    with pytest.raises(MocapError, match=r"mapping R_foot, L_foot \(the nearest built-in map, mixamo, places the rest\); "
                                         r"the automatic joint map found none: names and geometry disagree"):
        load_clip(humanoid_bvh(tmp_path / "x.bvh", names=names))


def test_custom_map_file_places_the_joints(tmp_path):
    clip = load_clip(humanoid_bvh(tmp_path / "x.bvh"), map_file=map_file(tmp_path))
    assert clip.rig == "test_rig" and clip.frames == 1
    for target, expected in REST_WORLD.items():
        np.testing.assert_allclose(world(clip)[target], expected, atol=1e-9, err_msg=target)
    np.testing.assert_allclose(clip.head_position[0], [0, 0, 1.67], atol=1e-9)


def test_head_frame_is_the_rest_body_frame_turned_with_the_head(tmp_path):
    path = humanoid_bvh(tmp_path / "x.bvh", frames=[(0, 0), (90, 0), (0, 30)])
    clip = load_clip(path, map_file=map_file(tmp_path))
    # rest: facing file +z = world -y, left world +x, up +z (columns forward, left, up)
    np.testing.assert_allclose(clip.head_rotation[0], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-9)
    # the pelvis turned +90 degrees about up (counter-clockwise seen from above)
    np.testing.assert_allclose(clip.head_rotation[1], [[1, 0, 0], [0, 1, 0], [0, 0, 1]], atol=1e-9)
    # the skull pitched 30 degrees about its x (left) axis: forward tips down
    forward = clip.head_rotation[2][:, 0]
    np.testing.assert_allclose(forward, [0, -np.cos(np.radians(30)), -np.sin(np.radians(30))], atol=1e-9)


def test_head_axes_from_the_map(tmp_path):
    axes = {"forward": [1, 0, 0], "left": [0, 1, 0], "up": [0, 0, 1]}
    clip = load_clip(humanoid_bvh(tmp_path / "x.bvh"), map_file=map_file(tmp_path, head_axes=axes))
    # R_h(rest) is the identity in file axes; Y up -> Z up maps file x, y, z to world x, z, -y
    np.testing.assert_allclose(clip.head_rotation[0], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-9)


def test_json_map_with_offset_and_blend_entries(tmp_path):
    joints = dict(TARGET_JOINTS)
    joints["Neck"] = {"blend": {"lupper": 0.5, "rupper": 0.5}}
    joints["R_foot"] = {"joint": "rankle", "offset": [0.0, -0.05, 0.15]}   # metres, rankle's frame
    clip = load_clip(humanoid_bvh(tmp_path / "x.bvh"), map_file=map_file(tmp_path, "rig.json", joints))
    np.testing.assert_allclose(world(clip)["Neck"], [0, 0, 1.55], atol=1e-9)
    np.testing.assert_allclose(world(clip)["R_foot"], REST_WORLD["R_foot"], atol=1e-9)


def test_an_offset_in_another_joints_frame(tmp_path):
    """{joint, frame, offset}: the point of one joint plus an offset turned by another's rotation
    (with the pelvis turned 90 degrees, the chest's up stays up, the offset along it too)."""
    joints = {**TARGET_JOINTS, "Neck": {"joint": "lclav", "frame": "chest", "offset": [0.0, 0.1, 0.0]}}
    clip = load_clip(humanoid_bvh(tmp_path / "x.bvh", frames=((90, 0),)), map_file=map_file(tmp_path, joints=joints))
    np.testing.assert_allclose(world(clip)["Neck"][2], 1.55 + 0.1, atol=1e-9)
    np.testing.assert_allclose(world(clip)["Neck"][:2], world(clip)["L_shoulder"][:2]
                               - 0.15 * (world(clip)["L_shoulder"][:2] - world(clip)["R_shoulder"][:2]) / 0.36,
                               atol=1e-9)
    joints["Neck"]["frame"] = "nosuch"
    with pytest.raises(MocapError, match=r"names joint\(s\) the rig lacks: nosuch \(for Neck\)"):
        load_clip(humanoid_bvh(tmp_path / "x.bvh"), map_file=map_file(tmp_path, joints=joints))
    joints["Neck"]["frame"] = 3
    with pytest.raises(MocapError, match=r"joints.Neck: frame must name a joint, got 3"):
        load_clip(humanoid_bvh(tmp_path / "x.bvh"), map_file=map_file(tmp_path, joints=joints))


def test_map_naming_a_joint_the_rig_lacks(tmp_path):
    joints = {**TARGET_JOINTS, "R_foot": "rtoes"}
    lacks = r"names joint\(s\) the rig lacks: "
    with pytest.raises(MocapError, match=r"x\.bvh: joint map .*test_rig\.yaml " + lacks + r"rtoes \(for R_foot\)"):
        load_clip(humanoid_bvh(tmp_path / "x.bvh"), map_file=map_file(tmp_path, joints=joints))
    with pytest.raises(MocapError, match=r"02_01\.amc: joint map .*character_creator\.yaml " + lacks + ".*CC_Base_Head"):
        load_clip(WALK, rig="character_creator")


BLEND_NECK = {"blend": {"lupper": 0.5, "rupper": 0.3}}


@pytest.mark.parametrize("change, message", [
    ({"joints": {"Neck": "neckbase"}}, r"joints must map exactly Neck, .*; missing R_shoulder, "),
    ({"joints": {**TARGET_JOINTS, "Tail": "x"}}, r"joints must map exactly .*; unknown Tail"),
    ({"joints": {**TARGET_JOINTS, "Neck": BLEND_NECK}}, r"joints\.Neck: blend weights sum to 0\.8"),
    ({"joints": {**TARGET_JOINTS, "R_foot": {"joint": "rankle", "offset": [1, 2]}}},
     r"joints\.R_foot: offset must be three numbers"),
    ({"joints": {**TARGET_JOINTS, "head": {"blend": {"skull": 0.5, "neckbase": 0.5}}}},
     r"joints\.head must name one joint"),
    ({"up_axis": "x"}, r"up_axis must be y or z"),
    ({"unit": 0.01}, r"unknown key\(s\) unit"),
    ({"head_axes": {"forward": [1, 0, 0], "left": [1, 0, 0], "up": [0, 0, 1]}}, r"head_axes .* orthonormal"),
])
def test_invalid_map_files(tmp_path, change, message):
    data = {"rig": "test_rig", "joints": dict(TARGET_JOINTS), **change}
    path = tmp_path / "bad.yaml"
    path.write_text(json.dumps(data))
    with pytest.raises(MocapError, match=r"bad\.yaml: " + message):
        load_clip(humanoid_bvh(tmp_path / "x.bvh"), map_file=path)


@pytest.mark.parametrize("unit_m", [1.0, 0.0254, 0.001])
def test_detects_the_unit(tmp_path, unit_m):
    clip = load_clip(humanoid_bvh(tmp_path / "x.bvh", unit_m=unit_m), map_file=map_file(tmp_path))
    np.testing.assert_allclose(world(clip)["L_wrist"], REST_WORLD["L_wrist"], atol=1e-6)


def test_map_fixes_unit_and_up_axis(tmp_path):
    decimetres = humanoid_bvh(tmp_path / "x.bvh", unit_m=0.1)       # detection would say inches
    clip = load_clip(decimetres, map_file=map_file(tmp_path, unit_m=0.1))
    np.testing.assert_allclose(world(clip)["L_wrist"], REST_WORLD["L_wrist"], atol=1e-6)
    sideways = load_clip(decimetres, map_file=map_file(tmp_path, unit_m=0.1, up_axis="z"))
    np.testing.assert_allclose(world(sideways)["Neck"], [0, 1.57, 0], atol=1e-6)


def test_detects_z_up(tmp_path):
    frames = [(0, 0), (90, 0), (0, 30)]
    y_up = load_clip(humanoid_bvh(tmp_path / "y.bvh", frames=frames), map_file=map_file(tmp_path))
    z_up = load_clip(humanoid_bvh(tmp_path / "z.bvh", up="z", frames=frames), map_file=map_file(tmp_path))
    np.testing.assert_allclose(z_up.joints, y_up.joints, atol=1e-6)
    np.testing.assert_allclose(z_up.head_rotation, y_up.head_rotation, atol=1e-6)


def test_position_channels_relative_to_the_offset(tmp_path):
    path = humanoid_bvh(tmp_path / "x.bvh")
    text = path.read_text().replace("OFFSET 0.000000 0.000000 0.000000\n  CHANNELS 6",
                                    "OFFSET 0.000000 10.000000 0.000000\n  CHANNELS 6", 1)
    path.write_text(text)
    absolute = load_clip(path, map_file=map_file(tmp_path))
    relative = load_clip(path, map_file=map_file(tmp_path, position_channels="relative"))
    np.testing.assert_allclose(relative.joints - absolute.joints, np.broadcast_to([0, 0, 0.1], (1, 15, 3)), atol=1e-9)


def test_mixamo_names_with_a_namespace(tmp_path):
    names = {name: f"mixamorig:{mixamo}" for name, mixamo in MIXAMO_NAMES.items()}
    clip = load_clip(humanoid_bvh(tmp_path / "x.bvh", names=names))
    assert clip.rig == "mixamo"
    np.testing.assert_allclose(world(clip)["L_foot"], REST_WORLD["L_foot"], atol=1e-9)


@needs_full_data
def test_explicit_builtin_rig(tmp_path):
    clip = load_clip(MOCAP / "cmu_bvh_acrnn/indian/13.bvh", rig="daz_cgspeed")
    assert clip.rig == "daz_cgspeed"
    with pytest.raises(MocapError, match=r"unknown built-in rig 'cgspeed'"):
        load_clip(MOCAP / "cmu_bvh_acrnn/indian/13.bvh", rig="cgspeed")


@needs_full_data
def test_set_overrides_apply_to_their_sets_and_files():
    assert set_override(MOCAP / "cmu_bvh_acrnn/salsa/01.bvh") == {"fps_override": 60}
    assert set_override(MOCAP / "cmu_bvh_acrnn/indian/13.bvh") == {}
    daz = FULL_DATA / "mocap_more/cmu_bvh_daz"
    assert set_override(daz / "12/12_01.bvh") == {"lead_in_frames": 5}
    assert set_override(daz / "08/08_07.bvh") == {"lead_in_frames": 7}     # the file's own entry wins
    assert set_override(daz / "09/09_10.bvh")["exclude"].startswith("broken capture")
    assert set_override(FULL_DATA / "mocap_more/hdm05_cuts/bd/HDM_bd_squat1Reps_001_120.amc") == {}


def test_unknown_set_setting_is_an_error(tmp_path, monkeypatch):
    (tmp_path / "sets.yaml").write_text("some_set:\n  fps: 60\n")
    monkeypatch.setattr("egomocap.mocap.rigs.RIGS_DIR", tmp_path)
    with pytest.raises(MocapError, match=r"sets\.yaml: some_set: unknown setting\(s\) fps; allowed: exclude, "
                                         r"fps_override, lead_in_frames"):
        set_overrides.__wrapped__()


def test_a_lead_in_longer_than_the_clip_is_an_error(tmp_path, monkeypatch):
    path = humanoid_bvh(tmp_path / "x.bvh", frames=[(0, 0)] * 3)
    monkeypatch.setattr("egomocap.mocap.load.set_override", lambda _: {"lead_in_frames": 3})
    with pytest.raises(MocapError, match=r"x\.bvh: clip has 3 frames, no more than its set's lead-in of 3"):
        load_clip(path, map_file=map_file(tmp_path))


def test_map_rate_overrides_the_file(tmp_path):
    clip = load_clip(humanoid_bvh(tmp_path / "x.bvh", frames=[(0, 0)] * 11), map_file=map_file(tmp_path, fps=50))
    assert clip.source_fps == 50 and clip.frames == 6     # 10 intervals of 1/50 s = 0.2 s

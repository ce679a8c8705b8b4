"""`egomocap export`: a capture's world poses as CSV or as a BVH that avatar tools import as it is.

Input: a recording (a rosbag2 with /ego/global_pose, PoseArray of the 15 joints in the world
frame, stamps from the headers) or one clip file of `egomocap eval --save-predictions` (the array
of ``--method``, frames ``--fps`` apart).

CSV: the poses as given, header ``stamp_s,Neck_x,Neck_y,Neck_z,...``, one row per frame, metres in
the ROS world (z up), a frame with a non-finite joint written as empty fields.

BVH, as Blender and MotionBuilder import it by default: Y up, centimetres, BVH (X, Y, Z) =
100 (x, z, -y) of the ROS world; frame time = the median spacing of the stamps. The hierarchy:

    Hips (root, at the hip centre; 6 channels)
      R_hip - R_knee - R_ankle - R_foot - End Site     (L_ the same)
      Spine (at the hip centre) - Neck - R_collar (at the Neck) - R_shoulder - R_elbow - R_wrist - End Site
                                       - L_collar ...

with the Mo2Cap2 joints named as ``skeleton.JOINT_NAMES``. Channels: the root's ``Xposition
Yposition Zposition`` then, for every joint, ``Zrotation Xrotation Yrotation`` (degrees; the
local rotation is Rz Rx Ry applied to column vectors, a child at parent + parent's world rotation
x OFFSET). A joint carries one rotation for all its children, so each branch of the torso starts
at a helper joint of its own (Spine, the collars) at zero offset.

Every OFFSET is fixed, so the exported pose is the rigid skeleton, and each frame is
:func:`fit_rigid` of the pose to it. The skeleton is the one the optimiser froze when the
recording holds its rigid output (:func:`recorded_skeleton`: then the frames after the freeze are
exported as recorded), else bone lengths, spine (hip centre -> Neck) and pelvis (R_hip -> L_hip)
measured by :class:`BoneLengthEstimator` over the capture's first 5 s (all of it when shorter).
Frames before the optimiser's skeleton froze get the frozen skeleton as well: they differ from the
recording, where the lengths were still the optimised poses' own. The rest pose (all rotations zero) is a T-pose facing
BVH +Z. Each joint's world rotation is its bone frame now times its bone frame in the rest pose,
inverted (:mod:`ego_msgs_py.bone_frames`: twist from the limb's hinge and the body), which takes
the rest OFFSET of its child onto the fitted bone exactly: forward kinematics gives back the fitted
positions up to the 6 decimals written (1e-6 cm). Frames with a non-finite joint hold the last
finite pose (the first one for leading frames), so that timing stays right.
"""

import numpy as np

from ego_global_optimizer.rigid import MEASURE_NAMES, BoneLengthEstimator, fit_rigid, skeleton_measures
from ego_msgs_py.bone_frames import aligned_frames, bone_frames
from ego_msgs_py.skeleton import BONES, JOINT_INDEX, JOINT_NAMES, NUM_JOINTS
from egomocap.bags.reading import read_messages

FORMATS = ("bvh", "csv")
FREEZE_AFTER_S = 5.0
RECORDED_SKELETON_FRAMES = 25  # frames of one skeleton that show a recording of rigid output
# The measures a rigid pose holds: all but the shoulder -> hip links, which bend with the spine.
RIGID_MEASURES = [k for k, name in enumerate(MEASURE_NAMES) if not name.endswith("_hip")]
CHANNEL_ORDER = ("Z", "X", "Y")
# ROS world (x, y, z) -> BVH (X, Y, Z) = (x, z, -y), before the scale to centimetres.
ROS_TO_BVH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
CM_PER_M = 100.0
WRIST_END_M, FOOT_END_M = 0.08, 0.05  # End Site lengths along the hand and the toes

# (joint, parent) in the order of the file; each joint's rotation turns the offset of its child.
TREE = (
    ("Hips", None), ("R_hip", "Hips"), ("R_knee", "R_hip"), ("R_ankle", "R_knee"), ("R_foot", "R_ankle"),
    ("L_hip", "Hips"), ("L_knee", "L_hip"), ("L_ankle", "L_knee"), ("L_foot", "L_ankle"),
    ("Spine", "Hips"), ("Neck", "Spine"),
    ("R_collar", "Neck"), ("R_shoulder", "R_collar"), ("R_elbow", "R_shoulder"), ("R_wrist", "R_elbow"),
    ("L_collar", "Neck"), ("L_shoulder", "L_collar"), ("L_elbow", "L_shoulder"), ("L_wrist", "L_elbow"),
)
END_SITES = {"R_foot": FOOT_END_M, "L_foot": FOOT_END_M, "R_wrist": WRIST_END_M, "L_wrist": WRIST_END_M}




def recording_poses(path):
    """(stamps_s (T,), joints (T, 15, 3), orientations (T, 15, 4)) of /ego/global_pose in a
    rosbag2, in stamp order; NaN for a message without poses (no camera pose known yet)."""
    from ego_msgs_py import convert, topics

    stamps, joints, orientations = [], [], []
    for _, msg in read_messages(path, topics.GLOBAL_POSE):
        stamps.append(convert.stamp_to_seconds(msg.header.stamp))
        empty = not msg.poses
        joints.append(np.full((NUM_JOINTS, 3), np.nan) if empty else convert.pose_array_to_joints(msg))
        orientations.append(np.full((NUM_JOINTS, 4), np.nan) if empty else convert.pose_array_to_orientations(msg))
    if not stamps:
        raise ValueError(f"bag {path}: no message on {topics.GLOBAL_POSE}")
    order = np.argsort(stamps, kind="stable")
    return np.asarray(stamps)[order], np.asarray(joints)[order], np.asarray(orientations)[order]


def rigidity_figures(stamps, joints, orientations, after_s=FREEZE_AFTER_S):
    """How rigid and well oriented poses are over the frames ``after_s`` past the first: the
    largest std (mm) of a fixed bone's length (limbs, Neck -> shoulders), and the 99th percentile
    of the angle (degrees) between each limb joint's x axis and its bone."""
    from ego_msgs_py.transforms import quaternion_to_matrix

    later = (stamps - stamps[0] >= after_s - 1e-6) & np.isfinite(joints).all(axis=(1, 2))
    if not later.any():
        raise ValueError(f"no finite pose {after_s:g} s or more after the first")
    fixed = [k for k, name in enumerate(MEASURE_NAMES[:len(BONES)]) if not name.endswith("_hip")]
    std_mm = 1000.0 * skeleton_measures(joints[later])[:, fixed].std(axis=0)
    i = JOINT_INDEX
    limbs = [(i[side + a], i[side + b]) for side in ("R_", "L_") for a, b in
             (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"), ("ankle", "foot"))]
    x_axes = quaternion_to_matrix(orientations[later][:, [a for a, _ in limbs]])[..., :, 0]
    bones = np.stack([joints[later][:, b] - joints[later][:, a] for a, b in limbs], axis=1)
    cosine = np.sum(x_axes * bones, axis=-1) / np.linalg.norm(bones, axis=-1)
    return {"frames": int(later.sum()), "bone_length_std_mm_max": float(std_mm.max()),
            "orientation_error_deg_p99": float(np.percentile(np.degrees(np.arccos(np.clip(cosine, -1, 1))), 99))}


def prediction_poses(path, method, fps):
    """(stamps_s, joints) of one method in an `eval --save-predictions` clip file."""
    if not fps > 0:
        raise ValueError(f"--fps must be positive (got {fps})")
    with np.load(path) as clip:
        if method not in clip.files:
            raise ValueError(f"{path}: no array {method!r} (has {', '.join(clip.files)})")
        joints = np.asarray(clip[method], dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3) or not len(joints):
        raise ValueError(f"{path}: {method} must have shape (T, {NUM_JOINTS}, 3), got {joints.shape}")
    return np.arange(len(joints)) / fps, joints




def write_csv(path, stamps, joints):
    header = ["stamp_s"] + [f"{name}_{axis}" for name in JOINT_NAMES for axis in "xyz"]
    lines = [",".join(header)]
    for stamp, pose in zip(stamps, joints):
        values = [f"{v:.6f}" for v in pose.ravel()] if np.isfinite(pose).all() else [""] * pose.size
        lines.append(",".join([f"{stamp:.9f}"] + values))
    with open(path, "w") as out:
        out.write("\n".join(lines) + "\n")




def recorded_skeleton(joints):
    """The skeleton that a recording of the optimiser's rigid output was fitted to: the fixed
    measures (limb and neck -> shoulder bones, spine, pelvis; to 1e-6 m) shared by the most finite frames, as (lengths (15,),
    spine_m, pelvis_m); None when fewer than RECORDED_SKELETON_FRAMES share one (a recording of
    non-rigid poses, or too short)."""
    finite = joints[np.isfinite(joints).all(axis=(1, 2))]
    if not len(finite):
        return None
    exact = skeleton_measures(finite)
    measures = np.round(exact[:, RIGID_MEASURES], 6)
    values, counts = np.unique(measures, axis=0, return_counts=True)
    if counts.max() < RECORDED_SKELETON_FRAMES:
        return None
    mean = exact[(measures == values[counts.argmax()]).all(axis=1)].mean(axis=0)  # shoulder -> hip: unused
    return np.concatenate([[0.0], mean[:len(BONES)]]), float(mean[-2]), float(mean[-1])


def rigid_skeleton(stamps, joints):
    """(bone lengths (15,), spine_m, pelvis_m): the recorded skeleton, else measured over the
    finite frames of the first FREEZE_AFTER_S (all of them when the capture is shorter)."""
    recorded = recorded_skeleton(joints)
    if recorded is not None:
        return recorded
    estimator = BoneLengthEstimator(freeze_after_s=FREEZE_AFTER_S)
    finite = [(stamp, pose) for stamp, pose in zip(stamps, joints) if np.isfinite(pose).all()]
    if not finite:
        raise ValueError("no frame with all 15 joints finite to export")
    for stamp, pose in finite:
        if estimator.update(pose, stamp):
            break
    lengths, (spine_m, pelvis_m) = estimator.freeze()
    return lengths, spine_m, pelvis_m


def rest_pose(lengths, spine_m, pelvis_m):
    """The T-pose (15, 3) of the rigid skeleton, hip centre at the origin, facing -y (ROS)."""
    i, pose = JOINT_INDEX, np.zeros((NUM_JOINTS, 3))
    pose[i["Neck"]] = (0.0, 0.0, spine_m)
    for side, sign in (("R_", -1.0), ("L_", 1.0)):
        pose[i[side + "hip"]] = (sign * pelvis_m / 2.0, 0.0, 0.0)
        x = pose[i["Neck"]].copy()
        for joint in ("shoulder", "elbow", "wrist"):
            x = x + (sign * lengths[i[side + joint]], 0.0, 0.0)
            pose[i[side + joint]] = x
        pose[i[side + "knee"]] = pose[i[side + "hip"]] - (0.0, 0.0, lengths[i[side + "knee"]])
        pose[i[side + "ankle"]] = pose[i[side + "knee"]] - (0.0, 0.0, lengths[i[side + "ankle"]])
        pose[i[side + "foot"]] = pose[i[side + "ankle"]] - (0.0, lengths[i[side + "foot"]], 0.0)
    return pose


def world_rotations(poses):
    """Frames (T, joints of TREE, 3, 3) in the ROS world whose x axis runs along the bone that
    each BVH joint moves (bone_frames for the Mo2Cap2 joints; for Hips the hip line, for Spine
    the spine, for the collars Neck -> shoulder, twisted by the pelvis and the Neck's frame)."""
    i = JOINT_INDEX
    frames = bone_frames(poses)
    hip_line = poses[:, i["L_hip"]] - poses[:, i["R_hip"]]
    spine = poses[:, i["Neck"]] - (poses[:, i["L_hip"]] + poses[:, i["R_hip"]]) / 2.0
    forward = frames[:, i["Neck"], :, 1]
    helpers = {
        "Hips": aligned_frames(hip_line, spine),
        "Spine": aligned_frames(spine, hip_line),
        "R_collar": aligned_frames(poses[:, i["R_shoulder"]] - poses[:, i["Neck"]], forward),
        "L_collar": aligned_frames(poses[:, i["L_shoulder"]] - poses[:, i["Neck"]], forward),
    }
    return np.stack([helpers[name] if name in helpers else frames[:, i[name]] for name, _ in TREE], axis=1)


def euler_zxy_deg(rotations):
    """Rotations (..., 3, 3) = Rz(a) Rx(b) Ry(c) -> (a, b, c) in degrees (..., 3)."""
    r = rotations
    a = np.arctan2(-r[..., 0, 1], r[..., 1, 1])
    b = np.arcsin(np.clip(r[..., 2, 1], -1.0, 1.0))
    c = np.arctan2(-r[..., 2, 0], r[..., 2, 2])
    return np.degrees(np.stack([a, b, c], axis=-1))


def _held(joints):
    """Non-finite frames replaced by the last finite one (the first finite one before it)."""
    finite = np.flatnonzero(np.isfinite(joints).all(axis=(1, 2)))
    source = np.maximum.accumulate(np.where(np.isfinite(joints).all(axis=(1, 2)), np.arange(len(joints)), -1))
    return joints[np.where(source < 0, finite[0], source)]


def bvh_motion(stamps, joints):
    """(rest offsets {name: (3,) cm}, end sites {name: (3,) cm}, motion (T, 3 + 3 joints) in the
    BVH's channel order, frame time s, fitted poses (T, 15, 3) in the ROS world (m))."""
    lengths, spine_m, pelvis_m = rigid_skeleton(stamps, joints)
    fitted = fit_rigid(_held(joints), lengths, spine_m, pelvis_m)
    rest = rest_pose(lengths, spine_m, pelvis_m)
    positions = {name: rest[JOINT_INDEX[name]] for name in JOINT_NAMES}
    hip_centre = (rest[JOINT_INDEX["R_hip"]] + rest[JOINT_INDEX["L_hip"]]) / 2.0
    positions.update(Hips=hip_centre, Spine=hip_centre, R_collar=rest[JOINT_INDEX["Neck"]],
                     L_collar=rest[JOINT_INDEX["Neck"]])
    to_bvh = CM_PER_M * ROS_TO_BVH
    offsets = {name: to_bvh @ (positions[name] - (positions[parent] if parent else positions[name]))
               for name, parent in TREE}
    rest_frames = world_rotations(rest[None])[0]
    frames_now = world_rotations(fitted)
    world = ROS_TO_BVH @ frames_now @ np.swapaxes(rest_frames, -1, -2) @ ROS_TO_BVH.T
    ends = {name: to_bvh @ (length * rest_frames[[n for n, _ in TREE].index(name)][:, 0])
            for name, length in END_SITES.items()}
    index = {name: k for k, (name, _) in enumerate(TREE)}
    local = np.stack([world[:, k] if parent is None else np.swapaxes(world[:, index[parent]], -1, -2) @ world[:, k]
                      for k, (_, parent) in enumerate(TREE)], axis=1)
    root = to_bvh @ ((fitted[:, JOINT_INDEX["R_hip"]] + fitted[:, JOINT_INDEX["L_hip"]]) / 2.0).T
    motion = np.concatenate([root.T, euler_zxy_deg(local).reshape(len(fitted), -1)], axis=1)
    spacing = np.diff(stamps)
    frame_time = float(np.median(spacing)) if len(spacing) else 1.0 / 25.0
    if not frame_time > 0:
        raise ValueError(f"stamps must increase (median spacing {frame_time} s)")
    return offsets, ends, motion, frame_time, fitted


def write_bvh(path, stamps, joints):
    """Write the BVH of the module docstring; returns the fitted poses (T, 15, 3) it encodes."""
    offsets, ends, motion, frame_time, fitted = bvh_motion(stamps, joints)
    children = {name: [n for n, p in TREE if p == name] for name, _ in TREE}
    rotation = " ".join(f"{axis}rotation" for axis in CHANNEL_ORDER)
    lines = ["HIERARCHY"]

    def joint(name, depth):
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in offsets[name])}")
        lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition {rotation}" if depth == 0
                     else f"{pad}  CHANNELS 3 {rotation}")
        for child in children[name]:
            joint(child, depth + 1)
        if name in ends:
            lines.extend([f"{pad}  End Site", f"{pad}  {{",
                          f"{pad}    OFFSET {' '.join(f'{v:.6f}' for v in ends[name])}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    joint("Hips", 0)
    lines += ["MOTION", f"Frames: {len(motion)}", f"Frame Time: {frame_time:.9f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in motion]
    with open(path, "w") as out:
        out.write("\n".join(lines) + "\n")
    return fitted

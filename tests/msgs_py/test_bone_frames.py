import numpy as np
import pytest

from ego_msgs_py.bone_frames import aligned_frames, bone_frames, bone_quaternions
from ego_msgs_py.skeleton import JOINT_INDEX
from ego_msgs_py.transforms import axis_rotation, quaternion_to_matrix
from egomocap.synth.dataset import egocentric_clip

from data_files import WALK

# Joint -> the child its x axis points to.
ALONG = {"R_shoulder": "R_elbow", "R_elbow": "R_wrist", "L_shoulder": "L_elbow", "L_elbow": "L_wrist",
         "R_hip": "R_knee", "R_knee": "R_ankle", "R_ankle": "R_foot",
         "L_hip": "L_knee", "L_knee": "L_ankle", "L_ankle": "L_foot"}


def _walk():
    clip, _, _ = egocentric_clip(WALK)
    return clip.joints


def _max_step_deg(frames):
    """Largest rotation (degrees) of any joint frame between consecutive time steps."""
    relative = np.einsum("tjab,tjac->tjbc", frames[:-1], frames[1:])
    cosine = (np.trace(relative, axis1=-2, axis2=-1) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))).max())


def _standing():
    """A standing wearer facing -y (left = +x), arms hanging, knees slightly bent."""
    return np.array([
        [0.0, 0.0, 1.45],
        [-0.18, 0.0, 1.42], [-0.2, 0.02, 1.14], [-0.2, -0.05, 0.9],
        [0.18, 0.0, 1.42], [0.2, 0.02, 1.14], [0.2, -0.05, 0.9],
        [-0.1, 0.0, 0.95], [-0.1, -0.03, 0.5], [-0.1, 0.0, 0.08], [-0.1, -0.15, 0.02],
        [0.1, 0.0, 0.95], [0.1, -0.03, 0.5], [0.1, 0.0, 0.08], [0.1, -0.15, 0.02],
    ])


def test_frames_on_a_mocap_walk_follow_the_bones_and_are_rotations_without_flips():
    joints = _walk()
    frames = bone_frames(joints)
    errors = []
    for joint, child in ALONG.items():
        bone = joints[:, JOINT_INDEX[child]] - joints[:, JOINT_INDEX[joint]]
        bone /= np.linalg.norm(bone, axis=-1, keepdims=True)
        errors.append(np.degrees(np.arccos(np.clip(np.sum(frames[:, JOINT_INDEX[joint], :, 0] * bone, -1), -1, 1))))
    assert np.percentile(np.concatenate(errors), 99) < 2.0
    np.testing.assert_allclose(np.einsum("tjab,tjac->tjbc", frames, frames), np.broadcast_to(np.eye(3), frames.shape),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-9)
    assert _max_step_deg(frames) < 30.0  # measured 21.4 (the ankles at toe-off)


def test_neck_frame_runs_up_the_spine_and_faces_forward():
    frame = bone_frames(_standing())[JOINT_INDEX["Neck"]]
    spine = np.array([0.0, 0.0, 1.45]) - np.array([0.0, 0.0, 0.95])
    np.testing.assert_allclose(frame[:, 0], spine / np.linalg.norm(spine), atol=1e-12)
    np.testing.assert_allclose(frame[:, 1], [0.0, -1.0, 0.0], atol=1e-12)  # forward
    np.testing.assert_allclose(frame[:, 2], [1.0, 0.0, 0.0], atol=1e-12)  # left


def test_knee_passing_through_straight_while_the_body_turns_a_full_circle_never_flips():
    steps = 200
    base = _standing()
    knee, ankle, foot = JOINT_INDEX["R_knee"], JOINT_INDEX["R_ankle"], JOINT_INDEX["R_foot"]
    poses = []
    for t, (bend, heading) in enumerate(zip(np.linspace(np.radians(40), np.radians(-5), steps),
                                            np.linspace(0.0, 2 * np.pi, steps))):
        pose = base.copy()
        # The shank swings back by ``bend`` about the knee's hinge (left, +x); -5 degrees: hyperextended.
        shank = axis_rotation("x", bend) @ np.array([0.0, 0.0, -0.42])
        pose[ankle] = pose[knee] + shank
        pose[foot] = pose[ankle] + axis_rotation("x", bend) @ np.array([0.0, -0.15, -0.06])
        poses.append(pose @ axis_rotation("z", heading).T)
    frames = bone_frames(np.array(poses))
    assert _max_step_deg(frames) < 3.0
    quaternions = bone_quaternions(np.array(poses))
    assert np.sum(quaternions[1:] * quaternions[:-1], axis=-1).min() > 0.99
    np.testing.assert_allclose(quaternion_to_matrix(quaternions), frames, atol=1e-9)


def test_straight_leg_falls_back_on_the_body_hinge():
    pose = _standing()
    for side in ("R_", "L_"):
        hip = pose[JOINT_INDEX[side + "hip"]]
        pose[JOINT_INDEX[side + "knee"]] = hip + [0.0, 0.0, -0.45]
        pose[JOINT_INDEX[side + "ankle"]] = hip + [0.0, 0.0, -0.87]
    frames = bone_frames(pose)
    for joint in ("R_hip", "R_knee", "L_hip", "L_knee"):
        np.testing.assert_allclose(frames[JOINT_INDEX[joint]][:, 2], [1.0, 0.0, 0.0], atol=1e-12)  # the hinge: left


def test_non_finite_frames_give_nan_and_a_wrong_shape_is_refused():
    poses = np.stack([_standing(), _standing()])
    poses[1, 3] = np.nan
    frames = bone_frames(poses)
    assert np.isfinite(frames[0]).all() and np.isnan(frames[1, JOINT_INDEX["R_wrist"]]).all()
    assert np.isfinite(bone_quaternions(np.stack([_standing(), poses[1], _standing()]))[2]).all()
    with pytest.raises(ValueError, match=r"joints must have shape \(\.\.\., 15, 3\)"):
        bone_frames(np.zeros((4, 14, 3)))


def test_aligned_frames_keep_x_and_bring_z_closest_to_the_hint():
    frame = aligned_frames([2.0, 0.0, 0.0], [1.0, 0.0, 1.0])
    np.testing.assert_allclose(frame, np.eye(3), atol=1e-12)

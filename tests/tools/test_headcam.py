from functools import lru_cache

import numpy as np
import pytest

from ego_msgs_py.fisheye import FisheyeCamera
from ego_msgs_py.skeleton import JOINT_INDEX
from ego_msgs_py.transforms import apply_transform, invert_transform, make_transform, quaternion_to_matrix
from egomocap.mocap.load import find_mocap_files, load_clip
from egomocap.synth.headcam import HeadCamera, egocentric_views

from data_files import CALIBRATIONS, FULL_MOCAP, needs_full_data

MOCAP = FULL_MOCAP
WALKS = ([MOCAP / "cmu_bvh_iclone/subjects/005/005_01.bvh", MOCAP / "cmu_bvh_iclone/subjects/006/006_01.bvh"]
         + [MOCAP / f"cmu_bvh_iclone/subjects/007/007_{i:02d}.bvh" for i in range(1, 13)]
         + [MOCAP / "cmu_amp_npy/amp_humanoid_walk.npy"])
ARMS = [JOINT_INDEX[n] for n in ("R_elbow", "R_wrist", "L_elbow", "L_wrist")]


@lru_cache(maxsize=None)
def local_poses(path):
    return egocentric_views(load_clip(path))[0]


def test_camera_axes_right_handed_and_looking_down_the_body():
    camera = HeadCamera(forward_m=0.1, up_m=0.05, pitch_deg=90.0)
    head_from_camera = camera.head_from_camera()
    rotation = head_from_camera[:3, :3]
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    forward, left, up = np.eye(3)
    np.testing.assert_allclose(rotation[:, 0], -left, atol=1e-12)    # image right = the wearer's right
    np.testing.assert_allclose(rotation[:, 2], -up, atol=1e-12)      # optical axis straight down the head
    np.testing.assert_allclose(head_from_camera[:3, 3], 0.1 * forward + 0.05 * up)
    np.testing.assert_allclose(camera.camera_from_head() @ head_from_camera, np.eye(4), atol=1e-12)


def test_world_from_camera_follows_the_head():
    camera = HeadCamera()
    q = np.array([0.1, 0.2, -0.3, 0.9])
    head_rotation = quaternion_to_matrix(q / np.linalg.norm(q))[None]
    head_position = np.array([[1.0, 2.0, 1.6]])
    world_from_camera = camera.world_from_camera(head_position, head_rotation)
    expected = make_transform(head_rotation, head_position) @ camera.head_from_camera()
    np.testing.assert_allclose(world_from_camera, expected)
    # A point fixed in the head frame stays fixed in the camera frame.
    point_in_head = np.array([[0.0, 0.0, -0.3]])
    world_point = apply_transform(make_transform(head_rotation[0], head_position[0]), point_in_head)
    np.testing.assert_allclose(apply_transform(invert_transform(world_from_camera[0]), world_point),
                               apply_transform(camera.camera_from_head(), point_in_head), atol=1e-12)


@needs_full_data
def test_default_camera_sees_walks_like_the_real_rig():
    cam = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    mean_poses = np.array([local_poses(path).mean(axis=0) for path in WALKS])
    neck, feet = mean_poses[:, 0], mean_poses[:, [10, 14]]
    neck_distance = np.median(np.linalg.norm(neck, axis=-1))
    neck_angle = np.median(np.degrees(cam.off_axis_angle(neck)))
    feet_angle = np.degrees(cam.off_axis_angle(feet))
    assert 0.25 < neck_distance < 0.31, neck_distance       # the rig: 0.29 m
    assert 48 < neck_angle < 60, neck_angle                  # the rig: 53 deg
    assert np.median(feet_angle) < 12 and feet_angle.max() < 30  # near the axis (28 deg: heads pitched down)
    uv = cam.project(mean_poses)
    assert (uv[:, 0, 1] > cam.cy + 200).all()                 # the neck at the bottom of the image
    assert (uv[:, 1, 0] > uv[:, 4, 0]).all()                  # the wearer's right on the image's right


@needs_full_data
@pytest.mark.slow
def test_joints_project_inside_the_image_circle():
    """Measured: 98.97 % of all joints of all shared clips are in view, and 49 of the 57 clips keep
    >= 99 % each. The 8 others raise their arms above the head (climbing, dance, cartwheel) past
    the lens's 190-degree field of view, where the real rig loses them too; apart from the arms
    (and one arabesque's leg lifted behind, 005_15) every clip stays >= 99 %."""
    cam = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    in_view, total = 0, 0
    for path in find_mocap_files(MOCAP):
        _, valid = cam.project(local_poses(path), return_mask=True)
        in_view, total = in_view + valid.sum(), total + valid.size
        body = np.delete(valid, ARMS, axis=1)
        assert body.mean() >= 0.99 or path.name == "005_15.bvh", (path.name, body.mean())
        assert valid.mean() >= 0.85, (path.name, valid.mean())
    assert in_view / total >= 0.985, in_view / total

import numpy as np
import pytest

from ego_msgs_py.transforms import apply_transform, invert_transform, make_transform, quaternion_to_matrix
from egomocap.headcam import HeadCamera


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


def test_body_points_land_where_the_real_rig_sees_them():
    camera = HeadCamera()
    camera_from_head = camera.camera_from_head()
    neck = apply_transform(camera_from_head, np.array([[-0.03, 0.0, -0.12]]))[0]   # below the skull base
    foot = apply_transform(camera_from_head, np.array([[0.05, 0.1, -1.55]]))[0]
    right_hand = apply_transform(camera_from_head, np.array([[0.25, -0.2, -0.6]]))[0]
    assert neck[1] > 0 and neck[2] > 0          # in front of the lens, toward the image bottom
    assert np.degrees(np.arctan2(np.hypot(foot[0], foot[1]), foot[2])) < 12  # feet near the axis
    assert right_hand[0] > 0                     # the wearer's right on the image's right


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

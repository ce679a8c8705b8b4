import numpy as np

from ego_msgs_py.transforms import (
    apply_transform,
    axis_angle_to_matrix,
    axis_rotation,
    heading_frame,
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    quaternion_to_matrix,
)


def random_quaternions(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_quaternion_matrix_round_trip_including_half_turns():
    q = random_quaternions(2000)
    half_turns = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0.6, 0.8, 0, 0], [0, 0, 0, 1.0]])
    q = np.concatenate([q, half_turns])
    r = quaternion_to_matrix(q)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    back = matrix_to_quaternion(r)
    same_sign = np.where(q[:, 3:] < 0, -q, q)
    # A half turn (w = 0) has two equal answers, q and -q.
    np.testing.assert_allclose(np.abs(np.sum(back * same_sign, -1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(back), r, atol=1e-12)


def test_quaternion_convention_is_x_y_z_w():
    # 90 degrees about z: x axis -> y axis.
    r = quaternion_to_matrix([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_invert_and_apply():
    t = make_transform(quaternion_to_matrix(random_quaternions(5, seed=3)), np.arange(15.0).reshape(5, 3))
    points = np.random.default_rng(4).normal(size=(5, 15, 3))
    moved = apply_transform(t, points)
    np.testing.assert_allclose(apply_transform(invert_transform(t), moved), points, atol=1e-12)
    np.testing.assert_allclose(invert_transform(t) @ t, np.broadcast_to(np.eye(4), t.shape), atol=1e-12)
    np.testing.assert_allclose(moved[2, 7], t[2, :3, :3] @ points[2, 7] + t[2, :3, 3])


def test_axis_rotations_agree_with_axis_angle():
    angles = np.linspace(-3, 3, 7)
    for axis, vector in zip("xyz", np.eye(3)):
        np.testing.assert_allclose(axis_rotation(axis, angles),
                                   axis_angle_to_matrix(np.broadcast_to(vector, (7, 3)), angles), atol=1e-12)
    np.testing.assert_allclose(axis_rotation("z", np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_heading_frame_is_gravity_aligned_and_faces_forward():
    frame = heading_frame(np.array([[0.0, 0.3, 0.1], [-0.3, 0.0, -0.2]]))
    np.testing.assert_allclose(frame[0], np.eye(3), atol=1e-12)           # left along +y: forward is +x
    np.testing.assert_allclose(frame[1][:, 0], [0.0, 1.0, 0.0], atol=1e-12)  # left along -x: forward is +y
    np.testing.assert_allclose(np.linalg.det(frame), 1.0)
    assert not heading_frame(np.array([0.0, 0.0, 1.0])).any()               # a vertical line: no frame


def test_slerp_halfway_and_along_the_shorter_arc():
    from ego_msgs_py.transforms import slerp

    identity = matrix_to_quaternion(np.eye(3))
    quarter = matrix_to_quaternion(axis_rotation("z", np.pi / 2))
    halfway = quaternion_to_matrix(slerp(identity, quarter, 0.5))
    np.testing.assert_allclose(halfway, axis_rotation("z", np.pi / 4), atol=1e-12)
    # -q is the same rotation: the result must not go the long way round.
    np.testing.assert_allclose(quaternion_to_matrix(slerp(identity, -quarter, 0.5)), halfway, atol=1e-12)
    np.testing.assert_allclose(slerp(identity, identity, 0.3), identity, atol=1e-12)

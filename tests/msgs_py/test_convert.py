"""Conversions, each checked after a real CDR round trip through rclpy.serialization."""

import math
import struct

import cv2
import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CompressedImage, Image
from visualization_msgs.msg import Marker, MarkerArray

from ego_msgs_py import convert
from ego_msgs_py.convert import MessageError
from ego_msgs_py.skeleton import DRAW_EDGES
from ego_msgs_py.transforms import make_transform, quaternion_to_matrix


def over_the_wire(msg):
    return deserialize_message(serialize_message(msg), type(msg))


RNG = np.random.default_rng(7)


@pytest.mark.parametrize("encoding, array", [
    ("mono8", RNG.integers(0, 256, (48, 64), dtype=np.uint8)),
    ("rgb8", RNG.integers(0, 256, (48, 64, 3), dtype=np.uint8)),
    ("bgr8", RNG.integers(0, 256, (48, 64, 3), dtype=np.uint8)),
    ("32FC1", RNG.normal(size=(48, 64)).astype(np.float32)),
])
def test_image_round_trip(encoding, array):
    header = convert.make_header(12.5, "ego_fisheye")
    msg = over_the_wire(convert.numpy_to_image(array, encoding, header))
    assert (msg.encoding, msg.height, msg.width) == (encoding, 48, 64)
    assert msg.step == 64 * array.itemsize * (3 if array.ndim == 3 else 1)
    assert msg.header.frame_id == "ego_fisheye" and convert.stamp_to_seconds(msg.header.stamp) == 12.5
    np.testing.assert_array_equal(convert.image_to_numpy(msg), array)


def test_padded_rows_are_skipped():
    image = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    step = 7 * 3 + 11
    padded = np.full((5, step), 0xEE, dtype=np.uint8)
    padded[:, :21] = image.reshape(5, 21)
    msg = Image(height=5, width=7, encoding="bgr8", step=step, data=padded.tobytes())
    np.testing.assert_array_equal(convert.image_to_numpy(over_the_wire(msg)), image)


def test_big_endian_float_image_is_read_in_its_byte_order():
    values = np.array([[1.5, -2.25, 3e-3], [math.pi, 0.0, -1e6]], dtype=np.float32)
    step = 3 * 4 + 4  # one padding float per row
    rows = b"".join(struct.pack(">3f", *row) + b"\x00" * 4 for row in values.tolist())
    msg = Image(height=2, width=3, encoding="32FC1", is_bigendian=1, step=step, data=rows)
    out = convert.image_to_numpy(over_the_wire(msg))
    assert out.dtype == np.float32 and out.dtype.isnative
    np.testing.assert_array_equal(out, values)


@pytest.mark.parametrize("fields, message", [
    (dict(encoding="yuv422", height=2, width=2, step=4, data=bytes(8)),
     r"image encoding 'yuv422' is not supported \(expected one of mono8, rgb8, bgr8, 32FC1\)"),
    (dict(encoding="rgb8", height=2, width=4, step=8, data=bytes(16)),
     r"image step 8 is smaller than width 4 x 3 bytes per pixel \(12\) for rgb8"),
    (dict(encoding="mono8", height=3, width=4, step=4, data=bytes(11)),
     r"image data has 11 bytes, expected step 4 x height 3 = 12"),
    (dict(encoding="mono8", height=3, width=4, step=4, data=bytes(13)),
     r"image data has 13 bytes, expected step 4 x height 3 = 12"),
    (dict(encoding="32FC1", height=1, width=2, step=10, data=bytes(10)),
     r"image step 10 is not a multiple of the 32FC1 sample size"),
    (dict(encoding="mono8", height=0, width=4, step=4, data=b""), r"image size 4x0 is empty"),
])
def test_inconsistent_image_is_a_clear_error(fields, message):
    with pytest.raises(MessageError, match=message):
        convert.image_to_numpy(over_the_wire(Image(**fields)))


def test_numpy_to_image_checks_shape_and_dtype():
    with pytest.raises(MessageError, match=r"array of shape \(4, 4\) cannot be a rgb8 image \(expected \(H, W, 3\)\)"):
        convert.numpy_to_image(np.zeros((4, 4), np.uint8), "rgb8")
    with pytest.raises(MessageError, match=r"array of dtype float64 cannot be a 32FC1 image \(expected float32\)"):
        convert.numpy_to_image(np.zeros((4, 4)), "32FC1")
    with pytest.raises(MessageError, match=r"image encoding 'rgba8' is not supported"):
        convert.numpy_to_image(np.zeros((4, 4, 4), np.uint8), "rgba8")


def test_compressed_png_is_lossless_and_jpeg_close():
    bgr = np.zeros((64, 80, 3), np.uint8)
    bgr[:, :40] = (255, 0, 0)  # blue left half, red right half in BGR
    bgr[:, 40:] = (0, 0, 255)
    png = over_the_wire(convert.numpy_to_compressed(bgr, "png"))
    np.testing.assert_array_equal(convert.compressed_to_numpy(png, "bgr8"), bgr)
    np.testing.assert_array_equal(convert.compressed_to_numpy(png, "rgb8"), bgr[..., ::-1])
    assert convert.compressed_to_numpy(png, "mono8").shape == (64, 80)

    jpeg = over_the_wire(convert.numpy_to_compressed(bgr, "jpeg", quality=95))
    assert jpeg.format == "jpeg"
    decoded = convert.compressed_to_numpy(jpeg).astype(int)
    assert np.abs(decoded - bgr).mean() < 3


def test_compressed_from_a_driver_format_string():
    ok, buffer = cv2.imencode(".jpg", np.full((8, 8, 3), 128, np.uint8))
    msg = CompressedImage(format="bgr8; jpeg compressed bgr8", data=buffer.tobytes())  # image_transport's form
    assert convert.compressed_to_numpy(over_the_wire(msg)).shape == (8, 8, 3)


def test_bad_compressed_images():
    with pytest.raises(MessageError, match=r"compressed image format 'tiff' is not supported \(expected jpeg or png\)"):
        convert.compressed_to_numpy(CompressedImage(format="tiff", data=b"II*\x00"))
    with pytest.raises(MessageError, match=r"compressed image data \(9 bytes, format 'jpeg'\) cannot be decoded"):
        convert.compressed_to_numpy(CompressedImage(format="jpeg", data=b"not jpeg!"))
    with pytest.raises(MessageError, match=r"cannot decode a compressed image to '32FC1'"):
        convert.compressed_to_numpy(CompressedImage(format="png", data=b""), "32FC1")


def test_heatmaps_round_trip_stacked_vertically():
    heatmaps = RNG.random((15, 64, 64)).astype(np.float32)
    msg = over_the_wire(convert.heatmaps_to_image(heatmaps, convert.make_header(1.0, "ego_fisheye")))
    assert (msg.encoding, msg.height, msg.width) == ("32FC1", 15 * 64, 64)
    np.testing.assert_array_equal(convert.image_to_numpy(msg)[64 * 3: 64 * 4], heatmaps[3])  # the layout of docs/reference.md
    np.testing.assert_array_equal(convert.image_to_heatmaps(msg), heatmaps)


def test_bad_heatmap_images():
    with pytest.raises(MessageError, match=r"heatmap image height 100 is not a multiple of 15 joints"):
        convert.image_to_heatmaps(convert.numpy_to_image(np.zeros((100, 64), np.float32), "32FC1"))
    with pytest.raises(MessageError, match=r"heatmap image encoding is 'mono8', expected 32FC1"):
        convert.image_to_heatmaps(convert.numpy_to_image(np.zeros((15, 4), np.uint8), "mono8"))
    with pytest.raises(MessageError, match=r"heatmaps must have shape \(joints, H, W\)"):
        convert.heatmaps_to_image(np.zeros((15, 64)))


def test_joints_pose_array_round_trip():
    joints = RNG.normal(size=(15, 3))
    msg = over_the_wire(convert.joints_to_pose_array(joints, convert.make_header(3.0, "world")))
    assert len(msg.poses) == 15 and msg.poses[4].orientation.w == 1.0
    np.testing.assert_array_equal(convert.pose_array_to_joints(msg), joints)
    with pytest.raises(MessageError, match=r"pose array has 14 poses, expected 15 joints"):
        convert.pose_array_to_joints(convert.joints_to_pose_array(joints[:14]))
    with pytest.raises(MessageError, match=r"joints must have shape \(J, 3\)"):
        convert.joints_to_pose_array(joints[:, :2])


def test_pose_array_orientations_and_the_joint_point_cloud_round_trip():
    rng = np.random.default_rng(3)
    joints, confidence = rng.normal(size=(15, 3)), rng.uniform(size=15)
    q = rng.normal(size=(15, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[4] = np.nan  # no orientation: the identity
    header = convert.make_header(12.5, "world")
    msg = deserialize_message(serialize_message(convert.joints_to_pose_array(joints, header, q)), type(
        convert.joints_to_pose_array(joints)))
    np.testing.assert_array_equal(convert.pose_array_to_joints(msg), joints)
    back = convert.pose_array_to_orientations(msg)
    np.testing.assert_array_equal(back[np.arange(15) != 4], q[np.arange(15) != 4])
    np.testing.assert_array_equal(back[4], [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(MessageError, match=r"orientations must have shape \(15, 4\)"):
        convert.joints_to_pose_array(joints, header, q[:, :3])

    cloud = convert.joints_to_point_cloud(joints, confidence, header)
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "confidence", "joint"]
    assert (cloud.width, cloud.height, cloud.point_step, cloud.header.frame_id) == (15, 1, 20, "world")
    cloud = deserialize_message(serialize_message(cloud), type(cloud))
    xyz, conf, index = convert.point_cloud_to_joints(cloud)
    np.testing.assert_allclose(xyz, joints, atol=1e-6)
    np.testing.assert_allclose(conf, confidence, atol=1e-7)
    np.testing.assert_array_equal(index, np.arange(15))
    empty = convert.joints_to_point_cloud(np.full((15, 3), np.nan), confidence, header)
    assert empty.width == 0 and len(convert.point_cloud_to_joints(empty)[0]) == 0
    cloud.fields = cloud.fields[:4]
    with pytest.raises(MessageError, match="are not the joint cloud's"):
        convert.point_cloud_to_joints(cloud)
    with pytest.raises(MessageError, match=r"confidence must have shape \(15,\)"):
        convert.joints_to_point_cloud(joints, confidence[:3])


def test_marker_array_spheres_bones_and_confidence_colours():
    joints = RNG.normal(size=(15, 3))
    confidence = np.linspace(0, 1, 15)
    msg = over_the_wire(convert.joints_to_marker_array(joints, convert.make_header(2.0, "world"), confidence))
    assert isinstance(msg, MarkerArray) and len(msg.markers) == 2
    spheres, bones = msg.markers
    assert (spheres.type, bones.type) == (Marker.SPHERE_LIST, Marker.LINE_LIST)
    assert spheres.header.frame_id == "world" and spheres.id != bones.id
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in spheres.points], joints)
    assert len(bones.points) == 2 * len(DRAW_EDGES) == len(bones.colors)
    a, b = DRAW_EDGES[5]
    assert (bones.points[10].x, bones.points[11].x) == (joints[a, 0], joints[b, 0])
    low, high = spheres.colors[0], spheres.colors[14]
    assert (low.r, low.g) == (1.0, 0.0) and (high.r, high.g) == (0.0, 1.0)
    assert bones.colors[10].g == pytest.approx(2 * min(confidence[a], confidence[b]), abs=1e-6)
    with pytest.raises(MessageError, match=r"confidence must have shape \(15,\)"):
        convert.joints_to_marker_array(joints, None, np.ones(3))
    with pytest.raises(MessageError, match=r"joints must have shape \(15, 3\)"):
        convert.joints_to_marker_array(joints[:3], None)


def test_odometry_and_pose_stamped_to_camera_to_world():
    q = np.array([0.1, -0.4, 0.3, 0.8])
    q /= np.linalg.norm(q)
    expected = make_transform(quaternion_to_matrix(q), [1.0, -2.0, 1.6])
    odom = over_the_wire(convert.matrix_to_odometry(expected, convert.make_header(5.0, "world"), "ego_fisheye"))
    assert odom.child_frame_id == "ego_fisheye"
    np.testing.assert_allclose(convert.odometry_to_matrix(odom), expected, atol=1e-12)

    stamped = PoseStamped()
    stamped.pose = convert.matrix_to_pose(expected)
    np.testing.assert_allclose(convert.pose_stamped_to_matrix(over_the_wire(stamped)), expected, atol=1e-12)

    # A driver's quaternion that is not quite unit length is normalised.
    odom.pose.pose.orientation.w *= 1.001
    rotation = convert.odometry_to_matrix(odom)[:3, :3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)


def test_bad_odometry_is_a_clear_error():
    odom = Odometry()
    odom.pose.pose.orientation.w = 0.0  # the message default is the identity
    with pytest.raises(MessageError, match=r"pose orientation \(0\.0, 0\.0, 0\.0, 0\.0\) is not a valid quaternion"):
        convert.odometry_to_matrix(odom)
    odom.pose.pose.orientation.w = 1.0
    odom.pose.pose.position.y = float("nan")
    with pytest.raises(MessageError, match=r"pose position \(0\.0, nan, 0\.0\) is not finite"):
        convert.odometry_to_matrix(over_the_wire(odom))
    with pytest.raises(MessageError, match=r"transform must be a finite 4x4 matrix"):
        convert.matrix_to_pose(np.eye(3))


def test_stamps_and_seconds():
    for seconds in (0.0, 1.0, 1.04, 1797124316.123456789, 0.9999999999):
        stamp = convert.seconds_to_stamp(seconds)
        assert 0 <= stamp.nanosec < 1_000_000_000
        assert convert.stamp_to_seconds(stamp) == pytest.approx(seconds, abs=1e-9 * max(1.0, seconds / 1e8))
    assert (convert.seconds_to_stamp(0.9999999999).sec, convert.seconds_to_stamp(0.9999999999).nanosec) == (1, 0)
    with pytest.raises(MessageError, match=r"stamp: seconds must be finite and non-negative, got -1"):
        convert.seconds_to_stamp(-1)


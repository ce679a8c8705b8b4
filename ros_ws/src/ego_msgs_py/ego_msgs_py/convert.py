"""Conversions between numpy arrays and the ROS 2 messages of the graph.

cv_bridge is not installable from PyPI, so image conversion is ours. Every function raises
:class:`MessageError` (a ValueError) naming the field that is wrong, so that a node can log it and
carry on.
"""

import sys

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ego_msgs_py.skeleton import DRAW_EDGES, NUM_JOINTS
from ego_msgs_py.transforms import make_transform, matrix_to_quaternion, quaternion_to_matrix


class MessageError(ValueError):
    """A message whose fields are inconsistent or unsupported."""


# encoding -> (numpy dtype, channels)
IMAGE_ENCODINGS = {
    "mono8": (np.dtype(np.uint8), 1),
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "32FC1": (np.dtype(np.float32), 1),
}

_HOST_BIG_ENDIAN = sys.byteorder == "big"


# ------------------------------------------------------------------------------------- time

def stamp_to_seconds(stamp):
    """builtin_interfaces/Time -> float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def seconds_to_stamp(seconds):
    """float seconds (>= 0) -> builtin_interfaces/Time, rounded to the nearest nanosecond."""
    if not np.isfinite(seconds) or seconds < 0:
        raise MessageError(f"stamp: seconds must be finite and non-negative, got {seconds}")
    total = int(round(seconds * 1e9))
    return Time(sec=total // 1_000_000_000, nanosec=total % 1_000_000_000)


def make_header(seconds, frame_id):
    return Header(stamp=seconds_to_stamp(seconds), frame_id=frame_id)


# ------------------------------------------------------------------------------------- images

def image_to_numpy(msg):
    """sensor_msgs/Image -> array: (H, W) for mono8 and 32FC1, (H, W, 3) for rgb8 and bgr8.

    Rows padded beyond ``width`` (``step`` larger than a packed row) are skipped, and 32FC1 data
    of the other byte order is converted. The result is a read-only view where no copy is needed.
    """
    if msg.encoding not in IMAGE_ENCODINGS:
        raise MessageError(
            f"image encoding '{msg.encoding}' is not supported (expected one of "
            f"{', '.join(IMAGE_ENCODINGS)})")
    dtype, channels = IMAGE_ENCODINGS[msg.encoding]
    if msg.height == 0 or msg.width == 0:
        raise MessageError(f"image size {msg.width}x{msg.height} is empty")
    row_bytes = msg.width * channels * dtype.itemsize
    if msg.step < row_bytes:
        raise MessageError(
            f"image step {msg.step} is smaller than width {msg.width} x {channels * dtype.itemsize} "
            f"bytes per pixel ({row_bytes}) for {msg.encoding}")
    if msg.step % dtype.itemsize:
        raise MessageError(f"image step {msg.step} is not a multiple of the {msg.encoding} sample size")
    expected = msg.step * msg.height
    if len(msg.data) != expected:
        raise MessageError(
            f"image data has {len(msg.data)} bytes, expected step {msg.step} x height "
            f"{msg.height} = {expected}")
    byte_order = ">" if msg.is_bigendian else "<"
    raw = np.frombuffer(msg.data, dtype=dtype.newbyteorder(byte_order) if dtype.itemsize > 1 else dtype)
    rows = raw.reshape(msg.height, msg.step // dtype.itemsize)[:, : msg.width * channels]
    if dtype.itemsize > 1 and bool(msg.is_bigendian) != _HOST_BIG_ENDIAN:
        rows = rows.astype(dtype)  # native byte order for downstream maths
    return rows.reshape(msg.height, msg.width, channels) if channels > 1 else rows


def numpy_to_image(array, encoding, header=None):
    """Array -> sensor_msgs/Image, packed rows, host byte order."""
    if encoding not in IMAGE_ENCODINGS:
        raise MessageError(
            f"image encoding '{encoding}' is not supported (expected one of {', '.join(IMAGE_ENCODINGS)})")
    dtype, channels = IMAGE_ENCODINGS[encoding]
    array = np.asarray(array)
    expected_ndim = 2 if channels == 1 else 3
    if array.ndim != expected_ndim or (channels > 1 and array.shape[2] != channels):
        raise MessageError(
            f"array of shape {array.shape} cannot be a {encoding} image "
            f"(expected {'(H, W)' if channels == 1 else '(H, W, 3)'})")
    if array.dtype != dtype:
        raise MessageError(f"array of dtype {array.dtype} cannot be a {encoding} image (expected {dtype})")
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(array.shape[0]), int(array.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = int(_HOST_BIG_ENDIAN and dtype.itemsize > 1)
    msg.step = msg.width * channels * dtype.itemsize
    msg.data = np.ascontiguousarray(array).tobytes()
    return msg


def compressed_to_numpy(msg, encoding="bgr8"):
    """sensor_msgs/CompressedImage (jpeg or png) -> array in ``encoding`` (bgr8, rgb8 or mono8)."""
    import cv2

    fmt = msg.format.lower()
    if "jpeg" not in fmt and "jpg" not in fmt and "png" not in fmt:
        raise MessageError(f"compressed image format '{msg.format}' is not supported (expected jpeg or png)")
    if encoding not in ("bgr8", "rgb8", "mono8"):
        raise MessageError(f"cannot decode a compressed image to '{encoding}' (expected bgr8, rgb8 or mono8)")
    flag = cv2.IMREAD_GRAYSCALE if encoding == "mono8" else cv2.IMREAD_COLOR
    image = cv2.imdecode(np.frombuffer(msg.data, dtype=np.uint8), flag)
    if image is None:
        raise MessageError(f"compressed image data ({len(msg.data)} bytes, format '{msg.format}') cannot be decoded")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if encoding == "rgb8" else image


def numpy_to_compressed(array, fmt="jpeg", header=None, quality=90):
    """(H, W) mono or (H, W, 3) BGR uint8 array -> sensor_msgs/CompressedImage (jpeg or png)."""
    import cv2

    if fmt not in ("jpeg", "png"):
        raise MessageError(f"compressed image format '{fmt}' is not supported (expected jpeg or png)")
    array = np.asarray(array)
    if array.dtype != np.uint8 or array.ndim not in (2, 3):
        raise MessageError(f"array of shape {array.shape} and dtype {array.dtype} cannot be compressed")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else []
    ok, buffer = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", array, params)
    if not ok:
        raise MessageError(f"OpenCV could not encode the image as {fmt}")
    msg = CompressedImage()
    if header is not None:
        msg.header = header
    msg.format = fmt
    msg.data = buffer.tobytes()
    return msg


# ------------------------------------------------------------------------------------- camera info

def camera_info_to_camera(msg):
    """A sensor_msgs/CameraInfo (``equidistant``: Kannala-Brandt k1..k4) -> its camera model;
    MessageError naming the field at fault."""
    from ego_msgs_py.calibration_files import camera_from_camera_info_fields
    from ego_msgs_py.fisheye import CalibrationError

    try:
        return camera_from_camera_info_fields(msg.width, msg.height, msg.distortion_model, list(msg.d), list(msg.k),
                                              name=msg.header.frame_id)
    except CalibrationError as err:
        raise MessageError(str(err)) from None


def camera_to_camera_info(camera, header=None):
    """A camera model -> sensor_msgs/CameraInfo ``equidistant`` (a lens of another model as its
    Kannala-Brandt fit: ``ego_msgs_py.calibration_files.camera_info_fields``)."""
    from ego_msgs_py.calibration_files import camera_info_fields

    fields = camera_info_fields(camera)
    msg = CameraInfo(width=fields["width"], height=fields["height"], distortion_model=fields["distortion_model"],
                     **{key: np.asarray(fields[key], np.float64).ravel().tolist() for key in "dkrp"})
    if header is not None:
        msg.header = header
    return msg


# ------------------------------------------------------------------------------------- heatmaps

def heatmaps_to_image(heatmaps, header=None):
    """(J, H, W) heatmaps -> one 32FC1 Image of height J*H and width W (joints stacked vertically)."""
    heatmaps = np.asarray(heatmaps)
    if heatmaps.ndim != 3:
        raise MessageError(f"heatmaps must have shape (joints, H, W), got {heatmaps.shape}")
    joints, height, width = heatmaps.shape
    return numpy_to_image(heatmaps.astype(np.float32, copy=False).reshape(joints * height, width),
                          "32FC1", header)


def image_to_heatmaps(msg, num_joints=NUM_JOINTS):
    """A stacked 32FC1 heatmap Image -> (num_joints, H, W) float32."""
    if msg.encoding != "32FC1":
        raise MessageError(f"heatmap image encoding is '{msg.encoding}', expected 32FC1")
    stacked = image_to_numpy(msg)
    if stacked.shape[0] % num_joints:
        raise MessageError(f"heatmap image height {stacked.shape[0]} is not a multiple of {num_joints} joints")
    return stacked.reshape(num_joints, stacked.shape[0] // num_joints, stacked.shape[1])


# ------------------------------------------------------------------------------------- poses

def joints_to_pose_array(joints, header=None, orientations=None):
    """(J, 3) joint positions in metres and (J, 4) orientations (x, y, z, w) -> PoseArray; the
    identity where no orientation is given or it is not finite."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 2 or joints.shape[1] != 3:
        raise MessageError(f"joints must have shape (J, 3), got {joints.shape}")
    if orientations is None:
        orientations = np.tile([0.0, 0.0, 0.0, 1.0], (len(joints), 1))
    orientations = np.asarray(orientations, dtype=np.float64)
    if orientations.shape != (len(joints), 4):
        raise MessageError(f"orientations must have shape ({len(joints)}, 4), got {orientations.shape}")
    orientations = np.where(np.isfinite(orientations).all(axis=1, keepdims=True), orientations, [0.0, 0.0, 0.0, 1.0])
    msg = PoseArray()
    if header is not None:
        msg.header = header
    poses = []
    for (x, y, z), (qx, qy, qz, qw) in zip(joints.tolist(), orientations.tolist()):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = x, y, z
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = qx, qy, qz, qw
        poses.append(pose)
    msg.poses = poses
    return msg


def pose_array_to_joints(msg, num_joints=NUM_JOINTS):
    """PoseArray -> (J, 3) positions; the pose count must be ``num_joints`` (None: any)."""
    if num_joints is not None and len(msg.poses) != num_joints:
        raise MessageError(f"pose array has {len(msg.poses)} poses, expected {num_joints} joints")
    return np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses], dtype=np.float64)


def pose_array_to_orientations(msg):
    """PoseArray -> (J, 4) orientations (x, y, z, w)."""
    return np.array([[p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w] for p in msg.poses],
                    dtype=np.float64)


# One point per joint: position (m), confidence, and the joint's index in skeleton.JOINT_NAMES.
JOINT_CLOUD_DTYPE = np.dtype({"names": ["x", "y", "z", "confidence", "joint"],
                              "formats": ["<f4", "<f4", "<f4", "<f4", "u1"],
                              "offsets": [0, 4, 8, 12, 16], "itemsize": 20})
_POINT_FIELD_TYPES = {np.dtype("<f4"): PointField.FLOAT32, np.dtype("u1"): PointField.UINT8}


def joints_to_point_cloud(joints, confidence, header=None):
    """(J, 3) joints and (J,) confidences -> PointCloud2 of J points (JOINT_CLOUD_DTYPE); no
    points when a joint is not finite (a frame without a world pose)."""
    joints = np.asarray(joints, dtype=np.float64)
    confidence = np.asarray(confidence, dtype=np.float64)
    if joints.ndim != 2 or joints.shape[1] != 3:
        raise MessageError(f"joints must have shape (J, 3), got {joints.shape}")
    if confidence.shape != (len(joints),):
        raise MessageError(f"confidence must have shape ({len(joints)},), got {confidence.shape}")
    points = np.zeros(len(joints) if np.isfinite(joints).all() else 0, JOINT_CLOUD_DTYPE)
    if len(points):
        points["x"], points["y"], points["z"] = joints.T
        points["confidence"] = confidence
        points["joint"] = np.arange(len(joints))
    msg = PointCloud2(height=1, width=len(points), is_bigendian=False, point_step=JOINT_CLOUD_DTYPE.itemsize,
                      row_step=JOINT_CLOUD_DTYPE.itemsize * len(points), is_dense=True)
    if header is not None:
        msg.header = header
    msg.fields = [PointField(name=name, offset=JOINT_CLOUD_DTYPE.fields[name][1],
                             datatype=_POINT_FIELD_TYPES[JOINT_CLOUD_DTYPE.fields[name][0]], count=1)
                  for name in JOINT_CLOUD_DTYPE.names]
    msg.data = points.tobytes()
    return msg


def point_cloud_to_joints(msg):
    """PointCloud2 of :func:`joints_to_point_cloud` -> (joints (N, 3), confidence (N,), joint index (N,))."""
    fields = [(f.name, f.offset, f.datatype) for f in msg.fields]
    expected = [(name, JOINT_CLOUD_DTYPE.fields[name][1], _POINT_FIELD_TYPES[JOINT_CLOUD_DTYPE.fields[name][0]])
                for name in JOINT_CLOUD_DTYPE.names]
    if fields != expected or msg.point_step != JOINT_CLOUD_DTYPE.itemsize or msg.is_bigendian:
        raise MessageError(f"point cloud fields {fields} (point_step {msg.point_step}) are not the joint cloud's "
                           f"{expected} (point_step {JOINT_CLOUD_DTYPE.itemsize}, little endian)")
    count = msg.width * msg.height
    if len(msg.data) != count * msg.point_step:
        raise MessageError(f"point cloud data has {len(msg.data)} bytes, expected {count} x {msg.point_step}")
    points = np.frombuffer(bytes(msg.data), JOINT_CLOUD_DTYPE, count)
    return (np.stack([points["x"], points["y"], points["z"]], axis=-1).astype(np.float64),
            points["confidence"].astype(np.float64), points["joint"].astype(np.int64))


def pose_to_matrix(pose):
    """geometry_msgs/Pose -> 4x4 transform."""
    position = (pose.position.x, pose.position.y, pose.position.z)
    q = (pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w)
    if not np.all(np.isfinite(position)):
        raise MessageError(f"pose position {position} is not finite")
    try:
        rotation = quaternion_to_matrix(q)
    except ValueError:
        raise MessageError(f"pose orientation {q} is not a valid quaternion (non-finite or zero)") from None
    return make_transform(rotation, position)


def matrix_to_pose(transform):
    """4x4 rigid transform -> geometry_msgs/Pose."""
    transform = np.asarray(transform, dtype=np.float64)
    if transform.shape != (4, 4) or not np.all(np.isfinite(transform)):
        raise MessageError(f"transform must be a finite 4x4 matrix, got shape {transform.shape}")
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = transform[:3, 3].tolist()
    q = matrix_to_quaternion(transform[:3, :3]).tolist()
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
    return pose


def odometry_to_matrix(msg):
    """nav_msgs/Odometry -> 4x4 camera-to-world (the pose of child_frame_id in header.frame_id)."""
    return pose_to_matrix(msg.pose.pose)


def pose_stamped_to_matrix(msg):
    """geometry_msgs/PoseStamped -> 4x4 camera-to-world."""
    return pose_to_matrix(msg.pose)


def matrix_to_odometry(transform, header=None, child_frame_id=""):
    """4x4 camera-to-world -> nav_msgs/Odometry (twist left zero)."""
    msg = Odometry()
    if header is not None:
        msg.header = header
    msg.child_frame_id = child_frame_id
    msg.pose.pose = matrix_to_pose(transform)
    return msg


# ------------------------------------------------------------------------------------- markers

def diagnostics_figures(msg):
    """A DiagnosticArray -> {status name: {key: float}}; values that are not numbers are left out."""
    figures = {}
    for status in msg.status:
        numbers = {}
        for kv in status.values:
            try:
                numbers[kv.key] = float(kv.value)
            except ValueError:
                continue
        figures[status.name] = numbers
    return figures


def confidence_color(confidence, alpha=1.0):
    """Confidence in [0, 1] -> ColorRGBA from red (0) through yellow to green (1)."""
    c = float(np.clip(confidence, 0.0, 1.0)) if np.isfinite(confidence) else 0.0
    return ColorRGBA(r=min(1.0, 2.0 * (1.0 - c)), g=min(1.0, 2.0 * c), b=0.0, a=float(alpha))


def joints_to_marker_array(joints, header, confidence=None, namespace="ego_skeleton",
                           joint_radius=0.04, bone_width=0.02):
    """(15, 3) joints -> MarkerArray: a SPHERE_LIST of joints and a LINE_LIST of bones.

    Each joint is coloured by its confidence (red low, green high; all green when none is given),
    and each bone by the lower confidence of its two ends. Marker ids are fixed, so a new array
    replaces the previous skeleton in RViz / Foxglove.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if joints.shape != (NUM_JOINTS, 3):
        raise MessageError(f"joints must have shape ({NUM_JOINTS}, 3), got {joints.shape}")
    if confidence is None:
        confidence = np.ones(NUM_JOINTS)
    confidence = np.asarray(confidence, dtype=np.float64)
    if confidence.shape != (NUM_JOINTS,):
        raise MessageError(f"confidence must have shape ({NUM_JOINTS},), got {confidence.shape}")
    points = [Point(x=x, y=y, z=z) for x, y, z in joints.tolist()]
    joint_colors = [confidence_color(c) for c in confidence]

    spheres = Marker(header=header, ns=namespace, id=0, type=Marker.SPHERE_LIST, action=Marker.ADD)
    spheres.pose.orientation.w = 1.0
    spheres.scale.x = spheres.scale.y = spheres.scale.z = float(joint_radius) * 2.0
    spheres.points = points
    spheres.colors = joint_colors

    bones = Marker(header=header, ns=namespace, id=1, type=Marker.LINE_LIST, action=Marker.ADD)
    bones.pose.orientation.w = 1.0
    bones.scale.x = float(bone_width)
    bones.points = [points[j] for edge in DRAW_EDGES for j in edge]
    bones.colors = [confidence_color(min(confidence[a], confidence[b]))
                    for a, b in DRAW_EDGES for _ in range(2)]
    return MarkerArray(markers=[spheres, bones])

"""``bag make``: one mocap clip -> the bag a live run of the node graph needs (fisheye images,
simulated SLAM odometry, ground truth), with exactly the inputs the offline benchmark builds for
that clip, so that the live output can be compared with the offline one.

Per frame i, stamped ``BAG_T0_NS + i * 40 ms`` (a fixed start, so the same command makes the same
bag): the simulated SLAM odometry (none where SLAM lost tracking), the fisheye image and the
ground-truth joints. Each image is the eval's render at the network crop
(:func:`egomocap.eval.inputs.rendered_crops`), upscaled by nearest neighbour and placed at the crop
in a black full-size frame (:func:`fisheye_frame`): the estimator's own preprocessing (crop,
``cv2.INTER_AREA`` resize by an integer factor) averages identical pixels and gives back the render
bit for bit. Rendering full 1280x1024 frames would cost far more, and the network would still
see only their resized crop. PNG keeps the frames lossless, so the live estimates equal the
offline ones."""

import json
import shutil
import subprocess
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import metadata as package_metadata
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer

from egomocap.bags.reading import BAG_VERSION, METADATA_KEY, STORAGES, _typestore
from egomocap.data.paths import REPOSITORY, default_calibration
from egomocap.eval.inputs import egocentric_trajectory, full_frames, rendered_crops
from egomocap.render.sequences import DEFAULT_RENDERER
from egomocap.synth.dataset import FPS

BAG_T0_NS = 1_700_000_000 * 10**9  # stamp of frame 0 of every made bag
FRAME_NS = int(round(1e9 / FPS))


IMAGE_KINDS = ("png", "raw")
# image_transport's format string: an rgb8 image, PNG-compressed from OpenCV's bgr8 order.
PNG_FORMAT = "rgb8; png compressed bgr8"
# Lossless whatever the settings. Each row of an upscaled frame repeats the one above, which the
# "up" filter turns into zeros, so the fastest level compresses these frames about as well as any.
PNG_LEVEL = 1


def fisheye_frame(crop_image, crop):
    """A render at the network crop ``crop`` ((S, S, 3) uint8, S = crop.input_size) -> the full
    fisheye frame whose crop is its nearest-neighbour upscale, black elsewhere: the estimator's
    preprocessing (crop, INTER_AREA resize) returns ``crop_image`` exactly."""
    import cv2

    if crop.crop_size % crop.input_size:
        raise ValueError(f"crop of {crop.crop_size} px is not a whole multiple of the network input {crop.input_size}")
    frame = np.zeros((crop.image_height, crop.image_width) + crop_image.shape[2:], np.uint8)
    x0, y0 = crop.origin.astype(int)
    size = crop.crop_size
    # An integer upscale: every output pixel (x, y) takes source pixel (x // factor, y // factor).
    frame[y0:y0 + size, x0:x0 + size] = cv2.resize(crop_image, (size, size), interpolation=cv2.INTER_NEAREST_EXACT)
    return frame


def _header(stamp_ns, frame_id):
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header

    return Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame_id)


def _cdr(msg, msgtype):
    """The CDR bytes of an rclpy message, its alignment padding zeroed: rclpy's serializer leaves
    whatever memory held there, and a made bag should be the same byte for byte each time."""
    from rclpy.serialization import serialize_message

    store = _typestore()
    data = bytes(store.serialize_cdr(store.deserialize_cdr(serialize_message(msg), msgtype), msgtype))
    # rosbags ends a message at its last byte (CameraInfo: at its closing bool); DDS carries it
    # padded to 4 bytes, so a recording of the played bag holds it so: pad as that, with zeros.
    return data + bytes(-len(data) % 4)


def _image_cdr(crop_image, crop, kind, stamp_ns):
    """The CDR bytes of one frame's image message (runs in the encoding threads); ``crop`` None:
    ``crop_image`` is the full frame already."""
    import cv2
    from sensor_msgs.msg import CompressedImage

    from ego_msgs_py import convert, topics

    frame = crop_image if crop is None else fisheye_frame(crop_image, crop)
    header = _header(stamp_ns, topics.CAMERA_FRAME)
    if kind == "raw":
        return _cdr(convert.numpy_to_image(frame, "rgb8", header), "sensor_msgs/msg/Image")
    ok, png = cv2.imencode(".png", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP])
    if not ok:
        raise ValueError(f"OpenCV could not PNG-encode the frame stamped {stamp_ns} ns")
    return _cdr(CompressedImage(header=header, format=PNG_FORMAT, data=png.tobytes()), "sensor_msgs/msg/CompressedImage")


def _version():
    """egomocap's version and, from a git checkout, its commit."""
    try:
        version = package_metadata.version("egomocap")
    except package_metadata.PackageNotFoundError:
        version = None
    try:
        commit = subprocess.run(["git", "-C", str(REPOSITORY), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.TimeoutExpired):
        commit = None
    return version, commit


@dataclass
class MakeSummary:
    path: Path
    frames: int
    messages: int
    duration_s: float
    size_bytes: int
    seconds: float  # wall time of the make

    def line(self):
        return (f"bag make: {self.path}: {self.frames} frames, {self.duration_s:.2f} s of data, {self.messages} messages, "
                f"{self.size_bytes / 1e6:.1f} MB, made in {self.seconds:.1f} s")


def make_bag(mocap, out, calibration=None, max_frames=None, storage="sqlite3", images="png", seed=0, model="shipped",
             renderer=DEFAULT_RENDERER, environments=None):
    """Write the bag of one mocap clip (module docstring) to ``out``, which must not exist; the
    first ``max_frames`` frames (default all); ``environments``: a folder of panoramas the clip
    may be set in (None: a procedural room). Written under a temporary name and renamed when
    complete, so a failed make leaves nothing. Returns a :class:`MakeSummary`."""
    from ego_msgs_py import convert, topics
    from ego_msgs_py.fisheye import load_camera
    from ego_pose_estimator.estimator import load_estimator
    began = time.perf_counter()
    out, mocap = Path(out), Path(mocap)
    if out.exists() or out.is_symlink():
        raise ValueError(f"--out {out}: exists already (bag make does not overwrite)")
    if storage not in STORAGES:
        raise ValueError(f"--storage must be one of {', '.join(STORAGES)} (got {storage!r})")
    if images not in IMAGE_KINDS:
        raise ValueError(f"--images must be one of {', '.join(IMAGE_KINDS)} (got {images!r})")
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"the bag needs at least one frame (got {max_frames})")
    if not mocap.is_file():
        raise ValueError(f"--mocap {mocap}: no such file")
    calibration = Path(calibration) if calibration else default_calibration()
    if not calibration.is_file():
        raise ValueError(f"calibration {calibration}: no such file")
    camera = load_camera(calibration)
    estimator = load_estimator(model, camera)
    # A camera other than the model's is rendered at its full resolution, as it would record, for
    # the estimator to map into the model's; the training camera at the crop, as the eval renders it.
    full = estimator.input_remap is not None
    if full and renderer != "mesh":
        raise ValueError(f"calibration {calibration}: a camera other than the model's is rendered at full resolution, "
                         "which the mesh renderer does (--renderer mesh)")
    crop = None if full else estimator.crop
    camera_info = convert.camera_to_camera_info(camera)  # an OCamCalib lens as its Kannala-Brandt fit

    if environments and renderer != "mesh":
        raise ValueError("--environments are drawn by the mesh renderer; pass --environments none with "
                         "--renderer capsules")
    clip = egocentric_trajectory(mocap, seed, max_frames=max_frames, renderer=renderer,
                                 environments=environments)  # as `egomocap eval`
    local, joints, slam = clip.local, clip.gt_global, clip.slam
    image_topic, image_type = ((topics.IMAGE_COMPRESSED, "sensor_msgs/msg/CompressedImage") if images == "png"
                               else (topics.IMAGE_RAW, "sensor_msgs/msg/Image"))

    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))  # same file system
    try:
        with Writer(staging / out.name, version=BAG_VERSION, storage_plugin=STORAGES[storage]) as writer:
            odometry = writer.add_connection(topics.CAMERA_ODOM, "nav_msgs/msg/Odometry", typestore=_typestore())
            image = writer.add_connection(image_topic, image_type, typestore=_typestore())
            info = writer.add_connection(topics.CAMERA_INFO, "sensor_msgs/msg/CameraInfo", typestore=_typestore())
            truth = writer.add_connection(topics.GT_GLOBAL_POSE, "geometry_msgs/msg/PoseArray", typestore=_typestore())

            def write_frame(index, image_cdr):
                stamp = BAG_T0_NS + index * FRAME_NS
                world = _header(stamp, topics.WORLD_FRAME)
                if slam.tracked[index]:  # odometry first, so a live optimiser has the pose when the image comes
                    writer.write(odometry, stamp, _cdr(convert.matrix_to_odometry(
                        slam.cam_to_world[index], world, child_frame_id=topics.CAMERA_FRAME), odometry.msgtype))
                camera_info.header = _header(stamp, topics.CAMERA_FRAME)  # before its image: the camera is known then
                writer.write(info, stamp, _cdr(camera_info, info.msgtype))
                writer.write(image, stamp, image_cdr)
                writer.write(truth, stamp, _cdr(convert.joints_to_pose_array(joints[index], world), truth.msgtype))

            # PNG encoding (OpenCV releases the GIL) of one batch overlaps the rendering of the next.
            with ThreadPoolExecutor(max_workers=2) as encoders:
                pending = []
                batches = full_frames(camera, clip, seed) if full else rendered_crops(camera, crop, clip, seed)
                for start, crops in batches:
                    encoded = [encoders.submit(_image_cdr, c, crop, images, BAG_T0_NS + (start + k) * FRAME_NS)
                               for k, c in enumerate(crops)]
                    for index, future in pending:
                        write_frame(index, future.result())
                    pending = list(enumerate(encoded, start))
                for index, future in pending:
                    write_frame(index, future.result())

            version, commit = _version()
            record = {"made_by": "egomocap bag make", "egomocap_version": version, "egomocap_commit": commit,
                      "clip": clip.name, "mocap": str(mocap.resolve()), "calibration": str(calibration.resolve()),
                      "model": str(model), "renderer": renderer, "seed": seed, "frames": len(local), "fps": FPS, "t0_ns": BAG_T0_NS,
                      "images": images, "image_topic": image_topic, "slam_tracked_frames": int(slam.tracked.sum()),
                      "environments": str(environments) if environments else None}
            writer.set_custom_data(METADATA_KEY, json.dumps(record))
            messages = sum(writer.counts.values())
        (staging / out.name).rename(out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return MakeSummary(out, len(local), messages, (len(local) - 1) * FRAME_NS / 1e9, size,
                       time.perf_counter() - began)

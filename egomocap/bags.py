"""`egomocap bag make / play / record / info`: rosbag2 files (sqlite3 or mcap) in and out of the graph.

``bag make`` turns one mocap clip into the bag a live run of the node graph needs, with exactly the
inputs that the offline benchmark (`egomocap eval --estimator shipped`) builds for that clip, so
that the live output can be compared with the offline one: per frame i, stamped
``BAG_T0_NS + i * 40 ms`` (a fixed start, so the same command makes the same bag), the simulated
SLAM odometry (none where SLAM lost tracking), the fisheye image and the ground-truth joints.
Each image is the eval's render at the network crop (:func:`egomocap.evaluate.rendered_crops`),
upscaled by nearest neighbour and placed at the crop in a black full-size frame
(:func:`fisheye_frame`): the estimator's own preprocessing (crop, ``cv2.INTER_AREA`` resize by an
integer factor) averages identical pixels and gives back the render bit for bit. Rendering full
1280x1024 frames would cost 0.69 s each, and the network would still see only their resized crop.
PNG keeps the frames lossless, so the live estimates equal the offline ones.

``bag play`` publishes a bag's recorded CDR bytes unchanged at the recorded timing; ``bag record``
writes what it receives with the receive time as log time, so that latency is the log time of a
result minus the log time of the image with the same stamp (:func:`received_times`).

``bag convert`` writes any bag that :class:`Bag` reads as a new rosbag2, every message with its
log time, in order.

Other code reads bags with :class:`Bag`, :func:`bag_info`, :func:`read_messages` and
:func:`received_times`, and may call :func:`make_bag`, :func:`play_bag`, :func:`record_bag` and
:func:`convert_bag` directly. A bag is a rosbag2 directory (metadata.yaml beside its storage
files), a bare .mcap or .db3 file, or a ROS 1 .bag file (read as rosbag2, :mod:`egomocap.bag_ros1`).
"""

import functools
import importlib
import json
import math
import os
import queue
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import closing, contextmanager
from dataclasses import dataclass, field
from importlib import metadata as package_metadata
from pathlib import Path, PurePath

import numpy as np
import yaml
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer

from egomocap.dataset import FPS
from egomocap.estimator_data import DEFAULT_RENDERER, RENDERERS

BAG_T0_NS = 1_700_000_000 * 10**9  # stamp of frame 0 of every made bag
FRAME_NS = int(round(1e9 / FPS))
BAG_VERSION = 9  # the rosbag2 metadata version that Jazzy writes
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
IMAGE_KINDS = ("png", "raw")
# image_transport's format string: an rgb8 image, PNG-compressed from OpenCV's bgr8 order.
PNG_FORMAT = "rgb8; png compressed bgr8"
# Lossless whatever the settings. Each row of an upscaled frame repeats the one above, which the
# "up" filter turns into zeros: 10 ms and ~150 kB a frame at level 1, against 24 ms with the default filters.
PNG_LEVEL = 1
METADATA_KEY = "egomocap"  # rosbag2 custom_data key of bag make's record of what a bag holds
PLAY_IMAGE_DEPTH = 25  # one second at 25 fps
RECORD_DEPTH = 1000  # 40 s of frames at 25 fps: the writer thread never makes the subscription drop any
TYPE_WAIT_S = 10.0  # record: how long to wait for a topic's publisher before saying so
ACK_WAIT_S = 5.0  # play: how long the last messages may take to reach reliable subscribers
MCAP_MAGIC = b"\x89MCAP0\r\n"
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


class BagReadError(Exception):
    """A bag whose storage cannot be read beyond some point (cut short or damaged)."""


@dataclass(frozen=True)
class BagTopic:
    name: str
    msgtype: str    # e.g. "nav_msgs/msg/Odometry"
    count: int      # messages, from the bag's index
    type_hash: str  # RIHS01_..., or "" where the bag does not say


@dataclass(frozen=True)
class BagInfo:
    path: Path
    storage: str          # sqlite3 or mcap
    topics: dict          # name -> BagTopic
    message_count: int
    start_ns: int         # log time of the first message
    end_ns: int           # log time of the last message
    made_by: dict = None  # `bag make`'s record (clip, mocap, calibration, seed, frames, fps, t0_ns, ...)

    @property
    def duration_s(self):
        return (self.end_ns - self.start_ns) / 1e9 if self.message_count else 0.0


# --------------------------------------------------------------------------------- reading

class Bag:
    """A rosbag2 open for reading: its topics, and its messages (raw CDR) in log-time order.

    rosbags refuses to open a storage file that was cut short (an .mcap without its footer and
    index, a .db3 with pages missing). Such a file is read record by record, in write order, as
    far as it goes: :attr:`damage` says what rosbags found, and :meth:`messages` raises
    :class:`BagReadError` after the last readable message. A missing path or one that is no bag
    raises ValueError.
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise ValueError(f"bag {self.path}: no such file or directory")
        self.made_by, self.damage, self._reader, self._scans, self._ros1 = None, None, None, [], None
        if self.path.is_file() and self.path.suffix.lower() == ".bag":
            from egomocap.bag_ros1 import Ros1Bag

            self._ros1, self.storage = Ros1Bag(self.path), "ros1"
            self.topics = {name: BagTopic(name, msgtype, self._ros1.counts[name], "")
                           for name, msgtype in self._ros1.msgtypes.items()}
            return
        try:
            reader = Reader(self.path)
            reader.open()
        except FileNotFoundError:
            raise ValueError(f"bag {self.path}: not a rosbag2 (no metadata.yaml in it)") from None
        except ReaderError as err:
            self._open_scans(err)
            return
        self._reader = reader
        self.storage = "mcap" if any(p.suffix == ".mcap" for p in self.files) else "sqlite3"
        self.topics = {name: BagTopic(name, info.msgtype or "", info.msgcount,
                                      info.connections[0].digest if info.connections else "")
                       for name, info in reader.topics.items()}
        custom = reader.storage.metadata.custom or {}
        if METADATA_KEY in custom:
            self.made_by = json.loads(custom[METADATA_KEY])

    @property
    def files(self):
        """The storage files."""
        if self._scans:
            return [scan.file for scan in self._scans]
        if self._ros1 is not None:
            return [self.path]
        storages = getattr(self._reader.storage, "storages", None)  # a directory's; a bare file is its own
        return [s.path for s in storages] if storages is not None else [self.path]

    @property
    def index(self):
        """The open reader's index (``message_count``, ``start_time``, ``end_time``: rosbags' rosbag2
        and ROS 1 readers give them alike); None for a damaged bag read by scanning."""
        return self._reader or (self._ros1.reader if self._ros1 is not None else None)

    def _open_scans(self, err):
        self.damage = str(err)
        files = [self.path]
        if self.path.is_dir():
            try:
                info = yaml.safe_load((self.path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
                files = [self.path / PurePath(p).name for p in info["relative_file_paths"]]
                compressed = (info.get("compression_mode") or "none").lower() != "none"
            except (OSError, yaml.YAMLError, KeyError, TypeError):
                compressed = True  # unreadable metadata: nothing to go on
            if compressed:
                raise ValueError(f"bag {self.path}: not a readable rosbag2 ({self.damage})") from None
        scanners = {".mcap": _McapScan, ".db3": _SqliteScan}
        if not all(p.suffix in scanners and p.is_file() for p in files):
            raise ValueError(f"bag {self.path}: not a readable rosbag2 ({self.damage})") from None
        self._scans = [scanners[p.suffix](p) for p in files]
        self.storage = "mcap" if files[0].suffix == ".mcap" else "sqlite3"
        self.topics = {}
        for scan in self._scans:
            for name, msgtype in scan.topics.items():
                self.topics.setdefault(name, BagTopic(name, msgtype, 0, ""))

    def messages(self, topics=None):
        """(topic, log time ns, CDR bytes) of ``topics`` (default: all), in log-time order."""
        wanted = set(self.topics if topics is None else topics)
        if self._scans:
            yield from self._scanned(wanted)
            return
        try:
            if self._ros1 is not None:
                yield from self._ros1.messages(wanted)
                return
            connections = [c for c in self._reader.connections if c.topic in wanted]
            if not connections:
                return
            for connection, log_time, data in self._reader.messages(connections=connections):
                yield connection.topic, log_time, bytes(data)
        except Exception as err:  # whichever reader layer fails, the readable part ends here
            where = self.files[0] if len(self.files) == 1 else self.path
            raise BagReadError(f"{where}: cut short or damaged ({err or type(err).__name__})") from None

    def _scanned(self, wanted):
        for scan in self._scans:
            try:
                for topic, log_time, data in scan.messages():
                    if topic in wanted:
                        yield topic, log_time, bytes(data)
            except Exception as err:  # a cut-short file ends in any of several errors; all mean "no further"
                raise BagReadError(f"{scan.file}: cut short or damaged ({err or type(err).__name__})") from None
        raise BagReadError(f"{self._scans[-1].file}: cut short or damaged ({self.damage})")

    def close(self):
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        if self._ros1 is not None:
            self._ros1.close()
            self._ros1 = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class _SqliteScan:
    """A .db3 read in row order (write order) as far as its pages go."""

    def __init__(self, file):
        self.file = file
        try:
            with closing(self._connect()) as db:
                self.topics = dict(db.execute("SELECT name, type FROM topics"))
        except sqlite3.DatabaseError as err:
            raise ValueError(f"bag {file}: not a readable rosbag2 database ({err})") from None

    def _connect(self):
        db = sqlite3.connect(f"{self.file.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
        # SQLite refuses a file shorter than its header says unless the schema is "writable"; the
        # connection is read-only, so this only lets it read the pages that are there.
        db.execute("PRAGMA writable_schema=ON")
        return db

    def messages(self):
        with closing(self._connect()) as db:
            names = dict(db.execute("SELECT id, name FROM topics"))
            for topic_id, log_time, data in db.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id"):
                yield names[topic_id], log_time, data


class _McapScan:
    """An .mcap read record by record from its start, without the summary and footer that a
    cut-short file lacks (rosbags' McapReader needs them to open a file, not to scan it)."""

    def __init__(self, file):
        from rosbags.rosbag2.storage_mcap import McapReader

        self.file = file
        with file.open("rb") as bio:
            if bio.read(8) != MCAP_MAGIC or bio.read(1) != b"\x01":
                raise ValueError(f"bag {file}: not an MCAP file")
            self._data_start = 17 + int.from_bytes(bio.read(8), "little")  # after the header record
            size = bio.seek(0, os.SEEK_END)
            bio.seek(size - 8)
            self._data_end = size - 8 if bio.read(8) == MCAP_MAGIC else size  # an intact file ends in magic
        self._reader = McapReader(file)
        with self._scanning():
            try:
                self._reader.meta_scan()  # schemas and channels: those before the cut
            except Exception:  # the cut itself; messages() reports it
                pass
        self.topics = {c.topic: c.msgtype for c in self._reader.connections}

    @contextmanager
    def _scanning(self):
        reader = self._reader
        reader.bio, reader.data_start, reader.data_end = self.file.open("rb"), self._data_start, self._data_end
        try:
            yield reader
        finally:
            reader.bio.close()

    def messages(self):
        with self._scanning() as reader:
            for connection, log_time, data in reader.messages_scan(reader.connections):
                yield connection.topic, log_time, data


def bag_info(path):
    """The :class:`BagInfo` of a bag; ValueError for a missing, foreign or damaged one."""
    with Bag(path) as bag:
        if bag.damage:
            raise ValueError(f"bag {bag.path}: damaged ({bag.damage}); `egomocap bag play` plays what precedes the damage")
        reader = bag.index
        count = reader.message_count
        return BagInfo(bag.path, bag.storage, bag.topics, count, reader.start_time if count else 0,
                       reader.end_time - 1 if count else 0, bag.made_by)


def message_class(msgtype):
    """The rclpy Python class of a rosbag2 type name ("nav_msgs/msg/Odometry"); ValueError if not installed."""
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type {msgtype!r} is not of the form package/msg/Name")
    package, kind, name = parts
    try:
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"no Python message type for {msgtype} is installed ({err})") from None


def read_messages(path, topic):
    """Yield (log time ns, rclpy message) of ``topic`` in ``path``, deserialised; e.g.
    ``[convert.pose_array_to_joints(m) for _, m in read_messages(bag, topics.GLOBAL_POSE)]``."""
    from rclpy.serialization import deserialize_message

    with Bag(path) as bag:
        if topic not in bag.topics:
            raise ValueError(f"bag {bag.path}: no topic {topic} (has {', '.join(sorted(bag.topics)) or 'none'})")
        cls = message_class(bag.topics[topic].msgtype)
        for _, log_time, data in bag.messages([topic]):
            yield log_time, deserialize_message(data, cls)


def received_times(path, topic):
    """{header stamp ns: log time ns} of the first message of each stamp on ``topic``. In a bag of
    `egomocap bag record` the log time is the receive time, so the latency of the graph at stamp s
    is ``received_times(rec, GLOBAL_POSE)[s] - received_times(rec, IMAGE_COMPRESSED)[s]``."""
    times = {}
    for log_time, msg in read_messages(path, topic):
        times.setdefault(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, log_time)
    return times


@functools.lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


# --------------------------------------------------------------------------------- make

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
    from egomocap.paths import REPOSITORY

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
    from egomocap.evaluate import egocentric_trajectory, full_frames, rendered_crops
    from egomocap.paths import default_calibration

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


# --------------------------------------------------------------------------------- ROS side

@contextmanager
def _ros_node(name):
    """An rclpy node in a context of its own, with no rclpy signal handlers (play and record stop
    on their own flag, between messages)."""
    from egomocap.ros_env import FASTDDS_PROFILE

    # Large images need the bigger shared-memory segment; a user's own profile wins.
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"{name}_{os.getpid()}", context=context, start_parameter_services=False)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@contextmanager
def stop_on_signals():
    """An Event that SIGINT (Ctrl-C) and SIGTERM set instead of killing the process, so that play
    and record stop between messages and close their bag."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _checked_topic(name, what):
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    name = name if name.startswith("/") else "/" + name
    try:
        validate_full_topic_name(name)
    except InvalidTopicNameException as err:
        raise ValueError(f"{what} {name!r} is not a valid topic name ({str(err).splitlines()[0]})") from None
    return name


def parse_remaps(items):
    """["FROM:=TO", ...] -> {FROM: TO}. FROM is a bag's topic as the bag names it (a ROS 1 bag's
    may lack the leading slash, or be no valid ROS 2 name at all, e.g. "ORB-SLAM"); TO must be a
    valid ROS 2 topic name."""
    remaps = {}
    for item in items:
        source, separator, target = item.partition(":=")
        if not (separator and source and target):
            raise ValueError(f"--remap {item!r}: expected FROM:=TO")
        remaps[source] = _checked_topic(target, "--remap")
    return remaps


def bag_topic(bag, name):
    """The topic of ``bag`` that ``name`` means: as given, else with or without its leading slash
    (ROS 1 names may lack it); None if the bag has neither."""
    for candidate in (name, name[1:] if name.startswith("/") else "/" + name):
        if candidate in bag.topics:
            return candidate
    return None


def _play_depth(msgtype, messages_per_s):
    """History of each play publisher: a reliable writer drops what a slow reader has not taken
    once its history is full, so images get a second of frames, not the camera's short queue, and
    every topic at least a second of its messages as played (a 30 Hz topic at --rate 100: 3000)."""
    from ego_msgs_py import topics

    if msgtype in IMAGE_TYPES:
        base = PLAY_IMAGE_DEPTH
    else:
        base = topics.ODOMETRY_DEPTH if msgtype == "nav_msgs/msg/Odometry" else topics.POSE_DEPTH
    return max(base, math.ceil(messages_per_s))


@dataclass
class PlayReport:
    published: dict          # bag topic -> messages published
    targets: dict            # bag topic -> topic published on
    seconds: float           # from the first message to the last
    lags_ms: list = field(default_factory=list)  # publish time - due time, per message
    error: str = None        # the bag could not be read further: what and where

    def lines(self, path, rate):
        total = sum(self.published.values())
        lag = f"mean {np.mean(self.lags_ms):.2f} ms, max {np.max(self.lags_ms):.2f} ms" if self.lags_ms else "none"
        out = [f"bag play: {path}: {total} messages in {self.seconds:.2f} s at rate {rate:g}; scheduling lag {lag}"]
        for topic, count in self.published.items():
            target = self.targets[topic]
            out.append(f"  {topic}{' -> ' + target if target != topic else ''}: {count}")
        return out


def play_bag(path, rate=1.0, remap=None, topics=None, wait_for_subscribers=0.0, start_delay=0.0, stop=None,
             warn=print, min_subscribers=1):
    """Publish the messages of bag ``path`` (those of ``topics``, default all) as recorded (CDR
    bytes unchanged) at the recorded timing divided by ``rate``, on the topics renamed by
    ``remap`` ({FROM: TO}). Before the first message, wait up to ``wait_for_subscribers`` s
    until every topic has ``min_subscribers`` matched subscriptions. Topics whose message type
    has no Python class here are skipped with a warning. Returns a :class:`PlayReport`;
    ``report.error`` is set where the bag could not be read to its end. ``stop`` (an Event) ends
    the play early."""
    from rclpy.duration import Duration

    from ego_msgs_py.topics import qos

    if not rate > 0:
        raise ValueError(f"--rate must be positive (got {rate})")
    if wait_for_subscribers < 0 or start_delay < 0:
        raise ValueError("--wait-for-subscribers and --start-delay must not be negative")
    if min_subscribers < 1:
        raise ValueError(f"--min-subscribers must be at least 1 (got {min_subscribers})")
    remap, stop = remap or {}, stop or threading.Event()
    with Bag(path) as bag:
        chosen = list(bag.topics) if topics is None else [bag_topic(bag, t) or t for t in topics]
        unknown = [t for t in chosen if t not in bag.topics]
        if unknown:
            raise ValueError(f"bag {bag.path}: no topic {', '.join(unknown)} (has {', '.join(sorted(bag.topics))})")
        renamed = {}
        for source, target in remap.items():
            if bag_topic(bag, source) is None:
                warn(f"bag play: warning: --remap {source}: the bag has no such topic")
            else:
                renamed[bag_topic(bag, source)] = target
        classes, targets = {}, {}
        for topic in chosen:
            try:
                classes[topic] = message_class(bag.topics[topic].msgtype)
                targets[topic] = renamed.get(topic) or _checked_topic(topic, "topic")
            except ValueError as err:
                classes.pop(topic, None)
                hint = "" if topic in renamed or "topic name" not in str(err) else \
                    f"; publish it under another with --remap {topic}:=/NAME"
                warn(f"bag play: warning: skipping {topic}: {err}{hint}")
        if not classes:
            raise ValueError(f"bag {bag.path}: nothing to play (every topic was skipped: see the warnings)")
        if bag.damage:
            warn(f"bag play: warning: {bag.path} is damaged ({bag.damage}); playing what precedes the damage")
        with _ros_node("egomocap_bag_play") as node:
            reader = bag.index
            span_s = (reader.end_time - reader.start_time) / 1e9 if reader is not None and reader.message_count else 0.0
            publishers = {topic: node.create_publisher(cls, targets[topic], qos(_play_depth(
                bag.topics[topic].msgtype, bag.topics[topic].count / span_s * rate if span_s > 0 else 0.0)))
                          for topic, cls in classes.items()}
            deadline = time.monotonic() + wait_for_subscribers
            while (not stop.is_set() and time.monotonic() < deadline
                   and any(p.get_subscription_count() < min_subscribers for p in publishers.values())):
                time.sleep(0.02)
            if wait_for_subscribers and not stop.is_set():
                lonely = [targets[t] for t, p in publishers.items() if p.get_subscription_count() < min_subscribers]
                if lonely:
                    warn(f"bag play: warning: fewer than {min_subscribers} subscribers on {', '.join(lonely)} after "
                         f"{wait_for_subscribers:g} s; "
                         "playing anyway")
            _sleep_until(time.monotonic() + start_delay, stop)
            report = PlayReport({topic: 0 for topic in classes}, targets, 0.0)
            began = first = None
            try:
                for topic, log_time, data in bag.messages(list(classes)):
                    if began is None:
                        began, first = time.monotonic(), log_time
                    due = began + (log_time - first) / 1e9 / rate
                    if not _sleep_until(due, stop):
                        break
                    now = time.monotonic()
                    publishers[topic].publish(data)
                    report.lags_ms.append(1000.0 * max(0.0, now - due))
                    report.published[topic] += 1
            except BagReadError as err:
                report.error = f"{err}; {sum(report.published.values())} messages played"
            report.seconds = time.monotonic() - began if began is not None else 0.0
            # Reliable delivery completes in the background: give it a moment before the publishers go.
            deadline = time.monotonic() + ACK_WAIT_S
            for publisher in publishers.values():
                if not stop.is_set():
                    publisher.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic())))
    return report


def _sleep_until(due, stop):
    """Sleep until monotonic time ``due`` in short steps that notice ``stop``; False if stopped."""
    while not stop.is_set():
        remaining = due - time.monotonic()
        if remaining <= 0:
            return True
        time.sleep(min(remaining, 0.05))
    return False


class _WriterThread(threading.Thread):
    """Owns the rosbags Writer (its sqlite3 connection works only in the thread that made it) and
    writes what the subscription callbacks queue, so that they never wait on the disk."""

    def __init__(self, out, storage):
        super().__init__(name="bag-writer", daemon=True)
        self.out, self.storage = out, storage
        self.counts, self.error = {}, None
        self._queue = queue.SimpleQueue()

    def connect(self, topic, msgtype):
        self._queue.put((topic, msgtype, None))

    def put(self, topic, log_time, data):
        self._queue.put((topic, log_time, data))

    def finish(self):
        self._queue.put(None)
        self.join()
        if self.error is not None:
            raise self.error

    def run(self):
        try:
            with Writer(self.out, version=BAG_VERSION, storage_plugin=STORAGES[self.storage]) as writer:
                connections = {}
                while (item := self._queue.get()) is not None:
                    topic, value, data = item
                    if data is None:
                        connections[topic] = writer.add_connection(topic, value, typestore=_typestore())
                        self.counts[topic] = 0
                    else:
                        writer.write(connections[topic], value, data)
                        self.counts[topic] += 1
        except Exception as err:  # reported by finish(); the main loop stops on seeing it
            self.error = OSError(f"--out {self.out}: writing failed ({err})")
            while self._queue.get() is not None:  # let the producers go on until finish()
                pass


@dataclass
class RecordReport:
    topics: list   # the topics asked for
    counts: dict   # topic -> messages written (a topic never published: absent)
    types: dict    # topic -> message type subscribed with
    seconds: float

    def lines(self, out):
        lines = [f"bag record: {out}: {sum(self.counts.values())} messages in {self.seconds:.2f} s"]
        for topic in self.topics:
            lines.append(f"  {topic}: {self.counts[topic]} ({self.types[topic]})" if topic in self.counts
                         else f"  {topic}: 0 (no publisher seen)")
        return lines


def _record_qos(infos):
    """Reliable KEEP_LAST RECORD_DEPTH, unless the publishers offer less: best effort if any of
    them is (a reliable subscription would not match it), transient local if all are (latched)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
    latched = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _foreign_type_hashes(infos, expected):
    """Type hashes that publishers announce other than ``expected`` (zero hashes: distros before Iron)."""
    announced = {str(i.topic_type_hash) for i in infos}
    return sorted(h for h in announced - {expected} if h.startswith("RIHS01_") and h[7:].strip("0"))


class _Recorder:
    """The subscriptions of `bag record`: each topic subscribed (raw) once a publisher shows its type."""

    def __init__(self, node, writer, topics, warn):
        self.node, self.writer, self.warn = node, writer, warn
        self.waiting, self.types, self.last_message = list(topics), {}, None

    def look_up_types(self):
        graph = dict(self.node.get_topic_names_and_types())
        for topic in [t for t in self.waiting if graph.get(t)]:
            self.waiting.remove(topic)
            if len(graph[topic]) > 1:
                self.warn(f"bag record: warning: {topic} has publishers of {', '.join(graph[topic])}; "
                          f"recording {graph[topic][0]}")
            self._subscribe(topic, graph[topic][0])

    def _subscribe(self, topic, msgtype):
        try:
            cls = message_class(msgtype)
        except ValueError as err:
            self.warn(f"bag record: warning: not recording {topic}: {err}")
            return
        if msgtype not in _typestore().fielddefs:
            self.warn(f"bag record: warning: not recording {topic}: rosbags has no definition of {msgtype} to store")
            return
        infos = self.node.get_publishers_info_by_topic(topic)
        foreign = _foreign_type_hashes(infos, _typestore().hash_rihs01(msgtype))
        if foreign:
            self.warn(f"bag record: warning: {topic}: publishers announce type hash {', '.join(foreign)}, not that "
                      f"of the Jazzy {msgtype} the bag stores")
        self.writer.connect(topic, msgtype)
        self.types[topic] = msgtype
        self.node.create_subscription(cls, topic, lambda data, topic=topic: self._received(topic, data),
                                      _record_qos(infos), raw=True)

    def _received(self, topic, data):
        self.writer.put(topic, time.time_ns(), data)
        self.last_message = time.monotonic()


def record_bag(out, topics, storage="sqlite3", duration=None, idle_stop=None, stop=None, warn=print):
    """Record ``topics`` into a new bag ``out`` (raw CDR; log time = receive time, time.time_ns())
    until ``stop`` (an Event) is set, ``duration`` seconds have passed, or ``idle_stop`` seconds
    went by with no message after the first one. Returns a :class:`RecordReport`."""
    import rclpy

    out = Path(out)
    if out.exists() or out.is_symlink():
        raise ValueError(f"--out {out}: exists already (bag record does not overwrite)")
    if storage not in STORAGES:
        raise ValueError(f"--storage must be one of {', '.join(STORAGES)} (got {storage!r})")
    for value, name in ((duration, "--duration"), (idle_stop, "--idle-stop")):
        if value is not None and not value > 0:
            raise ValueError(f"{name} must be positive (got {value})")
    topics = list(dict.fromkeys(_checked_topic(t, "topic") for t in topics))
    if not topics:
        raise ValueError("name at least one topic to record")
    stop = stop or threading.Event()
    writer = _WriterThread(out, storage)
    writer.start()
    try:
        with _ros_node("egomocap_bag_record") as node:
            executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
            recorder = _Recorder(node, writer, topics, warn)
            began = next_look = time.monotonic()
            warned = False

            def should_stop():
                now, last = time.monotonic(), recorder.last_message
                return (stop.is_set() or writer.error is not None or (duration is not None and now - began >= duration)
                        or (idle_stop is not None and last is not None and now - last >= idle_stop))

            while not should_stop():
                if recorder.waiting and time.monotonic() >= next_look:
                    recorder.look_up_types()
                    next_look = time.monotonic() + 0.1
                    if recorder.waiting and not warned and next_look - began >= TYPE_WAIT_S:
                        warn(f"bag record: warning: no publisher of {', '.join(recorder.waiting)} after "
                             f"{TYPE_WAIT_S:g} s; still waiting")
                        warned = True
                executor.spin_once(timeout_sec=0.05)
            # What has arrived already is still taken: spin until a spin brings nothing.
            while writer.error is None:
                before = recorder.last_message
                executor.spin_once(timeout_sec=0.1)
                if recorder.last_message == before:
                    break
            seconds = time.monotonic() - began
            executor.shutdown()
    finally:
        writer.finish()
    return RecordReport(topics, dict(writer.counts), recorder.types, seconds)


# --------------------------------------------------------------------------------- commands

@dataclass
class ConvertReport:
    counts: dict     # topic -> messages written
    skipped: dict    # topic -> why it was not written
    seconds: float

    def lines(self, source, out):
        total = sum(self.counts.values())
        rate = f", {total / self.seconds:,.0f} messages/s" if self.seconds > 0 else ""
        lines = [f"bag convert: {source} -> {out}: {total} messages in {self.seconds:.2f} s{rate}"]
        lines += [f"  {topic}: {count}" for topic, count in self.counts.items()]
        lines += [f"  {topic}: skipped ({why})" for topic, why in self.skipped.items()]
        return lines


def _rosbag2_typestore(reader):
    """Jazzy's message types plus those a rosbag2's connections define in .msg form (a bag of
    `bag convert` or of rosbag2 keeps its types' definitions)."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    store = get_typestore(Stores.EMPTY)
    store.register(_typestore().fielddefs)
    for connection in reader.connections:
        definition = connection.msgdef
        if connection.msgtype in store.fielddefs or definition is None or not definition.data \
                or definition.format != MessageDefinitionFormat.MSG:
            continue
        types = get_types_from_msg(definition.data, connection.msgtype)
        store.register({name: fields for name, fields in types.items() if name not in store.fielddefs})
    return store


def convert_bag(source, out, storage="sqlite3", warn=print):
    """Write the bag ``source`` (a ROS 1 .bag, or any rosbag2 :class:`Bag` reads) to a new rosbag2
    ``out``, which must not exist: each message with its log time, in order, under its ROS 2 type
    (the CDR bytes of a rosbag2 unchanged). A rosbag2's topic of a type that neither Jazzy nor the
    bag defines is skipped with a warning. Written under a temporary name and renamed when
    complete, so a failed conversion leaves nothing. Returns a :class:`ConvertReport`."""
    out = Path(out)
    if out.exists() or out.is_symlink():
        raise ValueError(f"OUT {out}: exists already (bag convert does not overwrite)")
    if storage not in STORAGES:
        raise ValueError(f"--storage must be one of {', '.join(STORAGES)} (got {storage!r})")
    began = time.perf_counter()
    with Bag(source) as bag:
        if bag.damage:
            raise ValueError(f"bag {bag.path}: damaged ({bag.damage}); nothing converted")
        typestore = bag._ros1.typestore if bag._ros1 is not None else _rosbag2_typestore(bag._reader)
        wanted, skipped = [], {}
        for name, topic in bag.topics.items():
            if topic.msgtype in typestore.fielddefs:
                wanted.append(name)
            else:
                skipped[name] = f"no definition of {topic.msgtype} here"
                warn(f"bag convert: warning: skipping {name}: {skipped[name]}")
        out.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
        try:
            with Writer(staging / out.name, version=BAG_VERSION, storage_plugin=STORAGES[storage]) as writer:
                connections = {name: writer.add_connection(name, bag.topics[name].msgtype, typestore=typestore)
                               for name in wanted}
                counts = dict.fromkeys(wanted, 0)
                try:
                    for name, log_time, data in bag.messages(wanted):
                        writer.write(connections[name], log_time, data)
                        counts[name] += 1
                except BagReadError as err:
                    raise ValueError(f"{err}; nothing written to {out}") from None
            (staging / out.name).rename(out)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    return ConvertReport(counts, skipped, time.perf_counter() - began)


def add_bag_commands(commands):
    from egomocap.paths import add_environments_option, default_calibration

    bag = commands.add_parser("bag", help="make a demo bag from mocap; play a bag into the graph; record topics")
    actions = bag.add_subparsers(dest="bag_command", required=True, metavar="ACTION")

    make = actions.add_parser("make", help="mocap clip -> rosbag2 of fisheye images, SLAM odometry and ground truth")
    make.add_argument("--mocap", required=True, help="one mocap file (BVH, ASF/AMC, AMP npy)")
    make.add_argument("--out", required=True, help="the bag to write (a rosbag2 directory; must not exist)")
    make.add_argument("--calibration", default=None,
                      help=f"fisheye calibration (default: {default_calibration(must_exist=False)})")
    length = make.add_mutually_exclusive_group()
    length.add_argument("--seconds", type=float, help="only the first S seconds of the clip")
    length.add_argument("--max-frames", type=int, help="only the first N frames of the clip")
    make.add_argument("--storage", choices=tuple(STORAGES), default="sqlite3")
    make.add_argument("--images", choices=IMAGE_KINDS, default="png",
                      help="png: sensor_msgs/CompressedImage, lossless (default); raw: sensor_msgs/Image rgb8")
    make.add_argument("--seed", type=int, default=0, help="the eval's seed: scene, body look and SLAM noise")
    make.add_argument("--model", default="shipped", help="the estimator whose input crop the frames are rendered at")
    make.add_argument("--renderer", choices=RENDERERS, default=DEFAULT_RENDERER,
                      help="an anny mesh posed from the mocap, or capsule bodies on its skeleton (as `egomocap eval`)")
    add_environments_option(make)
    make.set_defaults(run=_run_make)

    play = actions.add_parser("play", help="publish a bag's messages at their recorded timing")
    play.add_argument("bag", help="rosbag2 directory, a bare .mcap / .db3 file, or a ROS 1 .bag file")
    play.add_argument("--rate", type=float, default=1.0, help="speed factor (2: twice as fast)")
    play.add_argument("--remap", nargs="+", action="extend", default=[], metavar="FROM:=TO",
                      help="publish topic FROM on TO (FROM as the bag names it: a ROS 1 name without its "
                           "leading slash, or one ROS 2 does not allow, such as ORB-SLAM)")
    play.add_argument("--topics", nargs="+", action="extend", metavar="TOPIC", help="only these topics of the bag")
    play.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="SECONDS",
                      help="before the first message, wait up to this long for a subscriber on every topic")
    play.add_argument("--min-subscribers", type=int, default=1, metavar="N",
                      help="with --wait-for-subscribers: wait for N subscribers on every topic (default 1)")
    play.add_argument("--start-delay", type=float, default=0.0, metavar="SECONDS",
                      help="then wait this long before the first message")
    play.set_defaults(run=_run_play)

    record = actions.add_parser("record", help="record topics into a bag (log time = receive time)")
    record.add_argument("--out", required=True, help="the bag to write (must not exist)")
    record.add_argument("--storage", choices=tuple(STORAGES), default="sqlite3")
    record.add_argument("--duration", type=float, metavar="SECONDS", help="stop after this long")
    record.add_argument("--idle-stop", type=float, metavar="SECONDS",
                        help="stop once no message came for this long (after the first)")
    record.add_argument("topics", nargs="+", metavar="TOPIC")
    record.set_defaults(run=_run_record)

    convert = actions.add_parser("convert", help="a ROS 1 bag (or a rosbag2) -> a rosbag2, stamps and order kept")
    convert.add_argument("source", metavar="IN", help="ROS 1 .bag file, rosbag2 directory, or a bare .mcap / .db3 file")
    convert.add_argument("out", metavar="OUT", help="the rosbag2 to write (must not exist)")
    convert.add_argument("--storage", choices=tuple(STORAGES), default="sqlite3")
    convert.set_defaults(run=_run_convert)

    info = actions.add_parser("info", help="a bag's topics, counts, duration and what bag make put in it")
    info.add_argument("bag", help="rosbag2 directory, a bare .mcap / .db3 file, or a ROS 1 .bag file")
    info.add_argument("--json", action="store_true")
    info.set_defaults(run=_run_info)


def _run_make(args):
    max_frames = args.max_frames
    if args.seconds is not None:
        if not args.seconds > 0:
            raise ValueError(f"--seconds must be positive (got {args.seconds})")
        max_frames = max(1, int(round(args.seconds * FPS)))
    from egomocap.paths import environments_option

    print(make_bag(args.mocap, args.out, args.calibration, max_frames, args.storage, args.images, args.seed,
                   args.model, args.renderer, environments_option(args.environments, args.renderer)).line())


def _warn(line):
    print(line, file=sys.stderr, flush=True)


def _run_play(args):
    remap = parse_remaps(args.remap)
    with stop_on_signals() as stop:
        report = play_bag(args.bag, args.rate, remap, args.topics, args.wait_for_subscribers, args.start_delay,
                          stop, warn=_warn, min_subscribers=args.min_subscribers)
    print("\n".join(report.lines(args.bag, args.rate)), flush=True)
    if report.error:
        print(f"egomocap bag play: error: {report.error}", file=sys.stderr)
        raise SystemExit(1)


def _run_record(args):
    with stop_on_signals() as stop:
        report = record_bag(args.out, args.topics, args.storage, args.duration, args.idle_stop, stop, warn=_warn)
    print("\n".join(report.lines(args.out)))


def _run_convert(args):
    print("\n".join(convert_bag(args.source, args.out, args.storage, warn=_warn).lines(args.source, args.out)))


def _run_info(args):
    info = bag_info(args.bag)
    if args.json:
        print(json.dumps({"path": str(info.path), "storage": info.storage, "message_count": info.message_count,
                          "start_ns": info.start_ns, "end_ns": info.end_ns, "duration_s": info.duration_s,
                          "topics": {t.name: {"type": t.msgtype, "count": t.count, "type_hash": t.type_hash}
                                     for t in info.topics.values()},
                          "made_by": info.made_by}, indent=2))
        return
    print(f"{info.path}: {info.storage}, {info.message_count} messages, {info.duration_s:.2f} s")
    for topic in info.topics.values():
        print(f"  {topic.name}: {topic.count} ({topic.msgtype})")
    if info.made_by:
        print("  made by: " + ", ".join(f"{k}={v}" for k, v in info.made_by.items()))

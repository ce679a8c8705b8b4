"""rosbag2 files (sqlite3 or mcap) read: their topics, counts, stamps, messages and what
``bag make`` recorded in them.

A bag is a rosbag2 directory (metadata.yaml beside its storage files), a bare .mcap or .db3 file,
or a ROS 1 .bag file (read as rosbag2, :mod:`egomocap.bags.ros1`). Other code reads bags with
:class:`Bag`, :func:`bag_info`, :func:`read_messages` and :func:`received_times`; the package's
other modules make (:mod:`~egomocap.bags.making`), play, record, convert and export them.
"""

import functools
import importlib
import json
import os
import sqlite3
from contextlib import closing, contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePath

import yaml
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin

from egomocap.bags.ros1 import Ros1Bag

BAG_VERSION = 9  # the rosbag2 metadata version that Jazzy writes
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}


METADATA_KEY = "egomocap"  # rosbag2 custom_data key of bag make's record of what a bag holds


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

"""``bag record``: topics written into a new rosbag2 as they arrive, with the receive time as log
time, so that latency is the log time of a result minus the log time of the image with the same
stamp (:func:`egomocap.bags.reading.received_times`). A writer thread keeps the subscriptions from
ever waiting on the disk."""

import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import Writer

from egomocap.bags.node import _checked_topic, _ros_node
from egomocap.bags.reading import BAG_VERSION, STORAGES, _typestore, message_class

RECORD_DEPTH = 1000  # 40 s of frames at 25 fps: the writer thread never makes the subscription drop any
TYPE_WAIT_S = 10.0  # record: how long to wait for a topic's publisher before saying so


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

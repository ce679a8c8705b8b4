"""``bag convert``: any bag that :class:`~egomocap.bags.reading.Bag` reads (a ROS 1 .bag too)
written as a new rosbag2, every message with its log time, in order."""

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import Writer

from egomocap.bags.reading import BAG_VERSION, STORAGES, Bag, BagReadError, _typestore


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
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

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

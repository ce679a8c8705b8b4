"""ROS 1 bags (.bag, format 2.0) read as rosbag2 is: each topic under its ROS 2 type name, each
message as that type's CDR bytes, in log-time order.

rosbags reads the file (``rosbags.rosbag1``) and already names the types the ROS 2 way
("geometry_msgs/msg/PoseStamped"); a legacy type that ROS 2 renamed takes its new name
(tf/tfMessage -> tf2_msgs/TFMessage, rosbags' own list). Each message is converted from the ROS 1
wire format with the definition the bag carries for its connection: to Jazzy's definition of the
type where Jazzy has it (std_msgs/Header loses its seq; a type whose fields changed between the
two is migrated field by field by rosbags), else under the bag's own definition with the ROS 2
Header, so that ``bag convert`` can still write it and ``bag play`` skips it as a type that rclpy
has no class for. :attr:`Ros1Bag.typestore` holds every type the converted messages use.
"""

import contextlib
import io

from rosbags.convert.converter import STATIC_MSGTYPE_RENAMES, generate_message_converter
from rosbags.rosbag1 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


class Ros1Bag:
    """A ROS 1 bag open for reading; ValueError naming the file for one that cannot be opened.
    :attr:`reader` (rosbags' rosbag1 Reader) gives ``message_count``, ``start_time`` and
    ``end_time`` as rosbags' rosbag2 Reader does."""

    def __init__(self, path):
        self.path = path
        self.reader = Reader(path)
        try:
            self.reader.open()
        except Exception as err:  # rosbags fails in several ways on a damaged file: all mean "unreadable"
            raise ValueError(f"bag {path}: not a readable ROS 1 bag ({err or type(err).__name__})") from None
        jazzy = get_typestore(Stores.ROS2_JAZZY)
        self.typestore = get_typestore(Stores.EMPTY)
        self.typestore.register(jazzy.fielddefs)
        self.msgtypes, self.counts, self._converters, cache = {}, {}, {}, {}
        for topic, info in self.reader.topics.items():
            types = {connection.msgtype for connection in info.connections}
            if len(types) != 1:
                raise ValueError(f"bag {path}: topic {topic} holds messages of several types ({', '.join(sorted(types))})")
            msgtype = types.pop()
            self.msgtypes[topic] = STATIC_MSGTYPE_RENAMES.get(msgtype, msgtype)
            self.counts[topic] = info.msgcount
        for connection in self.reader.connections:
            self._converters[connection.id] = self._converter(connection, cache)

    def _converter(self, connection, cache):
        source = get_typestore(Stores.EMPTY)
        try:
            types = get_types_from_msg(connection.msgdef.data, connection.msgtype)
            source.register(types)
        except Exception as err:  # a definition rosbags cannot parse
            raise ValueError(f"bag {self.path}: topic {connection.topic}: unreadable message definition of "
                             f"{connection.msgtype} ({err})") from None
        target = self.msgtypes[connection.topic]
        if target not in self.typestore.fielddefs:  # no ROS 2 type of that name: keep the bag's definition
            own = get_types_from_msg(connection.msgdef.data, target)
            self.typestore.register({name: fields for name, fields in own.items()
                                     if name not in self.typestore.fielddefs})
        with contextlib.redirect_stdout(io.StringIO()):  # rosbags prints which types it migrates
            return generate_message_converter(source, self.typestore, connection.msgtype, target, cache,
                                              src_is2=False, dst_is2=True)

    def messages(self, topics):
        """(topic, log time ns, CDR bytes) of ``topics``, in log-time order."""
        connections = [c for c in self.reader.connections if c.topic in topics]
        if not connections:
            return
        for connection, log_time, data in self.reader.messages(connections=connections):
            yield connection.topic, log_time, bytes(self._converters[connection.id](data))

    def close(self):
        self.reader.close()

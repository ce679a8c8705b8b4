"""The ROS node a bag command joins the graph with, on this machine's loopback DDS profile, and the
command-line topic names it checks (remaps, ``--topics``)."""

import os
import signal
import threading
from contextlib import contextmanager

from egomocap.data.paths import FASTDDS_PROFILE


@contextmanager
def _ros_node(name):
    """An rclpy node in a context of its own, with no rclpy signal handlers (play and record stop
    on their own flag, between messages)."""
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

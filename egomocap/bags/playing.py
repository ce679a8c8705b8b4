"""``bag play``: a bag's recorded CDR bytes published unchanged at the recorded timing, each
topic with the QoS its subscribers expect (:mod:`ego_msgs_py.topics`)."""

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from egomocap.bags.node import _checked_topic, _ros_node, bag_topic
from egomocap.bags.reading import IMAGE_TYPES, Bag, BagReadError, message_class

PLAY_IMAGE_DEPTH = 25  # one second at 25 fps


ACK_WAIT_S = 5.0  # play: how long the last messages may take to reach reliable subscribers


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

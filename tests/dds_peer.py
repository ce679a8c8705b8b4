"""A publisher or a subscriber process for the cross-process DDS tests.

    python tests/dds_peer.py publish --count N [--first-index I] [--subscribers K]
    python tests/dds_peer.py subscribe --count N --timeout S

Both sides build the same deterministic payloads, so the subscriber checks content, not only
counts. The subscriber prints one JSON line with what it received (also when interrupted).
"""

import argparse
import json
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray
from rclpy.executors import ExternalShutdownException
from sensor_msgs.msg import Image
from visualization_msgs.msg import MarkerArray

from ego_msgs_py import convert, topics

IMAGE_SIZE = (1024, 1024, 3)  # a full-size rgb8 frame: goes through the shared-memory segment


def payload_image(index):
    return np.random.default_rng(index).integers(0, 256, IMAGE_SIZE, dtype=np.uint8)


def payload_joints(index):
    return np.random.default_rng(1000 + index).normal(size=(15, 3))


STREAMS = {
    "image": (Image, topics.IMAGE_RAW),
    "pose_array": (PoseArray, topics.LOCAL_POSE),
    "marker_array": (MarkerArray, topics.GLOBAL_SKELETON),
}


def publish(node, count, first_index, subscribers, timeout):
    qos = topics.qos(count)
    pubs = {name: node.create_publisher(kind, topic, qos) for name, (kind, topic) in STREAMS.items()}
    deadline = time.monotonic() + timeout
    while any(p.get_subscription_count() < subscribers for p in pubs.values()):
        if time.monotonic() > deadline:
            sys.exit("publisher: no subscriber matched in time")
        rclpy.spin_once(node, timeout_sec=0.05)
    for index in range(first_index, first_index + count):
        header = convert.make_header(float(index), topics.CAMERA_FRAME)
        pubs["image"].publish(convert.numpy_to_image(payload_image(index), "rgb8", header))
        pubs["pose_array"].publish(convert.joints_to_pose_array(payload_joints(index), header))
        pubs["marker_array"].publish(convert.joints_to_marker_array(payload_joints(index), header))
        rclpy.spin_once(node, timeout_sec=0.05)
    # Reliable delivery finishes in the background; leave once the subscribers have gone.
    while any(p.get_subscription_count() > 0 for p in pubs.values()) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)


def subscribe(node, count, timeout):
    received = {name: [] for name in STREAMS}
    wrong = []

    def on_message(name):
        def check(msg):
            index = msg.markers[0].header.stamp.sec if name == "marker_array" else msg.header.stamp.sec
            if name == "image":
                ok = np.array_equal(convert.image_to_numpy(msg), payload_image(index))
            elif name == "pose_array":
                ok = np.array_equal(convert.pose_array_to_joints(msg), payload_joints(index))
            else:
                points = np.array([[p.x, p.y, p.z] for p in msg.markers[0].points])
                ok = np.array_equal(points, payload_joints(index)) and len(msg.markers) == 2
            (received[name] if ok else wrong).append(index if ok else f"{name}:{index}")
        return check

    qos = topics.qos(count)
    subs = [node.create_subscription(kind, topic, on_message(name), qos)
            for name, (kind, topic) in STREAMS.items()]
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline and any(len(r) < count for r in received.values()):
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    del subs
    print(json.dumps({"received": received, "wrong": wrong}), flush=True)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("role", choices=["publish", "subscribe"])
    parser.add_argument("--count", type=int, default=5)
    parser.add_argument("--first-index", type=int, default=0, help="payload index (and stamp) of the first message")
    parser.add_argument("--subscribers", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=30.0)
    args = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node(f"dds_peer_{args.role}")
    try:
        if args.role == "publish":
            publish(node, args.count, args.first_index, args.subscribers, args.timeout)
        else:
            subscribe(node, args.count, args.timeout)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

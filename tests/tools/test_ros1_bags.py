"""ROS 1 bags (.bag) in `egomocap bag info / play / convert`: a bag written here with rosbags' ROS 1
writer (three PoseStamped topics, one of them named without a leading slash as ROS 1 bags often
are, Odometry, Image, and a type with no ROS 2 counterpart) is listed, played into a subscriber
over DDS with a remap, and converted to rosbag2 with every message equal to the rclpy message of
the same values, in the same order and at the same times; damaged ones are refused in one line."""

import json
import subprocess
import sys

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ego_msgs_py import topics
from egomocap.bags.reading import Bag, message_class, read_messages

from ros_peer import TopicListener

pytestmark = pytest.mark.slow

T0_S = 1_650_000_000
THING = "my_pkg/msg/Thing"  # a ROS 1 package with no ROS 2 counterpart here
# topic -> (type, messages, rate Hz)
TOPICS = {
    "ORB-SLAM": ("geometry_msgs/msg/PoseStamped", 300, 30.0),  # a ROS 1 name, not a valid ROS 2 one
    "/orb_slam3/camera_pose": ("geometry_msgs/msg/PoseStamped", 150, 15.0),
    "/vicon/head": ("geometry_msgs/msg/PoseStamped", 300, 30.0),
    "/odom": ("nav_msgs/msg/Odometry", 100, 10.0),
    "/camera/image_raw": ("sensor_msgs/msg/Image", 20, 2.0),
    "/thing": (THING, 10, 1.0),
}


def egomocap(*args):
    return [sys.executable, "-m", "egomocap.cli", *map(str, args)]


def run(*args, timeout=120):
    return subprocess.run(egomocap(*args), capture_output=True, text=True, timeout=timeout)


def message_values(topic, i):
    """The values of message i on ``topic``: (stamp ns, fields the test checks)."""
    stamp_ns = T0_S * 10**9 + int(round(i / TOPICS[topic][2] * 1e9)) + 7  # odd nanoseconds on purpose
    position = (0.01 * i, -0.5 + 0.001 * i, 1.6 + len(topic) * 0.01)
    angle = 0.01 * i
    return stamp_ns, position, (0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2))


def ros1_messages(store):
    """(topic, stamp ns, rosbags ROS 1 message) of every topic, in time order."""
    T, H = store.types["builtin_interfaces/msg/Time"], store.types["std_msgs/msg/Header"]
    Point, Quat = store.types["geometry_msgs/msg/Point"], store.types["geometry_msgs/msg/Quaternion"]
    Pose = store.types["geometry_msgs/msg/Pose"]
    out = []
    for topic, (msgtype, count, _) in TOPICS.items():
        for i in range(count):
            stamp_ns, p, q = message_values(topic, i)
            header = H(seq=i, stamp=T(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id="world")
            pose = Pose(Point(x=p[0], y=p[1], z=p[2]), Quat(x=q[0], y=q[1], z=q[2], w=q[3]))
            if msgtype == "geometry_msgs/msg/PoseStamped":
                msg = store.types[msgtype](header, pose)
            elif msgtype == "nav_msgs/msg/Odometry":
                cov = np.arange(36, dtype=np.float64) * 0.001
                twist = store.types["geometry_msgs/msg/TwistWithCovariance"](
                    store.types["geometry_msgs/msg/Twist"](store.types["geometry_msgs/msg/Vector3"](x=1.0, y=0.0, z=0.0),
                                                           store.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.1)),
                    cov)
                msg = store.types[msgtype](header, "ego_fisheye",
                                           store.types["geometry_msgs/msg/PoseWithCovariance"](pose, cov), twist)
            elif msgtype == "sensor_msgs/msg/Image":
                data = (np.arange(8 * 6 * 3, dtype=np.uint32) * (i + 1) % 256).astype(np.uint8)
                msg = store.types[msgtype](header, 6, 8, "rgb8", 0, 24, data)
            else:
                msg = store.types[THING](count=i, label=f"thing {i}")
            out.append((topic, stamp_ns, msg))
    return sorted(out, key=lambda m: m[1])


def rclpy_message(topic, msg):
    """The rclpy message of the same values: what a ROS 2 node would have published."""
    from builtin_interfaces.msg import Time
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    header = Header(stamp=Time(sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec),
                    frame_id=msg.header.frame_id)
    kind = TOPICS[topic][0]
    if kind == "sensor_msgs/msg/Image":
        return Image(header=header, height=msg.height, width=msg.width, encoding=msg.encoding,
                     is_bigendian=msg.is_bigendian, step=msg.step, data=msg.data.tobytes())
    pose_msg = msg.pose.pose if kind == "nav_msgs/msg/Odometry" else msg.pose
    out = Odometry(header=header, child_frame_id=msg.child_frame_id) if kind == "nav_msgs/msg/Odometry" \
        else PoseStamped(header=header)
    pose = out.pose.pose if kind == "nav_msgs/msg/Odometry" else out.pose
    for part in ("position", "orientation"):
        for axis in ("x", "y", "z", "w") if part == "orientation" else ("x", "y", "z"):
            setattr(getattr(pose, part), axis, float(getattr(getattr(pose_msg, part), axis)))
    if kind == "nav_msgs/msg/Odometry":
        out.pose.covariance = msg.pose.covariance.tolist()
        out.twist.covariance = msg.twist.covariance.tolist()
        out.twist.twist.linear.x, out.twist.twist.angular.z = msg.twist.twist.linear.x, msg.twist.twist.angular.z
    return out


@pytest.fixture(scope="module")
def ros1_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("ros1") / "slam_recording.bag"
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("int32 count\nstring label", THING))
    messages = ros1_messages(store)
    with Ros1Writer(path) as writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=store)
                       for topic, (msgtype, _, _) in TOPICS.items()}
        for topic, stamp_ns, msg in messages:
            writer.write(connections[topic], stamp_ns, store.serialize_ros1(msg, TOPICS[topic][0]))
    return path, messages


def test_info_lists_each_topic_with_its_type_and_count(ros1_bag):
    path, messages = ros1_bag
    result = run("bag", "info", path, "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["storage"] == "ros1" and info["message_count"] == len(messages) == 880
    assert {name: (t["type"], t["count"]) for name, t in info["topics"].items()} == \
        {name: (msgtype, count) for name, (msgtype, count, _) in TOPICS.items()}
    assert (info["start_ns"], info["end_ns"]) == (messages[0][1], messages[-1][1])
    text = run("bag", "info", path).stdout.splitlines()
    assert text[0] == f"{path}: ros1, 880 messages, {(messages[-1][1] - messages[0][1]) / 1e9:.2f} s"
    assert "  ORB-SLAM: 300 (geometry_msgs/msg/PoseStamped)" in text and f"  /thing: 10 ({THING})" in text


def stamps_ns(msgs):
    return [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs]


@pytest.mark.parametrize("selection", [["--topics", "ORB-SLAM"], []], ids=["one topic", "every topic"])
def test_a_ros1_topic_plays_remapped_into_the_optimisers_pose_input(ros1_bag, processes, selection):
    """`--topics ORB-SLAM --remap ORB-SLAM:=/ego/camera/pose --rate 100`: every message, in order;
    playing every topic, the one with no ROS 2 type is skipped with one warning."""
    path, messages = ros1_bag
    expected = [msg for topic, _, msg in messages if topic == "ORB-SLAM"]
    others = {} if selection else {name: message_class(t) for name, (t, _, _) in TOPICS.items()
                                   if name not in ("ORB-SLAM", "/thing")}
    listener = TopicListener(PoseStamped, topics.CAMERA_POSE, others=others)
    try:
        play = processes.start(egomocap("bag", "play", path, *selection, "--remap", f"ORB-SLAM:={topics.CAMERA_POSE}",
                                        "--rate", 100, "--wait-for-subscribers", 30), name="play")
        assert play.wait(90) == 0, processes.output(play)
        listener.wait_for(len(expected), 10)
    finally:
        listener.close()
    output = processes.output(play)
    assert stamps_ns(listener.received) == [s for topic, s, _ in messages if topic == "ORB-SLAM"], output
    assert [(m.pose.position.x, m.pose.orientation.w) for m in listener.received] == \
        [(m.pose.position.x, m.pose.orientation.w) for m in expected]
    assert f"ORB-SLAM -> {topics.CAMERA_POSE}: 300" in output, output
    warnings = [line for line in output.splitlines() if "warning" in line]
    if selection:
        assert warnings == [], output
    else:
        assert len(warnings) == 1 and f"skipping /thing: no Python message type for {THING}" in warnings[0], output
        assert "/odom: 100" in output and "/camera/image_raw: 20" in output and "/vicon/head: 300" in output


def test_a_topic_that_is_no_ros2_name_is_skipped_with_the_remap_to_use(ros1_bag):
    result = run("bag", "play", ros1_bag[0], "--topics", "ORB-SLAM", timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert "skipping ORB-SLAM" in lines[0] and "--remap ORB-SLAM:=/NAME" in lines[0], lines
    assert lines[-1].startswith("egomocap bag: error: ") and "nothing to play" in lines[-1], lines


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_convert_gives_each_message_as_rclpy_has_it_in_order_and_round_trips(ros1_bag, tmp_path, storage):
    path, messages = ros1_bag
    out = tmp_path / "converted"
    result = run("bag", "convert", path, out, "--storage", storage)
    assert result.returncode == 0, result.stderr
    for topic, (_, count, _) in TOPICS.items():
        assert f"  {topic}: {count}" in result.stdout.splitlines(), result.stdout
    with Bag(out) as converted:
        assert converted.storage == storage
        written = list(converted.messages())
        assert {name: t.msgtype for name, t in converted.topics.items()} == {n: t[0] for n, t in TOPICS.items()}
    assert [(topic, log_time) for topic, log_time, _ in written] == [(topic, s) for topic, s, _ in messages]
    for (topic, _, data), (_, _, msg) in zip(written, messages):
        if topic == "/thing":  # no rclpy class: its values through the bag's own definition
            store = get_typestore(Stores.ROS2_JAZZY)
            store.register(get_types_from_msg("int32 count\nstring label", THING))
            back = store.deserialize_cdr(data, THING)
            assert (back.count, back.label) == (msg.count, msg.label)
        else:  # every value exact (the CDR's alignment padding may differ from rclpy's own)
            expected = rclpy_message(topic, msg)
            assert deserialize_message(data, type(expected)) == expected, topic
    odometry = [m for _, m in read_messages(out, "/odom")]
    assert odometry[7].child_frame_id == "ego_fisheye" and odometry[7].pose.covariance[35] == pytest.approx(0.035)
    # rosbag2 -> rosbag2: the same bytes again
    again = tmp_path / "again"
    assert run("bag", "convert", out, again).returncode == 0
    with Bag(again) as copy:
        assert list(copy.messages()) == written


def test_a_damaged_ros1_bag_is_refused_in_one_line_naming_the_file(ros1_bag, tmp_path):
    path, _ = ros1_bag
    truncated = tmp_path / "truncated.bag"
    truncated.write_bytes(path.read_bytes()[:int(path.stat().st_size * 0.6)])
    corrupt = tmp_path / "corrupt.bag"
    data = bytearray(path.read_bytes())
    data[13:4096] = bytes(4096 - 13)  # the bag header record and the start of the first chunk
    corrupt.write_bytes(bytes(data))
    not_a_bag = tmp_path / "notes.bag"
    not_a_bag.write_text("not a bag\n")
    for bad in (truncated, corrupt, not_a_bag):
        for command in (["info"], ["play"], ["convert", bad, tmp_path / f"{bad.stem}_out"]):
            args = command if command[0] == "convert" else [*command, bad]
            result = run("bag", *args, timeout=60)
            lines = result.stderr.strip().splitlines()
            assert result.returncode == 2 and len(lines) == 1, (bad.name, command, result.stderr)
            assert lines[0].startswith(f"egomocap bag: error: bag {bad}: ") and "ROS 1 bag" in lines[0], lines
        assert not (tmp_path / f"{bad.stem}_out").exists()

"""The estimator node over real DDS (a separate process on loopback): rendered frames in, heatmaps
and local poses out with the source header and the API's values; unusable frames are logged and
skipped while the node keeps running; compressed input; the newest-frame mailbox."""

import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import CompressedImage, Image

from ego_msgs_py import convert, topics
from ego_msgs_py.fisheye import FisheyeCamera
from ego_msgs_py.latest import NewestQueue
from ego_pose_estimator.estimator import load_estimator

from data_files import CALIBRATIONS
from ros_peer import InTestNode

NODE = Path(sys.executable).parent / "ego-pose-estimator"


def test_mailbox_keeps_the_newest_and_counts_what_it_skipped():
    box = NewestQueue()
    for item in range(4):
        box.put(item)
    assert box.take(0.1) == 3 and box.skipped == 3
    assert box.take(0.05) is None  # empty: waits, then gives up
    taker = threading.Thread(target=lambda: setattr(taker, "got", box.take(5.0)))
    taker.start()
    box.put("late")
    taker.join(5.0)
    assert taker.got == "late" and box.skipped == 3
    box.close()
    assert box.take(5.0) is None


def test_mailbox_with_room_for_a_backlog_gives_the_newest_in_order():
    box = NewestQueue(capacity=3)
    for item in range(5):
        box.put(item)
    assert [box.take(0.1) for _ in range(3)] == [2, 3, 4] and box.skipped == 2
    with pytest.raises(ValueError, match="capacity must be at least 1"):
        NewestQueue(0)


def test_mailbox_with_an_age_bound_drops_what_waited_too_long_but_never_the_newest():
    now = [0.0]
    box = NewestQueue(capacity=8, max_age_s=0.1, clock=lambda: now[0])
    for item in range(4):  # a frame every 40 ms while the taker is away
        box.put(item)
        now[0] += 0.04
    # At 0.16 s frames 0 and 1 have waited 160 and 120 ms: stale; 2 (80 ms) is the oldest fresh one.
    assert box.take(0.1) == 2 and (box.skipped, box.stale) == (2, 2)
    assert box.take(0.1) == 3 and len(box) == 0
    box.put("late")
    now[0] += 5.0  # the taker away for seconds: the newest is given all the same
    assert box.take(0.1) == "late" and box.stale == 2
    with pytest.raises(ValueError, match="max_age_s must be positive"):
        NewestQueue(max_age_s=0)


@pytest.fixture(scope="module")
def frame():
    from egomocap.render import FisheyeRenderer
    from egomocap.render.body import MEAN_LOCAL_POSE
    from egomocap.render.scene import standing_world_from_camera
    from egomocap.synth.headcam import HeadCamera

    renderer = FisheyeRenderer.from_file(CALIBRATIONS["mo2cap2"])
    return renderer.render(MEAN_LOCAL_POSE, HeadCamera().camera_from_head(),
                           standing_world_from_camera(MEAN_LOCAL_POSE), 0, "full").image


class Peer(InTestNode):
    """An in-test node: publishes camera frames, collects the estimator's outputs by stamp."""

    def __init__(self, message_type, topic):
        super().__init__("estimator_peer")
        self.publisher = self.node.create_publisher(message_type, topic, topics.qos(topics.IMAGE_DEPTH))
        self.heatmaps, self.poses = {}, {}
        self.node.create_subscription(Image, topics.HEATMAPS, lambda m: self.heatmaps.setdefault(self._key(m), m),
                                      topics.qos(topics.IMAGE_DEPTH))
        self.node.create_subscription(PoseArray, topics.LOCAL_POSE, lambda m: self.poses.setdefault(self._key(m), m),
                                      topics.qos(topics.POSE_DEPTH))

    @staticmethod
    def _key(msg):
        return round(convert.stamp_to_seconds(msg.header.stamp), 6)


    def connected(self, timeout=30):
        return self.spin_until(lambda: self.publisher.get_subscription_count() >= 1
                               and self.node.count_publishers(topics.LOCAL_POSE) >= 1
                               and self.node.count_publishers(topics.HEATMAPS) >= 1, timeout)

    def send(self, msg, stamp, timeout=20):
        """Publish ``msg`` stamped ``stamp`` s; True once both outputs for it arrived."""
        msg.header = convert.make_header(stamp, topics.CAMERA_FRAME)
        self.publisher.publish(msg)
        key = round(stamp, 6)
        return self.spin_until(lambda: key in self.heatmaps and key in self.poses, timeout)





def test_node_estimates_rendered_frames_and_survives_bad_ones(processes, frame):
    node = processes.start([str(NODE), "--ros-args", "-p", f"calibration:={CALIBRATIONS['mo2cap2']}"])
    processes.wait_for_output(node, "estimating raw images")
    peer = Peer(Image, topics.IMAGE_RAW)
    try:
        assert peer.connected(), processes.output(node)
        assert peer.send(convert.numpy_to_image(frame, "rgb8"), 1.0), processes.output(node)
        heatmaps = convert.image_to_heatmaps(peer.heatmaps[1.0])
        joints = convert.pose_array_to_joints(peer.poses[1.0])
        assert peer.poses[1.0].header.frame_id == topics.CAMERA_FRAME
        expected = load_estimator("shipped", FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])).estimate(frame)
        np.testing.assert_allclose(heatmaps, expected.heatmaps[0], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(joints, expected.local_pose[0], rtol=1e-4, atol=1e-5)

        # Unusable frames: each logged with its reason; the node goes on.
        assert not peer.send(convert.numpy_to_image(np.zeros((1024, 1280), np.float32), "32FC1"), 2.0, timeout=3)
        processes.wait_for_output(node, "image encoding '32FC1' is not a camera image")
        assert not peer.send(convert.numpy_to_image(np.zeros((480, 640, 3), np.uint8), "rgb8"), 3.0, timeout=3)
        processes.wait_for_output(node, "is 640x480 px, expected 1280x1024")
        bgr = convert.numpy_to_image(np.ascontiguousarray(frame[..., ::-1]), "bgr8")
        assert peer.send(bgr, 4.0), processes.output(node)
        np.testing.assert_allclose(convert.pose_array_to_joints(peer.poses[4.0]), joints, atol=1e-6)
        processes.wait_for_output(node, "0 and 2 in all", timeout=15)  # the periodic count, whichever 5 s window each fell in
        assert node.poll() is None
    finally:
        peer.close()
    assert processes.interrupt(node) == 0
    assert "Traceback" not in processes.output(node)


def test_node_takes_compressed_frames(processes, frame):
    node = processes.start([str(NODE), "--ros-args", "-p", f"calibration:={CALIBRATIONS['mo2cap2']}",
                            "-p", "input_type:=compressed", "-p", f"input_topic:={topics.IMAGE_COMPRESSED}"])
    processes.wait_for_output(node, "estimating compressed images")
    peer = Peer(CompressedImage, topics.IMAGE_COMPRESSED)
    try:
        assert peer.connected(), processes.output(node)
        png = convert.numpy_to_compressed(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), "png")
        assert peer.send(png, 5.0), processes.output(node)
        expected = load_estimator("shipped", FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])).estimate(frame)
        np.testing.assert_allclose(convert.pose_array_to_joints(peer.poses[5.0]), expected.local_pose[0], atol=1e-5)
    finally:
        peer.close()
    assert processes.interrupt(node) == 0


def test_node_without_calibration_takes_the_camera_from_camera_info(processes, frame):
    """A frame that comes before any CameraInfo waits for it; the first CameraInfo sets the
    camera (here the training lens as its Kannala-Brandt fit, as `bag make` writes it); a
    different one later is warned about and ignored; a frame of another size is counted."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import CameraInfo

    from ego_msgs_py.fisheye import load_camera

    node = processes.start([str(NODE), "--ros-args"])
    processes.wait_for_output(node, f"waiting for the camera on {topics.CAMERA_INFO}")
    peer = Peer(Image, topics.IMAGE_RAW)
    info_publisher = peer.node.create_publisher(CameraInfo, topics.CAMERA_INFO, topics.qos(topics.CAMERA_INFO_DEPTH))
    diagnostics = []
    peer.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, diagnostics.append, topics.qos(10))
    info = convert.camera_to_camera_info(load_camera(CALIBRATIONS["mo2cap2"]),
                                         convert.make_header(1.0, topics.CAMERA_FRAME))
    try:
        assert peer.connected(), processes.output(node)
        assert peer.spin_until(lambda: info_publisher.get_subscription_count() >= 1, 30)
        assert not peer.send(convert.numpy_to_image(frame, "rgb8"), 1.0, timeout=2)  # no camera yet: it waits
        info_publisher.publish(info)
        assert peer.spin_until(lambda: 1.0 in peer.poses and 1.0 in peer.heatmaps, 30), processes.output(node)
        processes.wait_for_output(node, f"camera from {topics.CAMERA_INFO}: 1280x1024 kannala_brandt")
        expected = load_estimator("shipped", convert.camera_info_to_camera(info)).estimate(frame)
        assert load_estimator("shipped", convert.camera_info_to_camera(info)).input_remap is not None
        np.testing.assert_allclose(convert.pose_array_to_joints(peer.poses[1.0]), expected.local_pose[0], atol=1e-5)

        other = convert.camera_to_camera_info(load_camera(CALIBRATIONS["egowholemocap"]), info.header)
        info_publisher.publish(other)
        processes.wait_for_output(node, "a CameraInfo unlike the first ignored")
        assert peer.send(convert.numpy_to_image(frame, "rgb8"), 2.0), processes.output(node)
        np.testing.assert_allclose(convert.pose_array_to_joints(peer.poses[2.0]), expected.local_pose[0], atol=1e-5)

        assert not peer.send(convert.numpy_to_image(np.zeros((872, 872, 3), np.uint8), "rgb8"), 3.0, timeout=3)
        processes.wait_for_output(node, "a frame is 872x872 px, expected 1280x1024 (the calibration's size)")

        def figures():
            return [convert.diagnostics_figures(m)[topics.ESTIMATOR_STATUS] for m in diagnostics
                    if topics.ESTIMATOR_STATUS in convert.diagnostics_figures(m)]
        assert peer.spin_until(lambda: any(f["frames_wrong_size"] == 1 and f["camera_info_ignored"] == 1
                                           and f["camera_known"] == 1 for f in figures()), 15), figures()[-1:]
        assert node.poll() is None
    finally:
        peer.close()
    assert processes.interrupt(node) == 0
    assert "Traceback" not in processes.output(node)


@pytest.mark.parametrize("args, problem", [
    (["-p", "calibration:=/none.json"], "/none.json: no such file"),
    (["-p", f"calibration:={CALIBRATIONS['mo2cap2']}", "-p", "input_type:=h264"], "'input_type' must be raw or compressed"),
    (["-p", f"calibration:={CALIBRATIONS['mo2cap2']}", "-p", "device:=cuda"], "'device' must be cpu"),
    (["-p", f"calibration:={CALIBRATIONS['mo2cap2']}", "-p", "model:=/none.pt"], "/none.pt: no such model file"),
    (["-p", f"calibration:={CALIBRATIONS['mo2cap2']}", "-p", "max_frame_age_ms:=-1.0"],
     "'max_frame_age_ms' must be 0 (no bound) or positive"),
])
def test_unusable_parameters_stop_the_node_with_one_line(args, problem):
    import subprocess

    result = subprocess.run([str(NODE), "--ros-args", *args], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and problem in result.stderr, result.stderr
    assert "Traceback" not in result.stderr

"""ROS 2 node of the pose estimator: fisheye images in, heatmaps and the local 3D pose out.

Subscribes to ``input_topic`` (sensor_msgs/Image mono8, rgb8 or bgr8, or CompressedImage jpeg or
png with ``input_type: compressed``), runs :mod:`ego_pose_estimator.estimator` on each frame and
publishes ``/ego/heatmaps`` (15 stacked 32FC1 maps) and ``/ego/local_pose`` (PoseArray, camera
frame) with the source image's header. The callback only hands the message to a worker thread
through a mailbox of ``backlog_frames``: a short stall of a busy machine is absorbed, and when
frames keep coming faster than the estimator runs, the newest are kept and the skipped ones are
counted and logged. A frame that has waited over ``max_frame_age_ms`` (0: no bound) is skipped
(counted as stale) when a newer one waits, so that the graph sheds load rather than queueing it. A frame that cannot be used (unknown encoding,
wrong size for the calibration, undecodable data) is logged with the reason and the node goes on.

The camera: ``calibration`` (a file of any form ``ego_msgs_py.fisheye.load_camera`` reads), or,
when that is empty, the first sensor_msgs/CameraInfo (``equidistant``) on
``/ego/fisheye/camera_info``; frames wait in the mailbox until it comes, and a later CameraInfo
that differs is warned about and ignored (one camera per run: the estimator's input table is
built for it).
``/diagnostics`` says every ``diagnostics_period_s`` how many frames came, were estimated, skipped
or unusable, and how many wait, so that every frame is accounted for.
"""

import math
import sys
import threading
from pathlib import Path

from rclpy.node import Node
from geometry_msgs.msg import PoseArray
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ego_msgs_py import convert, topics
from ego_msgs_py.latest import NewestQueue
from ego_msgs_py.lifetime import exit_process
from ego_msgs_py.node_support import (ParameterError, ThrottledLog, declare_parameters, log_parameters,
                                     run_node)

# Mirrored in config/pose_estimator.yaml (a test keeps the two equal).
DEFAULT_PARAMETERS = {
    "model": "shipped",
    "calibration": "",
    "input_topic": topics.IMAGE_RAW,
    "input_type": "raw",
    "reliable_input": True,
    "device": "cpu",
    "threads": 1,
    "flip_test": False,  # estimator.FLIP_TEST
    "decoding": "peak",  # estimator.DECODING
    "qos_depth": topics.IMAGE_INPUT_DEPTH,
    "backlog_frames": 8,
    "max_frame_age_ms": 80.0,
    "diagnostics_period_s": 1.0,
}
SKIP_REPORT_S = 5.0


def check_parameters(values):
    """ParameterError naming the first parameter the node cannot use."""
    if values["input_type"] not in ("raw", "compressed"):
        raise ParameterError(f"parameter 'input_type' must be raw or compressed, got {values['input_type']!r}")
    if values["device"] != "cpu":
        raise ParameterError(f"parameter 'device' must be cpu (the estimator runs on the CPU), "
                             f"got {values['device']!r}")
    for name in ("threads", "qos_depth", "backlog_frames"):
        if values[name] < 1:
            raise ParameterError(f"parameter '{name}' must be at least 1, got {values[name]}")
    if not values["max_frame_age_ms"] >= 0:
        raise ParameterError(f"parameter 'max_frame_age_ms' must be 0 (no bound) or positive, "
                             f"got {values['max_frame_age_ms']}")
    if not values["diagnostics_period_s"] > 0:
        raise ParameterError(f"parameter 'diagnostics_period_s' must be positive, got {values['diagnostics_period_s']}")
    if values["calibration"] and not Path(values["calibration"]).is_file():
        raise ParameterError(f"parameter 'calibration': {values['calibration']}: no such file")


def image_to_rgb(msg):
    """An Image or CompressedImage -> (H, W, 3) RGB or (H, W) mono uint8; MessageError if unusable."""
    if isinstance(msg, CompressedImage):
        return convert.compressed_to_numpy(msg, "rgb8")
    array = convert.image_to_numpy(msg)
    if msg.encoding == "32FC1":
        raise convert.MessageError("image encoding '32FC1' is not a camera image (expected mono8, rgb8 or bgr8)")
    import cv2

    return cv2.cvtColor(array, cv2.COLOR_BGR2RGB) if msg.encoding == "bgr8" else array


class PoseEstimatorNode(Node):
    def __init__(self):
        super().__init__("ego_pose_estimator")
        self.parameters = declare_parameters(self, DEFAULT_PARAMETERS)
        log_parameters(self, self.parameters)
        check_parameters(self.parameters)
        p = self.parameters
        from ego_msgs_py.crop import heatmap_camera
        from ego_msgs_py.fisheye import load_camera
        from ego_pose_estimator.estimator import load_estimator

        self.log = ThrottledLog(self.get_logger())
        self.camera_known = threading.Event()
        self._camera_info = None  # the fields of the CameraInfo that set the camera
        self.camera_info_ignored = 0
        try:
            # Without a calibration the model loads now and is fitted to the camera once CameraInfo comes.
            camera = load_camera(p["calibration"]) if p["calibration"] else heatmap_camera()
            self.estimator = load_estimator(p["model"], camera, threads=p["threads"], flip_test=p["flip_test"],
                                            decoding=p["decoding"])
        except ValueError as err:
            raise ParameterError(str(err)) from None
        if p["calibration"]:
            self.camera_known.set()
        else:
            self.create_subscription(CameraInfo, topics.CAMERA_INFO, self._on_camera_info,
                                     topics.qos(topics.CAMERA_INFO_DEPTH))
            self.get_logger().info(f"parameter 'calibration' is empty: waiting for the camera on {topics.CAMERA_INFO}")
        self.heatmaps_pub = self.create_publisher(Image, topics.HEATMAPS, topics.qos(topics.IMAGE_DEPTH))
        self.pose_pub = self.create_publisher(PoseArray, topics.LOCAL_POSE, topics.qos(topics.POSE_DEPTH))
        kind = CompressedImage if p["input_type"] == "compressed" else Image
        self.topic = p["input_topic"]
        self.mailbox = NewestQueue(p["backlog_frames"], max_age_s=p["max_frame_age_ms"] / 1000.0 or None)
        self.create_subscription(kind, self.topic, self.mailbox.put, topics.qos(p["qos_depth"], p["reliable_input"]))
        self.processed, self.rejected, self._reported = 0, 0, (0, 0)
        self.wrong_size, self._sizes_logged = 0, set()
        self.busy = False  # a frame taken from the mailbox and not yet published or rejected
        self.create_timer(SKIP_REPORT_S, self._report_skipped)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, topics.qos(10))
        self._diagnosed = (0, 0)
        self.create_timer(p["diagnostics_period_s"], self._publish_diagnostics)
        self.worker = threading.Thread(target=self._work, name="estimator", daemon=True)
        self.worker.start()
        self.get_logger().info(f"estimating {p['input_type']} images from {self.topic} with model {p['model']}")

    def _on_camera_info(self, msg):
        fields = (msg.width, msg.height, msg.distortion_model, tuple(msg.d), tuple(msg.k))
        if self._camera_info is not None:
            if fields != self._camera_info:
                self.camera_info_ignored += 1
                self.log.warning(f"{topics.CAMERA_INFO}: a CameraInfo unlike the first ignored ({msg.width}x"
                                 f"{msg.height}, {msg.distortion_model}, d={list(msg.d)}): the camera stays the "
                                 "first one's for this run")
            return
        try:
            camera = convert.camera_info_to_camera(msg)
            self.estimator = self.estimator.for_camera(camera)
        except ValueError as err:
            self.camera_info_ignored += 1
            self.log.error(f"{topics.CAMERA_INFO}: CameraInfo refused: {err}")
            return
        self._camera_info = fields
        remap = self.estimator.input_remap
        self.get_logger().info(
            f"camera from {topics.CAMERA_INFO}: {camera.width}x{camera.height} {camera.model}, centre "
            f"({camera.cx:.1f}, {camera.cy:.1f}), field of view {2 * math.degrees(camera.max_angle):.1f} deg"
            + (f"; its lens sees {100 * remap.coverage:.1f} % of the model camera's image circle" if remap else ""))
        self.camera_known.set()

    def _work(self):
        while not self.camera_known.wait(0.1):
            if self.mailbox.closed:
                return
        while True:
            self.busy = False
            msg = self.mailbox.take()
            if msg is None:
                return
            self.busy = True
            try:
                image = image_to_rgb(msg)
                expected = (self.estimator.camera.width, self.estimator.camera.height)
                if (image.shape[1], image.shape[0]) != expected:
                    self._wrong_size(image.shape[1], image.shape[0], expected)
                    continue
                out = self.estimator.estimate(image)
            except ValueError as err:  # MessageError and the estimator's image checks
                self.rejected += 1
                stamp = convert.stamp_to_seconds(msg.header.stamp)
                self.log.error(f"{self.topic}: frame at {stamp:.3f} s skipped: {err}")
                continue
            try:
                self.heatmaps_pub.publish(convert.heatmaps_to_image(out.heatmaps[0], msg.header))
                self.pose_pub.publish(convert.joints_to_pose_array(out.local_pose[0], msg.header))
            except Exception:
                if not self.context.ok():
                    return  # Ctrl-C shut rclpy down while this frame was estimated
                raise
            self.processed += 1

    def _wrong_size(self, width, height, expected):
        """A frame whose size is not its calibration's: counted, logged once per size."""
        self.rejected += 1
        self.wrong_size += 1
        if (width, height) not in self._sizes_logged:
            self._sizes_logged.add((width, height))
            self.get_logger().error(
                f"{self.topic}: a frame is {width}x{height} px, expected {expected[0]}x{expected[1]} (the "
                f"calibration's size): frames of this size are skipped, counted as frames_wrong_size on "
                f"{topics.DIAGNOSTICS} and not logged again")

    def _publish_diagnostics(self):
        """Totals since the node started: received = estimated + skipped + unusable + queued."""
        skipped, rejected = self.mailbox.skipped, self.rejected
        queued = len(self.mailbox) + int(self.busy)
        figures = {"frames_received": self.mailbox.received, "frames_estimated": self.processed,
                   "frames_skipped": skipped, "frames_stale": self.mailbox.stale, "frames_unusable": rejected,
                   "frames_queued": queued,
                   "frames_wrong_size": self.wrong_size, "camera_known": int(self.camera_known.is_set()),
                   "camera_info_ignored": self.camera_info_ignored}
        lost = (skipped, rejected) != self._diagnosed
        self._diagnosed = (skipped, rejected)
        status = DiagnosticStatus(level=DiagnosticStatus.WARN if lost else DiagnosticStatus.OK,
                                  name=topics.ESTIMATOR_STATUS, hardware_id="ego_mocap",
                                  message="frames skipped or unusable" if lost else "ok",
                                  values=[KeyValue(key=k, value=str(v)) for k, v in figures.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(msg)

    def _report_skipped(self):
        """Every SKIP_REPORT_S: what was skipped since the last report (the per-frame errors are throttled)."""
        skipped, rejected = self.mailbox.skipped, self.rejected
        if (skipped, rejected) != self._reported:
            self.get_logger().warning(
                f"{self.topic}: in the last {SKIP_REPORT_S:.0f} s {skipped - self._reported[0]} frames skipped "
                f"(the estimator is slower than the camera) and {rejected - self._reported[1]} unusable; "
                f"{skipped} and {rejected} in all, {self.processed} estimated")
            self._reported = (skipped, rejected)

    def destroy_node(self):
        self.mailbox.close()
        self.worker.join(timeout=5.0)
        self._report_skipped()  # the last count, so that a run's log accounts for every frame
        return super().destroy_node()


def main(args=None):
    exit_process(run_node(PoseEstimatorNode, args))


if __name__ == "__main__":
    sys.exit(main())

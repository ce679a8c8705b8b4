"""ROS 2 node of the global optimiser: estimator outputs and camera odometry in, the optimised
skeleton in the world out, one message per input frame.

Subscribes to ``/ego/heatmaps`` and ``/ego/local_pose`` (paired by stamp) and to the camera pose
(``/ego/camera/odom`` nav_msgs/Odometry, or ``/ego/camera/pose`` PoseStamped with ``pose_source:
pose``). :class:`~ego_global_optimizer.live.LiveOptimizer` queues them; a worker thread runs the
segment optimisation, so the subscriptions keep flowing while a segment is optimised, and
publishes for every frame, stamped with that frame's stamp:

- ``/ego/global_pose`` (PoseArray, world frame; no poses when no camera pose was ever known),
- ``/ego/local_pose/optimized`` (PoseArray, the source's camera frame),
- ``/ego/global_joints`` (PointCloud2: x, y, z, confidence, joint per joint, world frame; no points
  when no camera pose was ever known),
- ``/ego/global_skeleton`` (MarkerArray for RViz / Foxglove, coloured by confidence).

With ``latency_mode: sliding`` (the default) these come on the frame's arrival (the newest
frames' window optimised, :mod:`ego_global_optimizer.sliding`), and each frame's segment-optimised
pose follows on ``/ego/global_pose/refined``; with ``segment`` (the paper's) they come when its
segment is done, 0.3-0.45 s later.

The poses carry each joint's orientation (:mod:`ego_msgs_py.bone_frames`) and, from the end of
each stream's first ``skeleton_freeze_after_s``, are fitted to the wearer's rigid skeleton
(:class:`~ego_global_optimizer.rigid.AvatarStream`).

``/diagnostics`` (diagnostic_msgs/DiagnosticArray) says every ``diagnostics_period_s`` what came
in and went out: input rates, segment times, frames unmatched, out of order, without odometry.
Unusable messages are logged with the reason and the node goes on.
"""

import sys
import threading
from dataclasses import replace

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Image, PointCloud2
from visualization_msgs.msg import MarkerArray

from ego_msgs_py import convert, topics
from ego_msgs_py.lifetime import exit_process
from ego_msgs_py.node_support import (ParameterError, ThrottledLog, declare_parameters, log_parameters,
                                     run_node)

from .live import LiveOptimizer, StreamSettings
from .optimizer import OptimizerConfig, SequenceOptimizer
from .priors import load_motion_prior
from .rigid import SkeletonSettings

_LOCAL_TERMS = ("reprojection", "pose", "smooth", "bone", "continuity")
_GLOBAL_TERMS = ("pose", "smooth", "bone", "continuity")
SKELETON_PARAMETERS = {"rigid": "rigid_skeleton", "freeze_after_s": "skeleton_freeze_after_s",
                       "height_m": "wearer_height_m", "min_confidence": "skeleton_min_confidence"}


def _default_parameters():
    config, stream, skeleton = OptimizerConfig(), StreamSettings(), SkeletonSettings()
    values = {
        "local_prior": "shipped",
        "global_prior": "shipped",
        "calibration": "",
        "segment_length": config.segment_length,
        "segment_overlap": config.overlap,
        "iterations": config.iterations,
        "line_search": config.line_search,
        "output_sigma_frames": config.output_sigma_frames,
        "latency_mode": "sliding",
        "sliding_iterations": config.sliding_iterations,
        "sliding_pad_frames": config.sliding_pad_frames,
        "sliding_measurement_gain": config.sliding_measurement_gain,
        "sliding_measurement_lowpass_frames": config.sliding_measurement_lowpass_frames,
        "scale_mode": config.scale_mode,
        "pose_source": "odometry",
        "odometry_topic": topics.CAMERA_ODOM,
        "pose_topic": topics.CAMERA_POSE,
        "pose_tolerance_s": stream.pose_tolerance_s,
        "pose_wait_s": stream.pose_wait_s,
        "idle_flush_s": stream.idle_flush_s,
        "odometry_keep_s": stream.odometry_keep_s,
        "world_frame": topics.WORLD_FRAME,
        "threads": 1,
        "qos_depth": topics.POSE_DEPTH,
        "diagnostics_period_s": 1.0,
    }
    values.update({name: getattr(skeleton, field) for field, name in SKELETON_PARAMETERS.items()})
    values.update({f"local_weights.{t}": getattr(config.local_weights, t) for t in _LOCAL_TERMS})
    values.update({f"global_weights.{t}": getattr(config.global_weights, t) for t in _GLOBAL_TERMS})
    return values


# The defaults are those of the offline benchmark (OptimizerConfig), so a live run and
# `egomocap eval` of the same inputs agree. Mirrored in config/global_optimizer.yaml (a test keeps
# the two equal).
DEFAULT_PARAMETERS = _default_parameters()


def optimizer_config(values):
    """OptimizerConfig, StreamSettings and SkeletonSettings of the node's parameters;
    ParameterError naming the first one the optimiser cannot use."""
    def checked(build, **kwargs):
        try:
            return build(**kwargs)
        except ValueError as err:
            raise ParameterError(f"parameters: {err}") from None

    for name in ("pose_source", "scale_mode", "latency_mode"):
        allowed = {"pose_source": ("odometry", "pose"), "scale_mode": ("metric", "body"),
                   "latency_mode": ("segment", "sliding")}[name]
        if values[name] not in allowed:
            raise ParameterError(f"parameter '{name}' must be one of {', '.join(allowed)}, got {values[name]!r}")
    for name in ("threads", "qos_depth"):
        if values[name] < 1:
            raise ParameterError(f"parameter '{name}' must be at least 1, got {values[name]}")
    if not values["diagnostics_period_s"] > 0:
        raise ParameterError(f"parameter 'diagnostics_period_s' must be positive, got {values['diagnostics_period_s']}")
    default = OptimizerConfig()
    local = replace(default.local_weights, **{t: values[f"local_weights.{t}"] for t in _LOCAL_TERMS})
    world = replace(default.global_weights, **{t: values[f"global_weights.{t}"] for t in _GLOBAL_TERMS})
    config = checked(OptimizerConfig, segment_length=values["segment_length"], overlap=values["segment_overlap"],
                     iterations=values["iterations"], line_search=values["line_search"],
                     sliding_iterations=values["sliding_iterations"],
                     sliding_pad_frames=values["sliding_pad_frames"],
                     sliding_measurement_gain=values["sliding_measurement_gain"],
                     sliding_measurement_lowpass_frames=values["sliding_measurement_lowpass_frames"],
                     output_sigma_frames=values["output_sigma_frames"], scale_mode=values["scale_mode"],
                     local_weights=local, global_weights=world)
    stream = checked(StreamSettings, pose_tolerance_s=values["pose_tolerance_s"], pose_wait_s=values["pose_wait_s"],
                     idle_flush_s=values["idle_flush_s"], odometry_keep_s=values["odometry_keep_s"])
    try:
        skeleton = SkeletonSettings(**{field: values[name] for field, name in SKELETON_PARAMETERS.items()})
    except ValueError as err:  # its message starts with the field's name: say the parameter's
        field, rest = str(err).split(" ", 1)
        raise ParameterError(f"parameter '{SKELETON_PARAMETERS[field]}' {rest}") from None
    return config, stream, skeleton


class GlobalOptimizerNode(Node):
    def __init__(self):
        super().__init__("ego_global_optimizer")
        self.parameters = declare_parameters(self, DEFAULT_PARAMETERS)
        log_parameters(self, self.parameters)
        p = self.parameters
        config, stream, skeleton = optimizer_config(p)
        import torch

        from ego_msgs_py.crop import heatmap_camera
        from ego_msgs_py.fisheye import load_camera

        torch.set_num_threads(p["threads"])
        # /ego/heatmaps is a grid over the heatmap camera whatever the wearer's camera (the
        # estimator maps each frame into it), so the reprojection term projects with that camera.
        camera = heatmap_camera()
        try:
            if p["calibration"]:  # no longer needed; a file that once was required is still checked
                wearer = load_camera(p["calibration"])
                self.get_logger().info(f"parameter 'calibration' ({wearer.name or p['calibration']}) is not needed: "
                                       f"{topics.HEATMAPS} is over the heatmap camera ({camera.name}) whatever "
                                       "the wearer's camera")
            local_prior = load_motion_prior(p["local_prior"], "local")
            global_prior = load_motion_prior(p["global_prior"], "global")
        except ValueError as err:
            raise ParameterError(str(err)) from None
        sliding = None
        if p["latency_mode"] == "sliding":
            from .sliding import SlidingOptimizer

            sliding = SlidingOptimizer(camera, local_prior, global_prior, config)
        self.live = LiveOptimizer(SequenceOptimizer(camera, local_prior, global_prior, config), stream,
                                  skeleton=skeleton, sliding=sliding)
        self.live.warm_up(local_prior.mean.double().numpy().reshape(-1, 3))  # the prior's mean pose
        self.world_frame = p["world_frame"]
        self.log = ThrottledLog(self.get_logger())

        depth = p["qos_depth"]
        self.global_pub = self.create_publisher(PoseArray, topics.GLOBAL_POSE, topics.qos(depth))
        self.local_pub = self.create_publisher(PoseArray, topics.LOCAL_POSE_OPTIMIZED, topics.qos(depth))
        self.refined_pub = (self.create_publisher(PoseArray, topics.GLOBAL_POSE_REFINED, topics.qos(depth))
                            if sliding is not None else None)
        self.joints_pub = self.create_publisher(PointCloud2, topics.GLOBAL_JOINTS, topics.qos(depth))
        self.skeleton_pub = self.create_publisher(MarkerArray, topics.GLOBAL_SKELETON, topics.qos(topics.MARKER_DEPTH))
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, topics.qos(10))
        self.create_subscription(Image, topics.HEATMAPS, self._on_heatmaps, topics.qos(depth))
        self.create_subscription(PoseArray, topics.LOCAL_POSE, self._on_local_pose, topics.qos(depth))
        if p["pose_source"] == "odometry":
            self.pose_topic = p["odometry_topic"]
            self.create_subscription(Odometry, self.pose_topic, self._on_camera_pose,
                                     topics.qos(topics.ODOMETRY_DEPTH))
        else:
            self.pose_topic = p["pose_topic"]
            self.create_subscription(PoseStamped, self.pose_topic, self._on_camera_pose,
                                     topics.qos(topics.ODOMETRY_DEPTH))
        self.create_timer(p["diagnostics_period_s"], self._publish_diagnostics)
        self._wake = threading.Event()
        self._stopping = False
        self.worker = threading.Thread(target=self._work, name="optimizer", daemon=True)
        self.worker.start()
        self.get_logger().info(f"optimising {topics.HEATMAPS} + {topics.LOCAL_POSE} with camera poses from "
                               f"{self.pose_topic} into {topics.GLOBAL_POSE}")

    # ------------------------------------------------------------------ inputs

    def _reject(self, topic, msg, err):
        self.log.error(f"{topic}: message at {convert.stamp_to_seconds(msg.header.stamp):.3f} s skipped: {err}")

    def _on_heatmaps(self, msg):
        try:
            self.live.add_heatmaps(convert.stamp_to_seconds(msg.header.stamp), convert.image_to_heatmaps(msg),
                                   msg.header)
        except ValueError as err:  # MessageError too
            self._reject(topics.HEATMAPS, msg, err)
        self._wake.set()

    def _on_local_pose(self, msg):
        try:
            self.live.add_local_pose(convert.stamp_to_seconds(msg.header.stamp), convert.pose_array_to_joints(msg),
                                     msg.header)
        except ValueError as err:
            self._reject(topics.LOCAL_POSE, msg, err)
        self._wake.set()

    def _on_camera_pose(self, msg):
        to_matrix = convert.odometry_to_matrix if isinstance(msg, Odometry) else convert.pose_stamped_to_matrix
        stamp = convert.stamp_to_seconds(msg.header.stamp)
        try:
            matrix = to_matrix(msg)
        except ValueError as err:  # NaN or a zero quaternion
            self.live.refuse_camera_pose()
            self.log.error(f"{self.pose_topic}: sample at {stamp:.3f} s refused: {err}")
            return
        try:
            note = self.live.add_camera_pose(stamp, matrix)
        except ValueError as err:
            self.log.error(f"{self.pose_topic}: sample refused: {err}")
            return
        if note:
            self.get_logger().warning(f"{self.pose_topic}: {note}")
        self._wake.set()

    # ------------------------------------------------------------------ optimisation and outputs

    def _work(self):
        while not self._stopping:
            self._wake.wait(0.01)  # also wakes for the odometry wait and the idle flush
            self._wake.clear()
            try:
                results = self.live.process()
            except Exception as err:  # an optimiser failure must not end the stream silently
                self.log.error(f"segment optimisation failed: {err!r}")
                continue
            try:
                for result in results:
                    self._publish(result)
            except Exception:
                if not self.context.ok():
                    return  # Ctrl-C shut rclpy down while these frames were optimised
                raise

    def _publish(self, result):
        header = result.source
        world_header = convert.make_header(0.0, self.world_frame)
        world_header.stamp = header.stamp
        if result.refined:
            poses = (PoseArray(header=world_header) if result.pose_source == "none" else
                     convert.joints_to_pose_array(result.world, world_header, result.world_orientations))
            self.refined_pub.publish(poses)
            return
        if result.pose_source == "none":
            self.global_pub.publish(PoseArray(header=world_header))
            self.joints_pub.publish(convert.joints_to_point_cloud(result.world, result.confidence, world_header))
            self.log.warning(f"{topics.GLOBAL_POSE}: no camera pose known yet from {self.pose_topic}: "
                                        "frames published without poses")
        else:
            self.global_pub.publish(convert.joints_to_pose_array(result.world, world_header, result.world_orientations))
            self.joints_pub.publish(convert.joints_to_point_cloud(result.world, result.confidence, world_header))
            self.skeleton_pub.publish(convert.joints_to_marker_array(result.world, world_header, result.confidence))
        self.local_pub.publish(convert.joints_to_pose_array(result.local, header, result.local_orientations))

    def _publish_diagnostics(self):
        warn, message, figures = self.live.report()
        status = DiagnosticStatus(level=DiagnosticStatus.WARN if warn else DiagnosticStatus.OK,
                                  name=topics.OPTIMIZER_STATUS, hardware_id="ego_mocap", message=message,
                                  values=[KeyValue(key=k, value=f"{v:g}") for k, v in figures.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(msg)
        if warn:
            self.log.warning(f"{topics.GLOBAL_POSE}: {message}")

    def destroy_node(self):
        self._stopping = True
        self._wake.set()
        self.worker.join(timeout=5.0)
        return super().destroy_node()


def main(args=None):
    exit_process(run_node(GlobalOptimizerNode, args))


if __name__ == "__main__":
    sys.exit(main())

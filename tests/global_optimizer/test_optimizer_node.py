"""The optimiser node over real DDS (a separate process on loopback), fed by an in-test peer as
the estimator node and a SLAM system would: one /ego/global_pose per frame with the frame's stamp,
equal to the offline optimisation; bad and stopped odometry logged and survived; diagnostics."""

import sys
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, PointCloud2
from visualization_msgs.msg import MarkerArray

from ego_global_optimizer.live import heatmap_confidence
from ego_global_optimizer.optimizer import OptimizerConfig, optimize_sequence
from ego_global_optimizer.priors import load_motion_prior
from ego_global_optimizer.rigid import AvatarStream, SkeletonSettings
from ego_msgs_py import convert, topics
from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.fisheye import FisheyeCamera
from egomocap.synth.dataset import egocentric_clip

from data_files import CALIBRATIONS, FULL_DATA, WALK, needs_full_data
from ros_peer import InTestNode

NODE = Path(sys.executable).parent / "ego-global-optimizer"
T0 = 1_700_000_000.0
FRAMES = 40


@pytest.fixture(scope="module")
def walk():
    camera = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    clip, local, cam_to_world = egocentric_clip(WALK)
    local, cam_to_world = local[:FRAMES].astype(np.float64), cam_to_world[:FRAMES]
    rng = np.random.default_rng(9)
    uv = camera.project(local.reshape(-1, 3)).reshape(-1, 15, 2) + rng.normal(0.0, 8.0, (FRAMES, 15, 2))
    init = camera.unproject(uv.reshape(-1, 2), np.linalg.norm(local, axis=-1).ravel()).reshape(local.shape)
    heatmaps = np.stack([MO2CAP2_CROP.gaussian_heatmaps(frame, 1.5) for frame in uv]).astype(np.float32)
    return {"camera": camera, "heatmaps": heatmaps, "init": init, "cam_to_world": cam_to_world}


class Peer(InTestNode):
    """Publishes estimator outputs and odometry; collects the optimiser's outputs."""

    def __init__(self):
        super().__init__("optimizer_peer")
        depth = topics.POSE_DEPTH
        self.heatmaps = self.node.create_publisher(Image, topics.HEATMAPS, topics.qos(depth))
        self.local = self.node.create_publisher(PoseArray, topics.LOCAL_POSE, topics.qos(depth))
        self.odometry = self.node.create_publisher(Odometry, topics.CAMERA_ODOM, topics.qos(topics.ODOMETRY_DEPTH))
        self.received = {topics.GLOBAL_POSE: [], topics.LOCAL_POSE_OPTIMIZED: [], topics.GLOBAL_SKELETON: [],
                         topics.GLOBAL_JOINTS: [], topics.DIAGNOSTICS: []}
        for topic, kind in ((topics.GLOBAL_POSE, PoseArray), (topics.LOCAL_POSE_OPTIMIZED, PoseArray),
                            (topics.GLOBAL_SKELETON, MarkerArray), (topics.GLOBAL_JOINTS, PointCloud2),
                            (topics.DIAGNOSTICS, DiagnosticArray)):
            self.node.create_subscription(kind, topic, self.received[topic].append, topics.qos(200))


    def connected(self, timeout=30):
        return self.spin_until(lambda: self.heatmaps.get_subscription_count() >= 1
                               and self.odometry.get_subscription_count() >= 1
                               and self.node.count_publishers(topics.GLOBAL_POSE) >= 1, timeout)

    def send_frame(self, walk, i, stamp, odometry=None, nan_odometry=False):
        if odometry is not None:
            msg = convert.matrix_to_odometry(odometry, convert.make_header(stamp, topics.WORLD_FRAME),
                                             topics.CAMERA_FRAME)
            if nan_odometry:  # what a SLAM system that lost track may send
                msg.pose.pose.position.x = float("nan")
            self.odometry.publish(msg)
        header = convert.make_header(stamp, topics.CAMERA_FRAME)
        self.heatmaps.publish(convert.heatmaps_to_image(walk["heatmaps"][i], header))
        self.local.publish(convert.joints_to_pose_array(walk["init"][i], header))
        self.spin_until(lambda: False, 0.04)  # 25 fps

    def stamps(self, topic):
        return [convert.stamp_to_seconds(m.header.stamp) for m in self.received[topic]]





def test_node_publishes_one_optimised_pose_per_frame_and_survives_bad_odometry(processes, walk):
    # A wearer height given: the limbs are rigid from the first frame (a measured skeleton would
    # freeze only after 5 s).
    node = processes.start([str(NODE), "--ros-args", "-p", f"calibration:={CALIBRATIONS['mo2cap2']}",
                            "-p", "idle_flush_s:=0.5", "-p", "wearer_height_m:=1.7", "-p", "latency_mode:=segment"])
    processes.wait_for_output(node, "optimising")
    peer = Peer()
    stamps = T0 + np.arange(FRAMES) / 25.0
    try:
        assert peer.connected(), processes.output(node)
        # First stream: every frame with its odometry.
        for i in range(20):
            peer.send_frame(walk, i, stamps[i], walk["cam_to_world"][i])
        assert peer.spin_until(lambda: len(peer.received[topics.GLOBAL_POSE]) == 20, 20), processes.output(node)
        live = np.stack([convert.pose_array_to_joints(m) for m in peer.received[topics.GLOBAL_POSE]])
        offline = optimize_sequence(walk["camera"], load_motion_prior("shipped", "local"),
                                    load_motion_prior("shipped", "global"), walk["heatmaps"][:20], walk["init"][:20],
                                    walk["cam_to_world"][:20], OptimizerConfig())
        avatar = AvatarStream(SkeletonSettings(height_m=1.7))
        confidence = [heatmap_confidence(maps) for maps in walk["heatmaps"][:20]]
        expected = [avatar.pose(stamps[i], offline.world[i], offline.local[i], confidence[i]) for i in range(20)]
        np.testing.assert_allclose(live, [e.world for e in expected], atol=1e-4)  # torch threads may differ: sub-mm
        assert peer.spin_until(lambda: all(len(peer.received[t]) == 20 for t in (
            topics.LOCAL_POSE_OPTIMIZED, topics.GLOBAL_JOINTS)), 5)
        for topic, name in ((topics.GLOBAL_POSE, "world"), (topics.LOCAL_POSE_OPTIMIZED, "local")):
            orientations = np.stack([convert.pose_array_to_orientations(m) for m in peer.received[topic][:20]])
            np.testing.assert_allclose(orientations, [getattr(e, f"{name}_orientations") for e in expected], atol=1e-3)
        clouds = [convert.point_cloud_to_joints(m) for m in peer.received[topics.GLOBAL_JOINTS]]
        np.testing.assert_allclose(np.stack([c[0] for c in clouds]), live, atol=1e-5)  # float32 points
        np.testing.assert_allclose(np.stack([c[1] for c in clouds]), confidence, atol=1e-6)
        assert all((c[2] == np.arange(15)).all() for c in clouds)
        assert [m.header.stamp for m in peer.received[topics.GLOBAL_JOINTS]] == \
            [m.header.stamp for m in peer.received[topics.GLOBAL_POSE][:20]]
        assert peer.stamps(topics.GLOBAL_POSE) == pytest.approx(list(stamps[:20]), abs=1e-9)
        assert {m.header.frame_id for m in peer.received[topics.GLOBAL_POSE]} == {topics.WORLD_FRAME}
        assert {m.header.frame_id for m in peer.received[topics.LOCAL_POSE_OPTIMIZED]} == {topics.CAMERA_FRAME}

        # Second stream: a NaN sample, a stale one, then odometry stops for frames 26-33 and comes back.
        for i in range(20, FRAMES):
            odometry = None if 26 <= i < 34 else walk["cam_to_world"][i]
            if i == 22:
                peer.odometry.publish(convert.matrix_to_odometry(
                    walk["cam_to_world"][i], convert.make_header(stamps[10], topics.WORLD_FRAME)))
            peer.send_frame(walk, i, stamps[i], odometry, nan_odometry=i == 23)
        everything = lambda: all(len(peer.received[t]) == FRAMES  # noqa: E731
                                 for t in (topics.GLOBAL_POSE, topics.LOCAL_POSE_OPTIMIZED))
        assert peer.spin_until(everything, 20), processes.output(node)
        assert peer.stamps(topics.GLOBAL_POSE) == pytest.approx(list(stamps), abs=1e-9)
        assert all(len(m.poses) == 15 for m in peer.received[topics.GLOBAL_POSE])
        processes.wait_for_output(node, "is not newer than the last sample")
        processes.wait_for_output(node, "is not finite")

        assert peer.spin_until(lambda: any(
            {kv.key: kv.value for kv in d.status[0].values}.get("frames_out") == str(FRAMES)
            for d in peer.received[topics.DIAGNOSTICS]), 5)
        figures = {kv.key: float(kv.value) for kv in peer.received[topics.DIAGNOSTICS][-1].status[0].values}
        assert figures["odometry_refused"] == 2 and figures["frames_without_odometry"] >= 8
        assert figures["frames_in"] == FRAMES and figures["segment_ms_p50"] > 0
        assert node.poll() is None
    finally:
        peer.close()
    assert processes.interrupt(node) == 0
    assert "Traceback" not in processes.output(node)


def test_sliding_mode_publishes_each_frame_then_its_refined_pose(processes, walk):
    from ego_global_optimizer.sliding import optimize_sliding

    node = processes.start([str(NODE), "--ros-args", "-p", f"calibration:={CALIBRATIONS['mo2cap2']}"])  # the default
    processes.wait_for_output(node, "optimising")
    peer = Peer()
    refined = []
    peer.node.create_subscription(PoseArray, topics.GLOBAL_POSE_REFINED, refined.append, topics.qos(200))
    stamps = T0 + np.arange(20) / 25.0
    try:
        assert peer.connected(), processes.output(node)
        for i in range(20):
            peer.send_frame(walk, i, stamps[i], walk["cam_to_world"][i])
        assert peer.spin_until(lambda: len(peer.received[topics.GLOBAL_POSE]) == 20 and len(refined) == 20, 20), \
            processes.output(node)
        priors = load_motion_prior("shipped", "local"), load_motion_prior("shipped", "global")
        inputs = walk["heatmaps"][:20], walk["init"][:20], walk["cam_to_world"][:20]
        sliding = optimize_sliding(walk["camera"], *priors, *inputs, OptimizerConfig())
        segment = optimize_sequence(walk["camera"], *priors, *inputs, OptimizerConfig())
        live = np.stack([convert.pose_array_to_joints(m) for m in peer.received[topics.GLOBAL_POSE]])
        np.testing.assert_allclose(live, sliding.world, atol=1e-4)  # the first 5 s: not yet rigid
        np.testing.assert_allclose(np.stack([convert.pose_array_to_joints(m) for m in refined]), segment.world,
                                   atol=1e-4)
        assert [m.header.stamp for m in refined] == [m.header.stamp for m in peer.received[topics.GLOBAL_POSE]]
    finally:
        peer.close()
    assert processes.interrupt(node) == 0


def test_bad_parameters_are_one_clear_line(processes):
    import subprocess

    for args, message in ((["-p", "segment_length:=8"], "segment_length must be 10"),
                          (["-p", "pose_source:=gps"], "parameter 'pose_source' must be one of odometry, pose"),
                          (["-p", "wearer_height_m:=-1.7"], "parameter 'wearer_height_m' must be a height in metres"),
                          (["-p", "latency_mode:=fast"], "parameter 'latency_mode' must be one of segment, sliding"),
                          (["-p", "output_sigma_frames:=-1.0"], "output_sigma_frames must be 0 (off) or positive"),
                          (["-p", f"calibration:={CALIBRATIONS['mo2cap2']}", "-p", "local_prior:=/no/such.pt"],
                           "motion prior /no/such.pt: cannot load")):
        result = subprocess.run([str(NODE), "--ros-args", "-p", f"calibration:={CALIBRATIONS['mo2cap2']}", *args],
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and message in result.stderr, result.stderr
        assert "Traceback" not in result.stderr


@needs_full_data
def test_a_foreign_bags_odometry_reaches_the_optimiser_with_a_remap(processes):
    """nav2_turtlebot.mcap (recorded by others): its /odom played onto the optimiser's input."""
    node = processes.start([str(NODE), "--ros-args", "-p", f"calibration:={CALIBRATIONS['mo2cap2']}"])
    processes.wait_for_output(node, "optimising")
    play = processes.start([sys.executable, "-m", "egomocap.cli", "bag", "play",
                            str(FULL_DATA / "bags" / "nav2_turtlebot.mcap"), "--topics", "/odom",
                            "--remap", f"/odom:={topics.CAMERA_ODOM}", "--rate", "10",  # 270 Hz
                            "--wait-for-subscribers", "20"])
    peer = Peer()
    try:
        def samples():
            values = [{kv.key: kv.value for kv in d.status[0].values} for d in peer.received[topics.DIAGNOSTICS]]
            return int(float(values[-1]["odometry_samples"])) if values else 0

        assert peer.spin_until(lambda: play.poll() is not None and samples() == 2639, 40), processes.output(play)
        assert play.returncode == 0
        figures = {kv.key: float(kv.value) for kv in peer.received[topics.DIAGNOSTICS][-1].status[0].values}
        assert figures["odometry_refused"] == 0
    finally:
        peer.close()
    assert processes.interrupt(node) == 0

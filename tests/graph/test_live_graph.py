"""The whole graph live: a 20 s bag of a held-out clip played at its recorded timing into both
nodes (separate processes, real DDS on loopback, the default sliding mode), the outputs recorded
by `egomocap bag record`; one /ego/global_pose and one /ego/global_pose/refined per frame with the
frame's stamp, equal to the offline `egomocap eval` of the same clip (methods "ours_sliding" and
"ours_rigid"), rigid after its first 5 s and exported to a BVH that gives it back. Then the
estimator node is restarted mid-stream, and the graph survives a truncated bag."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from ego_msgs_py import topics
from ego_msgs_py.skeleton import JOINT_NAMES
from egomocap.bags.export import recording_poses, rigidity_figures, write_bvh
from egomocap.bags.making import make_bag
from egomocap.eval.inputs import prepare_clip
from egomocap.eval.methods import rigid_poses
from egomocap.eval.metrics import pose_metrics
from egomocap.runs.demo import METRIC_KEYS
from egomocap.runs.live import latency_figures, live_results, live_run

from bvh_reader import bvh_to_ros, read_bvh
from data_files import CALIBRATIONS, DEMO_CLIP, LOSSLESS_ESTIMATOR

pytestmark = pytest.mark.ros

CLIP = DEMO_CLIP  # test split: held out from training
FRAMES = 500  # 20 s at 25 fps


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("live") / "bag"
    make_bag(CLIP, path, CALIBRATIONS["mo2cap2"], max_frames=FRAMES, storage="mcap")
    return path


# The offline eval sees every frame's camera pose and one unbroken stream. Live, beside two busy
# loops, the lossless estimator fell more than the optimiser's 10 s of odometry behind the player,
# and 79 of 500 frames found their samples gone (held poses: counted in /diagnostics, but no longer
# the offline computation). Here odometry is kept for the whole bag, and a stalled stream is not
# flushed early.
PATIENT_OPTIMIZER = {"odometry_keep_s": 60.0, "idle_flush_s": 5.0}


def recorded_world(recording, topic, stamps_in):
    """(N, 15, 3) world poses recorded on ``topic`` per played frame (NaN where none), each frame once."""
    from ego_msgs_py import convert
    from egomocap.bags.reading import read_messages

    index = {int(s): i for i, s in enumerate(stamps_in)}
    world, seen = np.full((len(stamps_in), 15, 3), np.nan), []
    for _, msg in read_messages(recording, topic):
        seen.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        world[index[seen[-1]]] = convert.pose_array_to_joints(msg)
    assert sorted(seen) == list(stamps_in), f"{topic}: not one message per frame"
    return world


def test_live_output_equals_the_offline_eval_frame_for_frame(bag, tmp_path):
    run = live_run(bag, tmp_path, CALIBRATIONS["mo2cap2"], dict(os.environ), progress=lambda line: None,
                   estimator_parameters=LOSSLESS_ESTIMATOR, optimizer_parameters=PATIENT_OPTIMIZER)
    live = live_results(bag, run.recording)
    assert len(live.stamps_in) == FRAMES
    assert sorted(live.stamps_out) == list(live.stamps_in), run.record_output  # each frame once, its own stamp
    assert np.isfinite(live.world).all()

    offline_dir = tmp_path / "offline"
    subprocess.run([sys.executable, "-m", "egomocap.cli", "eval", "--mocap", str(CLIP), "--max-frames", str(FRAMES),
                    "--methods", "ours", "ours_rigid", "ours_sliding", "--calibration", str(CALIBRATIONS["mo2cap2"]),
                    "--environments", "none",  # as make_bag renders by default: a room
                    "--jobs", "1", "--out", str(offline_dir / "REPORT.json"), "--save-predictions", str(offline_dir)],
                   check=True, capture_output=True, timeout=600)
    offline = np.load(next(offline_dir.glob("*.npz")))
    np.testing.assert_allclose(live.gt, offline["gt_global"], atol=1e-6)
    # As published: the sliding window's poses, fitted to the rigid skeleton after 5 s as the node
    # does; the refined ones are the segment mode's ("ours_rigid").
    heatmaps = prepare_clip(CLIP, CALIBRATIONS["mo2cap2"], estimator="shipped", max_frames=FRAMES).heatmaps
    published = rigid_poses(offline["ours_sliding"], heatmaps)
    refined = recorded_world(run.recording, topics.GLOBAL_POSE_REFINED, live.stamps_in)
    for name, got, expected in (("sliding", live.world, published), ("refined", refined, offline["ours_rigid"])):
        difference_mm = 1000 * np.linalg.norm(got - expected, axis=-1)
        print(f"live {name} - offline: {difference_mm.max():.4f} mm at most")
        assert difference_mm.max() < 1.0, f"live {name} differs from offline by up to {difference_mm.max():.3f} mm"
    expected = pose_metrics(published, offline["gt_global"], 25.0)
    for key in METRIC_KEYS[:3]:
        assert live.metrics[key] == pytest.approx(expected[key], abs=0.1), key
    figures = latency_figures(live.latency_ms)
    print(f"live graph latency: {figures}")
    assert len(live.latency_ms) == FRAMES

    # Avatar output (#16): after the first 5 s a rigid skeleton, orientations along the bones,
    # and a BVH whose forward kinematics give back the published poses.
    stamps, joints, orientations = recording_poses(run.recording)
    rigidity = rigidity_figures(stamps, joints, orientations)
    print(f"live skeleton after 5 s: {rigidity}")
    assert rigidity["bone_length_std_mm_max"] <= 1.0 and rigidity["orientation_error_deg_p99"] <= 2.0
    write_bvh(tmp_path / "capture.bvh", stamps, joints)
    positions, frame_time = read_bvh(tmp_path / "capture.bvh")
    back = np.stack([bvh_to_ros(positions[name]) for name in JOINT_NAMES], axis=1)
    later = stamps - stamps[0] >= 5.0 - 1e-6
    round_trip_mm = 1000.0 * np.linalg.norm(back[later] - joints[later], axis=-1).max()
    print(f"BVH round trip after 5 s: {round_trip_mm:.4f} mm at most; frame time {frame_time} s")
    assert round_trip_mm <= 1.0 and frame_time == pytest.approx(0.04)


def test_a_bag_with_camera_info_runs_the_graph_without_a_calibration(bag, tmp_path):
    """No calibration anywhere: the estimator takes the camera from the bag's CameraInfo (the
    training lens as its Kannala-Brandt fit, so its frames are remapped), and every frame comes out."""
    run = live_run(bag, tmp_path, None, dict(os.environ), progress=lambda line: None,
                   estimator_parameters=LOSSLESS_ESTIMATOR, optimizer_parameters=PATIENT_OPTIMIZER)
    live = live_results(bag, run.recording)
    assert sorted(live.stamps_out) == list(live.stamps_in) and len(live.stamps_in) == FRAMES
    assert np.isfinite(live.world).all()
    log = (tmp_path / "logs" / "ego_pose_estimator.log").read_text()
    assert f"camera from {topics.CAMERA_INFO}: 1280x1024 kannala_brandt" in log and "Traceback" not in log
    assert f"parameter 'calibration' is empty: waiting for the camera on {topics.CAMERA_INFO}" in log
    print(f"live without a calibration: {({k: round(live.metrics[k], 1) for k in METRIC_KEYS[:3]})}")
    assert live.metrics["global_mpjpe_mm"] < 150.0


def truncated_copy(bag, folder, fraction=0.6):
    """A copy of ``bag`` whose storage file is cut short, as a recorder killed mid-write leaves it."""
    copy = folder / "truncated"
    shutil.copytree(bag, copy)
    storage = next(copy.glob("*.mcap"))
    with open(storage, "r+b") as f:
        f.truncate(int(storage.stat().st_size * fraction))
    return copy


def test_a_truncated_bag_and_a_restarted_estimator_node_leave_the_graph_running(bag, tmp_path):
    """The truncated bag, then the good one with the estimator restarted mid-stream, then the
    truncated one again, which the restarted node must take whole."""
    truncated = truncated_copy(bag, tmp_path, fraction=0.3)

    def restart_estimator_mid_stream(graph, player, played, probe):
        if played == bag:
            probe.take(topics.GLOBAL_POSE)  # the truncated bag's stamps are the same as the first ones here
            assert probe.wait_until(lambda: probe.count(topics.GLOBAL_POSE) >= 75, 60), "no output before the restart"
            graph.restart("ego_pose_estimator")  # about 3 s down: torch, the model

    run = live_run([truncated, bag, truncated], tmp_path, CALIBRATIONS["mo2cap2"], dict(os.environ),
                   progress=lambda line: None, during_play=restart_estimator_mid_stream,
                   estimator_parameters=LOSSLESS_ESTIMATOR)
    statuses = [status for status, _ in run.plays]
    output = run.plays[0][1]
    assert statuses == [1, 0, 1] and "damaged" in output and "messages" in output, output
    assert run.restarts == 1
    live = live_results(bag, run.recording)
    stamps = np.array(live.stamps_out)
    starts = [0, *(np.flatnonzero(np.diff(stamps) < 0) + 1), len(stamps)]  # each play starts the stamps over
    assert len(starts) == 4, f"expected the output of three plays, got {len(starts) - 1}"
    prefix, second, again = (stamps[a:b] for a, b in zip(starts, starts[1:]))
    assert 0 < len(prefix) < FRAMES * 0.4, "the truncated bag's prefix should have come through"
    # Frames played while the estimator was down are gone; every frame the optimiser got came
    # out once, in order, and the output resumed after the restart.
    assert len(set(second.tolist())) == len(second) and (np.diff(second) > 0).all()
    gap = np.diff(second) / 1e9
    assert gap.max() > 0.5, "no gap: was the estimator restarted?"
    assert second[-1] == live.stamps_in[-1], "the output did not resume to the bag's last frame after the restart"
    assert again.tolist() == prefix.tolist(), "the restarted estimator lost frames of the next play"
    for log in ("ego_pose_estimator", "ego_global_optimizer"):
        assert "Traceback" not in (tmp_path / "logs" / f"{log}.log").read_text()

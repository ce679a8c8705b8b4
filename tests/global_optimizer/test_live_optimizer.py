"""The optimiser node's ROS-free core: frames fed as the topics deliver them (halves, odometry,
gaps, restarts) come out once each, in order, equal to the offline optimisation of the same
inputs; what cannot be used is refused and counted."""

import numpy as np
import pytest

from ego_global_optimizer.live import LiveOptimizer, StreamSettings
from ego_global_optimizer.optimizer import OptimizerConfig, SequenceOptimizer, optimize_sequence
from ego_msgs_py.crop import MO2CAP2_CROP
from egomocap.synth.dataset import egocentric_clip

from data_files import WALK

T0 = 1_700_000_000.0
FPS = 25.0


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


@pytest.fixture(scope="module")
def walk(camera):
    """36 frames of a real walk with noisy 2D joints, and odometry lost for frames 12-17."""
    clip, local, cam_to_world = egocentric_clip(WALK)
    local, cam_to_world = local[:36].astype(np.float64), cam_to_world[:36].copy()
    rng = np.random.default_rng(5)
    uv = camera.project(local.reshape(-1, 3)).reshape(-1, 15, 2) + rng.normal(0.0, 8.0, (36, 15, 2))
    init = camera.unproject(uv.reshape(-1, 2), np.linalg.norm(local, axis=-1).ravel()).reshape(local.shape)
    heatmaps = np.stack([MO2CAP2_CROP.gaussian_heatmaps(frame, 1.5) for frame in uv]).astype(np.float32)
    slam = cam_to_world.copy()
    slam[12:18] = np.nan
    return {"heatmaps": heatmaps, "init": init, "slam": slam, "stamps": T0 + np.arange(36) / FPS}


def live_optimizer(camera, priors, clock, **settings):
    return LiveOptimizer(SequenceOptimizer(camera, *priors, OptimizerConfig()), StreamSettings(**settings), clock)


def feed(live, walk, frames, clock, odometry=True, step_s=1 / FPS):
    """Frames as the graph delivers them: odometry at the image stamp, then the two halves."""
    results = []
    for i in frames:
        stamp = walk["stamps"][i]
        if odometry and np.isfinite(walk["slam"][i]).all():
            live.add_camera_pose(stamp, walk["slam"][i])
        live.add_local_pose(stamp, walk["init"][i], source=("header", i))
        live.add_heatmaps(stamp, walk["heatmaps"][i], source=("other half", i))
        results += live.process()
        clock.now += step_s
    return results


def drain(live, clock, seconds=2.0):
    results = []
    for _ in range(int(seconds / 0.05)):
        clock.now += 0.05
        results += live.process()
    return results


def test_live_frames_equal_the_offline_optimisation(camera, priors, walk):
    clock = Clock()
    live = live_optimizer(camera, priors, clock)
    results = feed(live, walk, range(36), clock)
    assert len(results) < 36 and live.pending() == 36 - len(results)  # the last frames wait for more
    results += drain(live, clock)  # idle: the stream is flushed
    assert [r.source for r in results] == [("header", i) for i in range(36)]
    assert [r.stamp for r in results] == pytest.approx(list(walk["stamps"]), abs=1e-6)
    offline = optimize_sequence(camera, *priors, walk["heatmaps"], walk["init"], walk["slam"], OptimizerConfig())
    np.testing.assert_allclose(np.stack([r.world for r in results]), offline.world, atol=1e-6)
    np.testing.assert_allclose(np.stack([r.local for r in results]), offline.local, atol=1e-6)
    assert [r.pose_source for r in results] == list(offline.pose_source)
    assert {r.pose_source for r in results[12:18]} <= {"interpolated", "held"}  # filled within each segment
    assert live.counts["frames_in"] == live.counts["frames_out"] == 36 and live.counts["flushes"] == 1


def test_a_frame_waits_for_its_odometry_then_goes_on_without(camera, priors, walk):
    clock = Clock()
    live = live_optimizer(camera, priors, clock, pose_wait_s=0.2)
    feed(live, walk, range(9), clock)
    # Frame 9's halves come before its odometry sample: it waits.
    stamp = walk["stamps"][9]
    live.add_local_pose(stamp, walk["init"][9])
    live.add_heatmaps(stamp, walk["heatmaps"][9])
    assert live.process() == [] and live.pending() == 10
    live.add_camera_pose(stamp, walk["slam"][9])
    assert len(live.process()) == 8  # the first segment
    # Odometry stops: each frame waits pose_wait_s at most, then the optimiser holds the last pose.
    results = feed(live, walk, range(10, 26), clock, odometry=False, step_s=0.0)
    assert results == [] and live.pending() == 18
    clock.now += 0.25
    results = live.process() + drain(live, clock)
    assert len(results) == 18 and {r.pose_source for r in results[2:]} == {"held"}
    assert np.isfinite(np.stack([r.world for r in results])).all()
    assert live.counts["odometry_pending"] + live.counts["odometry_missing"] == 16
    warn, message, figures = live.report()
    assert warn and "16 frames without odometry" in message and figures["frames_without_odometry"] == 16


def test_a_frame_waits_for_odometry_that_lags_its_images(camera, priors, walk):
    """SLAM gives each pose 0.12 s after its image (more than pose_tolerance_s): every frame
    waits for it and is tracked, none is filled."""
    clock = Clock()
    live = live_optimizer(camera, priors, clock)
    for i in range(12):
        stamp = walk["stamps"][i]
        live.add_local_pose(stamp, walk["init"][i])
        live.add_heatmaps(stamp, walk["heatmaps"][i])
        if i >= 3:
            live.add_camera_pose(walk["stamps"][i - 3], walk["slam"][i - 3])
        live.process()
        clock.now += 1 / FPS
    for i in range(9, 12):
        live.add_camera_pose(walk["stamps"][i], walk["slam"][i])
    drain(live, clock)
    assert live.counts["odometry_tracked"] == 12 and live.counts["frames_out"] == 12


def test_without_any_odometry_frames_come_out_with_no_world_pose(camera, priors, walk):
    clock = Clock()
    live = live_optimizer(camera, priors, clock)
    results = feed(live, walk, range(12), clock, odometry=False) + drain(live, clock)
    assert len(results) == 12 and {r.pose_source for r in results} == {"none"}
    assert np.isnan(np.stack([r.world for r in results])).all()
    assert np.isfinite(np.stack([r.local for r in results])).all()


def test_bad_odometry_is_refused_and_counted_and_a_jump_back_starts_over(camera, priors, walk):
    live = live_optimizer(camera, priors, Clock())
    pose = walk["slam"][0]
    live.add_camera_pose(T0 + 1.0, pose)
    with pytest.raises(ValueError, match="not finite"):
        live.add_camera_pose(T0 + 1.04, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="not newer than the last"):
        live.add_camera_pose(T0 + 0.9, pose)
    sheared = pose.copy()
    sheared[0, 1] += 0.3
    with pytest.raises(ValueError, match="not a rigid transform"):
        live.add_camera_pose(T0 + 1.08, sheared)
    assert live.counts["odometry_refused"] == 3
    assert "a new odometry stream" in live.add_camera_pose(T0 - 5.0, pose)  # a bag played again
    assert live.counts["odometry_restarts"] == 1


def test_bad_estimator_outputs_are_refused_with_the_reason(camera, priors, walk):
    live = live_optimizer(camera, priors, Clock())
    with pytest.raises(ValueError, match=r"heatmaps at .* expected finite 15x64x64, got 15x32x32"):
        live.add_heatmaps(T0, np.zeros((15, 32, 32)))
    bad = walk["init"][0].copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="local pose at .* with non-finite values"):
        live.add_local_pose(T0, bad)
    assert live.counts["heatmaps_refused"] == live.counts["local_pose_refused"] == 1 and live.pending() == 0


@pytest.mark.parametrize("mode", ["segment", "sliding"])
def test_out_of_order_frames_are_counted_and_a_restarted_stream_is_flushed_first(camera, priors, walk, mode):
    clock = Clock()
    live = (live_optimizer if mode == "segment" else sliding_optimizer)(camera, priors, clock)
    results = feed(live, walk, range(14), clock)
    results += feed(live, walk, [5], clock, odometry=False)  # late by 0.36 s: cannot be optimised in order
    assert live.counts["out_of_order"] == 1
    walk_again = dict(walk, stamps=walk["stamps"] - 10.0)  # the same camera, 10 s earlier stamps
    results += feed(live, walk_again, range(12), clock) + drain(live, clock)
    first = [r for r in results if not r.refined]  # the sliding mode's refined ones too, in their own order
    assert [r.source[1] for r in first] == list(range(14)) + list(range(12))
    if mode == "sliding":
        assert [r.source[1] for r in results if r.refined] == list(range(14)) + list(range(12))
    assert live.counts["streams"] == 1 and live.counts["frames_out"] == 26
    warn, message, figures = live.report()
    assert warn and "1 frames lost" in message and figures["out_of_order_frames"] == 1


def test_unmatched_halves_are_counted(camera, priors, walk):
    clock = Clock()
    live = live_optimizer(camera, priors, clock)
    for i in range(60):  # heatmaps whose local poses never come
        live.add_heatmaps(T0 + i / FPS, walk["heatmaps"][0])
    assert live.counts["unmatched"] == 10 and live.pending() == 0
    assert live.report()[2]["halves_waiting"] == 50
    clock.now += live.settings.idle_flush_s + 0.1  # their partners were lost: counted, not kept
    live.process()
    figures = live.report()[2]
    assert figures["unmatched_halves"] == 60 and figures["halves_waiting"] == 0


def test_settings_are_checked():
    with pytest.raises(ValueError, match="pose_wait_s must be positive"):
        StreamSettings(pose_wait_s=0)
    with pytest.raises(ValueError, match="must not exceed pose_tolerance_s"):
        StreamSettings(pose_tolerance_s=1e-4)


def test_warm_up_leaves_no_trace_in_the_stream(camera, priors, walk):
    clock = Clock()
    live = live_optimizer(camera, priors, clock)
    live.warm_up(priors[0].mean.double().numpy().reshape(-1, 3))
    results = feed(live, walk, range(20), clock) + drain(live, clock)
    offline = optimize_sequence(camera, *priors, walk["heatmaps"][:20], walk["init"][:20], walk["slam"][:20],
                                OptimizerConfig())
    np.testing.assert_allclose(np.stack([r.world for r in results]), offline.world, atol=1e-6)
    assert live.counts["frames_out"] == 20


def test_each_stream_is_published_rigid_once_its_skeleton_froze_with_orientations_and_confidence(camera, priors,
                                                                                                   walk):
    from ego_global_optimizer.live import heatmap_confidence
    from ego_global_optimizer.rigid import AvatarStream, SkeletonSettings, skeleton_measures

    clock = Clock()
    skeleton = SkeletonSettings(freeze_after_s=0.2)  # the estimator's 25 samples a measure decide: frame 24
    live = LiveOptimizer(SequenceOptimizer(camera, *priors, OptimizerConfig()), StreamSettings(), clock, skeleton)
    results = feed(live, walk, range(36), clock) + drain(live, clock)
    walk_again = dict(walk, stamps=walk["stamps"] + 60.0)  # after the idle flush: a new stream, measured afresh
    again = feed(live, walk_again, range(30), clock) + drain(live, clock)
    assert [r.rigid for r in results] == [False] * 24 + [True] * 12
    assert [r.rigid for r in again] == [False] * 24 + [True] * 6
    offline = optimize_sequence(camera, *priors, walk["heatmaps"], walk["init"], walk["slam"], OptimizerConfig())
    avatar = AvatarStream(skeleton)
    expected = [avatar.pose(walk["stamps"][i], offline.world[i], offline.local[i], heatmap_confidence(maps))
                for i, maps in enumerate(walk["heatmaps"])]
    for name in ("world", "local", "world_orientations", "local_orientations"):
        np.testing.assert_allclose(np.stack([getattr(r, name) for r in results]),
                                   np.stack([getattr(e, name) for e in expected]), atol=1e-6)
    np.testing.assert_array_equal(results[0].confidence, heatmap_confidence(walk["heatmaps"][0]))
    assert 0.9 < results[0].confidence.min() <= 1.0  # Gaussian heatmaps of peak 1
    fixed = skeleton_measures(np.stack([r.world for r in results[24:]]))[:, [0, 1, 2, 3, 4, 5, 7, 8, 9, 11, 12, 13]]
    assert fixed.std(axis=0).max() < 1e-9
    figures = live.report()[2]
    assert figures["frames_rigid"] == 18 and figures["skeleton_frozen"] == 0  # the second stream has been flushed


def sliding_optimizer(camera, priors, clock, config=OptimizerConfig(), **settings):
    from ego_global_optimizer.sliding import SlidingOptimizer

    return LiveOptimizer(SequenceOptimizer(camera, *priors, config), StreamSettings(**settings), clock,
                         sliding=SlidingOptimizer(camera, *priors, config))


def test_sliding_mode_gives_each_frame_out_at_once_then_refined_by_its_segment(camera, priors, walk):
    from ego_global_optimizer.sliding import optimize_sliding

    clock = Clock()
    config = OptimizerConfig()
    live = sliding_optimizer(camera, priors, clock, config, pose_wait_s=0.15)
    results, out_at = [], {}
    for i in range(36):
        out = feed(live, walk, [i], clock)
        out_at.update({r.source[1]: i for r in out if not r.refined})
        results += out
    # Each frame on the process() that took it in, but for the start of the odometry gap (frames
    # 12-17): frame 12 waits for its sample while odometry flows, and 13, 14 behind it, until
    # none has come for pose_wait_s (at frame 15); from then on frames go on at once.
    assert out_at == {i: 15 if 12 <= i < 15 else i for i in range(36)}
    results += drain(live, clock)
    first = [r for r in results if not r.refined]
    refined = [r for r in results if r.refined]
    assert [r.source[1] for r in first] == [r.source[1] for r in refined] == list(range(36))
    sliding = optimize_sliding(camera, *priors, walk["heatmaps"], walk["init"], walk["slam"], config)
    segment = optimize_sequence(camera, *priors, walk["heatmaps"], walk["init"], walk["slam"], config)
    np.testing.assert_allclose(np.stack([r.world for r in first]), sliding.world, atol=1e-6)
    np.testing.assert_allclose(np.stack([r.world for r in refined]), segment.world, atol=1e-6)
    assert [r.pose_source for r in first] == list(sliding.pose_source)
    assert list(sliding.pose_source[12:18]) == ["held"] * 6  # causal: lost odometry is held, not interpolated
    figures = live.report()[2]
    assert figures["frames_out"] == 36 and figures["frames_refined"] == 36 and figures["window_ms_p50"] > 0

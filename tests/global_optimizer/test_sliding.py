"""The sliding-window optimiser: each frame's pose on its push, strictly causal, as accurate as the
segment mode within a margin, and the same camera-pose filling."""

from dataclasses import replace

import numpy as np
import pytest

from ego_global_optimizer.optimizer import OptimizerConfig, optimize_sequence
from ego_global_optimizer.sliding import RollingHeatmaps, SlidingOptimizer, optimize_sliding
from ego_msgs_py.crop import MO2CAP2_CROP
from egomocap.eval.metrics import pose_metrics
from egomocap.synth.dataset import egocentric_clip

from data_files import WALK

FRAMES = 60


@pytest.fixture(scope="module")
def walk(camera):
    """60 frames of a real walk seen through noisy 2D joints and distances."""
    clip, local, cam_to_world = egocentric_clip(WALK)
    local, cam_to_world = local[:FRAMES].astype(np.float64), cam_to_world[:FRAMES]
    rng = np.random.default_rng(11)
    uv = camera.project(local.reshape(-1, 3)).reshape(-1, 15, 2) + rng.normal(0.0, 8.0, (FRAMES, 15, 2))
    distance = np.linalg.norm(local, axis=-1) * (1.0 + rng.normal(0.0, 0.05, (FRAMES, 15)))
    init = camera.unproject(uv.reshape(-1, 2), distance.ravel()).reshape(local.shape)
    heatmaps = np.stack([MO2CAP2_CROP.gaussian_heatmaps(frame, 1.5) for frame in uv]).astype(np.float32)
    truth = np.einsum("tij,tkj->tki", cam_to_world[:, :3, :3], local) + cam_to_world[:, None, :3, 3]
    return {"heatmaps": heatmaps, "init": init, "cam_to_world": cam_to_world, "truth": truth}


def test_each_push_gives_out_that_frame_and_later_frames_change_nothing_before(camera, priors, walk):
    optimiser = SlidingOptimizer(camera, *priors)
    results = [optimiser.push(walk["heatmaps"][t], walk["init"][t], walk["cam_to_world"][t], stamp=100 + t)
               for t in range(30)]
    assert [r.index for r in results] == list(range(30)) and [r.stamp for r in results] == list(range(100, 130))
    assert {r.pose_source for r in results} == {"tracked"} and len(optimiser.timing.total_ms) == 30
    other = optimize_sliding(camera, *priors, np.concatenate([walk["heatmaps"][:20], walk["heatmaps"][20:30][::-1]]),
                             np.concatenate([walk["init"][:20], walk["init"][20:30][::-1]]),
                             np.concatenate([walk["cam_to_world"][:20], walk["cam_to_world"][20:30][::-1]]))
    np.testing.assert_array_equal(other.world[:20], np.stack([r.world for r in results[:20]]))  # causal
    assert np.abs(other.world[20:] - np.stack([r.world for r in results[20:]])).max() > 0.01
    assert optimiser.flush() == [] and optimiser.push(walk["heatmaps"][0], walk["init"][0]).index == 0


def test_sliding_is_close_to_the_segment_mode_and_better_than_the_raw_estimate(camera, priors, walk):
    config = OptimizerConfig()
    window = replace(config, sliding_pad_frames=0, sliding_measurement_gain=0.0)  # the plain window's newest frame
    runs = {"sliding": optimize_sliding(camera, *priors, walk["heatmaps"], walk["init"], walk["cam_to_world"], config),
            "window": optimize_sliding(camera, *priors, walk["heatmaps"], walk["init"], walk["cam_to_world"], window),
            "segment": optimize_sequence(camera, *priors, walk["heatmaps"], walk["init"], walk["cam_to_world"], config)}
    raw = np.einsum("tij,tkj->tki", walk["cam_to_world"][:, :3, :3], walk["init"]) + walk["cam_to_world"][:, None, :3, 3]
    figures = {name: pose_metrics(world, walk["truth"], 25.0)["global_mpjpe_mm"]
               for name, world in [("raw", raw)] + [(k, v.world) for k, v in runs.items()]}
    print("Global MPJPE (mm):", {k: round(v, 1) for k, v in figures.items()})
    # Measured: the plain window 25.5 mm, against 19.8 for the segment mode (which sees 8 frames
    # ahead) and 52.3 raw; the default 31.3. This clip's noise is white, 8 px independent per
    # frame: holding the newest frame doubles its weight in the window, and the fusion passes a
    # share of it through. The real estimator's errors persist over many frames, and there the
    # default beats the plain window by 2.6-3.0 % on all three MPJPEs (docs/optimiser.md).
    assert figures["window"] < 0.6 * figures["raw"] and figures["window"] < 1.35 * figures["segment"]
    assert figures["sliding"] < 0.65 * figures["raw"]


def test_odometry_gaps_are_held_and_no_odometry_leaves_the_world_empty(camera, priors, walk):
    poses = walk["cam_to_world"][:20].copy()
    poses[12:16] = np.nan
    result = optimize_sliding(camera, *priors, walk["heatmaps"][:20], walk["init"][:20], poses)
    assert list(result.pose_source[12:16]) == ["held"] * 4  # causal: no later pose to interpolate to
    assert result.pose_source[16] == "tracked" and np.isfinite(result.world).all()
    blind = optimize_sliding(camera, *priors, walk["heatmaps"][:12], walk["init"][:12], None)
    assert set(blind.pose_source) == {"none"} and np.isnan(blind.world).all() and np.isfinite(blind.local).all()
    with pytest.raises(ValueError, match=r"local_pose must be finite"):
        SlidingOptimizer(camera, *priors).push(walk["heatmaps"][0], np.full((15, 3), np.nan))


def test_the_newest_pose_is_fused_with_the_low_passed_estimates(camera, priors, walk):
    """out = window's pose + gain x (low-passed estimate - window's pose), in the camera frame and,
    moved by the frame's camera pose, in the world; the window itself is not changed by it."""
    frames = 14
    inputs = walk["heatmaps"][:frames], walk["init"][:frames], walk["cam_to_world"][:frames]
    plain = optimize_sliding(camera, *priors, *inputs, replace(OptimizerConfig(), sliding_measurement_gain=0.0))
    gain, lowpass = 0.35, 0.8
    fused = optimize_sliding(camera, *priors, *inputs, replace(OptimizerConfig(), sliding_measurement_gain=gain,
                                                             sliding_measurement_lowpass_frames=lowpass))
    alpha, measured = 1.0 / (1.0 + lowpass), None
    for t in range(frames):
        estimate = walk["init"][t]
        measured = estimate if measured is None else measured + alpha * (estimate - measured)
        np.testing.assert_allclose(fused.local[t], plain.local[t] + gain * (measured - plain.local[t]), atol=1e-9)
        pose = walk["cam_to_world"][t]
        world = measured @ pose[:3, :3].T + pose[:3, 3]
        np.testing.assert_allclose(fused.world[t], plain.world[t] + gain * (world - plain.world[t]), atol=1e-9)


@pytest.mark.parametrize("held", [0, 1, 3])
def test_the_rolling_heatmaps_are_the_window_stacked_afresh(held):
    """Every window of a stream longer than the buffer: its newest real frames, the newest held
    ``held`` times more, and a short stream's start padded with its first frame."""
    length, frames = 10, np.arange(95, dtype=np.float32)[:, None, None, None] * np.ones((1, 2, 3, 3), np.float32)
    rolling = RollingHeatmaps(length, held)
    for t in range(len(frames)):
        window = rolling.push(frames[t]).numpy()
        newest = [max(0, t - k) for k in range(length - held - 1, -1, -1)] + [t] * held
        np.testing.assert_array_equal(window, frames[newest])

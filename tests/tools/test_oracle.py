import json

import numpy as np
import pytest

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.fisheye import FisheyeCamera
from ego_msgs_py.skeleton import JOINT_INDEX
from ego_pose_estimator.output import EstimatorOutput
from egomocap.eval.metrics import pa_mpjpe
from egomocap.eval.oracle import OracleNoise, oracle_estimates, sequence_visibility
from egomocap.render import FisheyeRenderer
from egomocap.render.sequences import frame_rng, sequence_look
from egomocap.synth.dataset import egocentric_clip
from egomocap.synth.headcam import HeadCamera

from data_files import CALIBRATIONS, FULL_MOCAP, WALK, needs_full_data

FULL_SUBJECT_02 = FULL_MOCAP / "cmu_asfamc" / "subjects" / "02"
HEAD = HeadCamera().camera_from_head()
NOISE = OracleNoise()


@pytest.fixture(scope="module")
def walk(camera):
    """02_01 (a walk, 72 frames at 25 fps) with the renderer's visibility labels."""
    _, local, cam_to_world = egocentric_clip(WALK)
    visible, in_circle = sequence_visibility(FisheyeRenderer(camera), local, HEAD, cam_to_world, "02_01")
    return local, cam_to_world, visible, in_circle


@pytest.fixture(scope="module")
def long_clip(camera):
    """All of subject 02 back to back (107 s): enough slowly varying bias samples for statistics."""
    local = np.concatenate([egocentric_clip(path)[1] for path in sorted(FULL_SUBJECT_02.glob("*.amc"))])
    uv, projects = camera.project(local, return_mask=True)
    return local, projects & camera.inside_circle(uv)


def _cell_errors(output, local, camera):
    decoded, _ = MO2CAP2_CROP.heatmap_peaks(output.heatmaps)
    return MO2CAP2_CROP.fisheye_to_grid(decoded, 64) - MO2CAP2_CROP.fisheye_to_grid(camera.project(local), 64)


def test_deterministic_per_seed_and_name(walk, camera):
    local, _, visible, in_circle = walk
    first = oracle_estimates(local, visible, in_circle, camera, seed=3, name="02_01")
    again = oracle_estimates(local, visible, in_circle, camera, seed=3, name="02_01")
    assert isinstance(first, EstimatorOutput)
    assert first.heatmaps.shape == (72, 15, 64, 64) and first.heatmaps.dtype == np.float32
    assert first.local_pose.shape == (72, 15, 3) and first.local_pose.dtype == np.float64
    assert first.confidence.shape == (72, 15)
    for key in ("heatmaps", "local_pose", "confidence"):
        np.testing.assert_array_equal(getattr(first, key), getattr(again, key))
    for other in (oracle_estimates(local, visible, in_circle, camera, seed=4, name="02_01"),
                  oracle_estimates(local, visible, in_circle, camera, seed=3, name="02_02")):
        assert np.abs(other.local_pose - first.local_pose).mean() > 0.02
    single = oracle_estimates(local[:1], visible[:1], in_circle[:1], camera, seed=3, name="02_01")
    assert single.local_pose.shape == (1, 15, 3) and np.isfinite(single.local_pose).all()


def test_heatmap_peaks_decode_to_the_local_pose_projection(walk, calibration_path):
    local, cam_to_world, _, _ = walk
    camera = FisheyeCamera.from_file(calibration_path)
    visible, in_circle = sequence_visibility(FisheyeRenderer(camera), local, HEAD, cam_to_world, "02_01")
    output = oracle_estimates(local, visible, in_circle, camera, name="02_01")
    decoded, value = MO2CAP2_CROP.heatmap_peaks(output.heatmaps)
    assert in_circle.all()
    np.testing.assert_allclose(camera.project(output.local_pose), decoded, atol=0.01)
    np.testing.assert_allclose(output.confidence, value)
    # The distance is the true one times the noisy factor: a few per cent off.
    ratio = np.linalg.norm(output.local_pose, axis=-1) / np.linalg.norm(local, axis=-1)
    assert 0.02 < np.abs(ratio - 1).mean() < 0.15


def test_hidden_joints_have_broader_weaker_heatmaps(walk, camera):
    local, _, visible, in_circle = walk
    output = oracle_estimates(local, visible, in_circle, camera, name="02_01")
    hidden = in_circle & ~visible
    assert visible.sum() > 50 and hidden.sum() > 500
    outlier = np.isclose(output.confidence, NOISE.outlier_amplitude)
    assert np.allclose(output.confidence[visible & ~outlier], NOISE.visible_amplitude)
    assert np.allclose(output.confidence[hidden & ~outlier], NOISE.hidden_amplitude)
    # Width from the mass of a 2D Gaussian, 2 pi sigma^2 amplitude (maps clear of the border).
    sigma = np.sqrt(output.heatmaps.sum(axis=(-2, -1), dtype=np.float64) / (2 * np.pi * output.confidence))
    np.testing.assert_allclose(np.median(sigma[visible]), NOISE.visible_sigma_cells, rtol=0.02)
    np.testing.assert_allclose(np.median(sigma[hidden]), NOISE.hidden_sigma_cells, rtol=0.02)


@needs_full_data
@pytest.mark.slow
def test_noise_statistics_match_oracle_noise(long_clip, camera):
    local, in_circle = long_clip
    # Every other joint seen, the others hidden: both groups from one long run.
    even = np.arange(15) % 2 == 0
    visible = in_circle & even
    hidden = in_circle & ~visible
    output = oracle_estimates(local, visible, in_circle, camera, seed=1, name="subject 02")
    errors = _cell_errors(output, local, camera)
    outlier = np.isclose(output.confidence, NOISE.outlier_amplitude)
    np.testing.assert_allclose(outlier[in_circle].mean(), NOISE.outlier_probability, atol=0.004)
    radial = np.linalg.norm(errors[outlier], axis=-1)
    assert 4.0 < np.median(radial) < 5.0 and np.percentile(radial, 95) < 7.5

    rho = np.exp(-1.0 / (25.0 * NOISE.time_constant_s))
    total = np.hypot(NOISE.bias_cells, NOISE.jitter_cells)
    # Frame-to-frame changes: all of the jitter, and of the bias what decorrelates in one frame.
    step = np.sqrt(2 * NOISE.jitter_cells ** 2 + 2 * (1 - rho) * NOISE.bias_cells ** 2)
    clean = ~outlier[1:] & ~outlier[:-1]
    for group, factor in ((visible, 1.0), (hidden, NOISE.hidden_factor)):
        np.testing.assert_allclose(errors[group & ~outlier].std(), factor * total, rtol=0.05)
        pairs = group[1:] & group[:-1] & clean
        np.testing.assert_allclose((errors[1:] - errors[:-1])[pairs].std(), factor * step, rtol=0.05)

    # Distance: one error shared by the frame's joints (the scale) plus each joint's own, seen in
    # the spread about the mean of the frame's seen (hidden) joints.
    error = np.linalg.norm(output.local_pose, axis=-1) / np.linalg.norm(local, axis=-1) - 1
    error = error[in_circle.all(axis=1)]
    own = np.hypot(NOISE.distance_bias, NOISE.distance_jitter)
    for joints, factor in ((even, 1.0), (~even, NOISE.hidden_distance_factor)):
        residual = error[:, joints] - error[:, joints].mean(axis=1, keepdims=True)
        count = joints.sum()
        np.testing.assert_allclose(residual.std(), factor * own * np.sqrt((count - 1) / count), rtol=0.05)
    np.testing.assert_allclose(error[:, even].mean(axis=1).std(), np.hypot(NOISE.scale_bias, own / np.sqrt(8)),
                               rtol=0.15)


def test_initial_pose_error_is_that_of_a_real_network(walk, camera):
    local, _, visible, in_circle = walk
    assert 0.05 < visible.mean() < 0.15
    for seed in (0, 1, 2):
        output = oracle_estimates(local, visible, in_circle, camera, seed=seed, name="02_01")
        mpjpe = 1000.0 * np.linalg.norm(output.local_pose - local, axis=-1).mean()
        assert 60.0 < mpjpe < 90.0
        assert 40.0 < pa_mpjpe(output.local_pose, local) < 70.0


def test_joints_outside_the_image_circle(walk, camera):
    local, _, visible, in_circle = walk
    local, visible, in_circle = local.copy(), visible.copy(), in_circle.copy()
    wrist = JOINT_INDEX["L_wrist"]
    local[10:20, wrist] = [-0.10, -0.05, -0.20]  # raised behind the camera
    in_circle[10:20, wrist] = visible[10:20, wrist] = False
    output = oracle_estimates(local, visible, in_circle, camera, name="02_01")
    assert not output.heatmaps[10:20, wrist].any() and not output.confidence[10:20, wrist].any()
    error = np.linalg.norm(output.local_pose[10:20, wrist] - local[10:20, wrist], axis=-1)
    assert (error > 0).all() and error.max() < 5 * NOISE.outside_sigma_m
    assert output.heatmaps[:10, wrist].any(axis=(-2, -1)).all()


def test_sequence_visibility_matches_the_rendered_labels(walk, camera):
    local, cam_to_world, visible, in_circle = walk
    renderer = FisheyeRenderer(camera)
    shape, appearance = sequence_look(0, "02_01", cam_to_world)
    for index in (0, 35, 71):
        frame = renderer.render(local[index], HEAD, cam_to_world[index], frame_rng(0, "02_01", index), 256,
                                appearance=appearance, shape=shape)
        np.testing.assert_array_equal(visible[index], frame.visible)
        np.testing.assert_array_equal(in_circle[index], frame.heatmaps.any(axis=(-2, -1)))


def test_bad_inputs_raise_value_errors_naming_the_argument(walk, camera):
    local, _, visible, in_circle = walk
    with pytest.raises(ValueError, match=r"local must have shape \(T, 15, 3\)"):
        oracle_estimates(local[:, :14], visible, in_circle, camera)
    with pytest.raises(ValueError, match=r"local must have shape"):
        oracle_estimates(local[:0], visible[:0], in_circle[:0], camera)
    with pytest.raises(ValueError, match=r"local must be finite"):
        oracle_estimates(np.where(np.arange(72)[:, None, None] == 5, np.nan, local), visible, in_circle, camera)
    with pytest.raises(ValueError, match=r"visible must be a bool array of shape \(72, 15\)"):
        oracle_estimates(local, visible[:-1], in_circle, camera)
    with pytest.raises(ValueError, match=r"in_circle must be a bool array"):
        oracle_estimates(local, visible, in_circle.astype(int), camera)
    with pytest.raises(ValueError, match=r"visible marks joints that in_circle does not"):
        oracle_estimates(local, visible, np.zeros_like(in_circle), camera)
    small = FisheyeCamera.from_dict({**json.loads(CALIBRATIONS["mo2cap2"].read_text()), "size": [640, 512]})
    with pytest.raises(ValueError, match=r"camera is 640x512 px"):
        oracle_estimates(local, visible, in_circle, small)
    with pytest.raises(ValueError, match=r"confidence must have shape \(2, 15\)"):
        EstimatorOutput(np.zeros((2, 15, 64, 64), np.float32), np.zeros((2, 15, 3)), np.zeros((2, 14)))


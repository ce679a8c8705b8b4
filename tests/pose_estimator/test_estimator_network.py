import math

import cv2
import numpy as np
import pytest
import torch

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.fisheye import FisheyeCamera
from ego_pose_estimator.estimator import PoseEstimator, estimator_fps
from ego_pose_estimator.network import (
    DEFAULT_CONFIG,
    RAY_WEIGHT_POWER,
    EgoPoseNet,
    decode,
    deepened,
    fuse_batchnorm,
    parameter_count,
    prepare_for_inference,
    state_dict_bytes,
)
from ego_pose_estimator.output import EstimatorOutput
from egomocap.synth.dataset import egocentric_clip

from data_files import CALIBRATIONS, WALK

CAMERA = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])


@pytest.fixture(scope="module")
def camera():
    return CAMERA


@pytest.fixture(scope="module")
def walk():
    """Camera-frame joints of CMU 02_01 (a walk, 72 frames at 25 fps)."""
    return egocentric_clip(WALK)[1]


@pytest.fixture(scope="module")
def images():
    return np.random.default_rng(1).integers(0, 256, (2, 1024, 1280, 3), dtype=np.uint8)


def preprocess(images):
    """The estimator's preprocessing for our network: (B, 3, 256, 256) float32, channels-last in memory."""
    return torch.from_numpy(PoseEstimator.from_network(EgoPoseNet(), CAMERA).preprocess(images)).permute(0, 3, 1, 2)


def _randomised(config=None, seed=0):
    """A net with non-trivial BN statistics and output layers (the init zeroes or shrinks them), so
    that inference transforms have something to get wrong."""
    torch.manual_seed(seed)
    model = EgoPoseNet(config)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.weight.uniform_(0.5, 1.5, generator=gen)
                m.bias.normal_(0.0, 0.1, generator=gen)
                m.running_mean.normal_(0.0, 0.1, generator=gen)
                m.running_var.uniform_(0.5, 2.0, generator=gen)
        model.heatmap.reset_parameters()
        model.distance_mlp[-1].reset_parameters()
    return model.eval()


@pytest.mark.parametrize("config", [{}, {"widths": (32, 64, 128), "blocks": (1, 2, 2), "decoder": (64, 32)}],
                         ids=["1/32", "1/16"])
def test_output_shapes_and_positive_distances(config, images):
    model = EgoPoseNet(config).eval()
    with torch.inference_mode():
        heatmaps, distances = model(preprocess(images))
    assert heatmaps.shape == (2, 15, 64, 64) and distances.shape == (2, 15)
    assert heatmaps.dtype == distances.dtype == torch.float32
    assert (distances > 0).all()
    # An untrained net says the configured initial distance.
    np.testing.assert_allclose(distances.numpy(), DEFAULT_CONFIG["distance_init"], atol=0.01)


def test_size_stays_small():
    model = EgoPoseNet()
    assert 1e6 < parameter_count(model) < 4e6
    assert state_dict_bytes(model) < 20e6


@pytest.mark.parametrize("config, problem", [
    ({"width": (1, 2)}, "unknown network config keys: width"),
    ({"widths": (32, 64)}, "3 or 4 stages"),
    ({"blocks": (1, 0, 1, 1)}, "blocks must give at least 1 block"),
    ({"decoder": (64, 32)}, "decoder must have 3 widths"),
    ({"distance_init": 0.0}, "distance_init must be positive"),
])
def test_bad_config_is_rejected(config, problem):
    with pytest.raises(ValueError, match=problem):
        EgoPoseNet(config)


def test_a_deepened_network_starts_as_the_one_it_grows_from(images):
    torch.manual_seed(0)
    model = EgoPoseNet()
    for parameter in model.parameters():  # trained-looking weights: no residual branch at zero
        parameter.data.add_(0.05 * torch.randn_like(parameter))
    x = torch.from_numpy(PoseEstimator.from_network(model, CAMERA).preprocess(images)).permute(0, 3, 1, 2)
    deeper = deepened(model.eval(), {"blocks": (1, 3, 3, 2)})
    assert parameter_count(deeper) > parameter_count(model) and deeper.config["blocks"] == (1, 3, 3, 2)
    with torch.no_grad():
        (maps, distances), (deep_maps, deep_distances) = model(x), deeper.eval()(x)
    assert maps.abs().max() > 0.1
    torch.testing.assert_close(deep_maps, maps, rtol=0, atol=0)
    torch.testing.assert_close(deep_distances, distances, rtol=0, atol=0)
    # Training moves the added blocks away from the identity: their gradients are not zero.
    deeper.train()
    heatmaps, _ = deeper(x)
    heatmaps.square().mean().backward()
    assert deeper.stages[3][1].conv2[1].weight.grad.abs().max() > 0
    # The config given replaces the model's own entries, not the defaults'.
    narrow = EgoPoseNet({"widths": (16, 32, 64, 128), "decoder": (64, 32, 16)})
    assert deepened(narrow, {"blocks": (1, 2, 3, 1)}).config["widths"] == (16, 32, 64, 128)


@pytest.mark.parametrize("config, problem", [
    ({"blocks": (1, 1, 2, 1)}, r"blocks \[1, 1, 2, 1\] drop blocks of the network's \[1, 2, 2, 1\]"),
    ({"blocks": (1, 2, 2, 1), "stem": 8}, "keeps everything but blocks; stem differ"),
])
def test_deepening_refuses_anything_but_added_blocks(config, problem):
    with pytest.raises(ValueError, match=problem):
        deepened(EgoPoseNet(), config)


def test_decode_inverts_gaussian_heatmaps_of_a_real_clip(walk, camera):
    uv, projects = camera.project(walk, return_mask=True)
    assert projects.all()
    distances = np.linalg.norm(walk, axis=-1)
    heatmaps = np.stack([MO2CAP2_CROP.gaussian_heatmaps(frame, sigma_cells=1.5) for frame in uv])
    out = decode(torch.from_numpy(heatmaps), torch.from_numpy(distances), camera)
    assert isinstance(out, EstimatorOutput)
    assert out.local_pose.shape == (72, 15, 3) and out.local_pose.dtype == np.float64
    np.testing.assert_allclose(out.local_pose, walk, atol=1e-3)
    assert np.abs(out.local_pose - walk).max() < 1e-4  # in fact far better than the 1 mm asked
    np.testing.assert_allclose(out.confidence, 1.0, atol=1e-5)
    np.testing.assert_array_equal(out.heatmaps, heatmaps)
    # Within 1 mm too: a Gaussian's mean ray is off its centre's only by the lens' curvature across it.
    np.testing.assert_allclose(decode(heatmaps, distances, camera, decoding="mean").local_pose, walk, atol=1e-3)


@pytest.mark.parametrize("second", [1.0, 0.5])
def test_decode_takes_the_mean_ray_of_a_two_peaked_heatmap(walk, camera, second):
    # A hidden joint's map spreads over two places: the ray lies between them, weighted by the
    # squared heights (RAY_WEIGHT_POWER), where a peak finder would jump to one of them.
    first = camera.project(walk[0])
    other = first + np.stack([96.0 * np.sign(camera.cx - first[:, 0]), np.zeros(15)], -1)  # 6 cells inward
    maps = MO2CAP2_CROP.gaussian_heatmaps(first, sigma_cells=1.5) \
        + second * MO2CAP2_CROP.gaussian_heatmaps(other, sigma_cells=1.5)
    out = decode(maps[None], np.ones((1, 15)), camera, decoding="mean")
    expected = camera.rays(first) + second ** RAY_WEIGHT_POWER * camera.rays(other)
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip((out.local_pose[0] * expected).sum(-1), -1.0, 1.0)))
    assert angle.max() < 0.1
    between = np.degrees(np.arccos((camera.rays(first) * camera.rays(other)).sum(-1)))
    assert between.min() > 5.0  # the peak's ray would be this far off
    np.testing.assert_allclose(out.confidence[0], 1.0, atol=5e-3)  # the higher peak


def test_decode_puts_a_missing_joint_on_the_optical_axis(walk, camera):
    uv = camera.project(walk[:4])
    distances = np.linalg.norm(walk[:4], axis=-1)
    valid = np.ones((4, 15), dtype=bool)
    valid[0, 3] = valid[2, 14] = False
    heatmaps = np.stack([MO2CAP2_CROP.gaussian_heatmaps(f, valid=v) for f, v in zip(uv, valid)])
    heatmaps[3, 5] = -0.2  # a linear head's all-negative map: no detection either
    valid[3, 5] = False
    out = decode(heatmaps, distances, camera)
    assert np.isfinite(out.local_pose).all()
    np.testing.assert_array_equal(out.confidence[~valid], 0.0)
    axis = camera.rays([camera.cx, camera.cy])
    np.testing.assert_allclose(axis, [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(out.local_pose[~valid], axis * distances[~valid][:, None])
    np.testing.assert_allclose(out.local_pose[valid], walk[:4][valid], atol=1e-3)
    assert (out.heatmaps >= 0).all() and not out.heatmaps[3, 5].any()


def test_decode_rejects_wrong_shapes(camera):
    with pytest.raises(ValueError, match=r"heatmaps must have shape \(B, 15, 64, 64\), got \(1, 15, 32, 32\)"):
        decode(np.zeros((1, 15, 32, 32)), np.ones((1, 15)), camera)
    with pytest.raises(ValueError, match=r"distances must have shape \(1, 15\), got \(15,\)"):
        decode(np.zeros((1, 15, 64, 64)), np.ones(15), camera)


def test_eval_outputs_are_deterministic(images):
    model = _randomised()
    x = preprocess(images)
    with torch.inference_mode():
        first, again = model(x), model(x)
    rebuilt = _randomised()
    with torch.inference_mode():
        other = rebuilt(x)
    for a, b, c in zip(first, again, other):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
        torch.testing.assert_close(a, c, rtol=0, atol=0)


@pytest.mark.parametrize("options", [
    {"fuse": True, "channels_last": False},
    {"fuse": True, "channels_last": True},
    {"fuse": False, "channels_last": True, "trace": True},
    {"fuse": True, "channels_last": True, "trace": True},
], ids=["fused", "fused-cl", "cl-traced", "fused-cl-traced"])
def test_prepared_inference_equals_plain_eval(options, images):
    model = _randomised()
    x = preprocess(images)
    with torch.inference_mode():
        heatmaps, distances = model(x)
    prepared = prepare_for_inference(model, **options)
    assert model.training is False and any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    with torch.inference_mode():
        fast_heatmaps, fast_distances = prepared(x)
    assert heatmaps.abs().max() > 0.1 and distances.std() > 0.01  # a non-trivial comparison
    torch.testing.assert_close(fast_heatmaps, heatmaps, rtol=0, atol=1e-4)
    torch.testing.assert_close(fast_distances, distances, rtol=0, atol=1e-4)


def test_fusion_removes_every_batchnorm():
    fused = fuse_batchnorm(_randomised())
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())


def test_preprocess_crops_resizes_and_normalises(images):
    x = preprocess(images)
    assert x.shape == (2, 3, 256, 256) and x.dtype == torch.float32
    # INTER_AREA by the integer factor 4 is the 4x4 box mean of the central 1024 columns.
    crop = images[:, :, 128:1152].astype(np.float64)
    box = crop.reshape(2, 256, 4, 256, 4, 3).mean(axis=(2, 4))
    np.testing.assert_allclose(x.permute(0, 2, 3, 1).numpy(), box / 127.5 - 1.0, atol=1.0 / 127.5 + 1e-6)
    # Nothing from outside the crop leaks in.
    outside = images.copy()
    outside[:, :, :128] = 0
    outside[:, :, 1152:] = 255
    torch.testing.assert_close(preprocess(outside), x, rtol=0, atol=0)
    # One image, a list, and a stack agree; the ends of the range map to -1 and 1.
    torch.testing.assert_close(preprocess(images[1]), x[1:], rtol=0, atol=0)
    torch.testing.assert_close(preprocess(list(images)), x, rtol=0, atol=0)
    extremes = preprocess([np.zeros((1024, 1280, 3), np.uint8), np.full((1024, 1280, 3), 255, np.uint8)])
    assert (extremes[0] == -1).all() and (extremes[1] == 1).all()


def test_preprocess_replicates_mono_images(images):
    grey = cv2.cvtColor(images[0], cv2.COLOR_RGB2GRAY)
    rgb = np.repeat(grey[..., None], 3, axis=-1)
    expected = preprocess(rgb)
    for mono in (grey, grey[..., None], grey[None]):
        torch.testing.assert_close(preprocess(mono), expected, rtol=0, atol=0)


@pytest.mark.parametrize("bad, problem", [
    (np.zeros((720, 1280, 3), np.uint8), "image 0 is 1280x720 px, expected 1280x1024"),
    ([np.zeros((1024, 1280, 3), np.uint8), np.zeros((1024, 1024, 3), np.uint8)],
     "image 1 is 1024x1024 px, expected 1280x1024"),
    (np.zeros((1024, 1280, 3), np.float32), "image 0 has dtype float32, expected uint8"),
    (np.zeros((1024, 1280, 4), np.uint8), r"image 0 has shape \(1024, 1280, 4\), expected \(H, W, 3\) RGB"),
    (np.zeros((1, 1, 1024, 1280, 3), np.uint8), r"images have shape \(1, 1, 1024, 1280, 3\)"),
    ([], "no images given"),
    (["frame.png"], "image 0 is a str, not a numpy array"),
    ("frame.png", "images must be a numpy array or a list of them, got a str"),
])
def test_preprocess_rejects_bad_images(bad, problem):
    with pytest.raises(ValueError, match=problem):
        preprocess(bad)


def test_estimate_gives_a_finite_estimator_output(images, camera):
    out = PoseEstimator.from_network(_randomised(), camera).estimate(images)
    assert isinstance(out, EstimatorOutput)
    assert out.heatmaps.shape == (2, 15, 64, 64) and out.local_pose.shape == (2, 15, 3)
    assert np.isfinite(out.local_pose).all() and (out.confidence >= 0).all()


def test_estimator_fps_runs_and_restores_thread_settings(camera):
    threads = torch.get_num_threads()
    fps = estimator_fps(PoseEstimator.from_network(EgoPoseNet(), camera), repeats=2, threads=1, warmup=1)
    assert math.isfinite(fps) and fps > 0
    assert torch.get_num_threads() == threads

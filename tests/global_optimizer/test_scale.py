"""Metric SLAM scale from the body (ego_global_optimizer.scale) on real CMU mocap."""

from functools import lru_cache

import numpy as np
import pytest

from ego_global_optimizer.scale import BodyScaleEstimator, estimate_scale
from egomocap.synth.dataset import FPS, egocentric_clip
from egomocap.synth.slam_sim import SlamNoise, simulate_slam

from data_files import SUBJECT_02

WALKS = ["02_01", "02_02"]  # test split: not among the clips stance_creep was fitted on
LAG = BodyScaleEstimator().lag


@lru_cache(maxsize=None)
def clip(name):
    _, local, cam_to_world = egocentric_clip(SUBJECT_02 / f"{name}.amc")
    return local, cam_to_world


def estimator_noise(local, seed, iid_m=0.03, bias_m=0.02, bias_s=1.0):
    """What a pose network adds: per-joint iid noise plus a slowly varying per-joint bias."""
    rng = np.random.default_rng(seed)
    width = int(bias_s * FPS)
    white = np.cumsum(rng.normal(size=(len(local) + width, *local.shape[1:])), axis=0)
    bias = (white[width:] - white[:-width])[:len(local)]  # moving sum over `width` frames
    bias *= bias_m / bias.std()
    return local + rng.normal(0.0, iid_m, local.shape) + bias


def slam(cam_to_world, scale, seed=0):
    return simulate_slam(cam_to_world, FPS, SlamNoise(scale=scale), seed=seed).cam_to_world


def gap():
    """`LAG` untracked frames: no frame pair spans two unrelated sequences."""
    return np.full((LAG, 15, 3), np.nan), np.full((LAG, 4, 4), np.nan)


def two_walks(slam_scale, seed=0):
    """CMU 02_01 and 02_02 one after the other in one map, 5.4 s of walking: (local, cam_to_world)."""
    parts = []
    for offset, name in enumerate(WALKS):
        local, cam_to_world = clip(name)
        parts += [(estimator_noise(local, seed + offset), slam(cam_to_world, slam_scale, seed + offset)), gap()]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


@pytest.mark.parametrize("slam_scale", [0.3, 1.0, 3.0])
@pytest.mark.parametrize("name", WALKS)
def test_walking_scale_within_a_few_percent(name, slam_scale):
    local, cam_to_world = clip(name)
    k = estimate_scale(estimator_noise(local, seed=1), slam(cam_to_world, slam_scale))
    assert k is not None
    assert abs(k * slam_scale - 1.0) < 0.08  # simulate_slam multiplies translations by its scale


@pytest.mark.parametrize("slam_scale", [0.3, 1.0, 3.0])
def test_two_walks_in_one_map_within_five_percent(slam_scale):
    assert abs(estimate_scale(*two_walks(slam_scale)) * slam_scale - 1.0) < 0.05


@pytest.mark.parametrize("chunk", [(8, 10), (1, 3)], ids=["live chunks", "tiny chunks"])
def test_chunked_add_equals_one_shot_and_answers_only_once_informed(chunk):
    local, cam_to_world = two_walks(0.4, seed=2)
    cam_to_world[30:37] = np.nan  # tracking lost
    local[50] = np.nan            # pose network failed
    whole = BodyScaleEstimator()
    whole.add(local, cam_to_world)

    chunked, rng, start, answers = BodyScaleEstimator(), np.random.default_rng(0), 0, []
    while start < len(local):
        stop = start + int(rng.integers(chunk[0], chunk[1] + 1))
        chunked.add(local[start:stop], cam_to_world[start:stop])
        answers.append(chunked.scale)
        start = stop
    assert answers[0] is None and whole.scale is not None  # the first chunk is not enough
    assert chunked.scale == pytest.approx(whole.scale, rel=1e-12)
    assert chunked.travel == pytest.approx(whole.travel, rel=1e-12)


def test_standing_still_is_not_enough_information():
    local, cam_to_world = clip("02_01")
    frames = int(10 * FPS)
    still = BodyScaleEstimator()
    still.add(estimator_noise(np.repeat(local[:1], frames, axis=0), seed=3),
              slam(np.repeat(cam_to_world[:1], frames, axis=0), 0.4))
    assert still.scale is None and still.travel == 0.0

    # CMU 02_05, 15 s of punching on the spot: the head moves, the feet hardly step.
    local, cam_to_world = clip("02_05")
    assert estimate_scale(estimator_noise(local, seed=4), slam(cam_to_world, 0.4)) is None


def test_untracked_frames_are_skipped():
    local, cam_to_world = two_walks(0.4, seed=5)
    cam_to_world[10:16] = np.nan  # SLAM lost
    local[[40, 95]] = np.nan      # pose network failed
    assert estimate_scale(local, cam_to_world) == pytest.approx(2.5, rel=0.08)
    assert estimate_scale(np.full_like(local, np.nan), cam_to_world) is None
    assert estimate_scale(local, np.full_like(cam_to_world, np.nan)) is None


def test_memory_is_the_last_max_pairs_so_a_new_map_scale_takes_over():
    old_local, old_cam = clip("02_01")
    new_local, new_cam = estimator_noise(clip("02_02")[0], seed=7), slam(clip("02_02")[1], 1.0, seed=7)
    window = 50  # 02_02 alone gives 56 pairs
    relocalised = BodyScaleEstimator(max_pairs=window)
    relocalised.add(estimator_noise(old_local, seed=6), slam(old_cam, 0.4, seed=6))
    relocalised.add(*gap())
    relocalised.add(new_local, new_cam)
    fresh = BodyScaleEstimator(max_pairs=window)
    fresh.add(new_local, new_cam)
    assert relocalised.scale == fresh.scale == pytest.approx(1.0, rel=0.08)


def test_bad_shapes_raise_value_error_naming_the_argument():
    local, cam_to_world = clip("02_01")
    estimator = BodyScaleEstimator()
    with pytest.raises(ValueError, match="local_pose"):
        estimator.add(local[:, :14], cam_to_world)
    with pytest.raises(ValueError, match="local_pose"):
        estimator.add(local[0], cam_to_world[:1])
    with pytest.raises(ValueError, match="cam_to_world"):
        estimator.add(local, cam_to_world[:, :3])
    with pytest.raises(ValueError, match="local_pose and cam_to_world"):
        estimator.add(local[:10], cam_to_world[:11])
    with pytest.raises(ValueError, match="lag"):
        BodyScaleEstimator(lag=0)

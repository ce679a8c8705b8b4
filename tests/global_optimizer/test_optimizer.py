"""The spatio-temporal optimiser: energy terms, camera-pose filling, segmenting, and that the
optimisation improves noisy estimates of real mocap."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from ego_global_optimizer.optimizer import (
    OptimizerConfig,
    SequenceOptimizer,
    StageWeights,
    _secant_steps,
    bone_error,
    fill_camera_poses,
    heatmap_cells,
    optimize_sequence,
    sample_heatmaps,
    smoothness,
)
from ego_global_optimizer.priors import load_prior
from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.skeleton import PARENTS
from ego_msgs_py.transforms import apply_transform, axis_rotation, make_transform
from egomocap.eval.methods import MODELS
from egomocap.eval.metrics import pa_mpjpe
from egomocap.synth.dataset import egocentric_clip

from data_files import WALK


@pytest.fixture(scope="module")
def walk(camera):
    """40 frames of a real walk with estimator-like noise: heatmaps at noisy 2D joints and
    distances off by a few per cent (what the oracle estimator does, simplified)."""
    clip, local, cam_to_world = egocentric_clip(WALK)
    local, cam_to_world, world = local[:40].astype(np.float64), cam_to_world[:40], clip.joints[:40]
    rng = np.random.default_rng(3)
    uv = camera.project(local.reshape(-1, 3)).reshape(-1, 15, 2)
    noisy_uv = uv + rng.normal(0.0, 10.0, uv.shape)
    distance = np.linalg.norm(local, axis=-1) * (1.0 + rng.normal(0.0, 0.05, local.shape[:2]))
    init = camera.unproject(noisy_uv.reshape(-1, 2), distance.ravel()).reshape(local.shape)
    heatmaps = np.stack([MO2CAP2_CROP.gaussian_heatmaps(frame, 1.5) for frame in noisy_uv])
    return {"local": local, "world": world, "cam_to_world": cam_to_world, "init": init, "heatmaps": heatmaps}


# --------------------------------------------------------------------------------- energy terms

def test_smoothness_is_zero_for_constant_velocity_and_positive_for_jitter():
    t = torch.arange(10.0)[:, None, None]
    linear = t * torch.tensor([0.1, -0.2, 0.05]) + torch.zeros(10, 15, 3)
    assert smoothness(linear).item() == pytest.approx(0.0, abs=1e-10)
    jitter = linear.clone()
    jitter[5, 3, 0] += 0.01
    # One displaced joint enters three second differences: (1 + 4 + 1) * 0.01^2, over 8 of them.
    assert smoothness(jitter).item() == pytest.approx(6e-4 / 8, rel=1e-4)


def test_bone_error_against_the_pose_own_lengths_is_zero(walk):
    pose = torch.from_numpy(walk["local"][:10]).float()
    lengths = torch.linalg.vector_norm(pose[0] - pose[0, list(PARENTS)], dim=-1)
    assert bone_error(pose[:1], lengths).item() == pytest.approx(0.0, abs=1e-10)
    assert bone_error(pose[:1], lengths * 1.1).item() == pytest.approx(float(((0.1 * lengths) ** 2).sum()), rel=1e-4)


def test_heatmap_cells_agree_with_the_crop_grid(camera, walk):
    points = torch.from_numpy(walk["local"][:5]).float()
    cells = heatmap_cells(camera, points).numpy()
    expected = MO2CAP2_CROP.fisheye_to_grid(camera.project(walk["local"][:5].reshape(-1, 3)), 64).reshape(cells.shape)
    assert np.abs(cells - expected).max() < 1e-3


def test_sampled_heatmaps_peak_at_the_joint_and_vanish_far_away(camera, walk):
    heatmaps = torch.from_numpy(walk["heatmaps"][:3])
    cells = torch.from_numpy(MO2CAP2_CROP.fisheye_to_grid(
        MO2CAP2_CROP.heatmap_peaks(walk["heatmaps"][:3])[0], 64)).float()
    assert sample_heatmaps(heatmaps, cells).min().item() > 0.88  # bilinear between cells: exp(-0.5 / 4.5) at worst
    assert sample_heatmaps(heatmaps, cells + 8.0).max().item() < 1e-3


def test_heatmap_term_has_gradients_toward_the_peak(camera, walk):
    heatmaps = torch.from_numpy(walk["heatmaps"][:1])
    peak_pose = torch.from_numpy(walk["init"][:1]).float()
    moved = (peak_pose + torch.tensor([0.03, 0.0, 0.0])).requires_grad_(True)
    value = -sample_heatmaps(heatmaps, heatmap_cells(camera, moved)).sum()
    value.backward()
    # Descending the energy moves the joints back toward -x (where their heatmap peaks are).
    assert (moved.grad[..., 0] > 0).float().mean().item() > 0.9


# --------------------------------------------------------------------------------- camera poses

def test_missing_camera_poses_are_interpolated_held_or_none():
    poses = np.stack([make_transform(axis_rotation("z", np.radians(a)), [a / 10.0, 0.0, 1.0])
                      for a in (0.0, 10.0, 20.0, 30.0, 40.0)])
    gappy = poses.copy()
    gappy[[1, 2, 4]] = np.nan
    filled, source = fill_camera_poses(gappy)
    assert list(source) == ["tracked", "interpolated", "interpolated", "tracked", "held"]
    np.testing.assert_allclose(filled[1], poses[1], atol=1e-9)   # slerp of a rotation about one axis is exact
    np.testing.assert_allclose(filled[4], poses[3])
    # A segment starting in a tracking loss: held from the last pose seen before it.
    lost = np.full((3, 4, 4), np.nan)
    filled, source = fill_camera_poses(lost, last_known=poses[0])
    assert list(source) == ["held"] * 3 and np.allclose(filled, poses[0])
    filled, source = fill_camera_poses(lost)
    assert list(source) == ["none"] * 3 and np.isnan(filled).all()


# --------------------------------------------------------------------------------- sequences

@pytest.mark.parametrize("frames", [1, 7, 10, 11, 18, 25])
def test_every_frame_comes_out_once_in_order_with_its_stamp(camera, priors, walk, frames):
    optimiser = SequenceOptimizer(camera, *priors, OptimizerConfig(iterations=2))
    results = []
    for t in range(frames):
        results += optimiser.push(walk["heatmaps"][t], walk["init"][t], walk["cam_to_world"][t], stamp=1000 + t)
        # Live: a frame comes out at most one segment (plus the overlap) after it went in.
        assert t + 1 - len(results) <= 10 if t >= 9 else not results
    results += optimiser.flush()
    assert [r.index for r in results] == list(range(frames))
    assert [r.stamp for r in results] == [1000 + t for t in range(frames)]
    assert all(np.isfinite(r.world).all() and r.pose_source == "tracked" for r in results)


def test_live_pushing_equals_offline_and_is_deterministic(camera, priors, walk):
    config = OptimizerConfig(iterations=3)
    offline = optimize_sequence(camera, *priors, walk["heatmaps"][:23], walk["init"][:23],
                                walk["cam_to_world"][:23], config).world
    again = optimize_sequence(camera, *priors, walk["heatmaps"][:23], walk["init"][:23],
                              walk["cam_to_world"][:23], config).world
    np.testing.assert_array_equal(offline, again)
    live = SequenceOptimizer(camera, *priors, config)
    results = []
    for t in range(23):
        results += live.push(walk["heatmaps"][t], walk["init"][t], walk["cam_to_world"][t])
    results += live.flush()
    np.testing.assert_array_equal(np.stack([r.world for r in results]), offline)
    # After a flush the optimiser takes a new stream from scratch.
    second = []
    for t in range(23):
        second += live.push(walk["heatmaps"][t], walk["init"][t], walk["cam_to_world"][t])
    second += live.flush()
    assert [r.index for r in second] == list(range(23))
    np.testing.assert_array_equal(np.stack([r.world for r in second]), offline)


@pytest.mark.parametrize("curvature", [0.25, 8.0])
def test_secant_step_takes_lbfgs_first_step_or_stops_at_the_line_minimum(curvature):
    """On a quadratic, LBFGS's first step t0 = min(1, 1/|g|_1) along -g is taken whole where the
    energy still falls beyond it (curvature 0.25), and shortened to the exact line minimum where
    it overshoots (curvature 8: the slope along -g there is zero)."""
    start = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64)
    scales = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64) * curvature

    def energy(x):
        return 0.5 * (scales * x * x).sum()

    gradient = scales * start
    step = min(1.0, 1.0 / float(gradient.abs().sum()))
    result = _secant_steps(start.clone().requires_grad_(True), lambda v: v, energy, steps=1)
    line_minimum = float((gradient * gradient).sum() / (scales * gradient * gradient).sum())
    assert (step < line_minimum) == (curvature == 0.25)
    expected = start - min(step, line_minimum) * gradient
    torch.testing.assert_close(result, expected, rtol=1e-12, atol=1e-12)


def test_default_step_does_not_branch_on_float_noise(camera, priors, walk):
    """Estimates 1e-7 apart (a float's rounding) give results well under a micrometre apart: the
    strong-Wolfe search jumped 9.9 mm on one segment of the demo clip on such noise."""
    rng = np.random.default_rng(0)
    first = optimize_sequence(camera, *priors, walk["heatmaps"], walk["init"], walk["cam_to_world"]).world
    second = optimize_sequence(camera, *priors, walk["heatmaps"] * (1.0 + rng.normal(0.0, 1e-7, walk["heatmaps"].shape)),
                               walk["init"] + rng.normal(0.0, 1e-7, walk["init"].shape),
                               walk["cam_to_world"], OptimizerConfig()).world
    assert 1000.0 * np.abs(second - first).max() < 0.01


def _errors_mm(local, world, walk):
    local_error = 1000.0 * np.linalg.norm(local - walk["local"], axis=-1).mean()
    world_error = 1000.0 * np.linalg.norm(world - walk["world"], axis=-1).mean()
    return local_error, world_error


def test_optimisation_improves_noisy_estimates_of_a_real_walk(camera, priors, walk):
    slam_world = apply_transform(walk["cam_to_world"], walk["init"])
    before = _errors_mm(walk["init"], slam_world, walk)
    result = optimize_sequence(camera, *priors, walk["heatmaps"], walk["init"], walk["cam_to_world"])
    local, world, sources, timing = result.local, result.world, result.pose_source, result.timing
    assert (result.scale == 1.0).all()
    after = _errors_mm(local, world, walk)
    assert after[0] < 0.8 * before[0] and after[1] < 0.8 * before[1], (before, after)
    assert pa_mpjpe(world, walk["world"]) < 0.8 * pa_mpjpe(slam_world, walk["world"])
    assert len(timing.local_ms) == len(timing.global_ms) == 5  # segments at 0, 8, 16, 24 and the flush one
    assert set(sources) == {"tracked"}


def test_continuity_term_reduces_jumps_at_segment_boundaries(camera, priors, walk):
    def boundary_jump(weight):
        config = OptimizerConfig(local_weights=replace(OptimizerConfig().local_weights, continuity=weight),
                                 global_weights=replace(OptimizerConfig().global_weights, continuity=weight))
        world = optimize_sequence(camera, *priors, walk["heatmaps"], walk["init"], walk["cam_to_world"],
                                  config).world
        accel = np.linalg.norm(world[2:] - 2 * world[1:-1] + world[:-2], axis=-1).mean(-1)
        return accel[[7, 8, 9, 15, 16, 17]].mean()  # second differences spanning the overlaps
    assert boundary_jump(OptimizerConfig().local_weights.continuity) < boundary_jump(0.0)



def test_output_filter_is_the_releases_gaussian_reaching_only_into_the_overlap(camera, priors, walk):
    def run(sigma):
        return optimize_sequence(camera, *priors, walk["heatmaps"], walk["init"], walk["cam_to_world"],
                                 OptimizerConfig(output_sigma_frames=sigma))
    raw, filtered = run(0.0), run(1.0)
    weights = np.exp(-0.5 * np.arange(-2, 3) ** 2)
    # Frames whose two later neighbours were final when they were given out: the plain Gaussian of
    # the unfiltered result; the first frame has only later neighbours (the kernel renormalised).
    for t in (2, 3, 4, 5, 10, 11, 12, 13):
        for name in ("local", "world"):
            expected = np.tensordot(weights, getattr(raw, name)[t - 2:t + 3], axes=1) / weights.sum()
            np.testing.assert_allclose(getattr(filtered, name)[t], expected, atol=1e-9)
    np.testing.assert_allclose(filtered.world[0], np.tensordot(weights[2:], raw.world[:3], axes=1) / weights[2:].sum(),
                               atol=1e-9)

    def accel(world):
        return np.linalg.norm(world[2:] - 2 * world[1:-1] + world[:-2], axis=-1).mean()
    assert accel(filtered.world) < 0.85 * accel(raw.world)  # 0.75 measured
    assert _errors_mm(filtered.local, filtered.world, walk)[1] < _errors_mm(raw.local, raw.world, walk)[1] + 1.0
    with pytest.raises(ValueError, match="output_sigma_frames"):
        OptimizerConfig(output_sigma_frames=-1.0)

def test_frames_without_odometry(camera, priors, walk):
    poses = walk["cam_to_world"][:20].copy()
    poses[4:7] = np.nan
    result = optimize_sequence(camera, *priors, walk["heatmaps"][:20], walk["init"][:20], poses)
    world, sources = result.world, result.pose_source
    assert list(sources[3:8]) == ["tracked", "interpolated", "interpolated", "interpolated", "tracked"]
    assert np.isfinite(world).all()
    # Odometry from frame 10 on: the first segment has no world pose, and the output filter
    # leaves its frames out of their neighbours' means.
    poses = walk["cam_to_world"][:20].copy()
    poses[:10] = np.nan
    world = optimize_sequence(camera, *priors, walk["heatmaps"][:20], walk["init"][:20], poses).world
    assert np.isnan(world[:10]).all() and np.isfinite(world[10:]).all()
    # No odometry at all: the local stage still runs, the world pose is NaN and says why.
    result = optimize_sequence(camera, *priors, walk["heatmaps"][:12], walk["init"][:12], None)
    local, world, sources = result.local, result.world, result.pose_source
    assert set(sources) == {"none"} and np.isnan(world).all() and np.isfinite(local).all()


@pytest.mark.parametrize("variant", ["no_prior", "gmm", "conventional", "no_local", "no_global"])
def test_variants_run_and_improve_on_the_initial_estimate(camera, priors, walk, variant):
    local_prior, global_prior = priors
    config = OptimizerConfig()
    if variant == "no_prior":
        config, local_prior, global_prior = replace(config, variable="joints"), None, None
    elif variant == "gmm":
        local_prior = load_prior(MODELS / "ablation" / "local_gmm.pt")
        global_prior = load_prior(MODELS / "ablation" / "global_gmm.pt")
        config = replace(config, variable="joints",
                         local_weights=replace(config.local_weights, prior=0.1),
                         global_weights=replace(config.global_weights, prior=0.1))
    elif variant == "conventional":
        config = replace(config, reprojection="joints",
                         local_weights=replace(config.local_weights, reprojection=1e-4))
    elif variant == "no_local":
        config, local_prior = replace(config, local_stage=False), None
    else:
        config, global_prior = replace(config, global_stage=False), None
    slam_world = apply_transform(walk["cam_to_world"], walk["init"])
    world = optimize_sequence(camera, local_prior, global_prior, walk["heatmaps"], walk["init"],
                              walk["cam_to_world"], config).world
    assert _errors_mm(walk["init"], world, walk)[1] < _errors_mm(walk["init"], slam_world, walk)[1]


def test_bad_configurations_and_inputs_are_named(camera, priors):
    with pytest.raises(ValueError, match="overlap"):
        OptimizerConfig(overlap=10)
    with pytest.raises(ValueError, match="segment_length"):
        OptimizerConfig(segment_length=12)
    with pytest.raises(ValueError, match="reprojection"):
        OptimizerConfig(reprojection="chamfer")
    with pytest.raises(ValueError, match="line_search must be one of secant, strong_wolfe"):
        OptimizerConfig(line_search="backtracking")
    with pytest.raises(ValueError, match="no local prior"):
        SequenceOptimizer(camera, None, priors[1])
    with pytest.raises(ValueError, match="kind 'global_gravity'"):
        SequenceOptimizer(camera, priors[1], priors[1])
    gmm = load_prior(MODELS / "ablation" / "local_gmm.pt")
    with pytest.raises(ValueError, match="gmm local prior has no latent"):
        SequenceOptimizer(camera, gmm, priors[1])
    optimiser = SequenceOptimizer(camera, *priors)
    with pytest.raises(ValueError, match="heatmaps"):
        optimiser.push(np.zeros((14, 64, 64)), np.zeros((15, 3)))
    with pytest.raises(ValueError, match="local_pose"):
        optimiser.push(np.zeros((15, 64, 64)), np.full((15, 3), np.nan))
    with pytest.raises(ValueError, match="cam_to_world"):
        optimiser.push(np.zeros((15, 64, 64)), np.ones((15, 3)), np.eye(3))
    assert StageWeights().pose == 1.0


def test_body_scale_mode_takes_the_scale_of_monocular_odometry_from_the_walk(camera, priors):
    """02_01 is a 2.9 s walk: SLAM at 0.4 units per metre (true scale 2.5 m per unit). The first
    frames use 1 (not enough walking yet); once the estimate exists it is used, and it is near 2.5."""
    from egomocap.synth.slam_sim import SlamNoise, simulate_slam

    _, local, cam_to_world = egocentric_clip(WALK)
    rng = np.random.default_rng(3)
    uv = camera.project(local.reshape(-1, 3)).reshape(-1, 15, 2) + rng.normal(0.0, 10.0, (len(local), 15, 2))
    distance = np.linalg.norm(local, axis=-1) * (1.0 + rng.normal(0.0, 0.03, local.shape[:2]))
    init = camera.unproject(uv.reshape(-1, 2), distance.ravel()).reshape(local.shape)
    heatmaps = np.stack([MO2CAP2_CROP.gaussian_heatmaps(frame, 1.5) for frame in uv])
    slam = simulate_slam(cam_to_world, 25.0, SlamNoise(scale=0.4), seed=0).cam_to_world
    result = optimize_sequence(camera, *priors, heatmaps, init, slam, OptimizerConfig(scale_mode="body"))
    assert result.scale[0] == 1.0
    assert abs(result.scale[-1] / 2.5 - 1.0) < 0.15

import numpy as np
import pytest

from ego_msgs_py import convert
from ego_msgs_py.transforms import align, make_transform, quaternion_to_matrix, similarity_transform
from egomocap.synth.slam_sim import SlamNoise, read_tum, simulate_slam, write_tum

QUIET = SlamNoise(drift_position_m=0, drift_yaw_deg=0, jitter_position_m=0, jitter_rotation_deg=0,
                  loss_rate_per_min=0, relocalisation_jump_m=0, relocalisation_yaw_deg=0)


def walking_trajectory(frames=500, fps=25.0):
    t = np.arange(frames) / fps
    position = np.stack([1.2 * t, 0.3 * np.sin(t), 1.6 + 0.02 * np.sin(11 * t)], -1)
    yaw = 0.2 * np.sin(0.5 * t)
    q = np.stack([np.zeros_like(t), np.zeros_like(t), np.sin(yaw / 2), np.cos(yaw / 2)], -1)
    return make_transform(quaternion_to_matrix(q), position)


def test_noise_free_slam_is_the_truth_and_scale_scales_about_the_first_pose():
    truth = walking_trajectory()
    exact = simulate_slam(truth, 25.0, QUIET)
    np.testing.assert_allclose(exact.cam_to_world, truth, atol=1e-12)
    assert exact.tracked.all() and np.allclose(np.diff(exact.times), 0.04)
    scaled = simulate_slam(truth, 25.0, SlamNoise(**{**QUIET.__dict__, "scale": 0.5}))
    np.testing.assert_allclose(scaled.cam_to_world[:, :3, 3] - truth[0, :3, 3], 0.5 * (truth[:, :3, 3] - truth[0, :3, 3]))
    np.testing.assert_allclose(scaled.cam_to_world[:, :3, :3], truth[:, :3, :3], atol=1e-12)


def test_seeded_and_deterministic():
    truth = walking_trajectory()
    a, b = simulate_slam(truth, 25.0, seed=3), simulate_slam(truth, 25.0, seed=3)
    np.testing.assert_array_equal(a.cam_to_world, b.cam_to_world)
    assert not np.allclose(np.nan_to_num(a.cam_to_world), np.nan_to_num(simulate_slam(truth, 25.0, seed=4).cam_to_world))


def test_drift_grows_like_a_random_walk():
    truth = walking_trajectory(frames=2500)  # 100 s
    noise = SlamNoise(**{**QUIET.__dict__, "drift_position_m": 0.01})
    finals = np.array([simulate_slam(truth, 25.0, noise, seed=s).cam_to_world[-1, :3, 3] - truth[-1, :3, 3]
                       for s in range(200)])
    assert finals.std(axis=0) == pytest.approx(np.full(3, 0.01 * np.sqrt(100.0)), rel=0.2)


def test_rotation_jitter_has_the_requested_size():
    truth = walking_trajectory(frames=2000)
    noisy = simulate_slam(truth, 25.0, SlamNoise(**{**QUIET.__dict__, "jitter_rotation_deg": 0.5}), seed=1)
    relative = np.swapaxes(truth[:, :3, :3], 1, 2) @ noisy.cam_to_world[:, :3, :3]
    angles = np.degrees(np.arccos(np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert np.sqrt(np.mean(angles ** 2)) == pytest.approx(0.5, rel=0.1)


def test_tracking_loss_gaps_and_relocalisation_jumps():
    truth = walking_trajectory(frames=25 * 600)  # 10 minutes
    noise = SlamNoise(**{**QUIET.__dict__, "loss_rate_per_min": 2.0, "loss_duration_s": (0.4, 0.8),
                         "relocalisation_jump_m": 0.05})
    slam = simulate_slam(truth, 25.0, noise, seed=5)
    starts = np.flatnonzero(np.diff(slam.tracked.astype(int)) == -1)
    assert 10 <= len(starts) <= 35  # ~20 losses expected in 10 minutes
    assert np.isnan(slam.cam_to_world[~slam.tracked]).all() and np.isfinite(slam.cam_to_world[slam.tracked]).all()
    assert 0.005 < 1 - slam.tracked.mean() < 0.04
    error = np.linalg.norm(slam.cam_to_world[:, :3, 3] - truth[:, :3, 3], axis=-1)
    assert np.nanmax(error) > 0.03  # re-anchoring after the gaps leaves the map off by the jumps
    assert error[: starts[0] + 1].max() < 1e-12  # before the first loss, no error at all


def test_tum_round_trip_skips_untracked_frames(tmp_path):
    truth = walking_trajectory(frames=200)
    slam = simulate_slam(truth, 25.0, SlamNoise(loss_rate_per_min=60.0), seed=2)
    assert not slam.tracked.all()
    write_tum(tmp_path / "cam.tum", slam.times, slam.cam_to_world)
    times, poses = read_tum(tmp_path / "cam.tum")
    np.testing.assert_allclose(times, slam.times[slam.tracked])
    np.testing.assert_allclose(poses, slam.cam_to_world[slam.tracked], atol=1e-8)
    # and each pose is usable as an Odometry message
    odom = convert.matrix_to_odometry(poses[7], convert.make_header(times[7], "world"), "ego_fisheye")
    np.testing.assert_allclose(convert.odometry_to_matrix(odom), poses[7], atol=1e-12)


def test_bad_tum_file(tmp_path):
    (tmp_path / "bad.tum").write_text("0.0 1 2 3\n")
    with pytest.raises(ValueError, match=r"TUM trajectory .*bad\.tum: expected 8 columns"):
        read_tum(tmp_path / "bad.tum")
    with pytest.raises(ValueError, match=r"TUM trajectory .*none\.tum: cannot read"):
        read_tum(tmp_path / "none.tum")


def test_similarity_alignment_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(50, 3))
    q = rng.normal(size=4)
    rotation = quaternion_to_matrix(q / np.linalg.norm(q))
    target = 1.7 * points @ rotation.T + [0.3, -2.0, 5.0]
    scale, r, t = similarity_transform(points, target)
    assert scale == pytest.approx(1.7) and np.allclose(r, rotation) and np.allclose(t, [0.3, -2.0, 5.0])
    np.testing.assert_allclose(align(points, target), target, atol=1e-10)
    mirrored = points * [1, 1, -1]  # a reflection is not a rotation: the fit stays proper
    assert np.linalg.det(similarity_transform(mirrored, points)[1]) == pytest.approx(1.0)

import numpy as np
import pytest

from ego_global_optimizer.rigid import (
    MEASURE_NAMES,
    STANDARD_HEIGHT_M,
    AvatarStream,
    BoneLengthEstimator,
    SkeletonSettings,
    fit_rigid,
    skeleton_measures,
)
from ego_msgs_py.skeleton import JOINT_INDEX, STANDARD_BONE_LENGTHS, bone_lengths
from egomocap.synth.dataset import FPS, egocentric_clip

from data_files import DEMO_CLIP, WALK

FIXED_BONES = [j for j in range(1, 15) if j not in (JOINT_INDEX["R_hip"], JOINT_INDEX["L_hip"])]


def _joints(path=WALK):
    clip, _, _ = egocentric_clip(path)
    return clip.joints


def _mpjpe_mm(a, b):
    return 1000.0 * float(np.linalg.norm(a - b, axis=-1).mean())


def _estimated(joints, **kwargs):
    estimator = BoneLengthEstimator(**kwargs)
    for t, frame in enumerate(joints):
        estimator.update(frame, t / FPS)
    return estimator


def test_estimator_freezes_after_five_seconds_within_a_few_mm_of_the_truth_on_noisy_joints():
    truth = _joints(DEMO_CLIP)  # 22 s
    noisy = truth + np.random.default_rng(0).normal(0.0, 0.02, truth.shape)
    estimator = BoneLengthEstimator()
    frozen_at = next(t for t, frame in enumerate(noisy) if estimator.update(frame, t / FPS))
    assert frozen_at == int(5.0 * FPS)
    # Against the truth over the same frames: the spine (shoulder -> hip) bends later in the clip.
    error_mm = 1000.0 * np.abs(estimator.lengths - np.median(bone_lengths(truth[:frozen_at + 1]), axis=0))[1:]
    print("estimated bone length errors (mm):", np.round(error_mm, 1))
    # Noise lengthens a bone on average (by about 2 sigma^2 / length: 4 mm for a 20 cm neck -> shoulder).
    assert error_mm.max() < 12.0 and np.median(error_mm) < 4.0  # measured 10.0 (R_shoulder) and 3.2
    frozen = estimator.lengths
    estimator.update(noisy[200] * 2.0, 200 / FPS)
    np.testing.assert_array_equal(estimator.lengths, frozen)


def test_estimator_waits_for_enough_confident_samples_and_skips_nan_and_unsure_joints():
    truth = _joints()
    estimator = BoneLengthEstimator(freeze_after_s=0.5, min_frames=20)
    unsure = np.ones(15)
    unsure[JOINT_INDEX["R_wrist"]] = 0.2
    for t in range(30):  # 1.2 s, but the right forearm is never confident
        frame = truth[t].copy()
        frame[JOINT_INDEX["L_foot"]] = np.nan if t % 2 else frame[JOINT_INDEX["L_foot"]]
        assert not estimator.update(frame, t / FPS, unsure)
    counts = estimator.sample_counts
    assert counts[JOINT_INDEX["R_wrist"] - 1] == 0 and counts[JOINT_INDEX["L_foot"] - 1] == 15
    assert estimator.lengths is None
    assert counts[MEASURE_NAMES.index("spine")] == 30
    with pytest.raises(ValueError, match="no confident sample of R_elbow->R_wrist to freeze"):
        estimator.freeze()
    for t in range(30, 50):
        estimator.update(truth[t], t / FPS)
    assert estimator.frozen
    np.testing.assert_allclose(estimator.lengths, bone_lengths(truth[:50]).mean(axis=0), atol=0.005)


def test_given_lengths_or_height_replace_the_limbs_estimate_and_the_torso_is_still_measured():
    given = BoneLengthEstimator(lengths=STANDARD_BONE_LENGTHS, freeze_after_s=0.0, min_frames=3)
    np.testing.assert_array_equal(given.lengths, STANDARD_BONE_LENGTHS)
    assert given.given and not given.frozen and given.torso is None
    truth = _joints()
    unsure_wrists = np.ones(15)
    unsure_wrists[[JOINT_INDEX["R_wrist"], JOINT_INDEX["L_wrist"]]] = 0.0  # limbs need no sample
    assert [given.update(truth[t], t / FPS, unsure_wrists) for t in range(3)] == [False, False, True]
    np.testing.assert_array_equal(given.lengths, STANDARD_BONE_LENGTHS)
    np.testing.assert_allclose(given.torso, np.median(skeleton_measures(truth[:3])[:, -2:], axis=0))
    scaled = BoneLengthEstimator(height_m=2 * STANDARD_HEIGHT_M).lengths
    np.testing.assert_allclose(scaled, 2 * STANDARD_BONE_LENGTHS)
    assert 1.4 < STANDARD_HEIGHT_M < 1.6
    with pytest.raises(ValueError, match="lengths must have shape"):
        BoneLengthEstimator(lengths=np.ones(14))
    with pytest.raises(ValueError, match="finite and positive"):
        BoneLengthEstimator(lengths=-STANDARD_BONE_LENGTHS)
    with pytest.raises(ValueError, match="not both"):
        BoneLengthEstimator(lengths=STANDARD_BONE_LENGTHS, height_m=1.7)


def test_rigid_fit_of_a_noisy_walk_keeps_the_lengths_and_does_not_lose_to_the_input():
    truth = _joints()
    noisy = truth + np.random.default_rng(1).normal(0.0, 0.02, truth.shape)
    estimator = _estimated(noisy)
    lengths, _ = estimator.freeze()  # 72 frames: under 5 s
    fitted = fit_rigid(noisy, lengths)
    assert bone_lengths(fitted)[:, FIXED_BONES].std(axis=0).max() < 1e-3
    np.testing.assert_allclose(bone_lengths(fitted)[:, FIXED_BONES], np.broadcast_to(lengths[FIXED_BONES], (72, 12)),
                               atol=1e-9)
    np.testing.assert_array_equal(fitted[:, [JOINT_INDEX["Neck"], JOINT_INDEX["R_hip"], JOINT_INDEX["L_hip"]]],
                                  noisy[:, [JOINT_INDEX["Neck"], JOINT_INDEX["R_hip"], JOINT_INDEX["L_hip"]]])
    to_input, to_truth, noisy_to_truth = _mpjpe_mm(fitted, noisy), _mpjpe_mm(fitted, truth), _mpjpe_mm(noisy, truth)
    print(f"rigid fit: {to_input:.1f} mm from the input, {to_truth:.1f} mm from the truth (input: {noisy_to_truth:.1f})")
    assert to_truth <= 1.03 * noisy_to_truth  # measured 29.2 against 31.8
    assert to_input < 20.0  # measured 15.1


def test_rigid_fit_of_exact_joints_gives_them_back_and_a_rigid_torso_fixes_spine_and_pelvis():
    truth = _joints()
    np.testing.assert_allclose(fit_rigid(truth, bone_lengths(truth[0])), truth, atol=2e-4)
    spine, pelvis = np.median(skeleton_measures(truth)[:, -2:], axis=0)
    fitted = fit_rigid(truth + 0.01, bone_lengths(truth[0]) * 1.05, spine_m=spine, pelvis_m=pelvis)
    np.testing.assert_allclose(skeleton_measures(fitted)[:, -2:], np.broadcast_to([spine, pelvis], (72, 2)))
    np.testing.assert_allclose(bone_lengths(fitted)[:, FIXED_BONES],
                               np.broadcast_to(1.05 * bone_lengths(truth[0])[FIXED_BONES], (72, 12)), atol=1e-9)


def test_rigid_fit_skips_nan_frames_and_refuses_bad_shapes():
    truth = _joints()[:3].copy()
    truth[1, 4, 2] = np.nan
    fitted = fit_rigid(truth, bone_lengths(truth[0]))
    assert np.isnan(fitted[1]).all() and np.isfinite(fitted[[0, 2]]).all()
    assert fit_rigid(truth[0], bone_lengths(truth[0])).shape == (15, 3)
    with pytest.raises(ValueError, match=r"joints must have shape \(T, 15, 3\)"):
        fit_rigid(np.zeros((3, 14, 3)), STANDARD_BONE_LENGTHS)
    with pytest.raises(ValueError, match="spine_m must be a positive"):
        fit_rigid(truth, STANDARD_BONE_LENGTHS, spine_m=-1.0)


def _bone_angles_deg(joints, orientations):
    """Angle between each limb joint's x axis and its bone (to its child), (T, 10)."""
    from ego_msgs_py.transforms import quaternion_to_matrix

    limbs = [(p, c) for c, p in
             [(JOINT_INDEX[s + b], JOINT_INDEX[s + a]) for s in ("R_", "L_")
              for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"),
                           ("ankle", "foot"))]]
    x_axes = quaternion_to_matrix(orientations)[..., :, 0]
    bones = np.stack([joints[:, c] - joints[:, p] for p, c in limbs], axis=1)
    bones /= np.linalg.norm(bones, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(x_axes[:, [p for p, _ in limbs]] * bones, axis=-1), -1, 1)))


def test_avatar_stream_is_the_optimised_pose_until_the_freeze_then_rigid_with_continuous_orientations():
    truth = _joints(DEMO_CLIP)[:200]  # 8 s
    noisy = truth + np.random.default_rng(2).normal(0.0, 0.02, truth.shape)
    local = noisy - noisy[:, :1]
    stream = AvatarStream()
    poses = [stream.pose(t / FPS, noisy[t], local[t], np.ones(15)) for t in range(len(noisy))]
    rigid = np.array([p.rigid for p in poses])
    frozen_at = int(5.0 * FPS)
    assert not rigid[:frozen_at].any() and rigid[frozen_at:].all()
    world = np.array([p.world for p in poses])
    np.testing.assert_array_equal(world[:frozen_at], noisy[:frozen_at])
    after = skeleton_measures(world[frozen_at:])
    limbs_and_torso = [k for k, name in enumerate(MEASURE_NAMES) if not name.endswith("_hip")]  # not shoulder -> hip
    assert after[:, limbs_and_torso].std(axis=0).max() < 1e-9
    local_after = skeleton_measures(np.array([p.local for p in poses[frozen_at:]]))
    np.testing.assert_allclose(local_after[:, limbs_and_torso], after[:, limbs_and_torso], atol=1e-9)
    for name in ("world", "local"):
        q = np.array([getattr(p, f"{name}_orientations") for p in poses])
        assert np.isfinite(q).all()
        assert (np.sum(q[1:] * q[:-1], axis=-1) > 0).all()  # no sign flips between frames
        joints = np.array([getattr(p, name) for p in poses])
        assert np.percentile(_bone_angles_deg(joints, q), 99) < 1e-4  # arccos near 1: 1e-6 degrees of rounding
    _, (spine, pelvis) = stream.skeleton.freeze()
    assert abs(spine - np.median(skeleton_measures(truth[:frozen_at + 1])[:, -2])) < 0.01


def test_avatar_stream_settings():
    truth = _joints()
    no_odometry = AvatarStream().pose(0.0, np.full((15, 3), np.nan), truth[0], None)
    assert np.isnan(no_odometry.world).all() and np.isnan(no_odometry.world_orientations).all()
    assert np.isfinite(no_odometry.local_orientations).all() and not no_odometry.rigid
    tall = AvatarStream(SkeletonSettings(height_m=1.8)).pose(0.0, truth[0], truth[0])
    np.testing.assert_allclose(bone_lengths(tall.world)[FIXED_BONES],
                               (STANDARD_BONE_LENGTHS * 1.8 / STANDARD_HEIGHT_M)[FIXED_BONES])
    off = AvatarStream(SkeletonSettings(rigid=False, freeze_after_s=0.0))
    for t in range(30):
        pose = off.pose(t / FPS, truth[t], truth[t])
    assert off.skeleton.frozen and not pose.rigid
    np.testing.assert_array_equal(pose.world, truth[29])
    for bad, match in (({"height_m": -1.0}, "height_m"), ({"freeze_after_s": -1.0}, "freeze_after_s"),
                       ({"min_confidence": 2.0}, "min_confidence")):
        with pytest.raises(ValueError, match=match):
            SkeletonSettings(**bad)

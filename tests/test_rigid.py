import numpy as np
import pytest

from data_files import DEMO_CLIP, WALK
from egomocap.dataset import FPS, egocentric_clip
from ego_global_optimizer.rigid import STANDARD_HEIGHT_M, BoneLengthEstimator, fit_rigid, torso_lengths
from ego_msgs_py.skeleton import JOINT_INDEX, STANDARD_BONE_LENGTHS, bone_lengths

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
    with pytest.raises(ValueError, match=r"no confident sample of bone\(s\) 2->3"):
        estimator.freeze()
    for t in range(30, 50):
        estimator.update(truth[t], t / FPS)
    assert estimator.frozen
    np.testing.assert_allclose(estimator.lengths, bone_lengths(truth[:50]).mean(axis=0), atol=0.005)


def test_given_lengths_or_height_need_no_estimate():
    assert BoneLengthEstimator(lengths=STANDARD_BONE_LENGTHS).frozen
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
    lengths = estimator.lengths if estimator.frozen else estimator.freeze()  # 72 frames: under 5 s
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
    spine, pelvis = torso_lengths(truth)
    fitted = fit_rigid(truth + 0.01, bone_lengths(truth[0]) * 1.05, spine_m=spine, pelvis_m=pelvis)
    np.testing.assert_allclose(torso_lengths(fitted[:1])[0], spine)
    hips = np.linalg.norm(fitted[:, JOINT_INDEX["L_hip"]] - fitted[:, JOINT_INDEX["R_hip"]], axis=-1)
    np.testing.assert_allclose(hips, pelvis)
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

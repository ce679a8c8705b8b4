import numpy as np
import pytest

from ego_msgs_py.skeleton import BONES, STANDARD_BONE_LENGTHS, bone_lengths
from ego_msgs_py.transforms import quaternion_to_matrix
from egomocap.eval.metrics import (
    acceleration_error,
    ba_mpjpe,
    error_persistence,
    foot_contacts,
    foot_skate,
    global_mpjpe,
    pa_mpjpe,
    pose_metrics,
    with_standard_bones,
)
from egomocap.mocap.load import load_clip
from egomocap.synth.dataset import normalise_world

from data_files import WALK

FPS = 25.0


@pytest.fixture(scope="module")
def walk():
    """Ground truth: a real walk (CMU 02_01), floor at z = 0."""
    return normalise_world(load_clip(WALK)).joints


def rotation(seed):
    q = np.random.default_rng(seed).normal(size=4)
    return quaternion_to_matrix(q / np.linalg.norm(q))


def test_a_rotated_scaled_moved_copy_scores_zero(walk):
    copy = 1.3 * walk @ rotation(0).T + [2.0, -1.0, 0.5]
    assert global_mpjpe(copy, walk) < 1e-6 and pa_mpjpe(copy, walk) < 1e-6 and ba_mpjpe(copy, walk) < 1e-6
    assert acceleration_error(copy, walk, FPS) < 1e-6
    assert foot_skate(copy, walk, FPS) == pytest.approx(foot_skate(walk, walk, FPS), abs=1e-6)


def test_per_frame_rotations_fool_only_pa(walk):
    wobbly = np.stack([frame @ rotation(t).T for t, frame in enumerate(walk)])
    assert pa_mpjpe(wobbly, walk) < 1e-6
    assert global_mpjpe(wobbly, walk) > 100  # one alignment per 100 frames cannot undo them


def test_known_offset_and_noise():
    rng = np.random.default_rng(1)
    gt = rng.normal(0, 0.3, (50, 15, 3))
    shifted = gt.copy()
    shifted[:, 3] += [0.0, 0.0, 0.05]  # one joint 50 mm off: the alignment spreads part of it over all 15
    assert 2.0 < pa_mpjpe(shifted, gt) < 10.0
    noisy = gt + rng.normal(0, 0.01, gt.shape)
    assert 10 < global_mpjpe(noisy, gt) < 20  # E|N(0, 10 mm I3)| = 16 mm


def test_error_persistence_splits_a_constant_offset_from_flicker(walk):
    offset = walk + [0.03, 0.0, 0.0]
    total, persistent = error_persistence(offset, walk, 10)
    whole = len(walk) // 10 * 10
    assert total == pytest.approx(whole * 15 * 0.03 ** 2) and persistent == pytest.approx(total)
    flicker = walk.copy()
    flicker[::2] += 0.02
    flicker[1::2] -= 0.02  # zero mean over every 10 frames
    total, persistent = error_persistence(flicker, walk, 10)
    assert total == pytest.approx(whole * 15 * 3 * 0.02 ** 2) and persistent == pytest.approx(0.0, abs=1e-12)
    noisy = walk + np.random.default_rng(2).normal(0, 0.02, walk.shape)
    total, persistent = error_persistence(noisy, walk, 10)
    assert 0.07 < persistent / total < 0.13  # white noise: a tenth of it survives a 10-frame mean


def test_ba_ignores_bone_lengths_but_not_directions(walk):
    stretched = walk.copy()
    for child, parent in BONES:  # longer legs, same bone directions: rebuilt from the parent down
        factor = 1.2 if child >= 7 else 1.0
        stretched[:, child] = stretched[:, parent] + factor * (walk[:, child] - walk[:, parent])
    assert ba_mpjpe(stretched, walk) < 1e-6 and pa_mpjpe(stretched, walk) > 10
    np.testing.assert_allclose(bone_lengths(with_standard_bones(walk))[:, 1:],
                               np.broadcast_to(STANDARD_BONE_LENGTHS[1:], (len(walk), 14)), atol=1e-12)
    bent = walk.copy()
    bent[:, 3] = bent[:, 2] + (walk[:, 2] - walk[:, 1])  # the right forearm continues the upper arm
    assert ba_mpjpe(bent, walk) > 5


def test_acceleration_error_of_jitter_and_smooth_drift(walk):
    drift = walk + np.linspace(0, 0.5, len(walk))[:, None, None] * [1.0, 0.0, 0.0]  # constant velocity
    assert acceleration_error(drift, walk, FPS, aligned=False) < 1e-6
    jitter = walk + np.random.default_rng(2).normal(0, 0.005, walk.shape)
    # second difference of N(0, 5 mm) noise: sqrt(6) * 5 mm * 25^2 per axis
    assert acceleration_error(jitter, walk, FPS) == pytest.approx(np.sqrt(6) * 5 * 625 * 1.596, rel=0.15)


def test_foot_skating_counts_only_sliding_contact_feet(walk):
    contacts = foot_contacts(walk, FPS)
    assert 0.3 < contacts.mean() < 0.7  # a walk: each foot is down about half the time
    own = foot_skate(walk, walk, FPS)
    assert 0.5 < own < 4.0  # the ground truth's toes roll a little during contact
    sliding = walk.copy()
    sliding[:, 10, 0] += 0.02 * np.arange(len(walk))  # the right toe slides 20 mm per frame
    right_share = contacts[:, 0].sum() / contacts.sum()
    assert foot_skate(sliding, walk, FPS) - own == pytest.approx(20.0 * right_share, rel=0.2)
    assert foot_skate(walk + [0, 0, 0.5], walk, FPS) == pytest.approx(own)  # a pure shift is aligned away


def test_report_keys_and_bad_shapes(walk):
    assert set(pose_metrics(walk, walk, FPS)) == {"global_mpjpe_mm", "pa_mpjpe_mm", "ba_mpjpe_mm",
                                                  "accel_error_mm_s2", "foot_skate_mm"}
    with pytest.raises(ValueError, match=r"must both be \(T, 15, 3\)"):
        global_mpjpe(walk[:, :14], walk[:, :14])
    with pytest.raises(ValueError, match=r"at least 3 frames"):
        acceleration_error(walk[:2], walk[:2], FPS)

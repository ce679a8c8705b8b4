"""Camera poses at image stamps from odometry samples, and the pairing of the estimator's two
outputs by stamp: exact on a real head trajectory, explicit about what it cannot answer."""

import numpy as np
import pytest

from ego_global_optimizer.odometry import FramePairer, OdometryBuffer
from egomocap.synth.dataset import egocentric_clip

from data_files import WALK


@pytest.fixture(scope="module")
def head_path():
    """Camera-to-world of a real walk (CMU 02_01) at 25 fps."""
    return egocentric_clip(WALK)[2]


def test_poses_between_samples_are_interpolated_close_to_the_true_path(head_path):
    odometry = OdometryBuffer(tolerance_s=0.1)
    for frame in range(0, 60, 2):  # odometry at 12.5 Hz, images at 25 Hz
        odometry.add(frame / 25.0, head_path[frame])
    sampled = odometry.pose_at(10 / 25.0)
    assert sampled.status == "tracked" and np.allclose(sampled.pose, head_path[10])
    between = odometry.pose_at(11 / 25.0)
    assert between.status == "interpolated"
    assert np.linalg.norm(between.pose[:3, 3] - head_path[11][:3, 3]) < 0.005  # metres
    rotation_error = np.arccos(np.clip((np.trace(between.pose[:3, :3].T @ head_path[11][:3, :3]) - 1) / 2, -1, 1))
    assert np.degrees(rotation_error) < 1.0
    assert odometry.pose_at(58 / 25.0 + 0.05).status == "pending"  # newer than the latest sample
    assert odometry.pose_at(58 / 25.0 + 0.5).status == "pending"   # by any amount: the caller's wait decides
    assert odometry.pose_at(-0.5).status == "missing"


def test_a_gap_wider_than_the_tolerance_is_missing(head_path):
    odometry = OdometryBuffer(tolerance_s=0.1)
    odometry.add(0.0, head_path[0])
    odometry.add(1.0, head_path[25])
    assert odometry.pose_at(0.5).status == "missing"
    assert OdometryBuffer().pose_at(0.0).status == "pending"  # nothing yet: the odometry may start late


@pytest.mark.parametrize("stamp, pose, problem", [
    (1.0, np.full((4, 4), np.nan), "not finite"),
    (1.0, np.diag([2.0, 1.0, 1.0, 1.0]), "not a rigid transform"),
    (0.5, np.eye(4), "not newer than the last sample"),
    (0.8, np.eye(4), "not newer than the last sample"),
])
def test_bad_samples_are_refused_and_the_buffer_keeps_what_it_had(stamp, pose, problem):
    odometry = OdometryBuffer()
    odometry.add(0.8, np.eye(4))
    with pytest.raises(ValueError, match=problem):
        odometry.add(stamp, pose)
    assert len(odometry) == 1 and odometry.pose_at(0.8).status == "tracked"


def test_old_samples_are_dropped_after_keep_s():
    odometry = OdometryBuffer(keep_s=1.05)
    for k in range(30):
        odometry.add(k * 0.1, np.eye(4))
    assert len(odometry) == 11 and odometry.pose_at(0.5).status == "missing"


def test_pairer_counts_a_half_whose_partner_never_comes_once_it_has_waited_too_long():
    pairer = FramePairer()
    pairer.add(1.0, "heatmaps", "h1", now=10.0)
    pairer.add(2.0, "local_pose", "p2", now=10.5)
    pairer.expire(now=11.2, max_wait=1.0)  # only the first has waited over 1 s
    assert pairer.unmatched == 1 and len(pairer) == 1
    assert pairer.add(2.0, "heatmaps", "h2", now=11.3) == (2.0, "h2", "p2")
    pairer.expire(now=20.0, max_wait=1.0)
    assert pairer.unmatched == 1 and len(pairer) == 0


def test_pairer_matches_by_stamp_in_any_order_and_counts_the_unmatched():
    pairer = FramePairer(max_pending=3)
    assert pairer.add(1.0, "heatmaps", "h1") is None
    assert pairer.add(2.0, "local_pose", "p2") is None
    assert pairer.add(1.0, "local_pose", "p1") == (1.0, "h1", "p1")
    assert pairer.add(2.0, "heatmaps", "h2") == (2.0, "h2", "p2")
    for stamp in (3.0, 4.0, 5.0, 6.0, 7.0):
        pairer.add(stamp, "heatmaps", stamp)
    assert pairer.unmatched == 2 and pairer.add(3.0, "local_pose", "late") is None
    assert pairer.add(7.0, "local_pose", "p7") == (7.0, 7.0, "p7")
    with pytest.raises(ValueError, match="kind"):
        pairer.add(8.0, "markers", None)

"""Camera poses at image stamps from an odometry stream, and heatmaps paired with local poses by
stamp (ROS-free: the optimiser node feeds them from its subscriptions).

Odometry (SLAM / VIO) runs at its own rate and stamps; a frame needs the camera pose at its image
stamp. :class:`OdometryBuffer` keeps the recent samples and answers, for a stamp:

- ``tracked``: a sample within ``match_s`` of it;
- ``interpolated``: samples on both sides, each within ``tolerance_s`` of it (slerp of the
  rotation, linear in position);
- ``pending``: the stamp is newer than the latest sample, so the odometry may still catch up
  (SLAM output lags its images, by more than ``tolerance_s`` at times): ask again later, or give
  up after the caller's deadline;
- ``missing``: no usable samples around it (a gap wider than the tolerance, older than what is
  kept, or none at all once the caller stops waiting). The optimiser then fills the pose
  (:func:`~ego_global_optimizer.optimizer.fill_camera_poses`).

Samples that are not finite, not rigid or not newer than the last are refused with a ValueError
naming the problem, and the buffer keeps what it had.
"""

from bisect import bisect_left
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ego_msgs_py.transforms import interpolate_transform


@dataclass(frozen=True)
class PoseAtStamp:
    status: str                   # tracked, interpolated, pending or missing
    pose: np.ndarray = None       # (4, 4) camera-to-world for tracked and interpolated


class OdometryBuffer:
    def __init__(self, tolerance_s=0.1, match_s=1e-3, keep_s=10.0):
        if not 0 < match_s <= tolerance_s:
            raise ValueError(f"need 0 < match_s <= tolerance_s, got {match_s} and {tolerance_s}")
        self.tolerance_s, self.match_s, self.keep_s = tolerance_s, match_s, keep_s
        self.stamps, self.poses = [], []

    def __len__(self):
        return len(self.stamps)

    def add(self, stamp, cam_to_world):
        """Append a sample; ValueError (nothing stored) for a non-finite, non-rigid or stale one."""
        pose = np.asarray(cam_to_world, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all() or not np.isfinite(stamp):
            raise ValueError(f"odometry at {stamp:.3f} s is not finite")
        rotation = pose[:3, :3]
        if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-4 or np.linalg.det(rotation) <= 0 \
                or not np.allclose(pose[3], [0, 0, 0, 1]):
            raise ValueError(f"odometry at {stamp:.3f} s is not a rigid transform")
        if self.stamps and stamp <= self.stamps[-1]:
            raise ValueError(f"odometry at {stamp:.3f} s is not newer than the last sample ({self.stamps[-1]:.3f} s)")
        self.stamps.append(float(stamp))
        self.poses.append(pose)
        cut = bisect_left(self.stamps, stamp - self.keep_s)
        if cut:
            del self.stamps[:cut], self.poses[:cut]

    def pose_at(self, stamp):
        if not self.stamps:
            return PoseAtStamp("pending")
        i = bisect_left(self.stamps, stamp)
        for j in (i - 1, i):
            if 0 <= j < len(self.stamps) and abs(self.stamps[j] - stamp) <= self.match_s:
                return PoseAtStamp("tracked", self.poses[j].copy())
        if i == len(self.stamps):
            return PoseAtStamp("pending")
        if i == 0:
            return PoseAtStamp("missing")
        before, after = self.stamps[i - 1], self.stamps[i]
        if stamp - before > self.tolerance_s or after - stamp > self.tolerance_s:
            return PoseAtStamp("missing")
        fraction = (stamp - before) / (after - before)
        return PoseAtStamp("interpolated", interpolate_transform(self.poses[i - 1], self.poses[i], fraction))


class FramePairer:
    """Heatmaps and local poses of the same image arrive as separate messages: each ``add`` returns
    ``(stamp, heatmaps, local_pose)`` once both halves of a stamp are in. At most ``max_pending``
    half-frames wait; older ones are dropped and counted in ``unmatched``, as are those that
    :meth:`expire` finds waiting too long (the estimator sends both halves of a frame together,
    so a half whose partner was lost on the way would otherwise wait uncounted for ever)."""

    def __init__(self, max_pending=50):
        self.max_pending = max_pending
        self._pending = OrderedDict()  # stamp -> {"heatmaps": ..., "local_pose": ...}
        self._arrived = {}             # stamp -> clock time its first half came
        self.unmatched = 0

    def __len__(self):
        """Halves waiting for their partner."""
        return len(self._pending)

    def add(self, stamp, kind, value, now=0.0):
        if kind not in ("heatmaps", "local_pose"):
            raise ValueError(f"kind must be heatmaps or local_pose, got {kind!r}")
        key = round(float(stamp), 9)
        halves = self._pending.setdefault(key, {})
        self._arrived.setdefault(key, now)
        halves[kind] = value
        if len(halves) == 2:
            del self._pending[key], self._arrived[key]
            return key, halves["heatmaps"], halves["local_pose"]
        while len(self._pending) > self.max_pending:
            del self._arrived[self._pending.popitem(last=False)[0]]
            self.unmatched += 1
        return None

    def expire(self, now, max_wait):
        """Drop, and count as unmatched, the halves that have waited longer than ``max_wait``."""
        stale = [key for key, arrived in self._arrived.items() if now - arrived > max_wait]
        for key in stale:
            del self._pending[key], self._arrived[key]
        self.unmatched += len(stale)

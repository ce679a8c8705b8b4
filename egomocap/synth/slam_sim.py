"""Simulated SLAM / visual odometry of the head-mounted camera, from its true trajectory.

A live system gets the camera's pose from a SLAM or VIO system with the usual failure modes. This
module makes them reproducible (seeded), so the "+SLAM" baseline and the global optimisation are
evaluated against realistic odometry:

- **unknown scale** (monocular SLAM): translations about the first pose multiplied by ``scale``;
- **drift**: a random walk of the map-to-world error, in position (``drift_position_m``, metres
  per sqrt(second)) and in yaw about gravity (``drift_yaw_deg``, degrees per sqrt(second)); a
  VIO's gravity makes roll and pitch observable, so they do not drift;
- **jitter**: independent per-frame noise in position (``jitter_position_m``) and rotation
  (``jitter_rotation_deg``, about a random axis);
- **tracking loss**: episodes starting at ``loss_rate_per_min`` (Poisson), each lasting a uniform
  ``loss_duration_s`` range, with no pose at all;
- **relocalisation jumps**: after each loss the map is re-anchored with an extra position error
  (``relocalisation_jump_m``) and yaw error (``relocalisation_yaw_deg``), which then persists.

Defaults: a good monocular-inertial system on a walking person: ~1 cm/sqrt(s) position drift and
0.3 deg/sqrt(s) yaw drift (about 1-2 % of the distance walked over a 4 s / 5 m clip, the order of
ORB-SLAM-class absolute trajectory errors on handheld and head-mounted sequences), 3 mm and 0.3 deg
per-frame jitter, and a short loss about every two minutes. Head-mounted cameras turn fast, so
rotation noise dominates the error at the feet: 0.3 deg at 1.4 m is 7 mm. On the shared clips,
the true local pose moved to world by these poses has a Global MPJPE of 12.6 mm (median; ``egomocap
dataset`` records it per clip), a third of the gap between the paper's "+SLAM" Global MPJPE and
its PA-MPJPE (141.8 vs 102.3 mm); the rest of that gap is the estimator's own error.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ego_msgs_py.transforms import (
    axis_angle_to_matrix,
    axis_rotation,
    make_transform,
    matrix_to_quaternion,
    quaternion_to_matrix,
)


@dataclass(frozen=True)
class SlamNoise:
    scale: float = 1.0
    drift_position_m: float = 0.01
    drift_yaw_deg: float = 0.3
    jitter_position_m: float = 0.003
    jitter_rotation_deg: float = 0.3
    loss_rate_per_min: float = 0.5
    loss_duration_s: tuple = (0.2, 1.0)
    relocalisation_jump_m: float = 0.03
    relocalisation_yaw_deg: float = 1.0


@dataclass
class SlamTrajectory:
    times: np.ndarray        # (T,) seconds
    cam_to_world: np.ndarray # (T, 4, 4); NaN where not tracked
    tracked: np.ndarray      # (T,) bool


def simulate_slam(cam_to_world, fps, noise=SlamNoise(), seed=0):
    """SLAM estimates of the true camera-to-world poses (T, 4, 4) sampled at ``fps``."""
    truth = np.asarray(cam_to_world, dtype=np.float64)
    frames = len(truth)
    rng = np.random.default_rng(seed)
    dt = 1.0 / fps
    times = np.arange(frames) * dt

    tracked = np.ones(frames, dtype=bool)
    relocalised = np.zeros(frames, dtype=bool)
    rate = noise.loss_rate_per_min / 60.0 * dt
    t = 0
    while t < frames:
        if rng.random() < rate:
            gap = max(1, int(round(rng.uniform(*noise.loss_duration_s) * fps)))
            tracked[t:t + gap] = False
            if t + gap < frames:
                relocalised[t + gap] = True
            t += gap
        else:
            t += 1

    # Drift of the map: random walks, plus a step at each relocalisation.
    step_position = rng.normal(0.0, noise.drift_position_m * np.sqrt(dt), (frames, 3))
    step_yaw = rng.normal(0.0, np.radians(noise.drift_yaw_deg) * np.sqrt(dt), frames)
    step_position[relocalised] += rng.normal(0.0, noise.relocalisation_jump_m, (relocalised.sum(), 3))
    step_yaw[relocalised] += rng.normal(0.0, np.radians(noise.relocalisation_yaw_deg), relocalised.sum())
    step_position[0], step_yaw[0] = 0.0, 0.0  # the map starts anchored on the first pose
    drift_position = np.cumsum(step_position, axis=0)
    drift_yaw = np.cumsum(step_yaw)

    origin = truth[0, :3, 3]
    position = origin + noise.scale * (truth[:, :3, 3] - origin)
    drift = axis_rotation("z", drift_yaw)
    position = origin + np.einsum("tij,tj->ti", drift, position - origin) + drift_position
    rotation = drift @ truth[:, :3, :3]

    jitter_axes = rng.normal(size=(frames, 3))
    jitter_axes /= np.linalg.norm(jitter_axes, axis=-1, keepdims=True)
    jitter_angles = rng.normal(0.0, np.radians(noise.jitter_rotation_deg), frames)
    rotation = rotation @ axis_angle_to_matrix(jitter_axes, jitter_angles)
    position = position + rng.normal(0.0, noise.jitter_position_m, (frames, 3))

    estimate = make_transform(rotation, position)
    estimate[~tracked] = np.nan
    return SlamTrajectory(times=times, cam_to_world=estimate, tracked=tracked)


def write_tum(path, times, cam_to_world):
    """TUM trajectory file: one line 't tx ty tz qx qy qz qw' per tracked (finite) pose."""
    poses = np.asarray(cam_to_world, dtype=np.float64)
    finite = np.isfinite(poses).all(axis=(1, 2))
    quaternions = matrix_to_quaternion(poses[finite, :3, :3])
    rows = np.column_stack([np.asarray(times)[finite], poses[finite, :3, 3], quaternions])
    np.savetxt(path, rows, fmt="%.9f", header="timestamp tx ty tz qx qy qz qw")


def read_tum(path):
    """(times (N,), cam_to_world (N, 4, 4)) from a TUM trajectory file."""
    path = Path(path)
    try:
        rows = np.loadtxt(path, comments="#", ndmin=2)
    except (OSError, ValueError) as err:
        raise ValueError(f"TUM trajectory {path}: cannot read ({err})") from None
    if rows.shape[1] != 8:
        raise ValueError(f"TUM trajectory {path}: expected 8 columns (t tx ty tz qx qy qz qw), got {rows.shape[1]}")
    return rows[:, 0], make_transform(quaternion_to_matrix(rows[:, 4:]), rows[:, 1:4])

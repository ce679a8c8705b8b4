"""Metric scale of a monocular SLAM trajectory from the body alone, causally.

Monocular SLAM gives camera-to-world poses whose rotations are right (and gravity-aligned: world z
up) but whose translations are in unknown units: c_metric = k c_slam with k (metres per SLAM
unit) unknown. The local pose from the network is metric, so the body tells k: a foot in stance
does not move in the world. Its world position is R_t p_t + k c_t (p_t: camera-frame toe), so
for frames t and t + lag

    a + k b ~ 0,   a = R_{t+lag} p_{t+lag} - R_t p_t (metres),   b = c_{t+lag} - c_t (SLAM units)

for the stance toe. Each frame pair stores a for both toes and b (horizontal components only: the
vertical carries little camera motion and the toe lifts at toe-off). The estimate:

1. a coarse search of log k over four decades about a data-driven guess, minimising
   sum_pairs rho(min_toes |a + k b|^2), rho the Cauchy loss with scale ``noise_m``;
2. iteratively reweighted least squares from there, keeping only pairs that show single stance
   unambiguously: the camera moved at least ``min_step_m`` and the other toe moved at least
   ``swing_ratio`` times as far as the camera (mid-swing). Pairs across heel strike and toe-off,
   where neither toe is still, would otherwise pull k down;
3. a correction for the stance toe's forward creep (``stance_creep``: the toe still moves forward
   by this fraction of the camera's travel, foot roll and mocap skating). It scales k exactly as
   the camera's travel does, so the data cannot tell it apart; it is the median raw error on the
   train split's walking clips (raw estimates there are 3.6 % low).

The scale is None (not enough information) until the single-stance pairs span ``min_travel_m``
of camera travel (standing, turning on the spot, jumping, sitting never get there) and while
fewer than ``min_inlier_fraction`` of them fit a still toe within 2 ``noise_m`` (motion without a
planted foot: cartwheels, pirouettes, sideways shuffles, climbing). ``noise_m`` must match the
pose network: about 1.6 times its per-axis noise at the toes (0.05 m for 3 cm). Memory is
bounded to the last ``max_pairs`` pairs (60 s at 25 fps), so the estimate follows a map whose
scale changes. Frames with NaN in either pose (not tracked) give no pairs.

Measured on the project's 57 converted clips (data/ego, 25 fps) with the noise model of
tests/global_optimizer/test_scale.py on the local pose (3 cm iid plus 2 cm slowly varying, per joint), SLAM
simulated with its default noise at scale 0.4, four noise seeds per clip (relative error of k;
"None" is the share of runs without an answer):

- walking (17 clips of 2.2-5 s): never None; median 2.3 %, 90 % within 6.1 %, worst 10.6 %;
  on the three val/test walks (not used for ``stance_creep``) median 1.5 %, worst 7.2 %;
- per split: train median 2.3 %, worst 10.6 %, None 28 %; val 3.4 %, 7.2 %, None 86 % (dance);
  test 1.0 %, 5.0 %, None 80 % (CMU 02_03-02_10: a run, a jump, punching, bending, washing);
- against the single-stance travel: median 2.3 % (90 % within 5.7 %) for 1.5-2.5 m, 2.1 %
  (6.0 %) for 2.5-5 m, 2.4 % (5.8 %) above 5 m; against the whole camera path: always None below
  2 m, None 70 % and 1.7 % (10.1 %) for 2-4 m, None 38 % and 2.5 % (5.8 %) for 4-6 m, None 26-44 %
  and 2.3 % (5.1-6.0 %) above 6 m;
- live, 10-frame chunks: the first answer comes after 2.4 s of walking (median; 3.6 s at most),
  within 2.0 % (median; 11.5 % at most); one solve over 1500 pairs takes about 5 ms;
- before the creep correction: without the swing gate walking clips come out 9.5 % low, with it
  3.6 %; 3D residuals do no better than horizontal ones (4.3 vs 4.2 % median); a noisier network
  (5 cm iid + 3 cm bias) with ``noise_m=0.08`` gives a median of 4.3 %, worst 12.3 %.

Known limits: running comes out about 10 % low (the stance is shorter than the lag; on these
clips it stays under ``min_travel_m``), and a pose network whose feet skate more or less than
mocap does shifts k by the difference in creep.
"""

import numpy as np

from ego_msgs_py.skeleton import JOINT_INDEX, NUM_JOINTS

TOES = [JOINT_INDEX["R_foot"], JOINT_INDEX["L_foot"]]
SEARCH_DECADES = 2.0  # coarse search: the guess times 10^-2 .. 10^2
SEARCH_STEPS = 161
MAX_ITERATIONS = 100
NO_ANSWER = (None, 0.0, float("nan"))  # (scale, travel, inlier fraction)


class BodyScaleEstimator:
    """Accumulates frames (in chunks of any size) and estimates metres per SLAM unit."""

    def __init__(self, lag=6, min_travel_m=1.5, max_pairs=1500, noise_m=0.05, min_step_m=0.1,
                 swing_ratio=2.0, min_inlier_fraction=0.7, stance_creep=0.036):
        if lag < 1 or max_pairs < 1:
            raise ValueError(f"lag ({lag}) and max_pairs ({max_pairs}) must be positive")
        self.lag, self.min_travel_m, self.max_pairs = int(lag), float(min_travel_m), int(max_pairs)
        self.noise_m, self.min_step_m, self.swing_ratio = float(noise_m), float(min_step_m), float(swing_ratio)
        self.min_inlier_fraction, self.stance_creep = float(min_inlier_fraction), float(stance_creep)
        # The last `lag` frames carry over between calls, so chunked input pairs up like one call.
        self._tail_toes = np.empty((0, 2, 2))
        self._tail_camera = np.empty((0, 2))
        self._a = np.empty((0, 2, 2))
        self._b = np.empty((0, 2))
        self._result = None

    def add(self, local_pose, cam_to_world):
        """Append frames: local pose (T, 15, 3) camera-frame metres, cam_to_world (T, 4, 4) SLAM units."""
        local_pose = np.asarray(local_pose, dtype=np.float64)
        cam_to_world = np.asarray(cam_to_world, dtype=np.float64)
        if local_pose.ndim != 3 or local_pose.shape[1:] != (NUM_JOINTS, 3):
            raise ValueError(f"local_pose: expected (T, {NUM_JOINTS}, 3), got {local_pose.shape}")
        if cam_to_world.ndim != 3 or cam_to_world.shape[1:] != (4, 4):
            raise ValueError(f"cam_to_world: expected (T, 4, 4), got {cam_to_world.shape}")
        if len(local_pose) != len(cam_to_world):
            raise ValueError(f"local_pose and cam_to_world: {len(local_pose)} vs {len(cam_to_world)} frames")
        # Toes relative to the camera, in world axes: only the horizontal rows (world z is up).
        toes = np.einsum("tij,tfj->tfi", cam_to_world[:, :2, :3], local_pose[:, TOES])
        toes = np.concatenate([self._tail_toes, toes])
        camera = np.concatenate([self._tail_camera, cam_to_world[:, :2, 3]])
        a = toes[self.lag:] - toes[:-self.lag]
        b = camera[self.lag:] - camera[:-self.lag]
        finite = np.isfinite(a).all(axis=(1, 2)) & np.isfinite(b).all(axis=1)
        self._a = np.concatenate([self._a, a[finite]])[-self.max_pairs:]
        self._b = np.concatenate([self._b, b[finite]])[-self.max_pairs:]
        self._tail_toes, self._tail_camera = toes[-self.lag:], camera[-self.lag:]
        if finite.any():  # otherwise nothing new to fit: keep the cached answer
            self._result = None

    @property
    def scale(self):
        """Metres per SLAM unit, or None while there is not enough information."""
        return self._solve()[0]

    @property
    def travel(self):
        """Camera travel over the single-stance pairs the estimate rests on, in SLAM units."""
        return self._solve()[1]

    @property
    def inlier_fraction(self):
        """Fraction of those pairs whose stance toe stays within 2 noise_m of still (nan if none)."""
        return self._solve()[2]

    def _solve(self):
        if self._result is None:
            self._result = self._estimate()
        return self._result

    def _estimate(self):
        a, b = self._a, self._b
        bb = (b ** 2).sum(-1)
        if not (bb > 0).any():
            return NO_ANSWER
        # Residuals |a_f + k b|^2 as quadratics in k, for both toes of every pair.
        aa, ab = (a ** 2).sum(-1), (a * b[:, None]).sum(-1)

        def residuals(k):
            return aa + 2.0 * k * ab + k ** 2 * bb[:, None]

        guess = np.median(np.sqrt(aa.min(axis=1))) / np.median(np.sqrt(bb))
        if not guess > 0:
            return NO_ANSWER
        grid = guess * np.logspace(-SEARCH_DECADES, SEARCH_DECADES, SEARCH_STEPS)
        costs = [np.log1p(residuals(k).min(axis=1) / self.noise_m ** 2).sum() for k in grid]
        best = int(np.argmin(costs))
        if best in (0, len(grid) - 1):  # no minimum inside: the cost is flat or monotone
            return NO_ANSWER

        def support(k):
            """Residuals, stance toe per pair, and the pairs that show single stance at this k."""
            e = residuals(k)
            stance = e.argmin(axis=1)
            swing = e[np.arange(len(e)), 1 - stance]
            used = (k ** 2 * bb > self.min_step_m ** 2) & (swing > self.swing_ratio ** 2 * k ** 2 * bb)
            return e[np.arange(len(e)), stance], stance, used

        k = grid[best]
        for _ in range(MAX_ITERATIONS):
            still, stance, used = support(k)
            if not used.any():
                return NO_ANSWER
            w = used / (1.0 + still / self.noise_m ** 2)
            k_new = -(w * ab[np.arange(len(ab)), stance]).sum() / (w * bb).sum()
            if not k_new > 0:
                return NO_ANSWER
            converged = abs(k_new - k) <= 1e-9 * k
            k = k_new
            if converged:
                break

        still, _, used = support(k)
        travel = float(np.sqrt(bb[used]).sum() / self.lag)  # each frame step lies in `lag` pairs
        inliers = float((still[used] < (2.0 * self.noise_m) ** 2).mean()) if used.any() else float("nan")
        scale = k / (1.0 - self.stance_creep)
        enough = scale * travel >= self.min_travel_m and inliers >= self.min_inlier_fraction
        return (float(scale) if enough else None), travel, inliers


def estimate_scale(local_pose, cam_to_world, **kwargs):
    """One-shot: metres per SLAM unit from a whole sequence, or None (see BodyScaleEstimator)."""
    estimator = BodyScaleEstimator(**kwargs)
    estimator.add(local_pose, cam_to_world)
    return estimator.scale

"""A rigid skeleton for avatars: bone lengths fixed once per wearer, and poses fitted to them.

:class:`BoneLengthEstimator` is fed the optimised world joints frame by frame and settles each
bone's length (indexed by child joint, as ``skeleton.bone_lengths``) as the median over the frames
where both of its ends are finite and confident; the lengths freeze once the stream's first
``freeze_after_s`` seconds have passed, as soon as every bone has ``min_frames`` such samples (a
stream that is too short or too unsure of some bone keeps collecting, 14 floats a frame, until it
has them; :meth:`BoneLengthEstimator.freeze` ends that early). Lengths can be given instead, or a
wearer height from which the standard skeleton is scaled.

In :func:`fit_rigid` the Neck and the hips stay where observed; each arm (Neck -> shoulder ->
elbow -> wrist) and leg (hip -> knee -> ankle -> foot) is the least-squares fit of its chain with
the fixed lengths: block coordinate descent over the bone directions, each set to its exact
minimiser given the others, from each bone along its observed direction (the simple rebuild).
The rebuild alone makes every joint inherit the length errors of the bones above it; the
least-squares fit spreads the error over the chain and removes the noise across the constraint.
Measured on the CMU walk 02_01 (72 frames) with 20 mm Gaussian noise per joint (true error 32.0 mm)
and the lengths the estimator gives there, mean over 3 seeds: the fit is 15.3 mm from the input and
29.5 mm from the truth; the rebuild 24.6 mm and 36.5 mm. It converges in about 5 sweeps (``SWEEPS``).

The torso is not rigid in the Mo2Cap2 skeleton: the shoulder -> hip links span the spine, which
bends and stretches, so the hips keep their observed positions. An exporter whose skeleton has
fixed offsets everywhere (BVH) passes ``spine_m`` (hip centre -> Neck) and ``pelvis_m`` (R_hip ->
L_hip) too: then the hips lie at the observed hip centre, +-pelvis_m / 2 along the observed hip
line, and the Neck at spine_m from the hip centre towards the observed Neck.

Frames with a non-finite joint are skipped: the estimator ignores the bones touching such a joint,
fit_rigid returns NaN for the whole frame.
"""

import numpy as np

from ego_msgs_py.bone_frames import body_frames
from ego_msgs_py.skeleton import BONES, JOINT_INDEX, NUM_JOINTS, STANDARD_BONE_LENGTHS

# Standing height = shoulder -> hip + hip -> knee + knee -> ankle (taken as vertical) over the
# share of the height between the shoulders (0.818) and the ankles (0.039; Drillis & Contini's
# segment proportions). For the standard skeleton: 1.46 m.
SHOULDER_TO_ANKLE_SHARE = 0.818 - 0.039
STANDARD_HEIGHT_M = float(np.mean([STANDARD_BONE_LENGTHS[[JOINT_INDEX[side + j] for j in ("hip", "knee", "ankle")]].sum()
                                   for side in ("R_", "L_")]) / SHOULDER_TO_ANKLE_SHARE)

# Chains fitted from a fixed first joint: the arms hang from the Neck, the legs from the hips.
ARMS = ("Neck", "R_shoulder", "R_elbow", "R_wrist"), ("Neck", "L_shoulder", "L_elbow", "L_wrist")
LEGS = ("R_hip", "R_knee", "R_ankle", "R_foot"), ("L_hip", "L_knee", "L_ankle", "L_foot")
SWEEPS = 10


def _checked_lengths(lengths, name="lengths"):
    lengths = np.asarray(lengths, dtype=np.float64)
    if lengths.shape != (NUM_JOINTS,):
        raise ValueError(f"{name} must have shape ({NUM_JOINTS},) (one per child joint), got {lengths.shape}")
    if not (np.isfinite(lengths[1:]).all() and (lengths[1:] > 0).all()):
        raise ValueError(f"{name} must be finite and positive for every bone, got {lengths.tolist()}")
    return np.concatenate([[0.0], lengths[1:]])


class BoneLengthEstimator:
    """Bone lengths (15,) of one wearer: estimated from the stream, given, or scaled from a height.

    ``update(joints, stamp_s, confidence)`` once per frame; ``lengths`` is None until every bone
    has a sample, then the running medians, then the frozen lengths (``frozen`` True). With
    ``lengths`` or ``height_m`` given, nothing is estimated: frozen from the start, updates ignored.
    A bone's sample counts when both ends are finite and have confidence >= ``min_confidence``.
    """

    def __init__(self, freeze_after_s=5.0, min_frames=25, min_confidence=0.5, lengths=None, height_m=None):
        if lengths is not None and height_m is not None:
            raise ValueError("give bone lengths or a wearer height, not both")
        if not freeze_after_s >= 0:
            raise ValueError(f"freeze_after_s must be >= 0, got {freeze_after_s}")
        if not min_frames >= 1:
            raise ValueError(f"min_frames must be >= 1, got {min_frames}")
        self.freeze_after_s, self.min_frames, self.min_confidence = float(freeze_after_s), int(min_frames), min_confidence
        self._first_stamp, self._samples, self._frozen = None, [[] for _ in BONES], None
        if height_m is not None:
            if not (np.isfinite(height_m) and height_m > 0):
                raise ValueError(f"height_m must be a positive number of metres, got {height_m}")
            self._frozen = STANDARD_BONE_LENGTHS * (height_m / STANDARD_HEIGHT_M)
        elif lengths is not None:
            self._frozen = _checked_lengths(lengths)

    @property
    def frozen(self):
        return self._frozen is not None

    @property
    def lengths(self):
        if self._frozen is not None:
            return self._frozen.copy()
        if not all(self._samples):
            return None
        return np.concatenate([[0.0], [np.median(s) for s in self._samples]])

    @property
    def sample_counts(self):
        """Samples so far per bone (14,), in the order of ``skeleton.BONES``."""
        return np.array([len(s) for s in self._samples])

    def update(self, joints, stamp_s, confidence=None):
        """Take one frame: world joints (15, 3), its stamp in seconds, confidences (15,) or None
        (all confident). Returns ``frozen``."""
        if self._frozen is not None:
            return True
        joints = np.asarray(joints, dtype=np.float64)
        if joints.shape != (NUM_JOINTS, 3):
            raise ValueError(f"joints must have shape ({NUM_JOINTS}, 3), got {joints.shape}")
        if not np.isfinite(stamp_s):
            raise ValueError(f"stamp_s must be finite, got {stamp_s}")
        usable = np.isfinite(joints).all(axis=1)
        if confidence is not None:
            confidence = np.asarray(confidence, dtype=np.float64)
            if confidence.shape != (NUM_JOINTS,):
                raise ValueError(f"confidence must have shape ({NUM_JOINTS},), got {confidence.shape}")
            usable &= confidence >= self.min_confidence
        if self._first_stamp is None:
            self._first_stamp = float(stamp_s)
        for samples, (child, parent) in zip(self._samples, BONES):
            if usable[child] and usable[parent]:
                samples.append(float(np.linalg.norm(joints[child] - joints[parent])))
        if stamp_s - self._first_stamp >= self.freeze_after_s and min(map(len, self._samples)) >= self.min_frames:
            self.freeze()
        return self.frozen

    def freeze(self):
        """Freeze the lengths now, from the samples so far (at least one per bone)."""
        if self._frozen is None:
            lengths = self.lengths
            if lengths is None:
                missing = [f"{p}->{c}" for (c, p), s in zip(BONES, self._samples) if not s]
                raise ValueError(f"no confident sample of bone(s) {', '.join(missing)} (by child/parent index) "
                                 "to freeze the bone lengths from")
            self._frozen = lengths
        return self._frozen.copy()


def _unit(v):
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _on_sphere(centre, observed, radius, fallback):
    """The point at ``radius`` from ``centre`` nearest ``observed`` (fallback direction where they coincide)."""
    offset = observed - centre
    direction = np.where(np.linalg.norm(offset, axis=-1, keepdims=True) > 1e-9, offset, fallback)
    return centre + radius * _unit(direction)


def _fit_chain(root, observed, lengths, fallback, sweeps):
    """Least-squares fit of a chain hanging from the fixed ``root`` (T, 3): joints k = 1..n at
    p_k = p_{k-1} + lengths[k] u_k nearest ``observed`` (T, n, 3). Block coordinate descent over
    the unit directions u_k, each set to its exact minimiser given the others:
    u_k = unit(sum_{j >= k} (q_j - p_{k-1} - sum_{k < i <= j} lengths[i] u_i))."""
    n = observed.shape[1]
    directions = np.empty_like(observed)
    start = root
    for k in range(n):  # first guess: each bone along its observed direction, rebuilt down the chain
        directions[:, k] = _unit(_on_sphere(start, observed[:, k], 1.0, fallback) - start)
        start = start + lengths[k] * directions[:, k]
    for _ in range(sweeps):
        start = root
        for k in range(n):
            bones = lengths[:, None] * directions
            below = np.cumsum(bones[:, k + 1:], axis=1) if k + 1 < n else np.zeros_like(bones[:, :0])
            targets = observed[:, k:] - start[:, None]
            targets[:, 1:] -= below
            pull = targets.sum(axis=1)
            directions[:, k] = _unit(np.where(np.linalg.norm(pull, axis=-1, keepdims=True) > 1e-12,
                                              pull, directions[:, k]))
            start = start + lengths[k] * directions[:, k]
    return root[:, None] + np.cumsum(lengths[:, None] * directions, axis=1)


def fit_rigid(joints, lengths, spine_m=None, pelvis_m=None, sweeps=SWEEPS):
    """The pose (T, 15, 3) with bone ``lengths`` (15,) nearest ``joints`` (T, 15, 3) (module
    docstring); ``spine_m`` and ``pelvis_m`` also fix the torso. (15, 3) in gives (15, 3) out."""
    joints = np.asarray(joints, dtype=np.float64)
    single = joints.ndim == 2
    observed = joints[None] if single else joints
    if observed.ndim != 3 or observed.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"joints must have shape (T, {NUM_JOINTS}, 3) or ({NUM_JOINTS}, 3), got {joints.shape}")
    lengths = _checked_lengths(lengths)
    for value, name in ((spine_m, "spine_m"), (pelvis_m, "pelvis_m")):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number of metres, got {value}")
    valid = np.isfinite(observed).all(axis=(1, 2))
    o = np.where(valid[:, None, None], observed, 0.0)
    i = JOINT_INDEX
    fitted = o.copy()
    body = body_frames(o)
    up, left = body[..., 0], body[..., 2]
    hip_centre = (o[:, i["R_hip"]] + o[:, i["L_hip"]]) / 2.0
    if pelvis_m is not None:
        hip_line = _unit(np.where(np.linalg.norm(o[:, i["L_hip"]] - o[:, i["R_hip"]], axis=-1, keepdims=True) > 1e-9,
                                  o[:, i["L_hip"]] - o[:, i["R_hip"]], left))
        fitted[:, i["R_hip"]] = hip_centre - pelvis_m / 2.0 * hip_line
        fitted[:, i["L_hip"]] = hip_centre + pelvis_m / 2.0 * hip_line
    if spine_m is not None:
        fitted[:, i["Neck"]] = _on_sphere(hip_centre, o[:, i["Neck"]], spine_m, up)
    for chain in ARMS + LEGS:
        root, links = chain[0], [i[name] for name in chain[1:]]
        fallback = -up if root.endswith("hip") else (-left if root.startswith("R_") else left)
        fitted[:, links] = _fit_chain(fitted[:, i[root]], o[:, links], lengths[links], fallback, sweeps)
    fitted[~valid] = np.nan
    return fitted[0] if single else fitted


def torso_lengths(joints):
    """Median hip centre -> Neck distance and R_hip -> L_hip distance (m) over the finite frames
    of ``joints`` (T, 15, 3): the ``spine_m`` and ``pelvis_m`` of a rigid torso."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"joints must have shape (T, {NUM_JOINTS}, 3), got {joints.shape}")
    finite = joints[np.isfinite(joints).all(axis=(1, 2))]
    if not len(finite):
        raise ValueError("no finite frame to measure the torso from")
    i = JOINT_INDEX
    hip_centre = (finite[:, i["R_hip"]] + finite[:, i["L_hip"]]) / 2.0
    return (float(np.median(np.linalg.norm(finite[:, i["Neck"]] - hip_centre, axis=-1))),
            float(np.median(np.linalg.norm(finite[:, i["L_hip"]] - finite[:, i["R_hip"]], axis=-1))))

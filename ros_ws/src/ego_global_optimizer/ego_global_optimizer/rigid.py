"""A rigid skeleton for avatars: bone lengths fixed once per wearer, and poses fitted to them.

:class:`BoneLengthEstimator` is fed the optimised world joints frame by frame and settles each
bone's length (indexed by child joint, as ``skeleton.bone_lengths``) and the torso's two measures
(``spine_m``: hip centre -> Neck; ``pelvis_m``: R_hip -> L_hip) as the medians over the frames where
their joints are finite and confident; they freeze once the stream's first ``freeze_after_s``
seconds have passed, as soon as each has ``min_frames`` such samples (a stream that is too short
or too unsure of some bone keeps collecting, 16 floats a frame, until it has them;
:meth:`BoneLengthEstimator.freeze` ends that early). The limb lengths can be given instead, or a
wearer height from which the standard skeleton is scaled; the torso is measured either way (the
Mo2Cap2 release gives no standard torso).

In :func:`fit_rigid` the Neck and the hips stay where observed; each arm (Neck -> shoulder ->
elbow -> wrist) and leg (hip -> knee -> ankle -> foot) is the least-squares fit of its chain with
the fixed lengths: block coordinate descent over the bone directions, each set to its exact
minimiser given the others, from each bone along its observed direction (the simple rebuild).
The rebuild alone makes every joint inherit the length errors of the bones above it; the
least-squares fit spreads the error over the chain and removes the noise across the constraint.
Measured on the CMU walk 02_01 (72 frames) with 20 mm Gaussian noise per joint (true error 32.0 mm)
and the lengths the estimator gives there, mean over 3 seeds: the fit is 15.3 mm from the input and
29.5 mm from the truth; the rebuild 24.6 mm and 36.5 mm. It converges in about 5 sweeps (``SWEEPS``).

The torso is not a bone chain in the Mo2Cap2 skeleton: the shoulder -> hip links span the spine,
which bends, so they are not held. With ``spine_m`` and ``pelvis_m`` given, fit_rigid makes the
torso rigid where a skeleton with fixed offsets everywhere (BVH, an avatar rig) needs it: the hips
lie at the observed hip centre, +-pelvis_m / 2 along the observed hip line, and the Neck at spine_m
from the hip centre towards the observed Neck; the spine still bends and twists against the hips.

:class:`AvatarStream` puts it together for one stream, as the optimiser node publishes it: until
the skeleton freezes the optimised poses as they are (limbs fitted where their lengths are given),
then every pose fitted to the frozen skeleton, torso included; each with its joints' orientations
(:mod:`ego_msgs_py.bone_frames`), continuous over the stream.

Frames with a non-finite joint are skipped: the estimator ignores the measures touching such a
joint, fit_rigid returns NaN for the whole frame.
"""

from dataclasses import dataclass

import numpy as np

from ego_msgs_py.bone_frames import body_frames, bone_frames, continuous_quaternions
from ego_msgs_py.skeleton import BONES, JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, STANDARD_BONE_LENGTHS

# Standing height = shoulder -> hip + hip -> knee + knee -> ankle (taken as vertical) over the
# share of the height between the shoulders (0.818) and the ankles (0.039; Drillis & Contini's
# segment proportions). For the standard skeleton: 1.46 m.
SHOULDER_TO_ANKLE_SHARE = 0.818 - 0.039
STANDARD_HEIGHT_M = float(np.mean([STANDARD_BONE_LENGTHS[[JOINT_INDEX[side + j] for j in ("hip", "knee", "ankle")]].sum()
                                   for side in ("R_", "L_")]) / SHOULDER_TO_ANKLE_SHARE)

# Chains fitted from a fixed first joint: the arms hang from the Neck, the legs from the hips.
CHAINS = (("Neck", "R_shoulder", "R_elbow", "R_wrist"), ("Neck", "L_shoulder", "L_elbow", "L_wrist"),
          ("R_hip", "R_knee", "R_ankle", "R_foot"), ("L_hip", "L_knee", "L_ankle", "L_foot"))
SWEEPS = 10
STAMP_ROUNDING_S = 1e-6  # stamps of whole nanoseconds on an epoch: freeze_after_s apart to within this


def _checked_lengths(lengths, name="lengths"):
    lengths = np.asarray(lengths, dtype=np.float64)
    if lengths.shape != (NUM_JOINTS,):
        raise ValueError(f"{name} must have shape ({NUM_JOINTS},) (one per child joint), got {lengths.shape}")
    if not (np.isfinite(lengths[1:]).all() and (lengths[1:] > 0).all()):
        raise ValueError(f"{name} must be finite and positive for every bone, got {lengths.tolist()}")
    return np.concatenate([[0.0], lengths[1:]])


# The measures the estimator collects: the 14 bones (child, parent), then the torso's spine and
# pelvis, each with the joints that must be usable for a sample.
_I = JOINT_INDEX
MEASURES = tuple((child, parent) for child, parent in BONES) + (
    (_I["Neck"], _I["R_hip"], _I["L_hip"]), (_I["R_hip"], _I["L_hip"]))
MEASURE_NAMES = tuple(f"{JOINT_NAMES[p]}->{JOINT_NAMES[c]}" for c, p in BONES) + ("spine", "pelvis")


def skeleton_measures(joints):
    """The 16 measures (..., 16) of poses (..., 15, 3): bone lengths in BONES order, spine, pelvis."""
    hip_centre = (joints[..., _I["R_hip"], :] + joints[..., _I["L_hip"], :]) / 2.0
    bones = [joints[..., c, :] - joints[..., p, :] for c, p in BONES]
    torso = [joints[..., _I["Neck"], :] - hip_centre, joints[..., _I["L_hip"], :] - joints[..., _I["R_hip"], :]]
    return np.linalg.norm(np.stack(bones + torso, axis=-2), axis=-1)


class BoneLengthEstimator:
    """The rigid skeleton of one wearer: bone ``lengths`` (15,) and ``torso`` (spine_m, pelvis_m).

    ``update(joints, stamp_s, confidence)`` once per frame. Each of the 16 measures (MEASURES)
    takes a sample when its joints are finite and have confidence >= ``min_confidence``. Until a
    measure has a sample, ``lengths`` or ``torso`` is None; then they are the running medians, and
    from the freeze on (``frozen`` True) fixed. ``lengths`` or ``height_m`` give the limb lengths
    from the start instead; the torso is then still measured, and the freeze waits for it only.
    """

    def __init__(self, freeze_after_s=5.0, min_frames=25, min_confidence=0.5, lengths=None, height_m=None):
        if lengths is not None and height_m is not None:
            raise ValueError("give bone lengths or a wearer height, not both")
        if not freeze_after_s >= 0:
            raise ValueError(f"freeze_after_s must be >= 0, got {freeze_after_s}")
        if not min_frames >= 1:
            raise ValueError(f"min_frames must be >= 1, got {min_frames}")
        self.freeze_after_s, self.min_frames, self.min_confidence = float(freeze_after_s), int(min_frames), min_confidence
        self._first_stamp, self._samples, self._frozen = None, [[] for _ in MEASURES], None
        self._given = None
        if height_m is not None:
            if not (np.isfinite(height_m) and height_m > 0):
                raise ValueError(f"height_m must be a positive number of metres, got {height_m}")
            self._given = STANDARD_BONE_LENGTHS * (height_m / STANDARD_HEIGHT_M)
        elif lengths is not None:
            self._given = _checked_lengths(lengths)
        # With given limbs only the torso's samples decide the freeze.
        self._needed = range(len(BONES), len(MEASURES)) if self._given is not None else range(len(MEASURES))

    @property
    def frozen(self):
        return self._frozen is not None

    @property
    def given(self):
        """Whether the limb lengths were given (``lengths`` or ``height_m``) rather than measured."""
        return self._given is not None

    def _medians(self):
        return [np.median(s) if s else np.nan for s in self._samples]

    @property
    def lengths(self):
        if self._frozen is not None:
            return self._frozen[0].copy()
        if self._given is not None:
            return self._given.copy()
        bones = self._medians()[:len(BONES)]
        return None if np.isnan(bones).any() else np.concatenate([[0.0], bones])

    @property
    def torso(self):
        if self._frozen is not None:
            return self._frozen[1]
        torso = self._medians()[len(BONES):]
        return None if np.isnan(torso).any() else tuple(map(float, torso))

    @property
    def sample_counts(self):
        """Samples so far per measure (16,), in the order of MEASURES."""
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
        values = skeleton_measures(np.where(usable[:, None], joints, 0.0))
        for samples, ends, value in zip(self._samples, MEASURES, values):
            if usable[list(ends)].all():
                samples.append(float(value))
        if (stamp_s - self._first_stamp >= self.freeze_after_s - STAMP_ROUNDING_S
                and min(len(self._samples[k]) for k in self._needed) >= self.min_frames):
            self.freeze()
        return self.frozen

    def freeze(self):
        """Freeze the skeleton now, from the samples so far (at least one per measure needed);
        returns (lengths, (spine_m, pelvis_m))."""
        if self._frozen is None:
            lengths, torso = self.lengths, self.torso
            if lengths is None or torso is None:
                missing = [MEASURE_NAMES[k] for k in self._needed if not self._samples[k]]
                raise ValueError(f"no confident sample of {', '.join(missing)} to freeze the skeleton from")
            self._frozen = (lengths, torso)
        return self._frozen[0].copy(), self._frozen[1]


def _unit(v):
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _on_sphere(centre, observed, radius, fallback):
    """The point at ``radius`` from ``centre`` nearest ``observed`` (fallback direction where they coincide)."""
    offset = observed - centre
    direction = np.where(np.linalg.norm(offset, axis=-1, keepdims=True) > 1e-9, offset, fallback)
    return centre + radius * _unit(direction)


def _fit_chain(root, observed, lengths, fallback, sweeps):
    """Least-squares fit of chains hanging from the fixed ``root`` (B, 3): joints k = 1..n at
    p_k = p_{k-1} + lengths[:, k] u_k nearest ``observed`` (B, n, 3), ``lengths`` (B, n). Block
    coordinate descent over the unit directions u_k, each set to its exact minimiser given the others:
    u_k = unit(sum_{j >= k} (q_j - p_{k-1} - sum_{k < i <= j} lengths[i] u_i))."""
    n = observed.shape[1]
    directions = np.empty_like(observed)
    start = root
    for k in range(n):  # first guess: each bone along its observed direction, rebuilt down the chain
        directions[:, k] = _unit(_on_sphere(start, observed[:, k], 1.0, fallback) - start)
        start = start + lengths[:, k, None] * directions[:, k]
    for _ in range(sweeps):
        start = root
        for k in range(n):
            bones = lengths[..., None] * directions
            below = np.cumsum(bones[:, k + 1:], axis=1) if k + 1 < n else np.zeros_like(bones[:, :0])
            targets = observed[:, k:] - start[:, None]
            targets[:, 1:] -= below
            pull = targets.sum(axis=1)
            directions[:, k] = _unit(np.where(np.linalg.norm(pull, axis=-1, keepdims=True) > 1e-12,
                                              pull, directions[:, k]))
            start = start + lengths[:, k, None] * directions[:, k]
    return root[:, None] + np.cumsum(lengths[..., None] * directions, axis=1)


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
    # The four chains (three links each) at once, as one batch of T x 4.
    roots = np.stack([fitted[:, i[chain[0]]] for chain in CHAINS], axis=1)
    links = [[i[name] for name in chain[1:]] for chain in CHAINS]
    fallbacks = np.stack([-up if chain[0].endswith("hip") else (-left if chain[0].startswith("R_") else left)
                          for chain in CHAINS], axis=1)
    chains = _fit_chain(roots.reshape(-1, 3), o[:, links].reshape(-1, 3, 3),
                        np.broadcast_to(lengths[links], (len(o), len(CHAINS), 3)).reshape(-1, 3),
                        fallbacks.reshape(-1, 3), sweeps)
    fitted[:, np.ravel(links)] = chains.reshape(len(o), -1, 3)
    fitted[~valid] = np.nan
    return fitted[0] if single else fitted


@dataclass(frozen=True)
class SkeletonSettings:
    rigid: bool = True            # fit the published poses to the wearer's skeleton once it froze
    freeze_after_s: float = 5.0   # measure the skeleton over the stream's first seconds
    height_m: float = 0.0         # > 0: the wearer's height, the limbs scaled from the standard skeleton
    min_confidence: float = 0.5   # heatmap peak a joint needs to count in the measurement

    def __post_init__(self):
        if not self.freeze_after_s >= 0:
            raise ValueError(f"freeze_after_s must be >= 0 (got {self.freeze_after_s})")
        if not (np.isfinite(self.height_m) and self.height_m >= 0):
            raise ValueError(f"height_m must be a height in metres, or 0 to measure the wearer (got {self.height_m})")
        if not 0 <= self.min_confidence <= 1:
            raise ValueError(f"min_confidence must lie in [0, 1] (got {self.min_confidence})")


@dataclass
class AvatarPose:
    world: np.ndarray               # (15, 3) world frame (NaN without a world pose)
    local: np.ndarray               # (15, 3) camera frame
    world_orientations: np.ndarray  # (15, 4) quaternions (x, y, z, w) of the joint frames in the world
    local_orientations: np.ndarray  # (15, 4) the same in the camera frame
    rigid: bool                     # fitted to the frozen skeleton


class AvatarStream:
    """One stream's avatar poses (module docstring): ``poses()`` for the optimised frames, in order
    and in batches as they come (a batch costs about what one frame does)."""

    def __init__(self, settings=SkeletonSettings()):
        self.settings = settings
        self.skeleton = BoneLengthEstimator(settings.freeze_after_s, min_confidence=settings.min_confidence,
                                            height_m=settings.height_m or None)
        self._last = {"world": None, "local": None}  # the latest finite orientation of each joint

    def poses(self, stamps_s, world, local, confidence=None):
        """AvatarPoses of frames in stream order: stamps (T,) in s, optimised world and local joints
        (T, 15, 3) and their confidences (T, 15) or None."""
        world, local = np.asarray(world, dtype=np.float64), np.asarray(local, dtype=np.float64)
        rigid = np.zeros(len(world), dtype=bool)
        for t, pose in enumerate(world):
            if np.isfinite(pose).all():
                self.skeleton.update(pose, stamps_s[t], None if confidence is None else confidence[t])
            rigid[t] = self.settings.rigid and self.skeleton.frozen
        joints = np.concatenate([world, local])  # both in one fit: its cost is per call more than per pose
        both = np.concatenate([rigid, rigid])
        if both.any():
            (spine_m, pelvis_m) = self.skeleton.torso
            joints[both] = fit_rigid(joints[both], self.skeleton.lengths, spine_m, pelvis_m)
        if self.settings.rigid and self.skeleton.given and not both.all():
            joints[~both] = fit_rigid(joints[~both], self.skeleton.lengths)
        frames = bone_frames(joints)
        orientations = {}
        for name, block in (("world", frames[:len(world)]), ("local", frames[len(world):])):
            orientations[name] = continuous_quaternions(block, self._last[name])
            for q in orientations[name]:
                self._last[name] = q if self._last[name] is None else np.where(np.isfinite(q), q, self._last[name])
        return [AvatarPose(joints[t], joints[len(world) + t], orientations["world"][t], orientations["local"][t],
                           bool(rigid[t])) for t in range(len(world))]

    def pose(self, stamp_s, world, local, confidence=None):
        """The AvatarPose of one frame (``poses`` of a batch of one)."""
        return self.poses([stamp_s], [world], [local], None if confidence is None else [confidence])[0]

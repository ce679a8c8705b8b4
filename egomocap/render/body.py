"""The wearer's body as ray-traceable primitives, built from the 15 joints and the head frame.

Conventions: everything in the fisheye camera frame (x right, y down, z forward along the optical
axis), metres. ``camera_from_head`` is the 4x4 pose of the head frame in camera coordinates: its
origin is the base of the skull (top of the neck), its columns 0, 1, 2 are the head's forward,
left and up directions.

Two kinds of primitive, both convex:

- :class:`RoundCone`: the convex hull of two spheres (a capsule whose radius tapers linearly
  between its ends), for limbs, the neck, the shoulder girdle and the hips.
- :class:`Ellipsoid`: centre, rotation (columns = its axes) and semi-axes, for the torso, the
  hands and the head.

Every primitive belongs to a body part (``PART_*``: the per-pixel part ids of the renderer) and to
a clothing group (``GROUP_*``: which texture it wears).
"""

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ego_msgs_py.skeleton import JOINT_INDEX
from egomocap.synth.headcam import HeadCamera

# Per-pixel part ids. Ids below FIRST_BODY_PART are not the wearer.
PART_NAMES = (
    "outside",        # outside the image circle: black
    "background",     # walls and ceiling of the room
    "floor",
    "head", "neck", "torso",
    "R_upper_arm", "R_forearm", "R_hand",
    "L_upper_arm", "L_forearm", "L_hand",
    "R_thigh", "R_shin", "R_foot",
    "L_thigh", "L_shin", "L_foot",
)
PART_ID = {name: i for i, name in enumerate(PART_NAMES)}
PART_OUTSIDE, PART_BACKGROUND, PART_FLOOR = 0, 1, 2
FIRST_BODY_PART = PART_ID["head"]
LEG_PARTS = tuple(PART_ID[f"{side}_{piece}"] for side in "RL" for piece in ("thigh", "shin", "foot"))

# Clothing groups: each wears one texture (see scene.Appearance).
GROUP_NAMES = ("skin", "shirt", "sleeve", "trousers", "lower_leg", "shoes")
GROUP_ID = {name: i for i, name in enumerate(GROUP_NAMES)}

# The mean egocentric pose of the authors' release (docs/cameras.md), camera frame, metres.
MEAN_LOCAL_POSE = np.array([
    [6, 234, 176],
    [146, 233, 221], [259, 188, 404], [281, 73, 488],
    [-131, 239, 232], [-218, 204, 436], [-234, 91, 529],
    [123, 240, 675], [158, 133, 1019], [172, 176, 1332], [215, 37, 1392],
    [-52, 243, 684], [-59, 149, 1038], [-36, 180, 1353], [-80, 45, 1408],
], dtype=np.float64) / 1000.0

# Head-frame placement of the head's pieces, metres (forward, left, up from the skull base), as
# (centre, semi-axes) for ellipsoids: an adult head about 0.20 m deep, 0.155 m wide, 0.23 m tall.
_CRANIUM = ((0.015, 0.0, 0.085), (0.100, 0.078, 0.105))
_FACE = ((0.060, 0.0, 0.000), (0.064, 0.060, 0.082))
_CHIN = ((0.074, 0.0, -0.045), (0.040, 0.046, 0.035))


@dataclass(frozen=True)
class BodyShape:
    """Per-sequence body-shape factors; 1 is the adult this module's radii describe."""

    girth: float = 1.0          # scales limb and neck radii and the torso's width
    torso_depth: float = 1.0    # scales the torso's front-to-back depth (chest, belly)
    head_size: float = 1.0      # scales the head and chin about the skull base

    @classmethod
    def sample(cls, rng):
        """A random adult: girth 0.85-1.25, torso depth 0.85-1.3 (times girth), head 0.93-1.07."""
        girth = rng.uniform(0.85, 1.25)
        return cls(girth=girth, torso_depth=girth * rng.uniform(0.85, 1.3),
                   head_size=rng.uniform(0.93, 1.07))


@dataclass
class RoundCone:
    """Convex hull of the spheres (a, radius_a) and (b, radius_b)."""

    a: np.ndarray
    b: np.ndarray
    radius_a: float
    radius_b: float
    part: int
    group: int
    joint_a: int = -1           # joint at end a (-1: none); its sphere is that joint's flesh
    joint_b: int = -1

    def bounding_sphere(self):
        centre = 0.5 * (self.a + self.b)
        return centre, 0.5 * float(np.linalg.norm(self.b - self.a)) + max(self.radius_a, self.radius_b)

    def contains(self, point):
        """Whether ``point`` (3,) lies strictly inside (exact signed distance, after Quilez)."""
        axis = self.b - self.a
        l2 = float(axis @ axis)
        rel = np.asarray(point, dtype=np.float64) - self.a
        if l2 <= (self.radius_a - self.radius_b) ** 2:  # one sphere holds the other
            return bool(min(np.linalg.norm(rel) - self.radius_a,
                            np.linalg.norm(rel - axis) - self.radius_b) < 0.0)
        rr = self.radius_a - self.radius_b
        a2 = l2 - rr * rr
        y = float(rel @ axis)
        z = y - l2
        x2 = float(np.sum((rel * l2 - axis * y) ** 2))
        k = math.copysign(rr * rr * x2, rr)
        if math.copysign(a2 * z * z * l2, z) > k:
            distance = math.sqrt(x2 + z * z * l2) / l2 - self.radius_b
        elif math.copysign(a2 * y * y * l2, y) < k:
            distance = math.sqrt(x2 + y * y * l2) / l2 - self.radius_a
        else:
            distance = (math.sqrt(x2 * a2 / l2) + y * rr) / l2 - self.radius_a
        return distance < 0.0


@dataclass
class Ellipsoid:
    """Points x with |diag(1/semi_axes) rotation^T (x - centre)| <= 1."""

    centre: np.ndarray
    rotation: np.ndarray        # (3, 3), columns: the ellipsoid's axes in camera coordinates
    semi_axes: np.ndarray       # (3,)
    part: int
    group: int
    joints: tuple = ()          # joints embedded in this piece of flesh (for visibility)

    def bounding_sphere(self):
        return self.centre, float(np.max(self.semi_axes))

    def contains(self, point):
        local = (np.asarray(point, float) - self.centre) @ self.rotation / self.semi_axes
        return float(local @ local) < 1.0


@dataclass
class Body:
    """The primitives of one frame plus what the visibility rule needs."""

    cones: list
    ellipsoids: list

    @property
    def primitives(self):
        return self.cones + self.ellipsoids


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else v * 0.0


def _torso_frame(joints):
    """(Neck joint, down axis, left axis, front axis) of the torso in camera coordinates."""
    neck = joints[JOINT_INDEX["Neck"]]
    mid_hip = 0.5 * (joints[JOINT_INDEX["R_hip"]] + joints[JOINT_INDEX["L_hip"]])
    down = _unit(mid_hip - neck)
    across = (joints[JOINT_INDEX["L_shoulder"]] - joints[JOINT_INDEX["R_shoulder"]]
              + joints[JOINT_INDEX["L_hip"]] - joints[JOINT_INDEX["R_hip"]])
    left = _unit(across - (across @ down) * down)
    if not left.any():  # degenerate pose: any axis across the spine
        left = _unit(np.cross(down, [0.0, 1.0, 0.0]) if abs(down[1]) < 0.9 else np.cross(down, [1.0, 0.0, 0.0]))
    front = np.cross(down, left)  # head frame: forward = left x up, with up = -down
    return neck, down, left, front


def build_body(local_joints, camera_from_head, shape=BodyShape()):
    """Primitives of the wearer for one frame.

    ``local_joints`` (15, 3) camera-frame metres; ``camera_from_head`` (4, 4) as in the module
    docstring. Raises ValueError when the camera lies inside the head (a wrong camera_from_head);
    warns when another body part contains the camera (that part is then not drawn, since rays
    start inside it).
    """
    j = np.asarray(local_joints, dtype=np.float64)
    g = shape.girth
    cones, ellipsoids = [], []

    def limb(start, end, radius_start, radius_end, part, group):
        ia, ib = JOINT_INDEX[start], JOINT_INDEX[end]
        cones.append(RoundCone(j[ia], j[ib], radius_start * g, radius_end * g, PART_ID[part],
                               GROUP_ID[group], ia, ib))

    for side in "RL":
        limb(f"{side}_shoulder", f"{side}_elbow", 0.054, 0.042, f"{side}_upper_arm", "shirt")
        limb(f"{side}_elbow", f"{side}_wrist", 0.040, 0.029, f"{side}_forearm", "sleeve")
        limb(f"{side}_hip", f"{side}_knee", 0.085, 0.058, f"{side}_thigh", "trousers")
        limb(f"{side}_knee", f"{side}_ankle", 0.055, 0.042, f"{side}_shin", "lower_leg")
        limb(f"{side}_ankle", f"{side}_foot", 0.048, 0.036, f"{side}_foot", "shoes")
        # The hand: a spheroid starting at the wrist, along the forearm.
        wrist = j[JOINT_INDEX[f"{side}_wrist"]]
        along = _unit(wrist - j[JOINT_INDEX[f"{side}_elbow"]])
        if along.any():
            half_length = 0.085 * g
            ellipsoids.append(Ellipsoid(wrist + along * half_length, _frame_with_first_axis(along),
                                        np.array([half_length, 0.042 * g, 0.042 * g]),
                                        PART_ID[f"{side}_hand"], GROUP_ID["skin"]))

    # Torso: shoulder girdle and hip cones plus chest, belly and pelvis ellipsoids on the spine.
    neck_joint, down, left, front = _torso_frame(j)
    rotation = np.stack([down, left, front], axis=1)
    spine = float(np.linalg.norm(0.5 * (j[JOINT_INDEX["R_hip"]] + j[JOINT_INDEX["L_hip"]]) - neck_joint))
    shoulder_half = 0.5 * float(np.linalg.norm(j[JOINT_INDEX["R_shoulder"]] - j[JOINT_INDEX["L_shoulder"]]))
    hip_half = 0.5 * float(np.linalg.norm(j[JOINT_INDEX["R_hip"]] - j[JOINT_INDEX["L_hip"]]))
    d = shape.torso_depth
    torso_pieces = (  # (fraction down the spine, half length, half width, half depth, joints)
        (0.22, 0.17, shoulder_half * 1.02 * g, 0.115 * d, ("Neck", "R_shoulder", "L_shoulder")),
        (0.60, 0.17, (0.5 * (shoulder_half + hip_half) + 0.05) * g, 0.112 * d, ()),
        (0.90, 0.14, (hip_half + 0.075) * g, 0.105 * d, ("R_hip", "L_hip")),
    )
    for fraction, half_length, half_width, half_depth, joints in torso_pieces:
        # The chest and belly sit a little in front of the joints' plane.
        centre = neck_joint + down * (fraction * spine) + front * (0.02 * d)
        ellipsoids.append(Ellipsoid(centre, rotation, np.array([half_length, half_width, half_depth]),
                                    PART_ID["torso"], GROUP_ID["shirt"],
                                    tuple(JOINT_INDEX[n] for n in joints)))
    cones.append(RoundCone(j[JOINT_INDEX["R_shoulder"]], j[JOINT_INDEX["L_shoulder"]], 0.060 * g, 0.060 * g,
                           PART_ID["torso"], GROUP_ID["shirt"]))
    cones.append(RoundCone(j[JOINT_INDEX["R_hip"]], j[JOINT_INDEX["L_hip"]], 0.088 * g, 0.088 * g,
                           PART_ID["torso"], GROUP_ID["trousers"]))

    head, neck = _head_and_neck(np.asarray(camera_from_head, dtype=np.float64), j[JOINT_INDEX["Neck"]], shape)
    for primitive in head + [neck]:
        if primitive.contains(np.zeros(3)):
            raise ValueError(
                f"camera_from_head puts the camera inside the wearer's {PART_NAMES[primitive.part]} "
                f"(camera at {np.round(_camera_in_head(camera_from_head), 3).tolist()} m in the head frame); "
                "the camera must sit in front of the face")
    body = Body(cones + [neck], ellipsoids + head)
    inside = sorted({PART_NAMES[p.part] for p in body.primitives if p.contains(np.zeros(3))})
    if inside:
        warnings.warn(f"the camera lies inside the wearer's {', '.join(inside)}; not drawn", stacklevel=2)
    return body


def _camera_in_head(camera_from_head):
    rotation, translation = camera_from_head[:3, :3], camera_from_head[:3, 3]
    return -rotation.T @ translation


def _frame_with_first_axis(axis):
    """A rotation whose first column is ``axis`` (unit)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    second = _unit(np.cross(axis, helper))
    return np.stack([axis, second, np.cross(axis, second)], axis=1)


def _head_and_neck(camera_from_head, neck_joint, shape):
    """The cranium, face and chin ellipsoids, and the neck cone from the skull base to the Neck joint."""
    rotation, skull_base = camera_from_head[:3, :3], camera_from_head[:3, 3]
    s = shape.head_size

    def at(offset):
        return skull_base + rotation @ (np.asarray(offset) * s)

    head_part, skin = PART_ID["head"], GROUP_ID["skin"]
    head = [Ellipsoid(at(c), rotation, np.asarray(axes) * s, head_part, skin) for c, axes in (_CRANIUM, _FACE, _CHIN)]
    neck = RoundCone(skull_base, neck_joint, 0.052 * shape.girth, 0.060 * shape.girth, PART_ID["neck"], skin,
                     -1, JOINT_INDEX["Neck"])
    return head, neck


# The mount that fits MEAN_LOCAL_POSE (the release's mean pose has no head): the skull base 0.10 m
# above its Neck joint and 1.6 cm in front of it (a neck leaning slightly forward), so the head sits
# on the mean pose's shoulders, the lens about 12 cm in front of the face at nose height. Mocap
# sequences carry their own camera_from_head (egomocap.synth.headcam.HeadCamera, fitted to real clips).
MEAN_POSE_CAMERA = HeadCamera(forward_m=0.24, up_m=0.04, pitch_deg=98.0)


def joint_flesh(body, joint_index):
    """The primitives whose flesh around joint ``joint_index`` counts as the joint's own: the end
    spheres of the limbs that end at it (as (centre, radius) spheres) and the torso ellipsoids it
    is embedded in."""
    spheres = []
    for cone in body.cones:
        if cone.joint_a == joint_index:
            spheres.append((cone.a, cone.radius_a))
        if cone.joint_b == joint_index:
            spheres.append((cone.b, cone.radius_b))
    ellipsoids = [e for e in body.ellipsoids if joint_index in e.joints]
    return spheres, ellipsoids


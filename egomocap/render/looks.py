"""What an anny-mesh render looks like, drawn once per look (a chunk of a sequence): clothes,
skin and hair as per-vertex colours, furniture in the room, an object in a hand now and then,
lighting and the camera's imperfections.

Colours and patterns are ours, procedural (:class:`.scene.Texture`): anny ships no textures.
Patterns are evaluated at the rest-pose vertices, so they move with the skin; the mesh's vertices
lie 1-2 cm apart, so patterns finer than that fade to their mean (the footprint of
:meth:`.scene.Texture.albedo`).

Clothes are regions of the mesh chosen by each vertex's dominant bone and its position along
that bone in the rest pose: long or short sleeves or none; trousers, shorts or a skirt; shoes;
a second colour for the sleeves (two-tone) now and then; hair on the scalp unless bald.
"""

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from .body import PART_BACKGROUND
from .environment import PanoramaSetting
from .raster import ray_boxes
from .scene import TEXTURE_KINDS, Appearance, Texture, _random_colour, _skin_colour, _trousers_colour, _variant

VERTEX_SPACING_M = 0.012  # the footprint patterns are filtered with

# Outfit probabilities.
SLEEVES = (("long", 0.45), ("short", 0.40), ("none", 0.15))
LEGWEAR = (("trousers", 0.6), ("shorts", 0.2), ("skirt", 0.2))
TWO_TONE, BALD, GLOVES, HELD_OBJECT, MOTION_BLUR = 0.3, 0.1, 0.05, 0.15, 0.4
# With photographed environments: the share of looks set in one (the rest in the procedural
# rooms), and the chance that a shirt or legwear is a photographic texture.
PANORAMA_SHARE, PHOTO_CLOTHING = 0.7, 0.4

# Held objects: half sizes (metres) of a phone, a book, a bottle, a box.
OBJECT_HALF_SIZES = ((0.035, 0.075, 0.005), (0.11, 0.15, 0.015), (0.035, 0.035, 0.12), (0.10, 0.08, 0.06))


def _choose(rng, options):
    names, weights = zip(*options)
    return names[int(rng.choice(len(names), p=np.array(weights) / sum(weights)))]


@dataclass(frozen=True)
class Furniture:
    """Boxes standing on the floor (tables, cabinets, crates): corners ``low``/``high`` (K, 3)
    world, one texture each."""

    low: np.ndarray
    high: np.ndarray
    textures: tuple

    @classmethod
    def sample(cls, rng, room, camera_positions, clearance=0.6):
        """0-5 boxes inside ``room``, none within ``clearance`` metres (horizontally) of a camera
        position, where the wearer stands."""
        positions = np.asarray(camera_positions, dtype=np.float64).reshape(-1, 3)[:, :2]
        low, high, textures = [], [], []
        for _ in range(int(rng.integers(0, 6)) * 4):  # a few tries per box
            if len(low) == 5:
                break
            half = rng.uniform([0.2, 0.2], [0.8, 0.5])
            if rng.uniform() < 0.5:
                half = half[::-1]
            top = rng.uniform(0.4, 1.0) if rng.uniform() < 0.6 else rng.uniform(1.0, 2.0)
            centre = rng.uniform(room.low[:2] + half, np.maximum(room.high[:2] - half, room.low[:2] + half + 1e-3))
            gap = np.maximum(np.abs(positions - centre) - half, 0.0)
            if len(positions) and np.hypot(gap[:, 0], gap[:, 1]).min() < clearance:
                continue
            low.append([*(centre - half), 0.0])
            high.append([*(centre + half), min(top, room.high[2] - 0.05)])
            colour = rng.choice([_random_colour(rng, (0.3, 0.7), (0.2, 0.6), hue=rng.uniform(8, 25)),
                                 _random_colour(rng)])
            textures.append(Texture.sample(rng, colour, _variant(rng, colour), ("plain", "wood", "noise", "stripes"),
                                           (0.1, 0.6)))
        return cls(np.array(low).reshape(-1, 3), np.array(high).reshape(-1, 3), tuple(textures))

    def draw(self, origin, rays, distance, points, normals, albedo, part, footprint):
        """Where a box is nearer than ``distance`` along world ``rays`` (M, 3) from ``origin``,
        overwrite the hit arrays (in place)."""
        if not len(self.low):
            return
        room_distance = distance.copy()
        box = np.full(len(rays), -1, np.int64)
        axis = np.zeros(len(rays), np.int64)
        ray_boxes(origin, rays, self.low, self.high, distance, box, axis)
        for k, texture in enumerate(self.textures):
            rows = np.flatnonzero(box == k)
            if not len(rows):
                continue
            footprint[rows] *= distance[rows] / room_distance[rows]  # footprints grow with the distance
            points[rows] = origin + rays[rows] * distance[rows, None]
            normal = np.zeros((len(rows), 3))
            normal[np.arange(len(rows)), axis[rows]] = -np.sign(rays[rows, axis[rows]])
            normals[rows] = normal
            slant = np.maximum(np.abs(np.sum(normal * rays[rows], axis=1)), 0.2)
            albedo[rows] = texture.albedo(points[rows] - self.low[k], footprint[rows] / slant)
            part[rows] = PART_BACKGROUND


@dataclass(frozen=True)
class HeldObject:
    """A box held in one hand: which wrist, its half sizes, its offset and turn in the hand."""

    side: str                   # "R" or "L"
    half_size: np.ndarray       # (3,)
    turn: np.ndarray            # (3, 3) rotation in the hand frame
    colour: np.ndarray          # linear RGB

    _CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    # Two outward-wound triangles per face of the corner cube above.
    _FACES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                       [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int32)

    @classmethod
    def sample(cls, rng):
        half = np.array(OBJECT_HALF_SIZES[int(rng.integers(len(OBJECT_HALF_SIZES)))]) * rng.uniform(0.8, 1.25)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        turn = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        return cls(str(rng.choice(["R", "L"])), half, turn, _random_colour(rng) ** 2.2)

    def mesh(self, joints):
        """Vertices (8, 3) and faces (12, 3) of the box in the hand of the world ``joints`` (15, 3)."""
        from ego_msgs_py.skeleton import JOINT_INDEX

        wrist, elbow = joints[JOINT_INDEX[f"{self.side}_wrist"]], joints[JOINT_INDEX[f"{self.side}_elbow"]]
        along = (wrist - elbow) / max(np.linalg.norm(wrist - elbow), 1e-6)
        side = np.cross(along, [0.0, 0.0, 1.0])
        side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else np.array([1.0, 0.0, 0.0])
        hand = np.stack([along, side, np.cross(along, side)], axis=1)
        centre = wrist + along * (0.08 + self.half_size.max() * 0.5)
        corners = (self._CORNERS * self.half_size) @ (hand @ self.turn).T + centre
        return corners, self._FACES


@dataclass(frozen=True)
class MeshLook:
    """One look of an anny render: room, lighting and camera (``appearance``, from
    :class:`.scene.Appearance`), furniture, the body's per-vertex albedo, maybe a held object."""

    appearance: Appearance
    furniture: Furniture
    albedo: np.ndarray          # (V, 3) linear RGB per body vertex
    held: object                # HeldObject or None
    environment: object = None  # environment.PanoramaSetting: photographed surroundings, else the room

    @property
    def lighting(self):
        return self.appearance.lighting

    @property
    def effects(self):
        return self.appearance.effects

    @classmethod
    def sample(cls, rng, body, camera_positions, environments=None, panorama_share=PANORAMA_SHARE):
        """A random look for ``body`` (:class:`.anny_body.AnnyBody`) over a chunk whose camera
        visits ``camera_positions`` (N, 3) world. ``environments``
        (:class:`.environment.EnvironmentSet`): in a ``panorama_share`` of the looks the body
        stands in one of its panoramas instead of a room, and some clothes take photographic
        texture from them (:class:`PhotoTexture`). Without, the draws are those of before."""
        appearance = Appearance.sample(rng, camera_positions)
        if rng.uniform() < MOTION_BLUR:
            appearance = dataclasses.replace(appearance, effects=dataclasses.replace(
                appearance.effects, motion_blur_px=float(rng.uniform(2.0, 12.0)),
                motion_blur_angle=float(rng.uniform(0.0, np.pi))))
        furniture = Furniture.sample(rng, appearance.room, camera_positions)
        held = HeldObject.sample(rng) if rng.uniform() < HELD_OBJECT else None
        albedo = outfit_albedo(rng, body, environments)
        setting = None
        if environments is not None and rng.uniform() < panorama_share:
            setting = PanoramaSetting.sample(rng, environments)
        return cls(appearance, furniture, albedo, held, setting)

    def mesh(self, body, vertices, joints):
        """The triangles to draw: (vertices (N, 3), faces (F, 3) int32, face part ids (F,) uint8,
        per-vertex albedo (N, 3)) for the body posed as ``vertices`` with world ``joints``."""
        if self.held is None:
            return vertices, body.faces, body.face_part, self.albedo
        corners, faces = self.held.mesh(joints)
        count = len(vertices)
        return (np.concatenate([vertices, corners.astype(vertices.dtype)]),
                np.concatenate([body.faces, faces + count]).astype(np.int32),
                np.concatenate([body.face_part, np.full(len(faces), PART_BACKGROUND, np.uint8)]),
                np.concatenate([self.albedo, np.tile(self.held.colour, (len(corners), 1))]))


def outfit_albedo(rng, body, environments=None):
    """Per-vertex linear RGB albedo (V, 3) of one outfit on ``body``; with ``environments``, the
    shirt and the legwear are each a :class:`PhotoTexture` of them now and then."""
    names = body.bone_names[body.vertex_bone]
    along = body.along_bone
    rest = body.rest_vertices.astype(np.float64)
    spacing = np.full(len(rest), VERTEX_SPACING_M)

    skin_colour = _skin_colour(rng)
    skin = Texture.sample(rng, skin_colour, skin_colour * 0.9, ("plain", "noise"), (0.05, 0.2))
    shirt_colour = _random_colour(rng)
    shirt = Texture.sample(rng, shirt_colour, _variant(rng, shirt_colour), TEXTURE_KINDS, (0.03, 0.2))
    sleeve = Texture.sample(rng, _variant(rng, shirt_colour), shirt_colour, ("plain", "noise"), (0.05, 0.2)) \
        if rng.uniform() < TWO_TONE else shirt
    legwear_colour = _trousers_colour(rng)
    legwear = Texture.sample(rng, legwear_colour, _variant(rng, legwear_colour),
                             ("plain", "plain", "noise", "stripes", "checker"), (0.03, 0.15))
    shoe_colour = [np.full(3, rng.uniform(0.03, 0.2)), np.full(3, rng.uniform(0.7, 0.95)),
                   _random_colour(rng)][int(rng.integers(3))]
    shoes = Texture.sample(rng, shoe_colour, _variant(rng, shoe_colour), ("plain", "noise", "stripes"), (0.02, 0.08))
    hair_colour = [np.full(3, rng.uniform(0.02, 0.12)), _random_colour(rng, (0.4, 0.8), (0.15, 0.45), hue=15),
                   _random_colour(rng, (0.3, 0.6), (0.6, 0.9), hue=22), np.full(3, rng.uniform(0.5, 0.8))
                   ][int(rng.integers(4))]
    hair = Texture.sample(rng, hair_colour, hair_colour * 0.7, ("noise", "stripes"), (0.02, 0.06))

    sleeves, legwear_kind = _choose(rng, SLEEVES), _choose(rng, LEGWEAR)
    region = np.full(len(rest), "skin", dtype=object)
    torso = np.isin(names, ("Hips", "LHipJoint", "RHipJoint", "LowerBack", "Spine", "Spine1", "LeftShoulder",
                            "RightShoulder"))
    waist = body.rest_hip_height + rng.uniform(0.06, 0.14)
    region[torso] = "shirt"
    region[torso & (rest[:, 2] < waist)] = "legwear"
    upper_arm = np.isin(names, ("LeftArm", "RightArm"))
    forearm = np.isin(names, ("LeftForeArm", "RightForeArm"))
    if sleeves == "long":
        region[upper_arm | (forearm & (along < 0.95))] = "sleeve"
    elif sleeves == "short":
        region[upper_arm & (along < rng.uniform(0.3, 0.7))] = "sleeve"
    thigh = np.isin(names, ("LeftUpLeg", "RightUpLeg"))
    shin = np.isin(names, ("LeftLeg", "RightLeg"))
    if legwear_kind == "trousers":
        region[thigh | (shin & (along < 0.93))] = "legwear"
    elif legwear_kind == "shorts":
        region[thigh & (along < rng.uniform(0.3, 0.75))] = "legwear"
    else:  # a skirt: the thighs to above or below the knee, without a skirt's own geometry
        region[thigh & (along < rng.uniform(0.5, 1.0))] = "legwear"
    region[np.isin(names, ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase"))] = "shoes"
    if rng.uniform() < BALD:
        scalp = np.zeros(len(rest), bool)
    else:
        # The crown, and the back and sides of the head down to the ears; not the face.
        scalp = (names == "Head") & ((along > 0.85) | ((along > 0.35) & (body.behind_head > -0.02)))
    region[scalp] = "hair"
    if rng.uniform() < GLOVES:
        region[np.char.find(names.astype(str), "Hand") >= 0] = "shoes"

    if environments is not None:
        if rng.uniform() < PHOTO_CLOTHING:
            shirt = PhotoTexture.sample(rng, environments, shirt_colour)
            sleeve = shirt if rng.uniform() < 0.7 else sleeve
        if rng.uniform() < PHOTO_CLOTHING:
            legwear = PhotoTexture.sample(rng, environments, legwear_colour)
    textures = {"skin": skin, "shirt": shirt, "sleeve": sleeve, "legwear": legwear, "shoes": shoes, "hair": hair}
    albedo = np.empty((len(rest), 3))
    for name, texture in textures.items():
        rows = np.flatnonzero(region == name)
        if len(rows):
            albedo[rows] = texture.albedo(rest[rows], spacing[rows])
    return np.clip(albedo, 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class PhotoTexture:
    """Fabric with a photograph's texture: a crop of a panorama (:mod:`.environment`), tone-mapped,
    divided by its mean colour and raised to a ``contrast``, times a ``tint``; mapped onto the rest
    pose by a plane (a horizontal axis and the vertical), tiled by mirroring. Patterns of real
    surfaces (carpet, bark, brick, foliage, print) at random scale, in a clothing colour."""

    image: np.ndarray           # (S, S, 3) float32, mean 1 per channel
    axes: np.ndarray            # (2, 3): rest-pose metres -> crop pixels, per axis
    offset: np.ndarray          # (2,) crop pixels
    tint: np.ndarray            # (3,) linear RGB
    contrast: float

    CROP_PX = 96

    @classmethod
    def sample(cls, rng, environments, tint):
        radiance = environments.panorama(int(rng.integers(len(environments)))).radiance
        height, width = radiance.shape[:2]
        side = cls.CROP_PX
        y, x = int(rng.integers(0, height - side)), int(rng.integers(0, width - side))
        crop = radiance[y:y + side, x:x + side]
        crop = crop / (1.0 + crop)  # tone-mapped: a bright window does not make the fabric white
        per_metre = side / rng.uniform(0.15, 0.6)  # the crop covers 15-60 cm of cloth
        # Filtered to the vertices' spacing: finer detail would alias between them.
        crop = cv2.GaussianBlur(crop, (0, 0), 0.5 * VERTEX_SPACING_M * per_metre)
        crop = crop / np.maximum(crop.reshape(-1, 3).mean(0), 1e-4)
        heading = rng.uniform(0.0, 2.0 * np.pi)
        axes = per_metre * np.array([[np.cos(heading), np.sin(heading), 0.0], [0.0, 0.0, -1.0]])
        return cls(crop.astype(np.float32), axes, rng.uniform(0, side, 2), np.asarray(tint, np.float64),
                   float(rng.uniform(0.6, 1.5)))

    def albedo(self, points, footprint):
        """Linear RGB albedo (M, 3) at rest-pose ``points`` (M, 3); ``footprint`` is not needed:
        the crop is filtered to the vertices' spacing when drawn."""
        uv = (np.asarray(points, np.float64) @ self.axes.T + self.offset).astype(np.float32)[:, None, :]
        pattern = cv2.remap(self.image, uv, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)[:, 0, :]
        return np.clip(self.tint * np.maximum(pattern, 0.0) ** self.contrast, 0.0, 1.0)

"""The room around the wearer, appearance randomisation, shading and the camera's imperfections.

World frame: z up, metres, floor plane z = 0. The room is an axis-aligned box [low, high] in
world coordinates that contains every camera position of a sequence; its floor is z = 0, its
walls and ceiling are the background. Textures are solid (3D) procedural textures, evaluated at
world points for the room and at points in a frame attached to each body primitive for clothes,
so clothes move with the limbs.

Colours: albedos and radiance are linear RGB in [0, 1]; :func:`develop` applies exposure, white
balance, vignetting, the sRGB-like gamma, sensor noise and optional blur/JPEG, and returns uint8.
Everything random is drawn from a ``numpy.random.Generator``, so a seed fixes the picture.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ego_msgs_py.skeleton import JOINT_INDEX
from ego_msgs_py.transforms import axis_rotation

from .body import GROUP_NAMES

TEXTURE_KINDS = ("plain", "stripes", "checker", "tiles", "wood", "noise", "speckle")


def srgb_to_linear(colour):
    return np.asarray(colour, dtype=np.float64) ** 2.2


def _hash_cells(cells):
    """Deterministic pseudo-random values in [0, 1) for integer lattice cells (M, 3)."""
    c = cells.astype(np.int64)
    h = (c[:, 0] * 73856093) ^ (c[:, 1] * 19349663) ^ (c[:, 2] * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFFFF) / float(0x1000000)


@dataclass(frozen=True)
class Texture:
    """A solid texture: a blend of two colours driven by a pattern of ``kind`` with feature size
    ``period`` metres, plus a fine brightness variation of relative amplitude ``detail``."""

    kind: str
    colour_a: np.ndarray        # linear RGB
    colour_b: np.ndarray
    period: float
    axis: np.ndarray            # (3,) unit: stripe / grain direction
    waves: np.ndarray           # (K, 4): wave vectors (rad per period) and phases, for noise
    detail: float = 0.05

    @classmethod
    def sample(cls, rng, colour_a, colour_b, kinds, period_range):
        axis = rng.normal(size=3)
        waves = np.concatenate([rng.normal(size=(6, 3)) * 2.0 * np.pi * 0.6, rng.uniform(0, 2 * np.pi, (6, 1))], 1)
        return cls(str(rng.choice(kinds)), srgb_to_linear(colour_a), srgb_to_linear(colour_b),
                   float(rng.uniform(*period_range)), axis / np.linalg.norm(axis), waves,
                   float(rng.uniform(0.02, 0.12)))

    def _noise(self, u, scale=1.0):
        """Smooth noise of unit-ish amplitude: a sum of random plane waves (float32 is plenty)."""
        waves = self.waves.astype(np.float32)
        phase = u.astype(np.float32) @ (waves[:, :3].T * np.float32(scale)) + waves[:, 3]
        return np.sin(phase).sum(axis=1) / np.float32(np.sqrt(len(self.waves) / 2.0))

    def albedo(self, points, footprint):
        """Linear RGB albedo (M, 3) at points (M, 3) in the texture's frame, metres.

        ``footprint`` (M,): the width in metres of the surface patch one output pixel covers.
        Pattern features narrower than a pixel would alias (moire on distant floors), so each
        pattern's contrast fades to its mean as the footprint grows from half its feature size
        to the whole (frequency clamping, the procedural form of a camera's pixel integration).
        """
        u = points / self.period
        width = np.asarray(footprint, dtype=np.float64) / self.period

        def fade(feature):  # remaining contrast of features ``feature`` periods wide
            return np.clip(2.0 - 2.0 * width / feature, 0.0, 1.0)

        if self.kind == "plain":
            mix = np.zeros(len(u))
        elif self.kind == "stripes":
            mix = 0.5 + (np.clip(0.5 + 2.0 * np.sin(2.0 * np.pi * (u @ self.axis)), 0.0, 1.0) - 0.5) * fade(0.5)
        elif self.kind == "checker":
            mix = 0.5 + ((np.floor(u).astype(np.int64).sum(axis=1) % 2) - 0.5) * fade(1.0)
        elif self.kind == "tiles":  # tiles of slightly varied shade between grout lines of colour_b
            cells = np.floor(u)
            grout = (np.abs(u - cells - 0.5).max(axis=1) > 0.46).astype(np.float64)
            grout_share = 0.15 + (grout - 0.15) * fade(0.08)  # the grout covers 15 % of the area
            mix = (0.125 + (0.25 * _hash_cells(cells) - 0.125) * fade(1.0)) * (1.0 - grout_share) + grout_share
        elif self.kind == "wood":  # rings a third of a board wide; boards of one period differ in shade
            grain = u @ self.axis
            rings = 0.5 + 0.5 * np.sin(2.0 * np.pi * (3.0 * grain + 0.9 * self._noise(u, 0.5)))
            mix = (0.5 + (rings - 0.5) * fade(1.0 / 6.0)) * (0.8 + (0.4 * _hash_cells(np.floor(u)) - 0.2) * fade(1.0))
        elif self.kind == "noise":
            mix = 0.5 + 0.5 * np.tanh(self._noise(u)) * fade(0.5)
        else:  # speckle: random colour noise on a lattice of a sixth of the period
            mix = 0.5 + (_hash_cells(np.floor(u * 6.0)) - 0.5) * fade(1.0 / 6.0)
        colour = self.colour_a + (self.colour_b - self.colour_a) * mix[:, None]
        detail = fade(1.0 / 15.0)
        if detail.any():
            colour *= (1.0 + self.detail * self._noise(u, 7.3) * detail)[:, None]
        return colour


def _random_colour(rng, saturation=(0.0, 0.9), value=(0.1, 0.95), hue=None):
    """An sRGB colour from HSV ranges."""
    h = rng.uniform(0, 180) if hue is None else hue
    hsv = np.uint8([[[h, rng.uniform(*saturation) * 255, rng.uniform(*value) * 255]]])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0] / 255.0


def _skin_colour(rng):
    light, dark = np.array([0.96, 0.80, 0.69]), np.array([0.34, 0.21, 0.14])
    return np.clip(light + (dark - light) * rng.uniform() + rng.normal(0, 0.02, 3), 0, 1)


def _trousers_colour(rng):
    choice = rng.integers(4)
    if choice == 0:  # denim
        return _random_colour(rng, (0.4, 0.8), (0.15, 0.6), hue=rng.uniform(100, 120))
    if choice == 1:  # grey to black
        return np.full(3, rng.uniform(0.05, 0.6))
    if choice == 2:  # khaki / brown
        return _random_colour(rng, (0.2, 0.6), (0.25, 0.7), hue=rng.uniform(10, 25))
    return _random_colour(rng)


def _variant(rng, colour):
    """A second colour for a pattern: a darker/lighter shade or an unrelated colour."""
    if rng.uniform() < 0.5:
        return np.clip(colour * rng.uniform(0.4, 1.6), 0, 1)
    return _random_colour(rng)


def sample_clothing(rng):
    """One texture per clothing group (indexed by body.GROUP_ID): skin, shirt, sleeve (the shirt,
    or skin for short sleeves), trousers, lower leg (the trousers, or skin for shorts), shoes."""
    skin_colour = _skin_colour(rng)
    skin = Texture.sample(rng, skin_colour, skin_colour * 0.9, ("plain", "noise"), (0.05, 0.2))
    shirt_colour = _random_colour(rng)
    shirt = Texture.sample(rng, shirt_colour, _variant(rng, shirt_colour), TEXTURE_KINDS, (0.02, 0.15))
    trousers_colour = _trousers_colour(rng)
    trousers = Texture.sample(rng, trousers_colour, _variant(rng, trousers_colour),
                              ("plain", "plain", "noise", "stripes", "checker"), (0.02, 0.12))
    shoe_colour = rng.choice([np.full(3, rng.uniform(0.03, 0.2)), np.full(3, rng.uniform(0.7, 0.95)),
                              _random_colour(rng)])
    shoes = Texture.sample(rng, shoe_colour, _variant(rng, shoe_colour), ("plain", "noise", "stripes"), (0.01, 0.05))
    by_group = {"skin": skin, "shirt": shirt, "trousers": trousers, "shoes": shoes,
                "sleeve": shirt if rng.uniform() < 0.5 else skin,
                "lower_leg": trousers if rng.uniform() < 0.8 else skin}
    return tuple(by_group[name] for name in GROUP_NAMES)


@dataclass(frozen=True)
class Room:
    """An axis-aligned box [low, high] in world coordinates; low[2] = 0 is the floor."""

    low: np.ndarray
    high: np.ndarray

    @classmethod
    def around(cls, camera_positions, rng):
        """A room holding all ``camera_positions`` (N, 3) with random margins: a normal room
        (walls 0.8-4 m beyond the positions) or, one time in four, a hall (6-20 m)."""
        positions = np.asarray(camera_positions, dtype=np.float64).reshape(-1, 3)
        margin_range = (6.0, 20.0) if rng.uniform() < 0.25 else (0.8, 4.0)
        low_xy = positions[:, :2].min(axis=0) - rng.uniform(*margin_range, 2)
        high_xy = positions[:, :2].max(axis=0) + rng.uniform(*margin_range, 2)
        ceiling = max(positions[:, 2].max() + rng.uniform(0.5, 1.8), 2.4)
        return cls(np.array([low_xy[0], low_xy[1], 0.0]), np.array([high_xy[0], high_xy[1], ceiling]))

    def contains(self, point):
        return bool(np.all(point > self.low) and np.all(point < self.high))


@dataclass(frozen=True)
class Decoration:
    """Rectangles on the room's faces (pictures, doors, windows, rugs): per rectangle the face
    (raycast.ray_room numbering), its centre and half sizes in that face's two world coordinates
    (for walls: the horizontal one and z; for the floor: x and y), and a linear RGB colour."""

    faces: np.ndarray           # (K,)
    centres: np.ndarray         # (K, 2)
    half_sizes: np.ndarray      # (K, 2)
    colours: np.ndarray         # (K, 3)

    @classmethod
    def sample(cls, rng, room):
        count = int(rng.integers(3, 12))
        faces = rng.integers(0, 5, count)  # the four walls and the floor
        centres, half_sizes = np.zeros((count, 2)), np.zeros((count, 2))
        for k, face in enumerate(faces):
            axes = _face_axes(face)
            lo, hi = room.low[list(axes)], room.high[list(axes)]
            centres[k] = rng.uniform(lo, hi)
            half_sizes[k] = rng.uniform(0.15, 1.0, 2) if face != 4 else rng.uniform(0.4, 1.5, 2)
        colours = np.array([srgb_to_linear(_random_colour(rng)) for _ in range(count)]).reshape(count, 3)
        return cls(faces, centres, half_sizes, colours)

    def paint(self, albedo, face, points):
        """Overwrite ``albedo`` (M, 3) where world ``points`` (M, 3) on room face ``face`` fall in a rectangle."""
        axes = list(_face_axes(face))
        for centre, half, colour in zip(self.centres[self.faces == face], self.half_sizes[self.faces == face],
                                        self.colours[self.faces == face]):
            albedo[(np.abs(points[:, axes] - centre) <= half).all(axis=1)] = colour
        return albedo


def _face_axes(face):
    """The two world axes spanning a room face: walls x = const -> (y, z), y = const -> (x, z)."""
    return {0: (1, 2), 1: (1, 2), 2: (0, 2), 3: (0, 2), 4: (0, 1), 5: (0, 1)}[int(face)]


@dataclass(frozen=True)
class Lighting:
    """A directional light (unit ``direction`` toward it, world frame) of colour ``colour`` plus
    a hemispherical ambient term of relative strength ``ambient``; ``shadows`` casts the body's
    shadow on the room."""

    direction: np.ndarray
    colour: np.ndarray
    ambient: float
    shadows: bool

    @classmethod
    def sample(cls, rng):
        elevation = np.radians(rng.uniform(30, 85))
        azimuth = rng.uniform(0, 2 * np.pi)
        direction = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                              np.sin(elevation)])
        colour = np.clip(1.0 + rng.normal(0, 0.06, 3), 0.8, 1.2)
        return cls(direction, colour, float(rng.uniform(0.3, 0.7)), bool(rng.uniform() < 0.7))

    def shade(self, albedo, normals, light_direction, up, lit):
        """Linear radiance (M, 3): Lambert with the light (times ``lit``, 0 in shadow) plus ambient
        brighter on surfaces facing up. ``light_direction`` and ``up`` in the normals' frame."""
        diffuse = np.clip(normals @ light_direction, 0.0, None) * lit
        ambient = self.ambient * (0.75 + 0.25 * (normals @ up))
        return albedo * (ambient + (1.0 - self.ambient) * diffuse)[:, None] * self.colour


@dataclass(frozen=True)
class CameraEffects:
    """What the camera does to the light: exposure gain, per-channel white balance, gamma,
    vignetting (brightness 1 - vignetting * (r / R)^2.5 at radius r of circle radius R), Gaussian
    sensor noise (sigma in [0, 1] units), blur (sigma in fisheye pixels; scaled to the output
    resolution) and JPEG compression (quality, 0 for none)."""

    exposure: float
    white_balance: np.ndarray
    gamma: float
    vignetting: float
    noise_sigma: float
    blur_sigma_px: float
    jpeg_quality: int
    motion_blur_px: float = 0.0      # length of a straight smear (fisheye pixels), 0 for none
    motion_blur_angle: float = 0.0   # its direction in the image, radians

    @classmethod
    def sample(cls, rng):
        return cls(float(np.exp(rng.uniform(np.log(0.7), np.log(1.5)))),
                   np.clip(1.0 + rng.normal(0, 0.06, 3), 0.85, 1.15),
                   float(rng.uniform(2.0, 2.4)),
                   float(rng.uniform(0.0, 0.6)) if rng.uniform() < 0.7 else 0.0,
                   float(rng.uniform(0.003, 0.03)),
                   float(rng.uniform(0.5, 4.0)) if rng.uniform() < 0.5 else 0.0,
                   int(rng.integers(35, 96)) if rng.uniform() < 0.5 else 0)


@dataclass(frozen=True)
class Appearance:
    """Everything about a rendered sequence's look except the pose: clothing textures (by
    clothing group), the room and its textures, lighting and the camera's imperfections."""

    clothing: tuple
    floor: Texture
    walls: Texture
    ceiling: Texture
    room: Room
    decoration: Decoration
    lighting: Lighting
    effects: CameraEffects

    @classmethod
    def sample(cls, rng, camera_positions):
        """A random look for a sequence whose camera visits ``camera_positions`` (N, 3) world."""
        room = Room.around(camera_positions, rng)
        floor_colour = rng.choice([_random_colour(rng, (0.2, 0.7), (0.2, 0.7), hue=rng.uniform(8, 25)),
                                   np.full(3, rng.uniform(0.25, 0.8)), _random_colour(rng)])
        floor = Texture.sample(rng, floor_colour, _variant(rng, floor_colour), TEXTURE_KINDS, (0.1, 0.8))
        wall_colour = _random_colour(rng, (0.0, 0.35), (0.5, 0.95))
        walls = Texture.sample(rng, wall_colour, _variant(rng, wall_colour),
                               ("plain", "plain", "noise", "stripes", "tiles", "speckle"), (0.1, 1.0))
        ceiling_colour = np.full(3, rng.uniform(0.75, 0.95))
        ceiling = Texture.sample(rng, ceiling_colour, ceiling_colour * 0.9, ("plain", "tiles"), (0.4, 1.2))
        return cls(sample_clothing(rng), floor, walls, ceiling, room, Decoration.sample(rng, room),
                   Lighting.sample(rng), CameraEffects.sample(rng))

    def room_albedo(self, faces, points, footprint):
        """Linear RGB albedo (M, 3) of room faces (M,) at world points (M, 3); ``footprint`` (M,)
        as for :meth:`Texture.albedo`."""
        albedo = np.empty((len(points), 3))
        for face in np.unique(faces):
            rows = np.flatnonzero(faces == face)
            at, width = points[rows], footprint[rows]
            if face == 4:
                colour = self.floor.albedo(at, width)
            elif face == 5:
                colour = self.ceiling.albedo(at, width)
            else:  # walls darken toward the floor a little, with a skirting board at the bottom
                colour = self.walls.albedo(at, width) * (0.8 + 0.2 * at[:, 2] / self.room.high[2])[:, None]
                colour[at[:, 2] < 0.08] = self.walls.colour_b * 0.6
            albedo[rows] = self.decoration.paint(colour, face, at)
        return albedo


_ROOM_NORMALS = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])


def room_normals(faces):
    """Inward unit normals (M, 3), world frame, of room faces (raycast.ray_room numbering)."""
    return _ROOM_NORMALS[faces]


def develop(radiance, inside, radius_fraction, effects, rng, pixel_scale):
    """uint8 RGB image (H, W, 3) from linear radiance (H, W, 3); black where not ``inside`` the
    image circle. ``radius_fraction`` (H, W): radius from the circle's centre over its radius;
    ``pixel_scale``: fisheye pixels per output pixel (blur is specified in fisheye pixels)."""
    gain = (effects.exposure * (1.0 - effects.vignetting * np.clip(radius_fraction, 0, 1) ** 2.5)).astype(np.float32)
    colour = radiance.astype(np.float32) * gain[..., None] * effects.white_balance.astype(np.float32)
    colour = np.clip(colour, 0.0, 1.0) ** np.float32(1.0 / effects.gamma)
    colour += effects.noise_sigma * rng.standard_normal(colour.shape, dtype=np.float32)
    image = (np.clip(colour, 0.0, 1.0) * np.float32(255.0) + np.float32(0.5)).astype(np.uint8)
    sigma = effects.blur_sigma_px / pixel_scale
    if sigma > 0.2:
        image = cv2.GaussianBlur(image, (0, 0), sigma)
    smear = effects.motion_blur_px / pixel_scale
    if smear >= 1.5:
        image = cv2.filter2D(image, -1, _line_kernel(smear, effects.motion_blur_angle))
    if effects.jpeg_quality:
        ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, effects.jpeg_quality])
        image = cv2.imdecode(encoded, cv2.IMREAD_UNCHANGED)
    image[~inside] = 0
    return image


def _line_kernel(length, angle):
    """A normalised kernel that smears along a line ``length`` pixels long at ``angle``."""
    side = int(np.ceil(length)) | 1
    kernel = np.zeros((side, side), np.float32)
    centre, half = side // 2, (length - 1.0) / 2.0
    dx, dy = np.cos(angle) * half, np.sin(angle) * half
    cv2.line(kernel, (round(centre - dx), round(centre - dy)), (round(centre + dx), round(centre + dy)), 1.0, 1,
             cv2.LINE_AA)
    return kernel / kernel.sum()


def standing_world_from_camera(local_joints, position_xy=(0.0, 0.0), heading=0.0, clearance=0.03):
    """A camera-to-world pose (4, 4) that stands ``local_joints`` (15, 3, camera frame) upright
    on the floor z = 0: world up along the Neck - mid-ankle direction, the lowest joint
    ``clearance`` metres above the floor, the body facing world ``heading`` (radians from +x) at
    ``position_xy``. For tests and pictures; sequences bring their own camera poses."""
    j = np.asarray(local_joints, dtype=np.float64)
    ankles = 0.5 * (j[JOINT_INDEX["R_ankle"]] + j[JOINT_INDEX["L_ankle"]])
    up = j[JOINT_INDEX["Neck"]] - ankles
    up /= np.linalg.norm(up)
    front = np.cross(j[JOINT_INDEX["L_hip"]] - j[JOINT_INDEX["R_hip"]] + j[JOINT_INDEX["L_shoulder"]]
                     - j[JOINT_INDEX["R_shoulder"]], up)
    front -= (front @ up) * up
    front /= np.linalg.norm(front)
    left = np.cross(up, front)
    body_from_camera = np.stack([front, left, up], axis=0)  # rows: body axes in camera coordinates
    yaw = axis_rotation("z", heading)
    result = np.eye(4)
    result[:3, :3] = yaw @ body_from_camera
    height = -(j @ up).min() + clearance
    result[:3, 3] = [position_xy[0], position_xy[1], height]
    return result

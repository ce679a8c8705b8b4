"""Render the wearer's body as the head-mounted, downward-looking fisheye camera sees it.

Every output pixel's colour comes from one ray through that pixel's fisheye position, from
``camera.rays``: for the full image every sensor pixel (integer = pixel centre), for an
``S``-pixel network crop the centres ``crop.grid_centres(S)`` (the Mo2Cap2 crop: central
1024x1024 columns, so a 256 crop pixel is a 4x4 fisheye block). The crop is ray-cast directly at
its pixel centres, not rendered at full size and resized. Pixels outside the image circle are black.

Inputs per frame (camera frame: x right, y down, z forward along the optical axis; metres):
``local_joints`` (15, 3) in Mo2Cap2 order, ``camera_from_head`` (4, 4) (see :mod:`.body`),
``world_from_camera`` (4, 4) camera-to-world with world z up and the floor at z = 0, and a seed
or ``numpy.random.Generator`` that draws the body shape, the appearance and the sensor noise
(unless given), so one seed always gives the same image.

Labels (:class:`RenderedFrame`): ``joints_2d`` = ``camera.project(local_joints)`` exactly;
``distances`` the Euclidean camera-joint distances; ``heatmaps`` the 64x64 Mo2Cap2 heatmaps;
``visible`` by this rule: a joint is visible when it projects inside the image circle and the
first surface on the ray through its pixel is either

- no nearer than ``distance - own_depth - VISIBILITY_TOLERANCE``, where ``own_depth`` is the depth
  of the joint inside its own flesh along that ray: the radius of the limbs that end at the joint
  (their end spheres are centred on it) or, for a joint embedded in the torso (Neck, shoulders,
  hips), the ray's path inside that torso ellipsoid, whichever is larger; or
- the surface of one of the joint's own parts (a limb that ends at it, the torso piece it sits
  in) at most ``OWN_PART_MARGIN`` in front of it: an elbow seen at a grazing angle over its upper
  arm shows on that arm's surface, as annotators would mark it.

So a joint is hidden when any other part is in front of it, or its own limb seen lengthwise.
"""

import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.camera_model import CameraModel
from ego_msgs_py.fisheye import load_camera
from ego_msgs_py.skeleton import DRAW_EDGES, JOINT_NAMES, NUM_JOINTS

from .body import (FIRST_BODY_PART, MEAN_LOCAL_POSE, MEAN_POSE_CAMERA, PART_BACKGROUND, PART_FLOOR, BodyShape,
                   RoundCone, build_body, joint_flesh)
from .raycast import first_hits, ray_ellipsoid, ray_room, surface_frame, surface_normals
from .scene import Appearance, develop, room_normals, standing_world_from_camera

# 1.5 heatmap cells (24 fisheye px, 6 px of the 256 input): wide enough that the heatmap sampled
# bilinearly at a projected joint (the reprojection term) is smooth with a basin of a few cells,
# as with the usual sigma of 1.5-2 cells at a 4x output stride; narrow enough to keep a joint's
# peak within its limb's apparent width for all but the nearest joints.
HEATMAP_SIGMA_CELLS = 1.5
VISIBILITY_TOLERANCE = 0.01  # metres: a tapered limb's hull bulges a little beyond its end sphere
OWN_PART_MARGIN = 0.10       # metres: an own limb's surface this close in front still shows the joint
SHADOW_OFFSET = 1e-3         # metres: shadow rays start this far off the surface


@dataclass
class RenderedFrame:
    """One rendered frame and its labels. ``size`` is "full" (1280x1024 sensor pixels) or the
    side of the square network crop (256: the Mo2Cap2 input)."""

    image: np.ndarray           # (H, W, 3) uint8 RGB
    part_ids: np.ndarray        # (H, W) uint8: body.PART_NAMES of the nearest hit, 0 outside the circle
    hit_distance: np.ndarray    # (H, W) float32 metres along each pixel's ray to the nearest hit, inf outside
    joints_2d: np.ndarray       # (15, 2) fisheye pixels, camera.project(local_joints)
    visible: np.ndarray         # (15,) bool, module docstring's rule
    heatmaps: np.ndarray        # (15, 64, 64) float32, zeros for joints outside the image circle
    distances: np.ndarray       # (15,) metres, camera to joint
    size: object
    local_joints: np.ndarray = None  # (15, 3) the drawn body's joints, camera frame (mesh renderer)

    @property
    def body_mask(self):
        return self.part_ids >= FIRST_BODY_PART

    def image_pixels(self, uv, crop=MO2CAP2_CROP):
        """Fisheye pixels (..., 2) -> continuous pixel coordinates in this frame's ``image``."""
        return np.asarray(uv, dtype=np.float64) if self.size == "full" else crop.fisheye_to_grid(uv, self.size)


@dataclass
class _PixelGrid:
    shape: tuple                # (H, W)
    inside: np.ndarray          # (H, W) bool: inside the image circle
    rays: np.ndarray            # (M, 3) unit rays of the inside pixels, row-major
    spread: np.ndarray          # (M,) radians between a pixel's ray and its neighbour's
    radius_fraction: np.ndarray  # (H, W) radius from the circle's centre / circle radius
    pixel_scale: float          # fisheye pixels per output pixel
    ray_row: np.ndarray         # (H, W) each inside pixel's row in ``rays``, -1 outside


@dataclass
class _Frame:
    body: object
    appearance: Appearance
    world_from_camera: np.ndarray


def pixel_grid_of(camera, crop, size):
    """The output grid of ``size`` ("full" or a crop side): which pixels are inside the image
    circle, their rays and the angle each spans."""
    if size == "full":
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        uv, scale = np.stack([u, v], axis=-1), 1.0
    else:
        uv, scale = crop.grid_centres(size), crop.crop_size / size
    inside = camera.inside_circle(uv)
    radius = np.hypot(uv[..., 0] - camera.cx, uv[..., 1] - camera.cy)
    rays = camera.rays(uv[inside])
    # The angle one output pixel spans, from the rays one pixel step away (radially and
    # tangentially the fisheye differs by < 15 %; the mean is close enough for texture filtering).
    steps = [camera.rays(uv[inside] + offset) for offset in ((scale, 0.0), (0.0, scale))]
    spread = np.mean([np.arccos(np.clip(np.sum(rays * s, axis=1), -1.0, 1.0)) for s in steps], axis=0)
    ray_row = np.where(inside, np.cumsum(inside.ravel()).reshape(inside.shape) - 1, -1)
    return _PixelGrid(inside.shape, inside, rays, spread, radius / camera.image_circle_radius, scale, ray_row)


def _check_joints(local_joints):
    joints = np.asarray(local_joints, dtype=np.float64)
    if joints.shape != (NUM_JOINTS, 3):
        raise ValueError(f"local_joints must have shape ({NUM_JOINTS}, 3), got {joints.shape}")
    bad = ~np.isfinite(joints).all(axis=1)
    if bad.any():
        raise ValueError(f"local_joints must be finite; {JOINT_NAMES[int(np.argmax(bad))]} is not")
    return joints


def _check_pose(name, matrix):
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError(f"{name} must be finite")
    if not np.allclose(m[3], [0, 0, 0, 1]) or not np.allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-4) \
            or np.linalg.det(m[:3, :3]) < 0:
        raise ValueError(f"{name} must be a rigid transform (rotation, translation, last row 0 0 0 1)")
    return m


def _generator(rng):
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


class FisheyeRenderer:
    """Renders frames for one calibrated fisheye camera; caches the rays of each output grid.

    The camera must have the crop geometry's image size (1280x1024 for the Mo2Cap2 crop), since
    the heatmaps and the network crop are defined on it.
    """

    def __init__(self, camera, crop=MO2CAP2_CROP, heatmap_sigma_cells=HEATMAP_SIGMA_CELLS):
        if (camera.width, camera.height) != (crop.image_width, crop.image_height):
            raise ValueError(
                f"calibration {camera.name or '<unnamed>'} is {camera.width}x{camera.height} px; the crop "
                f"and heatmaps need a {crop.image_width}x{crop.image_height} image")
        self.camera = camera
        self.crop = crop
        self.heatmap_sigma_cells = heatmap_sigma_cells
        self._grids = {}

    @classmethod
    def from_file(cls, path, **kwargs):
        return cls(load_camera(path), **kwargs)

    # ----------------------------------------------------------------------------- geometry

    def pixel_grid(self, size):
        """The output grid for ``size`` ("full" or a crop side dividing the crop): which pixels
        are inside the image circle and their rays."""
        key = self._size_key(size)
        if key not in self._grids:
            self._grids[key] = pixel_grid_of(self.camera, self.crop, key)
        return self._grids[key]

    def _size_key(self, size):
        if size == "full":
            return "full"
        if isinstance(size, (int, np.integer)) and not isinstance(size, bool) and size > 0 \
                and self.crop.crop_size % int(size) == 0:
            return int(size)
        raise ValueError(f"size must be 'full' or a crop side dividing {self.crop.crop_size} (e.g. 256), got {size!r}")

    def _prepare(self, local_joints, camera_from_head, world_from_camera, rng, appearance, shape):
        joints = _check_joints(local_joints)
        head = _check_pose("camera_from_head", camera_from_head)
        world = _check_pose("world_from_camera", world_from_camera)
        shape = BodyShape.sample(rng) if shape is None else shape
        appearance = Appearance.sample(rng, world[:3, 3][None]) if appearance is None else appearance
        if not appearance.room.contains(world[:3, 3]):
            raise ValueError(f"world_from_camera puts the camera at {np.round(world[:3, 3], 3).tolist()} m, "
                             f"outside the room {appearance.room.low.round(2).tolist()}-"
                             f"{appearance.room.high.round(2).tolist()} (floor at z = 0)")
        return joints, _Frame(build_body(joints, head, shape), appearance, world)

    def _trace(self, frame, rays):
        """Nearest hits of camera rays (M, 3): part ids, distances, body primitive (-1: room) and room face."""
        rotation, origin = frame.world_from_camera[:3, :3], frame.world_from_camera[:3, 3]
        room = frame.appearance.room
        room_distance, face = ray_room(origin, rays @ rotation.T, room.low, room.high)
        primitives = frame.body.primitives
        hits = first_hits(np.zeros(3), rays, primitives, limit=room_distance)
        parts = np.array([p.part for p in primitives] + [0])  # index -1 picks the dummy
        room_part = np.where(face == 4, PART_FLOOR, PART_BACKGROUND)
        part = np.where(hits.primitive >= 0, parts[hits.primitive], room_part)
        return part, hits.distance, hits.primitive, face

    def nearest_surface(self, local_joints, camera_from_head, world_from_camera, uv, rng=0, appearance=None,
                        shape=None):
        """Part ids and distances (metres) of the nearest surface on the rays through fisheye
        pixels ``uv`` (N, 2), for the same scene :meth:`render` draws with these arguments."""
        rng = _generator(rng)
        _, frame = self._prepare(local_joints, camera_from_head, world_from_camera, rng, appearance, shape)
        part, distance, _, _ = self._trace(frame, self.camera.rays(np.asarray(uv, dtype=np.float64).reshape(-1, 2)))
        return part, distance

    def joint_visibility(self, local_joints, camera_from_head, world_from_camera, rng=0, appearance=None,
                         shape=None):
        """(visible (15,), in_circle (15,)) bools of the scene :meth:`render` draws with these
        arguments (``visible`` equals its ``render(...).visible``), tracing only the joints' rays:
        labels without an image."""
        joints, frame = self._prepare(local_joints, camera_from_head, world_from_camera, _generator(rng),
                                      appearance, shape)
        _, visible, in_circle = self._joint_labels(frame, joints)
        return visible, in_circle

    # ----------------------------------------------------------------------------- rendering

    def render(self, local_joints, camera_from_head, world_from_camera, rng=0, size=256, appearance=None,
               shape=None):
        """One frame. ``rng``: seed or Generator; ``size``: 256 (network crop) or "full";
        ``appearance`` (scene.Appearance) and ``shape`` (body.BodyShape), if not given, are drawn
        from ``rng`` (pass them to keep a sequence's look fixed across its frames)."""
        rng = _generator(rng)
        grid = self.pixel_grid(size)
        joints, frame = self._prepare(local_joints, camera_from_head, world_from_camera, rng, appearance, shape)
        part, distance, primitive, face = self._trace(frame, grid.rays)
        radiance = self._shade(frame, grid.rays, grid.spread, distance, primitive, face)

        height, width = grid.shape
        image_radiance = np.zeros((height, width, 3))
        image_radiance[grid.inside] = radiance
        part_ids = np.zeros((height, width), np.uint8)
        part_ids[grid.inside] = part
        hit_distance = np.full((height, width), np.inf, np.float32)
        hit_distance[grid.inside] = distance
        image = develop(image_radiance, grid.inside, grid.radius_fraction, frame.appearance.effects, rng,
                        grid.pixel_scale)

        joints_2d, visible, in_circle = self._joint_labels(frame, joints)
        heatmaps = self.crop.gaussian_heatmaps(joints_2d, self.heatmap_sigma_cells, valid=in_circle)
        return RenderedFrame(image, part_ids, hit_distance, joints_2d, visible, heatmaps,
                             np.linalg.norm(joints, axis=1), self._size_key(size))

    def _shade(self, frame, rays, spread, distance, primitive, face):
        """Linear radiance (M, 3) of the nearest hits of camera ``rays`` (M, 3)."""
        appearance, lighting = frame.appearance, frame.appearance.lighting
        rotation, origin = frame.world_from_camera[:3, :3], frame.world_from_camera[:3, 3]
        points = rays * distance[:, None]                      # camera frame
        normals = np.empty_like(points)
        albedo = np.empty_like(points)
        # Metres of surface one pixel covers: distance times the pixel's angle, stretched by
        # 1 / cos(incidence) on slanted surfaces (capped at grazing angles); textures filter by it.
        footprint = distance * spread
        on_room = np.flatnonzero(primitive < 0)
        order = np.argsort(primitive, kind="stable")  # pixels grouped by the primitive they hit
        starts = np.searchsorted(primitive[order], np.arange(len(frame.body.primitives) + 1))
        for index, prim in enumerate(frame.body.primitives):
            rows = order[starts[index]:starts[index + 1]]
            if len(rows) == 0:
                continue
            normals[rows] = surface_normals(prim, points[rows])
            slant = np.maximum(np.abs(np.sum(normals[rows] * rays[rows], axis=1)), 0.2)
            frame_origin, frame_rotation = surface_frame(prim)
            albedo[rows] = appearance.clothing[prim.group].albedo(
                (points[rows] - frame_origin) @ frame_rotation, footprint[rows] / slant)
        room_faces = face[on_room]
        normals[on_room] = room_normals(room_faces) @ rotation  # world -> camera
        slant = np.maximum(np.abs(np.sum(normals[on_room] * rays[on_room], axis=1)), 0.2)
        albedo[on_room] = appearance.room_albedo(room_faces, points[on_room] @ rotation.T + origin,
                                                 footprint[on_room] / slant)

        light = rotation.T @ lighting.direction
        lit = np.ones(len(points))
        if lighting.shadows:
            facing = np.flatnonzero(normals @ light > 0.0)
            blocked = first_hits(points[facing] + normals[facing] * SHADOW_OFFSET, light, frame.body.primitives)
            lit[facing[blocked.primitive >= 0]] = 0.0
        return lighting.shade(albedo, normals, light, rotation.T @ np.array([0.0, 0.0, 1.0]), lit)

    def _joint_labels(self, frame, joints):
        joints_2d, projects = self.camera.project(joints, return_mask=True)
        in_circle = projects & self.camera.inside_circle(joints_2d)
        rays = self.camera.rays(joints_2d)
        _, first_surface, first_primitive, _ = self._trace(frame, rays)
        distances = np.linalg.norm(joints, axis=1)
        own_depth = np.zeros(NUM_JOINTS)
        on_own_part = np.zeros(NUM_JOINTS, dtype=bool)
        primitives = frame.body.primitives
        for j in range(NUM_JOINTS):
            if first_primitive[j] >= 0:
                hit = primitives[first_primitive[j]]
                owns = j in (hit.joint_a, hit.joint_b) if isinstance(hit, RoundCone) else j in hit.joints
                on_own_part[j] = owns and first_surface[j] >= distances[j] - OWN_PART_MARGIN
            spheres, ellipsoids = joint_flesh(frame.body, j)
            depths = [radius for _, radius in spheres]
            for e in ellipsoids:
                if e.contains(joints[j]):
                    depths.append(distances[j] - ray_ellipsoid(np.zeros(3), rays[j:j + 1], e.centre, e.rotation,
                                                               e.semi_axes)[0])
            own_depth[j] = max([0.0] + [d for d in depths if np.isfinite(d)])
        visible = in_circle & ((first_surface >= distances - own_depth - VISIBILITY_TOLERANCE) | on_own_part)
        return joints_2d, visible, in_circle


# --------------------------------------------------------------------------------- utilities


def benchmark_renderer(camera, sizes=(256, "full"), repeats=7, seed=0):
    """Median frames per second of :meth:`FisheyeRenderer.render` on the mean pose, per size.

    ``camera``: a camera model or a calibration path. The grids' rays are computed before the
    timed runs (a one-off per renderer). Each repeat draws a new appearance (seed + repeat).
    Returns {"calibration", "repeats", "sizes": {str(size): {"rays", "median_ms", "frames_per_second"}}}
    (rays: the pixels inside the image circle, one ray each).
    """
    camera = camera if isinstance(camera, CameraModel) else load_camera(camera)
    renderer = FisheyeRenderer(camera)
    head = MEAN_POSE_CAMERA.camera_from_head()
    world = standing_world_from_camera(MEAN_LOCAL_POSE)
    result = {"calibration": camera.name, "repeats": repeats, "sizes": {}}
    for size in sizes:
        renderer.pixel_grid(size)
        renderer.render(MEAN_LOCAL_POSE, head, world, seed, size)  # warm-up
        times = []
        for repeat in range(repeats):
            start = time.perf_counter()
            renderer.render(MEAN_LOCAL_POSE, head, world, seed + repeat, size)
            times.append(time.perf_counter() - start)
        median = float(np.median(times))
        result["sizes"][str(size)] = {"rays": len(renderer.pixel_grid(size).rays), "median_ms": round(1000.0 * median, 2),
                                      "frames_per_second": round(1.0 / median, 2)}
    return result


def draw_joints(image, joint_pixels, visible, radius=None):
    """A copy of RGB ``image`` with the skeleton's edges and its joints at ``joint_pixels``
    (15, 2, image pixel coordinates): visible joints green, hidden ones red."""
    canvas = np.ascontiguousarray(image.copy())
    radius = radius or max(2, round(canvas.shape[0] / 128))
    shift = 4  # sub-pixel drawing: coordinates in 1/16 px
    points = np.round(np.asarray(joint_pixels) * (1 << shift)).astype(np.int64)
    for child, parent in DRAW_EDGES:
        cv2.line(canvas, tuple(points[child]), tuple(points[parent]), (255, 255, 255), max(1, radius // 3),
                 cv2.LINE_AA, shift)
    for j in range(NUM_JOINTS):
        colour = (40, 220, 40) if visible[j] else (230, 30, 30)
        cv2.circle(canvas, tuple(points[j]), radius << shift, colour, -1, cv2.LINE_AA, shift)
    return canvas


def contact_sheet(frames, path=None, columns=None, tile_height=512, joints=True, labels=None):
    """A grid of frames' images (each scaled to ``tile_height``), optionally with their 2D joints
    drawn (green visible, red hidden) and a caption per tile; written to ``path`` (PNG) if given.
    Returns the RGB sheet."""
    tiles = []
    for k, frame in enumerate(frames):
        scale = tile_height / frame.image.shape[0]
        tile = cv2.resize(frame.image, None, fx=scale, fy=scale,
                          interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_NEAREST)
        if joints:
            # Image pixel (integer = centre) -> tile pixel: centres map as (x + 0.5) * scale - 0.5.
            pixels = (frame.image_pixels(frame.joints_2d) + 0.5) * scale - 0.5
            tile = draw_joints(tile, pixels, frame.visible)
        caption = labels[k] if labels else ("full" if frame.size == "full" else f"{frame.size}x{frame.size}")
        cv2.putText(tile, caption, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2, cv2.LINE_AA)
        tiles.append(tile)
    columns = columns or len(tiles)
    rows = math.ceil(len(tiles) / columns)
    widths = [max(t.shape[1] for t in tiles[c::columns]) for c in range(columns)]
    sheet = np.zeros((rows * tile_height, sum(widths), 3), np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        x = sum(widths[:c])
        sheet[r * tile_height:(r + 1) * tile_height, x:x + tile.shape[1]] = tile
    if path is not None:
        cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return sheet


def heatmap_sheet(frame, path=None, crop=MO2CAP2_CROP, panel=160):
    """The frame's network-crop image with all heatmaps overlaid (max over joints, 512 px) beside
    one panel per joint; written to ``path`` (PNG) if given. Returns the RGB sheet."""
    base = frame.image
    if frame.size == "full":
        base = cv2.resize(crop.crop_image(base), (crop.input_size, crop.input_size), interpolation=cv2.INTER_AREA)

    def overlay(heatmap, side):
        picture = cv2.resize(base, (side, side), interpolation=cv2.INTER_NEAREST).astype(np.float64)
        heat = cv2.resize(heatmap, (side, side), interpolation=cv2.INTER_LINEAR)
        colour = cv2.applyColorMap((np.clip(heat, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1]
        alpha = (0.65 * np.clip(heat * 2.0, 0, 1))[..., None]
        return (picture * (1 - alpha) + colour * alpha).astype(np.uint8)

    big = overlay(frame.heatmaps.max(axis=0), 512)
    columns = 5
    grid = np.zeros((math.ceil(NUM_JOINTS / columns) * panel, columns * panel, 3), np.uint8)
    for j in range(NUM_JOINTS):
        r, c = divmod(j, columns)
        tile = overlay(frame.heatmaps[j], panel)
        colour = (40, 220, 40) if frame.visible[j] else (230, 30, 30)
        cv2.putText(tile, JOINT_NAMES[j], (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
        grid[r * panel:(r + 1) * panel, c * panel:(c + 1) * panel] = tile
    sheet = np.zeros((max(512, grid.shape[0]), 512 + grid.shape[1], 3), np.uint8)
    sheet[:512, :512] = big
    sheet[:grid.shape[0], 512:] = grid
    if path is not None:
        cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return sheet


def mean_pose_pictures(camera, directory, seed=0):
    """Write docs/render_mean_pose.png (the mean pose, full size and as the 256 crop, joints drawn)
    and docs/render_heatmaps.png (the crop with its heatmaps) into ``directory``."""
    renderer = camera if isinstance(camera, FisheyeRenderer) else FisheyeRenderer(
        camera if isinstance(camera, CameraModel) else load_camera(camera))
    head = MEAN_POSE_CAMERA.camera_from_head()
    world = standing_world_from_camera(MEAN_LOCAL_POSE)
    full = renderer.render(MEAN_LOCAL_POSE, head, world, seed, "full")
    crop = renderer.render(MEAN_LOCAL_POSE, head, world, seed, 256)
    directory = Path(directory)
    contact_sheet([full, crop], directory / "render_mean_pose.png",
                  labels=["full 1280x1024", "network crop 256x256"])
    heatmap_sheet(crop, directory / "render_heatmaps.png")
    return full, crop

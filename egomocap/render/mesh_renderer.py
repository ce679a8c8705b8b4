"""Render the wearer's anny mesh as the head-mounted fisheye camera sees it (estimator v2's data).

Per frame: the posed mesh (:mod:`.anny_body`) goes into the camera frame; every vertex is
projected through the lens (OCamCalib ``world2cam``); triangles facing the camera and inside the
lens's field are z-buffered flat between their projected corners (:mod:`.raster`). The
surroundings are either a procedural room, its furniture and floor ray-cast per pixel (planes and
boxes are exact and cheap), or a photographed panorama (:mod:`.environment`: looked up along each
ray, its ground the floor z = 0); the mesh is drawn over them where it is nearer (the
surroundings on a grid half as fine as a crop, upsampled: they are the out-of-focus, textured part
of the picture, and their texturing the costliest step). In a room the light is a directional
light plus a hemispherical ambient term; in a panorama its own light, by spherical harmonics;
Gouraud-shaded on the body either way. The body's shadow on the floor is the mesh projected along
the light (the panorama's dominant one) onto z = 0. The camera's imperfections (exposure, white
balance, vignetting, motion blur, noise, JPEG) come last (:func:`.scene.develop`).

Labels come from the posed body (:class:`~.anny_body.PosedBody`): ``local_joints`` are its joints
in the camera frame, ``joints_2d`` their projections. A joint is ``visible`` when it projects
inside the image circle and the surface the z-buffer holds at its pixel is no nearer than the
joint less the flesh around it (``JOINT_FLESH_M``), or belongs to one of the joint's own parts at
most ``OWN_PART_MARGIN`` in front of it (an elbow seen over its upper arm shows on that arm).
"""

import time
from dataclasses import dataclass

import cv2
import numpy as np

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.camera_model import CameraModel
from ego_msgs_py.fisheye import load_camera
from ego_msgs_py.skeleton import JOINT_NAMES, NUM_JOINTS
from ego_msgs_py.transforms import invert_transform

from .anny_body import AnnyBody, BodyShape
from .body import PART_BACKGROUND, PART_FLOOR, PART_ID
from .looks import MeshLook
from .raster import cover, rasterise, vertex_normals
from .raycast import ray_room
from .renderer import HEATMAP_SIGMA_CELLS, RenderedFrame, pixel_grid_of
from .scene import develop, room_normals

# Half the thickness of the flesh around each joint (metres): a surface this much nearer than
# the joint along its ray is the joint's own skin, not an occluder.
JOINT_FLESH_M = {"Neck": 0.07, "R_shoulder": 0.06, "L_shoulder": 0.06, "R_elbow": 0.045, "L_elbow": 0.045,
                 "R_wrist": 0.035, "L_wrist": 0.035, "R_hip": 0.10, "L_hip": 0.10, "R_knee": 0.06,
                 "L_knee": 0.06, "R_ankle": 0.045, "L_ankle": 0.045, "R_foot": 0.035, "L_foot": 0.035}
VISIBILITY_TOLERANCE = 0.02
OWN_PART_MARGIN = 0.10
_OWN_PARTS = {
    "Neck": ("neck", "torso", "head"),
    **{f"{s}_shoulder": ("torso", f"{s}_upper_arm") for s in "RL"},
    **{f"{s}_elbow": (f"{s}_upper_arm", f"{s}_forearm") for s in "RL"},
    **{f"{s}_wrist": (f"{s}_forearm", f"{s}_hand") for s in "RL"},
    **{f"{s}_hip": ("torso", f"{s}_thigh") for s in "RL"},
    **{f"{s}_knee": (f"{s}_thigh", f"{s}_shin") for s in "RL"},
    **{f"{s}_ankle": (f"{s}_shin", f"{s}_foot") for s in "RL"},
    **{f"{s}_foot": (f"{s}_foot",) for s in "RL"},
}
OWN_PART_IDS = [np.array([PART_ID[p] for p in _OWN_PARTS[name]]) for name in JOINT_NAMES]
FLESH = np.array([JOINT_FLESH_M[name] for name in JOINT_NAMES])
NEAREST_VERTEX_M = 0.02  # vertices nearer the lens than this (none on a worn rig) are not drawn
BACKGROUND_SCALE = 2     # the room is ray-cast on a grid this much coarser than a crop


@dataclass
class ShadingBuffers:
    """What the background pass leaves for the mesh pass, per output pixel (H, W)."""

    depth: np.ndarray        # float32 metres, inf outside the circle
    radiance: np.ndarray     # (H, W, 3) float32 linear
    shadowed: np.ndarray     # (H, W, 3) float32: the radiance without the directional light
    part: np.ndarray         # uint8


class MeshRenderer:
    """Renders anny bodies for one calibrated fisheye camera; caches each output grid's rays."""

    def __init__(self, camera, crop=MO2CAP2_CROP, heatmap_sigma_cells=HEATMAP_SIGMA_CELLS):
        if (camera.width, camera.height) != (crop.image_width, crop.image_height):
            raise ValueError(
                f"calibration {camera.name or '<unnamed>'} is {camera.width}x{camera.height} px; the crop "
                f"and heatmaps need a {crop.image_width}x{crop.image_height} image")
        self.camera, self.crop, self.heatmap_sigma_cells = camera, crop, heatmap_sigma_cells
        self._grids = {}

    @classmethod
    def from_file(cls, path, **kwargs):
        return cls(load_camera(path), **kwargs)

    def pixel_grid(self, size):
        key = "full" if size == "full" else int(size)
        if key not in self._grids:
            self._grids[key] = pixel_grid_of(self.camera, self.crop, key)
        return self._grids[key]

    def _to_image(self, uv, size):
        return uv if size == "full" else self.crop.fisheye_to_grid(uv, size)

    def render(self, body, vertices, joints, world_from_camera, look, rng=0, size=256):
        """One frame of ``body`` (:class:`AnnyBody`) posed as ``vertices`` (V, 3) and ``joints``
        (15, 3), world frame, seen from ``world_from_camera`` (4, 4), in ``look``
        (:class:`~.looks.MeshLook`). ``rng``: seed or Generator of the sensor noise."""
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        grid = self.pixel_grid(size)
        camera_from_world = invert_transform(world_from_camera)
        rotation, origin = world_from_camera[:3, :3], world_from_camera[:3, 3]
        buffers = self._background(size, rotation, origin, look)

        mesh_vertices, faces, face_part, albedo = look.mesh(body, vertices, joints)
        local, xy, face_ok = self._in_view(mesh_vertices, faces, camera_from_world, size)

        normals = vertex_normals(local.astype(np.float64), faces)
        if look.environment is not None:
            radiance = look.environment.shade(albedo, normals @ rotation.T).astype(np.float32)
            self._cast_shadow(mesh_vertices, faces, camera_from_world, look.environment.shadow[0], size, buffers)
        else:
            light = rotation.T @ look.lighting.direction
            radiance = look.lighting.shade(albedo, normals, light, rotation.T @ np.array([0.0, 0.0, 1.0]),
                                           np.ones(len(albedo))).astype(np.float32)
            if look.lighting.shadows:
                self._cast_shadow(mesh_vertices, faces, camera_from_world, look.lighting.direction, size, buffers)
        rasterise(xy, np.linalg.norm(local, axis=1), faces, face_ok, radiance, face_part, buffers.depth,
                  buffers.radiance, buffers.part)

        image = develop(buffers.radiance, grid.inside, grid.radius_fraction, look.effects, rng, grid.pixel_scale)
        joints_local = joints @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
        joints_2d, in_circle, (x, y) = self._joint_pixels(joints_local, size)
        visible = self._visible(joints_local, in_circle, buffers.depth[y, x], buffers.part[y, x])
        heatmaps = self.crop.gaussian_heatmaps(joints_2d, self.heatmap_sigma_cells, valid=in_circle)
        part = buffers.part.copy()
        part[~grid.inside] = 0
        return RenderedFrame(image, part, buffers.depth, joints_2d, visible, heatmaps,
                             np.linalg.norm(joints_local, axis=1), "full" if size == "full" else int(size),
                             local_joints=joints_local)

    def visibility(self, body, vertices, joints, world_from_camera, look, size=256):
        """(joints_2d, visible, in_circle) of the frame :meth:`render` would draw, as it labels it,
        from the z-buffer alone: the surroundings ray-cast at the joints' pixels only, the body
        rasterised unshaded, and no image developed."""
        camera_from_world = invert_transform(world_from_camera)
        joints_local = joints @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
        joints_2d, in_circle, (x, y) = self._joint_pixels(joints_local, size)
        height, width = self.pixel_grid(size).shape
        depth, part = np.full((height, width), np.inf, np.float32), np.zeros((height, width), np.uint8)
        depth[y, x], part[y, x] = self._surroundings_at(x, y, size, world_from_camera, look)

        mesh_vertices, faces, face_part, _ = look.mesh(body, vertices, joints)
        local, xy, face_ok = self._in_view(mesh_vertices, faces, camera_from_world, size)
        rasterise(xy, np.linalg.norm(local, axis=1), faces, face_ok, np.zeros((len(local), 0), np.float32),
                  face_part, depth, np.zeros((height, width, 0), np.float32), part)
        return joints_2d, self._visible(joints_local, in_circle, depth[y, x], part[y, x]), in_circle

    def _in_view(self, mesh_vertices, faces, camera_from_world, size):
        """The mesh in the camera frame (V, 3), its image pixels (V, 2) and which faces to draw:
        facing the camera, every corner in the lens's field."""
        local = mesh_vertices @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
        xy, drawable = self._project(local, size)
        corners = local[faces]
        facing = np.einsum("fi,fi->f", np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]),
                           corners[:, 0]) < 0.0
        return local, xy, facing & drawable[faces].all(axis=1)

    def _project(self, local, size):
        """Image pixels (V, 2) float64 of camera-frame points and whether each is drawable."""
        uv, valid = self.camera.project(local, return_mask=True)
        valid &= np.linalg.norm(local, axis=1) > NEAREST_VERTEX_M
        return np.ascontiguousarray(self._to_image(uv, size)), valid

    def _background(self, size, rotation, origin, look):
        """Ray-cast the room and furniture for the pixels inside the circle, on a grid
        ``BACKGROUND_SCALE`` times coarser than the output for crops (then upsampled: the room
        is the textured, out-of-focus part of the picture, and its texturing the costliest step)."""
        grid, (coarse, _) = self.pixel_grid(size), self._background_grid(size)
        distance, lit, unlit, part = self._surroundings(origin, coarse.rays @ rotation.T, coarse.spread, look)
        height, width = coarse.shape
        buffers = ShadingBuffers(np.full((height, width), np.inf, np.float32), np.zeros((height, width, 3), np.float32),
                                 np.zeros((height, width, 3), np.float32), np.zeros((height, width), np.uint8))
        buffers.depth[coarse.inside] = distance
        buffers.radiance[coarse.inside] = lit
        buffers.shadowed[coarse.inside] = unlit
        buffers.part[coarse.inside] = part
        if coarse is grid:
            return buffers
        shape = grid.shape[::-1]
        fine = ShadingBuffers(cv2.resize(buffers.depth, shape, interpolation=cv2.INTER_NEAREST),
                              cv2.resize(buffers.radiance, shape, interpolation=cv2.INTER_LINEAR),
                              cv2.resize(buffers.shadowed, shape, interpolation=cv2.INTER_LINEAR),
                              cv2.resize(buffers.part, shape, interpolation=cv2.INTER_NEAREST))
        outside = ~grid.inside
        fine.depth[outside], fine.radiance[outside], fine.shadowed[outside], fine.part[outside] = np.inf, 0.0, 0.0, 0
        return fine

    def _background_grid(self, size):
        """The grid the surroundings are ray-cast on for output ``size``, and how many output
        pixels its pixel spans (cv2's nearest-neighbour upsampling: output x reads x // factor)."""
        if size != "full" and size % BACKGROUND_SCALE == 0 and self.crop.crop_size % (size // BACKGROUND_SCALE) == 0:
            return self.pixel_grid(size // BACKGROUND_SCALE), BACKGROUND_SCALE
        return self.pixel_grid(size), 1

    def _surroundings_at(self, x, y, size, world_from_camera, look):
        """(depth float32, part uint8) of the surroundings at output pixels (x, y), as
        :meth:`_background` leaves them there."""
        grid, (coarse, factor) = self.pixel_grid(size), self._background_grid(size)
        cx, cy = x // factor, y // factor
        hit = grid.inside[y, x] & coarse.inside[cy, cx]
        depth, part = np.full(len(x), np.inf, np.float32), np.zeros(len(x), np.uint8)
        if hit.any():
            rows = coarse.ray_row[cy[hit], cx[hit]]
            world_rays = coarse.rays[rows] @ world_from_camera[:3, :3].T
            distance, _, _, parts = self._surroundings(world_from_camera[:3, 3], world_rays, coarse.spread[rows], look)
            depth[hit], part[hit] = distance, parts
        return depth, part

    def _surroundings(self, origin, world_rays, spread, look):
        """(distance, lit radiance, radiance without the directional light, part) along world rays:
        the panorama's ground and sky, or the procedural room and its furniture."""
        if look.environment is None:
            return self._room(origin, world_rays, spread, look)
        distance, lit, on_floor = look.environment.background(origin, world_rays)
        unlit = lit * np.float32(1.0 - look.environment.shadow[1])
        return distance, lit, unlit, np.where(on_floor, PART_FLOOR, PART_BACKGROUND).astype(np.uint8)

    @staticmethod
    def _room(origin, world_rays, spread, look):
        """The procedural room and furniture along world rays: (distance, lit radiance, radiance
        without the directional light, part), per ray."""
        room = look.appearance.room
        distance, face = ray_room(origin, world_rays, room.low, room.high)
        points = origin + world_rays * distance[:, None]
        normals = room_normals(np.maximum(face, 0))
        footprint = distance * spread
        slant = np.maximum(np.abs(np.sum(normals * world_rays, axis=1)), 0.2)
        albedo = look.appearance.room_albedo(face, points, footprint / slant)
        part = np.where(face == 4, PART_FLOOR, PART_BACKGROUND).astype(np.uint8)
        look.furniture.draw(origin, world_rays, distance, points, normals, albedo, part, footprint)
        lighting = look.lighting
        unlit = lighting.shade(albedo, normals, lighting.direction, np.array([0.0, 0.0, 1.0]), np.zeros(len(albedo)))
        diffuse = np.clip(normals @ lighting.direction, 0.0, None) * (1.0 - lighting.ambient)
        lit = unlit + albedo * diffuse[:, None] * lighting.colour  # Lighting.shade with the light on
        return distance, lit, unlit, part

    def _cast_shadow(self, vertices, faces, camera_from_world, light_direction, size, buffers):
        """Darken the floor where the mesh, projected along the light onto z = 0, covers it."""
        if light_direction[2] <= 0.05:
            return
        above = vertices[:, 2] > 0.0
        on_floor = vertices - (np.maximum(vertices[:, 2], 0.0) / light_direction[2])[:, None] * light_direction
        local = on_floor @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
        xy, valid = self._project(local, size)
        face_ok = (valid & above)[faces].all(axis=1)
        mask = np.zeros(buffers.part.shape, dtype=np.bool_)
        cover(xy, faces, face_ok, mask)
        shade = mask & (buffers.part == PART_FLOOR)
        buffers.radiance[shade] = buffers.shadowed[shade]

    def _joint_pixels(self, joints_local, size):
        """The joints' fisheye pixels (15, 2), whether each is inside the image circle, and the
        output pixel (x, y) each label reads the z-buffer at."""
        joints_2d, projects = self.camera.project(joints_local, return_mask=True)
        in_circle = projects & self.camera.inside_circle(joints_2d)
        height, width = self.pixel_grid(size).shape
        xy = np.rint(self._to_image(joints_2d, size)).astype(np.int64)
        return joints_2d, in_circle, (np.clip(xy[:, 0], 0, width - 1), np.clip(xy[:, 1], 0, height - 1))

    @staticmethod
    def _visible(joints_local, in_circle, surface, part):
        """Which joints show, from the z-buffer's depth and part at their pixels (module docstring)."""
        distance = np.linalg.norm(joints_local, axis=1)
        own = np.array([part[j] in OWN_PART_IDS[j] for j in range(NUM_JOINTS)])
        return in_circle & ((surface >= distance - FLESH - VISIBILITY_TOLERANCE)
                            | (own & (surface >= distance - OWN_PART_MARGIN)))


def benchmark_mesh_renderer(camera, dataset_clip, frames=25, size=256, seed=0, repeats=3):
    """``renderer_fps``: frames per second on one core of rendering a chunk of ``frames`` frames
    of an ``egomocap dataset`` clip as training does (its body and look drawn once, then its poses in one
    batch, then each frame: project, raster, shade, shadow, effects), all of it timed. The median
    of ``repeats`` chunks after one warm-up chunk (numba's compile is cached on disk). Returns
    {"frames", "repeats", "median_ms", "frames_per_second"}: per frame."""
    import torch

    camera = camera if isinstance(camera, CameraModel) else load_camera(camera)
    renderer = MeshRenderer(camera)
    rng = np.random.default_rng(seed)
    with np.load(dataset_clip) as data:
        joints, cam_to_world = data["global"][:frames], data["cam_to_world"][:frames]
        world_from_head = cam_to_world @ invert_transform(data["camera_from_head"])
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        times = []
        for _ in range(repeats + 1):
            start = time.perf_counter()
            body = AnnyBody(BodyShape.sample(rng))  # a new body per chunk, as training draws them
            look = MeshLook.sample(rng, body, cam_to_world[:, :3, 3])
            posed = body.pose(joints, world_from_head)
            for t in range(len(joints)):
                renderer.render(body, posed.vertices[t], posed.joints[t], posed.world_from_camera[t], look, rng, size)
            times.append((time.perf_counter() - start) / len(joints))
    finally:
        torch.set_num_threads(threads)
    median = float(np.median(times[1:]))
    return {"frames": len(joints), "repeats": repeats, "median_ms": round(1000.0 * median, 2),
            "frames_per_second": round(1.0 / median, 1)}


"""Vectorised ray-primitive intersection: first hits of many rays against the body's primitives.

Rays are ``origins`` (3,) or (N, 3) and unit ``directions`` (N, 3) or (3,), in one frame (the
camera frame here). Distances are ray parameters t > T_MIN along unit directions, i.e. Euclidean
distances from the origin; ``inf`` means no hit. Only entry points count: a ray starting inside a
primitive does not see that primitive (the renderer warns when the camera lies inside one).

The round cone intersection is exact (after Inigo Quilez's "rounded cone" intersector): the
first hit is the nearest of the two end spheres' entries and the tapered lateral surface's roots
that fall within the band between the spheres' tangent circles. Each primitive is first culled
by its bounding sphere, so exact tests run only on rays that can hit it.
"""

from dataclasses import dataclass

import numpy as np

from .body import Ellipsoid, RoundCone

T_MIN = 1e-6


def _dot(u, v):
    return np.einsum("...i,...i->...", u, v)


def ray_sphere(origins, directions, centre, radius):
    """Entry distances (N,) into the sphere, inf where the ray misses it or starts inside."""
    oc = origins - centre
    half_b = _dot(directions, oc)
    disc = half_b * half_b - (_dot(oc, oc) - radius * radius)
    with np.errstate(invalid="ignore"):
        t = -half_b - np.sqrt(disc)
    return np.where((disc >= 0.0) & (t > T_MIN), t, np.inf)


def ray_round_cone(origins, directions, a, b, radius_a, radius_b):
    """Entry distances (N,) into the convex hull of spheres (a, radius_a) and (b, radius_b)."""
    axis = b - a
    oa = origins - a
    rr = radius_a - radius_b
    m0 = float(axis @ axis)
    m1 = _dot(oa, axis)
    m2 = directions @ axis
    m3 = _dot(directions, oa)
    m5 = _dot(oa, oa)
    d2 = m0 - rr * rr  # <= 0 when one sphere holds the other: no lateral band then
    k2 = d2 - m2 * m2
    k1 = d2 * m3 - m1 * m2 + m2 * rr * radius_a
    k0 = d2 * m5 - m1 * m1 + 2.0 * m1 * rr * radius_a - m0 * radius_a * radius_a
    h = k1 * k1 - k0 * k2
    best = np.minimum(ray_sphere(origins, directions, a, radius_a), ray_sphere(origins, directions, b, radius_b))
    if d2 <= 0.0:
        return best
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(h)
        for sign in (-1.0, 1.0):
            t = (-k1 + sign * root) / k2
            y = m1 - radius_a * rr + t * m2  # axial position of the hit, scaled: band is (0, d2)
            lateral = (h >= 0.0) & (t > T_MIN) & (y > 0.0) & (y < d2)
            best = np.where(lateral & (t < best), t, best)
    return best


def ray_ellipsoid(origins, directions, centre, rotation, semi_axes):
    """Entry distances (N,) into the ellipsoid (rotation columns = its axes)."""
    o = ((origins - centre) @ rotation) / semi_axes
    d = (directions @ rotation) / semi_axes
    a = _dot(d, d)
    half_b = _dot(o, d)
    disc = half_b * half_b - a * (_dot(o, o) - 1.0)
    with np.errstate(invalid="ignore"):
        t = (-half_b - np.sqrt(disc)) / a
    return np.where((disc >= 0.0) & (t > T_MIN), t, np.inf)


def intersect(primitive, origins, directions):
    """Entry distances (N,) of rays into one body primitive."""
    if isinstance(primitive, RoundCone):
        return ray_round_cone(origins, directions, primitive.a, primitive.b, primitive.radius_a, primitive.radius_b)
    return ray_ellipsoid(origins, directions, primitive.centre, primitive.rotation, primitive.semi_axes)


def surface_normals(primitive, points):
    """Outward unit normals (M, 3) at points (M, 3) on the primitive's surface."""
    if isinstance(primitive, Ellipsoid):
        local = ((points - primitive.centre) @ primitive.rotation) / primitive.semi_axes ** 2
        normal = local @ primitive.rotation.T
    else:
        axis = primitive.b - primitive.a
        rr = primitive.radius_a - primitive.radius_b
        d2 = float(axis @ axis) - rr * rr
        normal = points - primitive.a
        y = normal @ axis - primitive.radius_a * rr
        # On the lateral band the normal is d2 (p - a) - axis y (Quilez); on the caps it is radial.
        if d2 > 0.0:
            band = (y > 0.0) & (y < d2)
            normal[band] = d2 * normal[band] - axis * y[band, None]
            cap_b = y >= d2
            normal[cap_b] = points[cap_b] - primitive.b
        elif primitive.radius_b > primitive.radius_a:  # sphere b holds sphere a: all of it is b
            normal = points - primitive.b
    return normal / np.linalg.norm(normal, axis=1, keepdims=True)


def surface_frame(primitive):
    """(origin, rotation) of a frame attached to the primitive, for solid textures that move with it."""
    if isinstance(primitive, Ellipsoid):
        return primitive.centre, primitive.rotation
    axis = primitive.b - primitive.a
    length = np.linalg.norm(axis)
    along = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(along[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    second = np.cross(along, helper)
    second /= np.linalg.norm(second)
    return primitive.a, np.stack([along, second, np.cross(along, second)], axis=1)


@dataclass
class Hits:
    """Nearest hits of N rays: ``distance`` (N,) (inf: none) and ``primitive`` (N,) index into
    the primitive list (-1: none)."""

    distance: np.ndarray
    primitive: np.ndarray


def _candidate_rays(origins, directions, primitives):
    """Per primitive, the indices of the rays that can hit its bounding sphere: rays from one point
    (``origins`` (3,), ``directions`` (N, 3)) or parallel rays (``origins`` (N, 3), one direction (3,))."""
    spheres = [p.bounding_sphere() for p in primitives]
    centres = np.array([c for c, _ in spheres])
    radii = np.array([r for _, r in spheres])
    if origins.ndim == 1:
        # A cone test: the angle between ray and centre is within the sphere's angular radius.
        rel = centres - origins
        distance = np.linalg.norm(rel, axis=1)
        outside = distance > radii
        cos_limit = np.where(outside, np.sqrt(np.clip(1.0 - (radii / np.maximum(distance, 1e-12)) ** 2, 0, 1)), -2.0)
        unit = (rel / np.maximum(distance, 1e-12)[:, None]).astype(np.float32)
        mask = unit @ directions.astype(np.float32).T > cos_limit[:, None].astype(np.float32)
        return [np.flatnonzero(row) for row in mask]
    # Parallel rays: a disc test in the plane across the direction (the sphere not behind the
    # origin), first against the sphere around all primitives, then per primitive on those rays.
    helper = np.array([1.0, 0.0, 0.0]) if abs(directions[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    across = np.cross(directions, helper)
    across /= np.linalg.norm(across)
    basis = np.stack([across, np.cross(directions, across), directions]).T
    ray_coords = (origins @ basis).astype(np.float32)                     # (N, 3)
    centre_coords = centres @ basis                                        # (P, 3)
    low, high = (centre_coords - radii[:, None]).min(axis=0), (centre_coords + radii[:, None]).max(axis=0)
    near = np.flatnonzero((ray_coords[:, 0] > low[0]) & (ray_coords[:, 0] < high[0])
                          & (ray_coords[:, 1] > low[1]) & (ray_coords[:, 1] < high[1]) & (ray_coords[:, 2] < high[2]))
    coords = ray_coords[near]
    result = []
    for (c0, c1, c2), r in zip(centre_coords, radii):
        d0, d1 = coords[:, 0] - np.float32(c0), coords[:, 1] - np.float32(c1)
        result.append(near[(d0 * d0 + d1 * d1 < np.float32(r * r)) & (coords[:, 2] < np.float32(c2 + r))])
    return result


def first_hits(origins, directions, primitives, limit=None):
    """Nearest entry of each ray into any of ``primitives`` (a list of RoundCone/Ellipsoid):
    rays from one point (``origins`` (3,), unit ``directions`` (N, 3)) or parallel rays
    (``origins`` (N, 3), one unit direction (3,)). ``limit`` (N,), optional: only hits nearer
    than it count (e.g. the room's distance).
    """
    origins = np.asarray(origins, dtype=np.float64)
    directions = np.asarray(directions, dtype=np.float64)
    count = len(directions) if origins.ndim == 1 else len(origins)
    best = np.full(count, np.inf) if limit is None else np.array(limit, dtype=np.float64)
    which = np.full(count, -1, dtype=np.int64)
    if not primitives or count == 0:
        return Hits(best, which)
    for index, (primitive, rays) in enumerate(zip(primitives, _candidate_rays(origins, directions, primitives))):
        if len(rays) == 0:
            continue
        if origins.ndim == 1:
            t = intersect(primitive, origins, directions[rays])
        else:
            t = intersect(primitive, origins[rays], directions)
        nearer = t < best[rays]
        best[rays[nearer]] = t[nearer]
        which[rays[nearer]] = index
    return Hits(best, which)


def ray_room(origins, directions, low, high):
    """Exit distances (N,) of rays starting inside the axis-aligned box [low, high] and the index
    (N,) of the face they leave by: 0/1 x low/high, 2/3 y low/high, 4/5 z low/high (4 = floor).
    Directions whose exit is unbounded (only for an open box with inf bounds) get inf and -1."""
    with np.errstate(divide="ignore", invalid="ignore"):
        towards = np.where(directions > 0.0, high, low)
        t = (towards - origins) / directions
    t = np.where(np.isfinite(t) & (t > 0.0), t, np.inf)
    axis = np.argmin(t, axis=1)
    distance = t[np.arange(len(t)), axis]
    face = 2 * axis + (np.take_along_axis(directions, axis[:, None], 1)[:, 0] > 0.0)
    return distance, np.where(np.isfinite(distance), face, -1)

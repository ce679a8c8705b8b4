"""Z-buffered triangle rasterisation for the fisheye mesh renderer (numba, one CPU core).

A fisheye lens bends straight edges, so a triangle is not a triangle in the image; but the body
mesh's triangles are small (1-2 cm), and with each vertex projected through the lens exactly, a
triangle drawn flat between its projected corners differs from exact ray casting by a fraction of
a pixel except for the nearest faces. Depth is the
Euclidean camera distance interpolated in the image, the quantity the labels' visibility test
compares with.

Pixel convention: integer coordinates are pixel centres, as in :mod:`ego_msgs_py.fisheye`.
A pixel belongs to a triangle when its centre lies inside or on the triangle's edges; the z-test
keeps the nearest.
"""

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _triangle(xy, a, b, c, height, width):
    """Corners of triangle (a, b, c), 1 / its signed doubled area, and the pixel rows and columns
    its bounding box spans inside the image (empty, low > high, for a degenerate triangle)."""
    xa, ya, xb, yb, xc, yc = xy[a, 0], xy[a, 1], xy[b, 0], xy[b, 1], xy[c, 0], xy[c, 1]
    area = (xb - xa) * (yc - ya) - (xc - xa) * (yb - ya)
    if area == 0.0:
        return xa, ya, xb, yb, xc, yc, 0.0, 1, 0, 1, 0
    return (xa, ya, xb, yb, xc, yc, 1.0 / area,
            max(int(np.ceil(min(xa, xb, xc))), 0), min(int(np.floor(max(xa, xb, xc))), width - 1),
            max(int(np.ceil(min(ya, yb, yc))), 0), min(int(np.floor(max(ya, yb, yc))), height - 1))


@njit(cache=True, nogil=True)
def rasterise(xy, depth, faces, face_ok, attributes, face_label, zbuffer, out_attributes, out_label):
    """Draw triangles into the buffers, in place.

    ``xy`` (V, 2) image pixels of the vertices, ``depth`` (V,) metres, ``faces`` (F, 3) vertex
    indices, ``face_ok`` (F,) bool (False: skip, e.g. back faces or corners outside the lens's
    field), ``attributes`` (V, C) float32 interpolated per pixel (colours), ``face_label`` (F,)
    uint8 written flat (the part a pixel shows). ``zbuffer`` (H, W) float32 holds the depth of
    what is already drawn (the background); a pixel is overwritten only by a nearer triangle.
    Returns the number of pixels written.
    """
    height, width = zbuffer.shape
    channels = attributes.shape[1]
    written = 0
    for f in range(faces.shape[0]):
        if not face_ok[f]:
            continue
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        xa, ya, xb, yb, xc, yc, inverse, x_low, x_high, y_low, y_high = _triangle(xy, a, b, c, height, width)
        if x_low > x_high or y_low > y_high:
            continue
        da, db, dc = depth[a], depth[b], depth[c]
        for y in range(y_low, y_high + 1):
            for x in range(x_low, x_high + 1):
                # Barycentric weights of a, b, c (signed areas of the opposite sub-triangles).
                wa = ((xb - x) * (yc - y) - (xc - x) * (yb - y)) * inverse
                wb = ((xc - x) * (ya - y) - (xa - x) * (yc - y)) * inverse
                wc = 1.0 - wa - wb
                if wa < 0.0 or wb < 0.0 or wc < 0.0:
                    continue
                z = wa * da + wb * db + wc * dc
                if z >= zbuffer[y, x]:
                    continue
                zbuffer[y, x] = z
                out_label[y, x] = face_label[f]
                for k in range(channels):
                    out_attributes[y, x, k] = (wa * attributes[a, k] + wb * attributes[b, k]
                                               + wc * attributes[c, k])
                written += 1
    return written


@njit(cache=True, nogil=True)
def cover(xy, faces, face_ok, mask):
    """Set ``mask`` (H, W) bool where any of the triangles covers a pixel centre (no depth test:
    shadows cast on the floor). Returns the number of pixels newly set."""
    height, width = mask.shape
    count = 0
    for f in range(faces.shape[0]):
        if not face_ok[f]:
            continue
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        xa, ya, xb, yb, xc, yc, inverse, x_low, x_high, y_low, y_high = _triangle(xy, a, b, c, height, width)
        for y in range(y_low, y_high + 1):
            for x in range(x_low, x_high + 1):
                if mask[y, x]:
                    continue
                wa = ((xb - x) * (yc - y) - (xc - x) * (yb - y)) * inverse
                wb = ((xc - x) * (ya - y) - (xa - x) * (yc - y)) * inverse
                if wa < 0.0 or wb < 0.0 or wa + wb > 1.0:
                    continue
                mask[y, x] = True
                count += 1
    return count


@njit(cache=True, nogil=True)
def vertex_normals(vertices, faces):
    """Unit vertex normals (V, 3): the sum of the adjacent faces' area-weighted normals."""
    normals = np.zeros_like(vertices)
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        e1 = vertices[b] - vertices[a]
        e2 = vertices[c] - vertices[a]
        n0 = e1[1] * e2[2] - e1[2] * e2[1]
        n1 = e1[2] * e2[0] - e1[0] * e2[2]
        n2 = e1[0] * e2[1] - e1[1] * e2[0]
        for v in (a, b, c):
            normals[v, 0] += n0
            normals[v, 1] += n1
            normals[v, 2] += n2
    for v in range(vertices.shape[0]):
        length = np.sqrt(normals[v, 0] ** 2 + normals[v, 1] ** 2 + normals[v, 2] ** 2)
        if length > 0.0:
            normals[v] /= length
    return normals


@njit(cache=True, nogil=True)
def ray_boxes(origin, rays, lows, highs, distance, box, entry_axis):
    """Nearest entries of rays (M, 3) from ``origin`` (3,) into axis-aligned boxes (K, 3 corners
    ``lows``, ``highs``), where nearer than ``distance`` (M,): updates ``distance`` and writes the
    box index (else left as is) and the axis of the face entered (0-2) into ``box`` and
    ``entry_axis`` (M,), in place."""
    for m in range(rays.shape[0]):
        for k in range(lows.shape[0]):
            near, far, axis = -np.inf, np.inf, -1
            for i in range(3):
                d = rays[m, i]
                if d == 0.0:
                    if origin[i] < lows[k, i] or origin[i] > highs[k, i]:
                        near, far = 1.0, 0.0  # parallel to this slab and outside it: a miss
                        break
                    continue
                t1 = (lows[k, i] - origin[i]) / d
                t2 = (highs[k, i] - origin[i]) / d
                if t1 > t2:
                    t1, t2 = t2, t1
                if t1 > near:
                    near, axis = t1, i
                if t2 < far:
                    far = t2
            if axis >= 0 and near > 1e-6 and near <= far and near < distance[m]:
                distance[m] = near
                box[m] = k
                entry_axis[m] = axis

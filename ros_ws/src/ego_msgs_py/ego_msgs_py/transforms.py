"""Rigid transforms as 4x4 matrices and unit quaternions (x, y, z, w, ROS order), vectorised."""

import numpy as np


def quaternion_to_matrix(q):
    """Quaternions (..., 4) as (x, y, z, w) -> rotation matrices (..., 3, 3); q is normalised."""
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~np.isfinite(q)) or np.any(norm < 1e-12):
        raise ValueError("quaternion must be finite and non-zero")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quaternion(rotation):
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) as (x, y, z, w), w >= 0."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    # Four algebraically equal forms; each row uses the one with the largest, best-conditioned
    # denominator (Shepperd's method).
    candidates = np.stack([
        np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                  m[..., 1, 0] - m[..., 0, 1], 1 + trace], -1),
        np.stack([1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], m[..., 0, 1] + m[..., 1, 0],
                  m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] - m[..., 1, 2]], -1),
        np.stack([m[..., 0, 1] + m[..., 1, 0], 1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                  m[..., 1, 2] + m[..., 2, 1], m[..., 0, 2] - m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                  1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2], m[..., 1, 0] - m[..., 0, 1]], -1),
    ], -2)
    diagonal = np.stack([trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = np.take_along_axis(candidates, np.argmax(diagonal, -1)[..., None, None], -2)[..., 0, :]
    q = best / np.linalg.norm(best, axis=-1, keepdims=True)
    return np.where(q[..., 3:] < 0, -q, q)


def axis_rotation(axis, angle):
    """Rotations about the x, y or z axis by ``angle`` radians (...,) -> (..., 3, 3)."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(angle), np.zeros_like(angle)
    rows = {
        "x": ((one, zero, zero), (zero, c, -s), (zero, s, c)),
        "y": ((c, zero, s), (zero, one, zero), (-s, zero, c)),
        "z": ((c, -s, zero), (s, c, zero), (zero, zero, one)),
    }[axis.lower()]
    return np.stack([np.stack(row, -1) for row in rows], -2)


def axis_angle_to_matrix(axes, angles):
    """Unit axes (..., 3) and angles (...) in radians -> rotation matrices (..., 3, 3)."""
    half = np.asarray(angles, dtype=np.float64)[..., None] / 2.0
    return quaternion_to_matrix(np.concatenate([np.asarray(axes) * np.sin(half), np.cos(half)], axis=-1))


def heading_frame(left):
    """Gravity-aligned body frames (..., 3, 3), columns forward, left, up (world z up), from
    vectors (..., 3) pointing to the body's left (e.g. L_shoulder - R_shoulder): left is their
    horizontal part, forward = left x up. A vertical vector gives zeros (the caller decides)."""
    left = np.asarray(left, dtype=np.float64) * [1.0, 1.0, 0.0]
    norm = np.linalg.norm(left, axis=-1, keepdims=True)
    left = np.divide(left, norm, out=np.zeros_like(left), where=norm > 1e-9)
    up = np.broadcast_to([0.0, 0.0, 1.0], left.shape)
    return np.stack([np.cross(left, up), left, up * (norm > 1e-9)], axis=-1)


def make_transform(rotation, translation):
    """(..., 3, 3) rotations and (..., 3) translations -> (..., 4, 4) homogeneous transforms."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    shape = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def invert_transform(transform):
    """Inverse of rigid transforms (..., 4, 4)."""
    t = np.asarray(transform, dtype=np.float64)
    rotation_t = np.swapaxes(t[..., :3, :3], -1, -2)
    return make_transform(rotation_t, -(rotation_t @ t[..., :3, 3:])[..., 0])


def apply_transform(transform, points):
    """Apply (..., 4, 4) transforms to points (..., N, 3)."""
    t = np.asarray(transform, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ np.swapaxes(t[..., :3, :3], -1, -2) + t[..., None, :3, 3]


def slerp(q0, q1, weight):
    """Spherical interpolation between unit quaternions (..., 4) along the shorter arc; weight (...,)."""
    weight = np.asarray(weight, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)   # q and -q are the same rotation: take the nearer one
    dot = np.abs(dot)
    angle = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_angle = np.sin(angle)
    nearly_equal = sin_angle < 1e-6
    safe_sin = np.where(nearly_equal, 1.0, sin_angle)
    w0 = np.where(nearly_equal, 1 - weight, np.sin((1 - weight) * angle) / safe_sin)
    w1 = np.where(nearly_equal, weight, np.sin(weight * angle) / safe_sin)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def interpolate_transform(a, b, fraction):
    """The rigid transform ``fraction`` of the way from ``a`` to ``b`` (4, 4): slerp of the
    rotation, linear in the translation."""
    rotation = quaternion_to_matrix(slerp(matrix_to_quaternion(a[:3, :3]), matrix_to_quaternion(b[:3, :3]), fraction))
    return make_transform(rotation, (1 - fraction) * a[:3, 3] + fraction * b[:3, 3])


def similarity_transform(source, target, with_scale=True):
    """Umeyama's least-squares similarity (s, R, t) with target ~ s R source + t; points (N, 3)."""
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    mu_s, mu_t = source.mean(0), target.mean(0)
    xs, xt = source - mu_s, target - mu_t
    covariance = xt.T @ xs / len(source)
    u, singular, vt = np.linalg.svd(covariance)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0  # a rotation, never a reflection
    rotation = u @ sign @ vt
    variance = (xs * xs).sum() / len(source)
    scale = float(np.trace(np.diag(singular) @ sign) / variance) if with_scale and variance > 0 else 1.0
    return scale, rotation, mu_t - scale * rotation @ mu_s


def align(source, target, with_scale=True):
    """``source`` points (..., 3) moved by the similarity that best fits them onto ``target``."""
    source = np.asarray(source, dtype=np.float64)
    scale, rotation, translation = similarity_transform(source.reshape(-1, 3), np.reshape(target, (-1, 3)), with_scale)
    return scale * source @ rotation.T + translation

"""OCamCalib (Scaramuzza) fisheye camera model, in numpy and in differentiable torch.

Conventions
-----------
- Camera frame: x right, y down, z forward along the optical axis, metres.
- Pixels: continuous (u, v) with u right and v down; integer values are pixel centres, (0, 0) the
  centre of the top-left pixel (OpenCV's convention). The calibration's centre is used as given.
- world -> pixel uses ``polynomialW2C``: rho(theta) = sum b_i theta^i with theta = atan(-Z / n),
  n = sqrt(X^2 + Y^2), pixel = centre + (X, Y) * rho / n.
- pixel -> ray uses ``polynomialC2W``: ray = (x, y, -f(r)) with f(r) = sum a_i r^i.
- ``affine`` stretch terms are ignored, as in the reference code (they are within 0.03 % of
  identity).

Numerics at the optical axis
----------------------------
theta = atan(-Z / n) divides by n = 0 on the axis. We evaluate rho as a polynomial in the
off-axis angle alpha = atan2(n, Z) = theta + pi/2 instead (the same polynomial, re-expanded once at
load time), and clamp n to 1e-12 m, so the pixel offset (X, Y) * rho(alpha) / n tends to
(X, Y) * rho'(0) / Z: finite values and finite gradients on the axis. A real calibration has a
tiny rho(alpha = 0) != 0 (1e-5 px and 7e-3 px for the shared ones), which would make the axis a
point of discontinuity; it is faded out with exp(-alpha / 0.005 rad), which changes radii by at
most that constant within half a degree of the axis and by < 1e-6 px beyond 0.1 rad.

Validity
--------
A point projects validly when it is not at the camera centre and its off-axis angle is at most
``max_angle``: the angle at which rho reaches ``imageCircleRadius`` (or, if larger, the angle
of the rim pixel's ray under ``polynomialC2W``, so every pixel of the circle round-trips as valid). A pixel unprojects validly
when it lies inside the image circle. Outside those regions the functions still return finite
numbers (angles are clamped), and the mask says they are not to be trusted.
"""

import json
import math
from pathlib import Path

import numpy as np

_MIN_AXIS_DISTANCE = 1e-12
_AXIS_FADE_ANGLE = 0.005


class CalibrationError(ValueError):
    """A calibration file or dict is missing a field or has a malformed one."""


def _polyval(x, coefficients):
    """Horner evaluation of ascending-power coefficients; works for numpy and torch alike."""
    result = x * 0.0 + coefficients[-1]
    for c in reversed(coefficients[:-1]):
        result = result * x + c
    return result


def _expand_around(coefficients, shift):
    """Coefficients in t of sum c_i (t + shift)^i, ascending powers."""
    expanded = np.zeros(len(coefficients))
    power = np.array([1.0])
    for c in coefficients:
        expanded[: len(power)] += c * power
        power = np.polynomial.polynomial.polymul(power, [shift, 1.0])
    return expanded


class FisheyeCamera:
    """A calibrated fisheye camera. Build it with :meth:`from_file` or :meth:`from_dict`."""

    def __init__(self, width, height, center, image_circle_radius, poly_c2w, poly_w2c, name=""):
        self.width = int(width)
        self.height = int(height)
        self.cx, self.cy = float(center[0]), float(center[1])
        self.image_circle_radius = float(image_circle_radius)
        self.poly_c2w = tuple(float(a) for a in poly_c2w)
        self.poly_w2c = tuple(float(b) for b in poly_w2c)
        self.name = name

        # rho as a polynomial of the off-axis angle alpha (theta = alpha - pi/2).
        alpha_poly = _expand_around(self.poly_w2c, -math.pi / 2)
        self._axis_offset = float(alpha_poly[0])
        self._rho_alpha = tuple(float(c) for c in alpha_poly)
        self.max_angle = self._find_max_angle()
        self._torch_cache = {}

    # ----------------------------------------------------------------------------- loading

    @classmethod
    def from_file(cls, path):
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as err:
            raise CalibrationError(f"calibration file {path}: cannot read ({err.strerror})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise CalibrationError(
                f"calibration file {path}: not valid JSON (line {err.lineno}: {err.msg})"
            ) from None
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data, source="<calibration>"):
        def fail(field, problem):
            raise CalibrationError(f"calibration file {source}: field '{field}' {problem}")

        if not isinstance(data, dict):
            raise CalibrationError(f"calibration file {source}: expected a JSON object at the top")

        def numbers(field, min_len):
            if field not in data:
                fail(field, "is missing")
            value = data[field]
            if not isinstance(value, list) or len(value) < min_len:
                fail(field, f"must be a list of at least {min_len} numbers")
            if not all(_is_finite_number(v) for v in value):
                fail(field, "must contain only finite numbers")
            return value

        size = numbers("size", 2)
        if len(size) != 2 or not all(float(s).is_integer() and s > 0 for s in size):
            fail("size", f"must be [width, height] in positive whole pixels, got {size}")

        if "intrinsic" not in data:
            fail("intrinsic", "is missing")
        intrinsic = data["intrinsic"]
        if (not isinstance(intrinsic, list) or len(intrinsic) < 2
                or not all(isinstance(row, list) and len(row) >= 3 for row in intrinsic[:2])):
            fail("intrinsic", "must be a matrix whose first two rows have at least 3 entries")
        center = (intrinsic[0][2], intrinsic[1][2])
        if not all(_is_finite_number(c) for c in center):
            fail("intrinsic", "must hold the image centre as finite numbers at [0][2] and [1][2]")

        if "imageCircleRadius" not in data:
            fail("imageCircleRadius", "is missing")
        radius = data["imageCircleRadius"]
        if not _is_finite_number(radius) or radius <= 0:
            fail("imageCircleRadius", f"must be a positive number, got {radius!r}")

        poly_c2w = numbers("polynomialC2W", 1)
        if poly_c2w[0] >= 0:
            fail("polynomialC2W", f"must start with a negative a0 (ray z = -f(0) > 0), got {poly_c2w[0]}")
        poly_w2c = numbers("polynomialW2C", 2)

        try:
            return cls(size[0], size[1], center, radius, poly_c2w, poly_w2c, name=data.get("name", ""))
        except CalibrationError as err:
            raise CalibrationError(f"calibration file {source}: {err}") from None

    def _find_max_angle(self):
        if abs(self._axis_offset) > 0.5:
            raise CalibrationError(
                f"field 'polynomialW2C' puts the optical axis {self._axis_offset:.3g} px off the centre "
                "(expected about 0)")
        if self._rho_alpha[1] <= 0:
            raise CalibrationError("field 'polynomialW2C' does not increase away from the optical axis")
        angles = np.linspace(0.0, math.pi, 20001)
        radii = self._rho_numpy(angles)
        rising = np.diff(radii) > 0
        end = len(rising) if rising.all() else int(np.argmin(rising))  # first non-rising step
        reaches = np.nonzero(radii[: end + 1] >= self.image_circle_radius)[0]
        # The calibrated region is the image circle; the two polynomials disagree slightly at its
        # rim, so the circle's edge ray (from polynomialC2W) counts as inside too.
        rim_ray = self.rays(np.array([self.cx + self.image_circle_radius, self.cy]))
        rim_angle = min(float(self.off_axis_angle(rim_ray)), float(angles[end]))
        if len(reaches) == 0:
            return max(float(angles[end]), rim_angle)
        hi = int(reaches[0])
        lo_angle, hi_angle = angles[hi - 1], angles[hi]
        for _ in range(60):  # bisection for rho(angle) == image circle radius
            mid = 0.5 * (lo_angle + hi_angle)
            if self._rho_numpy(np.array(mid)) < self.image_circle_radius:
                lo_angle = mid
            else:
                hi_angle = mid
        return max(float(lo_angle), rim_angle)

    # ----------------------------------------------------------------------------- numpy

    def _rho_numpy(self, alpha):
        return _polyval(alpha, self._rho_alpha) - self._axis_offset * np.exp(-alpha / _AXIS_FADE_ANGLE)

    def project(self, points, return_mask=False):
        """Camera-frame points (..., 3) in metres -> pixels (..., 2); optionally a validity mask."""
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"points must have shape (..., 3), got {p.shape}")
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        n = np.sqrt(np.maximum(x * x + y * y, _MIN_AXIS_DISTANCE ** 2))
        alpha = np.arctan2(n, z)
        scale = self._rho_numpy(np.minimum(alpha, self.max_angle)) / n
        uv = np.stack([self.cx + x * scale, self.cy + y * scale], axis=-1)
        if not return_mask:
            return uv
        valid = (alpha <= self.max_angle) & (x * x + y * y + z * z > 0) & np.isfinite(p).all(axis=-1)
        return uv, valid

    def rays(self, uv):
        """Pixels (..., 2) -> unit viewing rays (..., 3) in the camera frame."""
        q = np.asarray(uv, dtype=np.float64)
        if q.shape[-1:] != (2,):
            raise ValueError(f"pixels must have shape (..., 2), got {q.shape}")
        x, y = q[..., 0] - self.cx, q[..., 1] - self.cy
        z = -_polyval(np.hypot(x, y), self.poly_c2w)
        ray = np.stack([x, y, z], axis=-1)
        return ray / np.linalg.norm(ray, axis=-1, keepdims=True)

    def unproject(self, uv, distance, return_mask=False):
        """Pixels (..., 2) and Euclidean distances (...) in metres -> camera-frame points (..., 3)."""
        q = np.asarray(uv, dtype=np.float64)
        d = np.asarray(distance, dtype=np.float64)
        points = self.rays(q) * d[..., None]
        if not return_mask:
            return points
        return points, self.inside_circle(q) & np.isfinite(d)

    def inside_circle(self, uv):
        """Whether pixels (..., 2) lie inside the image circle (where the model is calibrated)."""
        q = np.asarray(uv, dtype=np.float64)
        r = np.hypot(q[..., 0] - self.cx, q[..., 1] - self.cy)
        return r <= self.image_circle_radius  # NaN compares False

    def inside_image(self, uv):
        """Whether pixels (..., 2) lie on the sensor (0 <= u < width, 0 <= v < height, centres)."""
        q = np.asarray(uv, dtype=np.float64)
        u, v = q[..., 0], q[..., 1]
        return (u >= -0.5) & (u < self.width - 0.5) & (v >= -0.5) & (v < self.height - 0.5)

    def off_axis_angle(self, points):
        """Angle in radians between each point (..., 3) and the optical axis."""
        p = np.asarray(points, dtype=np.float64)
        return np.arctan2(np.hypot(p[..., 0], p[..., 1]), p[..., 2])

    # ----------------------------------------------------------------------------- torch

    def _torch_coefficients(self, like):
        import torch

        key = (like.dtype, like.device)
        if key not in self._torch_cache:
            self._torch_cache[key] = (
                torch.tensor(self._rho_alpha, dtype=like.dtype, device=like.device),
                torch.tensor(self.poly_c2w, dtype=like.dtype, device=like.device),
            )
        return self._torch_cache[key]

    def project_torch(self, points):
        """Differentiable :meth:`project`: tensor (..., 3) -> (pixels (..., 2), valid mask (...)).

        Computed in float64 whatever the input dtype (the high-degree polynomial loses 0.1 px in
        float32) and returned in the input's dtype; gradients flow through the casts.
        """
        import torch

        p = points.to(torch.float64)
        rho_alpha, _ = self._torch_coefficients(p)
        x, y, z = p.unbind(-1)
        n = torch.sqrt(torch.clamp(x * x + y * y, min=_MIN_AXIS_DISTANCE ** 2))
        alpha = torch.atan2(n, z)
        clamped = torch.clamp(alpha, max=self.max_angle)
        rho = _polyval(clamped, rho_alpha) - self._axis_offset * torch.exp(-clamped / _AXIS_FADE_ANGLE)
        scale = rho / n
        uv = torch.stack([self.cx + x * scale, self.cy + y * scale], dim=-1)
        with torch.no_grad():
            valid = (alpha <= self.max_angle) & ((p * p).sum(-1) > 0) & torch.isfinite(p).all(-1)
        return uv.to(points.dtype), valid

    def unproject_torch(self, uv, distance):
        """Differentiable :meth:`unproject`: tensors (..., 2), (...) -> (points (..., 3), valid (...)).

        Computed in float64 like :meth:`project_torch`, returned in the pixels' dtype.
        """
        import torch

        q = uv.to(torch.float64)
        _, poly_c2w = self._torch_coefficients(q)
        x = q[..., 0] - self.cx
        y = q[..., 1] - self.cy
        r = torch.sqrt(torch.clamp(x * x + y * y, min=_MIN_AXIS_DISTANCE ** 2))
        ray = torch.stack([x, y, -_polyval(r, poly_c2w)], dim=-1)
        points = ray / torch.linalg.vector_norm(ray, dim=-1, keepdim=True) * distance[..., None]
        with torch.no_grad():
            valid = (r <= self.image_circle_radius) & torch.isfinite(distance)
        return points.to(uv.dtype), valid

    def __repr__(self):
        return (f"FisheyeCamera({self.name!r}, {self.width}x{self.height}, centre=({self.cx:.2f}, "
                f"{self.cy:.2f}), circle={self.image_circle_radius:g} px, "
                f"max_angle={math.degrees(self.max_angle):.2f} deg)")


def _is_finite_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)

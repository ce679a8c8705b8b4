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
- The centre comes from ``intrinsic[0][2]``, ``intrinsic[1][2]``, or, in the UnrealEgo / EgoRear
  variant of the file, from ``image_center`` [u, v] (same convention).

The shared camera interface (masks, torch wrappers, equality, ``describe``) is
:class:`~ego_msgs_py.camera_model.CameraModel`; other lens models are in
:mod:`ego_msgs_py.lens_models`, and :func:`load_camera` reads every calibration form the project
knows (:mod:`ego_msgs_py.calibration_files`).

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

from .camera_model import (MIN_AXIS_DISTANCE, NUMPY_OPS, CalibrationError, CameraModel, finite_number,
                           parameter_error, positive_number)

_AXIS_FADE_ANGLE = 0.005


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


class FisheyeCamera(CameraModel):
    """A calibrated OCamCalib fisheye camera. Build it with :meth:`from_file` or :meth:`from_dict`."""

    model = "ocamcalib"

    def __init__(self, width, height, center, image_circle_radius, poly_c2w, poly_w2c, name=""):
        super().__init__(width, height, center[0], center[1], name)
        self.image_circle_radius = positive_number(image_circle_radius, "image_circle_radius")
        self.poly_c2w = tuple(finite_number(a, "poly_c2w") for a in poly_c2w)
        self.poly_w2c = tuple(finite_number(b, "poly_w2c") for b in poly_w2c)
        if not self.poly_c2w or self.poly_c2w[0] >= 0:
            raise parameter_error("poly_c2w", "must start with a negative a0 (ray z = -f(0) > 0), got "
                                              f"{self.poly_c2w[0] if self.poly_c2w else 'nothing'}")
        if len(self.poly_w2c) < 2:
            raise parameter_error("poly_w2c", f"must hold at least 2 coefficients, got {len(self.poly_w2c)}")

        # rho as a polynomial of the off-axis angle alpha (theta = alpha - pi/2).
        alpha_poly = _expand_around(self.poly_w2c, -math.pi / 2)
        self._axis_offset = float(alpha_poly[0])
        self._rho_alpha = tuple(float(c) for c in alpha_poly)
        self.max_angle = self._find_max_angle()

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

        if "intrinsic" in data:
            intrinsic = data["intrinsic"]
            if (not isinstance(intrinsic, list) or len(intrinsic) < 2
                    or not all(isinstance(row, list) and len(row) >= 3 for row in intrinsic[:2])):
                fail("intrinsic", "must be a matrix whose first two rows have at least 3 entries")
            center = (intrinsic[0][2], intrinsic[1][2])
            if not all(_is_finite_number(c) for c in center):
                fail("intrinsic", "must hold the image centre as finite numbers at [0][2] and [1][2]")
            if "image_center" in data and data["image_center"] != list(center):
                fail("image_center", f"{data['image_center']} disagrees with 'intrinsic' ({list(center)})")
        elif "image_center" in data:  # the UnrealEgo / EgoRear variant: [u, v], same convention
            center = numbers("image_center", 2)
            if len(center) != 2:
                fail("image_center", f"must be [u, v], got {center}")
        else:
            fail("intrinsic", "is missing (and there is no 'image_center' either)")

        if "imageCircleRadius" not in data:
            fail("imageCircleRadius", "is missing")
        radius = data["imageCircleRadius"]
        if not _is_finite_number(radius) or radius <= 0:
            fail("imageCircleRadius", f"must be a positive number, got {radius!r}")

        poly_c2w = numbers("polynomialC2W", 1)
        poly_w2c = numbers("polynomialW2C", 2)

        try:
            return cls(size[0], size[1], center, radius, poly_c2w, poly_w2c, name=data.get("name", ""))
        except CalibrationError as err:
            centre_field = "intrinsic" if "intrinsic" in data else "image_center"
            fields = {"width": "size", "height": "size", "cx": centre_field, "cy": centre_field,
                      "image_circle_radius": "imageCircleRadius", "poly_c2w": "polynomialC2W",
                      "poly_w2c": "polynomialW2C"}
            fail(fields[err.parameter], err.problem)

    def _find_max_angle(self):
        if abs(self._axis_offset) > 0.5:
            raise parameter_error(
                "poly_w2c", f"puts the optical axis {self._axis_offset:.3g} px off the centre (expected about 0)")
        if self._rho_alpha[1] <= 0:
            raise parameter_error("poly_w2c", "does not increase away from the optical axis")
        angles = np.linspace(0.0, math.pi, 20001)
        radii = self._rho(angles, NUMPY_OPS)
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
            if self._rho(np.array(mid), NUMPY_OPS) < self.image_circle_radius:
                lo_angle = mid
            else:
                hi_angle = mid
        return max(float(lo_angle), rim_angle)

    # ----------------------------------------------------------------------------- formulas

    def _rho(self, alpha, ops):
        return _polyval(alpha, self._rho_alpha) - self._axis_offset * ops.exp(-alpha / _AXIS_FADE_ANGLE)

    def _project(self, p, ops):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        n = ops.sqrt(ops.clamp(x * x + y * y, lo=MIN_AXIS_DISTANCE ** 2))
        alpha = ops.atan2(n, z)
        scale = self._rho(ops.clamp(alpha, hi=self.max_angle), ops) / n
        uv = ops.stack([self.cx + x * scale, self.cy + y * scale])
        return uv, (alpha <= self.max_angle) & (x * x + y * y + z * z > 0)

    def _rays(self, q, ops):
        x, y = q[..., 0] - self.cx, q[..., 1] - self.cy
        ray = ops.stack([x, y, -_polyval(ops.hypot(x, y), self.poly_c2w)])
        return ray / ops.norm(ray)

    def _inside_circle(self, q, ops):
        return ops.hypot(q[..., 0] - self.cx, q[..., 1] - self.cy) <= self.image_circle_radius  # NaN: False

    def _parameters(self):
        return {"image_circle_radius_px": self.image_circle_radius, "polynomialC2W": self.poly_c2w,
                "polynomialW2C": self.poly_w2c}

    def __repr__(self):
        return (f"FisheyeCamera({self.name!r}, {self.width}x{self.height}, centre=({self.cx:.2f}, "
                f"{self.cy:.2f}), circle={self.image_circle_radius:g} px, "
                f"max_angle={math.degrees(self.max_angle):.2f} deg)")


def _is_finite_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def __getattr__(name):
    # load_camera lives in calibration_files, which imports this module: fetching it on first use
    # instead of at import time keeps ``from ego_msgs_py.fisheye import load_camera`` free of a cycle.
    if name == "load_camera":
        from .calibration_files import load_camera
        return load_camera
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

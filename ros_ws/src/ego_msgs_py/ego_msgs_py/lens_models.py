"""Lens models beyond OCamCalib: Kannala-Brandt, Double Sphere and the extended unified model.

Conventions as in :mod:`ego_msgs_py.camera_model` (x right, y down, z forward; pixel centres at
integer coordinates). All three are radial in the normalised image coordinates
m = ((u - cx) / fx, (v - cy) / fy): |m| depends on the off-axis angle theta alone and rises with
it up to ``max_angle``. So the valid pixels are those with |m| <= |m|(max_angle) (an ellipse in
pixels when fx != fy), and ``image_circle_radius`` is that radius along the shorter focal axis,
|m|(max_angle) * min(fx, fy); it is infinite where the model sends max_angle to infinity.

Kannala-Brandt (OpenCV ``cv2.fisheye``, ROS ``equidistant``, Kalibr ``pinhole-equi``)
    theta = atan2(r, z), r = sqrt(x^2 + y^2),
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), |m| = theta_d.
    theta may pass 90 deg (z < 0) for lenses of 190-200 deg. ``max_angle`` is the given one, else
    the smaller of pi and the first angle where theta_d stops increasing. Unprojection solves
    theta_d(theta) = |m| by Newton's method, safeguarded by bisection on [0, max_angle].

Double Sphere (Usenko, Demmel, Cremers 2018; Kalibr ``ds``, intrinsics [xi, alpha, fu, fv, cu, cv])
    d1 = |p|, d2 = sqrt(x^2 + y^2 + (xi d1 + z)^2), m = (x, y) / (alpha d2 + (1 - alpha)(xi d1 + z)).
    Projection is valid for z > -w2 d1 with w1 = alpha / (1 - alpha) (alpha <= 0.5) or
    (1 - alpha) / alpha, w2 = (w1 + xi) / sqrt(2 w1 xi + xi^2 + 1); unprojection
    mz = (1 - alpha^2 r^2) / (alpha sqrt(1 - (2 alpha - 1) r^2) + 1 - alpha),
    ray = (mz xi + sqrt(mz^2 + (1 - xi^2) r^2)) / (mz^2 + r^2) (mx, my, mz) - (0, 0, xi),
    valid for r^2 <= 1 / (2 alpha - 1) when alpha > 0.5. ``max_angle`` is acos(-w2), or the angle
    of the unprojection's fold radius 1 / sqrt(2 alpha - 1) where that comes first (large alpha
    with negative xi). The paper's w2 bound lies slightly inside the fold for usual parameters,
    so a thin ring of pixels that unproject is still marked invalid: we follow the paper.

Extended unified model (Khomutenko, Garcia, Martinet 2016; Kalibr ``eucm``, [alpha, beta, fu, fv, cu, cv])
    d = sqrt(beta (x^2 + y^2) + z^2), m = (x, y) / (alpha d + (1 - alpha) z); valid for z > -w d
    with w = alpha / (1 - alpha) (alpha <= 0.5) or (1 - alpha) / alpha, which is the angle
    atan2(sqrt(1 - w^2) / sqrt(beta), -w). Unprojection
    mz = (1 - beta alpha^2 r^2) / (alpha sqrt(1 - (2 alpha - 1) beta r^2) + 1 - alpha), ray along
    (mx, my, mz), valid for r^2 <= 1 / (beta (2 alpha - 1)) when alpha > 0.5.

Kalibr's ``omni`` (Mei) model is not here: its tangential distortion breaks the radial symmetry
that the valid region, ``max_angle`` and the image circle of these models rest on.

Numerics: distances from the axis are clamped to 1e-12 before dividing, as in
:mod:`ego_msgs_py.fisheye`, so values and gradients are finite on the optical axis; radicands are
clamped to >= 1e-24 so square roots keep finite gradients at the fold (this moves only pixels
within 1e-24 of the rim, relatively). Points beyond the valid region still project to finite
pixels and pixels beyond it unproject to the rim's rays; the masks say not to trust them.
"""

import math

import numpy as np

from .camera_model import (MIN_AXIS_DISTANCE, NUMPY_OPS, CalibrationError, CameraModel, finite_number,
                           parameter_error, positive_number)

_MIN_RADICAND = MIN_AXIS_DISTANCE ** 2
# Unprojection starts Newton from a table of theta_d at _TABLE_SIZE angles (the start is within
# ~1e-6 rad); _NEWTON_STEPS then reach the last bit, even at the monotonic limit, where
# theta_d' -> 0 slows Newton down to one bit a step.
_TABLE_SIZE = 1025
_NEWTON_STEPS = 12
_MIN_SLOPE = 1e-12


class _RadialLens(CameraModel):
    """A lens whose normalised image radius |m| depends only on the off-axis angle."""

    def __init__(self, width, height, fx, fy, cx, cy, name):
        super().__init__(width, height, cx, cy, name)
        self.fx = positive_number(fx, "fx")
        self.fy = positive_number(fy, "fy")

    def _set_valid_radius(self, radius):
        """|m| at ``max_angle``: the rim of the valid region (set once max_angle is known)."""
        self._valid_radius = float(radius)
        self.image_circle_radius = self._valid_radius * min(self.fx, self.fy)

    def _normalised(self, q):
        return (q[..., 0] - self.cx) / self.fx, (q[..., 1] - self.cy) / self.fy

    def _inside_circle(self, q, ops):
        mx, my = self._normalised(q)
        return ops.hypot(mx, my) <= self._valid_radius  # NaN compares False

    def _onto_rim(self, mx, my, ops):
        """Normalised coordinates with those beyond the valid region moved radially onto its rim."""
        if not math.isfinite(self._valid_radius):
            return mx, my
        limit = self._valid_radius ** 2
        shrink = ops.sqrt(limit / ops.clamp(mx * mx + my * my, lo=limit))
        return mx * shrink, my * shrink

    def _off_axis(self, x, y, z, ops):
        return ops.atan2(ops.hypot(x, y), z)


class KannalaBrandtCamera(_RadialLens):
    """OpenCV's fisheye model: theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8), |m| = theta_d."""

    model = "kannala_brandt"

    def __init__(self, width, height, fx, fy, cx, cy, k=(0.0, 0.0, 0.0, 0.0), max_angle=None, name=""):
        super().__init__(width, height, fx, fy, cx, cy, name)
        try:
            coefficients = tuple(k)
        except TypeError:
            raise parameter_error("k", f"must hold 4 numbers (k1..k4), got {k!r}") from None
        if len(coefficients) != 4:
            raise parameter_error("k", f"must hold 4 numbers (k1..k4), got {len(coefficients)}")
        self.k = tuple(finite_number(c, "k") for c in coefficients)
        monotonic = self._monotonic_limit()
        if max_angle is None:
            self.max_angle = monotonic
        else:
            self.max_angle = positive_number(max_angle, "max_angle")
            if self.max_angle > monotonic * (1 + 1e-12):
                raise parameter_error(
                    "max_angle", f"must be at most {math.degrees(monotonic):.3f} deg (where theta_d stops "
                    f"increasing, or 180 deg), got {math.degrees(self.max_angle):.3f} deg")
        self._set_valid_radius(self._theta_d(self.max_angle))
        self._table_theta = np.linspace(0.0, self.max_angle, _TABLE_SIZE)
        self._table_theta_d = self._theta_d(self._table_theta)

    def _theta_d(self, theta):
        k1, k2, k3, k4 = self.k
        t2 = theta * theta
        return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def _theta_d_slope(self, theta):
        k1, k2, k3, k4 = self.k
        t2 = theta * theta
        return 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))

    def _monotonic_limit(self):
        """The smaller of pi and the first angle where d theta_d / d theta reaches 0."""
        angles = np.linspace(0.0, math.pi, 20001)
        falling = np.nonzero(self._theta_d_slope(angles) <= 0)[0]
        if len(falling) == 0:
            return math.pi
        lo, hi = float(angles[falling[0] - 1]), float(angles[falling[0]])
        for _ in range(60):  # bisection for the slope's first zero
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self._theta_d_slope(mid) > 0 else (lo, mid)
        return lo

    def _project(self, p, ops):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        r = ops.sqrt(ops.clamp(x * x + y * y, lo=MIN_AXIS_DISTANCE ** 2))
        theta = ops.atan2(r, z)
        scale = self._theta_d(ops.clamp(theta, hi=self.max_angle)) / r
        uv = ops.stack([self.cx + self.fx * x * scale, self.cy + self.fy * y * scale])
        return uv, (theta <= self.max_angle) & (x * x + y * y + z * z > 0)

    def _rays(self, q, ops):
        mx, my = self._normalised(q)
        theta_d = ops.sqrt(ops.clamp(mx * mx + my * my, lo=MIN_AXIS_DISTANCE ** 2))
        theta = self._solve_theta(ops.clamp(theta_d, hi=self._valid_radius), ops)
        along = ops.sin(theta) / theta_d
        return ops.stack([mx * along, my * along, ops.cos(theta)])

    def _solve_theta(self, target, ops):
        """theta in [0, max_angle] with theta_d(theta) = target, for target in [0, theta_d(max_angle)].

        A table of theta_d brackets the root and interpolates a start; Newton steps follow,
        bisecting whenever one would leave the bracket. The last Newton step, outside no_grad,
        gives the gradient of the implicit function (1 / theta_d')."""
        with ops.no_grad():
            goal = ops.detach(target)
            index = ops.clamp(ops.searchsorted(self._table_theta_d, goal), lo=1, hi=len(self._table_theta) - 1)
            low, high = ops.lookup(self._table_theta, index - 1), ops.lookup(self._table_theta, index)
            low_d, high_d = ops.lookup(self._table_theta_d, index - 1), ops.lookup(self._table_theta_d, index)
            theta = low + (goal - low_d) / ops.clamp(high_d - low_d, lo=_MIN_SLOPE) * (high - low)
            for _ in range(_NEWTON_STEPS):
                excess = self._theta_d(theta) - goal
                low = ops.where(excess < 0, theta, low)
                high = ops.where(excess > 0, theta, high)
                step = theta - excess / ops.clamp(self._theta_d_slope(theta), lo=_MIN_SLOPE)
                theta = ops.where((step >= low) & (step <= high), step, 0.5 * (low + high))
        return theta - (self._theta_d(theta) - target) / ops.clamp(self._theta_d_slope(theta), lo=_MIN_SLOPE)

    def _parameters(self):
        return {"fx": self.fx, "fy": self.fy, "k": self.k, "max_angle": self.max_angle}


class DoubleSphereCamera(_RadialLens):
    """The Double Sphere model (Usenko et al. 2018) with the paper's closed forms and validity."""

    model = "double_sphere"

    def __init__(self, width, height, fx, fy, cx, cy, xi, alpha, name=""):
        super().__init__(width, height, fx, fy, cx, cy, name)
        self.xi = finite_number(xi, "xi")
        self.alpha = finite_number(alpha, "alpha")
        if not -1.0 < self.xi <= 1.0:
            raise parameter_error("xi", f"must lie in (-1, 1], got {xi!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise parameter_error("alpha", f"must lie in [0, 1], got {alpha!r}")
        a = self.alpha
        w1 = a / (1.0 - a) if a <= 0.5 else (1.0 - a) / a
        self._w2 = (w1 + self.xi) / math.sqrt(2.0 * w1 * self.xi + self.xi ** 2 + 1.0)
        self.max_angle = math.acos(min(1.0, max(-1.0, -self._w2)))
        if a > 0.5:
            fold = 1.0 / math.sqrt(2.0 * a - 1.0)
            fold_ray = self._lift(np.array(fold), np.array(0.0), NUMPY_OPS)
            self.max_angle = min(self.max_angle, float(self.off_axis_angle(fold_ray)))
        s, c = math.sin(self.max_angle), math.cos(self.max_angle)
        zs = self.xi + c
        den = a * math.hypot(s, zs) + (1.0 - a) * zs
        self._set_valid_radius(s / den if den > MIN_AXIS_DISTANCE else math.inf)

    def _project(self, p, ops):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        d1 = ops.sqrt(ops.clamp(x * x + y * y + z * z, lo=MIN_AXIS_DISTANCE ** 2))
        zs = self.xi * d1 + z
        d2 = ops.sqrt(ops.clamp(x * x + y * y + zs * zs, lo=_MIN_RADICAND))
        den = ops.clamp(self.alpha * d2 + (1.0 - self.alpha) * zs, lo=MIN_AXIS_DISTANCE * d1)
        uv = ops.stack([self.cx + self.fx * x / den, self.cy + self.fy * y / den])
        valid = ((z > -self._w2 * d1) & (self._off_axis(x, y, z, ops) <= self.max_angle)
                 & (x * x + y * y + z * z > 0))
        return uv, valid

    def _rays(self, q, ops):
        return self._lift(*self._onto_rim(*self._normalised(q), ops), ops)

    def _lift(self, mx, my, ops):
        """The paper's unprojection of normalised coordinates to a unit ray."""
        r2 = mx * mx + my * my
        a, xi = self.alpha, self.xi
        mz = (1.0 - a * a * r2) / (a * ops.sqrt(ops.clamp(1.0 - (2.0 * a - 1.0) * r2, lo=_MIN_RADICAND)) + 1.0 - a)
        scale = (mz * xi + ops.sqrt(ops.clamp(mz * mz + (1.0 - xi * xi) * r2, lo=_MIN_RADICAND))) / (mz * mz + r2)
        ray = ops.stack([scale * mx, scale * my, scale * mz - xi])
        return ray / ops.norm(ray)

    def _parameters(self):
        return {"fx": self.fx, "fy": self.fy, "xi": self.xi, "alpha": self.alpha}


class ExtendedUnifiedCamera(_RadialLens):
    """The extended unified camera model, EUCM (Khomutenko et al. 2016), with its validity."""

    model = "eucm"

    def __init__(self, width, height, fx, fy, cx, cy, alpha, beta, name=""):
        super().__init__(width, height, fx, fy, cx, cy, name)
        self.alpha = finite_number(alpha, "alpha")
        self.beta = positive_number(beta, "beta")
        if not 0.0 <= self.alpha <= 1.0:
            raise parameter_error("alpha", f"must lie in [0, 1], got {alpha!r}")
        a = self.alpha
        self._w = a / (1.0 - a) if a <= 0.5 else (1.0 - a) / a
        self.max_angle = math.atan2(math.sqrt(1.0 - self._w ** 2) / math.sqrt(self.beta), -self._w)
        # At max_angle the projection folds (alpha > 0.5, at the unprojection's own limit) or runs
        # off to infinity (alpha <= 0.5).
        self._set_valid_radius(1.0 / math.sqrt(self.beta * (2.0 * a - 1.0)) if a > 0.5 else math.inf)

    def _project(self, p, ops):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        d = ops.sqrt(ops.clamp(self.beta * (x * x + y * y) + z * z, lo=MIN_AXIS_DISTANCE ** 2))
        den = ops.clamp(self.alpha * d + (1.0 - self.alpha) * z, lo=MIN_AXIS_DISTANCE * d)
        uv = ops.stack([self.cx + self.fx * x / den, self.cy + self.fy * y / den])
        valid = ((z > -self._w * d) & (self._off_axis(x, y, z, ops) <= self.max_angle)
                 & (x * x + y * y + z * z > 0))
        return uv, valid

    def _rays(self, q, ops):
        mx, my = self._onto_rim(*self._normalised(q), ops)
        r2 = mx * mx + my * my
        a, b = self.alpha, self.beta
        mz = (1.0 - b * a * a * r2) / (a * ops.sqrt(ops.clamp(1.0 - (2.0 * a - 1.0) * b * r2, lo=_MIN_RADICAND))
                                       + 1.0 - a)
        ray = ops.stack([mx, my, mz])
        return ray / ops.norm(ray)

    def _parameters(self):
        return {"fx": self.fx, "fy": self.fy, "alpha": self.alpha, "beta": self.beta}


def kannala_brandt_fit(camera, max_angle=None):
    """The Kannala-Brandt camera closest to ``camera``, and its worst radial error in px.

    Same size, centre and name; the focal and k1..k4 minimise the squared radius error in px
    over off-axis angles sampled evenly in (0, max_angle] (default: the camera's own
    ``max_angle``), and the result's ``max_angle`` is that range. fx = fy unless ``camera`` has
    two focals, whose ratio is kept. It is how a lens of another model goes out as a ROS
    CameraInfo ``equidistant`` calibration. Returns (camera, worst error in px over the range).
    """
    limit = camera.max_angle if max_angle is None else positive_number(max_angle, "max_angle")
    if limit > camera.max_angle:
        raise parameter_error("max_angle", f"must be at most the camera's own {math.degrees(camera.max_angle):.3f} "
                                           f"deg, got {math.degrees(limit):.3f} deg")

    def source_radius(theta):
        directions = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=-1)
        return camera.project(directions)[:, 0] - camera.cx

    theta = np.linspace(0.0, limit, 2001)[1:]
    powers = theta[:, None] ** np.array([1, 3, 5, 7, 9])
    coefficients = np.linalg.lstsq(powers, source_radius(theta), rcond=None)[0]
    fx = float(coefficients[0])
    fy = fx * camera.fy / camera.fx if hasattr(camera, "fy") else fx
    try:
        fitted = KannalaBrandtCamera(camera.width, camera.height, fx, fy, camera.cx, camera.cy,
                                     tuple(coefficients[1:] / fx), max_angle=limit, name=camera.name)
    except CalibrationError as err:
        raise CalibrationError(f"no Kannala-Brandt fit of {camera!r} up to {math.degrees(limit):.2f} deg: {err}",
                               parameter=err.parameter) from None
    dense = np.linspace(0.0, limit, 20001)
    error = np.abs(fitted.fx * fitted._theta_d(dense) - source_radius(dense))
    return fitted, float(error.max())

"""The interface every camera model offers, and the parts the models share.

Conventions (every model)
-------------------------
- Camera frame: x right, y down, z forward along the optical axis, metres.
- Pixels: continuous (u, v) with u right and v down; integer values are pixel centres, (0, 0) the
  centre of the top-left pixel (OpenCV's convention). ``cx``, ``cy`` is the principal point.
- Off-axis angle: atan2(sqrt(x^2 + y^2), z), in [0, pi]; ``max_angle`` is the largest that projects
  validly. ``image_circle_radius`` is the radius in px about (cx, cy) of the circle inside which
  every pixel is valid (it can exceed the sensor).

Contract
--------
A model is a subclass that sets ``model`` (its short name), calls ``CameraModel.__init__``, sets
``max_angle`` and ``image_circle_radius``, and writes each formula once, for numpy and torch
alike, on float64 arrays through ``ops`` (:data:`NUMPY_OPS` or :func:`torch_ops`):

- ``_project(points (..., 3), ops)`` -> (pixels (..., 2), valid (...)): valid under the model's own
  limits and ``max_angle`` (not at the camera centre); finite pixels for every finite point.
- ``_rays(pixels (..., 2), ops)`` -> unit rays (..., 3), finite for every finite pixel (pixels
  beyond the valid region are clamped onto its rim).
- ``_inside_circle(pixels (..., 2), ops)`` -> (...) whether a pixel lies in the valid region.
- ``_parameters()`` -> {name: number or tuple} of the geometry beyond size and centre, in the
  order :meth:`describe` prints them; equality and hashing go by them.

The public methods here add the shape checks, the finite-input and on-sensor masks, and the
float64 round trip of the torch path (computed in float64, returned in the input's dtype,
gradients flowing through the casts).
"""

import abc
import contextlib
import functools
import math
from types import SimpleNamespace

import numpy as np

# Distances from the optical axis (m, or normalised image units) are clamped to this before a
# division, so values and gradients stay finite on the axis itself.
MIN_AXIS_DISTANCE = 1e-12


class CalibrationError(ValueError):
    """A calibration file, dict or set of camera parameters is missing a field or has a malformed one.

    When a camera model's constructor raises it, ``parameter`` names the argument at fault and
    ``problem`` says what is wrong with it, so a loader can name the file's field instead.
    """

    def __init__(self, message, parameter=None, problem=None):
        super().__init__(message)
        self.parameter = parameter
        self.problem = problem


def parameter_error(parameter, problem):
    return CalibrationError(f"{parameter} {problem}", parameter=parameter, problem=problem)


def finite_number(value, parameter):
    """``value`` as a float, or a CalibrationError naming ``parameter``."""
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if not number or not math.isfinite(value):
        raise parameter_error(parameter, f"must be a finite number, got {value!r}")
    return float(value)


def positive_number(value, parameter):
    number = finite_number(value, parameter)
    if number <= 0:
        raise parameter_error(parameter, f"must be positive, got {value!r}")
    return number


def _whole_pixels(value, parameter):
    number = finite_number(value, parameter)
    if number <= 0 or not number.is_integer():
        raise parameter_error(parameter, f"must be a positive whole number of pixels, got {value!r}")
    return int(number)


# The array functions the model formulas call, numpy flavour; torch_ops() has the same names.
NUMPY_OPS = SimpleNamespace(
    sqrt=np.sqrt, exp=np.exp, sin=np.sin, cos=np.cos, atan2=np.arctan2, hypot=np.hypot, where=np.where,
    clamp=lambda x, lo=None, hi=None: np.clip(x, lo, hi),
    stack=lambda arrays: np.stack(arrays, axis=-1),
    norm=lambda a: np.linalg.norm(a, axis=-1, keepdims=True),
    # Look-up tables are numpy arrays in either flavour.
    searchsorted=lambda table, x: np.searchsorted(table, x),
    lookup=lambda table, index: table[index],
    no_grad=contextlib.nullcontext,
    detach=lambda a: a,
)


@functools.cache
def torch_ops():
    """The torch counterpart of :data:`NUMPY_OPS` (torch is imported only when first needed)."""
    import torch

    return SimpleNamespace(
        sqrt=torch.sqrt, exp=torch.exp, sin=torch.sin, cos=torch.cos, atan2=torch.atan2, where=torch.where,
        # hypot's own gradient is 0/0 at the origin; this one's is finite there.
        hypot=lambda x, y: torch.sqrt(torch.clamp(x * x + y * y, min=MIN_AXIS_DISTANCE ** 2)),
        clamp=lambda x, lo=None, hi=None: torch.clamp(x, min=lo, max=hi),
        stack=lambda arrays: torch.stack(arrays, dim=-1),
        norm=lambda a: torch.linalg.vector_norm(a, dim=-1, keepdim=True),
        searchsorted=lambda table, x: torch.searchsorted(torch.as_tensor(table, device=x.device), x.contiguous()),
        lookup=lambda table, index: torch.as_tensor(table, device=index.device)[index],
        no_grad=torch.no_grad,
        detach=lambda a: a.detach(),
    )


def _checked(array, last, what):
    a = np.asarray(array, dtype=np.float64)
    if a.shape[-1:] != (last,):
        raise ValueError(f"{what} must have shape (..., {last}), got {a.shape}")
    return a


class CameraModel(abc.ABC):
    """What every camera model shares: size, principal point, masks, torch wrappers, equality."""

    model = ""

    def __init__(self, width, height, cx, cy, name=""):
        self.width = _whole_pixels(width, "width")
        self.height = _whole_pixels(height, "height")
        self.cx = finite_number(cx, "cx")
        self.cy = finite_number(cy, "cy")
        self.name = name

    # ----------------------------------------------------------------------------- the model's formulas

    @abc.abstractmethod
    def _project(self, points, ops):
        """Float64 points (..., 3) -> (pixels (..., 2), valid (...)); see the module docstring."""

    @abc.abstractmethod
    def _rays(self, pixels, ops):
        """Float64 pixels (..., 2) -> unit rays (..., 3), finite everywhere."""

    @abc.abstractmethod
    def _inside_circle(self, pixels, ops):
        """Float64 pixels (..., 2) -> whether each lies in the model's valid region."""

    @abc.abstractmethod
    def _parameters(self):
        """{name: number or tuple of numbers}: the geometry beyond size and centre."""

    # ----------------------------------------------------------------------------- numpy

    def project(self, points, return_mask=False, in_image=False):
        """Camera-frame points (..., 3) in metres -> pixels (..., 2); optionally a validity mask.

        The mask holds where the model's limits and ``max_angle`` allow the point and it is
        finite; with ``in_image`` also where its pixel lies on the sensor.
        """
        p = _checked(points, 3, "points")
        uv, valid = self._project(p, NUMPY_OPS)
        if not return_mask:
            return uv
        valid = valid & np.isfinite(p).all(axis=-1)
        if in_image:
            valid = valid & self.inside_image(uv)
        return uv, valid

    def rays(self, uv):
        """Pixels (..., 2) -> unit viewing rays (..., 3) in the camera frame."""
        return self._rays(_checked(uv, 2, "pixels"), NUMPY_OPS)

    def unproject(self, uv, distance, return_mask=False, in_image=False):
        """Pixels (..., 2) and Euclidean distances (...) in metres -> camera-frame points (..., 3).

        The mask holds where the pixel is :meth:`inside_circle` and the distance finite; with
        ``in_image`` also where the pixel lies on the sensor.
        """
        q = _checked(uv, 2, "pixels")
        d = np.asarray(distance, dtype=np.float64)
        points = self.rays(q) * d[..., None]
        if not return_mask:
            return points
        valid = self.inside_circle(q) & np.isfinite(d)
        if in_image:
            valid = valid & self.inside_image(q)
        return points, valid

    def inside_circle(self, uv):
        """Whether pixels (..., 2) lie in the model's valid region (the image circle)."""
        return self._inside_circle(np.asarray(uv, dtype=np.float64), NUMPY_OPS)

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

    def project_torch(self, points):
        """Differentiable :meth:`project`: tensor (..., 3) -> (pixels (..., 2), valid mask (...)).

        Computed in float64 whatever the input dtype (float32 loses 0.1 px in the high-degree
        polynomials) and returned in the input's dtype; gradients flow through the casts.
        """
        import torch

        p = points.to(torch.float64)
        uv, valid = self._project(p, torch_ops())
        with torch.no_grad():
            valid = valid & torch.isfinite(p).all(-1)
        return uv.to(points.dtype), valid

    def unproject_torch(self, uv, distance):
        """Differentiable :meth:`unproject`: tensors (..., 2), (...) -> (points (..., 3), valid (...)).

        Computed in float64 like :meth:`project_torch`, returned in the pixels' dtype.
        """
        import torch

        q = uv.to(torch.float64)
        ops = torch_ops()
        points = self._rays(q, ops) * distance[..., None]
        with torch.no_grad():
            valid = self._inside_circle(q, ops) & torch.isfinite(distance)
        return points.to(uv.dtype), valid

    # ----------------------------------------------------------------------------- identity

    @property
    def key(self):
        """(model, width, height, cx, cy, parameters...): equal keys mean the same geometry."""
        return (self.model, self.width, self.height, self.cx, self.cy, *self._parameters().values())

    def __eq__(self, other):
        if not isinstance(other, CameraModel):
            return NotImplemented
        return self.key == other.key

    def __hash__(self):
        return hash(self.key)

    def describe(self):
        """The model's parameters as a dict of plain numbers and lists, for printing."""
        parameters = {name: list(value) if isinstance(value, tuple) else value
                      for name, value in self._parameters().items()}
        return {
            "model": self.model,
            "name": self.name,
            "size": [self.width, self.height],
            "centre": [self.cx, self.cy],
            **parameters,
            "image_circle_radius_px": self.image_circle_radius,
            "field_of_view_deg": 2.0 * math.degrees(self.max_angle),
        }

    def __repr__(self):
        parameters = ", ".join(f"{name}={value!r}" for name, value in self._parameters().items()
                               if name != "max_angle")  # printed in degrees below
        return (f"{type(self).__name__}({self.name!r}, {self.width}x{self.height}, centre=({self.cx:.2f}, "
                f"{self.cy:.2f}), {parameters}, max_angle={math.degrees(self.max_angle):.2f} deg)")

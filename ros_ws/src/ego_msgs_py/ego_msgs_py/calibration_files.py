"""Camera calibrations in the forms found in the wild: one loader, and writers for ROS and Kalibr.

:func:`load_camera` tells the form by the file's content (its extension does not matter):

- OCamCalib JSON (:meth:`FisheyeCamera.from_dict`), with the centre in ``intrinsic`` or, in the
  UnrealEgo / EgoRear variant, in ``image_center`` [u, v].
- The OCamCalib MATLAB toolbox's ``calib_results.txt``: '#' comment lines and blank lines, then in
  order ``ss`` (the C2W polynomial, "LENGTH a0 a1 ..."), ``invpol`` (the W2C polynomial, "LENGTH
  b0 b1 ..."), the centre "ROW COLUMN", the affine "c d e" (ignored, as for the JSON) and the
  image size "HEIGHT WIDTH". The file has no image circle; see :func:`_ocamcalib_txt`.
- ROS CameraInfo YAML as camera_calibration / camera_info_manager write it, distortion model
  ``equidistant`` (or ``fisheye``) -> :class:`KannalaBrandtCamera`; rectification and projection
  matrices are ignored.
- Kalibr camchain YAML (``cam0:`` ...; further cameras are ignored) or a Kalibr camera YAML whose
  top level is that camera's mapping: ``pinhole`` + ``equidistant`` -> KannalaBrandtCamera,
  ``ds`` -> DoubleSphereCamera, ``eucm`` -> ExtendedUnifiedCamera.

Every form's principal point is used as given: all of them use OpenCV's convention of integer
pixel coordinates at pixel centres, as this project does.

Every problem is one CalibrationError line naming the file, the form it was read as and the
field: ``calibration file cam.yaml (ROS CameraInfo YAML): field 'distortion_coefficients' must
hold 4 numbers (k1..k4) for equidistant, got 5``.
"""

import json
import math
import re
from pathlib import Path

import numpy as np
import yaml

from .camera_model import CalibrationError
from .fisheye import FisheyeCamera
from .lens_models import DoubleSphereCamera, ExtendedUnifiedCamera, KannalaBrandtCamera, kannala_brandt_fit

OCAMCALIB_TXT = "OCamCalib calib_results.txt"
EQUIDISTANT_NAMES = ("equidistant", "fisheye")  # ROS's name, and the one some drivers write


def load_camera(path):
    """The camera of a calibration file in any form this module reads (see the module docstring)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise CalibrationError(f"calibration file {path}: cannot read ({err.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise CalibrationError(f"calibration file {path}: not a text file (byte {err.start} is not UTF-8), "
                               "so neither JSON, YAML nor calib_results.txt") from None
    return camera_from_text(text, path)


def camera_from_text(text, path):
    """The camera of a calibration file's text (a model's training record keeps it), ``path``
    naming it in errors."""
    if not text.strip():
        raise CalibrationError(f"calibration file {path}: is empty")

    if text.lstrip().startswith(("{", "[")):
        try:
            data, syntax = json.loads(text), "JSON"
        except json.JSONDecodeError as err:
            data, syntax = _yaml_or_none(text), "YAML"  # a YAML flow mapping also starts with '{'
            if not isinstance(data, dict):
                raise CalibrationError(
                    f"calibration file {path}: not valid JSON (line {err.lineno}: {err.msg})") from None
    elif _looks_like_ocamcalib_txt(text):
        return _ocamcalib_txt(text, path)
    else:
        try:
            data, syntax = yaml.safe_load(text), "YAML"
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f"line {mark.line + 1}: " if mark is not None else ""
            problem = getattr(err, "problem", None) or str(err).splitlines()[0]
            raise CalibrationError(f"calibration file {path}: not valid YAML ({where}{problem})") from None
    return _from_mapping(data, syntax, path)


def _yaml_or_none(text):
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return None


def _from_mapping(data, syntax, path):
    if isinstance(data, dict):
        keys = set(map(str, data))
        if keys & {"polynomialW2C", "polynomialC2W", "imageCircleRadius", "intrinsic"}:
            return FisheyeCamera.from_dict(data, source=f"{path} (OCamCalib {syntax})")
        if keys & {"camera_matrix", "distortion_coefficients", "distortion_model"} and "camera_model" not in keys:
            return _camera_info(data, _Fields(path, f"ROS CameraInfo {syntax}"))
        if "camera_model" in keys:
            return _kalibr_camera(data, _Fields(path, f"Kalibr camera {syntax}"), path.stem)
        if any(re.fullmatch(r"cam\d+", key) for key in keys):
            fields = _Fields(path, f"Kalibr camchain {syntax}")
            # A camchain may hold several cameras; the project has one, cam0.
            camera = fields.require(data, "cam0")
            if not isinstance(camera, dict):
                fields.fail("cam0", f"must be a mapping of the camera's fields, got {camera!r}")
            return _kalibr_camera(camera, fields.within("cam0"), path.stem)
        found = f"top-level keys {', '.join(sorted(keys)[:8])}" if keys else "an empty mapping"
    else:
        found = f"a {type(data).__name__} at the top"
    raise CalibrationError(
        f"calibration file {path}: not a calibration this project reads ({syntax} with {found}; expected "
        "OCamCalib JSON or calib_results.txt, ROS CameraInfo YAML, or Kalibr camchain / camera YAML)")


class _Fields:
    """Reads a file's fields, raising one-line errors that name the file, its form and the field."""

    def __init__(self, path, form, prefix=""):
        self.path, self.form, self.prefix = path, form, prefix

    def within(self, key):
        return _Fields(self.path, self.form, f"{self.prefix}{key}.")

    def fail(self, field, problem):
        raise CalibrationError(f"calibration file {self.path} ({self.form}): field '{self.prefix}{field}' {problem}")

    def fail_from(self, err, field_of_parameter):
        """Re-raise a camera constructor's error under the file's field holding that parameter."""
        self.fail(field_of_parameter[err.parameter], _problem(err, field_of_parameter))

    def require(self, data, field):
        if field not in data:
            self.fail(field, "is missing")
        return data[field]

    def numbers(self, data, field, count=None, what=""):
        value = self.require(data, field)
        if not isinstance(value, list) or not all(_is_finite_number(v) for v in value):
            self.fail(field, f"must be a list of finite numbers{what and ' ' + what}, got {value!r}")
        if count is not None and len(value) != count:
            self.fail(field, f"must hold {count} numbers{what and ' ' + what}, got {len(value)}")
        return [float(v) for v in value]

    def whole(self, data, field):
        value = self.require(data, field)
        if not _is_finite_number(value) or value <= 0 or not float(value).is_integer():
            self.fail(field, f"must be a positive whole number of pixels, got {value!r}")
        return int(value)

    def text(self, data, field):
        value = self.require(data, field)
        if not isinstance(value, str):
            self.fail(field, f"must be a name, got {value!r}")
        return value


def _problem(err, field_of_parameter):
    """A constructor error's problem, prefixed by its parameter where that one's field holds several."""
    field = field_of_parameter[err.parameter]
    shared = sum(other == field for other in field_of_parameter.values()) > 1
    return f"({err.parameter}) {err.problem}" if shared else err.problem


def _is_finite_number(value):
    return (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            and math.isfinite(value))


# --------------------------------------------------------------------------------- calib_results.txt

def _data_lines(text):
    """(line number, tokens) of each line that is neither blank nor a '#' comment."""
    return [(number, line.split()) for number, line in enumerate(text.splitlines(), start=1)
            if line.strip() and not line.lstrip().startswith("#")]


def _is_number_token(token):
    try:
        float(token)
    except ValueError:
        return False
    return True


def _looks_like_ocamcalib_txt(text):
    lines = _data_lines(text)
    return bool(lines) and all(_is_number_token(tokens[0]) for _, tokens in lines)


def _ocamcalib_txt(text, path):
    """An OCamCalib toolbox export.

    The toolbox writes the centre as "row column" with 1 already subtracted from its MATLAB
    (1-based) values, under the header "starting from 0 (C convention)": that is our 0-based
    pixel-centre convention, so the numbers are used as they stand, swapped to (u, v).

    The file has no image circle radius. The toolbox fits ``invpol`` out to the image's half
    diagonal, so the whole sensor is calibrated: the radius is the distance from the centre to the
    farthest pixel centre of the sensor, clipped to where ``invpol`` stops rising. (For a circular
    fisheye that counts the black margin outside the lens's circle as valid too; the JSON form's
    ``imageCircleRadius`` says where the lens's circle ends.)
    """
    fields = _Fields(path, OCAMCALIB_TXT)
    lines = _data_lines(text)
    order = ("ss", "invpol", "center", "affine", "image size")
    if len(lines) < len(order):
        fields.fail(order[len(lines)], f"is missing (the file has {len(lines)} data lines; expected {len(order)}: "
                                       "ss, invpol, center, affine, image size)")
    if len(lines) > len(order):
        fields.fail("image size", f"is followed by more data on line {lines[len(order)][0]}")
    values = {}
    for field, (number, tokens) in zip(order, lines):
        try:
            numbers = [float(token) for token in tokens]
        except ValueError:
            fields.fail(field, f"(line {number}) must hold only numbers, got {' '.join(tokens)!r}")
        if not all(math.isfinite(v) for v in numbers):
            fields.fail(field, f"(line {number}) must hold only finite numbers")
        values[field] = (number, numbers)

    def polynomial(field):
        number, numbers = values[field]
        length = numbers[0]
        if not length.is_integer() or length < 1:
            fields.fail(field, f"(line {number}) must start with its number of coefficients, got {length:g}")
        if len(numbers) - 1 != int(length):
            fields.fail(field, f"(line {number}) says {int(length)} coefficients but holds {len(numbers) - 1}")
        return numbers[1:]

    def pair(field, meaning):
        number, numbers = values[field]
        if len(numbers) != 2:
            fields.fail(field, f"(line {number}) must be \"{meaning}\", 2 numbers, got {len(numbers)}")
        return numbers

    poly_c2w, poly_w2c = polynomial("ss"), polynomial("invpol")
    row, column = pair("center", "row column")
    number, affine = values["affine"]
    if len(affine) != 3:
        fields.fail("affine", f"(line {number}) must be \"c d e\", 3 numbers, got {len(affine)}")
    height, width = pair("image size", "height width")
    if not (height.is_integer() and width.is_integer() and height > 0 and width > 0):
        fields.fail("image size", f"(line {values['image size'][0]}) must be positive whole pixels, "
                                  f"got {height:g} {width:g}")
    txt_fields = {"width": "image size", "height": "image size", "cx": "center", "cy": "center",
                  "poly_c2w": "ss", "poly_w2c": "invpol", "image_circle_radius": "invpol"}
    corners = np.array([[0.0, 0.0], [width - 1, 0.0], [0.0, height - 1], [width - 1, height - 1]])
    farthest = float(np.hypot(corners[:, 0] - column, corners[:, 1] - row).max())
    try:
        reach = FisheyeCamera(width, height, (column, row), farthest, poly_c2w, poly_w2c, name=path.stem)
        rim = np.array([math.sin(reach.max_angle), 0.0, math.cos(reach.max_angle)])
        radius = min(farthest, float(reach.project(rim)[0] - reach.cx))
        return FisheyeCamera(width, height, (column, row), radius, poly_c2w, poly_w2c, name=path.stem)
    except CalibrationError as err:
        fields.fail_from(err, txt_fields)


# --------------------------------------------------------------------------------- ROS CameraInfo

# Where the CameraInfo message's fields sit in camera_calibration's YAML.
_CAMERA_INFO_YAML_FIELDS = {"width": "image_width", "height": "image_height", "distortion_model": "distortion_model",
                            "d": "distortion_coefficients", "k": "camera_matrix"}
# The CameraInfo field holding each KannalaBrandtCamera argument.
_CAMERA_INFO_FIELD_OF = {"width": "width", "height": "height", "k": "d", "fx": "k", "fy": "k", "cx": "k", "cy": "k"}


def _camera_info(data, fields):
    def matrix(field):
        value = fields.require(data, field)
        if not isinstance(value, dict):
            fields.fail(field, f"must be a mapping with rows, cols and data, got {value!r}")
        numbers = fields.within(field).numbers(value, "data")
        rows, cols = value.get("rows"), value.get("cols")
        if _is_finite_number(rows) and _is_finite_number(cols) and rows * cols != len(numbers):
            fields.fail(field, f"says {rows} x {cols} but holds {len(numbers)} numbers")
        return numbers

    width, height = fields.whole(data, "image_width"), fields.whole(data, "image_height")
    model = fields.text(data, "distortion_model")
    d = matrix("distortion_coefficients") if model in EQUIDISTANT_NAMES else []
    return _equidistant_camera(width, height, model, d, matrix("camera_matrix"),
                               str(data.get("camera_name") or fields.path.stem),
                               lambda field, problem: fields.fail(_CAMERA_INFO_YAML_FIELDS[field], problem))


def _equidistant_camera(width, height, distortion_model, d, k, name, fail):
    """The KannalaBrandtCamera of CameraInfo fields; ``fail(field, problem)`` raises for a bad one."""
    if distortion_model not in EQUIDISTANT_NAMES:
        fail("distortion_model", f"is {distortion_model!r}: not a fisheye model this project reads "
                                 "(it reads 'equidistant', also spelt 'fisheye')")
    if len(d) != 4:
        fail("d", f"must hold 4 numbers (k1..k4) for equidistant, got {len(d)}")
    if len(k) != 9:
        fail("k", f"must hold the 9 numbers of a 3x3 matrix, row-major, got {len(k)}")
    fx, skew, cx, zero_10, fy, cy, zero_20, zero_21, one = k
    if fx <= 0 or fy <= 0:
        fail("k", f"must hold positive focals fx (k[0]) and fy (k[4]), got {fx:g} and {fy:g}")
    if max(abs(skew), abs(zero_10), abs(zero_20), abs(zero_21)) > 1e-9 * max(fx, fy) or abs(one - 1.0) > 1e-9:
        fail("k", f"must be [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew), got {list(k)}")
    try:
        return KannalaBrandtCamera(width, height, fx, fy, cx, cy, tuple(d), name=name)
    except CalibrationError as err:
        fail(_CAMERA_INFO_FIELD_OF[err.parameter], _problem(err, _CAMERA_INFO_FIELD_OF))


def camera_from_camera_info_fields(width, height, distortion_model, d, k, name=""):
    """The KannalaBrandtCamera of a sensor_msgs/CameraInfo's fields (``d`` [k1..k4], ``k`` 3x3
    row-major); a CalibrationError naming the field for anything else (another distortion model,
    a wrong length, a zero focal, skew)."""
    source = f"CameraInfo{f' of {name!r}' if name else ''}"

    def fail(field, problem):
        raise CalibrationError(f"{source}: field '{field}' {problem}")

    for field, values in (("d", d), ("k", k)):
        if not all(_is_finite_number(v) for v in values):
            fail(field, f"must hold only finite numbers, got {list(values)}")
    return _equidistant_camera(width, height, distortion_model, [float(v) for v in d], [float(v) for v in k],
                               name, fail)


def _as_kannala_brandt(camera):
    """``camera`` itself if Kannala-Brandt, else its least-squares Kannala-Brandt fit (approximate)."""
    if isinstance(camera, KannalaBrandtCamera):
        return camera
    return kannala_brandt_fit(camera)[0]


def camera_info_fields(camera):
    """The sensor_msgs/CameraInfo fields of a camera: width, height, distortion_model
    ("equidistant"), d [k1..k4], k (3x3), r (identity) and p (3x4), matrices row-major.

    Exact for a KannalaBrandtCamera; any other model is first fitted with
    :func:`kannala_brandt_fit` over its whole field of view, so the result is approximate
    (0.03 px at worst for the Mo2Cap2 lens)."""
    kb = _as_kannala_brandt(camera)
    return {
        "width": kb.width,
        "height": kb.height,
        "distortion_model": "equidistant",
        "d": list(kb.k),
        "k": [kb.fx, 0.0, kb.cx, 0.0, kb.fy, kb.cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [kb.fx, 0.0, kb.cx, 0.0, 0.0, kb.fy, kb.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }


def write_camera_info_yaml(camera, path):
    """Write ``camera`` as camera_calibration's CameraInfo YAML (approximate for other models than
    Kannala-Brandt, see :func:`camera_info_fields`); :func:`load_camera` reads it back."""
    info = camera_info_fields(camera)
    document = {
        "image_width": info["width"],
        "image_height": info["height"],
        "camera_name": camera.name or "camera",
        "camera_matrix": {"rows": 3, "cols": 3, "data": info["k"]},
        "distortion_model": info["distortion_model"],
        "distortion_coefficients": {"rows": 1, "cols": 4, "data": info["d"]},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": info["r"]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": info["p"]},
    }
    path = Path(path)
    path.write_text(yaml.safe_dump(document, sort_keys=False, default_flow_style=None))
    return path


# --------------------------------------------------------------------------------- Kalibr

_KALIBR_INTRINSICS = {
    "pinhole": ("[fu, fv, pu, pv]", ("fx", "fy", "cx", "cy")),
    "ds": ("[xi, alpha, fu, fv, cu, cv]", ("xi", "alpha", "fx", "fy", "cx", "cy")),
    "eucm": ("[alpha, beta, fu, fv, cu, cv]", ("alpha", "beta", "fx", "fy", "cx", "cy")),
}
_KALIBR_FIELDS = {"width": "resolution", "height": "resolution", "k": "distortion_coeffs",
                  **{p: "intrinsics" for p in ("fx", "fy", "cx", "cy", "xi", "alpha", "beta")}}


def _kalibr_camera(data, fields, name):
    model = fields.text(data, "camera_model")
    if model not in _KALIBR_INTRINSICS:
        fields.fail("camera_model", f"is {model!r}: not a camera model this project reads (pinhole with "
                                    "equidistant distortion, ds, eucm)"
                    + ("; omni (Mei) is not implemented" if model == "omni" else ""))
    layout, names = _KALIBR_INTRINSICS[model]
    intrinsics = dict(zip(names, fields.numbers(data, "intrinsics", len(names), f"{layout} for {model}")))
    width, height = fields.numbers(data, "resolution", 2, "[width, height]")
    distortion = data.get("distortion_model", "none")
    if model == "pinhole":
        if distortion != "equidistant":
            fields.fail("distortion_model", f"is {distortion!r}: not a fisheye model this project reads "
                                            "(pinhole takes 'equidistant', OpenCV's fisheye model)")
        intrinsics["k"] = tuple(fields.numbers(data, "distortion_coeffs", 4, "(k1..k4) for equidistant"))
    elif distortion != "none" or data.get("distortion_coeffs"):
        fields.fail("distortion_model", f"must be 'none' for {model}, with no distortion_coeffs, got {distortion!r}")
    model_class = {"pinhole": KannalaBrandtCamera, "ds": DoubleSphereCamera, "eucm": ExtendedUnifiedCamera}[model]
    try:
        return model_class(width, height, name=name, **intrinsics)
    except CalibrationError as err:
        fields.fail_from(err, _KALIBR_FIELDS)


def write_kalibr_yaml(camera, path):
    """Write ``camera`` as a Kalibr camchain with one camera, cam0; :func:`load_camera` reads it back.

    Kannala-Brandt goes out as pinhole + equidistant, Double Sphere as ds, EUCM as eucm; an
    OCamCalib camera, which Kalibr has no model for, as its Kannala-Brandt fit (approximate).
    """
    if isinstance(camera, DoubleSphereCamera):
        model, shape, distortion, coefficients = "ds", [camera.xi, camera.alpha], "none", []
    elif isinstance(camera, ExtendedUnifiedCamera):
        model, shape, distortion, coefficients = "eucm", [camera.alpha, camera.beta], "none", []
    else:
        camera = _as_kannala_brandt(camera)
        model, shape, distortion, coefficients = "pinhole", [], "equidistant", list(camera.k)
    intrinsics = shape + [camera.fx, camera.fy, camera.cx, camera.cy]  # Kalibr's order for each model
    document = {"cam0": {
        "camera_model": model,
        "intrinsics": intrinsics,
        "distortion_model": distortion,
        "distortion_coeffs": coefficients,
        "resolution": [camera.width, camera.height],
    }}
    path = Path(path)
    path.write_text(yaml.safe_dump(document, sort_keys=False, default_flow_style=None))
    return path

"""ego_msgs_py.calibration_files: every calibration form loads, every malformed field is named in
one line, and the ROS / Kalibr writers round-trip through load_camera."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from ego_msgs_py import calibration_files, fisheye
from ego_msgs_py.calibration_files import (
    camera_from_camera_info_fields,
    camera_info_fields,
    load_camera,
    write_camera_info_yaml,
    write_kalibr_yaml,
)
from ego_msgs_py.fisheye import CalibrationError, FisheyeCamera
from ego_msgs_py.lens_models import DoubleSphereCamera, ExtendedUnifiedCamera, KannalaBrandtCamera, kannala_brandt_fit

from data_files import CALIBRATIONS

CAMERA_INFO_YAML = """\
image_width: 1280
image_height: 1024
camera_name: head_fisheye
camera_matrix:
  rows: 3
  cols: 3
  data: [290.0, 0.0, 641.3, 0.0, 292.5, 509.8, 0.0, 0.0, 1.0]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: [0.021, -0.0083, 0.0015, -0.00012]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [290.0, 0.0, 641.3, 0.0, 0.0, 292.5, 509.8, 0.0, 0.0, 0.0, 1.0, 0.0]
"""
CAMERA_INFO_CAMERA = KannalaBrandtCamera(1280, 1024, 290.0, 292.5, 641.3, 509.8, (0.021, -0.0083, 0.0015, -0.00012))

KALIBR_CAMCHAIN = {
    "ds": ("""\
cam0:
  cam_overlaps: [1]
  camera_model: ds
  distortion_coeffs: []
  distortion_model: none
  intrinsics: [-0.2, 0.57, 350.0, 350.0, 640.0, 512.0]
  resolution: [1280, 1024]
  rostopic: /cam0/image_raw
cam1:
  camera_model: pinhole
  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]
  distortion_model: radtan
  intrinsics: [500.0, 500.0, 320.0, 240.0]
  resolution: [640, 480]
""", DoubleSphereCamera(1280, 1024, 350.0, 350.0, 640.0, 512.0, xi=-0.2, alpha=0.57)),
    "eucm": ("""\
cam0:
  camera_model: eucm
  distortion_coeffs: []
  distortion_model: none
  intrinsics: [0.62, 1.04, 320.0, 321.0, 638.5, 513.2]
  resolution: [1280, 1024]
""", ExtendedUnifiedCamera(1280, 1024, 320.0, 321.0, 638.5, 513.2, alpha=0.62, beta=1.04)),
    "pinhole-equi": ("""\
cam0:
  camera_model: pinhole
  distortion_coeffs: [0.021, -0.0083, 0.0015, -0.00012]
  distortion_model: equidistant
  intrinsics: [290.0, 292.5, 641.3, 509.8]
  resolution: [1280, 1024]
""", CAMERA_INFO_CAMERA),
}


def write(tmp_path, text, name):
    path = tmp_path / name
    path.write_text(text if isinstance(text, str) else json.dumps(text))
    return path


def calib_results_txt(data, number=repr):
    """The OCamCalib toolbox's export (export_data.m) of an OCamCalib JSON calibration's numbers."""
    u, v = data["intrinsic"][0][2], data["intrinsic"][1][2]

    def line(values):
        return " ".join(number(float(x)) for x in values)

    width, height = data["size"]
    return (
        "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). "
        "These are used by cam2world\n\n"
        f"{len(data['polynomialC2W'])} {line(data['polynomialC2W'])} \n\n"
        "#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). "
        "These are used by world2cam\n\n"
        f"{len(data['polynomialW2C'])} {line(data['polynomialW2C'])} \n\n"
        '#center: "row" and "column", starting from 0 (C convention)\n\n'
        f"{line([v, u])}\n\n"
        '#affine parameters "c", "d", "e"\n\n'
        f"{line(data['affine'])}\n\n"
        '#image size: "height" and "width"\n\n'
        f"{height} {width}\n\n")


def directions(degrees, azimuth_deg=0.0):
    a = np.radians(np.asarray(degrees, dtype=float))
    phi = math.radians(azimuth_deg)
    return np.stack([np.sin(a) * math.cos(phi), np.sin(a) * math.sin(phi), np.cos(a)], -1)


def sample_points(camera):
    return np.concatenate([directions(np.linspace(0, math.degrees(camera.max_angle), 30), az) * 1.5
                           for az in (0.0, 70.0, 190.0, 300.0)])


# ----------------------------------------------------------------------------- OCamCalib

@pytest.mark.parametrize("rig", ["mo2cap2", "egowholemocap"])
def test_ocamcalib_json_loads_as_before(rig):
    camera = load_camera(CALIBRATIONS[rig])
    assert isinstance(camera, FisheyeCamera) and camera == FisheyeCamera.from_file(CALIBRATIONS[rig])
    assert fisheye.load_camera is calibration_files.load_camera


def test_image_center_variant_projects_like_the_intrinsic_form(tmp_path):
    data = json.loads(CALIBRATIONS["egowholemocap"].read_text())
    variant = {"name": "unreal_ego_style", "size": data["size"], "imageCircleRadius": data["imageCircleRadius"],
               "image_center": [data["intrinsic"][0][2], data["intrinsic"][1][2]],
               "polynomialC2W": data["polynomialC2W"], "polynomialW2C": data["polynomialW2C"],
               "affine": data["affine"]}
    path = write(tmp_path, variant, "fisheye_calibration_UEP.json")
    reference = FisheyeCamera.from_file(CALIBRATIONS["egowholemocap"])
    for camera in (load_camera(path), FisheyeCamera.from_file(path)):
        assert camera == reference and camera.name == "unreal_ego_style"
        points = sample_points(reference)
        np.testing.assert_array_equal(camera.project(points), reference.project(points))

    variant["intrinsic"] = data["intrinsic"]
    variant["image_center"] = [600.0, 500.0]
    with pytest.raises(CalibrationError, match=r"\(OCamCalib JSON\): field 'image_center' \[600\.0, 500\.0\] "
                                               r"disagrees with 'intrinsic'"):
        load_camera(write(tmp_path, variant, "both.json"))
    del variant["intrinsic"], variant["image_center"]
    with pytest.raises(CalibrationError, match=r"field 'intrinsic' is missing \(and there is no 'image_center'"):
        load_camera(write(tmp_path, variant, "neither.json"))


def test_ocamcalib_json_form_is_told_by_content_and_errors_name_the_form(tmp_path):
    data = json.loads(CALIBRATIONS["mo2cap2"].read_text())
    assert load_camera(write(tmp_path, data, "calibration.yaml")) == FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    data["imageCircleRadius"] = -1
    with pytest.raises(CalibrationError, match=r"^calibration file .*bad\.json \(OCamCalib JSON\): field "
                                               r"'imageCircleRadius' must be a positive number, got -1$"):
        load_camera(write(tmp_path, data, "bad.json"))


def test_calib_results_txt_round_trips_the_mo2cap2_numbers(tmp_path):
    data = json.loads(CALIBRATIONS["mo2cap2"].read_text())
    reference = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    camera = load_camera(write(tmp_path, calib_results_txt(data), "calib_results.txt"))
    assert isinstance(camera, FisheyeCamera) and camera.name == "calib_results"
    assert camera.poly_c2w == reference.poly_c2w and camera.poly_w2c == reference.poly_w2c
    assert (camera.cx, camera.cy, camera.width, camera.height) == (reference.cx, reference.cy, 1280, 1024)
    # No circle in the file: the farthest pixel centre from the centre, or where invpol stops rising.
    farthest = math.hypot(reference.cx, reference.cy)  # the top-left pixel, for this centre
    rim = camera.project(directions([math.degrees(camera.max_angle)]))[0, 0] - camera.cx
    assert camera.image_circle_radius == pytest.approx(min(farthest, rim))
    assert camera.image_circle_radius > reference.image_circle_radius
    points = sample_points(reference)
    np.testing.assert_array_equal(camera.project(points), reference.project(points))

    # The toolbox writes ss with %e and invpol with %f: the same lens to well under a pixel.
    printed = write(tmp_path, calib_results_txt(data, number=lambda x: f"{x:e}"), "printed_calib.dat")
    assert np.abs(load_camera(printed).project(points) - reference.project(points)).max() < 1e-3


def replace_line(number, old, new, count=-1):
    """An edit of the calib_results.txt lines: on line ``number`` (1-based), old -> new."""
    return lambda lines: lines.__setitem__(number - 1, lines[number - 1].replace(old, new, count))


@pytest.mark.parametrize("edit, message", [
    (replace_line(7, "11 ", "12 ", 1), r"field 'invpol' \(line 7\) says 12 coefficients but holds 11"),
    (lambda lines: lines.__setitem__(10, lines[10] + " 3.0"),
     r"field 'center' \(line 11\) must be \"row column\", 2 numbers, got 3"),
    (lambda lines: lines.__setitem__(14, "1.0 x 0.0"),
     r"field 'affine' \(line 15\) must hold only numbers, got '1\.0 x 0\.0'"),
    (lambda lines: lines.__setitem__(18, ""), r"field 'image size' is missing \(the file has 4 data lines"),
    (replace_line(19, "1024 ", "1024.5 "), r"field 'image size' \(line 19\) must be positive whole pixels"),
    (replace_line(3, " -292.41", " 292.41"), r"field 'ss' must start with a negative a0"),
    (replace_line(3, "7 ", "0 ", 1), r"field 'ss' \(line 3\) must start with its number"),
    (lambda lines: lines.append("17"), r"field 'image size' is followed by more data on line 21"),
])
def test_calib_results_txt_errors_name_the_field(tmp_path, edit, message):
    lines = calib_results_txt(json.loads(CALIBRATIONS["mo2cap2"].read_text())).splitlines()
    edit(lines)
    path = write(tmp_path, "\n".join(lines) + "\n", "calib_results.txt")
    form = r"\(OCamCalib calib_results\.txt\)"
    with pytest.raises(CalibrationError, match=rf"^calibration file .*calib_results\.txt {form}: {message}"):
        load_camera(path)


# ----------------------------------------------------------------------------- ROS CameraInfo

def test_camera_info_yaml_loads(tmp_path):
    camera = load_camera(write(tmp_path, CAMERA_INFO_YAML, "head.yaml"))
    assert isinstance(camera, KannalaBrandtCamera) and camera == CAMERA_INFO_CAMERA
    assert camera.name == "head_fisheye"
    # Told by content, and 'fisheye' is taken for 'equidistant'.
    alias = write(tmp_path, CAMERA_INFO_YAML.replace("equidistant", "fisheye"), "head.json")
    assert load_camera(alias) == CAMERA_INFO_CAMERA


CAMERA_MATRIX = "data: [290.0, 0.0, 641.3, 0.0, 292.5, 509.8, 0.0, 0.0, 1.0]"


def camera_matrix(*data):
    return f"data: {list(data)}"


@pytest.mark.parametrize("old, new, message", [
    ("  cols: 4\n  data: [0.021, -0.0083, 0.0015, -0.00012]",
     "  cols: 5\n  data: [0.021, -0.0083, 0.0015, -0.00012, 0.0]",
     r"field 'distortion_coefficients' must hold 4 numbers \(k1\.\.k4\) for equidistant, got 5"),
    ("distortion_model: equidistant", "distortion_model: plumb_bob",
     r"field 'distortion_model' is 'plumb_bob': not a fisheye model this project reads"),
    ("distortion_model: equidistant", "distortion_model: rational_polynomial",
     r"field 'distortion_model' is 'rational_polynomial': not a fisheye model"),
    ("image_width: 1280\n", "", r"field 'image_width' is missing"),
    ("image_height: 1024", "image_height: -4",
     r"field 'image_height' must be a positive whole number of pixels, got -4"),
    (CAMERA_MATRIX, camera_matrix(290.0, 0.0, 641.3, 0.0, 292.5, 509.8, 0.0, 0.0),
     r"field 'camera_matrix' says 3 x 3 but holds 8 numbers"),
    (CAMERA_MATRIX, camera_matrix(0.0, 0.0, 641.3, 0.0, 292.5, 509.8, 0.0, 0.0, 1.0),
     r"field 'camera_matrix' must hold positive focals fx \(k\[0\]\) and fy \(k\[4\]\), got 0 and 292\.5"),
    (CAMERA_MATRIX, camera_matrix(290.0, 2.0, 641.3, 0.0, 292.5, 509.8, 0.0, 0.0, 1.0),
     r"field 'camera_matrix' must be \[fx, 0, cx, 0, fy, cy, 0, 0, 1\] \(no skew\)"),
    (CAMERA_MATRIX, CAMERA_MATRIX.replace("641.3", ".nan"),
     r"field 'camera_matrix\.data' must be a list of finite numbers"),
    ("camera_matrix:\n  rows: 3\n  cols: 3\n  data:", "camera_matrix:\n  rows: 3\n  cols: 3\n  values:",
     r"field 'camera_matrix\.data' is missing"),
])
def test_camera_info_yaml_errors_name_the_field(tmp_path, old, new, message):
    assert old in CAMERA_INFO_YAML
    path = write(tmp_path, CAMERA_INFO_YAML.replace(old, new), "cam.yaml")
    with pytest.raises(CalibrationError, match=rf"^calibration file .*cam\.yaml \(ROS CameraInfo YAML\): {message}"):
        load_camera(path)


def test_camera_info_fields_round_trip():
    fields = camera_info_fields(CAMERA_INFO_CAMERA)
    assert fields["distortion_model"] == "equidistant" and fields["d"] == list(CAMERA_INFO_CAMERA.k)
    assert fields["k"] == [290.0, 0.0, 641.3, 0.0, 292.5, 509.8, 0.0, 0.0, 1.0]
    assert fields["r"] == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] and len(fields["p"]) == 12
    back = camera_from_camera_info_fields(fields["width"], fields["height"], fields["distortion_model"],
                                          np.array(fields["d"]), np.array(fields["k"]), name="head")
    assert back == CAMERA_INFO_CAMERA and back.name == "head"


@pytest.mark.parametrize("change, message", [
    ({"d": [0.1, 0.0, 0.0, 0.0, 0.0]}, r"field 'd' must hold 4 numbers \(k1\.\.k4\) for equidistant, got 5"),
    ({"distortion_model": "plumb_bob"}, r"field 'distortion_model' is 'plumb_bob': not a fisheye model"),
    ({"k": [0.0, 0, 320, 0, 0.0, 240, 0, 0, 1]}, r"field 'k' must hold positive focals"),
    ({"width": 0}, r"field 'width' must be a positive whole number of pixels, got 0"),
    ({"d": [0.1, math.nan, 0, 0]}, r"field 'd' must hold only finite numbers"),
])
def test_camera_info_field_errors_are_named(change, message):
    fields = {"width": 640, "height": 480, "distortion_model": "equidistant", "d": [0.01, 0.0, 0.0, 0.0],
              "k": [200.0, 0, 320, 0, 200.0, 240, 0, 0, 1], **change}
    with pytest.raises(CalibrationError, match=rf"^CameraInfo of 'cam': {message}"):
        camera_from_camera_info_fields(**fields, name="cam")


# ----------------------------------------------------------------------------- Kalibr

@pytest.mark.parametrize("model", list(KALIBR_CAMCHAIN))
def test_kalibr_camchain_loads_cam0(tmp_path, model):
    text, expected = KALIBR_CAMCHAIN[model]
    camera = load_camera(write(tmp_path, text, "camchain-imucam.yaml"))
    assert type(camera) is type(expected) and camera == expected
    # A Kalibr camera YAML: the cam0 mapping itself at the top level.
    single = "\n".join(line[2:] for line in text.split("cam1:")[0].splitlines()[1:])
    assert load_camera(write(tmp_path, single, "camera.yaml")) == expected


def test_kalibr_double_sphere_example_sees_beyond_180_degrees(tmp_path):
    camera = load_camera(write(tmp_path, KALIBR_CAMCHAIN["ds"][0], "camchain.yaml"))
    assert 2 * math.degrees(camera.max_angle) > 250 and camera.image_circle_radius > 900  # beyond the sensor


@pytest.mark.parametrize("old, new, message", [
    ("intrinsics: [-0.2, 0.57, 350.0, 350.0, 640.0, 512.0]", "intrinsics: [350.0, 350.0, 640.0, 512.0]",
     r"field 'cam0\.intrinsics' must hold 6 numbers \[xi, alpha, fu, fv, cu, cv\] for ds, got 4"),
    ("intrinsics: [-0.2, 0.57,", "intrinsics: [-0.2, 1.5,",
     r"field 'cam0\.intrinsics' \(alpha\) must lie in \[0, 1\], got 1\.5"),
    ("intrinsics: [-0.2, 0.57, 350.0", "intrinsics: [-0.2, 0.57, -350.0",
     r"field 'cam0\.intrinsics' \(fx\) must be positive"),
    ("camera_model: ds", "camera_model: omni", r"field 'cam0\.camera_model' is 'omni': not a camera model this project "
                                               r"reads .*omni \(Mei\) is not implemented"),
    ("camera_model: ds", "camera_model: pinhole", r"field 'cam0\.intrinsics' must hold 4 numbers \[fu, fv, pu, pv\]"),
    ("distortion_model: none", "distortion_model: radtan", r"field 'cam0\.distortion_model' must be 'none' for ds"),
    ("resolution: [1280, 1024]\n  rostopic", "resolution: [1280]\n  rostopic",
     r"field 'cam0\.resolution' must hold 2 numbers \[width, height\], got 1"),
    ("resolution: [1280, 1024]\n  rostopic", "resolution: [1280.5, 1024]\n  rostopic",
     r"field 'cam0\.resolution' \(width\) must be a positive whole number of pixels, got 1280\.5"),
    ("cam0:", "cam2:", r"field 'cam0' is missing"),
])
def test_kalibr_errors_name_the_field(tmp_path, old, new, message):
    text = KALIBR_CAMCHAIN["ds"][0]
    assert old in text
    path = write(tmp_path, text.replace(old, new), "camchain.yaml")
    form = r"\(Kalibr camchain YAML\)"
    with pytest.raises(CalibrationError, match=rf"^calibration file .*camchain\.yaml {form}: {message}"):
        load_camera(path)


def test_kalibr_pinhole_needs_equidistant(tmp_path):
    text = KALIBR_CAMCHAIN["pinhole-equi"][0].replace("equidistant", "radtan")
    with pytest.raises(CalibrationError, match=r"\(Kalibr camchain YAML\): field 'cam0\.distortion_model' is "
                                               r"'radtan': not a fisheye model this project reads"):
        load_camera(write(tmp_path, text, "camchain.yaml"))
    single = "\n".join(line[2:] for line in KALIBR_CAMCHAIN["pinhole-equi"][0].splitlines()[1:])
    with pytest.raises(CalibrationError,
                       match=r"\(Kalibr camera YAML\): field 'distortion_coeffs' must hold 4 numbers"):
        load_camera(write(tmp_path, single.replace("0.0015, -0.00012", "0.0015"), "camera.yaml"))


# ----------------------------------------------------------------------------- writers

@pytest.mark.parametrize("camera", [CAMERA_INFO_CAMERA] + [expected for _, expected in KALIBR_CAMCHAIN.values()],
                         ids=lambda c: c.model)
def test_kalibr_writer_round_trips(tmp_path, camera):
    assert load_camera(write_kalibr_yaml(camera, tmp_path / "camchain.yaml")) == camera


def test_camera_info_writer_round_trips(tmp_path):
    named = KannalaBrandtCamera(1280, 1024, 290.0, 292.5, 641.3, 509.8, CAMERA_INFO_CAMERA.k, name="head_fisheye")
    back = load_camera(write_camera_info_yaml(named, tmp_path / "head.yaml"))
    assert back == named and back.name == "head_fisheye"


def test_writers_fit_an_ocamcalib_lens(tmp_path):
    cam = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    fit, error = kannala_brandt_fit(cam)
    points = directions(np.linspace(0, 95, 20), 30.0)
    for writer in (write_camera_info_yaml, write_kalibr_yaml):
        back = load_camera(writer(cam, tmp_path / f"{writer.__name__}.yaml"))
        assert isinstance(back, KannalaBrandtCamera) and (back.fx, back.k) == (fit.fx, fit.k)
        assert np.abs(back.project(points) - cam.project(points)).max() <= error + 1e-9
    assert camera_info_fields(cam)["d"] == list(fit.k)


# ----------------------------------------------------------------------------- not a calibration

@pytest.mark.parametrize("content, name, message", [
    ("[1, 2]", "list.json", r"list\.json: not a calibration this project reads \(JSON with a list at the top"),
    ("foo: 1\nbar: [2]\n", "other.yaml", r"other\.yaml: not a calibration this project reads \(YAML with top-level "
                                         r"keys bar, foo"),
    ("just some words\n", "notes.txt", r"notes\.txt: not a calibration this project reads \(YAML with a str"),
    ("{size: [1, 2]", "broken.json", r"broken\.json: not valid JSON \(line 1"),
    ("a: [1\n", "broken.yaml", r"broken\.yaml: not valid YAML \(line 2"),
    ("  \n", "empty.yaml", r"empty\.yaml: is empty"),
])
def test_other_files_give_one_line(tmp_path, content, name, message):
    with pytest.raises(CalibrationError, match=rf"^calibration file .*{message}") as caught:
        load_camera(write(tmp_path, content, name))
    assert "\n" not in str(caught.value)


def test_unreadable_and_binary_files(tmp_path):
    with pytest.raises(CalibrationError, match=r"nope\.yaml: cannot read \(No such file"):
        load_camera(tmp_path / "nope.yaml")
    binary = tmp_path / "frame.png"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff")
    with pytest.raises(CalibrationError, match=r"frame\.png: not a text file \(byte 0 is not UTF-8\)"):
        load_camera(binary)


@pytest.mark.parametrize("first", ["ego_msgs_py.calibration_files", "ego_msgs_py.fisheye"])
def test_either_module_imports_first(first):
    code = f"import {first}; from ego_msgs_py.fisheye import load_camera; print(load_camera.__module__)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "ego_msgs_py.calibration_files"

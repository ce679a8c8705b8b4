import copy
import json
import math

import numpy as np
import pytest
import torch

from ego_msgs_py.fisheye import CalibrationError, FisheyeCamera
from ego_msgs_py.skeleton import JOINT_NAMES

from data_files import CALIBRATIONS


def circle_pixels(cam, step=2.0):
    u, v = np.meshgrid(np.arange(0.0, cam.width, step), np.arange(0.0, cam.height, step))
    pixels = np.stack([u.ravel(), v.ravel()], -1)
    return pixels[cam.inside_circle(pixels)]


def off_axis_points(degrees, azimuth_deg=0.0, distance=1.0):
    a = np.radians(np.asarray(degrees, dtype=float))
    phi = math.radians(azimuth_deg)
    return distance * np.stack([np.sin(a) * math.cos(phi), np.sin(a) * math.sin(phi), np.cos(a)], -1)


def test_pixel_ray_pixel_round_trip_over_whole_image_circle(calibration_path):
    cam = FisheyeCamera.from_file(calibration_path)
    pixels = circle_pixels(cam)
    assert len(pixels) > 0.9 * math.pi * cam.image_circle_radius ** 2 / 4  # the grid fills the circle
    distances = np.random.default_rng(0).uniform(0.1, 5.0, len(pixels))
    points, unproject_valid = cam.unproject(pixels, distances, return_mask=True)
    np.testing.assert_allclose(np.linalg.norm(points, axis=-1), distances, rtol=1e-12)
    back, project_valid = cam.project(points, return_mask=True)
    error = np.linalg.norm(back - pixels, axis=-1)
    assert error.max() < 0.01, f"worst round trip {error.max():.4f} px"
    assert unproject_valid.all() and project_valid.all()


def test_mo2cap2_radii_at_0_30_60_90_degrees_off_axis(calibration_path):
    cam = FisheyeCamera.from_file(calibration_path)
    for azimuth in (0.0, 90.0, 200.0):
        uv = cam.project(off_axis_points([0, 30, 60, 90], azimuth, distance=1.7))
        radii = np.hypot(uv[:, 0] - cam.cx, uv[:, 1] - cam.cy)
        if calibration_path.name.startswith("mo2cap2"):
            np.testing.assert_allclose(radii, [0, 154, 310, 479], atol=1.0)
        assert radii[0] < 1e-6 and np.all(np.diff(radii) > 100)


def test_release_mean_pose_lands_on_its_published_pixels():
    """The mean egocentric pose of the release and its pixels (docs/cameras.md, "What the real rig sees") pin down the axis
    conventions: x right, y down, z forward, and the centre taken from intrinsic[.][2]."""
    cam = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    mean_pose_mm = {
        "Neck": (6, 234, 176, 667, 803), "R_shoulder": (146, 233, 221, 800, 753),
        "L_shoulder": (-131, 239, 232, 538, 754), "R_elbow": (259, 188, 404, 819, 646),
        "L_elbow": (-218, 204, 436, 531, 650), "R_wrist": (281, 73, 488, 812, 570),
        "L_wrist": (-234, 91, 529, 538, 577), "R_hip": (123, 240, 675, 710, 629),
        "L_hip": (-52, 243, 684, 638, 630), "R_knee": (158, 133, 1019, 704, 568),
        "L_knee": (-59, 149, 1038, 643, 572), "R_ankle": (172, 176, 1332, 697, 568),
        "L_ankle": (-36, 180, 1353, 652, 569), "R_foot": (215, 37, 1392, 705, 538),
        "L_foot": (-80, 45, 1408, 643, 539),
    }
    assert set(mean_pose_mm) == set(JOINT_NAMES)
    table = np.array(list(mean_pose_mm.values()), dtype=float)
    uv = cam.project(table[:, :3] / 1000.0)
    # The table rounds positions to 1 mm, which moves the near joints (neck: 0.18 m) by ~2 px.
    np.testing.assert_allclose(uv, table[:, 3:], atol=3.0)


def test_torch_and_numpy_agree(calibration_path):
    cam = FisheyeCamera.from_file(calibration_path)
    rng = np.random.default_rng(1)
    directions = rng.normal(size=(20000, 3))
    points = directions / np.linalg.norm(directions, axis=-1, keepdims=True) * rng.uniform(0.05, 8, (20000, 1))
    points = np.concatenate([points, [[0, 0, 1.0], [0, 0, 0.3], [1e-9, -1e-9, 2.0]]])
    uv_np, valid_np = cam.project(points, return_mask=True)
    uv_t, valid_t = cam.project_torch(torch.tensor(points, dtype=torch.float64))
    assert np.abs(uv_t.numpy() - uv_np).max() < 1e-6
    np.testing.assert_array_equal(valid_t.numpy(), valid_np)

    pixels = circle_pixels(cam, step=7.0)
    distances = rng.uniform(0.1, 4.0, len(pixels))
    xyz_np = cam.unproject(pixels, distances)
    xyz_t, valid = cam.unproject_torch(torch.tensor(pixels), torch.tensor(distances))
    assert np.abs(xyz_t.numpy() - xyz_np).max() < 1e-9 and valid.all()


def test_gradients_finite_everywhere_in_the_image_circle_including_the_axis(calibration_path):
    cam = FisheyeCamera.from_file(calibration_path)
    pixels = np.concatenate([circle_pixels(cam, step=5.0), [[cam.cx, cam.cy]]])
    points = cam.unproject(pixels, np.full(len(pixels), 1.5))
    points = np.concatenate([points, [[0.0, 0.0, 1.0], [0.0, 0.0, 1e-3]]])  # exactly on the axis
    p = torch.tensor(points, dtype=torch.float64, requires_grad=True)
    uv, valid = cam.project_torch(p)
    assert valid.all()
    for coordinate in (0, 1):
        (grad,) = torch.autograd.grad(uv[:, coordinate].sum(), p, retain_graph=True)
        assert torch.isfinite(grad).all()
    # On the axis the Jacobian is the limit rho'(0) / z, identical in x and y.
    jacobian = torch.autograd.functional.jacobian(lambda q: cam.project_torch(q)[0], p[-2:-1].detach())
    j = jacobian[0, :, 0, :].numpy()
    assert j[0, 0] == pytest.approx(j[1, 1]) and j[0, 0] > 250 and abs(j[0, 1]) < 1e-9

    q = torch.tensor(pixels, dtype=torch.float64, requires_grad=True)
    xyz, _ = cam.unproject_torch(q, torch.full((len(pixels),), 2.0, dtype=torch.float64))
    (grad,) = torch.autograd.grad(xyz.sum(), q)
    assert torch.isfinite(grad).all()


def test_float32_torch_projection_is_accurate_enough_for_optimisation(calibration_path):
    cam = FisheyeCamera.from_file(calibration_path)
    pixels = circle_pixels(cam, step=9.0)
    points = cam.unproject(pixels, np.ones(len(pixels))).astype(np.float32)
    uv32, _ = cam.project_torch(torch.tensor(points))
    assert uv32.dtype == torch.float32
    assert np.abs(uv32.numpy() - cam.project(points)).max() < 1e-3


def test_validity_mask_behind_camera_at_centre_and_outside_circle(calibration_path):
    cam = FisheyeCamera.from_file(calibration_path)
    edge = math.degrees(cam.max_angle)
    assert 180 < 2 * edge < 230  # both rigs see a little behind the lens plane
    points = np.concatenate([
        off_axis_points([edge - 0.5, edge + 0.5, 150, 180]),
        [[0.0, 0.0, 0.0], [np.nan, 0.0, 1.0], [0.0, 0.0, -1.0]],
    ])
    uv, valid = cam.project(points, return_mask=True)
    np.testing.assert_array_equal(valid, [True, False, False, False, False, False, False])
    assert np.isfinite(uv[[0, 1, 2, 3, 4, 6]]).all()  # masked, never inf or a division by zero
    _, valid_t = cam.project_torch(torch.tensor(points))
    np.testing.assert_array_equal(valid_t.numpy(), valid)

    outside = np.array([[cam.cx + cam.image_circle_radius + 1, cam.cy], [cam.cx, cam.cy], [0, 0]])
    _, valid = cam.unproject(outside, np.ones(3), return_mask=True)
    np.testing.assert_array_equal(valid, [False, True, False])
    np.testing.assert_array_equal(cam.inside_image(outside), [True, True, True])
    assert not cam.inside_image(np.array([[-1.0, 10.0]])).any()


def test_shapes_are_checked():
    cam = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    with pytest.raises(ValueError, match=r"points must have shape \(\.\.\., 3\)"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"pixels must have shape \(\.\.\., 2\)"):
        cam.unproject(np.zeros((4, 3)), np.ones(4))
    assert cam.project(np.zeros((2, 5, 3)) + [0, 0, 1]).shape == (2, 5, 2)


# ------------------------------------------------------------------------------- bad calibrations

@pytest.fixture
def good_calibration():
    return json.loads(CALIBRATIONS["mo2cap2"].read_text())


def write(tmp_path, data, name="calib.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


@pytest.mark.parametrize("field", ["size", "intrinsic", "imageCircleRadius", "polynomialC2W", "polynomialW2C"])
def test_missing_field_is_named(tmp_path, good_calibration, field):
    del good_calibration[field]
    path = write(tmp_path, good_calibration)
    with pytest.raises(CalibrationError, match=rf"calibration file .*calib\.json: field '{field}' is missing"):
        FisheyeCamera.from_file(path)


@pytest.mark.parametrize("field, value, message", [
    ("size", [1280], r"field 'size' must be a list of at least 2 numbers"),
    ("size", [1280, -4], r"field 'size' must be \[width, height\] in positive whole pixels"),
    ("size", "1280x1024", r"field 'size' must be a list"),
    ("intrinsic", [[500, 0]], r"field 'intrinsic' must be a matrix"),
    ("intrinsic", [[500, 0, "c"], [0, 500, 530]], r"field 'intrinsic' must hold the image centre"),
    ("imageCircleRadius", -1, r"field 'imageCircleRadius' must be a positive number"),
    ("imageCircleRadius", "512", r"field 'imageCircleRadius' must be a positive number"),
    ("polynomialC2W", [], r"field 'polynomialC2W' must be a list of at least 1 numbers"),
    ("polynomialC2W", [292.4, 0, 1e-3], r"field 'polynomialC2W' must start with a negative a0"),
    ("polynomialW2C", [478.0, None], r"field 'polynomialW2C' must contain only finite numbers"),
    ("polynomialW2C", [478.0, -350.0], r"field 'polynomialW2C' puts the optical axis 1\.03e\+03 px off"),
    ("polynomialW2C", [-550.0, -350.0], r"field 'polynomialW2C' does not increase away from the optical axis"),
])
def test_malformed_field_is_named(tmp_path, good_calibration, field, value, message):
    broken = copy.deepcopy(good_calibration)
    broken[field] = value
    with pytest.raises(CalibrationError, match=message):
        FisheyeCamera.from_file(write(tmp_path, broken))


def test_unreadable_or_non_json_file(tmp_path):
    with pytest.raises(CalibrationError, match=r"nope\.json: cannot read \(No such file"):
        FisheyeCamera.from_file(tmp_path / "nope.json")
    with pytest.raises(CalibrationError, match=r"bad\.json: not valid JSON \(line 1"):
        FisheyeCamera.from_file(write(tmp_path, "{size: [1, 2]", "bad.json"))
    with pytest.raises(CalibrationError, match=r"expected a JSON object"):
        FisheyeCamera.from_file(write(tmp_path, "[1, 2]", "list.json"))


def test_nan_in_polynomial_is_rejected(tmp_path, good_calibration):
    good_calibration["polynomialC2W"][2] = float("nan")
    text = json.dumps(good_calibration)  # writes the bare NaN that Python's json reads back
    with pytest.raises(CalibrationError, match=r"field 'polynomialC2W' must contain only finite numbers"):
        FisheyeCamera.from_file(write(tmp_path, text))

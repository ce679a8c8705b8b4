"""The lens models of ego_msgs_py.lens_models against their published formulas, written out here
independently, and the interface every camera model shares (ego_msgs_py.camera_model)."""

import math

import cv2
import numpy as np
import pytest
import torch

from ego_msgs_py.camera_model import CameraModel
from ego_msgs_py.fisheye import CalibrationError, FisheyeCamera
from ego_msgs_py.lens_models import DoubleSphereCamera, ExtendedUnifiedCamera, KannalaBrandtCamera, kannala_brandt_fit

from data_files import CALIBRATIONS

KB_K = (0.021, -0.0083, 0.0015, -0.00012)  # theta_d rises to 159 deg off-axis: a 200+ deg lens fits
KB_CAMERA = KannalaBrandtCamera(1280, 1024, 290.0, 292.5, 641.3, 509.8, KB_K, name="kb")
# Kalibr ds and eucm calibrations of a ~195 deg lens in the spirit of Usenko et al.'s.
DS_CAMERA = DoubleSphereCamera(1280, 1024, 350.0, 352.0, 640.0, 512.0, xi=-0.2, alpha=0.57, name="ds")
EUCM_CAMERA = ExtendedUnifiedCamera(1280, 1024, 320.0, 321.0, 638.5, 513.2, alpha=0.62, beta=1.04, name="eucm")
MODELS = {"kannala_brandt": KB_CAMERA, "double_sphere": DS_CAMERA, "eucm": EUCM_CAMERA}


@pytest.fixture(params=list(MODELS) + ["ocamcalib"])
def any_camera(request):
    if request.param == "ocamcalib":
        return FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    return MODELS[request.param]


def directions(degrees, azimuth_deg=0.0):
    a = np.radians(np.asarray(degrees, dtype=float))
    phi = math.radians(azimuth_deg)
    return np.stack([np.sin(a) * math.cos(phi), np.sin(a) * math.sin(phi), np.cos(a)], -1)


def random_points(count, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=-1, keepdims=True) * rng.uniform(0.05, 8.0, (count, 1))


def valid_pixels(camera, step=6.0):
    u, v = np.meshgrid(np.arange(0.0, camera.width, step), np.arange(0.0, camera.height, step))
    pixels = np.stack([u.ravel(), v.ravel()], -1)
    return pixels[camera.inside_circle(pixels)]


# ----------------------------------------------------------------------------- published formulas

def kannala_brandt_reference(points, fx, fy, cx, cy, k):
    x, y, z = points.T
    r = np.hypot(x, y)
    theta = np.arctan2(r, z)
    theta_d = theta * (1 + k[0] * theta ** 2 + k[1] * theta ** 4 + k[2] * theta ** 6 + k[3] * theta ** 8)
    return np.stack([fx * theta_d * x / r + cx, fy * theta_d * y / r + cy], -1)


def double_sphere_reference(points, fx, fy, cx, cy, xi, alpha):
    """Usenko et al. 2018, eqs. 40-45: projection and its validity."""
    x, y, z = points.T
    d1 = np.sqrt(x * x + y * y + z * z)
    d2 = np.sqrt(x * x + y * y + (xi * d1 + z) ** 2)
    den = alpha * d2 + (1 - alpha) * (xi * d1 + z)
    w1 = alpha / (1 - alpha) if alpha <= 0.5 else (1 - alpha) / alpha
    w2 = (w1 + xi) / math.sqrt(2 * w1 * xi + xi * xi + 1)
    return np.stack([fx * x / den + cx, fy * y / den + cy], -1), z > -w2 * d1


def double_sphere_unproject_reference(pixels, fx, fy, cx, cy, xi, alpha):
    """Usenko et al. 2018, eqs. 46-51."""
    mx, my = (pixels[:, 0] - cx) / fx, (pixels[:, 1] - cy) / fy
    r2 = mx * mx + my * my
    mz = (1 - alpha ** 2 * r2) / (alpha * np.sqrt(1 - (2 * alpha - 1) * r2) + 1 - alpha)
    factor = (mz * xi + np.sqrt(mz * mz + (1 - xi * xi) * r2)) / (mz * mz + r2)
    return np.stack([factor * mx, factor * my, factor * mz - xi], -1)


def eucm_reference(points, fx, fy, cx, cy, alpha, beta):
    """Khomutenko et al. 2016 as in Usenko et al. 2018, section 3.3."""
    x, y, z = points.T
    d = np.sqrt(beta * (x * x + y * y) + z * z)
    den = alpha * d + (1 - alpha) * z
    w = alpha / (1 - alpha) if alpha <= 0.5 else (1 - alpha) / alpha
    return np.stack([fx * x / den + cx, fy * y / den + cy], -1), z > -w * d


def eucm_unproject_reference(pixels, fx, fy, cx, cy, alpha, beta):
    mx, my = (pixels[:, 0] - cx) / fx, (pixels[:, 1] - cy) / fy
    r2 = mx * mx + my * my
    mz = (1 - beta * alpha ** 2 * r2) / (alpha * np.sqrt(1 - (2 * alpha - 1) * beta * r2) + 1 - alpha)
    ray = np.stack([mx, my, mz], -1)
    return ray / np.linalg.norm(ray, axis=-1, keepdims=True)


def cv_camera_matrix(cam):
    return np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])


# ----------------------------------------------------------------------------- Kannala-Brandt

def test_kannala_brandt_matches_opencv_fisheye_in_front_of_the_lens():
    points = random_points(5000, seed=1)
    points = points[KB_CAMERA.off_axis_angle(points) < math.radians(89)]
    expected, _ = cv2.fisheye.projectPoints(points[:, None, :], np.zeros(3), np.zeros(3),
                                            cv_camera_matrix(KB_CAMERA), np.array(KB_K))
    assert np.abs(KB_CAMERA.project(points) - expected[:, 0]).max() < 1e-8

    pixels = KB_CAMERA.project(points)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    normalised = cv2.fisheye.undistortPoints(pixels[:, None, :], cv_camera_matrix(KB_CAMERA), np.array(KB_K),
                                             criteria=criteria)[:, 0]
    rays = KB_CAMERA.rays(pixels)
    near = KB_CAMERA.off_axis_angle(points) < math.radians(80)  # OpenCV's x/z blows up towards 90 deg
    np.testing.assert_allclose((rays[:, :2] / rays[:, 2:])[near], normalised[near], rtol=1e-9, atol=1e-10)


def test_kannala_brandt_beyond_90_degrees_follows_its_closed_form():
    assert math.degrees(KB_CAMERA.max_angle) == pytest.approx(159.3, abs=0.1)
    angles = np.linspace(90.5, math.degrees(KB_CAMERA.max_angle) - 0.1, 40)
    points = np.concatenate([directions(angles, az) * 1.3 for az in (0, 37, 145, 260)])
    uv, valid = KB_CAMERA.project(points, return_mask=True)
    expected = kannala_brandt_reference(points, KB_CAMERA.fx, KB_CAMERA.fy, KB_CAMERA.cx, KB_CAMERA.cy, KB_K)
    assert valid.all() and np.abs(uv - expected).max() < 1e-9
    back = KB_CAMERA.rays(uv)
    np.testing.assert_allclose(back, points / 1.3, atol=1e-10)


def test_kannala_brandt_max_angle_is_where_theta_d_stops_increasing():
    # theta_d = theta - 0.1 theta^3 peaks where 1 - 0.3 theta^2 = 0.
    cam = KannalaBrandtCamera(640, 480, 200, 200, 320, 240, (-0.1, 0, 0, 0))
    assert cam.max_angle == pytest.approx(math.sqrt(1 / 0.3), abs=1e-12)
    peak = cam.max_angle * (1 - 0.1 * cam.max_angle ** 2)
    assert cam.image_circle_radius == pytest.approx(200 * peak, rel=1e-12)
    assert KannalaBrandtCamera(640, 480, 200, 200, 320, 240).max_angle == math.pi
    given = KannalaBrandtCamera(640, 480, 200, 200, 320, 240, (-0.1, 0, 0, 0), max_angle=1.2)
    assert given.max_angle == 1.2 and given.image_circle_radius == pytest.approx(200 * 1.2 * (1 - 0.1 * 1.44))
    with pytest.raises(CalibrationError, match=r"max_angle must be at most 104\.\d+ deg \(where theta_d stops"):
        KannalaBrandtCamera(640, 480, 200, 200, 320, 240, (-0.1, 0, 0, 0), max_angle=2.0)


def test_unprojection_newton_converges_near_the_monotonic_limit():
    cam = KannalaBrandtCamera(1280, 1024, 300, 300, 640, 512, (0.05, -0.0093, 0.0091, -0.002))
    theta = np.linspace(0.0, cam.max_angle, 20001)
    radius = 300 * theta * (1 + sum(k * theta ** (2 * i + 2) for i, k in enumerate(cam.k)))
    pixels = np.stack([640 + radius, np.full_like(radius, 512.0)], -1)
    back = cam.project(cam.rays(pixels))
    assert np.abs(back - pixels).max() < 1e-9


# ----------------------------------------------------------------------------- Double Sphere, EUCM

def test_double_sphere_matches_the_paper():
    c = DS_CAMERA
    points = random_points(20000, seed=2)
    expected, expected_valid = double_sphere_reference(points, c.fx, c.fy, c.cx, c.cy, c.xi, c.alpha)
    uv, valid = c.project(points, return_mask=True)
    np.testing.assert_array_equal(valid, expected_valid)
    assert np.abs(uv[valid] - expected[valid]).max() < 1e-9
    pixels = valid_pixels(c)
    reference = double_sphere_unproject_reference(pixels, c.fx, c.fy, c.cx, c.cy, c.xi, c.alpha)
    assert np.abs(c.rays(pixels) - reference).max() < 1e-12


def test_extended_unified_matches_the_paper():
    c = EUCM_CAMERA
    points = random_points(20000, seed=3)
    expected, expected_valid = eucm_reference(points, c.fx, c.fy, c.cx, c.cy, c.alpha, c.beta)
    uv, valid = c.project(points, return_mask=True)
    np.testing.assert_array_equal(valid, expected_valid)
    assert np.abs(uv[valid] - expected[valid]).max() < 1e-9
    pixels = valid_pixels(c)
    reference = eucm_unproject_reference(pixels, c.fx, c.fy, c.cx, c.cy, c.alpha, c.beta)
    assert np.abs(c.rays(pixels) - reference).max() < 1e-12


def test_double_sphere_limits_are_the_papers():
    c = DS_CAMERA
    w1 = (1 - c.alpha) / c.alpha
    w2 = (w1 + c.xi) / math.sqrt(2 * w1 * c.xi + c.xi ** 2 + 1)
    assert c.max_angle == pytest.approx(math.acos(-w2), abs=1e-12)
    assert 190 < 2 * math.degrees(c.max_angle) < 270
    # The unprojection limit r^2 <= 1 / (2 alpha - 1) lies just outside the w2 bound's rim.
    fold = 1 / math.sqrt(2 * c.alpha - 1)
    rim = c.image_circle_radius / min(c.fx, c.fy)
    assert 0.999 * fold < rim < fold
    beyond_fold = np.array([[c.cx + 1.0001 * fold * c.fx, c.cy]])
    assert not c.inside_circle(beyond_fold).any()
    # A large alpha with a negative xi folds before acos(-w2): max_angle is then the fold's angle.
    folding = DoubleSphereCamera(640, 480, 200, 200, 320, 240, xi=-0.5, alpha=0.9)
    w2 = (1 / 9 - 0.5) / math.sqrt(2 / 9 * -0.5 + 0.25 + 1)
    assert folding.max_angle < math.acos(-w2)
    assert folding.image_circle_radius == pytest.approx(200 / math.sqrt(0.8), rel=1e-9)


def test_extended_unified_limits_are_the_papers():
    c = EUCM_CAMERA
    w = (1 - c.alpha) / c.alpha
    edge = directions([math.degrees(c.max_angle)])[0]
    assert edge[2] == pytest.approx(-w * math.sqrt(c.beta * (edge[0] ** 2 + edge[1] ** 2) + edge[2] ** 2), abs=1e-12)
    limit = 1 / math.sqrt(c.beta * (2 * c.alpha - 1))
    assert c.image_circle_radius == pytest.approx(limit * min(c.fx, c.fy), rel=1e-12)
    # alpha <= 0.5: the projection runs off to infinity at max_angle and every pixel unprojects.
    open_lens = ExtendedUnifiedCamera(640, 480, 200, 200, 320, 240, alpha=0.4, beta=1.0)
    assert open_lens.image_circle_radius == math.inf and open_lens.inside_circle(np.array([[1e6, -1e6]])).all()


@pytest.mark.parametrize("model", list(MODELS))
def test_masks_at_max_angle_and_at_the_rim(model):
    c = MODELS[model]
    edge = math.degrees(c.max_angle)
    assert edge < 179
    for azimuth in (0.0, 90.0, 213.0):
        _, valid = c.project(directions([edge - 1e-4, edge + 1e-4], azimuth) * 2.0, return_mask=True)
        np.testing.assert_array_equal(valid, [True, False])
    # The image circle: along the shorter focal axis its radius is exactly the rim.
    along = np.array([0.0, 1.0]) if c.fy <= c.fx else np.array([1.0, 0.0])
    rim = c.image_circle_radius
    pixels = np.array([c.cx, c.cy]) + along * np.array([[rim - 1e-6], [rim + 1e-6]])
    np.testing.assert_array_equal(c.inside_circle(pixels), [True, False])
    _, valid = c.unproject(pixels, np.ones(2), return_mask=True)
    np.testing.assert_array_equal(valid, [True, False])


def test_validity_at_camera_centre_behind_and_non_finite(any_camera):
    c = any_camera
    points = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 1.0], [0.0, 0.0, 1.0], [np.inf, 0, 1]])
    with np.errstate(invalid="ignore"):  # the non-finite points' own arithmetic
        uv, valid = c.project(points, return_mask=True)
    np.testing.assert_array_equal(valid, [False, False, True, False])
    assert np.isfinite(uv[[0, 2]]).all()
    _, valid = c.unproject(np.array([[c.cx, c.cy]] * 2), np.array([1.0, np.nan]), return_mask=True)
    np.testing.assert_array_equal(valid, [True, False])


# ----------------------------------------------------------------------------- every model

def test_pixel_ray_pixel_round_trip(any_camera):
    c = any_camera
    pixels = valid_pixels(c, step=5.0)
    distances = np.random.default_rng(4).uniform(0.1, 5.0, len(pixels))
    points, unproject_valid = c.unproject(pixels, distances, return_mask=True)
    np.testing.assert_allclose(np.linalg.norm(points, axis=-1), distances, rtol=1e-12)
    back, project_valid = c.project(points, return_mask=True)
    error = np.abs(back - pixels).max()
    assert unproject_valid.all() and project_valid.all()
    # OCamCalib's two polynomials are fitted separately; the closed models invert exactly.
    assert error < (0.01 if c.model == "ocamcalib" else 1e-6), f"worst round trip {error:.2e} px"


def test_torch_matches_numpy(any_camera):
    c = any_camera
    points = np.concatenate([random_points(20000, seed=5), [[0, 0, 1.0], [0, 0, 0.3], [1e-9, -1e-9, 2.0]]])
    uv_np, valid_np = c.project(points, return_mask=True)
    uv_t, valid_t = c.project_torch(torch.tensor(points))
    np.testing.assert_array_equal(valid_t.numpy(), valid_np)
    assert np.abs(uv_t.numpy() - uv_np)[valid_np].max() < 1e-9
    pixels = valid_pixels(c, step=9.0)
    distances = np.random.default_rng(6).uniform(0.1, 4.0, len(pixels))
    xyz_t, valid = c.unproject_torch(torch.tensor(pixels), torch.tensor(distances))
    assert valid.all() and np.abs(xyz_t.numpy() - c.unproject(pixels, distances)).max() < 1e-9
    uv32, _ = c.project_torch(torch.tensor(points, dtype=torch.float32))
    assert uv32.dtype == torch.float32


def test_gradients_are_finite_on_the_optical_axis(any_camera):
    c = any_camera
    p = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1e-3], [0.2, -0.1, 1.0]], dtype=torch.float64,
                     requires_grad=True)
    uv, valid = c.project_torch(p)
    assert valid.all() and torch.isfinite(uv).all()
    for coordinate in (0, 1):
        (grad,) = torch.autograd.grad(uv[:, coordinate].sum(), p, retain_graph=True)
        assert torch.isfinite(grad).all()
    jacobian = torch.autograd.functional.jacobian(lambda q: c.project_torch(q)[0], p[:1].detach())[0, :, 0, :]
    assert jacobian[0, 0] > 100 and jacobian[1, 1] > 100 and abs(jacobian[0, 1]) < 1e-9
    q = torch.tensor([[c.cx, c.cy], [c.cx + 10.0, c.cy - 3.0]], dtype=torch.float64, requires_grad=True)
    xyz, _ = c.unproject_torch(q, torch.full((2,), 2.0, dtype=torch.float64))
    assert torch.isfinite(xyz).all()
    (grad,) = torch.autograd.grad(xyz.sum(), q)
    assert torch.isfinite(grad).all()


def test_rays_stay_finite_beyond_the_valid_region(any_camera):
    c = any_camera
    far = np.array([[-5000.0, -4000.0], [c.cx + 3 * c.width, c.cy], [c.cx, c.cy + 1e5]])
    rays = c.rays(far)
    assert np.isfinite(rays).all()
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, rtol=1e-12)
    if c.model != "ocamcalib":  # whose rays extrapolate polynomialC2W beyond the circle
        assert (c.off_axis_angle(rays) <= c.max_angle + 1e-9).all()


def test_in_image_masks(any_camera):
    c = any_camera
    pixels = np.array([[c.cx, c.cy], [-3.0, c.cy], [c.cx, c.height + 2.0]])
    points, valid = c.unproject(pixels, np.ones(3), return_mask=True, in_image=True)
    np.testing.assert_array_equal(valid, [True, False, False])
    _, plain = c.project(points, return_mask=True)
    _, on_sensor = c.project(points, return_mask=True, in_image=True)
    np.testing.assert_array_equal(plain & c.inside_image(c.project(points)), on_sensor)
    assert plain[0] and on_sensor[0] and not on_sensor[1:].any()


def test_interface_shapes_and_attributes(any_camera):
    c = any_camera
    assert isinstance(c, CameraModel) and c.model in {"ocamcalib", "kannala_brandt", "double_sphere", "eucm"}
    assert c.project(np.zeros((2, 5, 3)) + [0, 0, 1]).shape == (2, 5, 2)
    assert c.unproject(np.zeros((4, 3, 2)) + [c.cx, c.cy], np.ones((4, 3))).shape == (4, 3, 3)
    with pytest.raises(ValueError, match=r"points must have shape \(\.\.\., 3\)"):
        c.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"pixels must have shape \(\.\.\., 2\)"):
        c.rays(np.zeros((4, 3)))
    summary = c.describe()
    assert summary["model"] == c.model and summary["size"] == [c.width, c.height]
    assert summary["centre"] == [c.cx, c.cy] and summary["field_of_view_deg"] == 2 * math.degrees(c.max_angle)
    assert c.name in repr(c)


def test_equality_and_hash_go_by_geometry():
    twin = KannalaBrandtCamera(1280, 1024, 290.0, 292.5, 641.3, 509.8, list(KB_K), name="another name")
    assert twin == KB_CAMERA and hash(twin) == hash(KB_CAMERA) and len({twin, KB_CAMERA}) == 1
    assert KannalaBrandtCamera(1280, 1024, 290.0, 292.5, 641.3, 509.8, KB_K, max_angle=2.0) != KB_CAMERA
    assert DoubleSphereCamera(1280, 1024, 350.0, 352.0, 640.0, 512.0, -0.2, 0.57) == DS_CAMERA
    assert DoubleSphereCamera(1280, 1024, 350.0, 352.0, 640.0, 512.0, -0.2, 0.58) != DS_CAMERA
    assert DS_CAMERA != EUCM_CAMERA and KB_CAMERA != "kb"
    a, b = (FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"]) for _ in range(2))
    assert a == b and hash(a) == hash(b) and a != FisheyeCamera.from_file(CALIBRATIONS["egowholemocap"])
    assert KB_CAMERA.key == ("kannala_brandt", 1280, 1024, 641.3, 509.8, 290.0, 292.5, KB_K, KB_CAMERA.max_angle)


@pytest.mark.parametrize("build, message", [
    (lambda: KannalaBrandtCamera(1280, 1024, 0, 300, 640, 512), r"fx must be positive, got 0"),
    (lambda: KannalaBrandtCamera(1280, 1024, 300, 300, 640, 512, (0.1, 0.2)),
     r"k must hold 4 numbers \(k1\.\.k4\), got 2"),
    (lambda: KannalaBrandtCamera(1280.5, 1024, 300, 300, 640, 512), r"width must be a positive whole number"),
    (lambda: KannalaBrandtCamera(1280, 1024, 300, 300, math.nan, 512), r"cx must be a finite number"),
    (lambda: DoubleSphereCamera(1280, 1024, 300, 300, 640, 512, -1.0, 0.5), r"xi must lie in \(-1, 1\]"),
    (lambda: DoubleSphereCamera(1280, 1024, 300, 300, 640, 512, 0.0, 1.5), r"alpha must lie in \[0, 1\]"),
    (lambda: ExtendedUnifiedCamera(1280, 1024, 300, 300, 640, 512, 0.6, 0.0), r"beta must be positive"),
])
def test_bad_parameters_are_named(build, message):
    with pytest.raises(CalibrationError, match=message):
        build()


# ----------------------------------------------------------------------------- Kannala-Brandt fit

def test_kannala_brandt_fit_recovers_a_kannala_brandt_lens():
    fitted, error = kannala_brandt_fit(KB_CAMERA, max_angle=math.radians(120))
    assert error < 1e-8 and fitted.fy / fitted.fx == pytest.approx(KB_CAMERA.fy / KB_CAMERA.fx)
    np.testing.assert_allclose(fitted.k, KB_K, rtol=1e-6)
    assert (fitted.width, fitted.height, fitted.cx, fitted.cy) == (1280, 1024, KB_CAMERA.cx, KB_CAMERA.cy)
    assert fitted.max_angle == math.radians(120)


def test_kannala_brandt_fit_of_the_mo2cap2_lens():
    cam = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    to_90, error_90 = kannala_brandt_fit(cam, max_angle=math.pi / 2)
    whole, error_whole = kannala_brandt_fit(cam)
    assert error_90 < 0.03 and error_whole < 0.04 and whole.max_angle == cam.max_angle
    assert to_90.fx == to_90.fy and (whole.cx, whole.cy) == (cam.cx, cam.cy)
    points = directions([10.0, 45.0, 80.0, 95.0], azimuth_deg=20.0)
    np.testing.assert_allclose(whole.project(points), cam.project(points), atol=0.04)
    with pytest.raises(CalibrationError, match=r"max_angle must be at most the camera's own"):
        kannala_brandt_fit(cam, max_angle=2.0)

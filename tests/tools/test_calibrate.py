"""`egomocap calibrate` and `egomocap calibration --image` on chessboard views rendered through a
known lens (the Mo2Cap2 rig's OCamCalib calibration, 1280x1024, ~190 deg): the fitted
Kannala-Brandt lens projects as the true one within 85 deg of the axis; too few views, inputs
that are no views and bad arguments are one line each; bags give every Nth frame; a view that
fails or wrecks the fit, or is an outlier, is dropped and named; the check picture has its rings
where the lens puts them.
"""

import contextlib
import io
import json
import math
import shutil
import time

import cv2
import numpy as np
import pytest

from ego_msgs_py.calibration_files import load_camera
from ego_msgs_py.fisheye import FisheyeCamera
from egomocap.camera.calibrate import Board, BoardView, calibrate, fit_lens
from egomocap.camera.calibration_check import BOUNDARY_COLOUR, CENTRE_COLOUR, RING_COLOUR
from egomocap.cli import main

from data_files import CALIBRATIONS

BOARD = Board(9, 6, 0.04)
SUPERSAMPLES = 2  # per side: edges anti-aliased over 4 samples a pixel
BACKGROUND, WHITE, BLACK = 110.0, 235.0, 20.0
MARGIN = 0.8  # squares of white around the checker
# (off-axis angle deg, azimuth deg, distance m, tilt about the board's x and y deg, roll deg):
# near the axis, tilted, and near the rim with corners out to 87-92 deg.
POSES = [(0, 0, 0.4, 0, 0, 0), (25, 0, 0.4, 25, 0, 0), (25, 180, 0.4, 0, -30, 0), (35, 90, 0.4, 0, 0, 30),
         (35, 270, 0.4, -20, 0, 0), (20, 60, 0.45, -30, 0, 30), (40, 300, 0.45, 20, 20, -20),
         (55, 45, 0.5, 0, 0, 0), (55, 135, 0.5, 0, 0, 90), (55, 225, 0.5, 0, 0, 0), (55, 315, 0.5, 0, 0, 90),
         (75, 0, 0.6, 0, 0, 90), (75, 180, 0.6, 0, 0, 90), (76, 30, 0.6, 0, 0, 60), (76, 150, 0.6, 0, 0, -60),
         (76, 210, 0.6, 0, 0, 60), (76, 330, 0.6, 0, 0, -60), (72, 90, 0.6, 0, 0, 0), (72, 270, 0.6, 0, 0, 0)]


@pytest.fixture(scope="module")
def truth():
    return FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])


def _pixel_rays(camera):
    """Unit rays (S, H, W, 3) float32 of SUPERSAMPLES^2 points spread over each pixel, and where
    the pixel centre lies in the image circle (the lens shows nothing outside it)."""
    offsets = (np.arange(SUPERSAMPLES) + 0.5) / SUPERSAMPLES - 0.5
    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    rays = [camera.rays(np.stack([u + du, v + dv], -1)).astype(np.float32) for dv in offsets for du in offsets]
    return np.stack(rays), camera.inside_circle(np.stack([u, v], -1))


def _direction(off_axis_deg, azimuth_deg):
    """Unit direction(s) (..., 3) at an off-axis angle and an azimuth in the image (0 right, 90 down)."""
    a, p = np.radians(off_axis_deg), np.radians(azimuth_deg)
    return np.stack([np.sin(a) * np.cos(p), np.sin(a) * np.sin(p), np.cos(a) + 0 * p], -1)


def _directions(max_deg):
    """Unit directions (N, 3) every 1 deg off axis from 0 to ``max_deg``, every 5 deg of azimuth."""
    angle, azimuth = np.meshgrid(np.arange(0.0, max_deg + 1e-9), np.arange(0, 360, 5))
    return _direction(angle, azimuth).reshape(-1, 3)


def _board_pose(off_axis, azimuth, distance, tilt_x, tilt_y, roll):
    """(R, t) taking board coordinates (m, corner (0, 0) at the origin) to the camera frame: the
    board's centre at ``distance`` along the direction, facing the camera, then tilted and rolled."""
    z = _direction(off_axis, azimuth)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    rotation = np.stack([x, np.cross(z, x), z], 1)
    for axis, angle in (([0, 0, 1], roll), ([1, 0, 0], tilt_x), ([0, 1, 0], tilt_y)):
        rotation = rotation @ cv2.Rodrigues(np.array(axis, float) * math.radians(angle))[0]
    centre = np.array([(BOARD.columns - 1) / 2, (BOARD.rows - 1) / 2, 0.0]) * BOARD.square
    return rotation, z * distance - rotation @ centre


def _render_view(rays, inside, pose):
    """A grey frame (H, W) uint8 of the board in ``pose``: each ray meets the board plane, and the
    checker's colour there is averaged over the pixel's supersamples."""
    rotation, translation = _board_pose(*pose)
    along = rays @ rotation.astype(np.float32)  # the rays in board axes
    origin = (rotation.T @ translation).astype(np.float32)
    depth = origin[2] / along[..., 2]
    bx = (depth * along[..., 0] - origin[0]) / BOARD.square + 1  # in squares, 0 at the checker's edge
    by = (depth * along[..., 1] - origin[1]) / BOARD.square + 1
    on_board = (depth > 0) & (bx > -MARGIN) & (bx < BOARD.columns + 1 + MARGIN) & (by > -MARGIN) & (
        by < BOARD.rows + 1 + MARGIN)
    checker = (bx >= 0) & (bx < BOARD.columns + 1) & (by >= 0) & (by < BOARD.rows + 1)
    black = checker & ((np.floor(bx) + np.floor(by)) % 2 == 0)
    shade = np.where(on_board, np.where(black, BLACK, WHITE), BACKGROUND).mean(0)
    return np.round(shade * inside).astype(np.uint8)


@pytest.fixture(scope="module")
def views(tmp_path_factory, truth):
    """The POSES rendered, as view_NN.png in a folder, and a frame of the lens with no board."""
    folder = tmp_path_factory.mktemp("views")
    rays, inside = _pixel_rays(truth)
    for index, pose in enumerate(POSES):
        cv2.imwrite(str(folder / f"view_{index:02d}.png"), _render_view(rays, inside, pose))
    blank = np.round(BACKGROUND * inside).astype(np.uint8)
    return folder, blank


def _run(*args):
    """``egomocap ARGS`` in this process: (exit status, stdout, stderr's lines)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return code, out.getvalue(), err.getvalue().strip().splitlines()


@pytest.fixture(scope="module")
def calibrated(views, tmp_path_factory):
    """`egomocap calibrate` over the views' folder, which holds a text file and a board-less frame
    too: (exit status, stdout, stderr lines, the written calibration, seconds)."""
    folder, blank = views
    inputs = tmp_path_factory.mktemp("inputs")
    for view in folder.iterdir():
        shutil.copy(view, inputs)
    (inputs / "notes.txt").write_text("not an image\n")
    cv2.imwrite(str(inputs / "blank.png"), blank)
    out = tmp_path_factory.mktemp("out") / "lens.yaml"
    began = time.perf_counter()
    code, stdout, stderr = _run("calibrate", inputs, "--board", "9x6", "--square", BOARD.square, "--out", out)
    return code, stdout, stderr, out, time.perf_counter() - began


@pytest.mark.slow
def test_recovers_the_lens_within_85_deg_of_the_axis(calibrated, truth):
    code, stdout, stderr, out, seconds = calibrated
    assert code == 0, stderr
    recovered = load_camera(out)
    assert (recovered.width, recovered.height) == (truth.width, truth.height)
    assert load_camera(out.with_name("lens.camera_info.yaml")) == recovered
    directions = _directions(85.0)
    uv, valid = recovered.project(directions, return_mask=True)
    error = np.linalg.norm(uv - truth.project(directions), axis=-1)
    rms = float(stdout.split("rms reprojection error")[1].split()[0])
    used = sum(line.startswith("used ") for line in stdout.splitlines())
    rejected = [line for line in stdout.splitlines() if line.startswith("rejected ")]
    covered = float(stdout.split("corners up to")[1].split()[0])
    rim = _direction(*np.meshgrid(np.arange(86.0, 95.5), np.arange(0, 360, 5))).reshape(-1, 3)
    rim_error = np.linalg.norm(recovered.project(rim) - truth.project(rim), axis=-1)
    print(f"\nwithin 85 deg: median {np.median(error):.3f} px, max {error.max():.3f} px; 86-95 deg (beyond the "
          f"corners): max {rim_error.max():.2f} px; rms {rms:.3f} px; {used} views used, {len(rejected)} "
          f"rejected; corners up to {covered:.1f} deg; {seconds:.1f} s")
    assert valid.all()
    assert np.median(error) < 1.5 and error.max() < 3.0
    assert rms < 0.5 and used >= len(POSES) - 2
    assert 85.0 <= covered <= 88.0
    assert [line.split()[-1] for line in stdout.splitlines() if line.startswith("wrote")] == [
        str(out), str(out.with_name("lens.camera_info.yaml"))]


def test_lists_inputs_that_are_no_views_with_their_reasons(calibrated):
    _, stdout, _, _, _ = calibrated
    reasons = {line.split()[1].rsplit("/", 1)[-1]: line.split(None, 2)[2] for line in stdout.splitlines()
               if line.startswith("rejected ")}
    assert reasons["notes.txt"] == "not an image file (suffix .txt)"
    assert reasons["blank.png"] == "no 9x6 board found"


def test_a_kannala_brandt_file_prints_its_figures(calibrated):
    _, _, _, out, _ = calibrated
    code, stdout, stderr = _run("calibration", out, "--json")
    assert code == 0, stderr
    figures = json.loads(stdout)
    assert figures["model"] == "kannala_brandt" and figures["size"] == [1280, 1024] and len(figures["k"]) == 4
    assert figures["radius_px_at_0_30_60_90_deg"] == pytest.approx([0.0, 153.6, 309.8, 478.6], abs=1.5)
    assert figures["round_trip_max_px"] < 0.01


def test_fewer_than_8_views_is_one_line_naming_them(views, tmp_path):
    folder, _ = views
    for view in sorted(folder.iterdir())[:5]:
        shutil.copy(view, tmp_path)
    code, _, stderr = _run("calibrate", tmp_path, "--board", "9x6", "--square", 0.04, "--out", tmp_path / "lens.yaml")
    assert code == 2 and len(stderr) == 1, stderr
    assert stderr[0].startswith("egomocap calibrate: error: only 5 of 5 images show the 9x6 board (")
    assert all(f"view_{i:02d}.png" in stderr[0] for i in range(5)) and "at least 8" in stderr[0]
    assert not (tmp_path / "lens.yaml").exists()


def test_bad_input_is_one_line_and_exit_2(views, tmp_path):
    folder, _ = views
    (tmp_path / "empty").mkdir()
    cases = {
        str(tmp_path / "none"): [tmp_path / "none", "--board", "9x6", "--square", 0.04, "--out", tmp_path / "a.yaml"],
        "no readable images": [tmp_path / "empty", "--board", "9x6", "--square", 0.04, "--out", tmp_path / "a.yaml"],
        "--board": [folder, "--board", "9by6", "--square", 0.04, "--out", tmp_path / "a.yaml"],
        "--square": [folder, "--board", "9x6", "--square", "-0.04", "--out", tmp_path / "a.yaml"],
        ".yaml or .yml": [folder, "--board", "9x6", "--square", 0.04, "--out", tmp_path / "a.json"],
    }
    for what, args in cases.items():
        code, _, stderr = _run("calibrate", *args)
        assert code == 2 and len(stderr) == 1 and stderr[0].startswith("egomocap calibrate: error: "), (what, stderr)
        assert what in stderr[0], (what, stderr)


def test_bags_give_every_nth_frame_of_the_topic(views, tmp_path):
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    from ego_msgs_py import convert

    folder, _ = views
    chosen = [0, 1, 2, 3, 6, 7, 9, 11, 13, 17]
    topic, bag = "/camera/image/compressed", tmp_path / "views_bag"
    with Writer(bag, version=9) as writer:
        connection = writer.add_connection(topic, "sensor_msgs/msg/CompressedImage",
                                           typestore=get_typestore(Stores.ROS2_JAZZY))
        for index in range(2 * len(chosen)):  # each view twice in a row: 1 frame in 2 is each view once
            image = cv2.imread(str(folder / f"view_{chosen[index // 2]:02d}.png"), cv2.IMREAD_GRAYSCALE)
            writer.write(connection, (index + 1) * 10**8, serialize_message(convert.numpy_to_compressed(image, "png")))
    report = calibrate([bag], BOARD, tmp_path / "lens.yaml", topic=topic, max_bag_views=len(chosen))
    assert report.notes == [f"frames                  1 in 2 of the 20 on {topic} (at most 10 are tried)"]
    assert sorted(name for name, _, _ in report.fit.views) == sorted(f"{bag} frame {2 * i}" for i in range(10))
    assert report.fit.rms_px < 0.5 and not report.rejected
    code, _, stderr = _run("calibrate", bag, "--board", "9x6", "--square", 0.04, "--out", tmp_path / "b.yaml",
                           "--topic", "/camera/image")
    assert code == 2 and stderr == [f"egomocap calibrate: error: bag {bag}: no topic /camera/image (has {topic})"]


def _projected_view(camera, name, pose, noise_px, rng):
    rotation, translation = _board_pose(*pose)
    corners = BOARD.object_points()[:, 0] @ rotation.T + translation
    return BoardView(name, (camera.project(corners) + rng.normal(0.0, noise_px, (len(corners), 2)))[:, None])


@pytest.mark.parametrize("bad, good_views, reason", [
    ("one point", 9, "ill-conditioned (Cannot compute the initial pose: the view is degenerate)"),  # OpenCV names it
    ("radial line", 12, "ill-conditioned (the fit fails with it and runs without it)"),  # OpenCV names none
    ("radial line", 9, "wrecks the fit (RMS "),  # here the fit runs, to 5.6 px
    ("noisy", 9, "outlier RMS "),
])
def test_a_view_that_fails_or_wrecks_the_fit_or_is_an_outlier_is_dropped_and_named(truth, bad, good_views, reason):
    rng = np.random.default_rng(0)
    views = [_projected_view(truth, f"view {i}", pose, 0.1, rng) for i, pose in enumerate(POSES[:good_views])]
    corners = {
        "one point": np.full((BOARD.columns * BOARD.rows, 1, 2), 700.0),
        # on one line through the principal point: the board's plane cannot be found from it
        "radial line": np.stack([truth.cx + np.linspace(20, 300, 54), truth.cy + np.linspace(10, 150, 54)],
                                -1)[:, None],
        "noisy": _projected_view(truth, "", POSES[3], 3.0, rng).corners,
    }[bad]
    views.insert(4, BoardView(bad, corners))
    fit = fit_lens(views, BOARD, (truth.width, truth.height))
    assert [(r.name, r.reason[:len(reason)]) for r in fit.rejected] == [(bad, reason)]
    assert fit.rms_px < 0.2 and len(fit.views) == good_views
    if bad == "noisy":
        assert fit.rejected[0].reason.endswith("px: 3x the median view's, at least 0.5 px)")


def _colour_near(picture, uv, colour, radius=2):
    """Whether a pixel within ``radius`` of ``uv`` has about ``colour`` (anti-aliased lines)."""
    u, v = np.round(uv).astype(int)
    patch = picture[v - radius:v + radius + 1, u - radius:u + radius + 1].reshape(-1, 3).astype(int)
    return np.abs(patch - colour).max(axis=1).min() <= 40


def test_the_check_picture_has_its_rings_where_the_lens_puts_them(views, tmp_path, truth):
    folder, _ = views
    code, stdout, stderr = _run("calibration", CALIBRATIONS["mo2cap2"], "--image", folder / "view_13.png",
                                "--out", tmp_path / "check.png")
    assert code == 0, stderr
    assert stdout.splitlines()[-1].split() == ["check_image", str(tmp_path / "check.png")]
    picture = cv2.imread(str(tmp_path / "check.png"), cv2.IMREAD_COLOR)
    frame = cv2.imread(str(folder / "view_13.png"), cv2.IMREAD_COLOR)
    assert picture.shape == frame.shape == (1024, 1280, 3)
    for angle in (30, 60, 90):  # straight down and left of the centre: no label there
        for azimuth in (90, 180):
            assert _colour_near(picture, truth.project(_direction(angle, azimuth)), RING_COLOUR), (angle, azimuth)
    assert _colour_near(picture, (truth.cx - truth.image_circle_radius, truth.cy), BOUNDARY_COLOUR)
    assert _colour_near(picture, (truth.cx + 5, truth.cy), CENTRE_COLOUR)
    u, v = np.round(truth.project(_direction(75, 135)))  # between the rings of 70 and 80 deg, down and left
    between = np.s_[int(v) - 8:int(v) + 9, int(u) - 8:int(u) + 9]
    assert (picture[between] == frame[between]).all()


def test_a_check_frame_of_another_size_is_one_line_naming_both(tmp_path):
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((480, 640, 3), np.uint8))
    code, _, stderr = _run("calibration", CALIBRATIONS["mo2cap2"], "--image", tmp_path / "small.png",
                           "--out", tmp_path / "check.png")
    assert code == 2 and stderr == [f"egomocap calibration: error: frame {tmp_path / 'small.png'} is 640x480 px but "
                                    "the calibration is for 1280x1024 px"]
    code, _, stderr = _run("calibration", CALIBRATIONS["mo2cap2"], "--image", tmp_path / "small.png")
    assert code == 2 and stderr == ["egomocap calibration: error: --image FRAME and --out PNG go together"]
    assert not (tmp_path / "check.png").exists()

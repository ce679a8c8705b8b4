import cv2
import numpy as np
import pytest

from egomocap.eval.plots import (
    ERROR_PLOT_SIZE,
    GROUND_TRUTH_COLOUR,
    METHOD_COLOURS,
    TRAJECTORY_PLOT_SIZE,
    error_over_time,
    trajectory_with_skeletons,
)
from egomocap.synth.dataset import egocentric_clip

from data_files import WALK

FPS = 25.0


@pytest.fixture(scope="module")
def walk():
    """Ground truth of a real walk and two "methods": jittered, and drifting away from it."""
    clip, _, _ = egocentric_clip(WALK)
    gt = clip.joints
    jittered = gt + np.random.default_rng(0).normal(0.0, 0.02, gt.shape)
    drifting = gt + np.array([0.004, 0.002, 0.0]) * np.arange(len(gt))[:, None, None]
    return gt, {"jittered": jittered, "drifting": drifting}


def per_frame_errors_mm(predictions, gt):
    return {name: 1000.0 * np.linalg.norm(pose - gt, axis=-1).mean(axis=-1) for name, pose in predictions.items()}


def pixels_of(image, colour, tolerance=12):
    """How many pixels have (nearly) this BGR colour; anti-aliased edges blend, line cores do not."""
    return int((np.abs(image.astype(int) - colour) <= tolerance).all(axis=-1).sum())


def assert_written_picture(image, path, size):
    assert image.shape == (*size, 3) and image.dtype == np.uint8
    np.testing.assert_array_equal(cv2.imread(str(path)), image)  # returned BGR, as written
    not_background = (image != 255).any(axis=-1).mean()
    assert 0.02 < not_background < 0.6, not_background


def test_error_over_time_writes_the_chart(walk, tmp_path):
    gt, predictions = walk
    path = tmp_path / "nested" / "errors.png"
    image = error_over_time(per_frame_errors_mm(predictions, gt), FPS, path, title="02_01")
    assert_written_picture(image, path, ERROR_PLOT_SIZE)


def test_error_over_time_draws_each_method_in_its_colour(walk, tmp_path):
    gt, predictions = walk
    errors = per_frame_errors_mm(predictions, gt)
    image = error_over_time(errors, FPS, tmp_path / "errors.png")
    legend_only = error_over_time({name: np.full_like(e, np.nan) for name, e in errors.items()}, FPS,
                                  tmp_path / "legend_only.png")
    for colour in METHOD_COLOURS[:len(errors)]:
        assert pixels_of(legend_only, colour) > 0  # the legend swatch
        assert pixels_of(image, colour) > pixels_of(legend_only, colour) + 500  # and its line


def test_error_over_time_leaves_nan_gaps(walk, tmp_path):
    gt, predictions = walk
    errors = per_frame_errors_mm(predictions, gt)
    gappy = {name: e.copy() for name, e in errors.items()}
    gappy["jittered"][:5] = np.nan
    gappy["jittered"][20:50] = np.nan
    gappy["jittered"][51:60] = np.nan  # frame 50 stands alone
    gappy["drifting"][::2] = np.nan    # no two neighbours finite: dots only
    full = error_over_time(errors, FPS, tmp_path / "full.png")
    image = error_over_time(gappy, FPS, tmp_path / "gappy.png")
    for colour in METHOD_COLOURS[:2]:
        assert 0 < pixels_of(image, colour) < 0.8 * pixels_of(full, colour)


def test_error_over_time_one_frame_and_constant_errors(tmp_path):
    image = error_over_time({"one frame": np.array([12.0])}, FPS, tmp_path / "one.png")
    assert pixels_of(image, METHOD_COLOURS[0]) > 0
    error_over_time({"zero": np.zeros(10)}, FPS, tmp_path / "zero.png")


@pytest.mark.parametrize("errors, fps, problem", [
    ({}, FPS, "no methods"),
    ({"a": np.ones(10), "b": np.ones(9)}, FPS, "errors_mm\\['b'\\] has 9 frames, errors_mm\\['a'\\] 10"),
    ({"a": np.ones((10, 2))}, FPS, r"errors_mm\['a'\] must be a non-empty 1-D array"),
    ({"a": np.ones(0)}, FPS, "non-empty"),
    ({"a": np.ones(10)}, 0.0, "fps"),
    ({str(i): np.ones(10) for i in range(len(METHOD_COLOURS) + 1)}, FPS, "distinct colours"),
])
def test_error_over_time_rejects_bad_input(errors, fps, problem, tmp_path):
    with pytest.raises(ValueError, match=problem):
        error_over_time(errors, fps, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_trajectory_writes_both_views_with_all_colours(walk, tmp_path):
    gt, predictions = walk
    path = tmp_path / "trajectory.png"
    image = trajectory_with_skeletons(gt, predictions, path, every=25, title="02_01")
    assert_written_picture(image, path, TRAJECTORY_PLOT_SIZE)
    # Top view left of the middle, side view right of it; the legend (short names) lies past x = W - 200.
    middle = image.shape[1] // 2 - 80
    left, right = image[:, :middle], image[:, middle:image.shape[1] - 200]
    for colour in (GROUND_TRUTH_COLOUR, *METHOD_COLOURS[:len(predictions)]):
        assert pixels_of(left, colour) > 100 and pixels_of(right, colour) > 100  # in both panels


def test_trajectory_draws_skeletons_every_few_frames(walk, tmp_path):
    gt, predictions = walk
    jittered = {"jittered": predictions["jittered"]}
    sparse = trajectory_with_skeletons(gt, jittered, tmp_path / "sparse.png", every=len(gt))
    dense = trajectory_with_skeletons(gt, jittered, tmp_path / "dense.png", every=6)
    assert pixels_of(dense, METHOD_COLOURS[0]) > 3 * pixels_of(sparse, METHOD_COLOURS[0])


def test_trajectory_skips_nan_frames(walk, tmp_path):
    gt, predictions = walk
    gt = gt.copy()
    gt[10:15] = np.nan
    gappy = {name: pose.copy() for name, pose in predictions.items()}
    gappy["jittered"][::2] = np.nan
    gappy["drifting"][25, 3] = np.nan  # one joint of a drawn skeleton
    gappy["lost"] = np.full_like(gt, np.nan)
    image = trajectory_with_skeletons(gt, gappy, tmp_path / "gappy.png", every=5)
    assert pixels_of(image, METHOD_COLOURS[0]) > 500
    assert pixels_of(image, METHOD_COLOURS[2]) > 0  # a method with no finite frame: legend only


@pytest.mark.parametrize("make_input, problem", [
    (lambda gt, p: (gt, {}), "no methods"),
    (lambda gt, p: (gt, {"short": p["jittered"][:-1]}), r"predictions\['short'\] has shape"),
    (lambda gt, p: (gt[:, :14], p), "gt_global must be"),
    (lambda gt, p: (np.full_like(gt, np.nan), p), "no frame with a finite Neck"),
])
def test_trajectory_rejects_bad_input(walk, make_input, problem, tmp_path):
    gt, predictions = make_input(*walk)
    with pytest.raises(ValueError, match=problem):
        trajectory_with_skeletons(gt, predictions, tmp_path / "bad.png")


def test_trajectory_rejects_a_bad_interval(walk, tmp_path):
    gt, predictions = walk
    for every in (0, 2.5):
        with pytest.raises(ValueError, match="every"):
            trajectory_with_skeletons(gt, predictions, tmp_path / "bad.png", every=every)

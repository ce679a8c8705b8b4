"""Any calibrated camera in, the model's camera seen: the estimator maps each frame of the
wearer's camera into the camera the network was trained on, with one table per calibration, and
gives rays and local poses back in the wearer's camera frame."""

import json

import cv2
import numpy as np
import pytest

from ego_msgs_py.crop import MO2CAP2_CROP, heatmap_camera
from ego_msgs_py.fisheye import FisheyeCamera, load_camera
from ego_pose_estimator.camera_remap import InputRemap, heatmap_resampling
from ego_pose_estimator.estimator import load_estimator

from data_files import CALIBRATIONS


def moved_centre(path, du, name):
    """The same lens with its centre moved ``du`` px along u, as a rig whose lens sits elsewhere."""
    data = json.loads(path.read_text())
    data["intrinsic"][0][2] += du
    data["name"] = name
    return FisheyeCamera.from_dict(data)


def seen_by(frame, source, target):
    """``frame`` of ``source`` as ``target`` sees it: each target pixel's ray read from ``source``
    (the inverse of what the estimator does, written here without its table)."""
    u, v = np.meshgrid(np.arange(target.width, dtype=np.float64), np.arange(target.height, dtype=np.float64))
    uv = np.stack([u, v], -1)
    read, projects = source.project(target.rays(uv), return_mask=True)
    read[~(projects & target.inside_circle(uv) & source.inside_circle(read))] = -100.0
    return cv2.remap(frame, read[..., 0].astype(np.float32), read[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT)


@pytest.fixture(scope="module")
def frame():
    """A rendered body in a room, full resolution, through the training camera."""
    from egomocap.render import FisheyeRenderer
    from egomocap.render.body import MEAN_LOCAL_POSE
    from egomocap.render.scene import standing_world_from_camera
    from egomocap.synth.headcam import HeadCamera

    renderer = FisheyeRenderer.from_file(CALIBRATIONS["mo2cap2"])
    return renderer.render(MEAN_LOCAL_POSE, HeadCamera().camera_from_head(),
                           standing_world_from_camera(MEAN_LOCAL_POSE), 0, "full").image


def test_the_heatmap_camera_is_the_mo2cap2_rig_file():
    assert heatmap_camera() == load_camera(CALIBRATIONS["mo2cap2"])
    assert heatmap_camera() != load_camera(CALIBRATIONS["egowholemocap"])


def test_the_training_camera_is_not_remapped_and_gives_the_plain_outputs(frame):
    estimator = load_estimator("shipped", load_camera(CALIBRATIONS["mo2cap2"]))
    assert estimator.input_remap is None
    crop = cv2.resize(MO2CAP2_CROP.crop_image(frame), (256, 256), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(estimator.estimate(frame).heatmaps, estimator.estimate_crops(crop[None]).heatmaps)


def test_a_moved_centre_is_undone_by_the_remap(frame):
    """The frame as a rig with its centre 45 px left sees it, mapped back: the network's input is
    the training camera's crop again (but for a strip the moved lens does not see and the
    interpolation), and the pose matches the training camera's within a few millimetres."""
    canonical = heatmap_camera()
    moved = moved_centre(CALIBRATIONS["mo2cap2"], -45.0, "moved")
    seen = seen_by(frame, canonical, moved)
    plain = load_estimator("shipped", canonical)
    remapped = load_estimator("shipped", moved)
    assert remapped.input_remap is not None and remapped.input_remap.coverage > 0.97
    crop = plain.preprocess(frame)
    again = remapped.preprocess(seen)
    inside = np.abs(again - crop).mean(axis=-1)[0] < 1.0
    assert inside.mean() > 0.9, "the remapped input differs from the training camera's crop"
    want, got = plain.estimate(frame), remapped.estimate(seen)
    assert np.linalg.norm(got.local_pose - want.local_pose, axis=-1).max() < 0.03
    # Fed as it is (no remap), the moved frame is a worse input: the reason for the table.
    as_is = plain.estimate(seen)
    assert (np.linalg.norm(as_is.local_pose - want.local_pose, axis=-1).mean()
            > 2 * np.linalg.norm(got.local_pose - want.local_pose, axis=-1).mean())


def test_another_size_is_accepted_and_a_mismatched_frame_is_named(frame):
    from ego_msgs_py.lens_models import KannalaBrandtCamera

    lens = KannalaBrandtCamera(872, 872, 259.0, 259.0, 435.5, 435.5, k=(0.0, 0.0, 0.0, 0.0), name="equidistant 872")
    estimator = load_estimator("shipped", lens)
    seen = seen_by(frame, heatmap_camera(), lens)
    out = estimator.estimate(seen)
    assert out.heatmaps.shape == (1, 15, 64, 64) and np.isfinite(out.local_pose).all()
    with pytest.raises(ValueError, match=r"image 0 is 1280x1024 px, expected 872x872 \(the calibration's size\)"):
        estimator.estimate(frame)


def test_pixels_the_wearers_lens_does_not_see_are_black():
    from ego_msgs_py.lens_models import KannalaBrandtCamera

    narrow = KannalaBrandtCamera(1280, 1024, 400.0, 400.0, 639.5, 511.5, max_angle=np.radians(60.0), name="narrow")
    remap = InputRemap(narrow, heatmap_camera(), MO2CAP2_CROP)
    out = remap(np.full((1024, 1280, 3), 200, np.uint8))
    rays = heatmap_camera().rays(MO2CAP2_CROP.grid_centres(256))
    angle = np.degrees(np.arccos(np.clip(rays[..., 2], -1, 1)))
    assert (out[angle > 62] == 0).all() and (out[angle < 55] == 200).all()
    assert 0.1 < remap.coverage < 0.5


def test_heatmaps_of_a_model_on_another_camera_land_on_the_heatmap_cameras_grid():
    """A model that saw the wearer's camera as it is: its heatmaps are resampled onto the grid of
    the heatmap camera, so that a joint's cell there looks along the same ray."""
    moved = moved_centre(CALIBRATIONS["mo2cap2"], -45.0, "moved")
    assert heatmap_resampling(heatmap_camera(), MO2CAP2_CROP, heatmap_camera(), MO2CAP2_CROP) is None
    xs, ys = heatmap_resampling(moved, MO2CAP2_CROP, heatmap_camera(), MO2CAP2_CROP)
    point = np.array([0.3, 0.4, 1.0])
    cell = MO2CAP2_CROP.fisheye_to_grid(heatmap_camera().project(point), 64)
    i, j = np.round(cell[::-1]).astype(int)
    on_model = MO2CAP2_CROP.fisheye_to_grid(moved.project(point), 64)
    # The model's heatmap cell the published cell reads is the one that looks along the point's ray.
    assert np.hypot(xs[i, j] - on_model[0], ys[i, j] - on_model[1]) < 1.0


def test_a_network_trained_on_another_camera_sees_that_camera(tmp_path):
    """train-estimator keeps the calibration's text in the model's record: the estimator maps
    frames into that camera, and its heatmaps onto the heatmap camera's grid."""
    import torch

    from ego_pose_estimator.network import EgoPoseNet, save_model

    moved_file = tmp_path / "moved.json"
    data = json.loads(CALIBRATIONS["mo2cap2"].read_text())
    data["intrinsic"][0][2] -= 45.0
    moved_file.write_text(json.dumps(data))
    torch.manual_seed(0)
    save_model(EgoPoseNet().eval(), tmp_path / "moved.pt", {"data": {"calibration": "moved.json",
                                                                   "calibration_text": moved_file.read_text()}})
    estimator = load_estimator(tmp_path / "moved.pt", heatmap_camera())
    assert estimator.model_camera == load_camera(moved_file) and estimator.input_remap is not None
    assert estimator.estimate(np.zeros((1024, 1280, 3), np.uint8)).heatmaps.shape == (1, 15, 64, 64)
    assert load_estimator(tmp_path / "moved.pt", load_camera(moved_file)).input_remap is None
    save_model(EgoPoseNet().eval(), tmp_path / "unknown.pt", {"data": {"calibration": "mine.json",
                                                                     "calibration_sha256": "0" * 64}})
    with pytest.raises(ValueError, match="trained on calibration mine.json, which its record does not keep"):
        load_estimator(tmp_path / "unknown.pt", heatmap_camera())

"""`egomocap train-estimator`: augmentation moves the labels with the image (mirror swapping left
and right), the render cache is reused only when it matches, and a short run writes a model that
loads with weights_only, with its record, and resumes from its checkpoint."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.fisheye import FisheyeCamera
from ego_msgs_py.skeleton import JOINT_INDEX
from ego_pose_estimator.network import cell_rays
from egomocap.cli import main
from egomocap.synth.dataset import build_dataset
from egomocap.train.augment import Augmenter
from egomocap.train.estimator import joint_position_loss
from egomocap.train.renders import JpegImages, RenderCache, build_cache
from egomocap.train.validation import validation_figures

from data_files import CALIBRATIONS, REPO_MOCAP
from reference_doc import check_report_keys

TRAIN_CLIP = REPO_MOCAP / "cmu_bvh_iclone/subjects/007/007_01.bvh"  # subject 007: train split
VAL_CLIP = REPO_MOCAP / "cmu_bvh_iclone/subjects/005/005_01.bvh"    # subject 005: val split


def _dot_image(uv, radius=3):
    image = np.zeros((256, 256, 3), np.uint8)
    x, y = MO2CAP2_CROP.fisheye_to_grid(uv, 256)
    cv2.circle(image, (int(round(x * 16)), int(round(y * 16))), radius * 16, (255, 255, 255), -1, shift=4)
    return image


@pytest.mark.parametrize("roll_deg, zoom, mirror, shift", [(0.0, 1.0, False, (0, 0)), (10.0, 1.06, False, (0, 0)),
                                                           (-8.0, 0.93, True, (0, 0)), (5.0, 1.1, True, (-35, 30))])
def test_augmented_labels_follow_the_image(camera, roll_deg, zoom, mirror, shift):
    rng = np.random.default_rng(0)
    joints = camera.project(np.array([[0.25, 0.35, 0.3]] * 15) + rng.normal(0, 0.1, (15, 3)) * [1, 1, 0])
    hand = JOINT_INDEX["R_wrist"]
    augment = Augmenter(camera, partial_crops=0.0, max_shift_px=50.0)
    angle = np.radians(roll_deg)
    rotation = zoom * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    maps = rotation @ np.diag([-1.0 if mirror else 1.0, 1.0])
    augment.geometry = lambda rng, count: (np.repeat(maps[None], count, 0), np.full(count, mirror))
    augment.shifts = lambda rng, count: np.repeat(np.array([shift], float), count, 0)
    x, heatmaps, distances, rays = augment(_dot_image(joints[hand])[None], joints[None], np.arange(15.0)[None],
                                           np.ones((1, 15), bool), rng)
    image = x[0].mean(0).numpy()
    ys, xs = np.nonzero(image > 0.5)
    dot = MO2CAP2_CROP.grid_to_fisheye(np.array([xs.mean(), ys.mean()]), 256)
    label = JOINT_INDEX["L_wrist"] if mirror else hand  # a mirrored right wrist looks like a left one
    peak = MO2CAP2_CROP.heatmap_peaks(heatmaps[0].numpy())[0][label]
    assert np.linalg.norm(peak - dot) < 6.0  # fisheye pixels: 1.5 px of the 256 input
    assert distances[0, label] == hand  # the distance travels with its joint
    # The target ray is the calibration's ray through the joint's pixel in the augmented image.
    assert np.degrees(np.arccos(np.clip(rays[0, label].numpy() @ camera.rays(dot), -1, 1))) < 0.5
    assert x.is_contiguous(memory_format=torch.channels_last) and x.shape == (1, 3, 256, 256)


def test_principal_point_shifts_stay_within_their_disc(camera):
    shifts = Augmenter(camera, max_shift_px=50.0).shifts(np.random.default_rng(0), 2000)
    radius = np.linalg.norm(shifts, axis=1)
    assert radius.max() <= 50.0 and radius.max() > 48.0 and np.abs(shifts.mean(0)).max() < 3.0
    assert not Augmenter(camera).shifts(np.random.default_rng(0), 4).any()


def test_chromatic_aberration_fringes_grow_toward_the_rim():
    from egomocap.train.augment import chromatic_aberration

    image = np.zeros((256, 256, 3), np.uint8)
    image[:, 27:30] = image[:, 227:230] = 255  # white lines 100 px either side of the centre
    fringed = chromatic_aberration(image, (128.0, 128.0), 0.01).astype(float)
    columns = np.arange(256.0)
    for side in (slice(0, 128), slice(128, 256)):
        red, blue = (np.average(columns[side], weights=fringed[128, side, c]) for c in (0, 2))
        offset = np.average(columns[side], weights=fringed[128, side, 1]) - 128.0
        # Red pushed out by 1 %, blue pulled in by as much: 1 px each at 100 px from the centre.
        assert red - 128.0 == pytest.approx(offset * 1.01, abs=0.1)
        assert blue - 128.0 == pytest.approx(offset * 0.99, abs=0.1)
    assert (fringed[..., 1] == image[..., 1]).all()


def test_occluders_cover_part_of_some_images_and_keep_the_labels(camera):
    augment = Augmenter(camera, partial_crops=0.0, occluders=1.0)
    images = np.random.default_rng(0).integers(0, 256, (4, 256, 256, 3), dtype=np.uint8)
    before = images.copy()
    augment.occlude(images, np.random.default_rng(1))
    changed = (images != before).any(-1).mean((1, 2))
    assert (changed > 0.005).all() and changed.max() < 0.5  # an ellipse 10-40 % across on each


def test_a_partial_crop_blackens_one_side_and_drops_the_heatmaps_beyond_it(camera):
    rng = np.random.default_rng(3)
    across, along = [20, 45, 70, 100, 128, 156, 186, 211, 236], [20, 45, 70, 186, 211, 236]
    grid = np.array([(x, 128) for x in across] + [(128, y) for y in along], float)  # a cross to every side
    joints = MO2CAP2_CROP.grid_to_fisheye(grid, 256)
    assert camera.inside_circle(joints).all()
    augment = Augmenter(camera, partial_crops=1.0)
    augment.geometry = lambda rng, count: (np.repeat(np.eye(2)[None], count, 0), np.zeros(count, bool))
    cuts = 0
    for _ in range(8):
        x, heatmaps, _, rays = augment(np.full((1, 256, 256, 3), 200, np.uint8), joints[None], np.ones((1, 15)),
                                       np.ones((1, 15), bool), rng)
        dark = x[0].mean(0).numpy() < -0.9  # black (-1 after normalisation)
        columns, rows = dark.all(0), dark.all(1)
        assert 0.04 < dark.mean() < 0.31 and (columns.any() or rows.any())  # one straight band
        cells = np.round(grid).astype(int)
        cut = dark[cells[:, 1], cells[:, 0]]
        peaks = heatmaps[0].numpy().reshape(15, -1).max(1)
        assert np.all(peaks[cut] == 0) and np.all(peaks[~cut] > 0.5)
        norms = np.linalg.norm(rays[0].numpy(), axis=-1)
        assert np.all(norms[cut] == 0) and np.allclose(norms[~cut], 1.0)  # no target for a joint cut away
        cuts += cut.sum()
    assert cuts >= 8  # most cuts reach a joint


def test_joint_position_loss_measures_the_mean_decodings_3d_error(camera):
    rng = np.random.default_rng(2)
    points = np.array([0.2, 0.3, 0.8]) + rng.normal(0, 0.2, (2, 15, 3)) * [1, 1, 0]
    uv, distances = camera.project(points), np.linalg.norm(points, axis=-1)
    grid = torch.from_numpy(cell_rays(camera, MO2CAP2_CROP, MO2CAP2_CROP.heatmap_size).astype(np.float32))
    rays = torch.from_numpy(camera.rays(uv).astype(np.float32))
    target = torch.from_numpy(distances.astype(np.float32))
    maps = torch.from_numpy(MO2CAP2_CROP.gaussian_heatmaps(uv, 1.5))
    assert joint_position_loss(maps, target, rays, target, grid) < 1e-3  # a Gaussian's mean is its centre
    # Distances 10 % long: each joint 10 % of its distance off, along its ray.
    longer = joint_position_loss(maps, 1.1 * target, rays, target, grid)
    assert longer.item() == pytest.approx(0.1 * distances.mean(), rel=1e-3)
    # A joint without a target ray counts for nothing, however wrong.
    rays[0, 3] = 0.0
    wild = target.clone()
    wild[0, 3] = 50.0
    without = joint_position_loss(maps, 1.1 * wild, rays, target, grid)
    assert without.item() == pytest.approx(0.1 * np.delete(distances.ravel(), 3).mean(), rel=1e-3)
    # The gradient reaches the heatmaps (their shape moves the mean) and the distances.
    shifted = torch.from_numpy(MO2CAP2_CROP.gaussian_heatmaps(uv + [24.0, 0.0], 1.5)).requires_grad_()
    near = target.clone().requires_grad_()
    joint_position_loss(shifted, near, rays, target, grid).backward()
    assert shifted.grad.abs().sum() > 0 and near.grad.abs().sum() > 0


def test_the_progress_line_counts_the_time_left_from_this_runs_own_steps():
    import time

    from egomocap.train.estimator import _progress_line
    started = time.monotonic() - 60.0  # a minute for 1000 steps, resumed at step 5000 of 8000
    line = _progress_line(6000, 8000, [1.8, 0.034], 100.0, started, first_step=5000)
    assert "step 6000/8000" in line and "heatmap 1.800 distance 3.4 cm" in line
    eta = float(line.split("eta ")[1].split(" min")[0])
    assert 2.0 <= eta < 2.5  # the 2000 steps left at this run's pace (the whole run's gave 0.3)
    assert "joints" not in line and "joints 7.1 cm" in _progress_line(10, 20, [1.8, 0.03, 0.071], 1.0, started)


def test_validation_figures_on_known_errors(camera):
    local = np.tile(np.array([[0.1, 0.4, 0.3]]), (4, 15, 1)) + np.random.default_rng(1).normal(0, 0.1, (4, 15, 3))
    labels = {"joints_2d": camera.project(local), "local": local, "in_circle": np.ones((4, 15), bool),
              "visible": np.ones((4, 15), bool)}
    shifted = labels["joints_2d"] + [30.0, 40.0]  # 50 px off: inside PCK@5 % (51.2 px)
    figures = validation_figures(local + [0.0, 0.0, 0.02], shifted, labels, np.arange(4))
    assert figures["error_2d_px"] == pytest.approx(50.0) and figures["pck_5_percent"] == 1.0
    assert figures["mpjpe_mm"] == pytest.approx(20.0) and figures["pa_mpjpe_mm"] < 1e-6
    assert figures["error_2d_px_visible"] == pytest.approx(50.0) and figures["error_2d_px_hidden"] is None
    assert "confidence_rank_correlation" not in figures


def test_confidence_rank_correlation_per_joint_group(camera):
    """Confidence that falls as the error grows correlates -1; one that ignores it, near 0."""
    rng = np.random.default_rng(2)
    local = np.tile(np.array([[0.1, 0.4, 0.3]]), (40, 15, 1)) + rng.normal(0, 0.1, (40, 15, 3))
    labels = {"joints_2d": camera.project(local), "local": local, "in_circle": np.ones((40, 15), bool),
              "visible": np.ones((40, 15), bool)}
    offset = rng.uniform(0.0, 0.1, (40, 15, 1))  # metres, and pixels to match
    predicted = local + offset * [0.0, 0.0, 1.0]
    uv = labels["joints_2d"] + offset * [300.0, 0.0]
    honest = validation_figures(predicted, uv, labels, np.arange(40), confidence=1.0 - offset[..., 0])
    for group, figures in honest["confidence_rank_correlation"].items():
        assert figures["error_2d"] == pytest.approx(-1.0) and figures["error_3d"] == pytest.approx(-1.0), group
    careless = validation_figures(predicted, uv, labels, np.arange(40), confidence=rng.uniform(size=(40, 15)))
    assert abs(careless["confidence_rank_correlation"]["all"]["error_2d"]) < 0.15
    assert set(honest["confidence_rank_correlation"]) == {"neck_shoulders", "elbows_wrists", "hips", "knees",
                                                          "ankles_feet", "all"}


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    """A dataset folder of two real clips cut to 12 frames each (one train, one val subject)."""
    out = tmp_path_factory.mktemp("tiny_dataset")
    manifest = build_dataset([TRAIN_CLIP, VAL_CLIP], out, calibration=CALIBRATIONS["mo2cap2"],
                             progress=lambda line: None)
    assert sorted(c["split"] for c in manifest["clips"]) == ["train", "val"]
    for clip in manifest["clips"]:
        path = out / clip["file"]
        with np.load(path) as data:
            arrays = {key: data[key][:12] if data[key].ndim and len(data[key]) > 12 and key != "camera_from_head"
                      else data[key] for key in data.files}
        np.savez(path, **arrays)
        clip["frames"] = 12
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


@pytest.mark.slow
def test_short_training_run_writes_a_loadable_model_and_resumes(tiny_dataset, tmp_path, capsys):
    cache, out = tmp_path / "cache", tmp_path / "model"
    args = ["train-estimator", "--data", str(tiny_dataset), "--out", str(out), "--cache", str(cache),
            "--steps", "2", "--batch", "4", "--looks", "1", "--val-every", "1", "--threads", "1", "--jobs", "1",
            "--calibration", str(CALIBRATIONS["mo2cap2"])]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["file_bytes"] < 20e6 and 0 <= printed["pck_5_percent"] <= 1
    meta = json.loads((out / "estimator.json").read_text())
    check_report_keys("estimator.json", meta)
    assert meta["data"]["train_clips"] == ["cmu_bvh_iclone_007_01"] and meta["data"]["val_frames"] == 6
    assert [h["step"] for h in meta["training"]["history"]] == [1, 2]
    data = torch.load(out / "estimator.pt", weights_only=True)
    assert data["format"] == "egoposenet" and json.loads(data["metadata"])["validation"] == meta["validation"]

    assert meta["training"]["cpu_seconds"] > 0
    state = torch.load(cache / "estimator_checkpoint.pt", weights_only=True)
    assert {m["exp_avg"].dtype for m in state["optimiser"]["state"].values()} == {torch.bfloat16}

    # A checkpoint of another network is refused, naming what differs.
    assert main(args + ["--resume", "--config", '{"widths": [16, 32, 64, 128]}']) == 2
    assert "made by a run with another config" in capsys.readouterr().err

    # Two more steps from the checkpoint, reusing the cached renders.
    assert main(args[:args.index("--steps") + 1] + ["4"] + args[args.index("--steps") + 2:] + ["--resume"]) == 0
    log = capsys.readouterr().out
    assert "reusing 12 cached renders" in log and "resumed at step 2" in log
    assert [h["step"] for h in json.loads((out / "estimator.json").read_text())["training"]["history"]] == [1, 2, 3, 4]

    # The 3D joint loss: a run with it does not resume a checkpoint without it, and records its weight.
    assert main(args + ["--resume", "--joint-weight", "20"]) == 2
    assert "made by a run with another joint_weight" in capsys.readouterr().err
    joint = tmp_path / "joint"
    assert main(args[:args.index("--out") + 1] + [str(joint)] + args[args.index("--out") + 2:]
                + ["--joint-weight", "20", "--checkpoint", str(tmp_path / "joint.pt")]) == 0
    assert "joints " in capsys.readouterr().err  # its error in the progress line
    assert json.loads((joint / "estimator.json").read_text())["training"]["joint_weight"] == 20.0

    # The report of that model on the val renders of both calibrations.
    report = tmp_path / "report"
    assert main(["estimator-report", "--data", str(tiny_dataset), "--model", str(out / "estimator.pt"),
                 "--out", str(report), "--cache", str(cache), "--jobs", "1", "--train-cache", str(cache),
                 "--train-frames", "5",
                 "--calibration", str(CALIBRATIONS["mo2cap2"]), str(CALIBRATIONS["egowholemocap"])]) == 0
    seen = json.loads((report / "ESTIMATOR.json").read_text())["train_renders"]
    assert seen["frames"] == 5 and seen["calibration"] == "mo2cap2_rig_fisheye.json" and seen["mpjpe_mm"] > 0
    assert "On 5 of its own train renders" in (report / "ESTIMATOR.md").read_text()
    capsys.readouterr()
    assert main(["estimator-report", "--data", str(tiny_dataset), "--model", str(out / "estimator.pt"),
                 "--out", str(report), "--cache", str(cache), "--jobs", "1", "--train-cache", str(cache),
                 "--calibration", str(CALIBRATIONS["egowholemocap"])]) == 2
    assert "rendered with mo2cap2_rig_fisheye.json, which is not among the calibrations" in capsys.readouterr().err
    written = json.loads((report / "ESTIMATOR.json").read_text())
    check_report_keys("ESTIMATOR.json", written)
    figures = written["calibrations"]
    assert list(figures) == ["mo2cap2_rig_fisheye", "egowholemocap_rig_01_12_fisheye"]
    assert all(f["frames"] == 12 and 0 <= f["pck_5_percent"] <= 1 for f in figures.values())
    assert figures["mo2cap2_rig_fisheye"] != figures["egowholemocap_rig_01_12_fisheye"]  # other renders
    assert "| egowholemocap_rig_01_12_fisheye |" in (report / "ESTIMATOR.md").read_text()
    assert "Rank correlation (Spearman)" in (report / "ESTIMATOR.md").read_text()
    assert set(figures["mo2cap2_rig_fisheye"]["confidence_rank_correlation"]["ankles_feet"]) == {"error_2d", "error_3d"}
    picture = cv2.imread(str(report / "ESTIMATOR_val.png"))
    assert picture.shape[0] == 2 * (384 + 36) and picture.shape[1] == 6 * 384

    # The same renders, each joint on its heatmap's mean ray.
    mean = tmp_path / "mean"
    assert main(["estimator-report", "--data", str(tiny_dataset), "--model", str(out / "estimator.pt"),
                 "--out", str(mean), "--cache", str(cache), "--jobs", "1", "--decoding", "mean",
                 "--calibration", str(CALIBRATIONS["mo2cap2"])]) == 0
    mean_report = json.loads((mean / "ESTIMATOR.json").read_text())
    assert mean_report["decoding"] == "mean" and "decoding mean rays" in (mean / "ESTIMATOR.md").read_text()
    assert mean_report["calibrations"]["mo2cap2_rig_fisheye"]["mpjpe_mm"] != figures["mo2cap2_rig_fisheye"]["mpjpe_mm"]


def test_the_report_gives_figures_per_environment_set_and_a_contact_sheet(tiny_dataset, tmp_path, capsys):
    from panoramas import synthetic_environments

    folder = synthetic_environments(tmp_path / "places")
    report = tmp_path / "report"
    assert main(["estimator-report", "--data", str(tiny_dataset), "--out", str(report), "--cache",
                 str(tmp_path / "cache"), "--jobs", "1", "--calibration", str(CALIBRATIONS["mo2cap2"]),
                 "--environments", str(folder)]) == 0
    figures = json.loads((report / "ESTIMATOR.json").read_text())
    sets = figures["environment_sets"]
    assert list(sets) == ["rooms", "places"] and figures["environments"]["panoramas"] == 2
    assert sets["rooms"]["mo2cap2_rig_fisheye"] == figures["calibrations"]["mo2cap2_rig_fisheye"]
    assert sets["places"]["mo2cap2_rig_fisheye"]["mpjpe_mm"] != sets["rooms"]["mo2cap2_rig_fisheye"]["mpjpe_mm"]
    assert "| places | mo2cap2_rig_fisheye |" in (report / "ESTIMATOR.md").read_text()
    sheet = cv2.imread(str(report / "ESTIMATOR_sheet.png"))
    assert sheet.shape == (2 * (30 + 3 * 192), 8 * 192, 3)


def test_the_same_dataset_made_elsewhere_resumes_the_same_run(tiny_dataset, tmp_path):
    from egomocap.train.estimator import dataset_identity

    moved = tmp_path / "moved"
    moved.mkdir()
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    for clip in manifest["clips"]:
        clip["source"] = "/elsewhere/" + Path(clip["source"]).name
    (moved / "manifest.json").write_text(json.dumps(manifest, indent=1))
    assert dataset_identity(moved) == dataset_identity(tiny_dataset)
    manifest["clips"][0]["frames"] += 1
    (moved / "manifest.json").write_text(json.dumps(manifest))
    assert dataset_identity(moved) != dataset_identity(tiny_dataset)


def test_cache_is_rendered_anew_when_its_inputs_change(tiny_dataset, tmp_path):
    logs = []
    first = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path, "val", jobs=1, progress=logs.append)
    first_images = np.array(first.images)
    again = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path, "val", jobs=1, progress=logs.append)
    assert "reusing" in logs[-1] and np.array_equal(first.images, again.images)
    other = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path, "val", seed=5, jobs=1, progress=logs.append)
    assert "reusing" not in logs[-1] and not np.array_equal(first_images, other.images)
    assert np.array_equal(first.images, first_images)  # a reader of the old cache keeps its file
    assert first.images.shape == (12, 256, 256, 3) and first.labels["local"].shape == (12, 15, 3)


def test_more_looks_extend_a_cache_to_what_a_fresh_render_gives(tiny_dataset, tmp_path):
    logs = []
    one = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "grown", "val", looks=1, jobs=1,
                      progress=logs.append)
    one_images = np.array(one.images)
    grown = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "grown", "val", looks=2, jobs=1,
                        progress=logs.append)
    assert any("keeping the 12 cached renders of 1 looks" in line for line in logs)
    fresh = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "fresh", "val", looks=2, jobs=1,
                        progress=logs.append)
    assert len(grown) == 24 and np.array_equal(np.asarray(grown.images[:12]), one_images)
    assert np.array_equal(np.asarray(grown.images), np.asarray(fresh.images))
    for key in grown.labels:
        assert np.array_equal(grown.labels[key], fresh.labels[key]), key
    assert not np.array_equal(np.asarray(grown.images[12:]), one_images)  # the new look draws other bodies
    build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "grown", "val", looks=2, jobs=1,
                progress=logs.append)
    assert "reusing 24 cached renders" in logs[-1]


@pytest.mark.slow
def test_a_jpeg_cache_keeps_the_renders_in_a_fraction_of_the_disk(tiny_dataset, tmp_path, monkeypatch):
    """JPEG frames decode close to the raw renders; a raw cache is kept (encoded) when asked for
    JPEG with more looks, giving what a fresh JPEG render gives, and its raw file is removed; JPEG
    frames are kept byte for byte; a raw cache asked of a JPEG one is rendered anew."""
    from egomocap.train import renders as estimator_data

    logs = []
    raw = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "raw", "val", jobs=1, progress=logs.append)
    raw_images = np.array(raw.images)
    fresh = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "fresh", "val", looks=2, jobs=1,
                        progress=logs.append, image_format="jpeg")
    assert isinstance(fresh.images, JpegImages) and fresh.images.shape == (24, 256, 256, 3) and len(fresh) == 24
    decoded = fresh.images[:12]
    assert decoded.dtype == np.uint8 and np.abs(decoded.astype(int) - raw_images).mean() < 2.0
    assert np.array_equal(fresh.images[3], decoded[3]) and np.array_equal(fresh.images[-1], fresh.images[[23]][0])
    assert np.array_equal(fresh.images[np.array([5, 1])], decoded[[5, 1]])
    assert (tmp_path / "fresh" / "val_images.jpeg").stat().st_size < raw_images.nbytes  # two looks in less than one
    for key in fresh.labels:
        assert np.array_equal(fresh.labels[key][:12], raw.labels[key]), key

    converted = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "raw", "val", looks=2, jobs=1,
                            progress=logs.append, image_format="jpeg")
    assert "keeping the 12 cached renders of 1 looks (stored as JPEG, quality 95), rendering looks 2-2" in logs[-2]
    assert not (tmp_path / "raw" / "val_images.npy").exists()
    assert np.array_equal((tmp_path / "raw" / "val_images.jpeg").read_bytes(),
                          (tmp_path / "fresh" / "val_images.jpeg").read_bytes())
    assert np.array_equal(np.asarray(converted.images), np.asarray(fresh.images))
    grown = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "fresh", "val", looks=3, jobs=1,
                        progress=logs.append, image_format="jpeg")
    assert "keeping the 24 cached renders of 2 looks, rendering looks 3-3" in logs[-2]
    assert np.array_equal(grown.images[:24], np.asarray(fresh.images))
    assert build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "fresh", "val", looks=3, jobs=1,
                       progress=logs.append, image_format="jpeg") is not None and "reusing 36" in logs[-1]
    again_raw = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "fresh", "val", jobs=1,
                            progress=logs.append)
    assert not any("keeping" in line for line in logs[-3:]) and np.array_equal(np.asarray(again_raw.images), raw_images)
    assert not (tmp_path / "fresh" / "val_images.jpeg").exists()
    # A JPEG cache is made whole a look at a time: a render cut off in its third look keeps two.
    def cut_off_in_the_third_look(task):
        if task[7] % 1000 == 2:
            raise KeyboardInterrupt
        return render_chunk(task)
    render_chunk = estimator_data._render_chunk
    monkeypatch.setattr(estimator_data, "_render_chunk", cut_off_in_the_third_look)
    with pytest.raises(KeyboardInterrupt):
        build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "long", "val", looks=3, jobs=1,
                    progress=logs.append, image_format="jpeg")
    assert json.loads((tmp_path / "long" / "val_cache.json").read_text())["looks"] == 2
    monkeypatch.undo()
    whole = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "long", "val", looks=3, jobs=1,
                        progress=logs.append, image_format="jpeg")
    assert "keeping the 24 cached renders of 2 looks, rendering looks 3-3" in logs[-2]
    assert len(whole) == 36 and np.array_equal(np.asarray(whole.images), np.asarray(grown.images))
    with pytest.raises(ValueError, match="image_format must be one of npy, jpeg"):
        build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "png", "val", jobs=1, image_format="png")


@pytest.mark.slow
def test_mesh_renders_train_and_label_the_drawn_body(tiny_dataset, tmp_path, capsys):
    """The anny-mesh cache: labels are the drawn body's joints (not the mocap's), consistent with
    the camera; a short run on it trains and records the renderer."""
    logs = []
    mesh = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "cache", "val", jobs=1,
                       progress=logs.append, renderer="mesh")
    capsules = build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "capsules", "val", jobs=1,
                           progress=logs.append, renderer="capsules")
    camera = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    np.testing.assert_allclose(mesh.labels["joints_2d"], camera.project(mesh.labels["local"]), atol=1e-6)
    np.testing.assert_allclose(mesh.labels["distances"], np.linalg.norm(mesh.labels["local"], axis=2), atol=1e-6)
    offset = np.linalg.norm(mesh.labels["local"] - capsules.labels["local"], axis=2)
    assert 0.0 < np.median(offset) < 0.25  # another body in the same pose, seen from its own head
    assert mesh.images.shape == (12, 256, 256, 3) and mesh.images.std() > 10
    out = tmp_path / "model"
    assert main(["train-estimator", "--data", str(tiny_dataset), "--out", str(out), "--cache", str(tmp_path / "cache"),
                 "--steps", "1", "--batch", "4", "--looks", "1", "--val-every", "1", "--threads", "1", "--jobs", "1",
                 "--renderer", "mesh", "--calibration", str(CALIBRATIONS["mo2cap2"])]) == 0
    assert json.loads((out / "estimator.json").read_text())["data"]["renderer"] == "mesh"

    # A fine-tuning of that model on composed poses: its config, its CPU time in the total; its
    # render processes start after this process ran torch (forkserver: they must not hang).
    plain = np.array(build_cache(tiny_dataset, CALIBRATIONS["mo2cap2"], tmp_path / "cache", "train", jobs=1,
                                 progress=logs.append, renderer="mesh").images)
    tuned = tmp_path / "tuned"
    assert main(["train-estimator", "--data", str(tiny_dataset), "--out", str(tuned), "--cache", str(tmp_path / "mix"),
                 "--steps", "1", "--batch", "4", "--looks", "1", "--threads", "2", "--jobs", "2", "--renderer", "mesh",
                 "--pose-mix", "1", "--init-from", str(out / "estimator.pt"),
                 "--calibration", str(CALIBRATIONS["mo2cap2"])]) == 0
    base, meta = (json.loads((folder / "estimator.json").read_text()) for folder in (out, tuned))
    assert meta["config"] == base["config"] and meta["training"]["pose_mix"] == 1.0
    assert meta["training"]["init_from"]["cpu_seconds"] == base["training"]["cpu_seconds"]
    assert meta["training"]["cpu_seconds_total"] == pytest.approx(
        meta["training"]["cpu_seconds"] + base["training"]["cpu_seconds"], abs=0.2)
    assert json.loads((tmp_path / "mix" / "train_cache.json").read_text())["pose_mix"] == 1.0
    # A deeper network grown from that model; another width is refused, naming what differs.
    deeper = tmp_path / "deeper"
    grow = ["train-estimator", "--data", str(tiny_dataset), "--out", str(deeper), "--cache", str(tmp_path / "mix"),
            "--steps", "1", "--batch", "4", "--looks", "1", "--threads", "2", "--jobs", "1", "--renderer", "mesh",
            "--pose-mix", "1", "--init-from", str(tuned / "estimator.pt"), "--calibration", str(CALIBRATIONS["mo2cap2"])]
    assert main(grow + ["--config", '{"blocks": [1, 3, 3, 2]}']) == 0
    grown = json.loads((deeper / "estimator.json").read_text())
    assert grown["config"]["blocks"] == [1, 3, 3, 2] and grown["parameters"] > meta["parameters"]
    assert grown["training"]["init_from"]["blocks"] == [1, 2, 2, 1]
    capsys.readouterr()
    assert main(grow + ["--config", '{"widths": [32, 64, 128, 128]}']) == 2
    assert "--config against the network of" in capsys.readouterr().err
    mixed = RenderCache.load(tmp_path / "mix", "train")
    assert mixed.images.shape == plain.shape and not np.array_equal(mixed.images, plain)
    assert "pose_mix" not in json.loads((tmp_path / "mix" / "val_cache.json").read_text())  # val: the mocap's own
    capsys.readouterr()
    assert main(["train-estimator", "--data", str(tiny_dataset), "--out", str(tuned), "--cache", str(tmp_path / "mix"),
                 "--steps", "1", "--pose-mix", "0.5", "--renderer", "capsules",
                 "--calibration", str(CALIBRATIONS["mo2cap2"])]) == 2
    assert "pose_mix composes anny poses" in capsys.readouterr().err
    # The default batch (32) from the 12 renders of the cache above: refused, naming both.
    assert main(["train-estimator", "--data", str(tiny_dataset), "--out", str(tmp_path / "big"), "--cache",
                 str(tmp_path / "mix"), "--steps", "1", "--looks", "1", "--pose-mix", "1", "--jobs", "1",
                 "--calibration", str(CALIBRATIONS["mo2cap2"])]) == 2
    err = capsys.readouterr().err
    assert "batch 32 is larger than the 12 train renders" in err and len(err.strip().splitlines()) == 1


def test_bad_input_is_one_line(tmp_path, capsys):
    assert main(["train-estimator", "--data", str(tmp_path), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "manifest.json" in err and len(err.strip().splitlines()) == 1
    assert main(["train-estimator", "--data", str(tmp_path), "--out", str(tmp_path / "m"), "--steps", "0"]) == 2
    assert "--steps must be at least 1" in capsys.readouterr().err
    assert main(["train-estimator", "--data", str(tmp_path), "--out", str(tmp_path / "m"), "--joint-weight", "-1"]) == 2
    assert "--joint-weight must not be negative" in capsys.readouterr().err

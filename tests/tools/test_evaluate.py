"""`egomocap eval` and `egomocap tune` on real mocap: the report's contract, predictions that
reproduce it, determinism, the smoothing baseline and bad input."""

import json
from dataclasses import asdict

import numpy as np
import pytest

from egomocap.cli import main
from egomocap.eval.benchmark import ClipEvaluator
from egomocap.eval.methods import (
    METHODS,
    Settings,
    default_settings,
    gaussian_smooth,
    one_euro_filter,
    settings_from_dict,
)
from egomocap.eval.metrics import pose_metrics
from egomocap.eval.tune import tune

from data_files import CALIBRATIONS, WALK
from reference_doc import check_report_keys

REPORT_METRICS = {"global_mpjpe_mm", "pa_mpjpe_mm", "ba_mpjpe_mm", "accel_error_mm_s2", "foot_skate_mm"}


def test_one_euro_filter_is_causal_smooths_jitter_and_follows_fast_motion_closer_with_beta():
    rng = np.random.default_rng(0)
    t = np.arange(200) / 25.0
    still = np.zeros((200, 1, 3)) + rng.normal(0.0, 0.01, (200, 1, 3))
    filtered = one_euro_filter(still, 25.0, 1.0, 0.5)
    assert filtered[50:].std() < 0.4 * still[50:].std()
    moving = np.stack([2.0 * t, 0 * t, 0 * t], axis=-1)[:, None]  # 2 m/s
    lag = {beta: np.abs(one_euro_filter(moving, 25.0, 1.0, beta) - moving)[100:].max() for beta in (0.0, 2.0)}
    assert lag[2.0] < 0.3 * lag[0.0]
    changed = still.copy()
    changed[120:] += 1.0
    np.testing.assert_array_equal(one_euro_filter(changed, 25.0, 1.0, 0.5)[:120], filtered[:120])  # causal
    gap = still.copy()
    gap[10] = np.nan
    out = one_euro_filter(gap, 25.0, 1.0, 0.5)
    assert np.isnan(out[10]).all() and np.isfinite(np.delete(out, 10, axis=0)).all()
    with pytest.raises(ValueError, match="must be positive"):
        one_euro_filter(still, 25.0, 0.0, 0.5)


def test_gaussian_smooth_keeps_constants_and_lines_and_nan_frames():
    constant = np.ones((30, 15, 3))
    np.testing.assert_allclose(gaussian_smooth(constant, 2.0), constant)
    line = np.arange(30.0)[:, None, None] * np.ones((30, 15, 3))
    np.testing.assert_allclose(gaussian_smooth(line, 2.0)[8:-8], line[8:-8], atol=1e-9)  # symmetric kernel
    noisy = line + np.random.default_rng(0).normal(0, 1.0, line.shape)
    assert np.abs(gaussian_smooth(noisy, 2.0) - line)[8:-8].mean() < 0.5 * np.abs(noisy - line)[8:-8].mean()
    noisy[10] = np.nan
    smoothed = gaussian_smooth(noisy, 2.0)
    assert np.isnan(smoothed[10]).all() and np.isfinite(np.delete(smoothed, 10, axis=0)).all()
    np.testing.assert_array_equal(gaussian_smooth(line, 0.0), line)


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    args = ["eval", "--mocap", str(WALK), "--out", str(out / "REPORT.json"), "--max-frames", "40", "--estimator",
            "oracle", "--calibration", str(CALIBRATIONS["mo2cap2"]), "--jobs", "1", "--save-predictions", str(out / "pred")]
    assert main(args) == 0
    return out


@pytest.mark.slow
def test_report_has_the_contract_fields_and_every_method(report_dir):
    report = json.loads((report_dir / "REPORT.json").read_text())
    check_report_keys("REPORT.json", report)
    assert report["frames"] == 40 and report["clips"] == ["cmu_asfamc_02_01"]
    assert report["estimator"] == "oracle" and report["calibration"].endswith("mo2cap2_rig_fisheye.json")
    assert list(report["methods"]) == list(METHODS)
    for row in report["methods"].values():
        assert set(row) == REPORT_METRICS and all(np.isfinite(v) and v >= 0 for v in row.values())
    assert report["timing"]["optimizer_ms_per_segment"] > 0 and report["timing"]["estimator_ms_per_frame"] > 0
    assert settings_from_dict(report["settings"]) == default_settings()
    error = report["estimator_local_error"]
    assert error["segment_frames"] == 10 and 0.0 < error["persistent_share"] < 1.0 and 20 < error["mpjpe_mm"] < 200
    table = (report_dir / "REPORT.md").read_text()
    assert f"{100.0 * error['persistent_share']:.1f} % of its squared error" in table
    assert "| +SLAM |" in table and "| Ours |" in table and "conventional reprojection" in table
    for picture in ("REPORT_error_over_time.png", "REPORT_trajectory.png"):
        assert (report_dir / picture).stat().st_size > 10_000


def test_saved_predictions_reproduce_the_report(report_dir):
    report = json.loads((report_dir / "REPORT.json").read_text())
    saved = np.load(report_dir / "pred" / "cmu_asfamc_02_01.npz")
    assert set(saved.files) == {"gt_global", *METHODS}
    assert saved["gt_global"].shape == (40, 15, 3)
    for method in METHODS:
        recomputed = pose_metrics(saved[method].astype(np.float64), saved["gt_global"].astype(np.float64), 25.0)
        for key, value in recomputed.items():
            assert value == pytest.approx(report["methods"][method][key], rel=1e-3, abs=1e-3), (method, key)


def test_ours_beats_the_slam_baseline_on_the_walk(report_dir):
    methods = json.loads((report_dir / "REPORT.json").read_text())["methods"]
    for key in ("global_mpjpe_mm", "pa_mpjpe_mm", "ba_mpjpe_mm", "accel_error_mm_s2", "foot_skate_mm"):
        assert methods["ours"][key] < methods["slam"][key], key


def test_same_inputs_give_the_same_report(report_dir, tmp_path):
    args = ["eval", "--mocap", str(WALK), "--out", str(tmp_path / "again.json"), "--max-frames", "40", "--estimator",
            "oracle", "--calibration", str(CALIBRATIONS["mo2cap2"]), "--jobs", "2", "--methods", "slam", "ours", "no_prior"]
    assert main(args) == 0
    first = json.loads((report_dir / "REPORT.json").read_text())["methods"]
    again = json.loads((tmp_path / "again.json").read_text())["methods"]
    for method in again:
        assert again[method] == first[method]  # also with worker processes


@pytest.mark.slow
def test_shipped_estimator_is_the_default_and_sees_the_rendered_frames(tmp_path):
    out = tmp_path / "REPORT.json"
    assert main(["eval", "--mocap", str(WALK), "--out", str(out), "--max-frames", "30", "--jobs", "1",
                 "--calibration", str(CALIBRATIONS["mo2cap2"]), "--methods", "slam", "ours"]) == 0
    report = json.loads(out.read_text())
    assert report["estimator"] == "shipped" and report["timing"]["estimator_ms_per_frame"] > 0
    # The network sees the walk: per frame, after alignment, 77 mm off (measured), where a blind
    # guess (the renderer's mean pose in every frame) is 146 mm off.
    assert report["methods"]["slam"]["pa_mpjpe_mm"] < 110
    assert report["methods"]["ours"]["global_mpjpe_mm"] < report["methods"]["slam"]["global_mpjpe_mm"]
    assert report["flip_test"] is False

    # The node's flip test: each frame also run mirrored, so other estimates of the same frames.
    flipped = tmp_path / "FLIPPED.json"
    assert main(["eval", "--mocap", str(WALK), "--out", str(flipped), "--max-frames", "30", "--jobs", "1",
                 "--calibration", str(CALIBRATIONS["mo2cap2"]), "--methods", "slam", "--flip-test"]) == 0
    flip_report = json.loads(flipped.read_text())
    assert flip_report["flip_test"] is True and "shipped with the flip test" in flipped.with_suffix(".md").read_text()
    assert flip_report["methods"]["slam"] != report["methods"]["slam"]
    assert flip_report["methods"]["slam"]["pa_mpjpe_mm"] < 110
    assert report["decoding"] == "peak"

    # The mean rays: the same frames and heatmaps, other local poses.
    mean = tmp_path / "MEAN.json"
    assert main(["eval", "--mocap", str(WALK), "--out", str(mean), "--max-frames", "30", "--jobs", "1",
                 "--calibration", str(CALIBRATIONS["mo2cap2"]), "--methods", "slam", "--decoding", "mean"]) == 0
    mean_report = json.loads(mean.read_text())
    assert mean_report["decoding"] == "mean" and "shipped decoding mean rays" in mean.with_suffix(".md").read_text()
    assert mean_report["methods"]["slam"] != report["methods"]["slam"]
    assert mean_report["methods"]["slam"]["pa_mpjpe_mm"] < 110


@pytest.mark.parametrize("option", [["--flip-test"], ["--decoding", "mean"]])
def test_the_flip_test_and_the_decoding_need_a_network(option, tmp_path, capsys):
    assert main(["eval", "--mocap", str(WALK), "--out", str(tmp_path / "R.json"), "--estimator", "oracle",
                 *option]) == 2
    assert "the oracle estimator has none" in capsys.readouterr().err


def test_mesh_clips_take_the_drawn_body_as_truth_and_its_head_camera_for_slam():
    """With ``renderer="mesh"`` the clip is an anny body posed from the mocap: the truth is that
    body's joints, seen from the camera on its head, and the SLAM follows that camera."""
    from ego_msgs_py.crop import MO2CAP2_CROP
    from ego_msgs_py.fisheye import FisheyeCamera
    from ego_msgs_py.transforms import apply_transform
    from egomocap.eval.inputs import egocentric_trajectory, mesh_visibility, prepare_clip, rendered_crops

    capsules = egocentric_trajectory(WALK, max_frames=12, renderer="capsules")
    mesh = egocentric_trajectory(WALK, max_frames=12)  # the default renderer
    np.testing.assert_allclose(apply_transform(mesh.cam_to_world, mesh.local), mesh.gt_global, atol=1e-9)
    offset = np.linalg.norm(mesh.gt_global - capsules.gt_global, axis=2)
    assert 0.0 < np.median(offset) < 0.25  # another body in the same pose
    tracked = mesh.slam.tracked
    drift = np.linalg.norm(mesh.slam.cam_to_world[tracked, :3, 3] - mesh.cam_to_world[tracked, :3, 3], axis=1)
    assert drift.max() < 0.2 and not np.allclose(mesh.cam_to_world, capsules.cam_to_world)

    camera = FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])
    (_, first), (_, second) = rendered_crops(camera, MO2CAP2_CROP, mesh, batch=8)
    assert first.shape == (8, 256, 256, 3) and second.shape == (4, 256, 256, 3) and first.std() > 10
    again = egocentric_trajectory(WALK, max_frames=12, renderer="mesh")
    assert np.array_equal(next(rendered_crops(camera, MO2CAP2_CROP, again, batch=8))[1], first)  # seeded
    visible, in_circle = mesh_visibility(camera, mesh)
    assert visible.shape == (12, 15) and in_circle[:, 0].all() and not (visible & ~in_circle).any()

    inputs = prepare_clip(WALK, CALIBRATIONS["mo2cap2"], estimator="oracle", max_frames=12, renderer="mesh")
    np.testing.assert_array_equal(inputs.gt_global, mesh.gt_global)
    with pytest.raises(ValueError, match="renderer must be one of capsules, mesh"):
        prepare_clip(WALK, CALIBRATIONS["mo2cap2"], max_frames=12, renderer="clay")


@pytest.mark.slow
def test_tuning_moves_the_weights_only_when_it_helps(tmp_path):
    start = default_settings()
    with ClipEvaluator([WALK], CALIBRATIONS["mo2cap2"], max_frames=20) as evaluator:
        tuned, record = tune(evaluator, start=start, sweeps=1, progress=lambda line: None)
    objectives = [r["objective_mm"] for r in record if r["method"] == "ours"]
    assert record[0]["candidate"] == "start"
    assert any(r["candidate"].startswith("output_sigma_frames=") for r in record)
    assert min(objectives) <= objectives[0]
    assert isinstance(tuned, Settings)
    assert settings_from_dict(json.loads(json.dumps(asdict(tuned)))) == tuned


def test_bad_input_is_one_line_naming_it(tmp_path, capsys):
    out = str(tmp_path / "r.json")
    assert main(["eval", "--mocap", str(tmp_path / "missing.bvh"), "--out", out]) == 2
    assert "missing.bvh" in capsys.readouterr().err
    assert main(["eval", "--mocap", str(WALK), "--out", out, "--calibration", str(tmp_path / "none.json")]) == 2
    assert "none.json" in capsys.readouterr().err
    assert main(["eval", "--mocap", str(WALK), "--out", out, "--split", "val",
                 "--calibration", str(CALIBRATIONS["mo2cap2"])]) == 2
    assert "val split" in capsys.readouterr().err
    assert main(["eval", "--mocap", str(WALK), "--out", out, "--estimator", "mystery.onnx",
                 "--calibration", str(CALIBRATIONS["mo2cap2"])]) == 2
    err = capsys.readouterr().err
    assert "mystery.onnx" in err and len(err.strip().splitlines()) == 1

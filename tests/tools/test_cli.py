import json
import subprocess
import sys
from pathlib import Path

import pytest

from data_files import CALIBRATIONS
from reference_doc import check_report_keys

EGOMOCAP = str(Path(sys.executable).parent / "egomocap")


def run(*args, timeout=60):
    return subprocess.run([EGOMOCAP, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def test_calibration_summary(calibration_path):
    result = run("calibration", calibration_path, "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["size"] == [1280, 1024]
    assert summary["round_trip_max_px"] < 0.01
    assert 190 < summary["field_of_view_deg"] < 230
    if calibration_path == CALIBRATIONS["mo2cap2"]:
        assert [round(r) for r in summary["radius_px_at_0_30_60_90_deg"]] == [0, 154, 310, 479]


def test_bad_calibration_is_one_line_naming_the_field(tmp_path):
    broken = json.loads(CALIBRATIONS["mo2cap2"].read_text())
    del broken["polynomialW2C"]
    (tmp_path / "broken.json").write_text(json.dumps(broken))
    result = run("calibration", tmp_path / "broken.json")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"egomocap calibration: error: calibration file {tmp_path / 'broken.json'} (OCamCalib JSON): field "
        "'polynomialW2C' is missing"]


def test_missing_calibration_file():
    result = run("calibration", "/no/such/calibration.json")
    assert result.returncode == 2
    assert "cannot read (No such file or directory)" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.ros
def test_bench_writes_its_figures(tmp_path):
    result = run("bench", "--out", tmp_path / "bench.json", "--calibration", CALIBRATIONS["mo2cap2"], "--repeats", 2,
                 "--latency-runs", 1, "--load", 1, timeout=1200)  # a deadline for a busy machine, not a speed test
    assert result.returncode == 0, result.stderr
    figures = json.loads((tmp_path / "bench.json").read_text())
    check_report_keys("BENCH.json", figures)
    assert figures["renderer_fps"] > 0 and figures["capsule_renderer_fps"] > 0 and figures["prior_window_ms"] > 0
    assert figures["renderer"]["frames"] == 25 and figures["renderer"]["repeats"] == 3
    backends = figures["estimator_fps_by_backend"]
    assert figures["estimator_fps"] == backends["torch_fused_channels_last"] > 0
    assert backends["onnxruntime"] > 0 and backends["torch_plain_eval"] > 0
    # A figure, not a pass mark: beside other work the two runs' order can swap (5.7 against 1.9 seen).
    assert figures["estimator_fps_flip_test"] > 0
    # The paper's configuration (latent 2048, 25 LBFGS iterations) does far more arithmetic.
    assert 0 < figures["optimizer_ms_per_segment"] < figures["paper_config_ms_per_segment"]
    assert figures["paper_to_default_ratio"] > 1
    assert figures["rigid_output_ms_per_frame"] > 0
    assert figures["machine"]["cores"] >= 1 and figures["machine"]["cpu"]
    # Live through the node graph at 25 fps, both modes; the default mode's as latency_ms_*.
    assert figures["latency_default_mode"] == "sliding"
    assert figures["latency_ms_p50"] == figures["latency_sliding_ms_p50"]
    for mode in ("sliding", "segment"):
        assert 0 < figures[f"latency_{mode}_ms_p50"] <= figures[f"latency_{mode}_ms_p95"]
        details = figures[f"latency_{mode}"]
        # Frames dropped are a figure of this machine's speed at the time, not a pass mark.
        assert details["frames_per_run"] == 202 and 0 <= details["frames_dropped"] <= 202
        assert set(details["cpu_ms_per_frame"]) == {"ego_pose_estimator", "ego_global_optimizer"}
        assert all(value > 0 for value in details["cpu_ms_per_frame"].values())
    # The same beside a busy loop: every frame played is published or counted by a node.
    under_load = figures["latency_under_load"]
    assert (under_load["busy_loops"], under_load["runs"], under_load["frames_per_run"]) == (1, 1, 202)
    for mode in ("sliding", "segment"):
        block = under_load[mode]
        assert block["frames_in"] == 202 and block["frames_published"] > 0 and block["frames_lost_uncounted"] == 0
        assert 0 < block["latency_ms_p50"] <= block["latency_ms_p95"] <= block["latency_ms_max"]
        assert all(value > 0 for value in block["cpu_ms_per_frame"].values())
    assert 0 < under_load["sliding"]["refined_latency_ms_p50"] <= under_load["sliding"]["refined_latency_ms_p95"]
    assert "refined_latency_ms_p50" not in under_load["segment"]  # only the sliding mode has /refined

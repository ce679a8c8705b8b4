import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ego_msgs_py.transforms import apply_transform, invert_transform
from egomocap.dataset import build_dataset, split_of, summary_table
from egomocap.slam_sim import read_tum
from data_files import CALIBRATIONS, REPO_MOCAP

MOCAP = REPO_MOCAP
SAMPLE = [MOCAP / "cmu_asfamc/subjects/02/02_01.amc", MOCAP / "cmu_bvh_iclone/subjects/007/007_01.bvh",
          MOCAP / "cmu_amp_npy/amp_humanoid_walk.npy"]
EGOMOCAP = str(Path(sys.executable).parent / "egomocap")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("dataset")
    manifest = build_dataset(SAMPLE, out, calibration=CALIBRATIONS["mo2cap2"], progress=lambda line: None)
    return out, manifest


def test_one_npz_per_clip_with_consistent_frames(dataset):
    out, manifest = dataset
    assert [c["clip"] for c in manifest["clips"]] == ["cmu_amp_npy_walk", "cmu_asfamc_02_01", "cmu_bvh_iclone_007_01"]
    for entry in manifest["clips"]:
        data = np.load(out / entry["file"])
        frames = entry["frames"]
        assert data["local"].shape == data["global"].shape == (frames, 15, 3)
        assert data["cam_to_world"].shape == (frames, 4, 4) and data["camera_from_head"].shape == (4, 4)
        assert float(data["fps"]) == 25.0 and str(data["split"]) == entry["split"]
        assert str(data["source"]).endswith(Path(entry["source"]).name)
        # local = world-to-camera applied to global
        np.testing.assert_allclose(apply_transform(invert_transform(data["cam_to_world"]), data["global"]),
                                   data["local"], atol=1e-5)
        # the floor is z = 0 and the clip starts above the origin
        toes = data["global"][:, [10, 14], 2].min(axis=1)
        assert 0.0 < np.percentile(toes, 1) < 0.05 and np.abs(data["global"][0, 0, :2]).max() < 1e-6
        assert entry["joints_in_view_fraction"] > 0.99
        times, poses = read_tum(out / entry["slam"])
        assert len(times) == round(entry["slam_tracked_fraction"] * frames)
        assert 0 < entry["slam_camera_error_mm"] < 40
        assert entry["slam_camera_error_mm"] < entry["slam_only_global_mpjpe_mm"] < 80


def test_split_by_subject_and_summary(dataset):
    _, manifest = dataset
    assert manifest["splits"] == {"train": ["cmu_amp_npy_walk", "cmu_bvh_iclone_007_01"], "val": [],
                                  "test": ["cmu_asfamc_02_01"]}
    assert split_of("02") == "test" and split_of("005") == "val" and split_of("unknown-performer") in ("train", "val", "test")
    assert split_of("unknown-performer") == split_of("unknown-performer")
    table = summary_table(manifest)
    assert "| split: test | 1 |" in table and table.splitlines()[-1].startswith("| all | 3 |")


def test_same_inputs_same_outputs(dataset, tmp_path):
    out, manifest = dataset
    build_dataset(SAMPLE[:1], tmp_path, calibration=CALIBRATIONS["mo2cap2"], progress=lambda line: None)
    first = np.load(out / "cmu_asfamc_02_01.npz")
    second = np.load(tmp_path / "cmu_asfamc_02_01.npz")
    for key in ("local", "global", "cam_to_world"):
        np.testing.assert_array_equal(first[key], second[key])
    assert (tmp_path / "slam" / "cmu_asfamc_02_01.tum").read_text() == (out / "slam" / "cmu_asfamc_02_01.tum").read_text()
    assert json.loads((tmp_path / "manifest.json").read_text())["clips"][0] == manifest["clips"][1]


def test_command_line_prints_the_table_and_fails_in_one_line(tmp_path):
    ok = subprocess.run([EGOMOCAP, "dataset", "--mocap", str(SAMPLE[2]), "--out", str(tmp_path / "ds")],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert "| all | 1 |" in ok.stdout and (tmp_path / "ds" / "manifest.json").exists()

    missing = subprocess.run([EGOMOCAP, "dataset", "--mocap", str(tmp_path / "nothing"), "--out", str(tmp_path / "x")],
                             capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and len(missing.stderr.strip().splitlines()) == 1
    assert "nothing: no such file or folder" in missing.stderr

    odd = tmp_path / "odd.bvh"
    odd.write_text("HIERARCHY\nROOT Pelvis\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
                   " JOINT Chest\n {\n  OFFSET 0 30 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 20 0\n  }\n }\n}\n"
                   "MOTION\nFrames: 1\nFrame Time: 0.04\n0 90 0 0 0 0 0 0 0\n")
    unknown = subprocess.run([EGOMOCAP, "dataset", "--mocap", str(odd), "--out", str(tmp_path / "y")],
                             capture_output=True, text=True, timeout=60)
    assert unknown.returncode == 2 and len(unknown.stderr.strip().splitlines()) == 1
    assert "unknown rig" in unknown.stderr and "Pelvis" in unknown.stderr and "R_shoulder" in unknown.stderr

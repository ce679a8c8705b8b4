import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ego_msgs_py.transforms import apply_transform, invert_transform
from egomocap.mocap.load import clip_identity, find_mocap_files
from egomocap.synth.dataset import (
    DEFAULT_MOCAP,
    FIXED_SPLITS,
    build_dataset,
    default_mocap,
    performer_of,
    split_of,
    summary_table,
)
from egomocap.synth.slam_sim import read_tum

from data_files import CALIBRATIONS, FULL_DATA, REPO_MOCAP, needs_full_data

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
    assert split_of("05") == split_of("5") == "val" and split_of("0002") == "test"   # CMU subjects by number
    frames = {entry["set"]: entry["frames"] for entry in manifest["clips"]}
    summary = manifest["summary"]
    minutes = round(frames["cmu_asfamc"] / 25 / 60, 2)
    assert summary["sources"]["cmu_asfamc"] == {
        "clips": 1, "frames": frames["cmu_asfamc"], "minutes": minutes, "rigs": ["cmu_asf"],
        "minutes_per_split": {"train": 0.0, "val": 0.0, "test": minutes}}
    assert summary["splits"]["train"]["frames"] == frames["cmu_amp_npy"] + frames["cmu_bvh_iclone"]
    assert summary["all"]["clips"] == 3 and manifest["excluded"] == []
    table = summary_table(manifest).splitlines()
    assert table[0] == "| source | rig | clips | frames (25 fps) | minutes | train min | val min | test min |"
    assert table[4].startswith(f"| cmu_bvh_iclone | character_creator | 1 | {frames['cmu_bvh_iclone']} | ")
    assert table[-3].startswith("| val | 0 | 0 | 0.00 |") and table[-1].startswith("| all | 3 |")


def test_same_inputs_same_outputs(dataset, tmp_path):
    out, manifest = dataset
    build_dataset(SAMPLE[:1], tmp_path, calibration=CALIBRATIONS["mo2cap2"], progress=lambda line: None)
    first = np.load(out / "cmu_asfamc_02_01.npz")
    second = np.load(tmp_path / "cmu_asfamc_02_01.npz")
    for key in ("local", "global", "cam_to_world"):
        np.testing.assert_array_equal(first[key], second[key])
    assert (tmp_path / "slam" / "cmu_asfamc_02_01.tum").read_text() == (out / "slam" / "cmu_asfamc_02_01.tum").read_text()
    assert json.loads((tmp_path / "manifest.json").read_text())["clips"][0] == manifest["clips"][1]


@pytest.mark.slow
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


def test_default_sources_need_the_full_data(tmp_path, monkeypatch):
    monkeypatch.setenv("EGOMOCAP_SHARED_DATA", str(tmp_path / "empty"))
    with pytest.raises(ValueError, match=r"the full development data set is not here \(searched .*empty\)"):
        default_mocap()


@needs_full_data
def test_default_sources_are_the_full_data_mocap_without_the_unmapped_rigs():
    assert default_mocap() == [FULL_DATA / folder for folder in DEFAULT_MOCAP]
    files = find_mocap_files(default_mocap())
    assert (FULL_DATA / "mocap_more" / "unmapped_rigs").is_dir()
    assert not [path for path in files if "unmapped_rigs" in path.parts]
    assert len(files) == 57 + 288 + 36


@needs_full_data
def test_split_keeps_val_and_test_performers_out_of_train():
    """Every performer of the default sources has its split in the table (none is hashed), the new
    ones train; the test and val performers are CMU 02, CMU 005 and the Indian dance, and no clip
    of theirs is in train whatever its set spells their number as."""
    splits = {}
    for path in find_mocap_files(default_mocap()):
        _, subject, set_name = clip_identity(path)
        assert performer_of(subject) in FIXED_SPLITS, (path, subject)
        splits.setdefault(split_of(subject), set()).add((set_name, subject))
    assert splits["test"] == {("cmu_asfamc", "02")}
    assert splits["val"] == {("cmu_bvh_iclone", "005"), ("cmu_bvh_acrnn", "indian")}
    held_out = {performer_of(subject) for split in ("val", "test") for _, subject in splits[split]}
    assert not {performer_of(subject) for _, subject in splits["train"]} & held_out
    new = {("hdm05_cuts", actor) for actor in ("bd", "bk", "dg", "mm", "tr")} | {
        ("cmu_bvh_daz", subject) for subject in ("08", "09", "10", "12", "13", "14")}
    assert new <= splits["train"]


@needs_full_data
def test_excluded_clips_are_listed_with_their_reason(tmp_path):
    runs = FULL_DATA / "mocap_more/cmu_bvh_daz/09"
    lines = []
    manifest = build_dataset([runs / "09_01.bvh", runs / "09_10.bvh"], tmp_path, progress=lines.append)
    assert [entry["clip"] for entry in manifest["clips"]] == ["cmu_bvh_daz_09_01"]
    assert manifest["excluded"] == [{"source": str(runs / "09_10.bvh"), "reason": manifest["excluded"][0]["reason"]}]
    assert manifest["excluded"][0]["reason"].startswith("broken capture")
    assert lines[0].startswith(f"excluded {runs / '09_10.bvh'}: broken capture")
    assert summary_table(manifest).splitlines()[-1].startswith(f"excluded: {runs / '09_10.bvh'}: broken capture")
    assert not (tmp_path / "cmu_bvh_daz_09_10.npz").exists()

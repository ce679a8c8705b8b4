"""The estimator API and pluggable model files: our network exported to TorchScript and ONNX
gives the built-in outputs; YAML descriptions of other preprocessing and outputs (colour order,
layout, joint order, depth, another heatmap grid) are honoured; bad files are named."""

import numpy as np
import pytest
import torch
import yaml
from torch import nn

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.skeleton import JOINT_NAMES
from ego_pose_estimator.estimator import SHIPPED_MODEL, estimator_fps, export_model, load_estimator, read_description
from ego_pose_estimator.network import EgoPoseNet, load_model, save_model

from data_files import CALIBRATIONS


@pytest.fixture(scope="module")
def network_file(tmp_path_factory):
    """A network with non-trivial weights and BN statistics (a few training-mode passes)."""
    torch.manual_seed(3)
    net = EgoPoseNet()
    net.train()
    with torch.no_grad():
        for _ in range(3):
            net(torch.randn(4, 3, 256, 256))
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    path = tmp_path_factory.mktemp("model") / "estimator.pt"
    save_model(net.eval(), path, {"note": "test"})
    return path


@pytest.fixture(scope="module")
def frames():
    """Two real-looking frames: a rendered body in a room, at full resolution."""
    from egomocap.render import FisheyeRenderer
    from egomocap.render.body import MEAN_LOCAL_POSE
    from egomocap.render.scene import standing_world_from_camera
    from egomocap.synth.headcam import HeadCamera

    renderer = FisheyeRenderer.from_file(CALIBRATIONS["mo2cap2"])
    world = standing_world_from_camera(MEAN_LOCAL_POSE)
    return np.stack([renderer.render(MEAN_LOCAL_POSE, HeadCamera().camera_from_head(), world, seed, "full").image
                     for seed in (0, 1)])


def test_saved_model_loads_with_weights_only_and_keeps_metadata(network_file):
    data = torch.load(network_file, weights_only=True)
    assert data["format"] == "egoposenet"
    model = load_model(network_file)
    assert model.metadata == {"note": "test"} and not model.training


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_exported_model_gives_the_builtin_outputs(fmt, network_file, camera, frames, tmp_path):
    builtin = load_estimator(network_file, camera).estimate(frames)
    description = export_model(load_model(network_file), tmp_path, fmt)
    exported = load_estimator(description, camera, threads=2).estimate(frames)
    np.testing.assert_allclose(exported.heatmaps, builtin.heatmaps, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(exported.local_pose, builtin.local_pose, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(exported.confidence, builtin.confidence, rtol=1e-5, atol=1e-5)
    assert builtin.confidence.max() > 0  # a real comparison, not of all-zero maps


class ForeignModel(nn.Module):
    """A model of other conventions: BGR NHWC input, joints in reverse order, depth instead of
    distance, 32x32 heatmaps. Its heatmaps are Gaussians at a known pose's pixels (so the decoding
    is checked against the truth) and a third output is the mean of each input channel (so the
    preprocessing is checked against the frame)."""

    def __init__(self, maps, depth):
        super().__init__()
        self.register_buffer("maps", maps)
        self.register_buffer("depth", depth)

    def forward(self, x):
        batch = x.shape[0]
        return {"maps": self.maps.flip(0).expand(batch, -1, -1, -1) + 0.0 * x.mean(),
                "depth": self.depth.flip(0).expand(batch, -1), "channel_means": x.mean((1, 2))}


def test_yaml_describes_colour_layout_joint_order_depth_and_grid(camera, frames, tmp_path):
    from egomocap.render.body import MEAN_LOCAL_POSE

    grid32 = type(MO2CAP2_CROP)(heatmap_size=32)
    uv = camera.project(MEAN_LOCAL_POSE)
    maps = torch.from_numpy(grid32.gaussian_heatmaps(uv, 0.8))
    model = ForeignModel(maps, torch.tensor(MEAN_LOCAL_POSE[:, 2], dtype=torch.float32)).eval()
    with torch.no_grad():
        traced = torch.jit.trace(model, torch.zeros(1, 256, 256, 3), strict=False)
    traced.save(str(tmp_path / "foreign.ts"))
    description = {
        "format": "torchscript", "file": "foreign.ts",
        "input": {"image_size": [1280, 1024], "crop_size": 1024, "size": 256, "colour": "bgr", "layout": "nhwc",
                  "mean": [0.1, 0.2, 0.3], "std": [0.5, 0.25, 0.125]},
        "outputs": {"heatmaps": "maps", "heatmap_size": 32, "distance": "depth", "distance_kind": "depth",
                    "joints": list(reversed(JOINT_NAMES))},
    }
    (tmp_path / "foreign.yaml").write_text(yaml.safe_dump(description))
    estimator = load_estimator(tmp_path / "foreign.yaml", camera, flip_test=False)  # its maps ignore the image
    out = estimator.estimate(frames)

    np.testing.assert_allclose(out.local_pose, np.broadcast_to(MEAN_LOCAL_POSE, out.local_pose.shape), atol=2e-3)
    assert out.heatmaps.shape == (2, 15, 64, 64)  # resampled onto the Mo2Cap2 grid, peaks where the joints are
    peaks = MO2CAP2_CROP.heatmap_peaks(out.heatmaps)[0]
    assert np.abs(peaks - uv).max() < 4.0
    means = estimator.runner(estimator.preprocess(frames))["channel_means"]
    import cv2

    crop = cv2.resize(MO2CAP2_CROP.crop_image(frames[0]), (256, 256), interpolation=cv2.INTER_AREA)
    expected = (crop[..., ::-1].reshape(-1, 3).mean(0) / 255.0 - [0.1, 0.2, 0.3]) / [0.5, 0.25, 0.125]
    np.testing.assert_allclose(means[0], expected, rtol=1e-4)


def test_mean_decoding_changes_only_the_rays(network_file, camera, frames):
    peak = load_estimator(network_file, camera).estimate(frames)
    mean = load_estimator(network_file, camera, decoding="mean").estimate(frames)
    np.testing.assert_array_equal(mean.heatmaps, peak.heatmaps)
    np.testing.assert_array_equal(mean.confidence, peak.confidence)
    np.testing.assert_allclose(np.linalg.norm(mean.local_pose, axis=-1), np.linalg.norm(peak.local_pose, axis=-1))
    # The default's rays are the heatmap peaks' (Mo2Cap2's decoding; this untrained network's peaks
    # in the crop's corners lie beyond the lens' calibrated circle); the mean's lie elsewhere.
    peaks = MO2CAP2_CROP.heatmap_peaks(peak.heatmaps)[0]
    inside = camera.inside_circle(peaks)
    assert inside.sum() >= 10
    np.testing.assert_allclose(camera.project(peak.local_pose)[inside], peaks[inside], atol=1e-6)
    assert np.abs(camera.project(mean.local_pose) - camera.project(peak.local_pose)).max() > 1.0
    with pytest.raises(ValueError, match="decoding must be one of peak, mean .*got 'centroid'"):
        load_estimator(network_file, camera, decoding="centroid")


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("format"), "'format' is None"),
    (lambda d: d.update(format="caffe"), "'format' is 'caffe'"),
    (lambda d: d.update(file="absent.onnx"), "absent.onnx"),
    (lambda d: d["input"].update(colour="cmyk"), "'colour' is 'cmyk'"),
    (lambda d: d["input"].update(layout="chwn"), "'layout'"),
    (lambda d: d["input"].update(mean=[0.5]), "'mean'"),
    (lambda d: d["input"].update(crop_size=1000), "not a multiple"),
    (lambda d: d["input"].pop("size"), "'size' is missing"),
    (lambda d: d["outputs"].update(joints=["Head"] * 15), "'joints'"),
    (lambda d: d["outputs"].update(distance_kind="disparity"), "'distance_kind'"),
    (lambda d: d.pop("outputs"), "'outputs' is missing"),
])
def test_bad_description_names_the_file_and_field(edit, message, network_file, tmp_path):
    path = export_model(load_model(network_file), tmp_path, "torchscript")
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError) as err:
        read_description(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_bad_model_files_are_named(camera, tmp_path, network_file):
    with pytest.raises(ValueError, match="no such model file"):
        load_estimator(tmp_path / "none.pt", camera)
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="junk.pt"):
        load_estimator(tmp_path / "junk.pt", camera)
    with pytest.raises(ValueError, match="YAML description"):
        load_estimator(tmp_path / "model.onnx", camera)
    path = export_model(load_model(network_file), tmp_path, "onnx")
    (tmp_path / "estimator.onnx").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="ONNX Runtime cannot load"):
        load_estimator(path, camera)
    description = yaml.safe_load(path.read_text())
    description["input"]["image_size"] = [640, 480]
    description["input"]["crop_size"] = 256
    path.write_text(yaml.safe_dump(description))
    with pytest.raises(ValueError, match="takes 640x480 frames"):
        load_estimator(path, camera)


def test_estimate_crops_matches_estimate_on_the_resized_crop(network_file, camera, frames):
    estimator = load_estimator(network_file, camera)
    import cv2

    crops = np.stack([cv2.resize(MO2CAP2_CROP.crop_image(f), (256, 256), interpolation=cv2.INTER_AREA) for f in frames])
    a, b = estimator.estimate(frames), estimator.estimate_crops(crops)
    np.testing.assert_array_equal(a.heatmaps, b.heatmaps)
    with pytest.raises(ValueError, match="crops must be uint8"):
        estimator.estimate_crops(crops[:, :128])


def test_shipped_model_loads_and_has_its_record(camera):
    estimator = load_estimator("shipped", camera)
    meta = estimator.metadata
    assert SHIPPED_MODEL.stat().st_size < 20e6
    assert meta["format"] == "egoposenet" and meta["data"]["val_clips"] and meta["git_commit"]
    assert meta["validation"]["mpjpe_mm"] < 200 and meta["validation"]["pck_5_percent"] > 0.5
    assert estimator_fps(estimator, repeats=2, warmup=1, threads=1) > 0


def test_export_command_writes_a_model_the_api_loads(tmp_path, camera, frames, capsys):
    from egomocap.cli import main

    assert main(["export-estimator", "--format", "onnx", "--out", str(tmp_path)]) == 0
    description = capsys.readouterr().out.strip()
    assert description.endswith("estimator.onnx.yaml")
    exported = load_estimator(description, camera).estimate(frames[:1])
    shipped = load_estimator("shipped", camera).estimate(frames[:1])
    np.testing.assert_allclose(exported.local_pose, shipped.local_pose, rtol=1e-5, atol=1e-5)
    assert main(["export-estimator", "--format", "onnx", "--out", str(tmp_path), "--model", "none.pt"]) == 2
    err = capsys.readouterr().err
    assert "none.pt" in err and len(err.strip().splitlines()) == 1


class BrightnessModel(nn.Module):
    """Every joint's heatmap is the input's brightness pooled onto the 64x64 grid (so a mirrored
    input gives a mirrored map); joint j's distance is (j + 1) / 10 m whatever the input."""

    def forward(self, x):
        maps = torch.nn.functional.avg_pool2d(x.mean(1, keepdim=True) + 1.0, 4).expand(-1, 15, -1, -1)
        return maps.contiguous(), torch.arange(1.0, 16.0).div(10.0).expand(x.shape[0], -1)


def test_flip_test_maps_the_mirrored_run_back_and_swaps_the_sides(camera):
    from ego_msgs_py.skeleton import MIRROR
    from ego_pose_estimator.estimator import BUILTIN, PoseEstimator, _TorchRunner

    crops = np.zeros((2, 256, 256, 3), np.uint8)
    crops[0, 96:104, 60:68] = 255   # a bright patch left of the centre, and one lower right
    crops[1, 180:188, 170:178] = 255
    calls = []

    def runner(x):
        calls.append(len(x))
        return _TorchRunner(BrightnessModel(), nhwc_as_channels_last=True)(x)

    plain = PoseEstimator(BUILTIN, runner, camera, "test").estimate_crops(crops)
    flipped = PoseEstimator(BUILTIN, runner, camera, "test", flip_test=True).estimate_crops(crops)
    assert calls == [2, 4]  # the mirrored crops go in the same batch
    # Mirrored, run and mirrored back: the same maps (the patch's peak in place, not also at its
    # mirror image), up to the blur of two sub-pixel resamplings at the patch's sharp edges.
    np.testing.assert_allclose(flipped.heatmaps, plain.heatmaps, atol=0.15 * plain.heatmaps.max())
    np.testing.assert_allclose(flipped.heatmaps.sum((2, 3)), plain.heatmaps.sum((2, 3)), rtol=0.01)
    np.testing.assert_allclose(MO2CAP2_CROP.heatmap_peaks(flipped.heatmaps)[0],
                               MO2CAP2_CROP.heatmap_peaks(plain.heatmaps)[0], atol=0.5)
    # Distances: each joint's the mean of its own and its mirror joint's.
    expected = (np.arange(1, 16) + np.arange(1, 16)[list(MIRROR)]) / 20.0
    np.testing.assert_allclose(np.linalg.norm(flipped.local_pose, axis=-1), np.broadcast_to(expected, (2, 15)),
                               rtol=1e-6)

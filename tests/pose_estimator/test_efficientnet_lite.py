"""EfficientNet-Lite0 written here, loaded with the ImageNet weights of the PyPI package, and the
pose network built on it."""

import io

import cv2
import numpy as np
import onnxruntime
import pytest
import torch

from ego_pose_estimator.efficientnet_lite import (
    EfficientNetLite0,
    EfficientNetLite0Features,
    SamePadConv2d,
    imagenet_input,
    imagenet_state_dict,
    imagenet_weights_path,
    load_imagenet_weights,
)
from ego_pose_estimator.network import EgoPoseNet, check_config, prepare_for_inference

LITE = {"backbone": "efficientnet_lite0", "backbone_blocks": 11, "encoder_size": 192, "decoder": (64, 32)}


@pytest.fixture(scope="module")
def classifier():
    return load_imagenet_weights(EfficientNetLite0()).eval()


@pytest.mark.parametrize("photo, classes, least", [("chelsea", range(281, 286), 0.5), ("coffee", [967], 0.8)])
def test_the_imagenet_weights_recognise_photographs(classifier, photo, classes, least):
    """scikit-image's photographs of a tabby cat and a cup of espresso, squashed to 224 x 224 as
    the weights were evaluated, come out as ImageNet's cats (281-285) and espresso (967)."""
    import skimage.data

    image = cv2.resize(getattr(skimage.data, photo)(), (224, 224), interpolation=cv2.INTER_LINEAR)
    with torch.no_grad():
        probability = classifier(imagenet_input(image[None])).softmax(1)[0]
    assert int(probability.argmax()) in classes and float(probability.max()) > least


def test_same_padding_is_tensorflows():
    """Stride 2 on an even input: k - 2 pixels of padding, the extra one after (TF 'same')."""
    for kernel in (3, 5):
        conv = SamePadConv2d(1, 1, kernel, stride=2)
        with torch.no_grad():
            conv.weight.zero_()
            conv.weight[0, 0, 0, 0] = 1.0  # picks the pixel at the kernel's top-left corner
        x = torch.arange(64.0).reshape(1, 1, 8, 8)
        before = (kernel - 2) // 2
        assert conv(x).shape == (1, 1, 4, 4)
        assert conv(x)[0, 0, 1, 1] == x[0, 0, 2 - before, 2 - before]


def test_the_features_take_the_weights_of_their_blocks():
    for blocks, widths in ((16, (24, 40, 112, 320)), (11, (24, 40, 112))):
        features = load_imagenet_weights(EfficientNetLite0Features(blocks)).eval()
        assert features.widths == widths
        with torch.no_grad():
            out = features(torch.zeros(1, 3, 256, 256))
        assert [f.shape[-1] for f in out] == [64, 32, 16, 8][:len(widths)]


def test_a_foreign_weights_file_is_one_clear_error(tmp_path):
    other = tmp_path / "other.pth"
    torch.save({"conv.weight": torch.zeros(1)}, other)
    with pytest.raises(ValueError, match=r"other.pth: no _conv_stem.weight \(for stem.0.weight\)"):
        imagenet_state_dict(EfficientNetLite0Features(11), other)
    (tmp_path / "junk.pth").write_text("not a file torch wrote")
    with pytest.raises(ValueError, match="junk.pth: not an EfficientNet-Lite0 weights file"):
        imagenet_state_dict(EfficientNetLite0Features(11), tmp_path / "junk.pth")
    assert imagenet_weights_path().endswith("efficientnet-lite0-57934424.pth")


def test_the_pose_network_on_the_backbone_gives_the_estimators_outputs():
    model = EgoPoseNet(LITE).eval()
    assert model.config["widths"] == (24, 40, 112) and model.config["stem"] == 32
    with torch.no_grad():
        heatmaps, distances = model(torch.zeros(2, 3, 256, 256))
    assert heatmaps.shape == (2, 15, 64, 64) and distances.shape == (2, 15) and (distances > 0).all()


def test_the_backbone_sets_its_own_shape():
    with pytest.raises(ValueError, match=r"widths is set by the efficientnet_lite0 backbone"):
        check_config({**LITE, "widths": (32, 64, 128)})
    with pytest.raises(ValueError, match="backbone_blocks of efficientnet_lite0 must be 16"):
        check_config({**LITE, "backbone_blocks": 12})
    with pytest.raises(ValueError, match="backbone must be one of resnet, efficientnet_lite0"):
        check_config({"backbone": "vgg"})


def _randomised_lite():
    torch.manual_seed(0)
    model = EgoPoseNet(LITE)
    load_imagenet_weights(model.backbone)
    with torch.no_grad():
        model.heatmap.weight.normal_(0, 0.1)
        model.distance_mlp[-1].weight.normal_(0, 0.1)
    return model.eval()


def test_fused_torch_and_onnx_runtime_agree_with_plain_eval():
    model = _randomised_lite()
    x = torch.from_numpy(np.random.default_rng(0).uniform(-1, 1, (2, 3, 256, 256)).astype(np.float32))
    with torch.no_grad():
        heatmaps, distances = model(x)
        fast = prepare_for_inference(model)(x.contiguous(memory_format=torch.channels_last))
    assert heatmaps.abs().max() > 0.1
    torch.testing.assert_close(fast[0], heatmaps, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(fast[1], distances, rtol=1e-4, atol=1e-4)
    buffer = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(prepare_for_inference(model, channels_last=False), (x[:1],), buffer, input_names=["image"],
                          dynamic_axes={"image": {0: "batch"}}, dynamo=False)
    session = onnxruntime.InferenceSession(buffer.getvalue(), providers=["CPUExecutionProvider"])
    onnx_maps, onnx_distances = session.run(None, {"image": x.numpy()})
    # float32 sums in another order: agreement to 1e-4 of the outputs' range
    assert np.abs(onnx_maps - heatmaps.numpy()).max() <= 1e-4 * np.abs(heatmaps.numpy()).max()
    assert np.abs(onnx_distances - distances.numpy()).max() <= 1e-4 * np.abs(distances.numpy()).max()


def test_the_benchmark_times_another_network_beside_the_shipped_one(tmp_path):
    from ego_pose_estimator.network import save_model
    from egomocap.runs.bench import estimator_figures

    from data_files import CALIBRATIONS

    save_model(_randomised_lite(), tmp_path / "lite.pt")
    figures = estimator_figures(CALIBRATIONS["mo2cap2"], repeats=1, frames=2, compare_model=tmp_path / "lite.pt")
    compared = figures["compared_model"]
    assert compared["estimator_fps"] > 0 and compared["estimator_fps_onnxruntime"] > 0
    assert compared["parameters"] == sum(p.numel() for p in EgoPoseNet(LITE).parameters())

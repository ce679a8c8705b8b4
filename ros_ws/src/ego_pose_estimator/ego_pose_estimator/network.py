"""The egocentric pose estimator network (paper Sec. 3.1), ROS-free, plain torch.

A 256x256 Mo2Cap2 crop of the fisheye frame (:data:`ego_msgs_py.crop.MO2CAP2_CROP`) goes in;
15 joint heatmaps on the 64x64 grid over the crop and each joint's Euclidean distance from the
camera (metres) come out. :func:`decode` turns them into an :class:`EstimatorOutput`: the local
3D pose is each heatmap peak's viewing ray times its distance (Mo2Cap2's initial 3D pose), or
the heatmap's mean ray (:func:`heatmap_rays`).

Architecture (:data:`DEFAULT_CONFIG`)
-------------------------------------
- Encoder, ``backbone``: "resnet" (the default, ours, trained from scratch) or
  "efficientnet_lite0" (:mod:`.efficientnet_lite`, started from ImageNet weights by
  ``egomocap train-estimator``): its first ``backbone_blocks`` inverted-residual blocks, 11 to
  stop at 1/16 (112 channels) or all 16 to 1/32, skips at 1/4 (24) and 1/8 (40). With
  ``encoder_size`` below ``input_size`` the 256 crop is resized bilinearly inside the network
  first (cost goes with its square; the decoder's 1/4 maps are then resized to the 64x64 grid),
  so that the crop, the renders and every caller stay as they are. The ResNet encoder:
- a 3x3 stride-2 stem (1/2), then one residual stage per entry of ``widths``, each
  opening with a stride-2 basic block (two 3x3 conv + BN, 1x1 conv + BN shortcut, ReLU after the
  sum) followed by ``blocks - 1`` stride-1 blocks: 1/4, 1/8, 1/16, 1/32 of the input for four stages.
- Heatmap head: upsample + conv with skip connections (a light U-Net / FPN decoder) from the
  deepest stage back to 1/4 = 64x64: per level a 1x1 conv + BN to the level's width at the coarse
  resolution, nearest 2x upsampling, the sum with the encoder stage of that resolution (through a
  1x1 conv + BN where widths differ), then a 3x3 conv + BN + ReLU; a final 1x1 conv gives the 15
  heatmaps, linear (trained by regression on Gaussian targets; :func:`decode` floors them at 0).
  Skips rather than a plain deconvolution stack because the 64x64 maps need the fine position that
  the stride-32 features have lost, and because three 4x4 deconvolutions up to 64x64 cost 0.4 GMAC
  even at 64 channels (4.3 GMAC for the last one alone at SimpleBaseline's 256), against 0.12
  GMAC for this decoder.
- Distance head: the deepest features, 1x1 conv + BN + ReLU to ``distance_channels``, pooled
  to a coarse ``distance_grid`` x ``distance_grid`` grid (8x8 at 1/32: no pooling), flattened,
  MLP (``distance_hidden``, ReLU) -> 15 distances, positive through softplus, the last bias set
  so that an untrained net says ``distance_init`` metres. A joint's distance from a head-mounted
  camera is a property of the whole posture (how far the arms reach, how bent the legs are), not
  of the local appearance at the joint's pixel, so a per-joint distance map sampled at the peak
  would have to encode the same global context in every cell; the pooled head does it once,
  costs nothing at 64x64, and keeps decoding independent of the peak finder. Pooling to a coarse
  grid rather than to 1x1 keeps where the body parts lie in the image, which constrains how far
  along its ray each joint can be.

Default size: 2.10 M parameters (8.5 MB as a float32 state dict), 0.52 GMAC per frame (stem 0.01,
stages 0.39, decoder + heatmaps 0.12, distance head < 0.001).

Measured (2-core x86 VM, torch 2.13 CPU, 2 threads, batch 1, :func:`estimator.estimator_fps`: preprocessing
~1.3 ms and decoding ~0.3 ms included; median of 7 interleaved runs of 60 frames; runs vary by
+-15 % on a shared machine): plain eval 88 frames/s, eval + channels-last 99, BN fused 102, fused +
channels-last 110, fused + trace + freeze 112, fused + channels-last + trace + freeze 121;
torch.compile on top of fused + channels-last gave +6 % after a 29 s compile, not worth a node
start. ``torch.inference_mode`` and ``torch.no_grad`` timed the same. The default of
:func:`prepare_for_inference` is fused + channels-last, eager: it stays a plain ``nn.Module``
without TorchScript, which torch 2.13 deprecates; ``trace=True`` buys the last ~10 %.

Inference: :func:`prepare_for_inference` (BN folded into the convolutions, channels-last,
optionally traced + frozen) and :func:`decode`; the preprocessing (crop, INTER_AREA resize,
normalisation) and the end-to-end frame rate are :mod:`.estimator`'s, shared with foreign models.

Normalisation: fixed (x / 255 - 0.5) / 0.5, i.e. [-1, 1], the same for every channel, for either
encoder: a grey (mono8) camera replicated to three channels stays grey after a channel-independent
normalisation, and EfficientNet-Lite's own (x - 127) / 128 differs from it by 0.4 % in scale and
0.004 in offset, which the fine-tuning absorbs.

The EfficientNet-Lite0 encoder at ``backbone_blocks`` 11 and ``encoder_size`` 192, decoder
(64, 32), has 0.91 M parameters and runs about as fast as the default network; all 16 blocks at
256 take half as long again (docs/estimator.md, "Estimator v3").
"""

import copy
import json
import math
import warnings

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.skeleton import NUM_JOINTS

from .efficientnet_lite import FEATURE_BLOCKS, EfficientNetLite0Features, block_specs
from .output import EstimatorOutput

DEFAULT_CONFIG = {
    "backbone": "resnet",          # the encoder: BACKBONES
    "backbone_blocks": 16,         # efficientnet_lite0: its first 16 (to 1/32) or 11 (to 1/16) blocks
    "encoder_size": 256,           # the input is resized to this inside the network (cost ~ its square)
    "stem": 16,                    # stem channels (1/2 resolution)
    "widths": (32, 64, 128, 256),  # one residual stage each, 1/4 ... 1/32
    "blocks": (1, 2, 2, 1),        # residual blocks per stage
    "decoder": (128, 64, 32),      # decoder widths at 1/16, 1/8, 1/4 (one fewer than stages)
    "distance_channels": 32,
    "distance_grid": 8,
    "distance_hidden": 128,
    "distance_init": 0.6,          # metres: softplus output of an untrained head
    "input_size": 256,
    "joints": NUM_JOINTS,
}

# "resnet": ours, from scratch (stem, widths, blocks); "efficientnet_lite0": ImageNet-pretrained
# (.efficientnet_lite), whose widths and blocks are its own.
BACKBONES = ("resnet", "efficientnet_lite0")
MODEL_FORMAT = "egoposenet"
NORM_MEAN = 0.5  # on [0, 1] pixel values, every channel
NORM_STD = 0.5


class ConvBN(nn.Sequential):
    """Conv2d (no bias) + BatchNorm2d (+ ReLU); :func:`fuse_batchnorm` folds the BN away."""

    def __init__(self, cin, cout, kernel=3, stride=1, relu=True):
        layers = [nn.Conv2d(cin, cout, kernel, stride, kernel // 2, bias=False), nn.BatchNorm2d(cout)]
        if relu:
            layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class BasicBlock(nn.Module):
    """ResNet basic block: 3x3 conv-BN-ReLU, 3x3 conv-BN, + shortcut, ReLU."""

    def __init__(self, cin, cout, stride=1):
        super().__init__()
        self.conv1 = ConvBN(cin, cout, 3, stride)
        self.conv2 = ConvBN(cout, cout, 3, 1, relu=False)
        self.shortcut = ConvBN(cin, cout, 1, stride, relu=False) if stride != 1 or cin != cout else nn.Identity()
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x):
        return self.relu(self.conv2(self.conv1(x)) + self.shortcut(x))


class UpLevel(nn.Module):
    """One decoder level: reduce at the coarse resolution, upsample 2x, add the skip, 3x3 conv."""

    def __init__(self, cin, cskip, cout):
        super().__init__()
        self.reduce = ConvBN(cin, cout, 1, relu=False)
        self.lateral = ConvBN(cskip, cout, 1, relu=False) if cskip != cout else nn.Identity()
        self.smooth = ConvBN(cout, cout, 3)

    def forward(self, x, skip):
        x = F.interpolate(self.reduce(x), scale_factor=2.0, mode="nearest")
        return self.smooth(x + self.lateral(skip))


def check_config(config):
    """The default config updated with ``config``; ValueError naming a bad entry."""
    unknown = set(config or {}) - set(DEFAULT_CONFIG)
    if unknown:
        raise ValueError(f"unknown network config keys: {', '.join(sorted(unknown))}")
    cfg = {**DEFAULT_CONFIG, **(config or {})}
    if cfg["backbone"] not in BACKBONES:
        raise ValueError(f"backbone must be one of {', '.join(BACKBONES)}, got {cfg['backbone']!r}")
    if cfg["backbone"] == "efficientnet_lite0":
        cfg.update(_lite0_shape(cfg["backbone_blocks"], config or {}))
    widths, blocks, decoder = tuple(cfg["widths"]), tuple(cfg["blocks"]), tuple(cfg["decoder"])
    if len(widths) not in (3, 4):
        raise ValueError(f"widths must have 3 or 4 stages (down to 1/16 or 1/32), got {len(widths)}")
    if len(blocks) != len(widths) or min(blocks) < 1:
        raise ValueError(f"blocks must give at least 1 block for each of the {len(widths)} stages, got {blocks}")
    if len(decoder) != len(widths) - 1:
        raise ValueError(f"decoder must have {len(widths) - 1} widths (one per level up to 1/4), got {len(decoder)}")
    for key in ("input_size", "encoder_size"):
        if cfg[key] % 2 ** (len(widths) + 1):
            raise ValueError(f"{key} {cfg[key]} is not a multiple of {2 ** (len(widths) + 1)}")
    if not cfg["distance_init"] > 0:
        raise ValueError(f"distance_init must be positive, got {cfg['distance_init']}")
    return {**cfg, "widths": widths, "blocks": blocks, "decoder": decoder}


def _lite0_shape(backbone_blocks, given):
    """stem, widths and blocks of the EfficientNet-Lite0 encoder keeping ``backbone_blocks``
    blocks (its own, recorded for the decoder); ValueError where ``given`` sets others."""
    if backbone_blocks not in (11, 16):
        raise ValueError(f"backbone_blocks of efficientnet_lite0 must be 16 (to 1/32) or 11 (to 1/16), "
                         f"got {backbone_blocks}")
    ends = [b for b in FEATURE_BLOCKS if b < backbone_blocks]
    specs = block_specs()
    shape = {"stem": specs[0][0], "widths": tuple(specs[b][1] for b in ends),
             "blocks": tuple(b - a for a, b in zip([-1] + ends[:-1], ends))}
    for key, value in shape.items():
        theirs = given.get(key, value)
        if (tuple(theirs) if isinstance(theirs, (list, tuple)) else theirs) != value:
            raise ValueError(f"{key} is set by the efficientnet_lite0 backbone ({value}), got {theirs}")
    return shape


class EgoPoseNet(nn.Module):
    """(B, 3, 256, 256) normalised crops -> heatmaps (B, 15, 64, 64), distances (B, 15) in metres."""

    def __init__(self, config=None):
        super().__init__()
        self.config = check_config(config)
        cfg = self.config
        if cfg["backbone"] == "efficientnet_lite0":
            self.backbone = EfficientNetLite0Features(cfg["backbone_blocks"])
        else:
            self.stem = ConvBN(3, cfg["stem"], 3, 2)
            stages, cin = [], cfg["stem"]
            for width, count in zip(cfg["widths"], cfg["blocks"]):
                rest = (BasicBlock(width, width) for _ in range(count - 1))
                stages.append(nn.Sequential(BasicBlock(cin, width, 2), *rest))
                cin = width
            self.stages = nn.ModuleList(stages)
        cin = cfg["widths"][-1]
        levels = []
        for skip, width in zip(reversed(cfg["widths"][:-1]), cfg["decoder"]):
            levels.append(UpLevel(cin, skip, width))
            cin = width
        self.decoder = nn.ModuleList(levels)
        self.heatmap = nn.Conv2d(cin, cfg["joints"], 1)

        self.heatmap_size = cfg["input_size"] // 4
        deep = cfg["widths"][-1]
        deep_size = cfg["encoder_size"] // 2 ** (len(cfg["widths"]) + 1)
        window = -(-deep_size // cfg["distance_grid"])  # pooled to at most distance_grid cells a side
        grid = deep_size // window
        self.distance_reduce = ConvBN(deep, cfg["distance_channels"], 1)
        # A fixed pooling window rather than an adaptive one: ONNX export needs static sizes.
        self.distance_pool = nn.AvgPool2d(window) if window > 1 else nn.Identity()
        self.distance_mlp = nn.Sequential(
            nn.Linear(cfg["distance_channels"] * grid * grid, cfg["distance_hidden"]), nn.ReLU(inplace=True),
            nn.Linear(cfg["distance_hidden"], cfg["joints"]))
        self._init_weights()

    def _init_weights(self):
        # A pretrained backbone keeps its own initialisation (efficientnet_lite.load_imagenet_weights).
        pretrained = {id(m) for m in self.backbone.modules()} if hasattr(self, "backbone") else set()
        for m in self.modules():
            if id(m) in pretrained:
                continue
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        for block in self.modules():  # zero-init the last BN of each residual branch (identity at start)
            if isinstance(block, BasicBlock):
                nn.init.zeros_(block.conv2[1].weight)
        nn.init.normal_(self.heatmap.weight, std=1e-3)
        nn.init.zeros_(self.heatmap.bias)
        last = self.distance_mlp[-1]
        nn.init.normal_(last.weight, std=1e-3)
        nn.init.constant_(last.bias, math.log(math.expm1(self.config["distance_init"])))  # softplus^-1

    def encode(self, x):
        """The encoder's features, finest (1/4) to deepest."""
        if hasattr(self, "backbone"):
            return self.backbone(x)
        x = self.stem(x)
        skips = []
        for stage in self.stages:
            x = stage(x)
            skips.append(x)
        return skips

    def forward(self, x):
        size = self.config["encoder_size"]
        if size != self.config["input_size"]:  # config, not x.shape: a traced graph keeps the branch
            x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)
        skips = self.encode(x)
        x = deep = skips[-1]
        for level, skip in zip(self.decoder, reversed(skips[:-1])):
            x = level(x, skip)
        heatmaps = self.heatmap(x)
        if size // 4 != self.heatmap_size:
            heatmaps = F.interpolate(heatmaps, size=(self.heatmap_size,) * 2, mode="bilinear", align_corners=False)
        d = self.distance_pool(self.distance_reduce(deep))
        distances = F.softplus(self.distance_mlp(torch.flatten(d, 1)))
        return heatmaps, distances


def deepened(model, config):
    """A copy of ``model`` with more residual blocks per stage (``config``: entries replacing the
    model's own, of which only ``blocks`` may differ, none fewer): the blocks it shares keep their
    weights, and each added block, appended to its stage, starts with its residual branch's last
    BN at zero, i.e. as the identity. So the deeper network computes exactly what ``model`` does
    and a fine-tuning continues from there. ValueError naming what differs otherwise."""
    grown = check_config({**model.config, **config})
    old = model.config
    differ = sorted(key for key in grown if key != "blocks" and grown[key] != old[key])
    if differ:
        raise ValueError(f"a deepened network keeps everything but blocks; {', '.join(differ)} differ")
    if len(grown["blocks"]) != len(old["blocks"]) or any(n < o for n, o in zip(grown["blocks"], old["blocks"])):
        raise ValueError(f"blocks {list(grown['blocks'])} drop blocks of the network's {list(old['blocks'])}")
    deeper = EgoPoseNet(grown)
    missing, unexpected = deeper.load_state_dict(model.state_dict(), strict=False)
    added = {f"stages.{s}.{b}." for s, (n, o) in enumerate(zip(grown["blocks"], old["blocks"])) for b in range(o, n)}
    assert not unexpected and all(any(k.startswith(p) for p in added) for k in missing), (missing, unexpected)
    return deeper.train(model.training)


def parameter_count(model):
    return sum(p.numel() for p in model.parameters())


def state_dict_bytes(model):
    """Size of the float32 state dict as torch.save writes it."""
    import io

    buffer = io.BytesIO()
    torch.save(model.state_dict(), buffer)
    return buffer.tell()


def save_model(model, path, metadata=None):
    """Write ``model`` as ``{"format", "config", "state_dict", "metadata"}``: plain tensors, lists
    and strings that :func:`load_model` reads back with ``torch.load(weights_only=True)``."""
    config = {k: list(v) if isinstance(v, tuple) else v for k, v in model.config.items()}
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    torch.save({"format": MODEL_FORMAT, "config": config, "state_dict": state,
                "metadata": json.dumps(metadata or {})}, path)


def load_model(path):
    """An eval-mode :class:`EgoPoseNet` from a file of :func:`save_model`, with its ``metadata``
    dict as an attribute; ValueError naming the file for anything else."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such model file") from None
    except Exception as err:  # torch raises pickle, zip and runtime errors for foreign files
        raise ValueError(f"{path}: not a model file that loads with weights_only ({type(err).__name__}: "
                         f"{str(err).splitlines()[0][:200]})") from None
    if not isinstance(data, dict) or data.get("format") != MODEL_FORMAT:
        raise ValueError(f"{path}: not an {MODEL_FORMAT} model file (written by `egomocap train-estimator`); "
                         "for TorchScript or ONNX models give their YAML description")
    model = EgoPoseNet(data["config"])
    try:
        model.load_state_dict(data["state_dict"])
    except RuntimeError as err:
        raise ValueError(f"{path}: weights do not match the config in the file ({str(err).splitlines()[0]})") from None
    model.metadata = json.loads(data.get("metadata") or "{}")
    return model.eval()


# ------------------------------------------------------------------------------------ inference

def fuse_batchnorm(model):
    """An eval-mode copy of ``model`` with every BatchNorm folded into the convolution before it."""
    fused = copy.deepcopy(model).eval()
    for module in fused.modules():  # ConvBN and efficientnet_lite.ConvBN6
        if isinstance(module, nn.Sequential) and len(module) > 1 and isinstance(module[0], nn.Conv2d) \
                and isinstance(module[1], nn.BatchNorm2d):
            module[0] = fuse_conv_bn_eval(module[0], module[1])
            module[1] = nn.Identity()
    return fused


def prepare_for_inference(model, fuse=True, channels_last=True, trace=False):
    """An eval-mode copy of ``model`` for live use: BN folded (``fuse``), channels-last weights,
    and optionally traced + frozen with TorchScript (``trace``). Gradients are off."""
    ready = fuse_batchnorm(model) if fuse else copy.deepcopy(model).eval()
    for p in ready.parameters():
        p.requires_grad_(False)
    if channels_last:
        ready = ready.to(memory_format=torch.channels_last)
    if trace:
        size = ready.config["input_size"]
        example = torch.zeros(1, 3, size, size)
        if channels_last:
            example = example.contiguous(memory_format=torch.channels_last)
        with torch.no_grad(), warnings.catch_warnings():
            # torch 2.13 marks TorchScript deprecated in favour of torch.compile, which compiles
            # anew at every start for little gain on this network; trace + freeze still works.
            warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.jit")
            ready = torch.jit.freeze(torch.jit.trace(ready, example))
    return ready


def image_batch(images, width=MO2CAP2_CROP.image_width, height=MO2CAP2_CROP.image_height):
    """Images of ``width`` x ``height`` as a list of (H, W, 3) RGB or (H, W) mono uint8 arrays;
    ValueError naming a bad one."""
    if isinstance(images, np.ndarray):
        if images.ndim == 4 or images.ndim == 3 and images.shape[1:] == (height, width):
            batch = list(images)  # a stack of colour (B, H, W, C) or mono (B, H, W) images
        elif images.ndim in (2, 3):
            batch = [images]  # one image
        else:
            raise ValueError(f"images have shape {images.shape}, expected (B, H, W, 3), (H, W, 3) or (H, W)")
    elif isinstance(images, (list, tuple)):
        batch = list(images)
    else:
        raise ValueError(f"images must be a numpy array or a list of them, got a {type(images).__name__}")
    if not batch:
        raise ValueError("no images given")
    out = []
    for index, image in enumerate(batch):
        name = f"image {index}"
        if not isinstance(image, np.ndarray):
            raise ValueError(f"{name} is a {type(image).__name__}, not a numpy array")
        if image.dtype != np.uint8:
            raise ValueError(f"{name} has dtype {image.dtype}, expected uint8")
        if image.ndim == 3 and image.shape[-1] == 1:
            image = image[..., 0]
        if not (image.ndim == 2 or image.ndim == 3 and image.shape[-1] == 3):
            raise ValueError(f"{name} has shape {image.shape}, expected (H, W, 3) RGB or (H, W) mono")
        if image.shape[:2] != (height, width):
            raise ValueError(f"{name} is {image.shape[1]}x{image.shape[0]} px, expected {width}x{height} "
                             "(the calibration's size)")
        out.append(image)
    return out


def decode(heatmaps, distances, camera, crop=MO2CAP2_CROP, decoding="peak", rays=None):
    """Network outputs -> :class:`EstimatorOutput`.

    ``heatmaps`` (B, 15, 64, 64) and ``distances`` (B, 15) metres, tensors or arrays. Heatmaps are
    floored at 0 (a linear head can dip below); each joint's ray (:func:`joint_rays`: the
    heatmap's sub-cell peak, or with ``decoding="mean"`` its mean ray) is scaled to its distance;
    confidence is the peak value (``crop.heatmap_peaks``). A joint whose heatmap has no positive
    value (not found) gets confidence 0 and the optical axis ray (the calibration's image centre,
    ``camera.cx, camera.cy``) times its distance, so the local pose is always finite where the
    distance is. ``rays``: :func:`cell_rays` of ``camera`` and ``crop``, where the caller keeps them.
    """
    maps = heatmaps.detach().cpu().numpy() if isinstance(heatmaps, torch.Tensor) else np.asarray(heatmaps)
    dist = distances.detach().cpu().numpy() if isinstance(distances, torch.Tensor) else np.asarray(distances)
    maps = np.maximum(maps.astype(np.float32, copy=False), 0.0)
    if maps.ndim != 4 or maps.shape[1:] != (NUM_JOINTS, crop.heatmap_size, crop.heatmap_size):
        raise ValueError(f"heatmaps must have shape (B, {NUM_JOINTS}, {crop.heatmap_size}, {crop.heatmap_size}), "
                         f"got {maps.shape}")
    if dist.shape != maps.shape[:2]:
        raise ValueError(f"distances must have shape {maps.shape[:2]}, got {dist.shape}")
    rays, confidence = joint_rays(maps, camera, crop, decoding, rays)
    return EstimatorOutput(maps, rays * dist.astype(np.float64)[..., None], confidence)


# How a heatmap gives its joint's ray: its sub-cell peak (the default) or its mean (:func:`heatmap_rays`).
DECODINGS = ("peak", "mean")


def joint_rays(maps, camera, crop, decoding="peak", rays=None):
    """Floored heatmaps (B, J, S, S) on ``crop``'s grid -> each joint's unit ray (B, J, 3) by
    ``decoding`` (:data:`DECODINGS`) and its confidence (B, J), the peak value; the optical axis
    ray where a heatmap has no positive value. ``rays``: the grid's :func:`cell_rays` (mean only)."""
    if decoding not in DECODINGS:
        raise ValueError(f"decoding must be one of {', '.join(DECODINGS)}, got {decoding!r}")
    uv, confidence = crop.heatmap_peaks(maps)
    if decoding == "mean":
        grid = cell_rays(camera, crop, maps.shape[-1]) if rays is None else rays
        return heatmap_rays(maps, grid, camera), confidence
    uv[~np.isfinite(uv).all(axis=-1)] = (camera.cx, camera.cy)
    return camera.rays(uv), confidence


# The power of the heatmap values that weigh each cell's ray (chosen on val; docs/estimator.md).
RAY_WEIGHT_POWER = 2


def cell_rays(camera, crop, size):
    """Unit viewing rays (size * size, 3) of the cell centres of a ``size`` grid over ``crop``."""
    return camera.rays(crop.grid_centres(size).reshape(-1, 2))


def heatmap_rays(maps, rays, camera):
    """Floored heatmaps (B, J, S, S) and their grid's :func:`cell_rays` -> each joint's unit ray
    (B, J, 3): the mean of the cell rays weighted by the squared heatmap, renormalised; the optical
    axis ray where a heatmap has no positive value.

    The heatmaps are trained to Gaussians by squared error, so where a joint is ambiguous (hidden
    behind the body, say) a map spreads over the places it may be, and its mean ray is nearer the
    truth on average than its highest peak: a better pose frame by frame, but no better an input
    for the segment optimiser, whose reprojection term pulls toward the peaks (docs/estimator.md,
    "Decoding": measured on val and on the benchmark). ``egomocap.train.estimator.joint_position_loss``
    is the same placement in torch, so that training can score it (``--joint-weight``).
    """
    weights = maps.reshape(maps.shape[:-2] + (-1,)).astype(np.float64) ** RAY_WEIGHT_POWER
    mean = weights @ rays
    norm = np.linalg.norm(mean, axis=-1, keepdims=True)
    axis = camera.rays(np.array([camera.cx, camera.cy]))
    return np.where(norm > 0, mean / np.where(norm > 0, norm, 1.0), axis)

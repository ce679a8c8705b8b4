"""`egomocap train-estimator`: train the fisheye pose network on renders of real mocap.

Data: every frame of the train split's sequences (an `egomocap dataset` folder) rendered as the
256x256 network crop, ``--looks`` times with different bodies and scenes per 1 s chunk (a room, or
with ``--environments`` in 70 % of the chunks a photographed panorama)
(:mod:`egomocap.estimator_data`, cached once, as JPEG unless ``--train-images npy``); validation
on the val split's renders (other CMU subjects, one look), every ``--val-every`` steps and at the
end.

Augmentation, on each batch in torch (cheap next to the network):

- geometric, about the principal point: left-right mirror (joint labels swapped), roll of
  +-``--max-roll`` degrees and zoom by up to +-``--max-zoom``. For a radially symmetric fisheye
  a roll about the optical axis and a mirror are exact camera motions; a zoom is a lens of another
  focal length (the image radius scales with the angle), so the net meets other calibrations and
  mounts; the 2D labels move with the image, the distances stay;
- the principal point moved by up to ``--max-shift`` fisheye pixels (a disc), so that a rig
  like the training camera but centred otherwise works without its calibration;
- photometric: exposure, per-channel gain (white balance), gamma, grey (mono cameras), box
  blur, chromatic aberration (20 %: red magnified and blue shrunk by 0.2-0.8 % about the
  principal point) and sensor noise;
- occluders (``--occluders``): an ellipse 10-40 % of the crop across covered with a piece of
  another image of the batch; the joints behind it keep their labels.
- partial crops (``--partial-crops``, 10 %): a straight cut through the image circle from one
  side blackens 5-30 % of the crop, as a sensor smaller than the circle does; the joints beyond
  it get no heatmap.

Targets: Gaussian heatmaps (sigma 1.5 cells, as the renderer's, zero for joints outside the image
circle) on the 64x64 grid, and each joint's distance from the camera. Loss: heatmap squared error
summed over the map and averaged over joints + ``--distance-weight`` x the mean absolute distance
error in metres, and with ``--joint-weight`` that weight x the mean 3D error (m) of the joints as
the ``mean`` decoding places them (:func:`joint_position_loss`). AdamW, linear warm-up then cosine
decay, bfloat16 autocast with channels-last (3x the fp32 throughput on a CPU with AVX512-BF16; the
loss and the weights stay fp32), seeded. Without native bfloat16 (AVX2 only) ``--precision auto``
trains in float32, which is faster there.
A checkpoint (``--checkpoint``, default in the cache folder; under 20 MB, to be committed between
sessions) is replaced every 500 steps; ``--resume`` continues from it, refusing one made with other
options. The training record keeps the wall and CPU seconds summed over the resumed runs.

Output: ``--out DIR`` gets ``estimator.pt`` (config + fp32 weights, loads with weights_only) and
``estimator.json`` (data manifest, config, commit, training record, validation figures).
"""

import hashlib
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.fisheye import load_camera
from ego_msgs_py.skeleton import JOINT_NAMES, MIRROR
from ego_pose_estimator.estimator import PoseEstimator
from ego_pose_estimator.network import (NORM_MEAN, NORM_STD, RAY_WEIGHT_POWER, EgoPoseNet, cell_rays, check_config,
                                        deepened, load_model, parameter_count, save_model)
from ego_pose_estimator.efficientnet_lite import imagenet_weights_path, load_imagenet_weights
from egomocap.estimator_data import DEFAULT_RENDERER, IMAGE_FORMATS, RENDERERS, build_cache, environment_set, file_digest
from egomocap.metrics import align
from egomocap.render.renderer import HEATMAP_SIGMA_CELLS
from egomocap.train_prior import git_commit

PCK_FRACTION = 0.05  # of the crop side (1024 fisheye pixels): 51.2 px
CHROMATIC_ABERRATION = 0.2  # share of the images with colour fringes


# --------------------------------------------------------------------------------- augmentation

class Augmenter:
    """Random batch augmentation for one calibration's renders (see the module docstring)."""

    def __init__(self, camera, max_roll_deg=12.0, max_zoom=0.08, crop=MO2CAP2_CROP, noise_seed=0,
                 partial_crops=0.1, max_shift_px=0.0, occluders=0.0):
        self.camera, self.crop = camera, crop
        self.partial_crops, self.max_shift, self.occluders = partial_crops, max_shift_px, occluders
        self.max_roll, self.max_zoom = math.radians(max_roll_deg), max_zoom
        self.centre = np.array([camera.cx, camera.cy])
        self.size = crop.input_size
        self.centre_grid = crop.fisheye_to_grid(self.centre, crop.input_size)
        # A bank of sensor-noise images, drawn once: a fresh normal per pixel cost more than the network's backward.
        self.noise = np.random.default_rng(noise_seed).standard_normal((16, self.size, self.size, 3), np.float32)

    def geometry(self, rng, count):
        """Per-sample 2x2 maps A (fisheye pixels about the principal point: p' = c + A (p - c) + t)
        and mirror flags; the shifts t are :meth:`shifts`."""
        roll = rng.uniform(-self.max_roll, self.max_roll, count)
        zoom = np.exp(rng.uniform(-math.log1p(self.max_zoom), math.log1p(self.max_zoom), count))
        mirror = rng.random(count) < 0.5
        cos, sin = np.cos(roll), np.sin(roll)
        rotation = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)
        flip = np.where(mirror, -1.0, 1.0)
        maps = zoom[:, None, None] * rotation * np.stack([flip, np.ones(count)], -1)[:, None, :]
        return maps, mirror

    def shifts(self, rng, count):
        """Per-sample moves t (B, 2) of the principal point, fisheye pixels, uniform in a disc of
        ``max_shift_px``: a rig like the training camera but not centred alike, used uncalibrated."""
        if not self.max_shift:
            return np.zeros((count, 2))
        angle, radius = rng.uniform(0.0, 2.0 * np.pi, count), self.max_shift * np.sqrt(rng.random(count))
        return np.stack([np.cos(angle), np.sin(angle)], -1) * radius[:, None]

    def __call__(self, images, joints_2d, distances, in_circle, rng):
        """uint8 (B, 256, 256, 3) + labels -> normalised inputs (B, 3, 256, 256, channels-last),
        target heatmaps (B, 15, 64, 64), distances (B, 15) and rays (B, 15, 3), all float32 torch
        tensors. A joint's target ray is the calibration's ray through its pixel in the augmented
        image (what the estimator decodes there: after a zoom, not the joint's true direction), or
        zero where it gets no heatmap."""
        count = len(images)
        maps, mirror = self.geometry(rng, count)
        shift = self.shifts(rng, count)
        scale = self.crop.crop_size / self.size  # fisheye pixels per input pixel
        # Per image in uint8 with OpenCV: ~10x cheaper than float grid_sample and pow on the batch.
        exposure = np.exp(rng.uniform(math.log(0.6), math.log(1.5), count))
        balance = rng.uniform(0.85, 1.15, (count, 3))
        gamma = rng.uniform(0.75, 1.35, count)
        grey = rng.random(count) < 0.15
        blur = rng.random(count) < 0.2
        aberration = np.where(rng.random(count) < CHROMATIC_ABERRATION, rng.uniform(0.002, 0.008, count), 0.0)
        levels = np.arange(256.0) / 255.0
        out = np.empty((count, self.size, self.size, 3), np.uint8)
        for i in range(count):
            move = self.centre_grid + shift[i] / scale - maps[i] @ self.centre_grid
            warp = np.concatenate([maps[i], move[:, None]], 1)
            image = cv2.warpAffine(images[i], warp, (self.size, self.size), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            table = np.clip(levels[:, None] * exposure[i] * balance[i], 0.0, 1.0) ** gamma[i]
            image = cv2.LUT(image, (255.0 * table + 0.5).astype(np.uint8)[:, None, :])
            if grey[i]:
                image = cv2.cvtColor(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
            if blur[i]:
                image = cv2.blur(image, (3, 3))
            if aberration[i]:
                image = chromatic_aberration(image, self.centre_grid + shift[i] / scale, aberration[i])
            out[i] = image
        uv = self.centre + shift[:, None, :] + np.einsum("bij,bkj->bki", maps, joints_2d - self.centre)
        self.occlude(out, rng)
        cut_away = self.partial_crop(out, uv, rng)
        # Noise and normalisation per image in numpy: one cache-friendly thread beats torch's
        # threaded passes over the whole batch here.
        pixels = np.empty(out.shape, np.float32)
        for i, (bank, sigma) in enumerate(zip(rng.integers(0, len(self.noise), count), rng.uniform(0.0, 0.03, count))):
            image = out[i].astype(np.float32)
            image += self.noise[bank] * np.float32(255.0 * sigma)
            np.clip(image, 0.0, 255.0, out=image)
            image *= np.float32(1.0 / (255.0 * NORM_STD))
            image -= np.float32(NORM_MEAN / NORM_STD)
            pixels[i] = image
        x = torch.from_numpy(pixels).permute(0, 3, 1, 2)  # NHWC memory: a channels-last (B, 3, S, S) view

        zoom = np.sqrt(np.abs(np.linalg.det(maps)))
        valid = in_circle & (np.linalg.norm(uv - self.centre - shift[:, None, :], axis=-1)
                             <= self.camera.image_circle_radius * zoom[:, None])
        valid &= ~cut_away
        distances = np.array(distances, dtype=np.float32)
        swap = list(MIRROR)
        uv[mirror], valid[mirror], distances[mirror] = uv[mirror][:, swap], valid[mirror][:, swap], \
            distances[mirror][:, swap]
        rays = np.zeros(uv.shape[:2] + (3,), np.float32)
        rays[valid] = self.camera.rays(uv[valid])
        return x, torch.from_numpy(self.crop.gaussian_heatmaps(uv, HEATMAP_SIGMA_CELLS, valid)), \
            torch.from_numpy(distances), torch.from_numpy(rays)

    def occlude(self, images, rng):
        """Cover, in an ``occluders`` share of the images (in place), an ellipse 10-40 % of the
        crop across with a piece of another image of the batch: something between the lens and
        the body (a hand-held thing, a table's edge, a passer-by). The labels stay: the joints
        behind it are where they were, to be inferred."""
        size = self.size
        for i in np.flatnonzero(rng.random(len(images)) < self.occluders):
            mask = np.zeros((size, size), np.uint8)
            centre = tuple(int(v) for v in rng.uniform(0.15 * size, 0.85 * size, 2))
            axes = tuple(int(v) for v in rng.uniform(0.05 * size, 0.2 * size, 2))
            cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
            donor = images[int(rng.integers(len(images)))]
            piece = np.roll(donor, tuple(int(v) for v in rng.integers(0, size, 2)), axis=(0, 1))
            images[i][mask > 0] = piece[mask > 0]

    def partial_crop(self, images, uv, rng):
        """Blacken, in a ``partial_crops`` share of the images (in place), everything beyond a
        straight cut through the image circle from one side, 5-30 % of the crop deep: a sensor
        smaller than the circle, or a frame cropped on its way, as real rigs deliver. The
        joints beyond the cut get no heatmap (as those outside the circle); their distances stay
        targets. Returns (B, 15) bool: the joints cut away."""
        cut_away = np.zeros(uv.shape[:2], bool)
        grid = self.crop.fisheye_to_grid(uv, self.size)  # (B, 15, 2) crop pixels (x, y)
        for i in np.flatnonzero(rng.random(len(images)) < self.partial_crops):
            side, depth = rng.integers(4), int(rng.uniform(0.05, 0.30) * self.size)
            axis = side % 2  # 0: a cut from the left or right (x), 1: from the top or bottom (y)
            if side < 2:
                edge = depth
                cut_away[i] = grid[i, :, axis] < edge - 0.5
                (images[i, :, :edge] if axis == 0 else images[i, :edge]).fill(0)
            else:
                edge = self.size - depth
                cut_away[i] = grid[i, :, axis] >= edge - 0.5
                (images[i, :, edge:] if axis == 0 else images[i, edge:]).fill(0)
        return cut_away


def chromatic_aberration(image, centre, strength):
    """``image`` (S, S, 3) RGB uint8 with its red channel magnified by 1 + ``strength`` about
    ``centre`` (x, y) and its blue one shrunk by as much: the colour fringes of a simple lens,
    growing toward the rim."""
    out = image.copy()
    size = image.shape[1], image.shape[0]
    for channel, scale in ((0, 1.0 + strength), (2, 1.0 - strength)):
        warp = np.array([[scale, 0.0, (1.0 - scale) * centre[0]], [0.0, scale, (1.0 - scale) * centre[1]]])
        out[..., channel] = cv2.warpAffine(np.ascontiguousarray(image[..., channel]), warp, size,
                                           flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out


# --------------------------------------------------------------------------------- joint loss

def joint_position_loss(heatmaps, distances, target_rays, target_distances, grid_rays):
    """Mean Euclidean error (m) of the joints as the ``mean`` decoding places them
    (:func:`~ego_pose_estimator.network.heatmap_rays`: the cell rays weighted by the floored heatmap
    to the power RAY_WEIGHT_POWER, renormalised, times the distance) against the targets, over
    the joints with a target ray (non-zero). Differentiable in the heatmaps and the distances, so
    the maps learn the shape whose mean lies on the joint, not only its peak.

    ``heatmaps`` (B, J, S, S), ``distances`` (B, J), ``target_rays`` (B, J, 3) (zero: no target),
    ``target_distances`` (B, J), ``grid_rays`` (S * S, 3) float32 tensors (:func:`cell_rays`)."""
    weights = heatmaps.clamp(min=0.0).flatten(2) ** RAY_WEIGHT_POWER
    mean = weights @ grid_rays
    rays = mean / mean.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    valid = target_rays.norm(dim=-1) > 0
    error = (rays * distances[..., None] - target_rays * target_distances[..., None]).norm(dim=-1)
    return error[valid].sum() / valid.sum().clamp(min=1)


# --------------------------------------------------------------------------------- validation

def predict(estimator, cache, indices, batch=32):
    """An estimator (:class:`~ego_pose_estimator.estimator.PoseEstimator`) on cached frames:
    local (N, 15, 3), its pixels (N, 15, 2): each joint's heatmap peak, which its ray was built on
    (the image centre for a joint not found), and the per-joint confidence (N, 15)."""
    outputs = [estimator.estimate_crops(np.ascontiguousarray(cache.images[indices[start:start + batch]]))
               for start in range(0, len(indices), batch)]
    local = np.concatenate([o.local_pose for o in outputs])
    confidence = np.concatenate([o.confidence for o in outputs])
    return local, estimator.camera.project(local.reshape(-1, 3)).reshape(local.shape[:-1] + (2,)), confidence


# Joint groups of the confidence figures (the optimiser's reprojection term weighs each heatmap
# by its confidence, so confidence must fall as the error grows).
JOINT_GROUPS = {"neck_shoulders": ("Neck", "R_shoulder", "L_shoulder"),
                "elbows_wrists": ("R_elbow", "R_wrist", "L_elbow", "L_wrist"), "hips": ("R_hip", "L_hip"),
                "knees": ("R_knee", "L_knee"), "ankles_feet": ("R_ankle", "R_foot", "L_ankle", "L_foot")}


def rank_correlation(a, b):
    """Spearman's rank correlation of two equally long 1-D arrays (None for fewer than 3 values)."""
    if len(a) < 3:
        return None
    ranks = [np.argsort(np.argsort(x, kind="stable"), kind="stable").astype(np.float64) for x in (a, b)]
    ra, rb = (r - r.mean() for r in ranks)
    scale = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / scale) if scale > 0 else None


def confidence_figures(confidence, error_px, joint_mm, inside):
    """Rank correlation of per-joint confidence with the 2D error (joints inside the image circle)
    and with the 3D error, per joint group and over all joints: negative when confidence means
    something."""
    figures = {}
    for group, names in {**JOINT_GROUPS, "all": JOINT_NAMES}.items():
        columns = [JOINT_NAMES.index(n) for n in names]
        c, e2, e3, keep = (x[:, columns].ravel() for x in (confidence, error_px, joint_mm, inside))
        figures[group] = {"error_2d": rank_correlation(c[keep], e2[keep]), "error_3d": rank_correlation(c, e3)}
    return figures


def _mean_or_none(values):
    return float(values.mean()) if values.size else None


def validation_figures(local_pred, uv_pred, labels, indices, crop=MO2CAP2_CROP, confidence=None):
    """The README's validation figures: 2D error (fisheye = 1024-crop pixels) and PCK@5 % over joints
    inside the image circle, split by visibility; 3D local MPJPE and PA-MPJPE (mm) over all joints;
    with ``confidence`` (N, 15), its rank correlation with the errors (:func:`confidence_figures`)."""
    gt_uv, gt_local = labels["joints_2d"][indices], labels["local"][indices]
    inside, visible = labels["in_circle"][indices], labels["visible"][indices]
    error_px = np.linalg.norm(uv_pred - gt_uv, axis=-1)
    threshold = PCK_FRACTION * crop.crop_size
    joint_mm = 1000.0 * np.linalg.norm(local_pred - gt_local, axis=-1)
    aligned = np.stack([align(p, g) for p, g in zip(local_pred, gt_local)])
    figures = {
        "frames": int(len(indices)),
        "error_2d_px": float(error_px[inside].mean()),
        "error_2d_px_median": float(np.median(error_px[inside])),
        "error_2d_px_visible": _mean_or_none(error_px[inside & visible]),
        "error_2d_px_hidden": _mean_or_none(error_px[inside & ~visible]),
        "pck_5_percent": float((error_px[inside] < threshold).mean()),
        "mpjpe_mm": float(joint_mm.mean()),
        "pa_mpjpe_mm": float(1000.0 * np.linalg.norm(aligned - gt_local, axis=-1).mean()),
        "mpjpe_mm_per_joint": {name: round(float(v), 1) for name, v in zip(JOINT_NAMES, joint_mm.mean(0))},
        "visible_fraction": float(visible[inside].mean()),
    }
    if confidence is not None:
        figures["confidence_rank_correlation"] = confidence_figures(confidence, error_px, joint_mm, inside)
    return figures


# --------------------------------------------------------------------------------- training

PRECISIONS = ("auto", "bfloat16", "float32")


def _use_bfloat16(precision):
    """bfloat16 autocast ran the step 3x faster than float32 on a CPU with AVX512-BF16; without
    native bfloat16 (AVX2) torch emulates it, slower than float32: ``auto`` picks by the CPU."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return precision == "bfloat16"


def dataset_identity(dataset):
    """A digest of the dataset's manifest without the source files' absolute paths: the same
    dataset made on another machine, whose shared data lies elsewhere, resumes the same run."""
    manifest = json.loads((Path(dataset) / "manifest.json").read_text())
    manifest["clips"] = [{k: v for k, v in clip.items() if k != "source"} for clip in manifest["clips"]]
    manifest.pop("excluded", None)  # names the excluded files by their paths
    return hashlib.sha256(json.dumps(manifest, sort_keys=True).encode()).hexdigest()


def save_checkpoint(path, model, optimiser, record):
    """The resumable training state in one file, replaced atomically. Adam's moments are kept in
    bfloat16 (half the file: it is committed between sessions, under 20 MB); loading casts them
    back to the weights' float32, a rounding the next steps absorb."""
    state = optimiser.state_dict()
    state["state"] = {index: {key: value.to(torch.bfloat16) if key in ("exp_avg", "exp_avg_sq") else value
                              for key, value in moments.items()} for index, moments in state["state"].items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    torch.save({"model": model.state_dict(), "optimiser": state, **record}, partial)
    partial.replace(path)


def _learning_rate(step, steps, lr, warmup):
    if step < warmup:
        return lr * (step + 1) / warmup
    return 0.5 * lr * (1.0 + math.cos(math.pi * (step - warmup) / max(1, steps - warmup)))


def _progress_line(step, steps, losses, rate, started, first_step=0):
    done = step / steps
    # From this process's own pace: a resumed run's earlier steps took none of its time.
    ran = (step - first_step) / max(1, steps - first_step)
    eta = (time.monotonic() - started) / max(ran, 1e-9) * (1.0 - ran)
    bar = "#" * int(30 * done)
    joints = f"joints {losses[2] * 100:.1f} cm " if len(losses) > 2 else ""
    return (f"step {step}/{steps} [{bar:<30}] heatmap {losses[0]:.3f} distance {losses[1] * 100:.1f} cm "
            f"{joints}{rate:.0f} images/s eta {eta / 60:.1f} min")


def train_estimator(dataset, calibration, out, cache_dir, steps=10000, batch=32, lr=2e-3, weight_decay=1e-4,
                    warmup=300, distance_weight=20.0, looks=2, max_roll_deg=12.0, max_zoom=0.08, val_every=1000,
                    val_stride=2, checkpoint_every=500, seed=0, threads=2, jobs=2, resume=False, config=None,
                    renderer=DEFAULT_RENDERER, precision="auto", partial_crops=0.1, checkpoint=None, pose_mix=0.0,
                    init_from=None, train_images="jpeg", joint_weight=0.0, environments=None, max_shift_px=0.0,
                    occluders=0.0, log=print):
    """Train and save the estimator; returns its metadata (also written as ``out/estimator.json``).
    ``checkpoint``: the resumable state's file (default ``cache_dir/estimator_checkpoint.pt``).
    ``pose_mix``: share of the train chunks rendered with composed poses (:mod:`egomocap.render.pose_mix`).
    ``init_from``: a model file of an earlier run to start from (a fine-tuning: its network config
    is used, or ``config`` where that only adds residual blocks (:func:`deepened`); its CPU time
    counts in the total).
    ``joint_weight``: weight of :func:`joint_position_loss` (m) in the loss (0: not computed).
    ``train_images``: how the train renders are stored (:data:`~egomocap.estimator_data.IMAGE_FORMATS`;
    JPEG so that many looks fit; the val renders stay raw, as the estimator report's).
    ``environments``: a folder of photographed panoramas for the looks (None: procedural rooms only).
    ``max_shift_px``: the principal point moved by up to this many fisheye pixels in augmentation.
    A network of the ``efficientnet_lite0`` backbone not started from ``init_from`` starts from
    the ImageNet weights (:func:`~ego_pose_estimator.efficientnet_lite.load_imagenet_weights`)."""
    bfloat16 = _use_bfloat16(precision)
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    out, cache_dir = Path(out), Path(cache_dir)
    camera = load_camera(calibration)
    initial = start = None
    if init_from:
        initial = start = load_model(init_from)
        if config is not None and check_config(config) != initial.config:
            try:  # more blocks per stage: the network grows, starting as the one it grows from
                start = deepened(initial, config)
            except ValueError as err:
                raise ValueError(f"--config against the network of {init_from}: {err}") from None
        config = start.config
    train = build_cache(dataset, calibration, cache_dir, "train", looks=looks, seed=seed, jobs=jobs, progress=log,
                        renderer=renderer, pose_mix=pose_mix, image_format=train_images, environments=environments)
    if batch > len(train):
        raise ValueError(f"batch {batch} is larger than the {len(train)} train renders of {dataset}: "
                         f"pass a smaller --batch")
    val = build_cache(dataset, calibration, cache_dir, "val", looks=1, seed=seed, jobs=jobs, progress=log,
                      renderer=renderer, environments=environments)
    val_indices = np.arange(0, len(val), val_stride)
    augment = Augmenter(camera, max_roll_deg, max_zoom, noise_seed=seed, partial_crops=partial_crops,
                        max_shift_px=max_shift_px, occluders=occluders)
    grid_rays = torch.from_numpy(cell_rays(camera, MO2CAP2_CROP, MO2CAP2_CROP.heatmap_size).astype(np.float32))

    model = EgoPoseNet(config)
    pretrained = None
    if start is not None:
        model.load_state_dict(start.state_dict())
    elif hasattr(model, "backbone"):
        weights = imagenet_weights_path()
        load_imagenet_weights(model.backbone, weights)
        pretrained = {"file": Path(weights).name, "sha256": file_digest(weights)}
    model = model.to(memory_format=torch.channels_last)
    decay = [p for n, p in model.named_parameters() if p.ndim > 1]
    no_decay = [p for n, p in model.named_parameters() if p.ndim <= 1]
    optimiser = torch.optim.AdamW([{"params": decay, "weight_decay": weight_decay},
                                   {"params": no_decay, "weight_decay": 0.0}], lr=lr)
    checkpoint_path = Path(checkpoint) if checkpoint else cache_dir / "estimator_checkpoint.pt"
    first_step, history, seconds_before, cpu_seconds_before = 0, [], 0.0, 0.0
    # What a resumed run must share with the one that wrote the checkpoint.
    # (Not the steps: a run may be extended, and the schedule then follows the new total.)
    run = {"config": {k: list(v) if isinstance(v, tuple) else v for k, v in model.config.items()},
           "batch": batch, "renderer": renderer, "looks": looks, "seed": seed,
           "dataset": dataset_identity(dataset)}
    if pose_mix:  # only then, so that checkpoints of runs before these options resume
        run["pose_mix"] = pose_mix
    if joint_weight:
        run["joint_weight"] = joint_weight
    if environments:
        run["environments"] = environment_set(str(environments)).digest
    if max_shift_px:
        run["max_shift_px"] = max_shift_px
    if max_zoom != 0.08:
        run["max_zoom"] = max_zoom
    if occluders:
        run["occluders"] = occluders
    init_record = None
    if initial is not None:
        earlier = initial.metadata.get("training", {})
        init_record = {"file": Path(init_from).name, "sha256": file_digest(init_from),
                       "steps": earlier.get("steps"), "cpu_seconds": earlier.get("cpu_seconds_total",
                                                                                 earlier.get("cpu_seconds"))}
        if initial.config["blocks"] != model.config["blocks"]:
            init_record["blocks"] = list(initial.config["blocks"])  # deepened from these
        run["init_from"] = init_record["sha256"]
    if resume and checkpoint_path.is_file():
        state = torch.load(checkpoint_path, weights_only=True)
        earlier = state.get("run", {})
        differ = sorted(key for key in run if earlier.get(key) != run[key])
        if differ:
            theirs = ", ".join(f"{key}={earlier.get(key)!r}" for key in differ)
            raise ValueError(f"{checkpoint_path}: made by a run with another {', '.join(differ)} ({theirs}); "
                             "pass the same options, or leave out --resume to start afresh")
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        first_step, history, seconds_before = state["step"], state["history"], state["seconds"]
        cpu_seconds_before = state["cpu_seconds"]
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        log(f"resumed at step {first_step} from {checkpoint_path}")
    elif resume:
        log(f"no checkpoint at {checkpoint_path} yet: starting at step 0")
    log(f"{len(train)} training renders ({looks} looks), {len(val_indices)} validation frames, "
        f"{parameter_count(model)} parameters, {steps} steps of {batch}, "
        f"{'bfloat16 autocast' if bfloat16 else 'float32'}")

    started, cpu_started = time.monotonic(), time.process_time()
    window, window_start = [], time.monotonic()
    tty = sys.stderr.isatty()
    for step in range(first_step, steps):
        model.train()
        for group in optimiser.param_groups:
            group["lr"] = _learning_rate(step, steps, lr, warmup)
        chosen = np.sort(rng.choice(len(train), batch, replace=False))
        labels = train.labels
        # train.images is memory-mapped (the page cache keeps what fits): a cache larger than memory trains too.
        x, target_maps, target_distances, target_rays = augment(
            train.images[chosen], labels["joints_2d"][chosen], labels["distances"][chosen],
            labels["in_circle"][chosen], rng)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bfloat16):
            heatmaps, distances = model(x)
        heatmaps, distances = heatmaps.float(), distances.float()
        heatmap_loss = ((heatmaps - target_maps) ** 2).sum((2, 3)).mean()
        distance_loss = (distances - target_distances).abs().mean()
        loss = heatmap_loss + distance_weight * distance_loss
        losses = [heatmap_loss.item(), distance_loss.item()]
        if joint_weight:
            joint_loss = joint_position_loss(heatmaps, distances, target_rays, target_distances, grid_rays)
            loss = loss + joint_weight * joint_loss
            losses.append(joint_loss.item())
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        window.append(losses)

        done = step + 1
        if done % 50 == 0 or done == steps:
            rate = len(window) * batch / (time.monotonic() - window_start)
            line = _progress_line(done, steps, np.mean(window, axis=0), rate, started, first_step)
            sys.stderr.write("\r" + line if tty else line + "\n")
            sys.stderr.flush()
            window, window_start = [], time.monotonic()
        if done % val_every == 0 or done == steps:
            local, uv, confidence = predict(PoseEstimator.from_network(model, camera, prepare=False), val,
                                            val_indices)
            figures = validation_figures(local, uv, val.labels, val_indices, confidence=confidence)
            history.append({"step": done, **{k: round(v, 4) for k, v in figures.items() if isinstance(v, float)}})
            log(("\n" if tty else "") + f"step {done}: val 2D {figures['error_2d_px']:.1f} px, PCK@5% "
                f"{100 * figures['pck_5_percent']:.1f} %, MPJPE {figures['mpjpe_mm']:.1f} mm, "
                f"PA-MPJPE {figures['pa_mpjpe_mm']:.1f} mm")
        if done % checkpoint_every == 0 or done == steps:
            save_checkpoint(checkpoint_path, model, optimiser, {
                "run": run, "step": done, "history": history, "seconds": seconds_before + time.monotonic() - started,
                "cpu_seconds": cpu_seconds_before + time.process_time() - cpu_started,
                "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state()})
    seconds = seconds_before + time.monotonic() - started
    cpu_seconds = cpu_seconds_before + time.process_time() - cpu_started

    local, uv, confidence = predict(PoseEstimator.from_network(model, camera, prepare=False), val, val_indices)
    figures = validation_figures(local, uv, val.labels, val_indices, confidence=confidence)
    dataset_manifest = json.loads((Path(dataset) / "manifest.json").read_text())
    metadata = {
        "format": "egoposenet",
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in model.config.items()},
        "parameters": parameter_count(model),
        "data": {
            "dataset_manifest_sha256": file_digest(Path(dataset) / "manifest.json"),
            "train_clips": train.clips, "val_clips": val.clips,
            "train_renders": len(train), "val_frames": len(val_indices), "looks": looks, "renderer": renderer,
            "train_images": train_images,
            "environments": environment_set(str(environments)).record() if environments else None,
            "calibration": Path(calibration).name, "calibration_sha256": file_digest(calibration),
            "calibration_text": Path(calibration).read_text(),  # the estimator maps other cameras into it
            "mocap_sources": sorted({c["source"] for c in dataset_manifest["clips"] if c["split"] in ("train", "val")}),
        },
        "training": {"steps": steps, "batch": batch, "lr": lr, "weight_decay": weight_decay, "warmup": warmup,
                     "distance_weight": distance_weight, "joint_weight": joint_weight,
                     "max_roll_deg": max_roll_deg, "max_zoom": max_zoom, "max_shift_px": max_shift_px,
                     "occluders": occluders,
                     "pretrained": pretrained,
                     "seed": seed, "threads": threads, "partial_crops": partial_crops, "pose_mix": pose_mix,
                     "init_from": init_record,
                     "precision": "bfloat16 autocast, fp32 weights" if bfloat16 else "float32",
                     "seconds": round(seconds, 1), "cpu_seconds": round(cpu_seconds, 1),
                     # this run's and the runs it started from: what the model cost in all
                     "cpu_seconds_total": round(cpu_seconds + ((init_record or {}).get("cpu_seconds") or 0.0), 1),
                     "history": history},
        "validation": figures,
        "git_commit": git_commit(),
        "torch": str(torch.__version__),
    }
    out.mkdir(parents=True, exist_ok=True)
    save_model(model, out / "estimator.pt", metadata)
    metadata["file_bytes"] = (out / "estimator.pt").stat().st_size
    (out / "estimator.json").write_text(json.dumps(metadata, indent=2))
    return metadata


def add_train_estimator_command(commands):
    from egomocap.paths import add_environments_option

    parser = commands.add_parser("train-estimator", help="train the fisheye pose network on renders of a dataset")
    parser.add_argument("--data", required=True, help="folder written by `egomocap dataset`")
    parser.add_argument("--calibration", help="calibration of the rendered camera, any form of docs/cameras.md (default: the Mo2Cap2 rig)")
    parser.add_argument("--out", required=True, help="folder for estimator.pt and estimator.json")
    parser.add_argument("--cache", default="data/estimator_cache",
                        help="folder for the cached renders and the checkpoint (default: data/estimator_cache)")
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--looks", type=int, default=2, help="renders of each training frame, each with other "
                                                             "bodies and scenes (default 2)")
    parser.add_argument("--distance-weight", type=float, default=20.0)
    parser.add_argument("--joint-weight", type=float, default=0.0,
                        help="weight of the 3D error (m) of the joints placed by the mean decoding (default 0: off)")
    parser.add_argument("--val-every", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--jobs", type=int, default=2, help="render processes (default 2)")
    parser.add_argument("--config", help='network config as JSON, e.g. \'{"widths": [32, 64, 128, 256]}\'')
    parser.add_argument("--resume", action="store_true", help="continue from the checkpoint (--checkpoint)")
    parser.add_argument("--renderer", choices=RENDERERS, default=DEFAULT_RENDERER,
                        help="training renders: anny meshes (the shipped model's) or capsule bodies")
    parser.add_argument("--precision", choices=PRECISIONS, default="auto",
                        help="bfloat16 autocast or float32 (default auto: bfloat16 where the CPU has it natively)")
    parser.add_argument("--partial-crops", type=float, default=0.1,
                        help="share of the training images cut by a straight edge through the circle (default 0.1)")
    parser.add_argument("--checkpoint", help="the resumable state's file (default: in --cache)")
    add_environments_option(parser)
    parser.add_argument("--max-zoom", type=float, default=0.08,
                        help="zoom the images by up to this share in augmentation, a lens of another focal length "
                        "(default 0.08)")
    parser.add_argument("--occluders", type=float, default=0.0,
                        help="share of the training images with a piece of another laid over part of it (default 0)")
    parser.add_argument("--max-shift", type=float, default=0.0, dest="max_shift_px",
                        help="move the principal point by up to this many fisheye pixels in augmentation, for "
                        "rigs like the training camera used without their calibration (default 0)")
    parser.add_argument("--pose-mix", type=float, default=0.0,
                        help="share of the training chunks whose poses are composed from limbs of other clips "
                             "with the head turned (mesh renderer; default 0)")
    parser.add_argument("--init-from", help="an estimator.pt of an earlier run to fine-tune (its network config, "
                                            "or --config with more blocks per stage: the added blocks start as "
                                            "the identity)")
    parser.add_argument("--train-images", choices=IMAGE_FORMATS, default="jpeg",
                        help="how the train renders are cached: JPEG at quality 95 (default; a tenth of the disk, "
                             "so more looks fit) or raw pixels (npy; an npy cache is kept and encoded)")
    parser.set_defaults(run=_run_train_estimator)


def _run_train_estimator(args):
    from egomocap.paths import default_calibration, environments_option

    config = None
    if args.config:
        try:
            config = json.loads(args.config)
        except json.JSONDecodeError as err:
            raise ValueError(f"--config is not valid JSON ({err.msg})") from None
        if not isinstance(config, dict):
            raise ValueError("--config must be a JSON object")
    for name in ("steps", "batch", "looks", "val_every", "threads", "jobs"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be at least 1")
    for name in ("partial_crops", "occluders"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            raise ValueError(f"--{name.replace('_', '-')} must be between 0 and 1")
    if not 0.0 <= args.pose_mix <= 1.0:
        raise ValueError("--pose-mix must be between 0 and 1")
    if args.joint_weight < 0.0:
        raise ValueError("--joint-weight must not be negative")
    if not 0.0 <= args.max_zoom < 1.0 or args.max_shift_px < 0.0:
        raise ValueError("--max-zoom must be in [0, 1) and --max-shift not negative")
    calibration = args.calibration or default_calibration()
    metadata = train_estimator(args.data, calibration, args.out, args.cache, steps=args.steps, batch=args.batch,
                               lr=args.lr, distance_weight=args.distance_weight, looks=args.looks,
                               val_every=args.val_every, seed=args.seed, threads=args.threads, jobs=args.jobs,
                               resume=args.resume, config=config, renderer=args.renderer,
                               precision=args.precision, partial_crops=args.partial_crops, checkpoint=args.checkpoint,
                               pose_mix=args.pose_mix, init_from=args.init_from, train_images=args.train_images,
                               joint_weight=args.joint_weight, environments=environments_option(args.environments, args.renderer),
                               max_shift_px=args.max_shift_px, max_zoom=args.max_zoom, occluders=args.occluders)
    v = metadata["validation"]
    print(json.dumps({"out": str(Path(args.out) / "estimator.pt"), "file_bytes": metadata["file_bytes"],
                      "seconds": metadata["training"]["seconds"], "error_2d_px": round(v["error_2d_px"], 2),
                      "pck_5_percent": round(v["pck_5_percent"], 4), "mpjpe_mm": round(v["mpjpe_mm"], 1),
                      "pa_mpjpe_mm": round(v["pa_mpjpe_mm"], 1)}))

"""`egomocap train-estimator`: train the fisheye pose network on renders of real mocap.

Data: every frame of the train split's sequences (an `egomocap dataset` folder) rendered as the
256x256 network crop, ``--looks`` times with different bodies and scenes per 1 s chunk (a room, or
with ``--environments`` in 70 % of the chunks a photographed panorama)
(:mod:`egomocap.train.renders`, cached once, as JPEG unless ``--train-images npy``); validation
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

import numpy as np
import torch

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.fisheye import load_camera
from ego_pose_estimator.efficientnet_lite import imagenet_weights_path, load_imagenet_weights
from ego_pose_estimator.estimator import PoseEstimator
from ego_pose_estimator.network import (
    RAY_WEIGHT_POWER,
    EgoPoseNet,
    cell_rays,
    check_config,
    deepened,
    load_model,
    parameter_count,
    save_model,
)
from egomocap.render.environment import environment_set
from egomocap.train.augment import Augmenter
from egomocap.train.options import PRECISIONS, TrainingOptions
from egomocap.train.prior import git_commit
from egomocap.train.renders import build_cache, file_digest
from egomocap.train.validation import predict, validation_figures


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


def train_estimator(dataset, calibration, out, cache_dir, options=TrainingOptions(), resume=False, checkpoint=None,
                    log=print):
    """Train and save the estimator with ``options`` (:class:`~egomocap.train.options.TrainingOptions`);
    returns its metadata (also written as ``out/estimator.json``). ``resume``: continue from
    ``checkpoint``, the resumable state's file (default ``cache_dir/estimator_checkpoint.pt``),
    refusing one of a run with other options that change what is learnt.

    ``init_from`` starts from a model file of an earlier run (a fine-tuning: its network config is
    used, or ``config`` where that only adds residual blocks, :func:`deepened`; its CPU time counts
    in the total). A network of the ``efficientnet_lite0`` backbone not started from ``init_from``
    starts from the ImageNet weights (:func:`~ego_pose_estimator.efficientnet_lite.load_imagenet_weights`)."""
    config = options.config
    bfloat16 = _use_bfloat16(options.precision)
    torch.set_num_threads(options.threads)
    torch.manual_seed(options.seed)
    rng = np.random.default_rng(options.seed)
    out, cache_dir = Path(out), Path(cache_dir)
    camera = load_camera(calibration)
    initial = start = None
    if options.init_from:
        initial = start = load_model(options.init_from)
        if config is not None and check_config(config) != initial.config:
            try:  # more blocks per stage: the network grows, starting as the one it grows from
                start = deepened(initial, config)
            except ValueError as err:
                raise ValueError(f"--config against the network of {options.init_from}: {err}") from None
        config = start.config
    train = build_cache(dataset, calibration, cache_dir, "train", looks=options.looks, seed=options.seed,
                        jobs=options.jobs, progress=log, renderer=options.renderer, pose_mix=options.pose_mix,
                        image_format=options.train_images, environments=options.environments)
    if options.batch > len(train):
        raise ValueError(f"batch {options.batch} is larger than the {len(train)} train renders of {dataset}: "
                         f"pass a smaller --batch")
    val = build_cache(dataset, calibration, cache_dir, "val", looks=1, seed=options.seed, jobs=options.jobs,
                      progress=log, renderer=options.renderer, environments=options.environments)
    val_indices = np.arange(0, len(val), options.val_stride)
    augment = Augmenter(camera, options.max_roll_deg, options.max_zoom, noise_seed=options.seed,
                        partial_crops=options.partial_crops, max_shift_px=options.max_shift_px,
                        occluders=options.occluders)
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
    optimiser = torch.optim.AdamW([{"params": decay, "weight_decay": options.weight_decay},
                                   {"params": no_decay, "weight_decay": 0.0}], lr=options.lr)
    checkpoint_path = Path(checkpoint) if checkpoint else cache_dir / "estimator_checkpoint.pt"
    first_step, history, seconds_before, cpu_seconds_before = 0, [], 0.0, 0.0
    # What a resumed run must share with the one that wrote the checkpoint.
    # (Not the steps: a run may be extended, and the schedule then follows the new total.)
    run = {"config": {k: list(v) if isinstance(v, tuple) else v for k, v in model.config.items()},
           "batch": options.batch, "renderer": options.renderer, "looks": options.looks, "seed": options.seed,
           "dataset": dataset_identity(dataset)}
    if options.pose_mix:  # only then, so that checkpoints of runs before these options resume
        run["pose_mix"] = options.pose_mix
    if options.joint_weight:
        run["joint_weight"] = options.joint_weight
    if options.environments:
        run["environments"] = environment_set(str(options.environments)).digest
    if options.max_shift_px:
        run["max_shift_px"] = options.max_shift_px
    if options.max_zoom != 0.08:
        run["max_zoom"] = options.max_zoom
    if options.occluders:
        run["occluders"] = options.occluders
    init_record = None
    if initial is not None:
        earlier = initial.metadata.get("training", {})
        init_record = {"file": Path(options.init_from).name, "sha256": file_digest(options.init_from),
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
    log(f"{len(train)} training renders ({options.looks} looks), {len(val_indices)} validation frames, "
        f"{parameter_count(model)} parameters, {options.steps} steps of {options.batch}, "
        f"{'bfloat16 autocast' if bfloat16 else 'float32'}")

    started, cpu_started = time.monotonic(), time.process_time()
    window, window_start = [], time.monotonic()
    tty = sys.stderr.isatty()
    for step in range(first_step, options.steps):
        model.train()
        for group in optimiser.param_groups:
            group["lr"] = _learning_rate(step, options.steps, options.lr, options.warmup)
        chosen = np.sort(rng.choice(len(train), options.batch, replace=False))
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
        loss = heatmap_loss + options.distance_weight * distance_loss
        losses = [heatmap_loss.item(), distance_loss.item()]
        if options.joint_weight:
            joint_loss = joint_position_loss(heatmaps, distances, target_rays, target_distances, grid_rays)
            loss = loss + options.joint_weight * joint_loss
            losses.append(joint_loss.item())
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        window.append(losses)

        done = step + 1
        if done % 50 == 0 or done == options.steps:
            rate = len(window) * options.batch / (time.monotonic() - window_start)
            line = _progress_line(done, options.steps, np.mean(window, axis=0), rate, started, first_step)
            sys.stderr.write("\r" + line if tty else line + "\n")
            sys.stderr.flush()
            window, window_start = [], time.monotonic()
        if done % options.val_every == 0 or done == options.steps:
            local, uv, confidence = predict(PoseEstimator.from_network(model, camera, prepare=False), val,
                                            val_indices)
            figures = validation_figures(local, uv, val.labels, val_indices, confidence=confidence)
            history.append({"step": done, **{k: round(v, 4) for k, v in figures.items() if isinstance(v, float)}})
            log(("\n" if tty else "") + f"step {done}: val 2D {figures['error_2d_px']:.1f} px, PCK@5% "
                f"{100 * figures['pck_5_percent']:.1f} %, MPJPE {figures['mpjpe_mm']:.1f} mm, "
                f"PA-MPJPE {figures['pa_mpjpe_mm']:.1f} mm")
        if done % options.checkpoint_every == 0 or done == options.steps:
            save_checkpoint(checkpoint_path, model, optimiser, {
                "run": run, "options": options.record(), "step": done, "history": history,
                "seconds": seconds_before + time.monotonic() - started,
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
            "train_renders": len(train), "val_frames": len(val_indices), "looks": options.looks,
            "renderer": options.renderer, "train_images": options.train_images,
            "environments": environment_set(str(options.environments)).record() if options.environments else None,
            "calibration": Path(calibration).name, "calibration_sha256": file_digest(calibration),
            "calibration_text": Path(calibration).read_text(),  # the estimator maps other cameras into it
            "mocap_sources": sorted({c["source"] for c in dataset_manifest["clips"] if c["split"] in ("train", "val")}),
        },
        "training": {"options": options.record(),
                     "steps": options.steps, "batch": options.batch, "lr": options.lr,
                     "weight_decay": options.weight_decay, "warmup": options.warmup,
                     "distance_weight": options.distance_weight, "joint_weight": options.joint_weight,
                     "max_roll_deg": options.max_roll_deg, "max_zoom": options.max_zoom,
                     "max_shift_px": options.max_shift_px, "occluders": options.occluders,
                     "pretrained": pretrained,
                     "seed": options.seed, "threads": options.threads, "partial_crops": options.partial_crops,
                     "pose_mix": options.pose_mix,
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

"""`egomocap eval` and `egomocap tune`: the offline benchmark (the project's Tables 1 and 2).

Per clip of real mocap: the egocentric views of the virtual head-mounted camera, the estimator's
heatmaps and local poses (``shipped``, the default, or any model file: the network run on the
frames rendered at its input crop, one body and scene per clip, :func:`rendered_estimates`;
``oracle``: ground truth with the documented noise of :mod:`egomocap.oracle`, joint visibility
from the renderer's scene), simulated SLAM (the same seeded odometry as ``egomocap dataset``),
then every method on the same inputs:

- ``slam``: the per-frame local estimate moved to the world by the SLAM pose ("+SLAM");
- ``slam_smooth``: the same, Gaussian-filtered over time, sigma tuned on val ("+SLAM+Smooth");
- ``ours``: local + global optimisation with the shipped conv priors;
- ablations: ``no_local_opt``, ``no_global_opt``, ``no_prior`` (joints optimised directly),
  ``gmm_prior`` (joints with the GMM's likelihood), ``single_frame_vae``, ``gru_vae``,
  ``mlp_vae`` (the shipped ablation priors), ``conventional_reproj`` (squared 2D distance to the
  heatmap peaks instead of heatmap values).

Metrics (:func:`egomocap.metrics.pose_metrics`) per clip, then averaged over clips weighted by
their frames. ``egomocap tune`` chooses the weights on the val split only; the report records
the weights it used.
"""

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

import ego_global_optimizer
from ego_global_optimizer.priors import WINDOW
from ego_msgs_py.transforms import apply_transform
from ego_pose_estimator.estimator import DECODING, FLIP_TEST
from ego_pose_estimator.network import DECODINGS
from egomocap.dataset import FPS, SPLITS, egocentric_clip, slam_seed, split_of
from egomocap.estimator_data import DEFAULT_RENDERER, RENDERERS
from egomocap.headcam import HeadCamera
from egomocap.metrics import GLOBAL_WINDOW, error_persistence, globally_aligned, pose_metrics
from egomocap.slam_sim import SlamNoise, simulate_slam

MODELS = Path(ego_global_optimizer.__file__).parent / "models"
METHODS = ("slam", "slam_smooth", "slam_one_euro", "ours", "ours_sliding", "ours_rigid", "no_local_opt", "no_global_opt", "no_prior", "gmm_prior",
           "single_frame_vae", "gru_vae", "mlp_vae", "conventional_reproj")
ABLATION_PRIORS = {"gmm_prior": "gmm", "single_frame_vae": "single_frame", "gru_vae": "gru", "mlp_vae": "mlp"}
METRIC_KEYS = ("global_mpjpe_mm", "pa_mpjpe_mm", "ba_mpjpe_mm", "accel_error_mm_s2", "foot_skate_mm")
PAPER_ROWS = {  # METHOD_FACTS.md: Global / PA / BA on the paper's dataset, for the Markdown table
    "slam": (141.8, 102.3, 74.46), "slam_smooth": (135.5, 96.37, 70.84), "ours": (119.5, 82.06, 62.07),
    "no_local_opt": (134.7, 96.33, 70.77), "no_global_opt": (123.1, 84.99, 64.10),
    "no_prior": (128.1, 92.31, 68.10), "gmm_prior": (125.0, 90.12, 67.50),
    "single_frame_vae": (122.2, 87.04, 65.58), "gru_vae": (126.7, 86.48, 66.46), "mlp_vae": (122.2, 85.07, 65.05),
    "conventional_reproj": (128.2, 89.97, 67.99),
}
LABELS = {
    "slam": "+SLAM", "slam_smooth": "+SLAM+Smooth", "slam_one_euro": "+SLAM+one-euro filter (causal)",
    "ours": "Ours", "ours_sliding": "Ours, sliding window (causal)", "ours_rigid": "Ours, rigid skeleton (published)",
    "no_local_opt": "w/o local optim.",
    "no_global_opt": "w/o global optim.", "no_prior": "w/o motion prior", "gmm_prior": "GMM prior",
    "single_frame_vae": "single-frame VAE", "gru_vae": "GRU (VIBE/MEVA-style) VAE", "mlp_vae": "MLP VAE",
    "conventional_reproj": "conventional reprojection",
}


@dataclass(frozen=True)
class Settings:
    """Everything the tuning chooses: the optimiser's config, the smoothing baseline's sigma and
    the single weights of two ablations whose terms have other units."""

    optimizer: object = None                 # OptimizerConfig
    smooth_sigma_frames: float = 1.5         # these: `egomocap tune` on the val split, as the weights
    conventional_reprojection_weight: float = 0.01
    gmm_prior_weight: float = 0.3
    one_euro_min_cutoff_hz: float = 5.0      # the one-euro filter of "+SLAM+one-euro" (Casiez et al. 2012)
    one_euro_beta: float = 0.0               # cutoff Hz per m/s of joint speed


def default_settings():
    from ego_global_optimizer.optimizer import OptimizerConfig

    return Settings(optimizer=OptimizerConfig())


def settings_from_dict(data):
    from ego_global_optimizer.optimizer import OptimizerConfig, StageWeights

    data = dict(data)
    optimizer = dict(data.pop("optimizer"))
    optimizer["local_weights"] = StageWeights(**optimizer["local_weights"])
    optimizer["global_weights"] = StageWeights(**optimizer["global_weights"])
    return Settings(optimizer=OptimizerConfig(**optimizer), **data)


# --------------------------------------------------------------------------------- inputs

@dataclass
class ClipInputs:
    name: str
    split: str
    gt_global: np.ndarray      # (T, 15, 3) world
    gt_local: np.ndarray       # (T, 15, 3) camera frame
    heatmaps: np.ndarray       # (T, 15, 64, 64)
    local_init: np.ndarray     # (T, 15, 3) estimator output
    slam: np.ndarray           # (T, 4, 4), NaN where not tracked
    true_cam_to_world: np.ndarray
    estimator_ms_per_frame: float


def select_clips(mocap_paths, split="all"):
    """Mocap files under ``mocap_paths`` whose performer belongs to ``split`` (or all)."""
    from egomocap.mocap.load import find_mocap_files

    if split not in SPLITS + ("all",):
        raise ValueError(f"split must be one of {', '.join(SPLITS + ('all',))} (got {split!r})")
    files = find_mocap_files(mocap_paths)
    if not files:
        raise ValueError(f"no mocap files (.bvh, .amc, AMP .npy) under {', '.join(map(str, mocap_paths))}")
    return files


@dataclass
class EgocentricTrajectory:
    name: str
    subject: str               # the performer, which decides the split
    local: np.ndarray          # (T, 15, 3) true local pose, camera frame
    cam_to_world: np.ndarray   # (T, 4, 4) true camera poses
    gt_global: np.ndarray      # (T, 15, 3) world
    slam: object               # SlamTrajectory: the simulated odometry of these frames
    mesh: object = None        # MeshClip for the "mesh" renderer, None for "capsules"


# Frames posed at once (anny's peak memory grows with it); the posed meshes are 164 kB a frame.
POSE_CHUNK = 200


@dataclass
class MeshClip:
    """The anny body and look one clip is drawn with (one per clip and seed, as the capsule
    scene's), posed once for every frame of the clip: the clip's meshes are kept while it is
    rendered (164 kB a frame) rather than posed again, which cost 18 ms a frame on this 2-core
    machine beside the training, next to about 40 ms for a whole render."""

    body: object               # egomocap.render.anny_body.AnnyBody
    look: object               # egomocap.render.looks.MeshLook
    posed_body: object         # egomocap.render.anny_body.PosedBody of all T frames

    def posed(self, start, stop):
        from egomocap.render.anny_body import PosedBody

        p = self.posed_body
        return PosedBody(p.vertices[start:stop], p.joints[start:stop], p.world_from_camera[start:stop])


def egocentric_trajectory(path, seed=0, slam_noise=SlamNoise(), max_frames=None, renderer=DEFAULT_RENDERER,
                          environments=None):
    """One mocap file as the head-mounted camera and its SLAM see it: the first ``max_frames``
    frames (default all), then the seeded SLAM simulation of just those. The offline benchmark
    and `egomocap bag make` both start here, so a live run on a bag sees the eval's inputs.

    ``renderer`` (egomocap.estimator_data.RENDERERS): "mesh" (the default) an anny body posed
    from the mocap (:func:`drawn_as_mesh`, set in one of ``environments``' panoramas or a room);
    "capsules" draws the mocap's own skeleton."""
    _check_renderer(renderer)
    clip, local, cam_to_world = egocentric_clip(path)
    frames = slice(0, max_frames)
    local, cam_to_world = local[frames], cam_to_world[frames]
    slam = simulate_slam(cam_to_world, FPS, slam_noise, seed=slam_seed(clip.name, seed))
    trajectory = EgocentricTrajectory(clip.name, clip.subject, local, cam_to_world, clip.joints[frames], slam)
    return drawn_as_mesh(trajectory, seed, slam_noise, environments) if renderer == "mesh" else trajectory


def _check_renderer(renderer):
    if renderer not in RENDERERS:
        raise ValueError(f"renderer must be one of {', '.join(RENDERERS)} (got {renderer!r})")


def drawn_as_mesh(trajectory, seed=0, slam_noise=SlamNoise(), environments=None):
    """The trajectory as an anny body posed from its mocap draws it (one body and look per clip
    and seed; ``environments``: a folder of panoramas the look may be set in, None for the rooms):
    the truth becomes the drawn body's joints and the camera on its head, and the SLAM is
    simulated from that camera."""
    from egomocap.estimator_data import environment_set
    from ego_msgs_py.transforms import apply_transform, invert_transform
    from egomocap.render.anny_body import AnnyBody, BodyShape, PosedBody
    from egomocap.render.cli import name_seed
    from egomocap.render.looks import MeshLook

    name, mocap = trajectory.name, trajectory.gt_global
    body = AnnyBody(BodyShape.sample(np.random.default_rng([seed, name_seed(name), 0])))
    world_from_head = trajectory.cam_to_world @ invert_transform(HeadCamera().camera_from_head())
    chunks = [body.pose(mocap[start:start + POSE_CHUNK], world_from_head[start:start + POSE_CHUNK])
              for start in range(0, len(mocap), POSE_CHUNK)]
    posed = PosedBody(*(np.concatenate([getattr(c, key) for c in chunks])
                        for key in ("vertices", "joints", "world_from_camera")))
    joints, cam_to_world = posed.joints, posed.world_from_camera
    look = MeshLook.sample(np.random.default_rng([seed, name_seed(name), 1]), body, cam_to_world[:, :3, 3],
                           environment_set(str(environments)) if environments else None)
    mesh = MeshClip(body, look, posed)
    slam = simulate_slam(cam_to_world, FPS, slam_noise, seed=slam_seed(name, seed))
    return EgocentricTrajectory(name, trajectory.subject, apply_transform(invert_transform(cam_to_world), joints),
                                cam_to_world, joints, slam, mesh)


def prepare_clip(path, calibration, split="all", estimator="oracle", seed=0, slam_noise=SlamNoise(),
                 max_frames=None, renderer=DEFAULT_RENDERER, flip_test=FLIP_TEST, decoding=DECODING,
                 environments=None):
    """The inputs every method shares for one mocap file, or None if its performer is not in ``split``
    (``flip_test``, ``decoding``: a network estimator's, :class:`~ego_pose_estimator.estimator.PoseEstimator`).
    The oracle's heatmaps are on the heatmap camera's grid, as a network's are whatever ``calibration``."""
    from ego_msgs_py.crop import heatmap_camera
    from egomocap.oracle import oracle_estimates, sequence_visibility
    from egomocap.render import FisheyeRenderer

    _check_renderer(renderer)
    clip = egocentric_trajectory(path, seed, slam_noise, max_frames, renderer="capsules")  # the mocap's skeleton
    clip_split = split_of(clip.subject)
    if split != "all" and clip_split != split:
        return None
    if renderer == "mesh":  # only now: posing a body for a clip of another split would be wasted
        clip = drawn_as_mesh(clip, seed, slam_noise, environments)
    local, cam_to_world = clip.local, clip.cam_to_world
    if estimator == "oracle":
        camera = heatmap_camera()
        start = time.perf_counter()
        if clip.mesh is None:
            visible, in_circle = sequence_visibility(FisheyeRenderer(camera), local,
                                                     HeadCamera().camera_from_head(), cam_to_world, clip.name, seed)
        else:
            visible, in_circle = mesh_visibility(camera, clip, seed)
        estimate = oracle_estimates(local, visible, in_circle, camera, seed=seed, name=clip.name)
        estimator_ms = 1000.0 * (time.perf_counter() - start) / len(local)
    else:
        estimate, estimator_ms = rendered_estimates(cached_estimator(estimator, calibration, flip_test=flip_test,
                                                                     decoding=decoding), clip, seed)
    return ClipInputs(clip.name, clip_split, clip.gt_global, local, estimate.heatmaps, estimate.local_pose,
                      clip.slam.cam_to_world, cam_to_world, estimator_ms)


_ESTIMATORS = {}


def cached_estimator(model, calibration, threads=None, flip_test=FLIP_TEST, decoding=DECODING):
    """The :class:`~ego_pose_estimator.estimator.PoseEstimator` of ``model`` for ``calibration``,
    loaded once per process."""
    from ego_msgs_py.fisheye import load_camera
    from ego_pose_estimator.estimator import load_estimator

    key = (str(model), str(calibration), flip_test, decoding)
    if key not in _ESTIMATORS:
        _ESTIMATORS[key] = load_estimator(model, load_camera(calibration), threads, flip_test=flip_test,
                                          decoding=decoding)
    return _ESTIMATORS[key]


def rendered_crops(camera, crop, clip, seed=0, batch=16):
    """The frames of ``clip`` (:class:`EgocentricTrajectory`) as the head-mounted camera sees
    them, rendered (one body and scene per clip, as `egomocap render`) directly at the network
    crop ``crop``: yields (first frame index, (B, S, S, 3) uint8 RGB crops) for batches of up to
    ``batch`` frames. `egomocap bag make` writes the same renders, so a live run sees what the
    offline eval sees."""
    if clip.mesh is not None:
        for start, frames in _mesh_frames(camera, crop, clip, seed, batch):
            yield start, np.stack([frame.image for frame in frames])
        return
    from egomocap.render import FisheyeRenderer
    from egomocap.render.cli import frame_rng, sequence_look

    renderer = FisheyeRenderer(camera, crop=crop)
    local, cam_to_world, name = clip.local, clip.cam_to_world, clip.name
    shape, appearance = sequence_look(seed, name, cam_to_world)
    camera_from_head = HeadCamera().camera_from_head()
    for start in range(0, len(local), batch):
        frames = range(start, min(start + batch, len(local)))
        yield start, np.stack([renderer.render(local[i], camera_from_head, cam_to_world[i], frame_rng(seed, name, i),
                                               crop.input_size, appearance=appearance, shape=shape).image
                               for i in frames])


def full_frames(camera, clip, seed=0, batch=16):
    """The frames of ``clip`` as ``camera`` sees them at its full resolution (mesh clips only):
    yields (first frame index, list of (H, W, 3) uint8 RGB frames), for a camera that is not the
    model's, whose frames the estimator maps into the model's camera as a live run does."""
    from ego_msgs_py.crop import CropGeometry

    if clip.mesh is None:
        raise ValueError("full-resolution frames are rendered for mesh clips only (--renderer mesh)")
    # The renderer's heatmap labels want a crop of the image; any that fits serves, they are not used.
    side = min(camera.width, camera.height) // 256 * 256
    crop = CropGeometry(camera.width, camera.height, side, 256, 64)
    for start, frames in _mesh_frames(camera, crop, clip, seed, batch, size="full"):
        yield start, [frame.image for frame in frames]


def _mesh_frames(camera, crop, clip, seed, batch, size=None):
    """(first frame index, [RenderedFrame]) of a mesh clip, ``batch`` frames posed at a time, at
    the crop's input size (or ``size``: "full")."""
    from egomocap.render.cli import frame_rng
    from egomocap.render.mesh_renderer import MeshRenderer

    renderer = MeshRenderer(camera, crop=crop)
    mesh = clip.mesh
    for start in range(0, len(clip.local), batch):
        posed = mesh.posed(start, start + batch)
        yield start, [renderer.render(mesh.body, vertices, joints, world_from_camera, mesh.look,
                                      frame_rng(seed, clip.name, start + k), size or crop.input_size)
                      for k, (vertices, joints, world_from_camera)
                      in enumerate(zip(posed.vertices, posed.joints, posed.world_from_camera))]


def mesh_visibility(camera, clip, seed=0):
    """(visible, in_circle) (T, 15) bools of a mesh clip: its renders' z-buffer labels."""
    from ego_msgs_py.crop import MO2CAP2_CROP

    visible, in_circle = [], []
    for _, frames in _mesh_frames(camera, MO2CAP2_CROP, clip, seed, POSE_CHUNK):
        visible += [frame.visible for frame in frames]
        in_circle += [camera.inside_circle(frame.joints_2d) for frame in frames]
    return np.array(visible, bool), np.array(in_circle, bool)


def rendered_estimates(estimator, clip, seed=0, batch=16):
    """The estimator run on :func:`rendered_crops` of the clip with
    :meth:`PoseEstimator.estimate_crops`, or, for a wearer's camera that is not the model's, on
    the :func:`full_frames` of that camera with :meth:`PoseEstimator.estimate` (the input remap
    included). Returns (EstimatorOutput, network ms per frame: preprocessing from the crop or
    frame, inference and decoding, not the rendering)."""
    from ego_pose_estimator.output import EstimatorOutput

    if estimator.input_remap is None:
        batches, run = rendered_crops(estimator.camera, estimator.crop, clip, seed, batch), estimator.estimate_crops
    else:
        batches, run = full_frames(estimator.camera, clip, seed, batch), estimator.estimate
    parts, seconds = [], 0.0
    for _, images in batches:
        began = time.perf_counter()
        parts.append(run(images))
        seconds += time.perf_counter() - began
    joined = EstimatorOutput(*(np.concatenate([getattr(p, key) for p in parts])
                               for key in ("heatmaps", "local_pose", "confidence")))
    return joined, 1000.0 * seconds / len(clip.local)


# --------------------------------------------------------------------------------- methods

def gaussian_smooth(sequence, sigma):
    """Gaussian filter over time (axis 0) with edge reflection; NaN frames stay NaN."""
    sequence = np.asarray(sequence, dtype=np.float64)
    if sigma <= 0:
        return sequence.copy()
    radius = int(np.ceil(3 * sigma))
    offsets = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (offsets / sigma) ** 2)
    finite = np.isfinite(sequence).all(axis=tuple(range(1, sequence.ndim)))
    values = np.where(finite.reshape(-1, *[1] * (sequence.ndim - 1)), sequence, 0.0)
    indices = np.abs(np.arange(len(sequence))[:, None] + offsets[None])  # reflect at the start ...
    last = len(sequence) - 1
    indices = np.where(indices > last, 2 * last - indices, indices).clip(0, last)  # ... and the end
    weights = kernel[None] * finite[indices]
    out = np.einsum("tk,tk...->t...", weights, values[indices]) / weights.sum(1).reshape(-1, *[1] * (sequence.ndim - 1))
    out[~finite] = np.nan
    return out


def one_euro_filter(sequence, fps, min_cutoff_hz, beta, derivative_cutoff_hz=1.0):
    """The one-euro filter (Casiez, Roussel, Vogel, CHI 2012) over time (axis 0) of joints
    (T, J, 3), causal: each joint's position is low-passed with a cutoff that rises with its
    speed, ``min_cutoff_hz + beta * |filtered velocity|`` (m/s; the velocity itself low-passed at
    ``derivative_cutoff_hz``), so slow motion is smoothed hard and fast motion lags little. The
    speed is the joint's 3D speed (one cutoff per joint rather than per axis, so the filter does
    not depend on the world's axes). A NaN frame stays NaN and leaves the state as it was."""
    sequence = np.asarray(sequence, dtype=np.float64)
    if not (min_cutoff_hz > 0 and beta >= 0 and derivative_cutoff_hz > 0):
        raise ValueError(f"one-euro filter: min_cutoff_hz ({min_cutoff_hz}) and derivative_cutoff_hz "
                         f"({derivative_cutoff_hz}) must be positive, beta ({beta}) not negative")
    period = 1.0 / fps

    def alpha(cutoff_hz):
        return 1.0 / (1.0 + 1.0 / (2.0 * np.pi * cutoff_hz * period))

    out = np.full_like(sequence, np.nan)
    position = velocity = None
    for t, frame in enumerate(sequence):
        if not np.isfinite(frame).all():
            continue
        if position is None:
            position, velocity = frame.copy(), np.zeros_like(frame)
        else:
            velocity = velocity + alpha(derivative_cutoff_hz) * ((frame - position) / period - velocity)
            cutoff = min_cutoff_hz + beta * np.linalg.norm(velocity, axis=-1, keepdims=True)
            position = position + alpha(cutoff) * (frame - position)
        out[t] = position
    return out


def slam_baseline(inputs, scale_mode="metric", scale_noise_m=0.08):
    """Per-frame estimates moved to the world by the SLAM pose (filled where not tracked, as the
    optimiser fills them). With ``scale_mode="body"`` the odometry is scaled by the body's
    estimate over the whole clip (offline, which favours the baseline over the causal estimate
    of the optimiser), or left as it is when there is too little walking to tell."""
    from ego_global_optimizer.optimizer import fill_camera_poses
    from ego_global_optimizer.scale import estimate_scale

    slam = inputs.slam.copy()
    if scale_mode == "body":
        slam[:, :3, 3] *= estimate_scale(inputs.local_init, inputs.slam, noise_m=scale_noise_m) or 1.0
    poses, _ = fill_camera_poses(slam)
    return apply_transform(poses, inputs.local_init)


class Priors:
    """The shipped priors, loaded once per process."""

    def __init__(self):
        from ego_global_optimizer.priors import load_prior

        self._load = load_prior
        self._cache = {}

    def get(self, name):
        if name not in self._cache:
            path = MODELS / f"{name}.pt" if name in ("local_prior", "global_prior") else MODELS / "ablation" / f"{name}.pt"
            self._cache[name] = self._load(path)
        return self._cache[name]


def method_setup(method, settings, priors):
    """(OptimizerConfig, local prior, global prior) of an optimising method."""
    config = settings.optimizer
    local, world = priors.get("local_prior"), priors.get("global_prior")
    if method == "ours":
        return config, local, world
    if method == "no_local_opt":
        return replace(config, local_stage=False), None, world
    if method == "no_global_opt":
        return replace(config, global_stage=False), local, None
    if method == "no_prior":
        return replace(config, variable="joints"), None, None
    if method == "conventional_reproj":
        weights = replace(config.local_weights, reprojection=settings.conventional_reprojection_weight)
        return replace(config, reprojection="joints", local_weights=weights), local, world
    arch = ABLATION_PRIORS[method]
    local, world = priors.get(f"local_{arch}"), priors.get(f"global_{arch}")
    if arch == "gmm":
        return (replace(config, variable="joints",
                        local_weights=replace(config.local_weights, prior=settings.gmm_prior_weight),
                        global_weights=replace(config.global_weights, prior=settings.gmm_prior_weight)),
                local, world)
    return config, local, world


def rigid_poses(world, heatmaps, fps=FPS):
    """The world poses (T, 15, 3) of "ours" as the optimiser node publishes them: one stream of
    :class:`~ego_global_optimizer.rigid.AvatarStream`, fitted to the rigid skeleton after 5 s."""
    from ego_global_optimizer.live import heatmap_confidence
    from ego_global_optimizer.rigid import AvatarStream

    poses = AvatarStream().poses(np.arange(len(world)) / fps, world, world, [heatmap_confidence(m) for m in heatmaps])
    return np.stack([pose.world for pose in poses])


def run_method(method, inputs, camera, settings, priors, done=None):
    """World poses (T, 15, 3) of one method, its per-segment timings (ms) and the odometry scale
    it used per frame (None for the baselines). ``done``: the outputs of methods run on the same
    inputs already, by name ("ours_rigid" takes those of "ours" from it)."""
    from ego_global_optimizer.optimizer import optimize_sequence

    if method == "ours_rigid":
        world, timing, scale = (done or {}).get("ours") or run_method("ours", inputs, camera, settings, priors)
        return rigid_poses(world, inputs.heatmaps), timing, scale
    scale_mode = settings.optimizer.scale_mode
    if method == "slam_one_euro":
        return (one_euro_filter(slam_baseline(inputs, scale_mode, settings.optimizer.scale_noise_m), FPS,
                                settings.one_euro_min_cutoff_hz, settings.one_euro_beta), [], None)
    if method == "ours_sliding":
        from ego_global_optimizer.sliding import optimize_sliding

        result = optimize_sliding(camera, priors.get("local_prior"), priors.get("global_prior"), inputs.heatmaps,
                                  inputs.local_init, inputs.slam, settings.optimizer)
        return result.world, result.timing.total_ms, result.scale
    if method == "slam":
        return slam_baseline(inputs, scale_mode, settings.optimizer.scale_noise_m), [], None
    if method == "slam_smooth":
        return (gaussian_smooth(slam_baseline(inputs, scale_mode, settings.optimizer.scale_noise_m),
                                settings.smooth_sigma_frames), [], None)
    config, local_prior, global_prior = method_setup(method, settings, priors)
    result = optimize_sequence(camera, local_prior, global_prior, inputs.heatmaps, inputs.local_init,
                               inputs.slam, config)
    return result.world, result.timing.total_ms, result.scale


def clip_metrics(prediction, inputs):
    finite = np.isfinite(prediction).all(axis=(1, 2))
    if finite.sum() < 3:
        raise ValueError(f"{inputs.name}: fewer than 3 frames with a world pose")
    return pose_metrics(prediction[finite], inputs.gt_global[finite], FPS), int(finite.sum())


_INPUTS = {}  # per process: the inputs of clips seen already (tuning evaluates them many times)


def estimator_error(inputs):
    """The estimator's local (camera-frame) error on one clip: its MPJPE and how much of its
    squared error persists over each optimiser segment (:func:`~egomocap.metrics.error_persistence`)."""
    squared, persistent = error_persistence(inputs.local_init, inputs.gt_local, WINDOW)
    mpjpe = 1000.0 * float(np.linalg.norm(inputs.local_init - inputs.gt_local, axis=-1).mean())
    return {"mpjpe_mm": mpjpe, "squared_error_m2": squared, "persistent_squared_error_m2": persistent}


def _clip_inputs(path, calibration, split, estimator, seed, max_frames, slam_scale, renderer, flip_test, decoding,
                 environments):
    key = (path, calibration, split, estimator, seed, max_frames, slam_scale, renderer, flip_test, decoding,
           environments)
    if key not in _INPUTS:
        _INPUTS[key] = prepare_clip(path, calibration, split, estimator, seed, SlamNoise(scale=slam_scale),
                                    max_frames=max_frames, renderer=renderer, flip_test=flip_test, decoding=decoding,
                                    environments=environments)
    return _INPUTS[key]


def _evaluate_clips_job(job):
    """Clips x candidate settings, every method: the worker of :class:`ClipEvaluator` (top level,
    for processes). Returns, per candidate, the list of per-clip results."""
    (paths, calibration, split, estimator, seed, methods, candidates, threads, max_frames, slam_scale, renderer,
     flip_test, decoding, environments, keep) = job
    import torch
    from ego_msgs_py.crop import heatmap_camera

    torch.set_num_threads(threads)
    camera = heatmap_camera()  # the optimiser projects into the heatmaps' grid, as the node does
    priors = Priors()
    per_candidate = [[] for _ in candidates]
    for path in paths:
        inputs = _clip_inputs(path, calibration, split, estimator, seed, max_frames, slam_scale, renderer, flip_test,
                              decoding, environments)
        if inputs is None:
            continue
        error = estimator_error(inputs)
        for results, settings in zip(per_candidate, candidates):
            predictions, metrics, timings, scored, scales, done = {}, {}, {}, {}, {}, {}
            for method in methods:
                world, timing, scale = done[method] = run_method(method, inputs, camera, settings, priors, done)
                metrics[method], scored[method] = clip_metrics(world, inputs)
                timings[method] = timing
                if scale is not None:
                    scales[method] = float(scale[-1])
                if keep:
                    predictions[method] = world.astype(np.float32)
            result = {"name": inputs.name, "path": path, "split": inputs.split, "frames": len(inputs.gt_global),
                      "metrics": metrics, "frames_scored": scored, "timings": timings, "final_scale": scales,
                      "estimator_ms_per_frame": inputs.estimator_ms_per_frame,
                      "estimator_error": error,
                      "slam_tracked_fraction": float(np.isfinite(inputs.slam).all(axis=(1, 2)).mean())}
            if keep:
                result["predictions"], result["gt_global"] = predictions, inputs.gt_global.astype(np.float32)
            results.append(result)
    return per_candidate


class ClipEvaluator:
    """Runs methods on the clips of a split with ``jobs`` worker processes (each clip within one
    worker, so results do not depend on ``jobs``)."""

    def __init__(self, files, calibration, split="all", estimator="oracle", seed=0, jobs=1, max_frames=None,
                 slam_scale=1.0, renderer=DEFAULT_RENDERER, flip_test=FLIP_TEST, decoding=DECODING, environments=None):
        _check_renderer(renderer)
        self.environments = str(environments) if environments else None
        self.files, self.calibration, self.split = [str(f) for f in files], str(calibration), split
        self.estimator, self.seed, self.jobs, self.max_frames = estimator, seed, max(1, jobs), max_frames
        self.slam_scale, self.renderer, self.flip_test, self.decoding = slam_scale, renderer, flip_test, decoding
        self.threads = 1  # per worker: results do not depend on jobs (thread count changes float sums)
        self.pool = ProcessPoolExecutor(max_workers=self.jobs) if self.jobs > 1 else None
        self.groups = [self.files[i::self.jobs] for i in range(self.jobs)]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.pool is not None:
            self.pool.shutdown()

    def run(self, methods, candidates, keep_predictions=False):
        """Per candidate settings: the per-clip results, in file order."""
        jobs = [(group, self.calibration, self.split, self.estimator, self.seed, tuple(methods), list(candidates),
                 self.threads, self.max_frames, self.slam_scale, self.renderer, self.flip_test, self.decoding,
                 self.environments, keep_predictions)
                for group in self.groups if group]
        outputs = list(self.pool.map(_evaluate_clips_job, jobs) if self.pool else map(_evaluate_clips_job, jobs))
        order = {path: i for i, path in enumerate(self.files)}
        merged = []
        for c in range(len(candidates)):
            results = sorted((r for output in outputs for r in output[c]), key=lambda r: order[r["path"]])
            if not results:
                raise ValueError(f"none of the {len(self.files)} mocap files belongs to the {self.split} split")
            merged.append(results)
        return merged


def aggregate(results, methods):
    """Frame-weighted mean of each metric over clips."""
    table = {}
    for method in methods:
        weights = np.array([r["frames_scored"][method] for r in results], dtype=np.float64)
        table[method] = {key: float(np.average([r["metrics"][method][key] for r in results], weights=weights))
                         for key in METRIC_KEYS}
    return table


def tuning_objective(table, method="ours"):
    """What tuning minimises: the mean of the three MPJPEs (mm)."""
    row = table[method]
    return (row["global_mpjpe_mm"] + row["pa_mpjpe_mm"] + row["ba_mpjpe_mm"]) / 3.0


# --------------------------------------------------------------------------------- report

def build_report(results, methods, calibration, estimator, settings, seed, slam_scale=1.0, renderer=DEFAULT_RENDERER,
                 flip_test=FLIP_TEST, decoding=DECODING, environments=None):
    from egomocap.estimator_data import environment_set

    table = aggregate(results, methods)
    segment_ms = [ms for r in results for ms in r["timings"].get("ours", [])]
    report = {
        "frames": int(sum(r["frames"] for r in results)),
        "clips": [r["name"] for r in results],
        "calibration": str(calibration),
        "methods": table,
        "estimator": estimator,
        "flip_test": flip_test,
        "decoding": decoding,
        "renderer": renderer,
        "environments": environment_set(str(environments)).record() if environments else None,
        "timing": {
            "optimizer_ms_per_segment": float(np.median(segment_ms)) if segment_ms else None,
            "estimator_ms_per_frame": float(np.average([r["estimator_ms_per_frame"] for r in results],
                                                       weights=[r["frames"] for r in results])),
        },
        # What limits the optimiser's gain: an error that persists over a segment looks like a pose.
        "estimator_local_error": {
            "mpjpe_mm": float(np.average([r["estimator_error"]["mpjpe_mm"] for r in results],
                                         weights=[r["frames"] for r in results])),
            "persistent_share": sum(r["estimator_error"]["persistent_squared_error_m2"] for r in results)
            / sum(r["estimator_error"]["squared_error_m2"] for r in results),
            "segment_frames": WINDOW},
        "settings": asdict(settings),
        "seed": seed,
        "slam_scale": slam_scale,
        "per_clip": {r["name"]: {"split": r["split"], "frames": r["frames"], "metrics": r["metrics"],
                                 "slam_tracked_fraction": r["slam_tracked_fraction"],
                                 **({"final_scale": r["final_scale"]} if r["final_scale"] else {})}
                     for r in results},
    }
    if settings.optimizer.scale_mode == "body" and "ours" in table:
        # The body's estimate of metres per odometry unit at each clip's end, against the truth.
        errors = [100.0 * abs(r["final_scale"]["ours"] * slam_scale - 1.0) for r in results]
        estimated = [e for e, r in zip(errors, results) if r["final_scale"]["ours"] != 1.0 or slam_scale == 1.0]
        report["scale_from_body"] = {
            "true_scale": 1.0 / slam_scale,
            "clips_with_an_estimate": len(estimated), "clips": len(results),
            "median_error_percent": float(np.median(estimated)) if estimated else None,
            "max_error_percent": float(np.max(estimated)) if estimated else None}
    if "slam" in table and "ours" in table:
        report["ours_vs_slam_percent"] = {
            key: 100.0 * (table["ours"][key] / table["slam"][key] - 1.0) for key in METRIC_KEYS}
    return report


def markdown_table(report):
    """The report as Markdown: methods x metrics, with the paper's figures beside ours."""
    lines = [f"Benchmark: {len(report['clips'])} clips, {report['frames']} frames, estimator: "
             f"{report['estimator']}{' with the flip test' if report.get('flip_test') else ''}"
             f"{' decoding mean rays' if report.get('decoding') == 'mean' else ''}, "
             f"calibration: {Path(report['calibration']).name}, "
             f"renderer: {report['renderer']}", "",
             "| method | Global MPJPE (mm) | PA-MPJPE (mm) | BA-MPJPE (mm) | accel. error (m/s²) | foot skate (mm/frame) "
             "| paper Global / PA / BA |",
             "|---|---|---|---|---|---|---|"]
    for method, row in report["methods"].items():
        paper = PAPER_ROWS.get(method)
        lines.append(f"| {LABELS.get(method, method)} | {row['global_mpjpe_mm']:.1f} | {row['pa_mpjpe_mm']:.1f} | "
                     f"{row['ba_mpjpe_mm']:.1f} | {row['accel_error_mm_s2'] / 1000.0:.2f} | {row['foot_skate_mm']:.1f} | "
                     + (" / ".join(f"{v:g}" for v in paper) if paper else "–") + " |")
    if "ours_vs_slam_percent" in report:
        change = report["ours_vs_slam_percent"]
        lines += ["", "Ours against +SLAM: " + ", ".join(
            f"{key.replace('_mm_s2', '').replace('_mm', '')} {value:+.1f} %" for key, value in change.items())
            + " (paper: Global −15.7 %, PA −19.8 %, BA −16.6 %)."]
    if "estimator_local_error" in report:
        error = report["estimator_local_error"]
        lines += ["", f"Estimator, local pose: MPJPE {error['mpjpe_mm']:.1f} mm; "
                      f"{100.0 * error['persistent_share']:.1f} % of its squared error is the mean error of each "
                      f"{error['segment_frames']}-frame segment, which persists across it."]
    timing = report["timing"]
    if timing.get("optimizer_ms_per_segment") is not None:
        lines += ["", f"Optimiser: {timing['optimizer_ms_per_segment']:.1f} ms per segment (median, local + global; "
                      "`egomocap bench` gives the figure on an idle machine)."]
    return "\n".join(lines) + "\n"


def per_frame_errors(prediction, gt):
    """Per-frame mean joint error (mm) after the Global-MPJPE alignment."""
    finite = np.isfinite(prediction).all(axis=(1, 2))
    errors = np.full(len(gt), np.nan)
    aligned = globally_aligned(prediction[finite], gt[finite], GLOBAL_WINDOW)
    errors[finite] = 1000.0 * np.linalg.norm(aligned - gt[finite], axis=-1).mean(-1)
    return errors


def write_outputs(report, results, out, save_predictions=None):
    from egomocap.plots import error_over_time, trajectory_with_skeletons

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    markdown = out.with_suffix(".md")
    markdown.write_text(markdown_table(report))
    # The pictures show the clip whose wearer travels farthest: the global trajectory says most there.
    shown_clip = max(results, key=lambda r: float(np.linalg.norm(np.diff(r["gt_global"][:, 0, :2], axis=0), axis=-1).sum()))
    shown = [m for m in ("slam", "slam_smooth", "ours") if m in shown_clip["predictions"]] \
        or list(shown_clip["predictions"])[:3]  # a run of other methods shows its own
    error_over_time({LABELS[m]: per_frame_errors(shown_clip["predictions"][m], shown_clip["gt_global"]) for m in shown},
                    FPS, out.with_name(out.stem + "_error_over_time.png"),
                    title=f"{shown_clip['name']}: per-frame joint error after the Global-MPJPE alignment")
    gt = shown_clip["gt_global"]
    # Skeletons of one Global-MPJPE window (4 s), the one the wearer travels farthest in: readable.
    step = np.linalg.norm(np.diff(gt[:, 0, :2], axis=0), axis=-1)
    start = max(range(0, max(1, len(gt) - GLOBAL_WINDOW + 1), 25), key=lambda s: step[s:s + GLOBAL_WINDOW].sum())
    window = slice(start, start + GLOBAL_WINDOW)
    aligned = {LABELS[m]: _aligned_or_nan(shown_clip["predictions"][m][window], gt[window]) for m in shown}
    trajectory_with_skeletons(gt[window], aligned, out.with_name(out.stem + "_trajectory.png"), every=10,
                              title=f"{shown_clip['name']}, {start / FPS:.0f}-{(start + len(gt[window])) / FPS:.0f} s: "
                                    "global skeletons every 0.4 s (aligned)")
    if save_predictions:
        folder = Path(save_predictions)
        folder.mkdir(parents=True, exist_ok=True)
        for r in results:
            np.savez_compressed(folder / f"{r['name']}.npz", gt_global=r["gt_global"], **r["predictions"])
    return markdown


def _aligned_or_nan(prediction, gt):
    finite = np.isfinite(prediction).all(axis=(1, 2))
    out = np.full_like(gt, np.nan, dtype=np.float64)
    out[finite] = globally_aligned(prediction[finite], gt[finite], GLOBAL_WINDOW)
    return out


# --------------------------------------------------------------------------------- tuning

TUNED_WEIGHTS = {"local_weights": ("reprojection", "smooth", "bone", "continuity"),
                 "global_weights": ("smooth", "bone", "continuity")}
WEIGHT_FACTORS = (0.25, 0.5, 2.0, 4.0)
ITERATIONS = (1, 2, 3, 4, 6)
OUTPUT_SIGMAS = (0.0, 0.75, 1.0, 1.5)  # frames; the filter reaches the overlap's 2 frames either way
SMOOTH_SIGMAS = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)
# Tuned on val with the shipped estimator (mean of the three MPJPEs): 5 Hz and beta 0, 127.55 mm,
# against 127.60 at 6 Hz, 127.66 at 4 Hz and 129.14 at the filter's usual 1 Hz, 0.5.
ONE_EURO_MIN_CUTOFFS_HZ = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
ONE_EURO_BETAS = (0.0, 0.1, 0.3, 0.5, 1.0, 2.0, 5.0)
SINGLE_WEIGHT_FACTORS = (0.01, 0.1, 0.3, 3.0, 10.0, 100.0)


def _with_weight(settings, stage, name, value):
    weights = replace(getattr(settings.optimizer, stage), **{name: value})
    return replace(settings, optimizer=replace(settings.optimizer, **{stage: weights}))


def tune(evaluator, start=None, sweeps=2, progress=print):
    """Coordinate search of the settings on the evaluator's clips (the val split): the weights of
    "ours", its descent iterations and its output filter's sigma by the mean of the three MPJPEs,
    then the smoothing sigma of "+SLAM+Smooth", the one-euro filter's two parameters, the
    conventional reprojection weight and the GMM weight, each for its own method ("ours_sliding"
    shares the weights of "ours"). Returns (settings, record of every candidate tried)."""
    settings = start or default_settings()
    record = []

    def best_of(method, candidates, labels, current, current_score):
        scores = [tuning_objective(aggregate(r, [method]), method) for r in evaluator.run([method], candidates)]
        for label, score in zip(labels, scores):
            record.append({"method": method, "candidate": label, "objective_mm": round(score, 3)})
        best = int(np.argmin(scores))
        if scores[best] < current_score:
            progress(f"tune {method}: {labels[best]} -> {scores[best]:.2f} mm (was {current_score:.2f})")
            return candidates[best], scores[best]
        return current, current_score

    results = evaluator.run(["ours"], [settings])[0]
    score = tuning_objective(aggregate(results, ["ours"]))
    record.append({"method": "ours", "candidate": "start", "objective_mm": round(score, 3)})
    progress(f"tune ours: start {score:.2f} mm")
    for _ in range(sweeps):
        for stage, names in TUNED_WEIGHTS.items():
            for name in names:
                value = getattr(getattr(settings.optimizer, stage), name)
                values = [value * f for f in WEIGHT_FACTORS]
                settings, score = best_of("ours", [_with_weight(settings, stage, name, v) for v in values],
                                          [f"{stage}.{name}={v:g}" for v in values], settings, score)
        values = [i for i in ITERATIONS if i != settings.optimizer.iterations]
        settings, score = best_of("ours", [replace(settings, optimizer=replace(settings.optimizer, iterations=i))
                                           for i in values], [f"iterations={i}" for i in values], settings, score)
        values = [v for v in OUTPUT_SIGMAS if v != settings.optimizer.output_sigma_frames]
        settings, score = best_of("ours", [replace(settings, optimizer=replace(settings.optimizer, output_sigma_frames=v))
                                           for v in values], [f"output_sigma_frames={v:g}" for v in values],
                                  settings, score)
    single = (("slam_smooth", "smooth_sigma_frames", lambda v: SMOOTH_SIGMAS),
              ("slam_one_euro", "one_euro_min_cutoff_hz", lambda v: ONE_EURO_MIN_CUTOFFS_HZ),
              ("slam_one_euro", "one_euro_beta", lambda v: ONE_EURO_BETAS),
              ("conventional_reproj", "conventional_reprojection_weight",
               lambda v: [v * f for f in SINGLE_WEIGHT_FACTORS]),
              ("gmm_prior", "gmm_prior_weight", lambda v: [v * f for f in SINGLE_WEIGHT_FACTORS]))
    for method, field_name, grid in single:
        current = getattr(settings, field_name)
        current_score = tuning_objective(aggregate(evaluator.run([method], [settings])[0], [method]), method)
        values = [v for v in grid(current) if v != current]
        settings, _ = best_of(method, [replace(settings, **{field_name: v}) for v in values],
                              [f"{field_name}={v:g}" for v in values], settings, current_score)
    return settings, record


# --------------------------------------------------------------------------------- commands

def add_eval_commands(commands):
    from egomocap.paths import add_environments_option, default_calibration

    for name in ("eval", "tune"):
        helps = {"eval": "the offline benchmark: baselines, ours and ablations -> REPORT.json (+ .md, plots)",
                 "tune": "choose the optimiser's weights on the val split -> settings JSON"}
        parser = commands.add_parser(name, help=helps[name])
        parser.add_argument("--mocap", nargs="+", required=True, help="mocap files or folders (BVH, ASF/AMC, AMP npy)")
        parser.add_argument("--out", required=True, help="output JSON file")
        parser.add_argument("--split", choices=SPLITS + ("all",), default="all" if name == "eval" else "val",
                            help="only the clips of this split's performers (egomocap dataset's split)")
        parser.add_argument("--calibration", default=None,
                            help=f"fisheye calibration (default: {default_calibration(must_exist=False)})")
        parser.add_argument("--estimator", default="shipped",
                            help="shipped (default): the shipped network on rendered frames; oracle: ground-truth "
                                 "heatmaps with the documented noise of egomocap.oracle; or a model file: a .pt of "
                                 "`egomocap train-estimator` or the YAML of a TorchScript / ONNX model")
        parser.add_argument("--seed", type=int, default=0)
        parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="worker processes")
        parser.add_argument("--max-frames", type=int, default=None, help="at most N frames per clip (quick runs)")
        parser.add_argument("--renderer", choices=RENDERERS, default=DEFAULT_RENDERER,
                            help="how the frames are drawn: an anny mesh posed from the mocap (whose joints are "
                                 "then the truth; the default), or capsule bodies on the mocap's skeleton")
        parser.add_argument("--flip-test", action=argparse.BooleanOptionalAction, default=FLIP_TEST,
                            help="run a network estimator also on each frame mirrored and average (the estimator "
                                 "node's flip_test; default off)")
        parser.add_argument("--decoding", choices=DECODINGS, default=DECODING,
                            help="each joint's ray: its heatmap's peak (default) or mean (the estimator node's "
                                 "decoding)")
        add_environments_option(parser)
        if name == "eval":
            parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
            parser.add_argument("--save-predictions", metavar="DIR", help="one <clip>.npz per clip: gt_global + each method")
            parser.add_argument("--settings", help="settings JSON from `egomocap tune` (default: the shipped ones)")
            parser.add_argument("--slam-scale", type=float, default=1.0,
                                help="monocular scale of the simulated SLAM (odometry units per metre)")
            parser.add_argument("--scale-mode", choices=("metric", "body"), default="metric",
                                help="take the odometry as metres, or estimate its scale from the body")
            parser.set_defaults(run=_run_eval)
        else:
            parser.add_argument("--sweeps", type=int, default=2)
            parser.add_argument("--start", help="settings JSON of an earlier `egomocap tune` to start from "
                                                "(default: the shipped settings)")
            parser.set_defaults(run=_run_tune)


def _common(args):
    from egomocap.paths import default_calibration, environments_option

    calibration = args.calibration or default_calibration()
    if not Path(calibration).is_file():
        raise ValueError(f"calibration {calibration}: no such file")
    if args.jobs < 1:
        raise ValueError(f"--jobs must be at least 1 (got {args.jobs})")
    if args.estimator == "oracle" and args.flip_test:
        raise ValueError("--flip-test runs a network twice; the oracle estimator has none")
    if args.estimator == "oracle" and args.decoding != DECODING:
        raise ValueError("--decoding decodes a network's heatmaps; the oracle estimator has none")
    if args.estimator != "oracle":
        cached_estimator(args.estimator, calibration)  # a bad model file stops here, before any worker starts
    args.environments = environments_option(args.environments, args.renderer)
    if args.environments and args.renderer != "mesh":
        raise ValueError("--environments are drawn by the mesh renderer; pass --environments none with "
                         "--renderer capsules")
    if args.environments:
        from egomocap.estimator_data import environment_set

        environment_set(str(args.environments))  # a bad folder stops here, before any worker starts
    return calibration, select_clips(args.mocap, args.split), args.split


def load_settings(path):
    """The settings of an `egomocap tune` output file, or the shipped ones for None."""
    if path is None:
        return default_settings()
    try:
        return settings_from_dict(json.loads(Path(path).read_text())["settings"])
    except (OSError, KeyError, TypeError, json.JSONDecodeError) as err:
        raise ValueError(f"settings {path}: not a settings file of `egomocap tune` ({err})") from None


def _run_eval(args):
    calibration, files, split = _common(args)
    settings = load_settings(args.settings)
    if not args.slam_scale > 0:
        raise ValueError(f"--slam-scale must be positive (got {args.slam_scale})")
    settings = replace(settings, optimizer=replace(settings.optimizer, scale_mode=args.scale_mode))
    methods = list(dict.fromkeys(args.methods))
    with ClipEvaluator(files, calibration, split, args.estimator, args.seed, args.jobs, args.max_frames,
                       args.slam_scale, args.renderer, args.flip_test, args.decoding, args.environments) as evaluator:
        results = evaluator.run(methods, [settings], keep_predictions=True)[0]
    report = build_report(results, methods, calibration, args.estimator, settings, args.seed, args.slam_scale,
                          args.renderer, args.flip_test, args.decoding, args.environments)
    markdown = write_outputs(report, results, args.out, args.save_predictions)
    print(markdown.read_text(), end="")


def _run_tune(args):
    calibration, files, split = _common(args)
    start = time.perf_counter()
    with ClipEvaluator(files, calibration, split, args.estimator, args.seed, args.jobs, args.max_frames,
                       renderer=args.renderer, flip_test=args.flip_test, decoding=args.decoding,
                       environments=args.environments) as evaluator:
        settings, record = tune(evaluator, start=load_settings(args.start), sweeps=args.sweeps)
        clips = sorted({r["name"] for r in evaluator.run(["slam"], [settings])[0]})
    out = {"settings": asdict(settings), "tuned_on": {"split": split, "clips": clips},
           "estimator": args.estimator, "flip_test": args.flip_test, "decoding": args.decoding,
           "renderer": args.renderer, "seed": args.seed, "seconds": round(time.perf_counter() - start, 1),
           "environments": str(args.environments) if args.environments else None,
           "candidates": record}
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(json.dumps(out["settings"], indent=2))

"""The benchmark's methods on one clip's inputs: the +SLAM baselines and their filters, our
optimisation (segment, sliding window, rigid skeleton) and its ablations, with the settings
(weights, filter parameters) they run with."""

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

import ego_global_optimizer
from ego_msgs_py.transforms import apply_transform
from egomocap.eval.metrics import pose_metrics
from egomocap.synth.dataset import FPS

MODELS = Path(ego_global_optimizer.__file__).parent / "models"
METHODS = ("slam", "slam_smooth", "slam_one_euro", "ours", "ours_sliding", "ours_rigid", "no_local_opt", "no_global_opt", "no_prior", "gmm_prior",
           "single_frame_vae", "gru_vae", "mlp_vae", "conventional_reproj")
ABLATION_PRIORS = {"gmm_prior": "gmm", "single_frame_vae": "single_frame", "gru_vae": "gru", "mlp_vae": "mlp"}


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

"""Spatio-temporal optimisation of egocentric poses over short segments (paper Sec. 3.2.2, 3.3).

Per segment of ``segment_length`` frames (10):

1. **Local stage** (Eq. 2-7): find the latent z of the local motion prior whose decoded segment x
   (camera frame) minimises

       lambda_R E_R + lambda_J E_J + lambda_T E_T + lambda_B E_B + lambda_C E_C

   E_R: the heatmap reprojection term, minus each joint's heatmap value sampled bilinearly at the
   differentiable fisheye projection of the joint: a confident (sharp, high) heatmap pulls hard
   near its peak, an unsure (low, broad) one gently, and a joint far from its heatmap's mass is
   not pulled at all (the paper's "uncertainty-aware" term). ``reprojection="joints"`` replaces it
   by the conventional squared distance to each heatmap's peak, in heatmap cells.
   E_J = |x - x_init|^2, E_T = |x_t - 2 x_{t+1} + x_{t+2}|^2, E_B = (|bone| - L)^2 with L the running
   mean bone lengths of the estimated skeletons, and E_C = |x - x_prev|^2 on the frames this
   segment shares with the previous one (continuity across segment boundaries; the release only
   averages the overlap). Energies are per frame (summed over joints, averaged over frames), in
   metres squared and heatmap values (peak 1), so the weights do not depend on the segment length.
   z starts at the encoder's posterior mean of x_init (deterministic).
2. **Global stage** (Eq. 8-9): the optimised local poses moved to the world by the camera poses,
   then the latent of the global prior (in its own frame: see ``priors.to_prior_frame``) that
   minimises lambda_J E_J + lambda_T E_T + lambda_B E_B + lambda_C E_C in the world.

The variable of either stage is the prior's latent (``variable="latent"``), or the joints
themselves (``variable="joints"``: the "without motion prior" ablation, or with a GMM prior that
adds its negative log-likelihood, weighted by lambda_P). The release runs LBFGS with a
strong-Wolfe line search for many iterations; here, by default, one steepest-descent step from the
prior's encoding of the estimates, which has removed most of their noise already, its length
LBFGS's first step's, shortened where that overshoots (``line_search="secant"``). More iterations
fit the latent back toward the estimates' lasting errors, and the strong-Wolfe search's branches
make its result jump on float noise (docs/benchmark.md, "Weights").

:class:`SequenceOptimizer` cuts a stream into segments with ``overlap`` shared frames, averages
the overlap, filters the stitched result over time (the release's Gaussian, here within the
overlap so that it adds no latency: ``output_sigma_frames``), fills frames without a camera pose
(interpolated between tracked neighbours, or held from the last one), estimates the SLAM scale
from the body when asked, and gives every frame its result exactly once, in order: the same
code serves the live node (``push`` per frame) and the offline benchmark (``optimize_sequence``),
so both give identical results.

Scale: ``scale_mode="metric"`` takes the odometry's translations as metres; ``"body"`` multiplies
them by the running estimate of :class:`ego_global_optimizer.scale.BodyScaleEstimator` (1 until
it has seen enough walking; ``FrameResult.scale`` says which was used).
"""

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.skeleton import NUM_JOINTS, PARENTS
from ego_msgs_py.transforms import interpolate_transform

from .priors import WINDOW, from_prior_frame, prior_frames, to_prior_frame

POSE_SOURCES = ("tracked", "interpolated", "held", "none")
_PARENTS = torch.tensor(PARENTS)


@dataclass(frozen=True)
class StageWeights:
    """Weights of one stage's energy terms (lambda_R is the local stage's only)."""

    reprojection: float = 0.0
    pose: float = 1.0
    smooth: float = 1.0
    bone: float = 1.0
    continuity: float = 1.0
    prior: float = 0.0  # GMM negative log-likelihood, ``variable="joints"`` with a GMM prior only


# Tuned on the val split by `egomocap tune` (README "Optimisation and benchmark"), E_J's weight
# fixed at 1 as the unit; the benchmark report records them.
DEFAULT_LOCAL_WEIGHTS = StageWeights(reprojection=0.16, pose=1.0, smooth=8.0, bone=8.0, continuity=0.0625)
DEFAULT_GLOBAL_WEIGHTS = StageWeights(pose=1.0, smooth=16.0, bone=4.0, continuity=0.015625)


@dataclass(frozen=True)
class OptimizerConfig:
    segment_length: int = WINDOW
    overlap: int = 2
    local_weights: StageWeights = DEFAULT_LOCAL_WEIGHTS
    global_weights: StageWeights = DEFAULT_GLOBAL_WEIGHTS
    local_stage: bool = True
    global_stage: bool = True
    variable: str = "latent"          # latent | joints
    reprojection: str = "heatmap"     # heatmap | joints
    # Descent iterations per stage and segment, and their step (``_minimise``), chosen on val for
    # the shipped estimator: one secant step does better than torch's LBFGS with its strong-Wolfe
    # line search (the release's) and than more steps, which fit the estimates' lasting errors
    # (docs/benchmark.md, "Weights"); and its result does not branch on float noise.
    iterations: int = 1
    line_search: str = "secant"       # secant | strong_wolfe
    # Per stage and window in the sliding mode (sliding.py): warm-started from the window before,
    # one goes most of the way for a fraction of the time per window.
    sliding_iterations: int = 1
    # The sliding window's newest frame (sliding.py): held for this many frames at the window's
    # end, so that the frame given out is not the edge of the prior's window, where the VAE
    # reconstructs worst; and fused with the newest estimates, low-passed over a time constant of
    # this many frames (the one-euro filter's 5 Hz at 25 fps), at this gain. Chosen on val
    # (docs/optimiser.md, "The sliding window's newest frame").
    sliding_pad_frames: int = 1
    sliding_measurement_gain: float = 0.35
    sliding_measurement_lowpass_frames: float = 0.7958
    scale_mode: str = "metric"        # metric (odometry in metres) | body (estimate the SLAM scale)
    # The body scale estimator's toe noise: about 1.6x the estimator's per-axis toe error (scale.py);
    # 8 cm suits the oracle estimator (README "Scale from the body").
    scale_noise_m: float = 0.08
    # The release's Gaussian filter over the stitched result (sigma 1 frame), here reaching only
    # ``overlap`` frames either way: a frame's look-ahead is then the segment that finalises it,
    # so the filter adds no latency. 0 turns it off.
    output_sigma_frames: float = 1.0

    def __post_init__(self):
        if self.segment_length != WINDOW:
            raise ValueError(f"segment_length must be {WINDOW}, the motion priors' window (got {self.segment_length})")
        if not 0 <= self.overlap < self.segment_length:
            raise ValueError(f"overlap must be in [0, {self.segment_length}) frames (got {self.overlap})")
        for name, allowed in (("variable", ("latent", "joints")), ("reprojection", ("heatmap", "joints")),
                              ("scale_mode", ("metric", "body")), ("line_search", ("secant", "strong_wolfe"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)} (got {getattr(self, name)!r})")
        for name in ("iterations", "sliding_iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1 (got {getattr(self, name)})")
        if not 0 <= self.sliding_pad_frames < self.segment_length - 1:
            raise ValueError(f"sliding_pad_frames must be in [0, {self.segment_length - 1}) (got {self.sliding_pad_frames})")
        if not 0.0 <= self.sliding_measurement_gain <= 1.0 or not self.sliding_measurement_lowpass_frames >= 0:
            raise ValueError(f"sliding_measurement_gain must be in [0, 1] and sliding_measurement_lowpass_frames not "
                             f"negative (got {self.sliding_measurement_gain}, {self.sliding_measurement_lowpass_frames})")
        if not self.output_sigma_frames >= 0:
            raise ValueError(f"output_sigma_frames must be 0 (off) or positive (got {self.output_sigma_frames})")

    @property
    def stride(self):
        return self.segment_length - self.overlap


# --------------------------------------------------------------------------------- energy terms

def smoothness(x):
    """Mean over frames of the summed squared second differences (T, 15, 3) -> scalar."""
    if len(x) < 3:
        return x.new_zeros(())
    return ((x[2:] - 2.0 * x[1:-1] + x[:-2]) ** 2).sum((-1, -2)).mean()


def bone_error(x, lengths):
    """Mean over frames of the summed squared bone-length errors against ``lengths`` (15,)."""
    bones = torch.linalg.vector_norm(x - x[:, _PARENTS], dim=-1)[:, 1:]
    return ((bones - lengths[1:]) ** 2).sum(-1).mean()


def squared_distance(x, target):
    return ((x - target) ** 2).sum((-1, -2)).mean()


def heatmap_cells(camera, points):
    """Differentiable (x, y) heatmap-cell coordinates of camera-frame points (..., 3)."""
    uv, _ = camera.project_torch(points)
    scale = MO2CAP2_CROP.crop_size / MO2CAP2_CROP.heatmap_size
    origin = torch.as_tensor(MO2CAP2_CROP.origin, dtype=uv.dtype)
    return (uv - origin - (scale - 1) / 2) / scale


def sample_heatmaps(heatmaps, cells):
    """Bilinear samples of heatmaps (T, J, S, S) at cell coordinates (T, J, 2); 0 outside."""
    frames, joints, size, _ = heatmaps.shape
    grid = (cells / (size - 1) * 2.0 - 1.0).reshape(frames * joints, 1, 1, 2)
    values = torch.nn.functional.grid_sample(heatmaps.reshape(frames * joints, 1, size, size), grid,
                                             mode="bilinear", padding_mode="zeros", align_corners=True)
    return values.view(frames, joints)


# --------------------------------------------------------------------------------- one segment

@dataclass
class SegmentInputs:
    """One segment's inputs; ``previous_*`` (K, 15, 3) are the previous segment's results on the
    first K frames of this one (K = 0: no continuity term)."""

    heatmaps: torch.Tensor            # (T, 15, S, S)
    local_init: torch.Tensor          # (T, 15, 3) camera frame
    cam_to_world: torch.Tensor        # (T, 4, 4), metric, every frame filled
    bone_lengths: torch.Tensor        # (15,)
    peaks: torch.Tensor = None        # (T, 15, 2) heatmap cells, NaN where none (conventional reprojection)
    previous_local: torch.Tensor = None
    previous_world: torch.Tensor = None
    # Start each stage's search from its previous_* on the frames they cover (the rest at the
    # data term) rather than from the data term everywhere: the sliding window's warm start.
    warm_start: bool = False


def _minimise(variable, decode, energy, iterations, line_search):
    """The decoded segment, detached, after ``iterations`` descent iterations on
    energy(decode(variable)): :func:`_secant_steps`, or torch's LBFGS with its strong-Wolfe line
    search (the release's), whose single iteration :func:`_first_lbfgs_step` takes at less cost."""
    if line_search == "secant":
        return _secant_steps(variable, decode, energy, iterations)
    if iterations == 1:
        return _first_lbfgs_step(variable, decode, energy)
    optimiser = torch.optim.LBFGS([variable], lr=1.0, max_iter=iterations, history_size=10,
                                  line_search_fn="strong_wolfe")

    def closure():
        optimiser.zero_grad()
        value = energy(decode(variable))
        value.backward()
        return value
    optimiser.step(closure)
    with torch.no_grad():
        return decode(variable).detach()  # detached from the variable itself when decode is the identity


def _stationary(gradient):
    """LBFGS's own tests for a stationary start (tolerance_grad, tolerance_change)."""
    return float(gradient.abs().max()) <= 1e-7 or float((gradient * gradient).sum()) < 1e-9


def _first_step_length(gradient):
    """LBFGS's length of its first step along -gradient, min(1, 1/|g|_1)."""
    return min(1.0, 1.0 / float(gradient.abs().sum()))


def _secant_steps(variable, decode, energy, steps):
    """``steps`` steepest-descent steps, each LBFGS's first step length t0 = min(1, 1/|g|_1),
    shortened to the minimum of the quadratic through the slopes at 0 and t0 where t0 overshoots
    it (the slope there has turned positive): t = t0 / max(1, 1 - g(t0).g / g.g). The step is a
    continuous function of the inputs, where the strong-Wolfe search's accept, extrapolate and zoom
    branches are not: on the demo clip, estimates perturbed by 1e-9 m moved one segment of its
    result by 9.9 mm, and by 0.0003 mm with this step (docs/benchmark.md, "Weights")."""
    for _ in range(steps):
        value = energy(decode(variable))
        gradient, = torch.autograd.grad(value, variable)
        if _stationary(gradient):
            break
        step, squared_norm = _first_step_length(gradient), float((gradient * gradient).sum())
        trial = (variable.detach() - step * gradient).requires_grad_(True)
        trial_gradient, = torch.autograd.grad(energy(decode(trial)), trial)
        slope_ratio = float((trial_gradient * gradient).sum()) / squared_norm
        with torch.no_grad():
            variable -= step / max(1.0, 1.0 - slope_ratio) * gradient
    with torch.no_grad():
        return decode(variable).detach()


def _first_lbfgs_step(variable, decode, energy):
    """One LBFGS iteration as torch's LBFGS does it (max_iter=1), at a third less cost: a steepest
    descent step of length min(1, 1/|g|_1) whose line search, given no evaluations to spare
    (max_eval = 1), keeps the step if it lowers the energy and stays otherwise. LBFGS also takes
    the gradient at the step, which nothing uses; here the check is a forward pass that is also
    the output's decode."""
    x = decode(variable)
    value = energy(x)
    value.backward()
    gradient = variable.grad
    if _stationary(gradient):
        return x.detach()
    with torch.no_grad():
        trial = decode(variable - _first_step_length(gradient) * gradient)
        return trial if float(energy(trial)) < float(value) else x.detach()


class SegmentOptimizer:
    """The two stages on one segment. Priors may be None for a stage that is off, or when
    ``variable="joints"`` without a prior; a GMM prior is used through its likelihood."""

    def __init__(self, camera, local_prior, global_prior, config=OptimizerConfig()):
        self.camera, self.config = camera, config
        self.local_prior, self.global_prior = local_prior, global_prior
        for prior, stage, name in ((local_prior, config.local_stage, "local"),
                                   (global_prior, config.global_stage, "global")):
            if prior is None:
                if stage and config.variable == "latent":
                    raise ValueError(f"the {name} stage optimises a latent but no {name} prior was given")
                continue
            if config.variable == "latent" and not prior.is_vae:
                raise ValueError(f"a {prior.config['arch']} {name} prior has no latent: use variable='joints'")
            expected = ("local",) if name == "local" else ("global_gravity", "global_first_camera")
            if prior.kind not in expected:
                raise ValueError(f"the {name} prior is of kind '{prior.kind}' (expected {' or '.join(expected)})")
            prior.eval()
            for parameter in prior.parameters():
                parameter.requires_grad_(False)

    # The decoded segment of a stage: a function of its variable, plus the variable's start.
    def _parametrise(self, prior, start, to_prior, from_prior):
        if self.config.variable == "latent":
            with torch.no_grad():
                latent = prior.encode(to_prior(start)[None])
            return latent.clone().requires_grad_(True), lambda z: from_prior(prior.decode(z)[0])
        return start.clone().requires_grad_(True), lambda x: x

    def _prior_penalty(self, prior, weight, x, to_prior):
        if self.config.variable == "joints" and prior is not None and weight > 0:
            # Per window, in nats over its 450 dimensions: the same order as the other terms.
            return weight * prior.network.negative_log_likelihood(prior.normalise(to_prior(x)[None])).mean() / 450.0
        return x.new_zeros(())

    def optimise_local(self, inputs):
        config, w = self.config, self.config.local_weights
        init = inputs.local_init
        overlap = 0 if inputs.previous_local is None else len(inputs.previous_local)
        start = torch.cat([inputs.previous_local, init[overlap:]]) if inputs.warm_start and overlap else init
        variable, decode = self._parametrise(self.local_prior, start, lambda x: x, lambda x: x)
        valid_peaks = None
        if config.reprojection == "joints":
            valid_peaks = torch.isfinite(inputs.peaks).all(-1)
            peaks = torch.nan_to_num(inputs.peaks)

        def energy(x):
            cells = heatmap_cells(self.camera, x)
            if config.reprojection == "heatmap":
                reprojection = -sample_heatmaps(inputs.heatmaps, cells).sum(-1).mean()
            else:
                reprojection = (((cells - peaks) ** 2).sum(-1) * valid_peaks).sum(-1).mean()
            total = (w.reprojection * reprojection + w.pose * squared_distance(x, init)
                     + w.smooth * smoothness(x) + w.bone * bone_error(x, inputs.bone_lengths)
                     + self._prior_penalty(self.local_prior, w.prior, x, lambda v: v))
            if overlap:
                total = total + w.continuity * squared_distance(x[:overlap], inputs.previous_local)
            return total

        return _minimise(variable, decode, energy, config.iterations, config.line_search)

    def optimise_global(self, local, inputs):
        """World poses (T, 15, 3) of optimised local poses (T, 15, 3)."""
        w = self.config.global_weights
        rotation, translation = inputs.cam_to_world[:, :3, :3], inputs.cam_to_world[:, :3, 3]
        init = torch.einsum("tij,tkj->tki", rotation, local) + translation[:, None, :]
        prior = self.global_prior
        if prior is None:
            to_prior = from_prior = lambda x: x  # noqa: E731  (joints without a prior: world frame)
        else:
            frame_r, frame_t = prior_frames(prior.kind, init[None], inputs.cam_to_world[None])
            to_prior = lambda x: to_prior_frame(x[None], frame_r, frame_t)[0]  # noqa: E731
            from_prior = lambda x: from_prior_frame(x[None], frame_r, frame_t)[0]  # noqa: E731
        overlap = 0 if inputs.previous_world is None else len(inputs.previous_world)
        start = torch.cat([inputs.previous_world, init[overlap:]]) if inputs.warm_start and overlap else init
        variable, decode = self._parametrise(prior, start, to_prior, from_prior)

        def energy(x):
            total = (w.pose * squared_distance(x, init) + w.smooth * smoothness(x)
                     + w.bone * bone_error(x, inputs.bone_lengths) + self._prior_penalty(prior, w.prior, x, to_prior))
            if overlap:
                total = total + w.continuity * squared_distance(x[:overlap], inputs.previous_world)
            return total

        return _minimise(variable, decode, energy, self.config.iterations, self.config.line_search)

    def optimise(self, inputs, global_stage=True):
        """(local (T, 15, 3), world (T, 15, 3), local_ms, global_ms) of one segment; the global
        stage runs when the config and ``global_stage`` both ask for it."""
        start = time.perf_counter()
        local = self.optimise_local(inputs) if self.config.local_stage else inputs.local_init
        middle = time.perf_counter()
        if self.config.global_stage and global_stage:
            world = self.optimise_global(local, inputs)
        else:
            rotation, translation = inputs.cam_to_world[:, :3, :3], inputs.cam_to_world[:, :3, 3]
            world = torch.einsum("tij,tkj->tki", rotation, local) + translation[:, None, :]
        end = time.perf_counter()
        return local, world, 1000.0 * (middle - start), 1000.0 * (end - middle)


# --------------------------------------------------------------------------------- camera poses

def fill_camera_poses(cam_to_world, last_known=None):
    """Camera poses (T, 4, 4) with NaN where SLAM had none -> (filled poses, per-frame source).

    A missing pose between two tracked ones is interpolated (slerp of the rotation, linear in
    position); one after the last tracked pose (or ``last_known``, the latest pose before these
    frames) is held; one before the first is held from the first; with no pose at all, the
    frames stay NaN with source "none".
    """
    poses = np.array(cam_to_world, dtype=np.float64)
    tracked = np.isfinite(poses).all(axis=(1, 2))
    source = np.where(tracked, "tracked", "none").astype(object)
    known = list(np.flatnonzero(tracked))
    if last_known is not None:
        poses = np.concatenate([np.asarray(last_known, dtype=np.float64)[None], poses])
        known = [0] + [k + 1 for k in known]
        offset = 1
    else:
        offset = 0
    if not known:
        return poses[offset:], source
    for t in np.flatnonzero(~tracked):
        i = t + offset
        before = [k for k in known if k < i]
        after = [k for k in known if k > i]
        if before and after:
            a, b = before[-1], after[0]
            poses[i] = interpolate_transform(poses[a], poses[b], (i - a) / (b - a))
            source[t] = "interpolated"
        else:
            poses[i] = poses[before[-1] if before else after[0]]
            source[t] = "held"
    return poses[offset:], source


def metric_camera_poses(odometry, last_known, scale):
    """:func:`fill_camera_poses` of odometry poses (T, 4, 4) and of the latest tracked pose before
    them (or None), both in odometry units, their translations scaled to metres by ``scale``."""
    metric = np.array(odometry, dtype=np.float64)
    metric[:, :3, 3] *= scale
    last = None
    if last_known is not None:
        last = np.array(last_known, dtype=np.float64)
        last[:3, 3] *= scale
    return fill_camera_poses(metric, last)


# --------------------------------------------------------------------------------- sequences

@dataclass
class FrameResult:
    index: int
    stamp: object
    local: np.ndarray          # (15, 3) optimised, camera frame
    world: np.ndarray          # (15, 3) world frame (NaN with pose_source "none")
    pose_source: str           # tracked | interpolated | held | none
    scale: float               # metres per odometry unit used for this frame


@dataclass
class _Frame:
    stamp: object
    heatmaps: np.ndarray
    local: np.ndarray
    cam_to_world: np.ndarray


def checked_frame(heatmaps, local_pose, cam_to_world, stamp):
    """One input frame, checked: ValueError naming what is wrong."""
    heatmaps = np.asarray(heatmaps, dtype=np.float32)
    local_pose = np.asarray(local_pose, dtype=np.float64)
    if heatmaps.ndim != 3 or heatmaps.shape[0] != NUM_JOINTS or heatmaps.shape[1] != heatmaps.shape[2]:
        raise ValueError(f"heatmaps must be ({NUM_JOINTS}, S, S), got {heatmaps.shape}")
    if local_pose.shape != (NUM_JOINTS, 3) or not np.isfinite(local_pose).all():
        raise ValueError(f"local_pose must be finite ({NUM_JOINTS}, 3), got shape {local_pose.shape}")
    pose = np.full((4, 4), np.nan) if cam_to_world is None else np.asarray(cam_to_world, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"cam_to_world must be (4, 4), got {pose.shape}")
    return _Frame(stamp, heatmaps, local_pose, pose)


def segment_inputs(frames, poses, bone_lengths, config, heatmaps=None):
    """SegmentInputs of frames (_Frame) with their filled metric camera poses (T, 4, 4);
    ``heatmaps``: the frames' heatmaps (T, 15, S, S) where the caller holds them stacked already."""
    if heatmaps is None:
        heatmaps = torch.from_numpy(np.stack([f.heatmaps for f in frames]))
    inputs = SegmentInputs(
        heatmaps=heatmaps, local_init=torch.from_numpy(np.stack([f.local for f in frames])).float(),
        cam_to_world=torch.from_numpy(np.nan_to_num(poses)).float(),
        bone_lengths=torch.from_numpy(np.asarray(bone_lengths)).float())
    if config.reprojection == "joints":
        uv, value = MO2CAP2_CROP.heatmap_peaks(heatmaps.numpy())
        cells = MO2CAP2_CROP.fisheye_to_grid(uv, MO2CAP2_CROP.heatmap_size)
        cells[value <= 0] = np.nan
        inputs.peaks = torch.from_numpy(cells).float()
    return inputs


@dataclass
class SegmentTiming:
    local_ms: list = field(default_factory=list)
    global_ms: list = field(default_factory=list)

    @property
    def total_ms(self):
        return [a + b for a, b in zip(self.local_ms, self.global_ms)]


class SequenceOptimizer:
    """Frames in, per-frame results out, segment by segment (module docstring)."""

    def __init__(self, camera, local_prior, global_prior, config=OptimizerConfig()):
        self.config = config
        self.segment = SegmentOptimizer(camera, local_prior, global_prior, config)
        self.timing = SegmentTiming()
        self._start_stream()

    def _start_stream(self):
        self._frames = []           # frames from index self._base on: the unfinished ones and one segment before
        self._base = 0
        self._next_start = 0        # first frame of the next segment
        self._covered_until = 0     # frames before this have been in a segment
        self._emitted = 0           # frames before this have been given out
        self._sums = {}             # index -> [local sum, world sum, count, pose source, scale]
        self._previous = {}         # index -> (local, world) from the last segment
        self._stitched = {}         # index -> (local, world) overlap-averaged, unfiltered: the filter's input
        self._bone_sum = np.zeros(NUM_JOINTS)
        self._bone_count = 0
        self._last_pose = None      # latest tracked pose before the next segment, odometry units
        self._scale_fed = 0         # frames given to the scale estimator so far
        self.scale_estimator = None
        if self.config.scale_mode == "body":
            from .scale import BodyScaleEstimator

            self.scale_estimator = BodyScaleEstimator(noise_m=self.config.scale_noise_m)

    @property
    def frames_received(self):
        return self._base + len(self._frames)

    def push(self, heatmaps, local_pose, cam_to_world=None, stamp=None):
        """Add one frame: heatmaps (15, S, S), local pose (15, 3) camera frame, camera-to-world
        (4, 4) or None/NaN when odometry has no pose. Returns the frames finalised by it."""
        frame = checked_frame(heatmaps, local_pose, cam_to_world, stamp)
        self._frames.append(frame)
        self._bone_sum += np.linalg.norm(frame.local - frame.local[list(PARENTS)], axis=-1)
        self._bone_count += 1
        if self.frames_received - self._next_start >= self.config.segment_length:
            self._run_segment(self._next_start)
            return self._finalise(self._next_start)
        return []

    def flush(self):
        """End of stream: a last segment over the final frames (overlapping the previous one
        more than usual, or padded when the stream is shorter than a segment); returns every
        frame not yet given out. The optimiser can then take a new stream."""
        end = self.frames_received
        if end > self._covered_until:
            self._run_segment(max(0, end - self.config.segment_length))
        results = self._finalise(end)
        self._start_stream()
        return results

    def _segment_poses(self, frames, start):
        raw = np.stack([f.cam_to_world for f in frames])
        new = [i for i in range(len(frames)) if start + i >= self._scale_fed]
        if self.scale_estimator is not None and new:
            self.scale_estimator.add(np.stack([frames[i].local for i in new]), raw[new])
            self._scale_fed = start + new[-1] + 1
        estimate = self.scale_estimator.scale if self.scale_estimator is not None else None  # a solve: once
        scale = 1.0 if estimate is None else float(estimate)
        filled, source = metric_camera_poses(raw, self._last_pose, scale)
        return filled, source, scale

    def _run_segment(self, start):
        length = self.config.segment_length
        frames = self._frames[start - self._base:start - self._base + length]
        count = len(frames)
        frames = frames + [frames[-1]] * (length - count)  # a stream shorter than a segment: repeat its last frame
        poses, source, scale = self._segment_poses(frames, start)
        inputs = segment_inputs(frames, poses, self._bone_sum / self._bone_count, self.config)
        shared = [start + i for i in range(count) if start + i in self._previous]  # frames 0..K-1
        if shared:
            inputs.previous_local = torch.from_numpy(np.stack([self._previous[i][0] for i in shared])).float()
            previous_world = np.stack([self._previous[i][1] for i in shared])
            if np.isfinite(previous_world).all():
                inputs.previous_world = torch.from_numpy(previous_world).float()
        has_pose = source != "none"
        # Frames with no pose at all (no odometry yet) leave only the local stage meaningful.
        local, world, local_ms, global_ms = self.segment.optimise(inputs, global_stage=bool(has_pose.all()))
        self.timing.local_ms.append(local_ms)
        self.timing.global_ms.append(global_ms)
        local, world = local.double().numpy(), world.double().numpy()
        world[~has_pose] = np.nan

        self._previous = {}
        for i in range(count):
            index = start + i
            self._previous[index] = (local[i], world[i])
            if index < self._emitted:
                continue  # given out already (the flush segment reaches back)
            entry = self._sums.setdefault(index, [np.zeros((NUM_JOINTS, 3)), np.zeros((NUM_JOINTS, 3)), 0, "", 1.0])
            entry[0] += local[i]
            entry[1] += world[i]
            entry[2] += 1
            entry[3], entry[4] = source[i], scale
        self._covered_until = max(self._covered_until, start + count)
        self._next_start = start + self.config.stride
        tracked = [i for i in range(count) if source[i] == "tracked" and start + i < self._next_start]
        if tracked:
            self._last_pose = frames[tracked[-1]].cam_to_world.copy()

    def _finalise(self, until):
        """Results of the frames before ``until`` (no later segment covers them), in order; the
        buffer keeps one segment of history for the flush segment."""
        results = []
        for index in range(self._emitted, until):
            local_sum, world_sum, count, source, scale = self._sums.pop(index)
            self._stitched[index] = (local_sum / count, world_sum / count)
            results.append(FrameResult(index, self._frames[index - self._base].stamp, None, None, source, scale))
        for result in results:
            result.local, result.world = self._filtered(result.index)
        reach = self.config.overlap
        self._stitched = {i: value for i, value in self._stitched.items() if i >= until - reach}
        self._emitted = max(self._emitted, until)
        drop = self._emitted - self.config.segment_length - self._base
        if drop > 0:
            self._frames = self._frames[drop:]
            self._base += drop
        return results

    def _filtered(self, index):
        """Frame ``index``'s (local, world) after the output filter: a Gaussian over the stitched
        frames within ``overlap`` either side, the later ones as the last segment left them
        (frames with no world pose left out of the world's mean)."""
        sigma = self.config.output_sigma_frames
        if not sigma:
            return self._stitched[index]
        locals_, worlds, weights = [], [], []
        for offset in range(-self.config.overlap, self.config.overlap + 1):
            neighbour = index + offset
            if neighbour in self._stitched:
                local, world = self._stitched[neighbour]
            elif neighbour in self._sums:
                local_sum, world_sum, count = self._sums[neighbour][:3]
                local, world = local_sum / count, world_sum / count
            else:
                continue  # before the stream's start or after its end
            locals_.append(local)
            worlds.append(world)
            weights.append(np.exp(-0.5 * (offset / sigma) ** 2))
        weights = np.array(weights)
        local = np.tensordot(weights, np.stack(locals_), axes=1) / weights.sum()
        world = self._stitched[index][1]
        if np.isfinite(world).all():
            worlds = np.stack(worlds)
            posed = np.isfinite(worlds).all(axis=(1, 2))
            world = np.tensordot(weights[posed], worlds[posed], axes=1) / weights[posed].sum()
        return local, world


@dataclass
class SequenceResult:
    local: np.ndarray          # (T, 15, 3) optimised, camera frame
    world: np.ndarray          # (T, 15, 3) world frame, NaN where pose_source is "none"
    pose_source: np.ndarray    # (T,) tracked | interpolated | held | none
    scale: np.ndarray          # (T,) metres per odometry unit used
    timing: SegmentTiming


def optimize_sequence(camera, local_prior, global_prior, heatmaps, local_init, cam_to_world,
                      config=OptimizerConfig(), stamps=None):
    """Offline use of :class:`SequenceOptimizer`: whole arrays in, a :class:`SequenceResult`
    out, identical to pushing the frames live. ``cam_to_world`` (T, 4, 4) may hold NaN poses, or
    be None (no odometry)."""
    optimiser = SequenceOptimizer(camera, local_prior, global_prior, config)
    results = []
    for t in range(len(local_init)):
        pose = None if cam_to_world is None else cam_to_world[t]
        results += optimiser.push(heatmaps[t], local_init[t], pose, None if stamps is None else stamps[t])
    results += optimiser.flush()
    if [r.index for r in results] != list(range(len(local_init))):
        raise RuntimeError("sequence optimiser lost or repeated frames")  # an invariant, not user input
    return SequenceResult(np.stack([r.local for r in results]), np.stack([r.world for r in results]),
                          np.array([r.pose_source for r in results]), np.array([r.scale for r in results]),
                          optimiser.timing)

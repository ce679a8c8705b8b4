"""What every method of the benchmark gets for one clip: the egocentric views of the virtual head
camera, the estimator's heatmaps and local poses (the network on frames rendered at its input
crop, or the oracle), joint visibility and simulated SLAM."""

import time
from dataclasses import dataclass

import numpy as np

from ego_global_optimizer.priors import WINDOW
from ego_pose_estimator.estimator import DECODING, FLIP_TEST
from egomocap.eval.metrics import error_persistence
from egomocap.eval.oracle import oracle_estimates, sequence_visibility
from egomocap.mocap.load import find_mocap_files
from egomocap.render import FisheyeRenderer
from egomocap.render.anny_body import AnnyBody, BodyShape, PosedBody
from egomocap.render.environment import environment_set
from egomocap.render.sequences import DEFAULT_RENDERER, RENDERERS, frame_rng, name_seed, sequence_look
from egomocap.synth.dataset import FPS, SPLITS, egocentric_clip, slam_seed, split_of
from egomocap.synth.headcam import HeadCamera
from egomocap.synth.slam_sim import SlamNoise, simulate_slam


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
    scene's), posed once for every frame of the clip: the clip's meshes (164 kB a frame) are kept
    while it is rendered rather than posed again, which would cost about half a render."""

    body: object               # egomocap.render.anny_body.AnnyBody
    look: object               # egomocap.render.looks.MeshLook
    posed_body: object         # egomocap.render.anny_body.PosedBody of all T frames

    def posed(self, start, stop):
        p = self.posed_body
        return PosedBody(p.vertices[start:stop], p.joints[start:stop], p.world_from_camera[start:stop])


def egocentric_trajectory(path, seed=0, slam_noise=SlamNoise(), max_frames=None, renderer=DEFAULT_RENDERER,
                          environments=None):
    """One mocap file as the head-mounted camera and its SLAM see it: the first ``max_frames``
    frames (default all), then the seeded SLAM simulation of just those. The offline benchmark
    and `egomocap bag make` both start here, so a live run on a bag sees the eval's inputs.

    ``renderer`` (egomocap.render.sequences.RENDERERS): "mesh" (the default) an anny body posed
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
    from ego_msgs_py.transforms import apply_transform, invert_transform

    # numba, of the render extra: loaded only when meshes are drawn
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
            visible, in_circle = mesh_visibility(camera, clip)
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
    # numba, of the render extra: loaded only when meshes are drawn
    from egomocap.render.mesh_renderer import MeshRenderer

    renderer = MeshRenderer(camera, crop=crop)
    mesh = clip.mesh
    for start in range(0, len(clip.local), batch):
        posed = mesh.posed(start, start + batch)
        yield start, [renderer.render(mesh.body, vertices, joints, world_from_camera, mesh.look,
                                      frame_rng(seed, clip.name, start + k), size or crop.input_size)
                      for k, (vertices, joints, world_from_camera)
                      in enumerate(zip(posed.vertices, posed.joints, posed.world_from_camera))]


def mesh_visibility(camera, clip):
    """(visible, in_circle) (T, 15) bools of a mesh clip: the labels its renders carry, read from
    the z-buffer without drawing the images (:meth:`MeshRenderer.visibility`)."""
    # numba, of the render extra: loaded only when meshes are drawn
    from egomocap.render.mesh_renderer import MeshRenderer

    renderer, mesh = MeshRenderer(camera), clip.mesh
    visible, in_circle = [], []
    for start in range(0, len(clip.local), POSE_CHUNK):
        posed = mesh.posed(start, start + POSE_CHUNK)
        for vertices, joints, world_from_camera in zip(posed.vertices, posed.joints, posed.world_from_camera):
            joints_2d, shows, _ = renderer.visibility(mesh.body, vertices, joints, world_from_camera, mesh.look)
            visible.append(shows)
            in_circle.append(camera.inside_circle(joints_2d))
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


_INPUTS = {}  # per process: the inputs of clips seen already (tuning evaluates them many times)


def estimator_error(inputs):
    """The estimator's local (camera-frame) error on one clip: its MPJPE and how much of its
    squared error persists over each optimiser segment (:func:`~egomocap.eval.metrics.error_persistence`)."""
    squared, persistent = error_persistence(inputs.local_init, inputs.gt_local, WINDOW)
    mpjpe = 1000.0 * float(np.linalg.norm(inputs.local_init - inputs.gt_local, axis=-1).mean())
    return {"mpjpe_mm": mpjpe, "squared_error_m2": squared, "persistent_squared_error_m2": persistent}


@dataclass(frozen=True)
class ClipJob:
    """How every clip of an eval is prepared: the same for all its clips and candidate settings,
    and hashable, so that a worker prepares each clip once however often tuning scores it."""

    calibration: str
    split: str = "all"
    estimator: str = "oracle"
    seed: int = 0
    max_frames: int | None = None
    slam_scale: float = 1.0
    renderer: str = DEFAULT_RENDERER
    flip_test: bool = FLIP_TEST
    decoding: str = DECODING
    environments: str | None = None

    def inputs(self, path):
        """:func:`prepare_clip` of ``path``, once per process."""
        key = (path, self)
        if key not in _INPUTS:
            _INPUTS[key] = prepare_clip(path, self.calibration, self.split, self.estimator, self.seed,
                                        SlamNoise(scale=self.slam_scale), max_frames=self.max_frames,
                                        renderer=self.renderer, flip_test=self.flip_test, decoding=self.decoding,
                                        environments=self.environments)
        return _INPUTS[key]

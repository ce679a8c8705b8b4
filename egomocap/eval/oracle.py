"""The oracle estimator: ground truth turned into the outputs a fisheye pose network would give.

It stands in for the pose-estimator network in the benchmark (``egomocap eval --estimator
oracle``) until that network lands, so that the optimisation is measured on inputs with realistic
errors rather than on the truth. Per frame it returns what the network returns
(:class:`ego_pose_estimator.output.EstimatorOutput`): 15 heatmaps on the 64x64 grid of the
Mo2Cap2 crop and the Mo2Cap2-style initial 3D pose, each joint's heatmap peak unprojected along
its viewing ray to a predicted Euclidean distance (the Mo2Cap2 convention). The errors, documented in
:class:`OracleNoise`, are drawn in heatmap cells (1 cell = 16 fisheye pixels, about 3 degrees near
the image centre) and in per cent of the distance, and depend on whether the renderer sees the
joint (:func:`sequence_visibility`): the same labels the network would be trained on.

The 2D pose of ``local_pose`` is exactly what the heatmaps decode to (``heatmap_peaks``), as for
the network: the heatmap is drawn at the noisy peak and the pose is unprojected from its decoded
peak.
"""

import warnings
import zlib
from dataclasses import dataclass

import numpy as np

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.skeleton import NUM_JOINTS
from ego_pose_estimator.output import EstimatorOutput
from egomocap.render.sequences import frame_rng, sequence_look
from egomocap.synth.dataset import FPS

HEATMAP_CHUNK = 2048  # heatmaps drawn per call: bounds the float64 temporaries to ~70 MB


@dataclass(frozen=True)
class OracleNoise:
    """The oracle's errors. 2D errors are per image axis, in heatmap cells (1 cell = 16 fisheye px,
    about 3 degrees); distance errors are fractions of the true camera-joint distance. "Hidden"
    joints are those in the image circle that the renderer does not see (another part, or their
    own limb seen lengthwise, in front of them).

    2D peak, per joint and frame:

    - ``bias_cells``: stationary sigma of a slowly varying bias, an AR(1) process with time
      constant ``time_constant_s`` (0.5 s, about one step of a walk): a network's error on a joint
      persists while pose and view change little, and that part is what a temporal prior cannot
      average away.
    - ``jitter_cells``: independent per frame, the flicker of a per-frame network. With the bias,
      0.5 cells (8 px, 1.5 degrees) rms per axis on visible joints.
    - ``hidden_factor`` multiplies both for hidden joints, whose position is a guess from the
      body's context: 0.87 cells rms per axis.
    - ``outlier_probability`` per joint and frame (a few per cent, the gross-error rate of a good
      network), the peak jumps by ``outlier_cells`` (uniform in that range: 10-20 degrees, the
      distance to a neighbouring limb) in a uniformly random direction, on top of the rest: the
      left/right swaps and jumps onto the wrong limb of real networks.

    Distance (multiplicative, the predicted distance is the true one times 1 + error):

    - ``distance_bias`` (AR(1), same time constant) plus independent ``distance_jitter`` per joint,
      2 % each (3 cm at 1 m: depth from one view is the network's weakest output, but it is
      learnt from a rig whose geometry never changes); ``hidden_distance_factor`` multiplies both
      for hidden joints.
    - ``scale_bias``: one AR(1) error shared by all joints of a frame, 7 %: the size and distance
      of the wearer, which a single view leaves ambiguous. A similarity alignment removes it,
      which is why a network's MPJPE exceeds its PA-MPJPE; independent per-joint errors alone
      would leave the two nearly equal.

    Heatmaps are Gaussians at the noisy peak: width ``visible_sigma_cells`` (the renderer's
    ground-truth width, what a network trained on it outputs when sure) and peak
    ``visible_amplitude`` for visible joints, twice as wide and half as high
    (``hidden_sigma_cells``, ``hidden_amplitude``) for hidden ones, peak ``outlier_amplitude`` for
    outliers (width as for the joint's visibility): a network's heatmap is broader and weaker where
    it is unsure, which is what the paper's uncertainty-aware reprojection term relies on. A joint outside the image circle gets an
    all-zero heatmap (confidence 0) and the true position plus isotropic Gaussian noise of
    ``outside_sigma_m`` per axis (a network still outputs a 3D joint there; 5 cm per axis, 8 cm
    on average, is about the error of a hidden joint).

    Values: the 2D and distance errors are smaller, and the hidden factors milder, than a first
    guess of 0.5 + 0.6 cells, x2.5 hidden, 3 % + 4 % distance, x2 hidden, because the renderer
    marks most joints hidden (on the CMU test clips of subject 02 only 5-30 % are visible: the
    head hides the neck, the torso most of the rest while the arms hang at the sides and the legs
    stand under it), so hidden joints set the error; with the first guess the MPJPE was 128 mm and the PA-MPJPE 122 mm. With these values
    the initial local pose of those clips (mo2cap2 calibration, seed 0) has an MPJPE of 80 mm and
    a PA-MPJPE of 57 mm, frame-weighted over the ten clips (71-85 and 53-69 mm per clip): the
    accuracy asked of this stand-in. For scale, Mo2Cap2 itself has a PA-MPJPE of 80-102 mm on
    real footage (the paper's Table 1, its two test sets).
    """

    bias_cells: float = 0.35
    jitter_cells: float = 0.35
    time_constant_s: float = 0.5
    hidden_factor: float = 1.75
    outlier_probability: float = 0.02
    outlier_cells: tuple = (3.0, 6.0)
    distance_bias: float = 0.02
    distance_jitter: float = 0.02
    hidden_distance_factor: float = 1.5
    scale_bias: float = 0.07
    visible_sigma_cells: float = 1.5
    visible_amplitude: float = 1.0
    hidden_sigma_cells: float = 3.0
    hidden_amplitude: float = 0.5
    outlier_amplitude: float = 0.6
    outside_sigma_m: float = 0.05


def _ar1(rng, shape, sigma, rho):
    """A stationary AR(1) process along axis 0 with standard deviation ``sigma``, correlation ``rho``
    between consecutive steps."""
    innovations = rng.standard_normal(shape) * sigma
    out = np.empty(shape)
    out[0] = innovations[0]
    step = np.sqrt(1.0 - rho * rho)
    for t in range(1, shape[0]):
        out[t] = rho * out[t - 1] + step * innovations[t]
    return out


def _check_inputs(local, visible, in_circle):
    local = np.asarray(local, dtype=np.float64)
    if local.ndim != 3 or local.shape[1:] != (NUM_JOINTS, 3) or len(local) == 0:
        raise ValueError(f"local must have shape (T, {NUM_JOINTS}, 3) with T >= 1, got {local.shape}")
    if not np.isfinite(local).all():
        raise ValueError("local must be finite")
    masks = []
    for name, mask in (("visible", visible), ("in_circle", in_circle)):
        mask = np.asarray(mask)
        if mask.shape != local.shape[:2] or mask.dtype != bool:
            raise ValueError(f"{name} must be a bool array of shape {local.shape[:2]}, got {mask.dtype} {mask.shape}")
        masks.append(mask)
    if (masks[0] & ~masks[1]).any():
        raise ValueError("visible marks joints that in_circle does not: a visible joint lies in the image circle")
    return local, masks[0], masks[1]


def oracle_estimates(local, visible, in_circle, camera, seed=0, noise=OracleNoise(), name="", fps=FPS):
    """Noisy estimator outputs for a clip's true local poses ``local`` (T, 15, 3) (camera frame,
    metres) with the renderer's ``visible`` and ``in_circle`` (T, 15) labels, for ``camera`` (an
    ``ego_msgs_py.fisheye.FisheyeCamera`` of the crop's image size) at ``fps`` frames per second.
    Deterministic for (``seed``, ``name``). Returns an :class:`EstimatorOutput`."""
    local, visible, in_circle = _check_inputs(local, visible, in_circle)
    crop, size = MO2CAP2_CROP, MO2CAP2_CROP.heatmap_size
    if (camera.width, camera.height) != (crop.image_width, crop.image_height):
        raise ValueError(f"camera is {camera.width}x{camera.height} px; the heatmaps need a "
                         f"{crop.image_width}x{crop.image_height} image")
    frames = len(local)
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    rho = np.exp(-1.0 / (fps * noise.time_constant_s))
    # Every draw has a fixed shape, so a joint's noise does not depend on the others' visibility.
    peak_error = _ar1(rng, (frames, NUM_JOINTS, 2), noise.bias_cells, rho) \
        + rng.standard_normal((frames, NUM_JOINTS, 2)) * noise.jitter_cells
    outlier = rng.random((frames, NUM_JOINTS)) < noise.outlier_probability
    jump = rng.uniform(*noise.outlier_cells, (frames, NUM_JOINTS))
    direction = rng.uniform(0.0, 2.0 * np.pi, (frames, NUM_JOINTS))
    distance_error = _ar1(rng, (frames, NUM_JOINTS), noise.distance_bias, rho) \
        + rng.standard_normal((frames, NUM_JOINTS)) * noise.distance_jitter
    outside_error = rng.standard_normal((frames, NUM_JOINTS, 3)) * noise.outside_sigma_m
    scale_error = _ar1(rng, (frames, 1), noise.scale_bias, rho)

    hidden = in_circle & ~visible
    cells = crop.fisheye_to_grid(camera.project(local), size)
    cells += peak_error * np.where(hidden, noise.hidden_factor, 1.0)[..., None]
    cells += (outlier * jump)[..., None] * np.stack([np.cos(direction), np.sin(direction)], axis=-1)
    # A network's heatmap peaks where there is image: inside the image circle (1 px in, so that the
    # decoded peak unprojects where the calibration holds) and inside its grid.
    centre = np.array([camera.cx, camera.cy])
    offset = crop.grid_to_fisheye(cells, size) - centre
    radius = np.maximum(np.linalg.norm(offset, axis=-1, keepdims=True), 1e-9)
    offset *= np.minimum(1.0, (camera.image_circle_radius - 1.0) / radius)
    cells = np.clip(crop.fisheye_to_grid(centre + offset, size), 0.0, size - 1.0)
    peaks = crop.grid_to_fisheye(cells, size).reshape(-1, 2)
    amplitude = np.where(outlier, noise.outlier_amplitude,
                         np.where(visible, noise.visible_amplitude, noise.hidden_amplitude)).ravel().astype(np.float32)
    heatmaps = np.zeros((frames * NUM_JOINTS, size, size), np.float32)
    for sigma, group in ((noise.visible_sigma_cells, visible), (noise.hidden_sigma_cells, hidden)):
        rows = np.flatnonzero(group)
        for chunk in np.split(rows, range(HEATMAP_CHUNK, len(rows), HEATMAP_CHUNK)):
            heatmaps[chunk] = crop.gaussian_heatmaps(peaks[chunk], sigma) * amplitude[chunk, None, None]
    heatmaps = heatmaps.reshape(frames, NUM_JOINTS, size, size)

    uv, confidence = crop.heatmap_peaks(heatmaps)
    distance = np.linalg.norm(local, axis=-1) \
        * (1.0 + scale_error + distance_error * np.where(hidden, noise.hidden_distance_factor, 1.0))
    pose = np.where(in_circle[..., None], camera.unproject(np.nan_to_num(uv), distance), local + outside_error)
    return EstimatorOutput(heatmaps, pose, confidence)


def sequence_visibility(renderer, sequence_local, camera_from_head, cam_to_world, name, seed=0):
    """(visible, in_circle) (T, 15) bools of a sequence as ``egomocap render`` would label it: the
    look of :func:`egomocap.render.sequences.sequence_look` and each frame's generator, for
    ``renderer`` (a FisheyeRenderer)."""
    shape, appearance = sequence_look(seed, name, cam_to_world)
    labels = []
    with warnings.catch_warnings():
        # "the camera lies inside the wearer's hand; not drawn" concerns images; no image is drawn here.
        warnings.filterwarnings("ignore", message="the camera lies inside", category=UserWarning)
        for index, (joints, world) in enumerate(zip(sequence_local, cam_to_world)):
            try:
                labels.append(renderer.joint_visibility(joints, camera_from_head, world,
                                                        frame_rng(seed, name, index), appearance=appearance,
                                                        shape=shape))
            except ValueError as err:
                raise ValueError(f"{name}: frame {index}: {err}") from None
    visible, in_circle = (np.array(column, dtype=bool).reshape(-1, NUM_JOINTS) for column in zip(*labels))
    return visible, in_circle

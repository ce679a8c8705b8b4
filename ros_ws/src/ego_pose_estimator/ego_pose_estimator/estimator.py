"""The estimator API (ROS-free): a batch of fisheye frames -> heatmaps, local 3D pose, confidence.

    from ego_pose_estimator.estimator import load_estimator
    estimator = load_estimator("shipped", camera)      # or a .pt of ours, or a model's YAML
    out = estimator.estimate(images)                   # EstimatorOutput, T = len(images)

Three kinds of model:

- ``"shipped"``: the network trained by `egomocap train-estimator` that ships in
  ``ego_pose_estimator/models/estimator.pt``; any other ``.pt`` file of that command likewise.
  Run by torch with BatchNorm folded and channels-last weights (:func:`network.prepare_for_inference`).
- a **TorchScript** or **ONNX** file, described by a small YAML file (given instead of the model
  file) so that a model trained elsewhere, e.g. on the public Mo2Cap2 / GlobalEgoMocap data, can
  be dropped in. The YAML (see :func:`read_description`; README "Pose estimator"):

      format: onnx                 # onnx (run by ONNX Runtime) or torchscript (torch.jit.load)
      file: model.onnx             # relative to the YAML file
      input:
        image_size: [1280, 1024]   # the fisheye frames' width and height
        calibration: camera.json   # optional: the camera the model was trained on (any form
                                   # ego_msgs_py.fisheye.load_camera reads), relative to the YAML;
                                   # frames of other cameras are mapped into it. Without it the
                                   # model takes the wearer's frames as they come.
        crop_size: 1024            # the central square crop, fisheye pixels
        size: 256                  # the network input's side
        colour: rgb                # rgb, bgr or mono (one channel)
        layout: nchw               # nchw or nhwc
        mean: [0.5, 0.5, 0.5]      # per channel, on pixel / 255 ...
        std: [0.5, 0.5, 0.5]       # ... input = (pixel / 255 - mean) / std
      outputs:
        heatmaps: 0                # output index (or name): (B, J, H, W) joint heatmaps
        heatmap_size: 64           # H = W, a grid over the crop
        distance: 1                # output index (or name): (B, J) metres
        distance_kind: distance    # distance (camera to joint) or depth (along the optical axis)
        joints: [Neck, R_shoulder, ...]  # the model's joint order, names of ego_msgs_py.skeleton.JOINT_NAMES

Every kind gives the same :class:`EstimatorOutput`: heatmaps on the Mo2Cap2 64x64 grid over the
heatmap camera (``ego_msgs_py.crop.heatmap_camera``), resampled there where a model's grid or
camera differs (the optimiser's reprojection term reads that grid), joints in Mo2Cap2 order, and
the local pose, in the wearer's camera frame, from each model-native heatmap's sub-cell peak, or
its mean ray (``decoding``; :func:`network.joint_rays`).

**Any calibrated camera.** The network keeps seeing the camera it was trained on (ours: the
Mo2Cap2 rig): a frame of the wearer's camera is mapped into the model camera's image by one
precomputed table (:class:`~.camera_remap.InputRemap`), built once per calibration and skipped
when the two cameras are the same. Frames must have the size their calibration names.
"""

import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml

from ego_msgs_py.crop import MO2CAP2_CROP, CropGeometry, heatmap_camera
from ego_msgs_py.calibration_files import camera_from_text
from ego_msgs_py.fisheye import CalibrationError, load_camera
from ego_msgs_py.skeleton import JOINT_INDEX, JOINT_NAMES, MIRROR, NUM_JOINTS

from .camera_remap import InputRemap, heatmap_resampling
from .network import (DECODINGS, NORM_MEAN, NORM_STD, cell_rays, decode, image_batch, joint_rays, load_model,
                      prepare_for_inference)
from .output import EstimatorOutput

MODELS = Path(__file__).resolve().parent / "models"
SHIPPED_MODEL = MODELS / "estimator.pt"
FORMATS = ("torchscript", "onnx")
COLOURS = {"rgb": 3, "bgr": 3, "mono": 1}
LAYOUTS = ("nchw", "nhwc")
DISTANCE_KINDS = ("distance", "depth")
# Off by default: it doubles the network's work per frame, which leaves one thread of a 2-core
# machine too little headroom at 25 fps (docs/estimator.md, "Flip test").
FLIP_TEST = False
# The peak: the mean ray gives the better pose frame by frame, but /ego/global_pose is no better
# with it, and the optimiser's weights were chosen with the peak (docs/estimator.md, "Decoding").
DECODING = "peak"
MIN_RAY_Z = 0.05  # depth models: rays this close to 90 deg off axis would blow depth up into distance


@dataclass(frozen=True)
class ModelDescription:
    """What a model expects and returns (the YAML of the module docstring, checked)."""

    format: str
    file: Path
    crop: CropGeometry
    colour: str = "rgb"
    layout: str = "nchw"
    mean: tuple = (NORM_MEAN,) * 3
    std: tuple = (NORM_STD,) * 3
    heatmaps_output: object = 0
    distance_output: object = 1
    distance_kind: str = "distance"
    joints: tuple = JOINT_NAMES
    camera: object = None  # the camera the model was trained on; None: it takes the wearer's frames as they are


# Our network reads the preprocessed NHWC array as a channels-last NCHW view, without a copy. It is
# trained on renders through the Mo2Cap2 rig (`egomocap train-estimator`'s default calibration).
BUILTIN = ModelDescription(format="egoposenet", file=SHIPPED_MODEL, crop=MO2CAP2_CROP, layout="nhwc",
                           camera=heatmap_camera())


def _field(data, key, where, kinds):
    if key not in data:
        raise ValueError(f"{where}: field '{key}' is missing")
    value = data[key]
    if not isinstance(value, kinds) or isinstance(value, bool):
        raise ValueError(f"{where}: field '{key}' is {value!r}, expected {' or '.join(k.__name__ for k in kinds)}")
    return value


def _choice(data, key, where, choices, default):
    value = data.get(key, default)
    if value not in choices:
        raise ValueError(f"{where}: field '{key}' is {value!r}, expected one of {', '.join(choices)}")
    return value


def read_description(path):
    """The :class:`ModelDescription` in a YAML file; ValueError naming the file and field at fault."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such model description") from None
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML ({str(err).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping with format, file, input and outputs")
    where = str(path)
    fmt = _choice(data, "format", where, FORMATS, None)
    file = path.parent / _field(data, "file", where, (str,))
    if not file.is_file():
        raise ValueError(f"{path}: field 'file' names {file}, which does not exist")
    inputs = _field(data, "input", where, (dict,))
    outputs = _field(data, "outputs", where, (dict,))
    here = f"{path}: input"
    size = inputs.get("image_size", [MO2CAP2_CROP.image_width, MO2CAP2_CROP.image_height])
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
        raise ValueError(f"{here}: field 'image_size' is {size!r}, expected [width, height] in pixels")
    try:
        crop = CropGeometry(image_width=size[0], image_height=size[1],
                            crop_size=_field(inputs, "crop_size", here, (int,)),
                            input_size=_field(inputs, "size", here, (int,)),
                            heatmap_size=_field(outputs, "heatmap_size", f"{path}: outputs", (int,)))
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
    camera = None
    if "calibration" in inputs:
        calibration = path.parent / _field(inputs, "calibration", here, (str,))
        try:
            camera = load_camera(calibration)
        except CalibrationError as err:
            raise ValueError(f"{here}: field 'calibration': {err}") from None
        if (camera.width, camera.height) != (crop.image_width, crop.image_height):
            raise ValueError(f"{here}: field 'calibration' names a {camera.width}x{camera.height} camera but "
                             f"'image_size' is {crop.image_width}x{crop.image_height}")
    colour = _choice(inputs, "colour", here, tuple(COLOURS), "rgb")
    channels = COLOURS[colour]
    normalisation = []
    for key, default in (("mean", NORM_MEAN), ("std", NORM_STD)):
        value = inputs.get(key, [default] * channels)
        value = [value] * channels if isinstance(value, (int, float)) and not isinstance(value, bool) else value
        if not (isinstance(value, list) and len(value) == channels
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise ValueError(f"{here}: field '{key}' is {value!r}, expected {channels} numbers ({colour})")
        normalisation.append(tuple(float(v) for v in value))
    if min(normalisation[1]) <= 0:
        raise ValueError(f"{here}: field 'std' must be positive, got {list(normalisation[1])}")
    joints = tuple(outputs.get("joints", JOINT_NAMES))
    unknown = [name for name in joints if name not in JOINT_INDEX]
    if unknown or sorted(joints) != sorted(JOINT_NAMES):
        raise ValueError(f"{path}: outputs: field 'joints' must name each of the {NUM_JOINTS} joints "
                         f"{', '.join(JOINT_NAMES)} once" + (f"; unknown: {', '.join(map(str, unknown))}" if unknown else ""))
    return ModelDescription(
        format=fmt, file=file, crop=crop, colour=colour, layout=_choice(inputs, "layout", here, LAYOUTS, "nchw"),
        mean=normalisation[0], std=normalisation[1],
        heatmaps_output=_field(outputs, "heatmaps", f"{path}: outputs", (int, str)),
        distance_output=_field(outputs, "distance", f"{path}: outputs", (int, str)),
        distance_kind=_choice(outputs, "distance_kind", f"{path}: outputs", DISTANCE_KINDS, "distance"),
        joints=joints, camera=camera)


def write_description(description, path):
    """Write ``description`` as the YAML :func:`read_description` reads (``file`` relative to it)."""
    path = Path(path)
    crop = description.crop
    data = {
        "format": description.format,
        "file": str(Path(description.file).resolve().relative_to(path.resolve().parent)),
        "input": {"image_size": [crop.image_width, crop.image_height], "crop_size": crop.crop_size,
                  "size": crop.input_size, "colour": description.colour, "layout": description.layout,
                  "mean": list(description.mean), "std": list(description.std)},
        "outputs": {"heatmaps": description.heatmaps_output, "heatmap_size": crop.heatmap_size,
                    "distance": description.distance_output, "distance_kind": description.distance_kind,
                    "joints": list(description.joints)},
    }
    path.write_text(yaml.safe_dump(data, sort_keys=False))


# ------------------------------------------------------------------------------------ runners

class _TorchRunner:
    def __init__(self, module, nhwc_as_channels_last=False):
        self.module, self.permute = module, nhwc_as_channels_last

    def __call__(self, x):
        x = torch.from_numpy(x)
        with torch.inference_mode():
            return self.module(x.permute(0, 3, 1, 2) if self.permute else x)


class _OnnxRunner:
    def __init__(self, path, threads):
        try:
            import onnxruntime
        except ImportError:
            raise ValueError(f"{path}: ONNX models need onnxruntime (pip install onnxruntime)") from None
        options = onnxruntime.SessionOptions()
        if threads:
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
        try:
            self.session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own exception types for unreadable models
            raise ValueError(f"{path}: ONNX Runtime cannot load it ({str(err).splitlines()[0][:200]})") from None
        self.input_name = self.session.get_inputs()[0].name
        self.output_names = [o.name for o in self.session.get_outputs()]

    def __call__(self, x):
        return dict(zip(self.output_names, self.session.run(None, {self.input_name: x})))


def _pick(outputs, key, what, path):
    """Output ``key`` (index or name) of a model's tuple, list or dict of outputs, as numpy."""
    try:
        if isinstance(outputs, dict):
            value = outputs[key] if isinstance(key, str) else list(outputs.values())[key]
        elif isinstance(outputs, (tuple, list)):
            value = outputs[key]
        else:
            raise KeyError(key)
    except (KeyError, IndexError, TypeError):
        names = list(outputs) if isinstance(outputs, dict) else f"{len(outputs)} outputs" \
            if isinstance(outputs, (tuple, list)) else "a single tensor"
        raise ValueError(f"{path}: the {what} output {key!r} is not among the model's outputs ({names})") from None
    return value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)


# ------------------------------------------------------------------------------------ estimator

# The Mo2Cap2 rig's calibration file, which every network trained before the records kept the
# calibration's text was trained on.
_MO2CAP2_CALIBRATION_SHA256 = "612d737266cf323151186a067d5482f61f84d4cd938e71a6c719ef5f59d0aa8d"


def trained_camera(metadata, name="network"):
    """The camera a network of `egomocap train-estimator` saw: the calibration text its record
    keeps, else the heatmap camera (the Mo2Cap2 rig), which a record that names only the file's
    digest must name."""
    data = metadata.get("data") if isinstance(metadata.get("data"), dict) else {}
    if "calibration_text" in data:
        try:
            return camera_from_text(data["calibration_text"], f"{name}'s training calibration")
        except CalibrationError as err:
            raise ValueError(str(err)) from None
    if data.get("calibration_sha256", _MO2CAP2_CALIBRATION_SHA256) != _MO2CAP2_CALIBRATION_SHA256:
        raise ValueError(f"{name}: trained on calibration {data.get('calibration')}, which its record does not keep; "
                         "retrain it with this version of `egomocap train-estimator`")
    return heatmap_camera()


def _check_camera(description, camera, name):
    crop = description.crop
    if description.camera is None and (camera.width, camera.height) != (crop.image_width, crop.image_height):
        raise ValueError(f"calibration {camera.name or '<unnamed>'} is {camera.width}x{camera.height} px but "
                         f"model {name} takes {crop.image_width}x{crop.image_height} frames")


class PoseEstimator:
    """A loaded model with its preprocessing and decoding, for one calibrated camera.

    ``flip_test``: each frame is also run mirrored about the principal point's column (for a
    radially symmetric fisheye an exact camera motion, the one training mirrors with), and the
    mirrored outputs, flipped back with left and right swapped, are averaged with the plain ones:
    heatmaps and distances. Twice the network's work per frame, for the error of two views
    (the shipped network on val: MPJPE 95.8 -> 91.6 mm, PA-MPJPE 91.0 -> 88.1). Off by default
    (:data:`FLIP_TEST`) in :func:`load_estimator`, the node and the commands.

    ``decoding``: how each heatmap gives its joint's ray (:data:`~.network.DECODINGS`; default
    :data:`DECODING`): its sub-cell peak, or its mean ray (:func:`~.network.heatmap_rays`).

    ``camera`` is the wearer's; ``model_camera`` the one the model sees (the description's, else
    the wearer's), into which :meth:`estimate` maps each frame (``input_remap``, None when the two
    are the same). :meth:`estimate_crops` takes crops already of the model camera.
    """

    def __init__(self, description, runner, camera, name, flip_test=False, decoding=DECODING):
        _check_camera(description, camera, name)
        if decoding not in DECODINGS:
            raise ValueError(f"decoding must be one of {', '.join(DECODINGS)} (the estimator's decoding), "
                             f"got {decoding!r}")
        self.description, self.runner, self.camera, self.name = description, runner, camera, name
        self.flip_test, self.decoding = flip_test, decoding
        crop = description.crop
        model_camera = self.model_camera = description.camera or camera
        self.input_remap = None if model_camera == camera else InputRemap(camera, model_camera, crop)
        # The mirror about the principal point's column, on the input crop and on the heatmap grid.
        centre = np.array([model_camera.cx, model_camera.cy])
        self._input_mirror = self._mirror(crop.fisheye_to_grid(centre, crop.input_size)[0])
        self._map_mirror = self._mirror(crop.fisheye_to_grid(centre, crop.heatmap_size)[0])
        self._reorder = [description.joints.index(n) for n in JOINT_NAMES]
        # What each heatmap cell looks along, for the mean decoding.
        self._rays = cell_rays(model_camera, crop, crop.heatmap_size) if decoding == "mean" else None
        # Where each cell of the published grid falls on the model's, where the two differ.
        self._remap = heatmap_resampling(model_camera, crop, heatmap_camera(), MO2CAP2_CROP)
        scale = 1.0 / (255.0 * np.asarray(description.std, np.float32))
        self._scale, self._offset = scale, -np.asarray(description.mean, np.float32) / np.asarray(description.std, np.float32)

    @staticmethod
    def _mirror(column):
        return np.array([[-1.0, 0.0, 2.0 * column], [0.0, 1.0, 0.0]])

    @classmethod
    def from_network(cls, network, camera, name="network", prepare=True, flip_test=False, decoding=DECODING):
        """Our :class:`~.network.EgoPoseNet`, prepared for inference unless ``prepare`` is False;
        its camera the one its training record names (:func:`trained_camera`)."""
        module = prepare_for_inference(network) if prepare else network.eval()
        description = replace(BUILTIN, camera=trained_camera(getattr(network, "metadata", None) or {}, name))
        return cls(description, _TorchRunner(module, nhwc_as_channels_last=True), camera, name, flip_test, decoding)

    def for_camera(self, camera):
        """The same model and settings for another wearer's camera (the model is not loaded again)."""
        estimator = PoseEstimator(self.description, self.runner, camera, self.name, self.flip_test, self.decoding)
        if hasattr(self, "metadata"):
            estimator.metadata = self.metadata
        return estimator

    @property
    def crop(self):
        return self.description.crop

    def preprocess(self, images):
        """Frames (RGB or mono uint8, see :func:`network.image_batch`) -> the model's input array."""
        return self.normalise(self._crops(images))

    def _crops(self, images):
        crop = self.crop
        if self.input_remap is not None:
            return [self.input_remap(image) for image in image_batch(images, self.camera.width, self.camera.height)]
        batch = image_batch(images, crop.image_width, crop.image_height)
        x0, y0 = crop.origin.astype(int)
        size = (crop.input_size, crop.input_size)
        return [cv2.resize(image[y0:y0 + crop.crop_size, x0:x0 + crop.crop_size], size, interpolation=cv2.INTER_AREA)
                for image in batch]

    def normalise(self, crops):
        """Resized crops (each (S, S, 3) RGB or (S, S) mono uint8) -> the model's input array."""
        d = self.description
        size, channels = self.crop.input_size, COLOURS[d.colour]
        out = np.empty((len(crops), size, size, channels), np.float32)
        for index, small in enumerate(crops):
            if d.colour == "mono":
                small = (small if small.ndim == 2 else cv2.cvtColor(small, cv2.COLOR_RGB2GRAY))[..., None]
            elif small.ndim == 2:
                small = np.repeat(small[..., None], 3, axis=2)
            elif d.colour == "bgr":
                small = small[..., ::-1]
            out[index] = small * self._scale + self._offset
        return out if d.layout == "nhwc" else np.ascontiguousarray(out.transpose(0, 3, 1, 2))

    def estimate(self, images):
        """Full fisheye frames -> :class:`EstimatorOutput` (one row per frame)."""
        return self._run(self._crops(images))

    __call__ = estimate

    def estimate_crops(self, crops):
        """Frames already cropped and resized to the model's input (B, S, S, 3) RGB or (B, S, S)
        mono uint8 of the model's camera, e.g. rendered at the crop's pixel centres ->
        :class:`EstimatorOutput`."""
        crops = np.asarray(crops)
        size = self.crop.input_size
        if crops.dtype != np.uint8 or crops.ndim not in (3, 4) or crops.shape[1:3] != (size, size) \
                or crops.ndim == 4 and crops.shape[3] != 3:
            raise ValueError(f"crops must be uint8 (B, {size}, {size}, 3) or (B, {size}, {size}), "
                             f"got {crops.dtype} {crops.shape}")
        return self._run(list(crops))

    def _run(self, crops):
        if not self.flip_test:
            return self.decode(self.runner(self.normalise(crops)))
        size = (self.crop.input_size,) * 2
        mirrored = [cv2.warpAffine(np.ascontiguousarray(c), self._input_mirror, size, flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT) for c in crops]
        maps, dist = self._outputs(self.runner(self.normalise(list(crops) + mirrored)))
        count, grid = len(crops), (maps.shape[-1],) * 2
        back = np.stack([[cv2.warpAffine(m, self._map_mirror, grid, flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_CONSTANT) for m in frame] for frame in maps[count:]])
        swap = list(MIRROR)
        return self._decode(0.5 * (maps[:count] + back[:, swap]), 0.5 * (dist[:count] + dist[count:, swap]))

    def decode(self, outputs):
        """The model's raw outputs -> :class:`EstimatorOutput`."""
        return self._decode(*self._outputs(outputs))

    def _outputs(self, outputs):
        """Heatmaps (B, J, S, S) and distances (B, J) in Mo2Cap2 joint order, checked."""
        d, crop = self.description, self.description.crop
        where = d.file if d.format != "egoposenet" else self.name
        maps = _pick(outputs, d.heatmaps_output, "heatmaps", where).astype(np.float32, copy=False)
        dist = _pick(outputs, d.distance_output, "distance", where).astype(np.float64, copy=False)
        joints, size = len(d.joints), crop.heatmap_size
        if maps.ndim != 4 or maps.shape[1:] != (joints, size, size):
            raise ValueError(f"{where}: heatmaps output has shape {maps.shape}, expected (B, {joints}, {size}, {size})")
        if dist.shape != maps.shape[:2]:
            raise ValueError(f"{where}: distance output has shape {dist.shape}, expected {maps.shape[:2]}")
        return maps[:, self._reorder], dist[:, self._reorder]

    def _decode(self, maps, dist):
        d, crop = self.description, self.description.crop
        if self._remap is None and d.distance_kind == "distance":
            return decode(maps, dist, self.model_camera, crop, self.decoding, self._rays)
        maps = np.maximum(maps, 0.0)
        rays, confidence = joint_rays(maps, self.model_camera, crop, self.decoding, self._rays)
        if d.distance_kind == "depth":
            dist = dist / np.maximum(rays[..., 2], MIN_RAY_Z)
        local = rays * dist[..., None]
        if self._remap is None:
            return EstimatorOutput(heatmaps=maps, local_pose=local, confidence=confidence)
        resampled = np.stack([[cv2.remap(m, *self._remap, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
                               for m in frame] for frame in maps])
        return EstimatorOutput(heatmaps=resampled, local_pose=local, confidence=confidence)


def load_estimator(model, camera, threads=None, flip_test=FLIP_TEST, decoding=DECODING):
    """A :class:`PoseEstimator` for ``model``: "shipped", a ``.pt`` of `egomocap train-estimator`,
    or the YAML description of a TorchScript / ONNX model. ``threads``: torch / ONNX Runtime
    intra-op threads (None: leave as is); ``flip_test``, ``decoding``: see :class:`PoseEstimator`. ValueError
    naming the file and problem."""
    if threads:
        torch.set_num_threads(threads)
    path = SHIPPED_MODEL if model == "shipped" else Path(model)
    if path.suffix.lower() in (".yaml", ".yml"):
        description = read_description(path)
        _check_camera(description, camera, path)  # before loading what may be a large model
        if description.format == "onnx":
            runner = _OnnxRunner(description.file, threads)
        else:
            try:
                module = torch.jit.load(str(description.file), map_location="cpu").eval()
            except (RuntimeError, ValueError) as err:
                raise ValueError(f"{description.file}: not a TorchScript model ({str(err).splitlines()[0][:200]})") from None
            runner = _TorchRunner(module)
        return PoseEstimator(description, runner, camera, str(path), flip_test, decoding)
    if path.suffix.lower() in (".onnx", ".ts", ".torchscript", ".jit"):
        raise ValueError(f"{path}: give the model's YAML description (format, preprocessing, outputs), not the "
                         "model file itself")
    network = load_model(path)
    estimator = PoseEstimator.from_network(network, camera, str(model), flip_test=flip_test, decoding=decoding)
    estimator.metadata = network.metadata
    return estimator


def export_model(network, out_dir, fmt, name="estimator"):
    """Write ``network`` (ours) as TorchScript or ONNX + its YAML into ``out_dir``; returns the YAML path.

    Inputs are NCHW float32 RGB normalised as :data:`BUILTIN`; outputs (heatmaps, distances)."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ready = prepare_for_inference(network, channels_last=False)
    size = network.config["input_size"]
    example = torch.zeros(1, 3, size, size)
    if fmt == "torchscript":
        file = out_dir / f"{name}.ts"
        with torch.no_grad():
            torch.jit.freeze(torch.jit.trace(ready, example)).save(str(file))
    else:
        file = out_dir / f"{name}.onnx"
        with torch.no_grad():
            torch.onnx.export(ready, (example,), str(file), input_names=["image"],
                              output_names=["heatmaps", "distances"],
                              dynamic_axes={"image": {0: "batch"}, "heatmaps": {0: "batch"}, "distances": {0: "batch"}},
                              dynamo=False)
    description = ModelDescription(format=fmt, file=file, crop=MO2CAP2_CROP,
                                   heatmaps_output=0 if fmt == "torchscript" else "heatmaps",
                                   distance_output=1 if fmt == "torchscript" else "distances")
    yaml_path = out_dir / f"{name}.{fmt}.yaml"
    write_description(description, yaml_path)
    return yaml_path


def estimator_fps(estimator, repeats=50, threads=2, warmup=5):
    """Median frames/s of :meth:`PoseEstimator.estimate` at batch 1 on a synthetic RGB frame of the
    wearer's camera (preprocessing, any input remap and decoding included), on ``threads`` torch
    and OpenCV threads."""
    camera = estimator.camera
    image = np.random.default_rng(0).integers(0, 256, (camera.height, camera.width, 3), dtype=np.uint8)
    torch_threads, cv_threads = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    try:
        times = []
        for index in range(warmup + repeats):
            start = time.perf_counter()
            estimator.estimate(image)
            if index >= warmup:
                times.append(time.perf_counter() - start)
    finally:
        torch.set_num_threads(torch_threads)
        cv2.setNumThreads(cv_threads)
    return 1.0 / float(np.median(times))

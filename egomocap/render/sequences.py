"""Fisheye images and ground-truth labels of egocentric sequences (`egomocap render`), and the
seeds that give each sequence its look and each frame its noise.

Input: sequence npz files as the dataset command writes them: ``local`` (T, 15, 3) camera-frame
metres, ``cam_to_world`` (T, 4, 4) camera-to-world (world z up, floor z = 0), ``camera_from_head``
(4, 4), ``fps``; other keys (``global``) are not needed here. Output per sequence, in
``OUT/<sequence file stem>/``: ``000000.png`` ... (RGB images written by OpenCV, so BGR order on
disk as for any PNG read back with cv2.imread) and ``labels.npz`` with ``frames`` (N,) source
frame indices, ``files`` (N,) image names, ``joints_2d`` (N, 15, 2) fisheye pixels, ``visible``
(N, 15), ``heatmaps`` (N, 15, 64, 64) float16, ``distances`` (N, 15) metres, ``image_size``
[width, height].

Each sequence keeps one body shape and look (drawn from the seed and the sequence's name, so
adding a file does not change the others); each frame's sensor noise comes from the seed, the
name and the frame index.
"""

import zipfile
import zlib
from pathlib import Path

import cv2
import numpy as np

from egomocap.render.anny_body import AnnyBody
from egomocap.render.anny_body import BodyShape as AnnyShape

from .body import BodyShape
from .scene import Appearance

# "mesh": anny bodies, render/mesh_renderer.py, whose labels are the drawn body's own joints: what
# the shipped estimator is trained and judged on. "capsules": render/renderer.py, the mocap's own
# skeleton drawn, kept where the truth must be the mocap's joints exactly (the oracle's tests).
RENDERERS = ("capsules", "mesh")
DEFAULT_RENDERER = "mesh"
SEQUENCE_KEYS = {"local": ("T", 15, 3), "cam_to_world": ("T", 4, 4), "camera_from_head": (4, 4), "fps": ()}


def sequence_files(paths):
    """The npz files named by ``paths`` (files, or folders whose *.npz are taken in name order)."""
    files = []
    for text in paths:
        path = Path(text)
        if path.is_dir():
            found = sorted(path.glob("*.npz"))
            if not found:
                raise ValueError(f"{path}: folder holds no .npz sequence files")
            files.extend(found)
        elif path.is_file():
            files.append(path)
        else:
            raise ValueError(f"{path}: no such file or folder")
    stems = {}
    for file in files:
        if file.stem in stems and stems[file.stem] != file.resolve():
            raise ValueError(f"{file}: same name as {stems[file.stem]}; outputs would collide")
        stems[file.stem] = file.resolve()
    return list(dict.fromkeys(files))


def load_sequence(path):
    """The arrays a sequence file must hold, checked: a dict of float64 arrays (``fps`` a float)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: np.asarray(data[key]) for key in SEQUENCE_KEYS if key in data.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as err:
        raise ValueError(f"{path}: not a readable npz file ({err})") from None
    missing = [key for key in SEQUENCE_KEYS if key not in arrays]
    if missing:
        raise ValueError(f"{path}: key '{missing[0]}' is missing")
    frames = arrays["local"].shape[0] if arrays["local"].ndim == 3 else None
    for key, expected in SEQUENCE_KEYS.items():
        shape = tuple(frames if n == "T" else n for n in expected)
        value = arrays[key]
        if value.shape != shape or frames == 0 or not np.issubdtype(value.dtype, np.number):
            want = "(" + ", ".join(str(n) for n in expected) + ")" if expected else "a scalar"
            raise ValueError(f"{path}: key '{key}' has shape {value.shape}, expected {want} numbers with T >= 1")
        arrays[key] = value.astype(np.float64)
        if not np.isfinite(arrays[key]).all():
            raise ValueError(f"{path}: key '{key}' holds non-finite values")
    if arrays["fps"] <= 0:
        raise ValueError(f"{path}: key 'fps' must be positive, got {float(arrays['fps'])}")
    for key, matrices in (("cam_to_world", arrays["cam_to_world"]), ("camera_from_head", arrays["camera_from_head"][None])):
        rotations = matrices[:, :3, :3]
        orthonormal = np.abs(np.einsum("tji,tjk->tik", rotations, rotations) - np.eye(3)).max(axis=(1, 2)) < 1e-4
        rigid = orthonormal & (np.linalg.det(rotations) > 0) & np.allclose(matrices[:, 3], [0, 0, 0, 1])
        if not rigid.all():
            raise ValueError(f"{path}: key '{key}' is not a rigid transform"
                             + (f" at frame {int(np.argmin(rigid))}" if key == "cam_to_world" else ""))
    below = arrays["cam_to_world"][:, 2, 3] <= 0.0
    if below.any():
        raise ValueError(f"{path}: key 'cam_to_world' puts the camera at or below the floor z = 0 "
                         f"at frame {int(np.argmax(below))}")
    arrays["fps"] = float(arrays["fps"])
    return arrays


def name_seed(name):
    """A stable integer of a clip or chunk name, to seed its draws with (the same in every process)."""
    return zlib.crc32(name.encode())


def sequence_look(seed, name, cam_to_world):
    """The body shape and appearance of sequence ``name``: one random draw per (seed, name); the
    room holds every camera position of the sequence."""
    rng = np.random.default_rng([seed, name_seed(name)])
    return BodyShape.sample(rng), Appearance.sample(rng, np.asarray(cam_to_world)[:, :3, 3])


def frame_rng(seed, name, frame):
    """The generator of one frame's sensor noise."""
    return np.random.default_rng([seed, name_seed(name), int(frame)])


def _capsule_frames(renderer, sequence, name, indices, size, seed):
    shape, appearance = sequence_look(seed, name, sequence["cam_to_world"])
    for index in indices:
        yield renderer.render(sequence["local"][index], sequence["camera_from_head"], sequence["cam_to_world"][index],
                              frame_rng(seed, name, index), size, appearance=appearance, shape=shape)


MESH_CHUNK = 50  # frames posed at once: the posed meshes of a chunk take 8 MB


def mesh_body_look(seed, name, camera_positions, environments=None, **look_options):
    """The anny body and look of sequence or chunk ``name``: one random draw per (seed, name), as
    :func:`sequence_look` is for the capsule bodies (``environments``: an EnvironmentSet the look
    may be set in; ``look_options`` go to :meth:`MeshLook.sample`)."""
    # numba, of the render extra: loaded only when meshes are drawn
    from .looks import MeshLook

    rng = np.random.default_rng([seed, name_seed(name)])
    body = AnnyBody(AnnyShape.sample(rng))
    return body, MeshLook.sample(rng, body, camera_positions, environments, **look_options)


def render_mesh_frames(renderer, body, look, world_joints, world_from_head, seed, name, frames, size):
    """``body`` posed from ``world_joints`` (N, 15, 3) with its head at ``world_from_head``
    (N, 4, 4) and drawn in ``look``, ``MESH_CHUNK`` frames posed at a time; ``frames``: the N frame
    numbers, from which each frame's sensor noise is drawn."""
    for start in range(0, len(frames), MESH_CHUNK):
        posed = body.pose(world_joints[start:start + MESH_CHUNK], world_from_head[start:start + MESH_CHUNK])
        for offset, index in enumerate(frames[start:start + MESH_CHUNK]):
            yield renderer.render(body, posed.vertices[offset], posed.joints[offset], posed.world_from_camera[offset],
                                  look, frame_rng(seed, name, index), size)


def _mesh_frames(renderer, sequence, name, indices, size, seed, environments=None):
    """The sequence as one anny body posed from its joints in one look (a room, or a panorama of
    ``environments``, an EnvironmentSet), the camera on the body's head."""
    from ego_msgs_py.transforms import apply_transform, invert_transform

    cam_to_world = sequence["cam_to_world"][indices]
    body, look = mesh_body_look(seed, name, cam_to_world[:, :3, 3], environments)
    world_from_head = cam_to_world @ invert_transform(sequence["camera_from_head"])
    world = apply_transform(cam_to_world, sequence["local"][indices])
    yield from render_mesh_frames(renderer, body, look, world, world_from_head, seed, name, indices, size)


def render_sequence(renderer, sequence, out_dir, name, size=256, every=1, max_frames=None, seed=0, keep=0,
                    environments=None):
    """Render frames 0, every, 2*every, ... (at most ``max_frames``) of a loaded sequence into
    ``out_dir`` (PNGs + labels.npz) with ``renderer`` (a FisheyeRenderer's capsules or a
    MeshRenderer's anny body, in a panorama of ``environments`` or a room); returns the number of
    frames written and ``keep`` of the rendered frames, evenly spaced (for pictures)."""
    # numba, of the render extra: loaded only when meshes are drawn
    from .mesh_renderer import MeshRenderer

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    indices = np.arange(0, len(sequence["local"]), every)[:max_frames]
    rendered = (_mesh_frames(renderer, sequence, name, indices, size, seed, environments)
                if isinstance(renderer, MeshRenderer) else _capsule_frames(renderer, sequence, name, indices, size, seed))
    labels = {"joints_2d": [], "visible": [], "heatmaps": [], "distances": []}
    files = []
    kept = set(np.linspace(0, len(indices) - 1, keep).round().astype(int).tolist()) if keep else set()
    frames = []
    for position, index in enumerate(indices):
        try:
            frame = next(rendered)
        except ValueError as err:
            raise ValueError(f"{name}: frame {int(index)}: {err}") from None
        file = f"{int(index):06d}.png"
        if not cv2.imwrite(str(out_dir / file), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR)):
            raise OSError(f"{out_dir / file}: cannot write the image")
        files.append(file)
        if position in kept:
            frames.append(frame)
        for key in labels:
            labels[key].append(frame.heatmaps.astype(np.float16) if key == "heatmaps" else getattr(frame, key))
    height, width = frame.image.shape[:2]
    np.savez(out_dir / "labels.npz", frames=indices, files=np.array(files),
             joints_2d=np.array(labels["joints_2d"]), visible=np.array(labels["visible"]),
             heatmaps=np.array(labels["heatmaps"]), distances=np.array(labels["distances"]),
             image_size=np.array([width, height]))
    return len(indices), frames


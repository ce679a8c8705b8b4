"""Rendered training and validation frames for the estimator, cached once per dataset.

`egomocap train-estimator` renders every frame of a split's sequences (from `egomocap dataset`)
as the 256x256 network crop with :class:`~egomocap.render.FisheyeRenderer`, ``looks`` times
with different bodies and scenes, and keeps them in a cache folder:

- ``<split>_images.npy``: (N, 256, 256, 3) uint8 RGB, read memory-mapped; or, for a cache made
  with ``image_format="jpeg"`` (train-estimator's train split), ``<split>_images.jpeg`` (the
  frames as JPEG files end to end, read memory-mapped and decoded per batch: :class:`JpegImages`)
  beside ``<split>_image_offsets.npy``;
- ``<split>_labels.npz``: ``joints_2d`` (N, 15, 2) fisheye pixels, ``distances`` (N, 15) metres,
  ``local`` (N, 15, 3) camera-frame metres, ``visible`` and ``in_circle`` (N, 15) bools,
  ``clip`` (N,) index into ``clips``, ``frame`` (N,) frame index in the clip;
- ``<split>_cache.json``: what the cache was made from (dataset manifest and calibration
  digests, looks, chunk, seed); a cache that does not match is rendered anew.

Two renderers (``RENDERERS``): capsule bodies, or anny meshes whose labels (``local``,
``joints_2d``, ``distances``) are the drawn body's own joints rather than the mocap's.

A clip's frames are cut into chunks of ``chunk`` frames (1 s at 25 fps) and every chunk of every
look draws its own body shape and appearance (room, clothing, lighting, sensor), so the network
sees hundreds of bodies and rooms rather than one per clip, while the motion within a chunk stays
as smooth as the mocap.
"""

import functools
import hashlib
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from egomocap.render import FisheyeRenderer
from egomocap.render.environment import environment_set
from egomocap.render.pose_mix import compose_chunk
from egomocap.render.sequences import (
    DEFAULT_RENDERER,
    RENDERERS,
    frame_rng,
    load_sequence,
    mesh_body_look,
    name_seed,
    render_mesh_frames,
    sequence_look,
)

CACHE_VERSION = 2
LABEL_KEYS = ("joints_2d", "distances", "local", "visible", "in_circle", "clip", "frame")


# A look of the train split is about 28k frames, 5.6 GB as raw pixels: as JPEG at quality 95 a
# frame takes a tenth of that, with no visible loss and a cheap decode, so that a cache of many
# looks stays in the page cache (docs/estimator.md, "Training").
IMAGE_FORMATS = ("npy", "jpeg")
JPEG_QUALITY = 95


def file_digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def split_clips(dataset_dir, split):
    """(manifest, [(clip name, npz path), ...]) of ``split`` in a dataset folder; ValueError naming the problem."""
    dataset_dir = Path(dataset_dir)
    manifest_path = dataset_dir / "manifest.json"
    if not manifest_path.is_file():
        raise ValueError(f"{manifest_path}: no such file (make the dataset with `egomocap dataset`)")
    try:
        manifest = json.loads(manifest_path.read_text())
        clips = [(c["clip"], dataset_dir / c["file"]) for c in manifest["clips"] if c["split"] == split]
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise ValueError(f"{manifest_path}: not a dataset manifest ({err})") from None
    if not clips:
        raise ValueError(f"{manifest_path}: no clips in the {split} split")
    for _, path in clips:
        if not path.is_file():
            raise ValueError(f"{path}: listed in {manifest_path} but missing")
    return manifest, clips


_RENDERERS = {}


def _renderer(kind, calibration):
    if (kind, calibration) not in _RENDERERS:
        if kind == "mesh":
            # numba, of the render extra: loaded only when meshes are drawn
            from egomocap.render.mesh_renderer import MeshRenderer as renderer_class
        else:
            renderer_class = FisheyeRenderer
        _RENDERERS[kind, calibration] = renderer_class.from_file(calibration)
    return _RENDERERS[kind, calibration]


def _capsule_frames(renderer, sequence, chunk_name, start, stop, seed):
    """(frame, camera-frame label joints) of a chunk drawn as capsule bodies."""
    shape, appearance = sequence_look(seed, chunk_name, sequence["cam_to_world"][start:stop])
    for index in range(start, stop):
        yield renderer.render(sequence["local"][index], sequence["camera_from_head"],
                              sequence["cam_to_world"][index], frame_rng(seed, chunk_name, index), 256,
                              appearance=appearance, shape=shape), sequence["local"][index]


@functools.lru_cache(maxsize=None)
def _world_joints(path):
    """A sequence file's joints in the world frame (T, 15, 3)."""
    from ego_msgs_py.transforms import apply_transform

    sequence = load_sequence(path)
    return apply_transform(sequence["cam_to_world"], sequence["local"])


def _donor_chunks(paths):
    """The ``donors`` callable of :func:`~egomocap.render.pose_mix.compose_chunk`: T world-frame
    frames from a random place of a random one of ``paths`` (a short clip's last frame repeated)."""
    def draw(count, rng):
        joints = _world_joints(paths[rng.integers(len(paths))])
        start = rng.integers(max(1, len(joints) - count + 1))
        return joints[np.minimum(np.arange(start, start + count), len(joints) - 1)]
    return draw


def _mesh_frames(renderer, sequence, chunk_name, start, stop, seed, pose_mix=0.0, donor_paths=(), environments=None,
                 panorama_share=None):
    """(frame, camera-frame label joints) of a chunk drawn as one anny body in one look; with
    probability ``pose_mix`` its pose is composed with limbs of ``donor_paths``' sequences
    (:mod:`egomocap.render.pose_mix`); ``environments``: a folder of panoramas the looks may be
    set in, ``panorama_share`` of the looks (None: the default share;
    :meth:`~egomocap.render.looks.MeshLook.sample`)."""
    from ego_msgs_py.transforms import apply_transform, invert_transform
    cam_to_world = sequence["cam_to_world"][start:stop]
    share = {} if panorama_share is None else {"panorama_share": panorama_share}
    body, look = mesh_body_look(seed, chunk_name, cam_to_world[:, :3, 3],
                                environment_set(environments) if environments else None, **share)
    world_joints = apply_transform(cam_to_world, sequence["local"][start:stop])
    world_from_head = cam_to_world @ invert_transform(sequence["camera_from_head"])
    # Its own generator, so that pose_mix=0 draws the same bodies and looks as before it existed.
    mix_rng = np.random.default_rng([seed, name_seed(chunk_name), 1])
    if pose_mix and mix_rng.random() < pose_mix:
        world_joints, world_from_head, _ = compose_chunk(mix_rng, world_joints, world_from_head,
                                                         _donor_chunks(donor_paths))
    for frame in render_mesh_frames(renderer, body, look, world_joints, world_from_head, seed, chunk_name,
                                    range(start, stop), 256):
        yield frame, frame.local_joints


def _one_thread():
    """Render processes: torch (the body model) on one thread each, as many processes as cores.
    Also what keeps a forked worker from hanging: its parent may have run torch's OpenMP threads
    (a training that loaded a model first, a test session), which a child cannot use."""
    import torch

    torch.set_num_threads(1)


def _render_chunk(task):
    """Worker: one chunk of one clip in one look -> (images, labels)."""
    kind, calibration, path, clip_index, name, start, stop, seed, pose_mix, donor_paths, environments, share = task
    renderer = _renderer(kind, calibration)
    if kind == "mesh":
        frames = _mesh_frames(renderer, load_sequence(path), f"{name}/{start}", start, stop, seed, pose_mix,
                              donor_paths, environments, share)
    else:
        frames = _capsule_frames(renderer, load_sequence(path), f"{name}/{start}", start, stop, seed)
    images, labels = [], {key: [] for key in LABEL_KEYS}
    for index, (frame, local) in zip(range(start, stop), frames):
        images.append(frame.image)
        labels["joints_2d"].append(frame.joints_2d)
        labels["distances"].append(frame.distances)
        labels["local"].append(local)
        labels["visible"].append(frame.visible)
        labels["in_circle"].append(renderer.camera.inside_circle(frame.joints_2d))
        labels["clip"].append(clip_index)
        labels["frame"].append(index)
    return np.stack(images), {key: np.asarray(value) for key, value in labels.items()}


def _chunk_tasks(kind, calibration, clips, looks, chunk, seed, pose_mix=0.0, first_look=0, environments=None,
                 panorama_share=None):
    tasks, paths = [], tuple(str(path) for _, path in clips)
    environments = str(environments) if environments else None
    for look in range(first_look, looks):
        for clip_index, (name, path) in enumerate(clips):
            with np.load(path) as data:
                frames = len(data["local"])
            tasks += [(kind, str(calibration), str(path), clip_index, name, start, min(start + chunk, frames),
                       seed * 1000 + look, pose_mix, paths, environments, panorama_share)
                      for start in range(0, frames, chunk)]
    return tasks


class JpegImages:
    """(N, 256, 256, 3) uint8 RGB frames kept as JPEG files end to end in one memory-mapped file;
    indexing decodes: an int gives one frame, a slice or an index array the frames stacked."""

    def __init__(self, data, offsets):
        self.data, self.offsets = data, offsets

    @classmethod
    def load(cls, path):
        path = Path(path)
        return cls(np.memmap(path, dtype=np.uint8, mode="r"), np.load(_offsets_path(path)))

    def __len__(self):
        return len(self.offsets) - 1

    @property
    def shape(self):
        return (len(self), 256, 256, 3)

    def encoded(self, index):
        return self.data[self.offsets[index]:self.offsets[index + 1]]

    def _decode(self, index, out):
        out[...] = cv2.imdecode(self.encoded(index), cv2.IMREAD_COLOR)[..., ::-1]  # stored BGR, as cv2 encodes

    def __getitem__(self, key):
        if isinstance(key, (int, np.integer)):
            out = np.empty(self.shape[1:], np.uint8)
            self._decode(range(len(self))[key], out)
            return out
        indices = np.arange(len(self))[key]
        out = np.empty((len(indices),) + self.shape[1:], np.uint8)
        for row, index in enumerate(indices):
            self._decode(index, out[row])
        return out

    def __array__(self, dtype=None, copy=None):
        return self[:] if dtype is None else self[:].astype(dtype)


class RenderCache:
    """One split's cached renders: ``images`` (memory-mapped raw pixels, or :class:`JpegImages`)
    and the label arrays."""

    def __init__(self, images, labels, clips):
        self.images, self.labels, self.clips = images, labels, clips

    def __len__(self):
        return len(self.images)

    @classmethod
    def load(cls, cache_dir, split):
        cache_dir = Path(cache_dir)
        with np.load(cache_dir / f"{split}_labels.npz") as data:
            labels = {key: data[key] for key in LABEL_KEYS}
            clips = [str(c) for c in data["clips"]]
        record_path = cache_dir / f"{split}_cache.json"
        image_format = json.loads(record_path.read_text()).get("image_format", "npy") if record_path.is_file() else "npy"
        if image_format == "jpeg":
            images = JpegImages.load(cache_dir / f"{split}_images.jpeg")
        else:
            images = np.load(cache_dir / f"{split}_images.npy", mmap_mode="r")
        if len(images) != len(labels["frame"]):
            raise ValueError(f"{cache_dir}: {len(images)} {split} images against {len(labels['frame'])} labels "
                             f"(an interrupted write): delete the folder's {split}_* files to render them anew")
        return cls(images, labels, clips)


class _NpyWriter:
    """Raw frames into a memory-mapped .npy of ``total`` frames."""

    def __init__(self, path, total):
        self.path, self.written = path, 0
        self.images = np.lib.format.open_memmap(path, mode="w+", dtype=np.uint8, shape=(total, 256, 256, 3))

    def add(self, images):
        self.images[self.written:self.written + len(images)] = images
        self.written += len(images)

    def keep(self, images):
        for begin in range(0, len(images), 4096):
            self.add(images[begin:begin + 4096])

    def close(self):
        self.images.flush()
        del self.images


class _JpegWriter:
    """Frames as JPEG files end to end (:class:`JpegImages`); kept JPEG frames are copied as they are."""

    def __init__(self, path, quality):
        self.path, self.quality = path, quality
        self.file, self.offsets = open(path, "wb"), [0]

    def _append(self, encoded):
        self.file.write(encoded)
        self.offsets.append(self.offsets[-1] + len(encoded))

    def add(self, images):
        for image in images:
            ok, encoded = cv2.imencode(".jpg", np.ascontiguousarray(image[..., ::-1]),
                                       [cv2.IMWRITE_JPEG_QUALITY, self.quality])
            if not ok:
                raise RuntimeError(f"{self.path}: JPEG encoding failed")
            self._append(encoded.tobytes())

    def keep(self, images):
        if isinstance(images, JpegImages):  # re-encoding would lose quality: the same bytes, as a fresh render has
            for index in range(len(images)):
                self._append(images.encoded(index).tobytes())
        else:
            for begin in range(0, len(images), 4096):
                self.add(images[begin:begin + 4096])

    def close(self):
        self.file.close()
        np.save(_offsets_path(self.path), np.asarray(self.offsets, dtype=np.int64))


def _offsets_path(images_path):
    """``<split>_image_offsets[.partial].npy`` beside ``<split>_images[.partial].jpeg``."""
    return images_path.with_name(images_path.name.replace("_images", "_image_offsets").replace(".jpeg", ".npy"))


def build_cache(dataset_dir, calibration, cache_dir, split, looks=1, chunk=25, seed=0, jobs=2, progress=print,
                renderer=DEFAULT_RENDERER, pose_mix=0.0, image_format="npy", environments=None, panorama_share=None):
    """Render (or reuse) the cache of ``split`` with ``renderer`` (RENDERERS); returns the :class:`RenderCache`.
    ``pose_mix``: the share of chunks whose poses are composed from the split's other clips (mesh only).
    ``environments``: a folder of photographed panoramas the looks may be set in (mesh only; None:
    the procedural rooms alone), set in ``panorama_share`` of the looks (None: the renderer's default).
    ``image_format`` (IMAGE_FORMATS): raw pixels, or JPEG at JPEG_QUALITY; a raw cache of the same
    renders is kept (encoded) rather than rendered again."""
    if renderer not in RENDERERS:
        raise ValueError(f"renderer must be one of {', '.join(RENDERERS)}, got {renderer!r}")
    if not 0.0 <= pose_mix <= 1.0:
        raise ValueError(f"pose_mix must be a share between 0 and 1, got {pose_mix}")
    if pose_mix and renderer != "mesh":
        raise ValueError("pose_mix composes anny poses: it needs renderer 'mesh'")
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"image_format must be one of {', '.join(IMAGE_FORMATS)}, got {image_format!r}")
    manifest, clips = split_clips(dataset_dir, split)
    cache_dir = Path(cache_dir)
    record = {"version": CACHE_VERSION, "renderer": renderer, "split": split, "looks": looks, "chunk": chunk,
              "seed": seed,
              "dataset_manifest_sha256": file_digest(Path(dataset_dir) / "manifest.json"),
              "calibration": Path(calibration).name, "calibration_sha256": file_digest(calibration),
              "clips": [name for name, _ in clips]}
    if pose_mix:  # only then: caches made before pose mixing existed stay valid
        record["pose_mix"] = pose_mix
    if environments:  # likewise
        if renderer != "mesh":
            raise ValueError("environments are drawn by the mesh renderer: they need renderer 'mesh'")
        record["environments_sha256"] = environment_set(str(environments)).digest
        if panorama_share is not None:
            record["panorama_share"] = panorama_share
    if image_format == "jpeg":  # likewise
        record.update(image_format="jpeg", jpeg_quality=JPEG_QUALITY)
    record_path = cache_dir / f"{split}_cache.json"
    done = None
    if record_path.is_file():
        try:
            done = json.loads(record_path.read_text())
        except json.JSONDecodeError:
            done = None
        if done and {k: v for k, v in done.items() if k != "frames"} == record:
            progress(f"{split}: reusing {done['frames']} cached renders in {cache_dir}")
            return RenderCache.load(cache_dir, split)
    # Looks are rendered one after another, each from its own seed, so a cache of fewer looks made
    # from the same inputs is the start of this one: only the missing looks are rendered. Raw
    # frames are kept in either format; JPEG frames only as JPEG of the same quality (decoding
    # them would not give the raw frames back).
    kept = None
    image_keys = ("image_format", "jpeg_quality")
    renders = {k: v for k, v in record.items() if k not in ("looks",) + image_keys}
    keepable = bool(done) and {k: v for k, v in done.items() if k not in ("frames", "looks") + image_keys} == renders \
        and done["looks"] <= looks and (done.get("image_format", "npy") == "npy"
                                        or all(done.get(k) == record.get(k) for k in image_keys))
    if image_format == "jpeg" and looks - (done["looks"] if keepable else 0) > 1:
        # A look at a time, each cache made whole before the next look (copying a JPEG cache's
        # bytes costs seconds): a long render that is cut off keeps the looks it finished.
        build_cache(dataset_dir, calibration, cache_dir, split, looks - 1, chunk, seed, jobs, progress, renderer,
                    pose_mix, image_format, environments, panorama_share)
        done, keepable = json.loads(record_path.read_text()), True
    if keepable:
        kept = RenderCache.load(cache_dir, split)
        progress(f"{split}: keeping the {len(kept)} cached renders of {done['looks']} looks"
                 + (f" (stored as JPEG, quality {JPEG_QUALITY})" if image_format == "jpeg"
                    and done.get("image_format", "npy") == "npy" else "")
                 + (f", rendering looks {done['looks'] + 1}-{looks}" if done["looks"] < looks else ""))
    cache_dir.mkdir(parents=True, exist_ok=True)
    tasks = _chunk_tasks(renderer, calibration, clips, looks, chunk, seed, pose_mix,
                         first_look=done["looks"] if kept is not None else 0, environments=environments,
                         panorama_share=panorama_share)
    new_frames = sum(task[6] - task[5] for task in tasks)
    total = new_frames + (len(kept) if kept is not None else 0)
    # Written beside and renamed when complete, so that a reader of the old cache keeps its file.
    if image_format == "jpeg":
        images = _JpegWriter(cache_dir / f"{split}_images.partial.jpeg", JPEG_QUALITY)
    else:
        images = _NpyWriter(cache_dir / f"{split}_images.partial.npy", total)
    labels = {key: [] for key in LABEL_KEYS}
    if kept is not None:
        images.keep(kept.images)
        for key in LABEL_KEYS:
            labels[key].append(kept.labels[key])
        del kept
    written = first_new = total - new_frames
    start_time = time.perf_counter()
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_one_thread) if jobs > 1 else None
    try:
        results = pool.map(_render_chunk, tasks, chunksize=4) if pool else map(_render_chunk, tasks)
        for count, (chunk_images, chunk_labels) in enumerate(results, 1):
            images.add(chunk_images)
            written += len(chunk_images)
            for key in LABEL_KEYS:
                labels[key].append(chunk_labels[key])
            if count % 40 == 0 or count == len(tasks):
                rate = (written - first_new) / (time.perf_counter() - start_time)
                progress(f"{split}: rendered {written}/{total} frames ({rate:.1f} frames/s, "
                         f"{(total - written) / rate / 60:.1f} min left)")
    finally:
        if pool is not None:
            pool.shutdown()
    images.close()
    if image_format == "jpeg":
        os.replace(_offsets_path(images.path), cache_dir / f"{split}_image_offsets.npy")
    os.replace(images.path, cache_dir / f"{split}_images.{image_format}")
    np.savez(cache_dir / f"{split}_labels.npz", clips=np.array([name for name, _ in clips]),
             **{key: np.concatenate(value) for key, value in labels.items()})
    record_path.write_text(json.dumps({**record, "frames": total}, indent=1))
    # The other format's frames, now stale (a raw cache converted: most of the disk it took)
    for stale in ([f"{split}_images.npy"] if image_format == "jpeg" else
                  [f"{split}_images.jpeg", f"{split}_image_offsets.npy"]):
        (cache_dir / stale).unlink(missing_ok=True)
    return RenderCache.load(cache_dir, split)

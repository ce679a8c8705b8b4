"""Reader for the AMP humanoid motions of NVIDIA IsaacGymEnvs (poselib ``SkeletonMotion`` saved
with ``np.save``; load with ``np.load(f, allow_pickle=True).item()``).

Fields used: ``rotation['arr']`` (T, J, 4) LOCAL joint quaternions (x, y, z, w),
``root_translation['arr']`` (T, 3) in metres, ``skeleton_tree`` with ``node_names``,
``parent_indices['arr']`` and ``local_translation['arr']`` (J, 3) metres, and ``fps``. The data is
already Z up and in metres; a joint's global rotation is its parent's global rotation times its
local rotation. A file without ``fps`` (the 1-frame ``amp_humanoid_tpose.npy`` rest pose) or with
fewer than two frames is not a motion.
"""

import numpy as np

from .clip import MocapError
from .kinematics import Motion


def _load_dict(path):
    try:
        data = np.load(path, allow_pickle=True)
    except (OSError, ValueError, EOFError) as error:
        raise MocapError(f"{path}: cannot read as a numpy file: {error}") from error
    item = data.item() if isinstance(data, np.ndarray) and data.dtype == object and data.shape == () else None
    if not isinstance(item, dict):
        raise MocapError(f"{path}: not an AMP motion (expected a pickled dict of a poselib SkeletonMotion)")
    return item


def _array(path, data, *keys):
    value = data
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            raise MocapError(f"{path}: not an AMP motion: no {'.'.join(keys)}")
        value = value[key]
    return np.asarray(value)


def is_amp_motion(path):
    """Whether ``path`` is an AMP motion file (not a rest pose or some other numpy file)."""
    try:
        data = _load_dict(path)
        return "fps" in data and len(_array(path, data, "rotation", "arr")) > 1
    except MocapError:
        return False


def read_amp(path):
    """Read an AMP humanoid motion into a :class:`Motion` (metres, Z up)."""
    data = _load_dict(path)
    if "fps" not in data:
        raise MocapError(f"{path}: not an AMP motion: no fps (a rest pose such as amp_humanoid_tpose.npy?)")
    rotations = _array(path, data, "rotation", "arr").astype(np.float64)
    norms = np.linalg.norm(rotations, axis=-1, keepdims=True)
    if rotations.ndim != 3 or not np.all(norms > 1e-6):
        raise MocapError(f"{path}: rotation.arr must hold non-zero (frames, joints, 4) quaternions")
    root_translation = _array(path, data, "root_translation", "arr").astype(np.float64)
    names = [str(name) for name in _array(path, data, "skeleton_tree", "node_names")]
    parents = _array(path, data, "skeleton_tree", "parent_indices", "arr").astype(int)
    offsets = _array(path, data, "skeleton_tree", "local_translation", "arr").astype(np.float64)
    fps = float(np.asarray(data["fps"]))
    frames = len(rotations)
    if frames == 0:
        raise MocapError(f"{path}: clip has no frames")
    joints = len(names)
    if rotations.shape != (frames, joints, 4) or root_translation.shape != (frames, 3) \
            or parents.shape != (joints,) or offsets.shape != (joints, 3):
        raise MocapError(f"{path}: inconsistent shapes: rotation {rotations.shape}, root_translation "
                         f"{root_translation.shape}, {joints} node names, local_translation {offsets.shape}")
    if data.get("is_local") is False:
        raise MocapError(f"{path}: rotations are global (is_local is False); expected local rotations")
    if any(parent >= j for j, parent in enumerate(parents)):
        raise MocapError(f"{path}: skeleton_tree lists a joint before its parent")
    if not fps > 0:
        raise MocapError(f"{path}: fps {fps} must be positive")
    rotations /= norms   # stored as float32: renormalise for slerp
    translations = np.broadcast_to(offsets, (frames, joints, 3)).copy()
    root = int(np.flatnonzero(parents < 0)[0])
    translations[:, root] = root_translation
    return Motion(names, parents, offsets, rotations, translations, fps, unit_m=1.0, up_axis="z")

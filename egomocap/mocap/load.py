"""Public entry points: find mocap files, load one as a 15-joint world-frame :class:`Clip`.

Pipeline of :func:`load_clip`: read the file into a :class:`~egomocap.mocap.kinematics.Motion`
(BVH, ASF/AMC or AMP npy); pick the joint map (given, or detected from the joint names); apply the
set's corrections (``rigs/sets.yaml``: its true rate, frames that open the file but are no
capture); resample the local rotations (slerp) and translations (linear) to the output rate;
forward kinematics; scale to metres and turn into the world convention (z up, right-handed,
REP-103); place the 15 joints and the head.

Units and up axis, when neither the format nor the map fixes them (BVH):
- Unit: the one of 1 m, 1 cm, 1 inch, 1 mm and the Acclaim unit (1/0.45 inch) that makes the figure's size closest to a person's.
  The size is the length of the bone chain from the head joint down to the ankles (sum of OFFSET
  lengths, so any pose works: some rigs' all-zero pose is not upright), compared with
  :data:`~egomocap.mocap.kinematics.TYPICAL_HEAD_TO_ANKLE_M` (that chain of a 1.7 m adult) on a log scale.
- Up: the file axis along which head minus ankles is largest (median over frames). Y up becomes
  z up by (x, y, z) -> (x, -z, y), a +90 degree rotation about x.

Head frame (``Clip.head_rotation``, columns forward, left, up in world): with R_h(t) the head
joint's global rotation, head_rotation(t) = R_h(t) @ H, where H is constant per clip. H is the
map's ``head_axes`` when given; otherwise H = R_h(rest)^T @ B_rest, B_rest being the body frame
of the all-zero (bind) pose: up = world up, left = horizontal part of L_shoulder - R_shoulder,
forward = left x up.
"""

import re
from pathlib import Path

import numpy as np

from ego_msgs_py.transforms import heading_frame

from .amp import is_amp_motion, read_amp
from .automap import AUTOMATIC_RIG, AutomaticMapError, automatic_map
from .asfamc import read_asf_amc
from .bvh import read_bvh
from .clip import Clip, MocapError
from .kinematics import chain_length, unit_for_chain
from .rigs import TARGETS, builtin_map, check_map, detect_rig, load_map, set_override

OUTPUT_FPS = 25.0
UP_TO_WORLD = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
}
# Files in the supported formats that are not clips: the AMP humanoid rest pose (1 frame) and
# the acRNN rig template (the first 3 frames of salsa/01.bvh, written at 30 fps).
NOT_CLIPS = {"amp_humanoid_tpose.npy", "standard.bvh"}
SUFFIXES = (".bvh", ".amc", ".npy")


def find_asf(amc_path):
    """The ASF of an AMC: ``<subject>.asf`` beside it (CMU naming), else the only .asf there."""
    amc_path = Path(amc_path)
    if not amc_path.is_file():
        raise MocapError(f"{amc_path}: cannot read: no such file")
    subject = amc_path.stem.split("_")[0]
    named = amc_path.with_name(f"{subject}.asf")
    if named.is_file():
        return named
    candidates = sorted(p for p in amc_path.parent.iterdir() if p.suffix.lower() == ".asf")
    if len(candidates) == 1:
        return candidates[0]
    found = f"{len(candidates)} .asf files and none named {named.name}" if candidates else "none"
    raise MocapError(f"{amc_path}: no ASF skeleton found for this AMC ({found} in {amc_path.parent})")


def find_mocap_files(paths):
    """Mocap clips in ``paths`` (files, or folders searched recursively), sorted.

    Picks ``*.bvh``, ``*.amc`` (checking each has its ASF) and AMP motion ``*.npy``; skips
    :data:`NOT_CLIPS` and numpy files that are not AMP motions.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    found = set()
    for path in map(Path, paths):
        if path.is_dir():
            candidates = (p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in SUFFIXES)
        elif path.is_file():
            candidates = [path]
        else:
            raise MocapError(f"{path}: no such file or folder")
        for candidate in candidates:
            suffix = candidate.suffix.lower()
            if candidate.name in NOT_CLIPS or (suffix == ".npy" and not is_amp_motion(candidate)):
                continue
            if suffix not in SUFFIXES:
                raise MocapError(f"{candidate}: unsupported file type '{candidate.suffix}' "
                                 f"(supported: {', '.join(SUFFIXES)})")
            if suffix == ".amc":
                find_asf(candidate)
            found.add(candidate)
    return sorted(found)


def read_motion(path):
    """Read any supported file into a Motion (file units and axes, the file's or format's rate)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return read_bvh(path)
    if suffix == ".amc":
        return read_asf_amc(find_asf(path), path)
    if suffix == ".npy":
        return read_amp(path)
    raise MocapError(f"{path}: unsupported file type '{path.suffix}' (supported: {', '.join(SUFFIXES)})")


def _safe(text):
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_")


def clip_identity(path):
    """(name, subject, set) from the file's place: name "<set>_<subject>_<trial>", subject the
    performer, set the folder of the source set.

    - ``<set>/subjects/<subject>/<subject>_<trial>.*`` (CMU layouts): the CMU subject number.
    - ``<set>/amp_humanoid_<trial>.npy``: name "<set>_<trial>", subject "amp" (the AMP clips do not
      say which CMU performer they come from).
    - ``<set>/<group>/<trial>.*`` otherwise: the folder, e.g. "salsa" (acRNN), the CMU subject
      number (cmu_bvh_daz/08/08_01.bvh) or the HDM05 actor (hdm05_cuts/bd/HDM_bd_*.amc).

    A trial that repeats the subject ("08_01" of subject 08) loses that prefix.
    """
    path = Path(path).resolve()
    folders = path.parent.parts
    if "subjects" in folders[:-1]:
        at = len(folders) - 1 - folders[::-1].index("subjects")
        set_name, subject = folders[at - 1], folders[at + 1]
        parts = (subject, path.stem.removeprefix(f"{subject}_"))
    elif path.suffix.lower() == ".npy":
        set_name, subject = folders[-1], "amp"
        parts = (path.stem.removeprefix("amp_humanoid_"),)
    else:
        set_name, subject = folders[-2], folders[-1]
        parts = (subject, path.stem.removeprefix(f"{subject}_"))
    return "_".join(_safe(part) for part in (set_name, *parts)), _safe(subject), set_name


def detect_unit(motion, joint_map, path):
    """Metres per file unit: the candidate making the head-ankle chain closest to a person's."""
    index = {name: i for i, name in enumerate(motion.joint_names)}
    head = index[joint_map.joints["head"].joint]
    return unit_for_chain(np.mean([chain_length(motion, head, index[joint_map.joints[ankle].joint])
                                   for ankle in ("R_ankle", "L_ankle")]), path)


def detect_up_axis(head, ankles, path):
    """"y" or "z": the file axis along which head minus ankles (frames, 3) mostly points."""
    median = np.median(head - ankles, axis=0)
    axis = int(np.argmax(np.abs(median)))
    if axis == 0 or median[axis] <= 0:
        raise MocapError(f"{path}: cannot tell the up axis: head minus ankles is "
                         f"{np.round(median, 3).tolist()} (file axes); set up_axis: y|z in a map file")
    return "xyz"[axis]


def _entry_points(entry, index, global_rotations, positions, offset_scale):
    """Positions (T, 3) of a map entry: weighted joints plus the offset in the joint's frame."""
    point = sum(weight * positions[:, index[name]] for name, weight in entry.weights.items())
    offset = np.asarray(entry.offset) * offset_scale
    return point + global_rotations[:, index[entry.frame_joint]] @ offset


def _body_frame(left_minus_right, path):
    """B: columns forward, left, up (world); left is the horizontal part of the shoulder line."""
    frame = heading_frame(left_minus_right)
    if not frame[2, 2]:
        raise MocapError(f"{path}: the rest pose's shoulder line is vertical, so it gives no body frame; "
                         "give head_axes in a map file")
    return frame


def find_joint_map(motion, path, rig=None, map_file=None):
    """(JointMap, the rig's joint names as it uses them, notes on its placements) for a motion:
    ``map_file``'s, the built-in map ``rig`` (``"automatic"``: :mod:`.automap`'s), else the
    first built-in map that fits the names, else the automatic map; MocapError when none does."""
    if map_file:
        joint_map = load_map(map_file)
        return joint_map, check_map(joint_map, motion.joint_names, path), []
    if rig == AUTOMATIC_RIG:
        joint_map, notes = automatic_map(motion, path)
        return joint_map, list(motion.joint_names), notes
    if rig:
        joint_map = builtin_map(rig)
        return joint_map, check_map(joint_map, motion.joint_names, path), []
    try:
        joint_map, names = detect_rig(motion.joint_names, path)
        return joint_map, names, []
    except MocapError as unknown:
        try:
            joint_map, notes = automatic_map(motion, path)
        except AutomaticMapError as failed:
            raise MocapError(f"{unknown}; the automatic joint map found none: {failed.reason}") from None
    return joint_map, list(motion.joint_names), notes


def load_clip(path, rig=None, map_file=None, fps=OUTPUT_FPS):
    """Load one mocap file as a :class:`Clip` of 15 world joints and the head, at ``fps``.

    ``rig`` names a built-in joint map (or ``"automatic"``); ``map_file`` is a YAML/JSON map for
    other rigs; with neither, :func:`find_joint_map` chooses.
    """
    path = Path(path)
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    motion = read_motion(path)
    joint_map, motion.joint_names, _ = find_joint_map(motion, path, rig, map_file)
    corrections = set_override(path)
    # a map's rate wins over the set's correction, which wins over the file's
    motion.fps = float(joint_map.fps or corrections.get("fps_override") or motion.fps)
    lead_in = corrections.get("lead_in_frames", 0)
    if lead_in >= motion.frames:
        raise MocapError(f"{path}: clip has {motion.frames} frames, no more than its set's lead-in of {lead_in}")
    motion = motion.from_frame(lead_in)
    if joint_map.position_channels == "relative" and motion.position_channels is not None:
        motion.translations = motion.translations + motion.offsets * motion.position_channels
    unit_m = joint_map.unit_m or motion.unit_m or detect_unit(motion, joint_map, path)

    resampled = motion.resample(fps)
    global_rotations, positions = resampled.forward_kinematics()
    index = {name: i for i, name in enumerate(motion.joint_names)}
    points = {target: _entry_points(entry, index, global_rotations, positions, 1.0 / unit_m)
              for target, entry in joint_map.joints.items()}
    up_axis = joint_map.up_axis or motion.up_axis or detect_up_axis(
        points["head"], (points["R_ankle"] + points["L_ankle"]) / 2, path)
    to_world = UP_TO_WORLD[up_axis]

    joints = np.stack([points[target] for target in TARGETS[:-1]], axis=1) * unit_m @ to_world.T
    head_position = points["head"] * unit_m @ to_world.T
    head_global = to_world @ global_rotations[:, index[joint_map.joints["head"].joint]]
    if joint_map.head_axes is not None:
        head_axes = joint_map.head_axes
    else:
        rest_rotations, rest_positions = motion.rest_pose()
        rest = {target: _entry_points(joint_map.joints[target], index, rest_rotations[None],
                                      rest_positions[None], 1.0 / unit_m)[0] @ to_world.T
                for target in ("L_shoulder", "R_shoulder")}
        body = _body_frame(rest["L_shoulder"] - rest["R_shoulder"], path)
        head_axes = (to_world @ rest_rotations[index[joint_map.joints["head"].joint]]).T @ body
    name, subject, set_name = clip_identity(path)
    return Clip(name=name, subject=subject, source_set=set_name, source=str(path), rig=joint_map.rig,
                source_fps=motion.fps, fps=float(fps), joints=joints, head_position=head_position,
                head_rotation=head_global @ head_axes)

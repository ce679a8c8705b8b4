"""Joint maps from a rig's joints to the 15 Mo2Cap2 joints plus ``head``; rig detection.

A map (YAML or JSON; the built-ins are ``rigs/<rig>.yaml``) has:

    rig: my_rig                  # name recorded in Clip.rig
    unit_m: 0.01                 # optional: metres per file unit (else the format's or detected)
    up_axis: y                   # optional: y or z (else the format's or detected)
    fps: 60                      # optional: source frame rate, overrides the file's
    position_channels: relative  # optional, BVH: position channels are added to the OFFSET
                                 # (default "absolute": they replace it)
    head_axes:                   # optional: the head's forward/left/up in the head joint's local
      forward: [0, 0, 1]         # frame, for rigs whose all-zero pose is not a bind pose
      left: [1, 0, 0]
      up: [0, 1, 0]
    joints:                      # all of Neck ... L_foot and head, each one of:
      Neck: neck                 #   a joint name (BVH End Sites are "<joint>_end")
      R_foot: {joint: rFoot, offset: [0.0, -0.05, 0.13]}   # + fixed offset in metres, joint's frame
      Neck: {joint: neck0, frame: chest, offset: [0, 0.09, 0]}  # the offset in another joint's frame
      L_hip: {blend: {a: 0.5, b: 0.5}}                     # weighted mean of joints (sum 1)

``head`` is the base of the skull (top of the neck), where the camera is mounted; it must name a
joint (maybe with an offset) because its rotation gives the head frame.
"""

import json
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np
import yaml

from ego_msgs_py.skeleton import JOINT_NAMES

from .clip import MocapError

TARGETS = JOINT_NAMES + ("head",)
RIGS_DIR = Path(__file__).with_name("rigs")
# Detection tries these in order; the first whose joint names are all present wins.
BUILTIN_RIGS = ("cmu_asf", "character_creator", "daz_cgspeed", "amp_humanoid", "mixamo")
_KEYS = {"rig", "unit_m", "up_axis", "fps", "position_channels", "head_axes", "joints"}


@dataclass(frozen=True)
class JointEntry:
    """A target point: the weighted sum of joint positions, plus ``offset`` turned by the global
    rotation of :attr:`frame_joint`."""

    weights: dict                # joint name -> weight (one joint with weight 1 unless a blend)
    offset: tuple = (0.0, 0.0, 0.0)  # metres, in the frame joint's local frame
    frame: str | None = None     # the joint whose frame the offset is in (default: the joint)

    @property
    def joint(self):
        """The (first) joint of the entry."""
        return next(iter(self.weights))

    @property
    def frame_joint(self):
        """The joint whose rotation turns the offset."""
        return self.frame or self.joint

    @property
    def names(self):
        return list(self.weights) + ([self.frame] if self.frame else [])


@dataclass(frozen=True)
class JointMap:
    """A parsed map file; None settings are left to the format or to detection."""

    rig: str
    joints: dict                 # target name -> JointEntry
    source: str                  # the map file, for messages
    unit_m: float | None = None
    up_axis: str | None = None
    fps: float | None = None
    position_channels: str = "absolute"
    head_axes: np.ndarray | None = field(default=None, compare=False)  # (3, 3) columns forward, left, up

    def missing_joints(self, rig_joints):
        """Targets whose entries name joints absent from ``rig_joints``: {target: [missing names]}."""
        present = set(rig_joints)
        return {target: [n for n in entry.names if n not in present]
                for target, entry in self.joints.items() if any(n not in present for n in entry.names)}


def _entry(source, target, value):
    where = f"{source}: joints.{target}"
    if isinstance(value, str):
        return JointEntry({value: 1.0})
    if not isinstance(value, dict):
        raise MocapError(f"{where}: expected a joint name, {{joint, offset, frame}} or {{blend}}, got {value!r}")
    if "blend" in value:
        weights = value["blend"]
        if set(value) != {"blend"} or not isinstance(weights, dict) or not weights:
            raise MocapError(f"{where}: blend must be the only key and map joint names to weights")
        try:
            weights = {str(name): float(w) for name, w in weights.items()}
        except (TypeError, ValueError):
            raise MocapError(f"{where}: blend weights must be numbers") from None
        if abs(sum(weights.values()) - 1) > 1e-6:
            raise MocapError(f"{where}: blend weights sum to {sum(weights.values()):g}, not 1")
        return JointEntry(weights)
    if "joint" in value and set(value) <= {"joint", "offset", "frame"} and isinstance(value["joint"], str):
        if not isinstance(value.get("frame", ""), str):
            raise MocapError(f"{where}: frame must name a joint, got {value['frame']!r}")
        offset = value.get("offset", (0.0, 0.0, 0.0))
        try:
            offset = tuple(float(v) for v in offset)
        except (TypeError, ValueError):
            offset = ()
        if len(offset) != 3:
            raise MocapError(f"{where}: offset must be three numbers (metres), got {value.get('offset')!r}")
        return JointEntry({value["joint"]: 1.0}, offset, value.get("frame"))
    raise MocapError(f"{where}: expected a joint name, {{joint, offset, frame}} or {{blend}}, got {value!r}")


def _head_axes(source, value):
    if not isinstance(value, dict) or set(value) != {"forward", "left", "up"}:
        raise MocapError(f"{source}: head_axes needs forward, left and up vectors")
    try:
        axes = np.array([[float(v) for v in value[k]] for k in ("forward", "left", "up")]).T
    except (TypeError, ValueError):
        axes = np.zeros((0, 0))
    if axes.shape != (3, 3) or not np.allclose(axes.T @ axes, np.eye(3), atol=1e-6) \
            or np.linalg.det(axes) < 0:
        raise MocapError(f"{source}: head_axes forward, left, up must be orthonormal and right-handed")
    return axes


def parse_map(data, source):
    """A JointMap from the parsed YAML/JSON ``data``; errors name ``source``."""
    if not isinstance(data, dict):
        raise MocapError(f"{source}: a joint map must be a mapping with rig and joints")
    unknown = set(data) - _KEYS
    if unknown:
        raise MocapError(f"{source}: unknown key(s) {', '.join(sorted(unknown))}; allowed: {', '.join(sorted(_KEYS))}")
    if not isinstance(data.get("rig"), str) or not data["rig"]:
        raise MocapError(f"{source}: 'rig' (the rig's name) is missing")
    joints = data.get("joints")
    if not isinstance(joints, dict):
        raise MocapError(f"{source}: 'joints' must map {', '.join(TARGETS)} to rig joints")
    missing = [t for t in TARGETS if t not in joints]
    extra = [t for t in joints if t not in TARGETS]
    if missing or extra:
        raise MocapError(f"{source}: joints must map exactly {', '.join(TARGETS)}"
                         + (f"; missing {', '.join(missing)}" if missing else "")
                         + (f"; unknown {', '.join(map(str, extra))}" if extra else ""))
    entries = {target: _entry(source, target, joints[target]) for target in TARGETS}
    if len(entries["head"].weights) != 1:
        raise MocapError(f"{source}: joints.head must name one joint (its rotation gives the head frame)")
    unit_m = data.get("unit_m")
    if unit_m is not None and not (isinstance(unit_m, (int, float)) and unit_m > 0):
        raise MocapError(f"{source}: unit_m must be a positive number of metres, got {unit_m!r}")
    up_axis = data.get("up_axis")
    if up_axis is not None and up_axis not in ("y", "z"):
        raise MocapError(f"{source}: up_axis must be y or z, got {up_axis!r}")
    fps = data.get("fps")
    if fps is not None and not (isinstance(fps, (int, float)) and fps > 0):
        raise MocapError(f"{source}: fps must be a positive number, got {fps!r}")
    position_channels = data.get("position_channels", "absolute")
    if position_channels not in ("absolute", "relative"):
        raise MocapError(f"{source}: position_channels must be absolute or relative, got {position_channels!r}")
    head_axes = _head_axes(source, data["head_axes"]) if "head_axes" in data else None
    return JointMap(data["rig"], entries, str(source), None if unit_m is None else float(unit_m), up_axis,
                    None if fps is None else float(fps), position_channels, head_axes)


def load_map(path):
    """Read a joint map file (YAML, or JSON by its .json extension)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise MocapError(f"{path}: cannot read the joint map: {error.strerror or error}") from error
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as error:
        raise MocapError(f"{path}: joint map is not valid {'JSON' if path.suffix.lower() == '.json' else 'YAML'}: "
                         f"{error}") from error
    return parse_map(data, path)


@cache
def builtin_map(rig):
    """The built-in map of ``rig`` (one of BUILTIN_RIGS)."""
    if rig not in BUILTIN_RIGS:
        raise MocapError(f"unknown built-in rig '{rig}'; built-in rigs: {', '.join(BUILTIN_RIGS)}")
    return load_map(RIGS_DIR / f"{rig}.yaml")


def _without_namespaces(rig_joints):
    """Names with any "namespace:" prefix dropped ("mixamorig:Hips" -> "Hips"), if still unique."""
    stripped = [name.rsplit(":", 1)[-1] for name in rig_joints]
    return stripped if len(set(stripped)) == len(stripped) else list(rig_joints)


def _fitting_names(joint_map, rig_joints):
    """The rig's joint names as the map can use them (as they are, else without namespaces)."""
    for names in (list(rig_joints), _without_namespaces(rig_joints)):
        if not joint_map.missing_joints(names):
            return names
    return None


def check_map(joint_map, rig_joints, path):
    """The rig's joint names as ``joint_map`` uses them; raise if it names a joint the rig lacks."""
    names = _fitting_names(joint_map, rig_joints)
    if names is None:
        missing = joint_map.missing_joints(rig_joints)
        lacking = sorted({name for names in missing.values() for name in names})
        raise MocapError(f"{path}: joint map {joint_map.source} names joint(s) the rig lacks: "
                         f"{', '.join(lacking)} (for {', '.join(missing)})")
    return names


def detect_rig(rig_joints, path):
    """The first built-in map that fits the joint names (namespaces such as "mixamorig:" ignored)
    and the names as it uses them; else a MocapError that lists the rig's joints and the targets
    the nearest built-in map cannot place."""
    maps = [builtin_map(rig) for rig in BUILTIN_RIGS]
    for joint_map in maps:
        names = _fitting_names(joint_map, rig_joints)
        if names is not None:
            return joint_map, names
    stripped = _without_namespaces(rig_joints)
    nearest = min(maps, key=lambda m: len(m.missing_joints(stripped)))
    unmapped = [t for t in TARGETS if t in nearest.missing_joints(stripped)]
    if len(unmapped) == len(TARGETS):
        unmapped_text = ", ".join(TARGETS)
    else:
        unmapped_text = f"{', '.join(unmapped)} (the nearest built-in map, {nearest.rig}, places the rest)"
    raise MocapError(f"{path}: unknown rig: no built-in joint map fits its {len(rig_joints)} joints "
                     f"({', '.join(rig_joints)}); pass a map file (--joint-map) mapping {unmapped_text}")


SET_SETTINGS = {"fps_override", "lead_in_frames", "exclude"}


@cache
def set_overrides():
    """Per-set corrections from rigs/sets.yaml: {path parts (tuple of names): settings}."""
    source = RIGS_DIR / "sets.yaml"
    data = yaml.safe_load(source.read_text()) or {}
    for key, settings in data.items():
        unknown = set(settings) - SET_SETTINGS
        if unknown:
            raise MocapError(f"{source}: {key}: unknown setting(s) {', '.join(sorted(unknown))}; "
                             f"allowed: {', '.join(sorted(SET_SETTINGS))}")
    return {tuple(Path(key).parts): value for key, value in data.items()}


def _contains_run(parts, key):
    return any(parts[start:start + len(key)] == key for start in range(len(parts) - len(key) + 1))


def set_override(path):
    """The corrections that apply to the file at ``path``: those of the longest key whose folders
    (or folders and file name) appear in a row in its path."""
    parts = Path(path).resolve().parts
    matches = [(len(key), value) for key, value in set_overrides().items() if _contains_run(parts, key)]
    return max(matches, key=lambda match: match[0])[1] if matches else {}

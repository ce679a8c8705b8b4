"""Acclaim ASF (skeleton) + AMC (motion) reader, as in the CMU motion-capture database.

Conventions (Acclaim format as CMU writes it):
- Units: ``:units length L`` means one file unit is 1/L inch (CMU: ``length 0.45`` -> 0.05644 m);
  ``angle deg|rad`` (an AMC's ``:DEGREES`` / ``:RADIANS`` wins for its values). Root
  translation is in the length unit. The axes are Y up.
- Each bone has a rest ``direction`` (unit vector in the global rest frame), a ``length`` and an
  ``axis ax ay az ORDER`` (angles about x, y, z): the bone's local frame C. ORDER lists the
  rotations in the order they act on a vector, so XYZ gives C = Rz(az) @ Ry(ay) @ Rx(ax); the
  motion rotation M is built the same way from the AMC values, which come in the order of the
  bone's ``dof`` line (rx rz: M = Rz @ Rx). The bone's rotation
  relative to its parent is L = C @ M @ C^-1, its global rotation the product of L down the
  hierarchy, and its end = start + G @ direction * length.
- ``:root`` gives the channel ``order`` of the root's AMC line and the ``axis`` order of its
  rotation (its C comes from ``orientation``).
- AMC files carry no frame rate. CMU captured subjects 01 and 02 (and most of the database) at
  120 fps, so :data:`AMC_FPS` is 120; a joint map's ``fps`` overrides it.

The result is a :class:`Motion` with one joint per bone at the bone's start point (named after the
bone) plus a leaf ``"<bone>_end"`` at every bone's end point, so joint maps can name either.
"""

import numpy as np

from ego_msgs_py.transforms import matrix_to_quaternion

from .clip import MocapError
from .kinematics import Motion, euler_matrix

AMC_FPS = 120.0
INCH_M = 0.0254
_ROTATION_DOFS = {"rx": "x", "ry": "y", "rz": "z"}
_TRANSLATION_DOFS = {"tx": 0, "ty": 1, "tz": 2}


class _Bone:
    def __init__(self, name):
        self.name = name
        self.direction = np.zeros(3)
        self.length = 0.0
        self.axis_angles = np.zeros(3)
        self.axis_order = "XYZ"
        self.dofs = []
        self.channels = []   # the root's: order of its AMC values (TX TY TZ RX RY RZ)
        self.children = []


def _read_lines(path):
    try:
        text = path.read_text(encoding="latin-1")
    except OSError as error:
        raise MocapError(f"{path}: cannot read: {error.strerror or error}") from error
    return text.splitlines()


def _acclaim_rotation(angles, order):
    """Rotations listed in the order they act (Acclaim): order "XYZ" -> Rz @ Ry @ Rx."""
    return euler_matrix(angles[..., ::-1], order[::-1])


def _axis_frame(angles_xyz, order):
    """C of an ``axis ax ay az ORDER`` line (or the root's orientation): x, y, z angles applied in ORDER."""
    return _acclaim_rotation(np.array([angles_xyz["XYZ".index(axis)] for axis in order]), order)


def _numbers(path, number, tokens, count, what):
    try:
        values = [float(token) for token in tokens[:count]]
    except ValueError:
        raise MocapError(f"{path}: line {number}: {what} has a value that is not a number") from None
    if len(values) != count:
        raise MocapError(f"{path}: line {number}: {what} needs {count} values, has {len(values)}")
    return np.array(values)


def read_asf(path):
    """Skeleton of an ASF file: root (channel order, rotation order, orientation), bones, unit."""
    root = _Bone("root")
    root.channels = ["TX", "TY", "TZ", "RX", "RY", "RZ"]
    bones = {"root": root}
    length_scale, angle_unit = 1.0, "deg"
    section, bone, hierarchy = None, None, []
    for number, line in enumerate(_read_lines(path), 1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        keyword = tokens[0].lower()
        if keyword.startswith(":"):
            section = keyword
            continue
        if section == ":units":
            if keyword == "length":
                length_scale = float(_numbers(path, number, tokens[1:], 1, "length")[0])
            elif keyword == "angle":
                angle_unit = tokens[1].lower() if len(tokens) > 1 else "deg"
        elif section == ":root":
            if keyword == "order":
                root.channels = [token.upper() for token in tokens[1:]]
            elif keyword == "axis" and len(tokens) > 1:
                root.axis_order = tokens[1].upper()
            elif keyword == "orientation":
                root.axis_angles = _numbers(path, number, tokens[1:], 3, "root orientation")
        elif section == ":bonedata":
            if keyword == "begin":
                bone = _Bone(None)
            elif keyword == "end" and bone is not None:
                if not bone.name:
                    raise MocapError(f"{path}: line {number}: bone without a name")
                bones[bone.name] = bone
                bone = None
            elif bone is None:
                continue
            elif keyword == "name" and len(tokens) > 1:
                bone.name = tokens[1]
            elif keyword == "direction":
                bone.direction = _numbers(path, number, tokens[1:], 3, f"direction of {bone.name}")
            elif keyword == "length":
                bone.length = float(_numbers(path, number, tokens[1:], 1, f"length of {bone.name}")[0])
            elif keyword == "axis":
                bone.axis_angles = _numbers(path, number, tokens[1:], 3, f"axis of {bone.name}")
                bone.axis_order = tokens[4].upper() if len(tokens) > 4 else "XYZ"
            elif keyword == "dof":
                bone.dofs = [token.lower() for token in tokens[1:]]
                unknown = [d for d in bone.dofs if d not in _ROTATION_DOFS and d not in _TRANSLATION_DOFS and d != "l"]
                if unknown:
                    raise MocapError(f"{path}: line {number}: unknown dof '{unknown[0]}' of bone '{bone.name}'")
        elif section == ":hierarchy" and keyword not in ("begin", "end"):
            hierarchy.append((number, tokens))
    for bone in bones.values():
        if sorted(bone.axis_order) != ["X", "Y", "Z"]:
            raise MocapError(f"{path}: axis order '{bone.axis_order}' of '{bone.name}' is not an order of X, Y, Z")
    for number, (parent, *children) in hierarchy:
        for name in [parent, *children]:
            if name not in bones:
                raise MocapError(f"{path}: line {number}: hierarchy names bone '{name}' that :bonedata lacks")
        bones[parent].children.extend(children)
    if length_scale <= 0:
        raise MocapError(f"{path}: :units length {length_scale} must be positive")
    if angle_unit not in ("deg", "rad"):
        raise MocapError(f"{path}: :units angle '{angle_unit}' is neither deg nor rad")
    return bones, INCH_M / length_scale, angle_unit


def _read_amc(path, bones):
    """The frame count, the AMC values per bone ({bone: (frames, dofs)}, frames in file order) and
    the angle unit the AMC declares (":DEGREES" / ":RADIANS"; None if it does not)."""
    angle_unit = None
    columns = {name: len(bone.channels if name == "root" else bone.dofs) for name, bone in bones.items()}
    rows = {name: [] for name in bones}
    frame_numbers, frame = [], None
    for number, line in enumerate(_read_lines(path), 1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        if tokens[0].startswith(":"):
            angle_unit = {":DEGREES": "deg", ":RADIANS": "rad"}.get(tokens[0].upper(), angle_unit)
            continue
        if len(tokens) == 1 and tokens[0].isdigit():
            frame = int(tokens[0])
            frame_numbers.append(frame)
            continue
        name = tokens[0]
        if frame is None:
            raise MocapError(f"{path}: line {number}: bone values before the first frame number")
        if name not in bones:
            raise MocapError(f"{path}: line {number}: bone '{name}' (frame {frame}) is not in the ASF")
        if len(tokens) - 1 != columns[name]:
            raise MocapError(f"{path}: line {number}: bone '{name}' (frame {frame}) has {len(tokens) - 1} "
                             f"values, the ASF gives it {columns[name]}")
        rows[name].append((len(frame_numbers) - 1, tokens[1:]))
    if not frame_numbers:
        raise MocapError(f"{path}: clip has no frames")
    values = {}
    for name, bone_rows in rows.items():
        if columns[name] == 0:
            continue
        data = np.full((len(frame_numbers), columns[name]), np.nan)
        if bone_rows:
            indices = np.array([index for index, _ in bone_rows])
            try:
                data[indices] = np.array([tokens for _, tokens in bone_rows], dtype=np.float64)
            except ValueError:
                raise MocapError(f"{path}: values of bone '{name}' are not all numbers") from None
        missing = np.flatnonzero(np.isnan(data).any(axis=1))
        if len(missing):
            raise MocapError(f"{path}: frame {frame_numbers[missing[0]]} has no values for bone '{name}'")
        values[name] = data
    return len(frame_numbers), values, angle_unit


def read_asf_amc(asf_path, amc_path, fps=AMC_FPS):
    """Read an ASF skeleton and an AMC motion into a :class:`Motion` (ASF units, Y up)."""
    bones, unit_m, asf_angle_unit = read_asf(asf_path)
    frames, values, amc_angle_unit = _read_amc(amc_path, bones)
    asf_radians = np.radians if asf_angle_unit == "deg" else np.asarray
    amc_radians = np.radians if (amc_angle_unit or asf_angle_unit) == "deg" else np.asarray

    names, parents, offsets, local_rotations, translations = [], [], [], [], []

    def add_joint(name, parent, offset, rotation, translation):
        names.append(name)
        parents.append(parent)
        offsets.append(offset)
        local_rotations.append(rotation)
        translations.append(translation)
        return len(names) - 1

    identity = np.broadcast_to(np.eye(3), (frames, 3, 3))
    root = bones["root"]
    root_values = values.get("root", np.zeros((frames, 0)))
    root_position = np.zeros((frames, 3))
    root_angles = np.zeros((frames, 3))
    for column, channel in enumerate(root.channels):
        if channel in ("TX", "TY", "TZ"):
            root_position[:, "XYZ".index(channel[1])] = root_values[:, column]
        elif channel in ("RX", "RY", "RZ"):
            root_angles[:, root.axis_order.index(channel[1])] = amc_radians(root_values[:, column])
        else:
            raise MocapError(f"{asf_path}: unknown root channel '{channel}'")
    root_axis = _axis_frame(asf_radians(root.axis_angles), root.axis_order)
    root_rotation = root_axis @ _acclaim_rotation(root_angles, root.axis_order) @ root_axis.T
    root_index = add_joint("root", -1, np.zeros(3), root_rotation, root_position)

    # depth first from the root, so parents come before children as Motion needs; a child starts
    # at its parent's end, which translation dofs may move per frame
    stack = [(child, root_index, np.zeros(3), np.zeros((frames, 3))) for child in reversed(root.children)]
    while stack:
        name, parent, start_offset, start_translation = stack.pop()
        bone = bones[name]
        norm = np.linalg.norm(bone.direction)
        direction = bone.direction / norm if norm > 0 else bone.direction
        end_offset = direction * bone.length
        end_translation = np.broadcast_to(end_offset, (frames, 3)).copy()
        if bone.dofs:
            axis = _axis_frame(asf_radians(bone.axis_angles), bone.axis_order)
            bone_values = values[name]
            rotation_dofs = [dof for dof in bone.dofs if dof in _ROTATION_DOFS]
            angles = amc_radians(bone_values[:, [bone.dofs.index(d) for d in rotation_dofs]])
            motion = _acclaim_rotation(angles, "".join(_ROTATION_DOFS[d] for d in rotation_dofs))
            rotation = axis @ motion @ axis.T
            # translation dofs move the bone's end along the bone's own axes; l stretches it
            for dof, column in zip(bone.dofs, bone_values.T):
                if dof == "l":
                    end_translation += direction * column[:, None]
                elif dof in _TRANSLATION_DOFS:
                    end_translation += column[:, None] * axis[:, _TRANSLATION_DOFS[dof]]
        else:
            rotation = identity
        index = add_joint(name, parent, start_offset, rotation, start_translation)
        add_joint(f"{name}_end", index, end_offset, identity, end_translation)
        stack.extend((child, index, end_offset, end_translation) for child in reversed(bone.children))

    translations = np.stack(translations, axis=1)
    rotations = matrix_to_quaternion(np.stack(local_rotations, axis=1))
    return Motion(names, np.array(parents), np.array(offsets), rotations, translations, fps,
                  unit_m=unit_m, up_axis="y")

"""BVH (Biovision hierarchy) reader for any rig.

- Hierarchy: ROOT / JOINT blocks with OFFSET and CHANNELS; an ``End Site`` becomes a leaf joint
  named ``"<parent>_end"`` (joint maps use them for toe tips and head tops).
- Channels: any subset and order of X/Y/Zposition and X/Y/Zrotation on any joint. The rotation is
  the product of the rotation channels in the order they are listed: "Zrotation Xrotation
  Yrotation" is R = Rz @ Rx @ Ry acting on column vectors (intrinsic Z, then X, then Y). Angles
  are degrees. Position channels replace that component of the joint's OFFSET for the frame
  (a joint map may declare them relative instead: added to the OFFSET).
- "Frame Time" gives the source rate, snapped to the whole rate it was rounded from when within
  0.1% (0.016667 s -> 60 fps).
- BVH has no unit and no fixed up axis: the loader detects both from the figure (see
  :mod:`egomocap.mocap.load`) unless a joint map fixes them.
- Tabs, CRLF, blank lines and trailing whitespace are accepted.
"""

import re

import numpy as np

from ego_msgs_py.transforms import matrix_to_quaternion

from .clip import MocapError
from .kinematics import Motion, euler_matrix

_CHANNEL = re.compile(r"^([xyz])(position|rotation)$", re.IGNORECASE)
_FRAMES = re.compile(r"^\s*Frames\s*:\s*(\S+)\s*$", re.IGNORECASE)
_FRAME_TIME = re.compile(r"^\s*Frame\s+Time\s*:\s*(\S+)\s*$", re.IGNORECASE)


class _Joint:
    def __init__(self, name, parent):
        self.name, self.parent = name, parent
        self.offset = np.zeros(3)
        self.channels = []   # (axis, "position" | "rotation") in file order


def _read_text(path):
    try:
        data = path.read_bytes()
    except OSError as error:
        raise MocapError(f"{path}: cannot read: {error.strerror or error}") from error
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _parse_hierarchy(path, lines):
    """Joints in file order (parents first) and the index of the line after MOTION."""
    motion_index = next((i for i, line in enumerate(lines) if line.strip().upper() == "MOTION"), None)
    if motion_index is None:
        raise MocapError(f"{path}: not a BVH file: no MOTION section")
    tokens = [(token, number) for number, line in enumerate(lines[:motion_index], 1) for token in line.split()]
    joints, stack, position = [], [], 0

    def take(what):
        nonlocal position
        if position >= len(tokens):
            raise MocapError(f"{path}: line {motion_index + 1}: hierarchy ends before {what}")
        position += 1
        return tokens[position - 1]

    def take_numbers(count, what, joint_name):
        values = []
        for _ in range(count):
            token, number = take(what)
            try:
                values.append(float(token))
            except ValueError:
                raise MocapError(f"{path}: line {number}: {what} of '{joint_name}' has '{token}', "
                                 "not a number") from None
        return values

    if not tokens or tokens[0][0].upper() != "HIERARCHY":
        found = f"found '{tokens[0][0]}'" if tokens else "found nothing"
        raise MocapError(f"{path}: line {tokens[0][1] if tokens else 1}: not a BVH file (expected HIERARCHY, {found})")
    position = 1
    while position < len(tokens) or stack:
        token, number = take("the closing '}' of every joint")
        keyword = token.upper()
        if keyword in ("ROOT", "JOINT"):
            if (keyword == "ROOT") != (not stack):
                raise MocapError(f"{path}: line {number}: {token} {'inside' if stack else 'outside'} a joint")
            name, _ = take("a joint name")
            joint = _Joint(name, stack[-1] if stack else None)
            joints.append(joint)
            if take("'{'")[0] != "{":
                raise MocapError(f"{path}: line {number}: expected '{{' after {token} {name}")
            stack.append(joint)
        elif keyword == "END" and stack:
            take("Site")
            joint = _Joint(f"{stack[-1].name}_end", stack[-1])
            joints.append(joint)
            if take("'{'")[0] != "{":
                raise MocapError(f"{path}: line {number}: expected '{{' after End Site")
            stack.append(joint)
        elif keyword == "OFFSET" and stack:
            stack[-1].offset = np.array(take_numbers(3, "OFFSET", stack[-1].name))
        elif keyword == "CHANNELS" and stack:
            count_token, _ = take("a channel count")
            if not count_token.isdigit():
                raise MocapError(f"{path}: line {number}: CHANNELS count '{count_token}' of joint "
                                 f"'{stack[-1].name}' is not a number")
            for _ in range(int(count_token)):
                channel, channel_line = take(f"a channel of joint '{stack[-1].name}'")
                match = _CHANNEL.match(channel)
                if not match:
                    raise MocapError(f"{path}: line {channel_line}: unknown channel '{channel}' "
                                     f"on joint '{stack[-1].name}'")
                stack[-1].channels.append((match.group(1).lower(), match.group(2).lower()))
        elif keyword == "}" and stack:
            stack.pop()
        else:
            raise MocapError(f"{path}: line {number}: unexpected '{token}' in the hierarchy")
    return joints, motion_index + 1


def _parse_header_value(path, lines, index, pattern, what):
    while index < len(lines) and not lines[index].strip():
        index += 1
    match = pattern.match(lines[index]) if index < len(lines) else None
    if not match:
        raise MocapError(f"{path}: line {index + 1}: expected '{what}: <value>' after MOTION")
    try:
        return float(match.group(1)), index + 1
    except ValueError:
        raise MocapError(f"{path}: line {index + 1}: {what} '{match.group(1)}' is not a number") from None


def _parse_frames(path, lines, first_index, frame_count, channel_count):
    """The motion values (frames, channels); each frame is one line."""
    rows, numbers = [], []
    for index in range(first_index, len(lines)):
        values = lines[index].split()
        if values:
            rows.append(values)
            numbers.append(index + 1)
    if len(rows) < frame_count:
        last = f"the last frame line is {numbers[-1]}" if numbers else "there are no frame lines"
        raise MocapError(f"{path}: truncated: declares {frame_count} frames but has {len(rows)} ({last})")
    if len(rows) > frame_count:
        raise MocapError(f"{path}: line {numbers[frame_count]}: more frame lines than the {frame_count} declared")
    for frame, (values, number) in enumerate(zip(rows, numbers)):
        if len(values) != channel_count:
            truncated = " (truncated)" if len(values) < channel_count else ""
            raise MocapError(f"{path}: line {number} (frame {frame + 1} of {frame_count}) has "
                             f"{len(values)} values, expected {channel_count}{truncated}")
    try:
        return np.array(rows, dtype=np.float64).reshape(frame_count, channel_count)
    except ValueError as error:
        raise MocapError(f"{path}: motion data is not all numbers: {error}") from None


def read_bvh(path):
    """Read a BVH file into a :class:`Motion` (file units and axes; unit and up axis undetected)."""
    lines = _read_text(path).splitlines()
    joints, after_motion = _parse_hierarchy(path, lines)
    if not joints:
        raise MocapError(f"{path}: the hierarchy has no joints")
    frames, index = _parse_header_value(path, lines, after_motion, _FRAMES, "Frames")
    frame_time, index = _parse_header_value(path, lines, index, _FRAME_TIME, "Frame Time")
    if frames != int(frames) or frames < 0:
        raise MocapError(f"{path}: Frames '{frames}' is not a frame count")
    if frames == 0:
        raise MocapError(f"{path}: clip has no frames (Frames: 0)")
    if not frame_time > 0:
        raise MocapError(f"{path}: Frame Time {frame_time} must be positive")
    frames = int(frames)
    channel_count = sum(len(joint.channels) for joint in joints)
    values = _parse_frames(path, lines, index, frames, channel_count)

    index_of = {id(joint): i for i, joint in enumerate(joints)}
    parents = np.array([index_of[id(j.parent)] if j.parent else -1 for j in joints])
    offsets = np.array([joint.offset for joint in joints])
    rotations = np.broadcast_to(np.eye(3), (frames, len(joints), 3, 3)).copy()
    translations = np.broadcast_to(offsets, (frames, len(joints), 3)).copy()
    position_channels = np.zeros((len(joints), 3), dtype=bool)
    column = 0
    for j, joint in enumerate(joints):
        columns = np.arange(column, column + len(joint.channels))
        column += len(joint.channels)
        rotation_columns = [c for c, (_, kind) in zip(columns, joint.channels) if kind == "rotation"]
        if rotation_columns:
            axes = "".join(axis for axis, kind in joint.channels if kind == "rotation")
            rotations[:, j] = euler_matrix(np.radians(values[:, rotation_columns]), axes)
        for c, (axis, kind) in zip(columns, joint.channels):
            if kind == "position":
                translations[:, j, "xyz".index(axis)] = values[:, c]
                position_channels[j, "xyz".index(axis)] = True
    return Motion([joint.name for joint in joints], parents, offsets, matrix_to_quaternion(rotations),
                  translations, _frame_rate(frame_time), position_channels=position_channels)


def _frame_rate(frame_time):
    """1 / Frame Time, snapped to the whole rate it was rounded from (0.016667 s -> 60 fps)."""
    fps = 1.0 / frame_time
    return float(round(fps)) if abs(fps - round(fps)) < 1e-3 * fps else fps

"""A minimal BVH reader of our own for the round-trip tests: independent of egomocap.bags.export."""

import numpy as np

from ego_msgs_py.transforms import axis_rotation


def read_bvh(path):
    """A minimal BVH reader: {joint: world positions (T, 3)} by forward kinematics, and the frame time."""
    tokens = open(path).read().split()
    joints, stack, k = [], [], 1  # joints: (name, parent index, offset, channels)
    while tokens[k] != "MOTION":
        word = tokens[k]
        if word in ("ROOT", "JOINT"):
            joints.append([tokens[k + 1], stack[-1] if stack else None, None, []])
            stack.append(len(joints) - 1)
            k += 2
        elif word == "End":
            stack.append(None)
            k += 2
        elif word == "OFFSET":
            if stack[-1] is not None:
                joints[stack[-1]][2] = np.array([float(v) for v in tokens[k + 1:k + 4]])
            k += 4
        elif word == "CHANNELS":
            count = int(tokens[k + 1])
            joints[stack[-1]][3] = tokens[k + 2:k + 2 + count]
            k += 2 + count
        elif word == "}":
            stack.pop()
            k += 1
        else:
            k += 1
    frames, frame_time = int(tokens[k + 2]), float(tokens[k + 5])
    motion = np.array(tokens[k + 6:], dtype=float).reshape(frames, -1)
    positions, rotations, column = {}, {}, 0
    for name, parent, offset, channels in joints:
        values = motion[:, column:column + len(channels)]
        column += len(channels)
        translation = np.broadcast_to(offset, (frames, 3)).copy()
        local = np.broadcast_to(np.eye(3), (frames, 3, 3))
        for channel, value in zip(channels, values.T):
            if channel.endswith("position"):
                translation[:, "XYZ".index(channel[0])] += value
            else:
                local = local @ axis_rotation(channel[0], np.radians(value))
        if parent is None:
            positions[name], rotations[name] = translation, local
        else:
            parent_name = joints[parent][0]
            positions[name] = positions[parent_name] + np.einsum("tab,tb->ta", rotations[parent_name], translation)
            rotations[name] = rotations[parent_name] @ local
    return positions, frame_time


def bvh_to_ros(points_cm):
    """BVH points (..., 3) in centimetres, Y up -> the ROS world's metres, z up."""
    x, y, z = np.moveaxis(points_cm / 100.0, -1, 0)
    return np.stack([x, -z, y], axis=-1)

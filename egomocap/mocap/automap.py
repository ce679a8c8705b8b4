"""A joint map for a rig no built-in map fits, from its joint names, checked by its motion.

Names (:func:`name_role`): a namespace ("mixamorig:") and a rig prefix ("CC_Base_", "Bip01")
are dropped, the rest is split at separators, dots and case changes ("LeftUpLeg" -> left, up,
leg; "thigh.L" -> thigh, l) or at a side letter glued to a body word ("lfemur", "rShldr"). A
side token (Left/L/l, Right/R/r) gives the side; the other tokens, joined without digits, must be
one of a role's words (:data:`ROLE_WORDS`, in order of preference: "UpperArm" before "Shoulder",
which on Mixamo-style rigs is the clavicle). Helper bones (twist, share, roll, end points) and
the ASF hip joints ("lhipjoint", from the pelvis to the femur head) take no role. The neck is
the neck joint nearest the root; the head is the one joint named "head".

Placements where the rig lacks a joint follow the built-in map of the rig with the same gap, so
that a rig of that build gets what its built-in map gives (checked on every known rig):

- a neck chain that starts where both clavicle chains branch off (ASF's lowerneck, at the
  thorax's end, 0.5-7.5 cm below the shoulder joints): Neck is 0.09 m above that start, fixed
  to the chest (``cmu_asf``);
- no neck joint, the head joint being the neck's pivot at shoulder height: Neck is 0.28 m above
  the chest joint and the skull base 0.14 m above the head joint (``amp_humanoid``);
- no toe joint: the ankle's End Site (``daz_cgspeed``), else 0.13 m forward and 0.05 m down
  from the ankle (``amp_humanoid``).

These offsets point along the rest pose's body axes, turned into each joint's own frame.

Motion (:func:`automatic_map`): forward kinematics of up to :data:`CHECK_FRAMES` frames, in
metres, checks what names cannot: the chains run outward in the hierarchy (hip, knee, ankle,
toe; shoulder, elbow, wrist; neck, head), the legs hang below the hips, the shoulders sit beside
the neck, left and right bones match, the bone lengths are a person's, and the joints named left
are on the body's left as the feet (or, without feet, the knees' bend) show where its front is.
If the names and the geometry disagree, the rig is refused with the joints named: sides are
never swapped silently. The same motion settles what the rest pose cannot: whether the root's
position channels add to its OFFSET (the floor nearer height 0 decides), and, when the all-zero
pose is no bind pose (legs along the spine), the head's axes in its own frame.
"""

import re

import numpy as np

from ego_msgs_py.transforms import quaternion_to_matrix

from .clip import MocapError
from .kinematics import ancestors, chain_length, forward_kinematics, unit_for_chain
from .rigs import TARGETS, JointEntry, JointMap

AUTOMATIC_RIG = "automatic"
CHECK_FRAMES = 300
PREFIXES = re.compile(r"^(cc_base_|bip0*1[ _]|def[-_]|org[-_]|mixamorig[_]?)", re.IGNORECASE)
SIDE_TOKENS = {"l": "L", "left": "L", "r": "R", "right": "R"}
HELPER_TOKENS = {"twist", "share", "sharebone", "roll", "end", "nub", "site", "top", "helper", "bend", "ik", "pole",
                 "target", "ctrl"}
# Role words, most preferred first; a joint's joined body word must equal one of them.
ROLE_WORDS = {
    "hip": ("upleg", "upperleg", "thigh", "femur", "hip"),
    "knee": ("leg", "lowerleg", "knee", "shin", "tibia", "calf", "crus"),
    "ankle": ("ankle", "foot"),
    "toe": ("toebase", "ball", "toe", "toes"),
    "shoulder": ("upperarm", "arm", "humerus", "shldr", "shoulder"),
    "elbow": ("forearm", "lowerarm", "elbow", "radius", "ulna"),
    "wrist": ("wrist", "hand"),
}
SIDED_TARGETS = {"shoulder": "shoulder", "elbow": "elbow", "wrist": "wrist", "hip": "hip", "knee": "knee",
                 "ankle": "ankle", "toe": "foot"}
_WORD_ROLE = {word: role for role, words in ROLE_WORDS.items() for word in words}
# Plausible lengths (metres) of a person's bones, medians over the motion.
BONE_RANGES_M = {("shoulder", "elbow"): (0.15, 0.45), ("elbow", "wrist"): (0.12, 0.40),
                 ("hip", "knee"): (0.25, 0.65), ("knee", "ankle"): (0.25, 0.60), ("ankle", "toe"): (0.03, 0.30)}
# A first neck joint this near where both clavicle chains start is the chest's end, as ASF's
# lowerneck (measured: 0.0 cm in CMU and HDM05; Character Creator's neck 8.5 cm, cgspeed 4.8 cm).
NECK_AT_CLAVICLES_M = 0.01
PIVOT_ABOVE_SHOULDERS_M = 0.06  # a head joint at most this far above the shoulders is the neck's pivot
# Placements of the built-in maps for rigs that lack a joint (rest-pose body axes, metres).
ASF_NECK_ABOVE_CHAIN_START_M = 0.09     # cmu_asf.yaml
PIVOT_RIG_NECK_ABOVE_CHEST_M = 0.28     # amp_humanoid.yaml
PIVOT_RIG_SKULL_ABOVE_PIVOT_M = 0.14    # amp_humanoid.yaml
TOE_FROM_ANKLE_M = (0.13, -0.05)        # amp_humanoid.yaml: forward, up


def _tokens(name):
    """Lower-case word tokens of a joint name without namespace and rig prefix."""
    name = PREFIXES.sub("", name.rsplit(":", 1)[-1])
    words = []
    for part in re.split(r"[\s_.\-]+", name):
        words += re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+", part)
    return [w.lower() for w in words if w]


def name_role(name):
    """(side "L"/"R"/None, role or None, word) of a joint name: role is a key of ROLE_WORDS (sided
    names), "neck" or "head" (unsided), None for other joints and helper bones; word is the
    joined body word that gave it."""
    tokens = _tokens(name)
    side, body = None, []
    for token in tokens:
        if token in SIDE_TOKENS and side is None:
            side = SIDE_TOKENS[token]
        else:
            body.append(token)
    word = "".join(t for t in body if not t.isdigit())
    if side is None and word[:1] in ("l", "r") and word[1:] in _WORD_ROLE:  # "lfemur", "rhand"
        side, word = word[0].upper(), word[1:]
    if side is None and "neck" in word and "end" not in body:
        return None, "neck", word  # Character Creator's neck joints are "NeckTwist01/02"
    if any(t in HELPER_TOKENS for t in body):
        return side, None, word
    if side is not None:
        return side, _WORD_ROLE.get(word), word
    return None, "head" if word == "head" else None, word


def _depths(parents):
    depth = np.zeros(len(parents), int)
    for j, parent in enumerate(parents):
        depth[j] = depth[parent] + 1 if parent >= 0 else 0
    return depth


def find_roles(names, parents):
    """{(side, role) or role: joint index} from the names: the most preferred word of each role,
    nearest the root among equals. End points ("<joint>_end") take no role."""
    depth = _depths(parents)
    found = {}
    for j, name in enumerate(names):
        if name.endswith("_end"):
            continue
        side, role, word = name_role(name)
        if role is None:
            continue
        key = (side, role) if side else role
        rank = (ROLE_WORDS[role].index(word) if side else 0, depth[j])
        if key not in found or rank < found[key][0]:
            found[key] = (rank, j)
    return {key: j for key, (_, j) in found.items()}


class AutomaticMapError(MocapError):
    """The rig's names and motion give no map; ``reason`` says which joints and why."""

    def __init__(self, path, reason):
        super().__init__(f"{path}: automatic joint map: {reason}; pass a map file (--joint-map)")
        self.reason = reason


def _subsample(motion):
    step = max(1, motion.frames // CHECK_FRAMES)
    return np.arange(0, motion.frames, step)


def _positions(motion, frames, relative):
    translations = motion.translations[frames]
    if relative:
        translations = translations + motion.offsets * motion.position_channels
    return forward_kinematics(motion.parents, quaternion_to_matrix(motion.rotations[frames]), translations)


def _unit_vector(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def automatic_map(motion, path):
    """(JointMap, notes on its placements) for ``motion`` from its names and motion; MocapError
    naming the joints when they do not make a person."""
    names, parents = list(motion.joint_names), motion.parents
    roles = find_roles(names, parents)
    needed = [("R", r) for r in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")]
    needed += [("L", r) for _, r in needed] + ["head"]
    missing = [key for key in needed if key not in roles]
    if missing:
        wanted = ", ".join(_target_of(key) + f" ({'/'.join(ROLE_WORDS[key[1]]) if key != 'head' else 'head'})"
                           for key in missing)
        raise AutomaticMapError(path, f"no joint found for {wanted} among the rig's joints ({', '.join(names)})")
    _check_chains(roles, names, parents, path)

    frames = _subsample(motion)
    relative = False
    if motion.position_channels is not None and motion.position_channels[0].any() and np.any(motion.offsets[0]):
        relative = _root_offset_is_added(motion, frames, roles)
    _, positions = _positions(motion, frames, relative)
    unit_m = motion.unit_m or unit_for_chain(np.mean([chain_length(motion, roles["head"], roles[s, "ankle"])
                                                      for s in ("R", "L")]), path)
    points = positions * unit_m
    geometry = _Geometry(points, roles, names, path)
    geometry.check_person()
    joints, notes = _placements(motion, roles, names, parents, geometry)
    head_axes = None if _is_bind_pose(motion, roles) else _head_axes_from_motion(motion, frames, relative, roles,
                                                                                geometry, path)
    joint_map = JointMap(AUTOMATIC_RIG, joints, f"automatic map of {path}", None, None, None,
                         "relative" if relative else "absolute", head_axes)
    return joint_map, notes


def _target_of(key):
    if key in ("head", "neck"):
        return "Neck" if key == "neck" else "head"
    side, role = key
    return f"{side}_{SIDED_TARGETS[role]}"


def _check_chains(roles, names, parents, path):
    for side in ("R", "L"):
        for chain in (("hip", "knee", "ankle", "toe"), ("shoulder", "elbow", "wrist")):
            present = [r for r in chain if (side, r) in roles]
            for outer, inner in zip(present[1:], present[:-1]):
                if roles[side, inner] not in ancestors(parents, roles[side, outer]):
                    raise AutomaticMapError(
                        path, f"{_target_of((side, outer))} ({names[roles[side, outer]]}) does not hang below "
                              f"{_target_of((side, inner))} ({names[roles[side, inner]]}) in the hierarchy")
    if "neck" in roles and roles["neck"] not in ancestors(parents, roles["head"]):
        raise AutomaticMapError(path, f"the head ({names[roles['head']]}) does not hang below the neck "
                                      f"({names[roles['neck']]})")


def _feet(roles):
    return [roles[s, "ankle"] for s in ("R", "L")] + [roles[s, "toe"] for s in ("R", "L") if (s, "toe") in roles]


def _root_offset_is_added(motion, frames, roles):
    """Whether the root's position channels add to its OFFSET: the reading that puts the lowest
    foot point nearer height 0 (the floor), by more than 5 % of the figure's size."""
    floors = []
    for relative in (False, True):
        _, positions = _positions(motion, frames, relative)
        head, ankles = positions[:, roles["head"]], positions[:, [roles["R", "ankle"], roles["L", "ankle"]]].mean(1)
        up = _unit_vector(np.median(head - ankles, axis=0))
        floors.append((abs(float((positions[:, _feet(roles)] @ up).min())), float(np.median(
            np.linalg.norm(head - ankles, axis=-1)))))
    (absolute, size), (added, _) = floors
    return added < absolute - 0.05 * size


class _Geometry:
    """The named joints over the checked frames (metres, file axes) and the body's axes per frame."""

    def __init__(self, points, roles, names, path):
        self.points, self.roles, self.names, self.path = points, roles, names, path
        self.hips = 0.5 * (self.at("R", "hip") + self.at("L", "hip"))
        self.shoulders = 0.5 * (self.at("R", "shoulder") + self.at("L", "shoulder"))
        self.up = _unit_vector(self.shoulders - self.hips)  # along the spine, whatever the posture

    def at(self, side, role=None):
        key = (side, role) if role else side
        return self.points[:, self.roles[key]]

    def height(self, point):
        """Height along the spine above the shoulder centre, per frame."""
        return np.sum((point - self.shoulders) * self.up, axis=-1)

    def fail(self, message):
        raise AutomaticMapError(self.path, message)

    def label(self, key):
        return f"{_target_of(key)} ({self.names[self.roles[key]]})"

    def forward(self):
        """The body's front per frame: where the feet point, else where the knees bend."""
        flat = lambda v: v - np.sum(v * self.up, -1, keepdims=True) * self.up  # noqa: E731
        toes = [s for s in ("R", "L") if (s, "toe") in self.roles]
        if toes:
            return _unit_vector(sum(flat(self.at(s, "toe") - self.at(s, "ankle")) for s in toes)), "the feet"
        bends = []
        for side in ("R", "L"):
            hip, knee, ankle = self.at(side, "hip"), self.at(side, "knee"), self.at(side, "ankle")
            line = _unit_vector(ankle - hip)
            off = (knee - hip) - np.sum((knee - hip) * line, -1, keepdims=True) * line
            bends.append(np.where((np.linalg.norm(off, axis=-1) > 0.02)[:, None], off, 0.0))
        bend = flat(sum(bends))
        if (np.linalg.norm(bend, axis=-1) > 0.02).mean() < 0.2:
            self.fail("the rig has no toe joints and its knees hardly bend, so its front cannot be told")
        return _unit_vector(bend), "the knees' bend"

    def check_person(self):
        for side in ("R", "L"):
            for (a, b), (low, high) in BONE_RANGES_M.items():
                if (side, a) not in self.roles or (side, b) not in self.roles:
                    continue
                length = float(np.median(np.linalg.norm(self.at(side, b) - self.at(side, a), axis=-1)))
                if not low <= length <= high:
                    self.fail(f"{self.label((side, a))} to {self.label((side, b))} is {length:.2f} m long, not "
                              f"{low:.2f}-{high:.2f} m as a person's")
        for (a, b) in BONE_RANGES_M:
            if all((s, r) in self.roles for s in "RL" for r in (a, b)):
                right, left = (float(np.median(np.linalg.norm(self.at(s, b) - self.at(s, a), axis=-1))) for s in "RL")
                if abs(right - left) > 0.2 * max(right, left):
                    self.fail(f"{self.label(('R', a))}-{self.label(('R', b))} ({right:.2f} m) and "
                              f"{self.label(('L', a))}-{self.label(('L', b))} ({left:.2f} m) do not mirror each other")
        # Below along the spine (lying down) or along the file's up (bending to the floor).
        world_up = _nearest_axis(np.median(self.at("head") - 0.5 * (self.at("R", "ankle") + self.at("L", "ankle")), 0))
        for side in ("R", "L"):
            drop = self.at(side, "ankle") - self.hips
            below = max(np.mean(np.sum(drop * self.up, -1) < 0), np.mean(drop @ world_up < 0))
            if below < 0.5:
                self.fail(f"{self.label((side, 'ankle'))} is below the hips on only {below:.0%} of the frames")
            reach = float(np.median(np.linalg.norm(self.at(side, "shoulder") - self.shoulders, axis=-1)))
            if not 0.05 <= reach <= 0.35:
                self.fail(f"{self.label((side, 'shoulder'))} is {reach:.2f} m from the shoulder centre, not beside "
                          "the chest")
        forward, cue = self.forward()
        left = np.cross(self.up, forward)
        votes = {part: float(np.median(np.sum((self.at("L", part) - self.at("R", part)) * left, axis=-1)))
                 for part in ("hip", "shoulder")}
        if votes["hip"] <= 0 or votes["shoulder"] <= 0:
            wrong = [part for part, vote in votes.items() if vote <= 0]
            self.fail("names and geometry disagree: " + "; ".join(
                f"the joint named left, {self.label(('L', part))}, lies on the body's right of "
                f"{self.label(('R', part))}" for part in wrong) + f" (the front as {cue} show it); "
                "the sides are not swapped silently")


def _nearest_axis(vector):
    axis = int(np.argmax(np.abs(vector)))
    return np.eye(3)[axis] * np.sign(vector[axis])


def _rest_axes(motion, roles):
    """Rest-pose global rotations (J, 3, 3) and the body's forward and up there: the file axes
    nearest to head minus ankles (up) and to the shoulder line (left), as the built-in maps'
    offsets are written."""
    rotations, positions = motion.rest_pose()
    up = _nearest_axis(positions[roles["head"]] - 0.5 * (positions[roles["R", "ankle"]] + positions[roles["L", "ankle"]]))
    line = positions[roles["L", "shoulder"]] - positions[roles["R", "shoulder"]]
    left = _nearest_axis(line - np.dot(line, up) * up)
    return rotations, np.cross(left, up), up


def _is_bind_pose(motion, roles):
    """Whether the all-zero pose stands: legs opposite the spine (not so in Character Creator rigs)."""
    _, positions = motion.rest_pose()
    hips = 0.5 * (positions[roles["R", "hip"]] + positions[roles["L", "hip"]])
    spine = _unit_vector(positions[roles["head"]] - hips)
    legs = _unit_vector(0.5 * (positions[roles["R", "ankle"]] + positions[roles["L", "ankle"]]) - hips)
    return float(np.dot(spine, legs)) < -0.8


def _in_frame(rotations, joint, vector):
    """A rest-pose vector (metres, file axes) in ``joint``'s own frame, rounded to 1e-12 m."""
    return tuple(float(v) for v in np.round(rotations[joint].T @ np.asarray(vector), 12) + 0.0)


def _placements(motion, roles, names, parents, geometry):
    """The map's entries {target: JointEntry} and notes on the placements it chose."""
    rotations, forward, up = _rest_axes(motion, roles)
    joints, notes = {}, []
    for side in ("R", "L"):
        for role, target in SIDED_TARGETS.items():
            if role != "toe":
                joints[f"{side}_{target}"] = JointEntry({names[roles[side, role]]: 1.0})
        ankle = roles[side, "ankle"]
        end = f"{names[ankle]}_end"
        if (side, "toe") in roles:
            joints[f"{side}_foot"] = JointEntry({names[roles[side, "toe"]]: 1.0})
        elif end in names:
            joints[f"{side}_foot"] = JointEntry({end: 1.0})
            notes.append(f"{side}_foot: no toe joint; the End Site of {names[ankle]} (as daz_cgspeed)")
        else:
            ahead, rise = TOE_FROM_ANKLE_M
            joints[f"{side}_foot"] = JointEntry({names[ankle]: 1.0},
                                                _in_frame(rotations, ankle, ahead * forward + rise * up))
            notes.append(f"{side}_foot: no toe joint or End Site; {ahead} m ahead and {-rise} m below "
                         f"{names[ankle]} (as amp_humanoid)")
    head = roles["head"]
    pivot_height = float(np.median(geometry.height(geometry.at("head"))))
    if "neck" in roles:
        neck = roles["neck"]
        if _starts_with_the_clavicles(roles, parents, geometry):
            chest = parents[neck]
            joints["Neck"] = JointEntry({names[neck]: 1.0},
                                        _in_frame(rotations, chest, ASF_NECK_ABOVE_CHAIN_START_M * up),
                                        frame=names[chest])
            notes.append(f"Neck: {names[neck]} starts where the clavicles do; {ASF_NECK_ABOVE_CHAIN_START_M} m "
                         f"above it, fixed to {names[chest]} (as cmu_asf)")
        else:
            joints["Neck"] = JointEntry({names[neck]: 1.0})
        joints["head"] = JointEntry({names[head]: 1.0})
    elif pivot_height <= PIVOT_ABOVE_SHOULDERS_M:
        chest = parents[head]
        joints["Neck"] = JointEntry({names[chest]: 1.0},
                                    _in_frame(rotations, chest, PIVOT_RIG_NECK_ABOVE_CHEST_M * up))
        joints["head"] = JointEntry({names[head]: 1.0},
                                    _in_frame(rotations, head, PIVOT_RIG_SKULL_ABOVE_PIVOT_M * up))
        notes.append(f"Neck, head: no neck joint, {names[head]} is the neck's pivot at shoulder height; Neck "
                     f"{PIVOT_RIG_NECK_ABOVE_CHEST_M} m above {names[chest]}, the skull base "
                     f"{PIVOT_RIG_SKULL_ABOVE_PIVOT_M} m above {names[head]} (as amp_humanoid)")
    else:
        geometry.fail(f"the rig has no neck joint and its head joint ({names[head]}) is {pivot_height:.2f} m above "
                      "the shoulders, so where its neck starts is unknown")
    return {target: joints[target] for target in TARGETS}, notes


def _starts_with_the_clavicles(roles, parents, geometry):
    """Whether the neck joint lies where both shoulders' chains branch off (within NECK_AT_CLAVICLES_M)."""
    neck = roles["neck"]
    for side in ("R", "L"):
        chain = [roles[side, "shoulder"]] + ancestors(parents, roles[side, "shoulder"])
        common = next((j for j in [neck] + ancestors(parents, neck) if j in chain), None)
        if common is None or common == chain[0]:
            return False
        start = chain[chain.index(common) - 1]
        gap = np.median(np.linalg.norm(geometry.points[:, neck] - geometry.points[:, start], axis=-1))
        if gap > NECK_AT_CLAVICLES_M:
            return False
    return True


def _head_axes_from_motion(motion, frames, relative, roles, geometry, path):
    """The head's forward, left, up (3, 3 columns) in its own frame when the all-zero pose is no
    bind pose: up along the neck, left along the shoulder line, each the nearest axis of the
    head joint's frame over the motion; MocapError when no axis is near."""
    rotations, _ = _positions(motion, frames, relative)
    head = rotations[:, roles["head"]]
    neck_point = geometry.at("neck") if "neck" in roles else geometry.shoulders
    local_up = np.einsum("tji,tj->ti", head, _unit_vector(geometry.at("head") - neck_point)).mean(0)
    line = geometry.at("L", "shoulder") - geometry.at("R", "shoulder")
    local_left = np.einsum("tji,tj->ti", head, _unit_vector(line)).mean(0)
    axes = []
    for what, vector in (("up", local_up), ("left", local_left)):
        axis = _nearest_axis(vector)
        if np.dot(axis, vector) < 0.8 * np.linalg.norm(vector) or np.linalg.norm(vector) < 0.5:
            geometry.fail(f"the all-zero pose is no bind pose and no axis of the head joint's frame points {what} "
                          "steadily, so the head's axes are unknown (give head_axes in a map file)")
        axes.append(axis)
    up, left = axes
    if abs(np.dot(up, left)) > 0.5:
        geometry.fail("the head joint's frame gives the same axis for up and left; give head_axes in a map file")
    return np.stack([np.cross(left, up), left, up], axis=1)


def map_as_yaml(joint_map, notes=()):
    """A map file's text (YAML) of ``joint_map``, to edit and pass as --joint-map."""
    lines = [f"# {joint_map.source}"] + [f"# {note}" for note in notes]
    lines += [f"rig: {joint_map.rig}"]
    for key in ("unit_m", "up_axis", "fps"):
        if getattr(joint_map, key) is not None:
            lines.append(f"{key}: {getattr(joint_map, key):g}" if key != "up_axis" else f"up_axis: {joint_map.up_axis}")
    if joint_map.position_channels != "absolute":
        lines.append(f"position_channels: {joint_map.position_channels}")
    if joint_map.head_axes is not None:
        lines.append("head_axes:")
        for column, key in enumerate(("forward", "left", "up")):
            lines.append(f"  {key}: [{', '.join(f'{v:g}' for v in joint_map.head_axes[:, column] + 0.0)}]")
    lines.append("joints:")
    for target in TARGETS:
        entry = joint_map.joints[target]
        if len(entry.weights) > 1:
            blend = ", ".join(f"{name}: {weight:g}" for name, weight in entry.weights.items())
            lines.append(f"  {target}: {{blend: {{{blend}}}}}")
        elif any(entry.offset) or entry.frame:
            fields = [f"joint: {entry.joint}"] + ([f"frame: {entry.frame}"] if entry.frame else [])
            fields.append(f"offset: [{', '.join(f'{v:.6g}' for v in entry.offset)}]")
            lines.append(f"  {target}: {{{', '.join(fields)}}}")
        else:
            lines.append(f"  {target}: {entry.joint}")
    return "\n".join(lines) + "\n"


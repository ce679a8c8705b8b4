"""The wearer as a human mesh: anny (NAVER LABS, Apache-2.0 code, CC0 MakeHuman data) posed
from the mocap's 15 joints and head frame, with a shape drawn per look.

We use its 31-bone CMU /
MotionBuilder rig (``cmu_mb``), the full 13,718-vertex mesh, linear blend skinning and the
"world-orient" pose parameters: each bone gets a world orientation, and its head follows from its
parent's tail, so the bones keep anny's own lengths for the drawn body shape.

**Posing from positions.** Our sequences carry the 15 Mo2Cap2 joints and the head's frame, not
the source rig's rotations (the rigs differ). Each bone's orientation is its parent's change from
the rest pose (the pelvis and chest frames at the root of the legs and arms), then the smallest
rotation that points the bone from its joint at the next joint: the limbs' directions are exact,
their twist follows the body (not recoverable from positions). The spine blends from the pelvis
frame to the chest frame, and the head takes the mocap head frame exactly, since the camera hangs
on it.

**Labels come from the posed mesh**, not from the mocap: anny's proportions differ from the
performer's, so the 15 joints the network learns are anny's joints where the image shows them:
bone heads (shoulder = head of the upper arm bone, ..., foot = head of the toe bone, the ball of
the foot, as for the mocap rigs), and the Neck halfway between the clavicles' start and the neck
bone's start, 5-6 cm above the shoulder joints like the rigs' base of the neck.

**The camera** hangs on anny's head bone as the real rig's cap does (``HEAD_CAMERA``): its
offsets were chosen on the standing, arms-down body of every drawn height so that the lens is
clear of the forehead and the neck lies 0.27-0.29 m away, 53-58 degrees off the axis toward the
image bottom (docs/cameras.md, "What the real rig sees"); the chin and nose then show at the
image bottom. ``tests/tools/test_mesh_render.py`` checks these figures.

The body model is built once per machine (about a minute) into ``model_cache_folder()``; after
that it loads in a fraction of a second. ``make install`` builds it.
"""

import os
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ego_msgs_py.skeleton import JOINT_INDEX, NUM_JOINTS
from egomocap.synth.headcam import HeadCamera

from .body import PART_ID

RIG = "cmu_mb"
# Body frame of anny's rest pose: forward -y, left +x, up +z (columns F, L, U).
REST_BODY_FRAME = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

# The cap-mounted camera in anny's head frame (origin at the head bone's head, axes forward, left
# up of the mocap head frame); see the module docstring.
HEAD_CAMERA = HeadCamera(forward_m=0.20, up_m=0.07, pitch_deg=97.0)

# Shape ranges: adults of 1.50-1.95 m. anny's age runs from newborn (-1/3) through baby (0),
# child (1/3), young adult (2/3) to old (1); gender 0 is male, 1 female.
HEIGHT_RANGE_M = (1.50, 1.95)
PHENOTYPE_RANGES = {"gender": (0.0, 1.0), "age": (0.62, 1.0), "muscle": (0.1, 0.9), "weight": (0.1, 0.9),
                    "proportions": (0.2, 0.8)}

# Each bone's pixels show as one of the renderer's body parts (body.PART_NAMES).
BONE_PART = {
    "Hips": "torso", "LHipJoint": "torso", "RHipJoint": "torso", "LowerBack": "torso", "Spine": "torso",
    "Spine1": "torso", "LeftShoulder": "torso", "RightShoulder": "torso",
    "Neck": "neck", "Neck1": "neck", "Head": "head",
    **{f"{side}Arm": f"{s}_upper_arm" for side, s in (("Left", "L"), ("Right", "R"))},
    **{f"{side}ForeArm": f"{s}_forearm" for side, s in (("Left", "L"), ("Right", "R"))},
    **{f"{side}{bone}": f"{s}_hand" for side, s in (("Left", "L"), ("Right", "R"))
       for bone in ("Hand", "FingerBase", "HandFinger1")},
    "LThumb": "L_hand", "RThumb": "R_hand",
    **{f"{side}UpLeg": f"{s}_thigh" for side, s in (("Left", "L"), ("Right", "R"))},
    **{f"{side}Leg": f"{s}_shin" for side, s in (("Left", "L"), ("Right", "R"))},
    **{f"{side}{bone}": f"{s}_foot" for side, s in (("Left", "L"), ("Right", "R")) for bone in ("Foot", "ToeBase")},
}

# The joints as bone heads; "Neck" is computed (module docstring).
JOINT_BONE = {"R_shoulder": "RightArm", "R_elbow": "RightForeArm", "R_wrist": "RightHand",
              "L_shoulder": "LeftArm", "L_elbow": "LeftForeArm", "L_wrist": "LeftHand",
              "R_hip": "RightUpLeg", "R_knee": "RightLeg", "R_ankle": "RightFoot", "R_foot": "RightToeBase",
              "L_hip": "LeftUpLeg", "L_knee": "LeftLeg", "L_ankle": "LeftFoot", "L_foot": "LeftToeBase"}

# Bones aimed from one of our joints at another; the others keep their parent's change from rest.
_AIM = {f"{side}{bone}": (f"{s}_{a}", f"{s}_{b}") for side, s in (("Left", "L"), ("Right", "R"))
        for bone, a, b in (("UpLeg", "hip", "knee"), ("Leg", "knee", "ankle"), ("Foot", "ankle", "foot"),
                           ("Arm", "shoulder", "elbow"), ("ForeArm", "elbow", "wrist"))}
_CLAVICLE = {"LeftShoulder": "L_shoulder", "RightShoulder": "R_shoulder"}
# The clavicles start this far below our Neck joint (along the chest's up axis).
CLAVICLE_BELOW_NECK_M = 0.03
_SPINE_BLEND = {"LowerBack": 1.0 / 3.0, "Spine": 2.0 / 3.0, "Spine1": 1.0}
_PELVIS_BONES = ("Hips", "LHipJoint", "RHipJoint")
_NECK_BONES = ("Neck", "Neck1")


def model_cache_folder():
    """Where the built body model lives: $ANNY_CACHE_DIR if set, else
    $XDG_CACHE_HOME/egomocap/anny (~/.cache/egomocap/anny)."""
    if os.environ.get("ANNY_CACHE_DIR"):
        return Path(os.environ["ANNY_CACHE_DIR"])
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache) / "egomocap" / "anny"


_MODEL = None


def load_model():
    """The anny model (float32), built into :func:`model_cache_folder` on first use."""
    global _MODEL
    if _MODEL is None:
        import anny
        from anny import paths as anny_paths

        folder = model_cache_folder()
        anny_paths.set_anny_cache_path(folder)
        _MODEL = anny.Anny(rig=RIG, pose_parameterization="world-orient", skinning_method="lbs").float().eval()
        _drop_intermediate_files(folder)
    return _MODEL


def _drop_intermediate_files(folder):
    """anny's build leaves 0.75 GB of intermediate data beside the 49 MB it loads afterwards."""
    for path in Path(folder).glob("*/*.safetensors"):
        if not path.name.startswith("build_compact_model_data_"):
            path.unlink()


def build_model_cache():
    """Build the body model into its cache folder and compile the rasteriser (``make install``);
    returns the folder."""
    # numba, of the render extra: loaded only when meshes are drawn
    from .raster import cover, rasterise, vertex_normals

    load_model()
    xy, faces, ok = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]]), np.array([[0, 1, 2]], np.int32), np.ones(1, bool)
    rasterise(xy, np.ones(3), faces, ok, np.zeros((3, 3), np.float32), np.zeros(1, np.uint8),
              np.full((4, 4), np.inf, np.float32), np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.uint8))
    cover(xy, faces, ok, np.zeros((4, 4), bool))
    vertex_normals(np.eye(3), faces)
    return model_cache_folder()


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _frame(left, up):
    """Body frames (..., 3, 3), columns forward, left, up, from a left and an up direction."""
    left = _unit(left)
    up = _unit(up - np.sum(up * left, axis=-1, keepdims=True) * left)
    return np.stack([np.cross(left, up), left, up], axis=-1)


def _shortest_rotation(a, b):
    """Rotations (..., 3, 3) taking unit vectors a to unit vectors b by the smallest angle."""
    axis = np.cross(a, b)
    sine = np.linalg.norm(axis, axis=-1)
    cosine = np.sum(a * b, axis=-1)
    # Opposite vectors: any axis perpendicular to a.
    fallback = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    axis = np.where((sine < 1e-9)[..., None], _unit(fallback), axis / np.maximum(sine, 1e-12)[..., None])
    angle = np.arctan2(sine, cosine)
    k = np.zeros(axis.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = axis[..., 2], -axis[..., 1], axis[..., 0]
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _blend_rotations(r0, r1, weight):
    """Rotations (T, 3, 3) a fraction ``weight`` of the way from r0 to r1 (geodesic)."""
    from ego_msgs_py.transforms import matrix_to_quaternion, quaternion_to_matrix, slerp

    q0 = np.array([matrix_to_quaternion(r) for r in r0])
    q1 = np.array([matrix_to_quaternion(r) for r in r1])
    return np.array([quaternion_to_matrix(slerp(a, b, weight)) for a, b in zip(q0, q1)])


@dataclass(frozen=True)
class BodyShape:
    """anny's phenotype parameters (each in [0, 1]) and the standing height they give."""

    phenotype: dict
    height_m: float

    @classmethod
    def sample(cls, rng):
        """An adult of a height drawn uniformly from HEIGHT_RANGE_M."""
        phenotype = {name: float(rng.uniform(*bounds)) for name, bounds in PHENOTYPE_RANGES.items()}
        return cls.of_height(float(rng.uniform(*HEIGHT_RANGE_M)), phenotype)

    @classmethod
    def of_height(cls, height_m, phenotype=None):
        """The phenotype (other parameters as given, default average) whose rest mesh is
        ``height_m`` tall: bisection on anny's height parameter."""
        phenotype = dict(phenotype or {})
        low, high = 0.0, 1.0
        for _ in range(10):  # 1 m of height over 2^10 steps: 1 mm
            phenotype["height"] = 0.5 * (low + high)
            if rest_height(phenotype) < height_m:
                low = phenotype["height"]
            else:
                high = phenotype["height"]
        return cls(phenotype, rest_height(phenotype))


@contextmanager
def _one_torch_thread(torch):
    """anny on one thread, whatever the process uses: torch's float32 sums then do not depend on
    the thread count, so a clip renders the same pixels in a training worker, `egomocap eval` and
    `bag make`. (With 2 threads against 1 the vertices moved by up to 6e-7 m and the shading by a
    grey level, which the estimator turned into another heatmap mode in 12 of 7500 joint-frames of
    the demo clip, up to 0.86 m away.)"""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def rest_height(phenotype):
    """Standing height in metres of anny's rest mesh (crown to sole) for a phenotype."""
    import torch

    model = load_model()
    with torch.no_grad(), _one_torch_thread(torch):
        z = model(pose_parameters=None, phenotype_kwargs=phenotype)["rest_vertices"][0, :, 2]
    return float(z.max() - z.min())


@dataclass
class PosedBody:
    """Posed meshes of one body over T frames (world frame, metres)."""

    vertices: np.ndarray        # (T, V, 3) float32
    joints: np.ndarray          # (T, 15, 3) our joints on this body, Mo2Cap2 order
    world_from_camera: np.ndarray  # (T, 4, 4) the camera on this body's head


class AnnyBody:
    """One body shape, posed from sequences of 15 world joints and head frames."""

    def __init__(self, shape, camera=HEAD_CAMERA):
        import torch

        self.shape = shape
        self.model = load_model()
        self.camera = camera
        labels = list(self.model.bone_labels)
        self.bone_index = {name: i for i, name in enumerate(labels)}
        self.parents = [int(p) for p in self.model.bone_parents]
        with torch.no_grad(), _one_torch_thread(torch):
            rest = self.model(pose_parameters=None, phenotype_kwargs=shape.phenotype, return_bone_ends=True)
        self.rest_orientation = rest["rest_bone_poses"][0, :, :3, :3].double().numpy()
        self.rest_vertices = rest["rest_vertices"][0].numpy()
        self.faces = self.model.faces.numpy().astype(np.int32)
        self.bone_names = np.array(labels)
        self.vertex_bone = self._dominant_bones()
        # Rest-pose geometry the outfits are cut by (looks.py).
        heads, tails = rest["rest_bone_heads"][0].double().numpy(), rest["rest_bone_tails"][0].double().numpy()
        axis = (tails - heads)[self.vertex_bone]
        self.along_bone = np.sum((self.rest_vertices - heads[self.vertex_bone]) * axis, axis=1) / np.sum(axis * axis, 1)
        self.rest_hip_height = float(heads[[self.bone_index["LeftUpLeg"], self.bone_index["RightUpLeg"]], 2].mean())
        self.behind_head = self.rest_vertices[:, 1] - heads[self.bone_index["Head"], 1]  # rest backward is +y
        self.vertex_part = np.array([PART_ID[BONE_PART[labels[b]]] for b in self.vertex_bone], np.uint8)
        self.face_part = self.vertex_part[self.faces[:, 0]]

    def _dominant_bones(self):
        weights = self.model.vertex_bone_weights.numpy()
        indices = self.model.vertex_bone_indices.numpy()
        return indices[np.arange(len(indices)), np.argmax(weights, axis=1)]

    def bone_orientations(self, joints, world_from_head):
        """World orientations (T, 31, 3, 3) of every bone for joints (T, 15, 3) and the mocap's
        head frames (T, 4, 4: axes forward, left, up; origin the base of the skull)."""
        j = {name: joints[:, index] for name, index in JOINT_INDEX.items()}
        hip_centre = 0.5 * (j["L_hip"] + j["R_hip"])
        spine = j["Neck"] - hip_centre
        pelvis = _frame(j["L_hip"] - j["R_hip"], spine) @ REST_BODY_FRAME.T
        chest = _frame(j["L_shoulder"] - j["R_shoulder"], spine) @ REST_BODY_FRAME.T
        chest_up = _unit(spine)
        head = world_from_head[:, :3, :3] @ REST_BODY_FRAME.T
        neck_base = j["Neck"] - CLAVICLE_BELOW_NECK_M * chest_up
        change = [None] * len(self.parents)  # each bone's rotation from its rest orientation
        for bone, index in sorted(self.bone_index.items(), key=lambda item: item[1]):
            parent = self.parents[index]
            if bone in _PELVIS_BONES:
                delta = pelvis
            elif bone in _SPINE_BLEND:
                delta = _blend_rotations(pelvis, chest, _SPINE_BLEND[bone])
            elif bone == "Head":
                delta = head
            else:
                delta = change[parent]
            target = None
            if bone in _AIM:
                start, end = _AIM[bone]
                target = j[end] - j[start]
            elif bone in _CLAVICLE:
                target = j[_CLAVICLE[bone]] - neck_base
            elif bone in _NECK_BONES:
                target = world_from_head[:, :3, 3] - j["Neck"]
            if target is not None:
                rest_axis = self.rest_orientation[index][:, 1]  # a bone runs along its frame's y
                delta = _shortest_rotation(delta @ rest_axis, _unit(target)) @ delta
            change[index] = delta
        return np.stack(change, axis=1) @ self.rest_orientation[None]

    def pose(self, joints, world_from_head):
        """:class:`PosedBody` for joints (T, 15, 3) and the mocap's head frames (T, 4, 4), world frame.

        The body stands where the mocap's does: its hip centre on the mocap's horizontally, and
        its lowest ankle or foot joint at the mocap's lowest, so that the feet meet the floor."""
        import torch

        joints = np.asarray(joints, dtype=np.float64)
        world_from_head = np.asarray(world_from_head, dtype=np.float64)
        count = len(joints)
        pose = np.tile(np.eye(4), (count, len(self.parents), 1, 1))
        pose[:, :, :3, :3] = self.bone_orientations(joints, world_from_head)
        with torch.no_grad(), _one_torch_thread(torch):
            out = self.model(pose_parameters=torch.as_tensor(pose, dtype=torch.float32),
                             phenotype_kwargs={k: torch.full((count,), v) for k, v in self.shape.phenotype.items()},
                             return_bone_ends=True)
        vertices = out["vertices"].numpy()
        heads = out["bone_heads"].double().numpy()
        ours = self._our_joints(heads)
        feet = [JOINT_INDEX[n] for n in ("L_ankle", "R_ankle", "L_foot", "R_foot")]
        shift = np.zeros((count, 3))
        hips = [JOINT_INDEX["L_hip"], JOINT_INDEX["R_hip"]]
        shift[:, :2] = joints[:, hips, :2].mean(axis=1) - ours[:, hips, :2].mean(axis=1)
        shift[:, 2] = joints[:, feet, 2].min(axis=1) - ours[:, feet, 2].min(axis=1)
        head_origin = heads[:, self.bone_index["Head"]] + shift
        on_body = world_from_head.copy()
        on_body[:, :3, 3] = head_origin
        return PosedBody(vertices + shift[:, None].astype(np.float32), ours + shift[:, None],
                         on_body @ self.camera.head_from_camera())

    def _our_joints(self, heads):
        ours = np.empty((len(heads), NUM_JOINTS, 3))
        for name, bone in JOINT_BONE.items():
            ours[:, JOINT_INDEX[name]] = heads[:, self.bone_index[bone]]
        clavicles = 0.5 * (heads[:, self.bone_index["LeftShoulder"]] + heads[:, self.bone_index["RightShoulder"]])
        ours[:, JOINT_INDEX["Neck"]] = 0.5 * (clavicles + heads[:, self.bone_index["Neck"]])
        return ours


if __name__ == "__main__":
    print(f"body model ready in {build_model_cache()}")

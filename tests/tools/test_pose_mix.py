"""Composed training poses (egomocap.render.pose_mix) on real mocap."""

import numpy as np

from ego_msgs_py.skeleton import JOINT_INDEX
from ego_msgs_py.transforms import invert_transform
from egomocap.render.pose_mix import FEET, LIMBS, compose_chunk, torso_frames
from egomocap.synth.dataset import egocentric_clip
from egomocap.synth.headcam import HeadCamera

from data_files import DEMO_CLIP, WALK

J = JOINT_INDEX
TORSO = [J[n] for n in ("Neck", "R_shoulder", "L_shoulder", "R_hip", "L_hip")]


def _world(path, count):
    """World joints and head frames of a clip's first ``count`` frames, as the renderer takes them."""
    clip, _, cam_to_world = egocentric_clip(path)
    return clip.joints[:count], cam_to_world[:count] @ invert_transform(HeadCamera().camera_from_head())


def test_a_composed_chunk_keeps_the_torso_the_bones_and_the_floor():
    base, head = _world(WALK, 25)
    donor, _ = _world(DEMO_CLIP, 60)
    rng = np.random.default_rng(3)
    joints, turned, replaced = compose_chunk(rng, base, head, lambda count, r: donor[30:30 + count],
                                             limb_probability=1.0)
    assert replaced == list(LIMBS)
    drop = base[:, FEET, 2].min(1) - joints[:, FEET, 2].min(1)
    np.testing.assert_allclose(drop, 0.0, atol=1e-12)  # the lowest foot where the base's was
    lift = joints[:, :, 2] - base[:, :, 2]
    np.testing.assert_allclose(joints[:, TORSO, :2], base[:, TORSO, :2], atol=1e-12)  # torso only moved vertically
    np.testing.assert_allclose(lift[:, TORSO], lift[:, TORSO[:1]].repeat(len(TORSO), 1), atol=1e-12)
    base_chest, base_pelvis = torso_frames(base)
    donor_chest, donor_pelvis = torso_frames(donor[30:55])
    for limb, bones in LIMBS.items():
        frames = (base_chest, donor_chest) if "arm" in limb else (base_pelvis, donor_pelvis)
        for parent, child in bones:
            bone = joints[:, child] - joints[:, parent]
            np.testing.assert_allclose(np.linalg.norm(bone, axis=-1),
                                       np.linalg.norm(base[:, child] - base[:, parent], axis=-1), atol=1e-9)
            own = np.einsum("tji,tj->ti", frames[0], bone / np.linalg.norm(bone, axis=-1, keepdims=True))
            theirs = donor[30:55, child] - donor[30:55, parent]
            theirs = np.einsum("tji,tj->ti", frames[1], theirs / np.linalg.norm(theirs, axis=-1, keepdims=True))
            np.testing.assert_allclose(own, theirs, atol=1e-9)  # the donor's direction in the torso frame
    # The head turned about the neck: its distance from the neck kept, its rotation changed.
    neck_gap = lambda h, j: np.linalg.norm(h[:, :3, 3] - j[:, J["Neck"]], axis=-1)  # noqa: E731
    np.testing.assert_allclose(neck_gap(turned, joints), neck_gap(head, base), atol=1e-9)
    angle = np.degrees(np.arccos(np.clip((np.trace(np.swapaxes(head[:, :3, :3], 1, 2) @ turned[:, :3, :3],
                                                   axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert 0.5 < angle.max() < 41.0  # within the draw's yaw 35, pitch 20, roll 10 degrees


def test_no_limb_drawn_keeps_the_body():
    base, head = _world(WALK, 10)
    joints, _, replaced = compose_chunk(np.random.default_rng(0), base, head, None, limb_probability=0.0)
    assert replaced == []
    np.testing.assert_array_equal(joints, base)

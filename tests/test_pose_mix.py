"""Composed training poses (egomocap.render.pose_mix) on real mocap."""

import numpy as np

from ego_msgs_py.skeleton import JOINT_INDEX
from ego_msgs_py.transforms import invert_transform
from egomocap.dataset import egocentric_clip
from egomocap.headcam import HeadCamera
from egomocap.render.pose_mix import (FEET, LEG_TURN_DEG, LEGS, LIMBS, MAX_KNEE_BEND_DEG, compose_chunk,
                                     torso_frames, turn_legs)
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


def _angle_deg(a, b):
    cos = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_turned_legs_keep_the_bones_the_body_and_a_human_knee():
    base, _ = _world(DEMO_CLIP, 25)
    rng = np.random.default_rng(5)
    for _ in range(20):
        joints = turn_legs(rng, base)
        others = [j for j in range(len(J)) if j not in sum(([k, a, f] for _, k, a, f in LEGS.values()), [])]
        np.testing.assert_array_equal(joints[:, others], base[:, others])  # hips, torso, arms, head stay
        for hip, knee, ankle, foot in LEGS.values():
            for parent, child in ((hip, knee), (knee, ankle), (ankle, foot)):
                np.testing.assert_allclose(np.linalg.norm(joints[:, child] - joints[:, parent], axis=-1),
                                           np.linalg.norm(base[:, child] - base[:, parent], axis=-1), atol=1e-9)
            bend = _angle_deg(joints[:, knee] - joints[:, hip], joints[:, ankle] - joints[:, knee])
            assert bend.max() <= MAX_KNEE_BEND_DEG + 1e-6
            own = _angle_deg(base[:, knee] - base[:, hip], base[:, ankle] - base[:, knee])
            assert np.all(bend >= np.minimum(own, MAX_KNEE_BEND_DEG) - 1e-6)  # bent further, never straightened
            # Eased across the chunk: the thigh turns smoothly, within the draws' reach of its own direction.
            thigh = joints[:, knee] - joints[:, hip]
            assert _angle_deg(thigh[1:], thigh[:-1]).max() < 15.0
            assert _angle_deg(thigh, base[:, knee] - base[:, hip]).max() < 80.0


def test_a_raised_leg_goes_forward_and_an_abducted_one_outward():
    """The signs: flexion swings the thigh toward the pelvis's forward, abduction away from the midline."""
    base, _ = _world(WALK, 10)
    _, pelvis = torso_frames(base)
    saved = dict(LEG_TURN_DEG)
    try:
        for name, axis, sign in (("flexion", 0, {"R": 1, "L": 1}), ("abduction", 1, {"R": -1, "L": 1})):
            LEG_TURN_DEG.update({k: (0.0, 0.0) for k in saved})
            LEG_TURN_DEG[name] = (40.0, 40.0)
            joints = turn_legs(np.random.default_rng(0), base)
            for side, (hip, knee, _, _) in LEGS.items():
                before = np.einsum("tji,tj->ti", pelvis, base[:, knee] - base[:, hip])[:, axis]
                after = np.einsum("tji,tj->ti", pelvis, joints[:, knee] - joints[:, hip])[:, axis]
                assert np.all(sign[side] * (after - before) > 0.1), (name, side)
    finally:
        LEG_TURN_DEG.update(saved)


def test_leg_turns_in_a_composed_chunk_keep_a_foot_on_the_floor():
    base, head = _world(WALK, 25)
    joints, _, replaced = compose_chunk(np.random.default_rng(1), base, head, None, limb_probability=0.0,
                                        leg_turn_probability=1.0)
    assert replaced == ["leg_turns"]
    np.testing.assert_allclose(joints[:, FEET, 2].min(1), base[:, FEET, 2].min(1), atol=1e-12)
    assert np.abs(joints - base).max() > 0.05

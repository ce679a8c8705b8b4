import numpy as np
import pytest

from ego_msgs_py import skeleton as sk


def test_mo2cap2_joint_order_and_parents():
    assert sk.JOINT_NAMES == (
        "Neck", "R_shoulder", "R_elbow", "R_wrist", "L_shoulder", "L_elbow", "L_wrist",
        "R_hip", "R_knee", "R_ankle", "R_foot", "L_hip", "L_knee", "L_ankle", "L_foot")
    assert sk.PARENTS == (0, 0, 1, 2, 0, 4, 5, 1, 7, 8, 9, 4, 11, 12, 13)
    assert all(sk.PARENTS[j] < j for j in range(1, sk.NUM_JOINTS))  # index order is a valid FK order


def test_bones_and_drawing_edges():
    assert len(sk.BONES) == 14
    assert set(sk.DRAW_EDGES) - set(sk.BONES) == {(7, 11)}
    # Every joint is reached from the root.
    reached = {0}
    for child, parent in sk.BONES:
        assert parent in reached
        reached.add(child)
    assert reached == set(range(sk.NUM_JOINTS))


def test_mirror_swaps_sides_and_keeps_the_tree():
    mirror = np.array(sk.MIRROR)
    assert (mirror[mirror] == np.arange(sk.NUM_JOINTS)).all()
    assert sk.JOINT_NAMES[mirror[sk.JOINT_INDEX["R_knee"]]] == "L_knee"
    assert mirror[0] == 0
    assert tuple(mirror[np.array(sk.PARENTS)[mirror]]) == sk.PARENTS


def test_standard_bone_lengths_are_left_right_symmetric():
    lengths = sk.STANDARD_BONE_LENGTHS
    assert lengths[0] == 0 and (lengths[1:] > 0.1).all()
    for right, left in sk.LEFT_RIGHT_BONE_PAIRS:
        assert abs(lengths[right] - lengths[left]) / lengths[right] < 0.05


def test_bone_lengths_of_a_posed_skeleton():
    joints = np.zeros((2, sk.NUM_JOINTS, 3))
    for child, parent in sk.BONES:  # a straight chain along x for every bone
        joints[:, child] = joints[:, parent] + [sk.STANDARD_BONE_LENGTHS[child], 0, 0]
    np.testing.assert_allclose(sk.bone_lengths(joints), np.broadcast_to(sk.STANDARD_BONE_LENGTHS, (2, 15)))
    with pytest.raises(ValueError, match=r"joints must have shape \(\.\.\., 15, 3\)"):
        sk.bone_lengths(np.zeros((14, 3)))

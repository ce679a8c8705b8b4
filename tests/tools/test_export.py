import csv

import numpy as np
import pytest

from ego_msgs_py.skeleton import JOINT_NAMES
from ego_msgs_py.transforms import axis_rotation
from egomocap.bags.export import write_bvh, write_csv
from egomocap.cli import main
from egomocap.synth.dataset import FPS, egocentric_clip

from bvh_reader import bvh_to_ros, read_bvh
from data_files import WALK


def _walk():
    clip, _, _ = egocentric_clip(WALK)
    return clip.joints


def test_bvh_forward_kinematics_gives_back_the_rigid_fit_within_a_millimetre(tmp_path):
    joints = _walk()
    joints[10] = np.nan  # held: the frame before's pose
    stamps = 3.0 + np.arange(len(joints)) / FPS
    fitted = write_bvh(tmp_path / "walk.bvh", stamps, joints)
    positions, frame_time = read_bvh(tmp_path / "walk.bvh")
    assert frame_time == pytest.approx(1.0 / FPS)
    assert set(JOINT_NAMES) <= set(positions)
    back = np.stack([bvh_to_ros(positions[name]) for name in JOINT_NAMES], axis=1)
    assert np.abs(back - fitted).max() < 1e-5  # metres: within 1e-3 cm
    np.testing.assert_array_equal(fitted[10], fitted[9])
    assert 1000.0 * np.linalg.norm(fitted - joints, axis=-1)[np.arange(72) != 10].mean() < 10.0
    # Hips at the hip centre, Y up: the hip centre of a standing wearer is about a metre up.
    assert 80.0 < positions["Hips"][:, 1].mean() < 110.0


def test_bvh_of_a_body_turning_on_the_spot_round_trips(tmp_path):
    pose = _walk()[0]
    turning = np.stack([pose @ axis_rotation("z", angle).T + [0.1, 0.2, 0.0]
                        for angle in np.linspace(0.0, 2 * np.pi, 50)])
    fitted = write_bvh(tmp_path / "turn.bvh", np.arange(50) / 30.0, turning)
    positions, frame_time = read_bvh(tmp_path / "turn.bvh")
    back = np.stack([bvh_to_ros(positions[name]) for name in JOINT_NAMES], axis=1)
    assert np.abs(back - fitted).max() < 1e-5
    assert frame_time == pytest.approx(1.0 / 30.0)


def test_bvh_of_the_optimisers_rigid_output_gives_it_back_as_recorded_after_the_freeze(tmp_path):
    from ego_global_optimizer.rigid import AvatarStream

    truth = np.concatenate([_walk(), _walk()[::-1], _walk()])  # 8.6 s
    noisy = truth + np.random.default_rng(0).normal(0.0, 0.015, truth.shape)
    stream = AvatarStream()
    poses = [stream.pose(t / FPS, frame, frame) for t, frame in enumerate(noisy)]
    published = np.array([p.world for p in poses])
    rigid = np.array([p.rigid for p in poses])
    assert 0 < rigid.argmax() < len(rigid) - 25
    fitted = write_bvh(tmp_path / "rigid.bvh", np.arange(len(published)) / FPS, published)
    positions, _ = read_bvh(tmp_path / "rigid.bvh")
    back = np.stack([bvh_to_ros(positions[name]) for name in JOINT_NAMES], axis=1)
    assert np.abs(back - fitted).max() < 1e-5
    assert np.abs(back[rigid] - published[rigid]).max() < 1e-5  # the recorded skeleton, not a new estimate
    assert np.abs(back[~rigid] - published[~rigid]).max() > 1e-3  # before the freeze: fitted to it


def test_csv_round_trip_with_an_empty_frame(tmp_path):
    joints = _walk()[:5].copy()
    joints[2, 4, 0] = np.nan
    stamps = 10.0 + np.arange(5) / FPS
    write_csv(tmp_path / "walk.csv", stamps, joints)
    with open(tmp_path / "walk.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0][:4] == ["stamp_s", "Neck_x", "Neck_y", "Neck_z"] and len(rows[0]) == 46 and len(rows) == 6
    assert rows[3][1:] == [""] * 45
    back = np.array([[float(v) if v else np.nan for v in row] for row in rows[1:]])
    np.testing.assert_allclose(back[:, 0], stamps, atol=1e-9)
    finite = [0, 1, 3, 4]
    np.testing.assert_allclose(back[finite, 1:].reshape(4, 15, 3), joints[finite], atol=1e-6)


def _predictions(tmp_path):
    joints = _walk()
    ours = joints + np.random.default_rng(0).normal(0.0, 0.02, joints.shape)
    ours[5:8] = np.nan
    path = tmp_path / "02_01.npz"
    np.savez_compressed(path, gt_global=joints, ours=ours)
    return path


def test_export_of_a_clips_predictions_through_the_cli(tmp_path, capsys):
    path = _predictions(tmp_path)
    assert main(["export", "--predictions", str(path), "--format", "bvh", "--out", str(tmp_path / "o.bvh")]) == 0
    positions, frame_time = read_bvh(tmp_path / "o.bvh")
    assert len(positions["Neck"]) == 72 and frame_time == pytest.approx(0.04)
    assert main(["export", "--predictions", str(path), "--method", "gt_global", "--format", "csv",
                 "--out", str(tmp_path / "o.csv")]) == 0
    assert len(open(tmp_path / "o.csv").read().splitlines()) == 73
    assert "72 frames" in capsys.readouterr().out


def _recording(tmp_path, topic, joints):
    from rosbags.rosbag2 import Writer

    from ego_msgs_py import convert, topics
    from egomocap.bags.making import _cdr, _header
    from egomocap.bags.reading import BAG_VERSION, _typestore

    out = tmp_path / "rec"
    with Writer(out, version=BAG_VERSION) as writer:
        connection = writer.add_connection(topic, "geometry_msgs/msg/PoseArray", typestore=_typestore())
        for k, pose in enumerate(joints):
            stamp = 1_700_000_000 * 10**9 + k * 40_000_000
            msg = convert.joints_to_pose_array(pose, _header(stamp, topics.WORLD_FRAME))
            writer.write(connection, stamp + 5_000_000, _cdr(msg, "geometry_msgs/msg/PoseArray"))
    return out


def test_export_of_a_recording(tmp_path):
    from ego_msgs_py import topics

    joints = _walk()[:30]
    bag = _recording(tmp_path, topics.GLOBAL_POSE, joints)
    assert main(["export", "--recording", str(bag), "--format", "csv", "--out", str(tmp_path / "r.csv")]) == 0
    rows = open(tmp_path / "r.csv").read().splitlines()[1:]
    back = np.array([[float(v) for v in row.split(",")] for row in rows])
    np.testing.assert_allclose(back[:, 0] - back[0, 0], np.arange(30) * 0.04, atol=1e-6)
    np.testing.assert_allclose(back[:, 1:].reshape(30, 15, 3), joints, atol=1e-6)
    assert main(["export", "--recording", str(bag), "--format", "bvh", "--out", str(tmp_path / "r.bvh")]) == 0
    assert read_bvh(tmp_path / "r.bvh")[1] == pytest.approx(0.04)


def test_bad_input_exits_2_with_one_line(tmp_path, capsys):
    path = _predictions(tmp_path)
    other = _recording(tmp_path, "/ego/gt/global_pose", _walk()[:3])
    cases = [
        (["--predictions", str(tmp_path / "missing.npz")], "missing.npz"),
        (["--predictions", str(path), "--method", "slam"], "no array 'slam'"),
        (["--recording", str(other)], "no topic /ego/global_pose"),
        (["--recording", str(tmp_path / "nobag")], "no such file or directory"),
    ]
    for source, message in cases:
        assert main(["export", *source, "--format", "bvh", "--out", str(tmp_path / "x.bvh")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err

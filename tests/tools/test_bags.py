"""`egomocap bag make / play / record` on a real mocap clip and over real DDS between separate
processes: a made bag holds exactly the offline benchmark's inputs (the estimator's preprocessing
of its frames gives back the rendered crops, the odometry is the eval's SLAM with its losses, the
ground truth the clip's joints); play -> record keeps every message byte for byte; a foreign MCAP
bag's odometry plays remapped into the graph; a bag cut short plays what precedes the cut and
exits 1; bad input is one line and exit 2."""

import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from nav_msgs.msg import Odometry

from ego_msgs_py import convert, topics
from egomocap.bags.making import BAG_T0_NS, FRAME_NS, fisheye_frame
from egomocap.bags.reading import Bag, BagReadError, bag_info, read_messages, received_times
from egomocap.cli import main
from egomocap.data.paths import default_environments
from egomocap.eval.inputs import cached_estimator, prepare_clip
from egomocap.synth.dataset import FPS, egocentric_clip, slam_seed
from egomocap.synth.slam_sim import SlamNoise, simulate_slam

from data_files import CALIBRATIONS, FULL_DATA, WALK, needs_full_data
from ros_peer import TopicListener

CLIP = WALK
CALIBRATION = CALIBRATIONS["mo2cap2"]
FRAMES = 30
TURTLEBOT = FULL_DATA / "bags/nav2_turtlebot.mcap"
TF_EXAMPLE = FULL_DATA / "bags/tf_example_sqlite3"


def egomocap(*args):
    return [sys.executable, "-m", "egomocap.cli", *map(str, args)]


def run(*args, timeout=120):
    return subprocess.run(egomocap(*args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def lossy_seed():
    """A seed whose simulated SLAM loses tracking for part of the first FRAMES frames."""
    clip, _, cam_to_world = egocentric_clip(CLIP)
    for seed in range(5000):
        tracked = simulate_slam(cam_to_world[:FRAMES], FPS, SlamNoise(), seed=slam_seed(clip.name, seed)).tracked
        if 0 < tracked.sum() < FRAMES:
            return seed
    raise AssertionError("no seed loses tracking within the first frames")


@pytest.fixture(scope="module")
def bags(tmp_path_factory, lossy_seed):
    """Two bags of the same frames, made at once: PNG images in sqlite3, raw images in mcap."""
    out = tmp_path_factory.mktemp("bags")
    kinds = {"png": ("sqlite3", "png"), "raw": ("mcap", "raw")}
    makes = {name: subprocess.Popen(egomocap("bag", "make", "--mocap", CLIP, "--out", out / name, "--max-frames", FRAMES,
                                             "--storage", storage, "--images", images, "--seed", lossy_seed,
                                             "--calibration", CALIBRATION),
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name, (storage, images) in kinds.items()}
    for name, make in makes.items():
        stdout, stderr = make.communicate(timeout=120)
        assert make.returncode == 0, stderr
        assert stdout.startswith(f"bag make: {out / name}: {FRAMES} frames") and len(stdout.splitlines()) == 1, stdout
    return {name: out / name for name in kinds}


@pytest.fixture(scope="module")
def estimator():
    return cached_estimator("shipped", CALIBRATION)


def frames_of(path):
    decode = {"sensor_msgs/msg/CompressedImage": lambda m: convert.compressed_to_numpy(m, "rgb8"),
              "sensor_msgs/msg/Image": convert.image_to_numpy}
    info = bag_info(path)
    topic = info.made_by["image_topic"]
    return np.stack([decode[info.topics[topic].msgtype](m) for _, m in read_messages(path, topic)])


def test_a_frame_made_from_a_crop_preprocesses_back_to_it_exactly(estimator):
    crop = estimator.crop
    rng = np.random.default_rng(0)
    for image in (rng.integers(0, 256, (crop.input_size, crop.input_size, 3), dtype=np.uint8),
                  np.full((crop.input_size, crop.input_size, 3), 255, np.uint8)):
        frame = fisheye_frame(image, crop)
        assert frame.shape == (estimator.camera.height, estimator.camera.width, 3)
        np.testing.assert_array_equal(estimator.preprocess([frame]), estimator.normalise([image]))


@pytest.mark.slow
def test_made_bag_holds_the_offline_benchmarks_inputs(bags, lossy_seed, estimator):
    info = bag_info(bags["png"])
    # `bag make` sets the clip where `egomocap eval` does: in the shared panoramas where they are found.
    inputs = prepare_clip(CLIP, CALIBRATION, estimator="shipped", seed=lossy_seed, max_frames=FRAMES,
                          environments=default_environments())
    tracked = np.isfinite(inputs.slam).all(axis=(1, 2))
    assert 0 < tracked.sum() < FRAMES
    assert {t.name: t.count for t in info.topics.values()} == {
        topics.CAMERA_ODOM: tracked.sum(), topics.IMAGE_COMPRESSED: FRAMES, topics.CAMERA_INFO: FRAMES,
        topics.GT_GLOBAL_POSE: FRAMES}
    assert info.storage == "sqlite3" and info.start_ns == BAG_T0_NS
    assert info.end_ns == BAG_T0_NS + (FRAMES - 1) * FRAME_NS
    made = info.made_by
    assert (made["clip"], made["seed"], made["frames"], made["fps"], made["images"], made["slam_tracked_frames"]) == (
        inputs.name, lossy_seed, FRAMES, 25.0, "png", tracked.sum())
    assert made["calibration"] == str(CALIBRATION.resolve()) and made["mocap"] == str(CLIP.resolve())
    assert made["environments"] == (str(default_environments()) if default_environments() else None)

    # Log time = header stamp = t0 + i / 25 s; each frame's odometry comes before its image.
    stamps = {BAG_T0_NS + i * FRAME_NS for i in range(FRAMES)}
    for topic in info.topics:
        for log_time, msg in read_messages(bags["png"], topic):
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == log_time and log_time in stamps
    with Bag(bags["png"]) as bag:
        order = [(log_time, topic) for topic, log_time, _ in bag.messages()]
    for i in np.flatnonzero(tracked):
        stamp = BAG_T0_NS + i * FRAME_NS
        assert order.index((stamp, topics.CAMERA_ODOM)) < order.index((stamp, topics.IMAGE_COMPRESSED))
    for i in range(FRAMES):  # each image's camera comes before it, so a node without a calibration has it
        stamp = BAG_T0_NS + i * FRAME_NS
        assert order.index((stamp, topics.CAMERA_INFO)) < order.index((stamp, topics.IMAGE_COMPRESSED))

    # CameraInfo: the calibration's lens as its Kannala-Brandt fit, in the camera frame.
    from ego_msgs_py.fisheye import load_camera

    infos = [m for _, m in read_messages(bags["png"], topics.CAMERA_INFO)]
    assert {(m.header.frame_id, m.distortion_model, m.width, m.height) for m in infos} == {
        (topics.CAMERA_FRAME, "equidistant", 1280, 1024)}
    lens, truth = convert.camera_info_to_camera(infos[0]), load_camera(CALIBRATION)
    angles = np.radians(np.linspace(0.0, 95.0, 96))
    directions = np.stack([np.sin(angles), np.zeros_like(angles), np.cos(angles)], -1)
    assert np.abs(lens.project(directions) - truth.project(directions)).max() < 0.1

    # Odometry: the eval's SLAM on tracked frames, nothing where it lost tracking.
    odometry = {log_time: convert.odometry_to_matrix(m) for log_time, m in read_messages(bags["png"], topics.CAMERA_ODOM)}
    assert sorted(odometry) == [BAG_T0_NS + i * FRAME_NS for i in np.flatnonzero(tracked)]
    for i in np.flatnonzero(tracked):
        np.testing.assert_allclose(odometry[BAG_T0_NS + i * FRAME_NS], inputs.slam[i], atol=1e-12)
    for _, msg in read_messages(bags["png"], topics.CAMERA_ODOM):
        assert (msg.header.frame_id, msg.child_frame_id) == (topics.WORLD_FRAME, topics.CAMERA_FRAME)
    truth = [(m.header.frame_id, convert.pose_array_to_joints(m)) for _, m in read_messages(bags["png"], topics.GT_GLOBAL_POSE)]
    assert {frame for frame, _ in truth} == {topics.WORLD_FRAME}
    np.testing.assert_array_equal(np.stack([joints for _, joints in truth]), inputs.gt_global)

    # Images: exact nearest-neighbour upscales of a crop that the estimator's preprocessing gives
    # back, on which it estimates what the eval estimated on its renders.
    images = [m for _, m in read_messages(bags["png"], topics.IMAGE_COMPRESSED)]
    assert {(m.format, m.header.frame_id) for m in images} == {("rgb8; png compressed bgr8", topics.CAMERA_FRAME)}
    frames = frames_of(bags["png"])
    x0, y0 = estimator.crop.origin.astype(int)
    factor, size = estimator.crop.crop_size // estimator.crop.input_size, estimator.crop.crop_size
    crops = frames[:, y0:y0 + size:factor, x0:x0 + size:factor]
    for frame, crop in zip(frames, crops):
        np.testing.assert_array_equal(fisheye_frame(crop, estimator.crop), frame)
    np.testing.assert_array_equal(estimator.preprocess(frames), estimator.normalise(crops))
    live = estimator.estimate(frames)
    np.testing.assert_allclose(live.local_pose, inputs.local_init, atol=1e-6)  # metres: far inside 1 mm
    np.testing.assert_allclose(live.heatmaps, inputs.heatmaps, atol=1e-5)


@pytest.mark.slow
def test_a_mesh_bag_holds_the_mesh_evals_inputs(tmp_path, estimator):
    """`bag make --renderer mesh`: the drawn anny body's joints as the truth, the SLAM of its head
    camera and the frames on which the estimator gives what the eval gives."""
    frames = 8
    result = run("bag", "make", "--mocap", CLIP, "--out", tmp_path / "mesh", "--max-frames", frames,
                 "--renderer", "mesh", "--calibration", CALIBRATION)
    assert result.returncode == 0, result.stderr
    inputs = prepare_clip(CLIP, CALIBRATION, estimator="shipped", max_frames=frames, renderer="mesh",
                          environments=default_environments())
    info = bag_info(tmp_path / "mesh")
    assert info.made_by["renderer"] == "mesh" and info.topics[topics.IMAGE_COMPRESSED].count == frames
    truth = np.stack([convert.pose_array_to_joints(m) for _, m in read_messages(tmp_path / "mesh", topics.GT_GLOBAL_POSE)])
    np.testing.assert_array_equal(truth, inputs.gt_global)
    for log_time, message in read_messages(tmp_path / "mesh", topics.CAMERA_ODOM):
        np.testing.assert_allclose(convert.odometry_to_matrix(message), inputs.slam[(log_time - BAG_T0_NS) // FRAME_NS],
                                   atol=1e-12)
    live = estimator.estimate(frames_of(tmp_path / "mesh"))
    np.testing.assert_allclose(live.local_pose, inputs.local_init, atol=1e-6)


@pytest.mark.slow
def test_raw_mcap_bag_holds_the_same_frames_and_messages(bags):
    raw, png = bag_info(bags["raw"]), bag_info(bags["png"])
    assert raw.storage == "mcap" and topics.IMAGE_RAW in raw.topics and raw.made_by["images"] == "raw"
    np.testing.assert_array_equal(frames_of(bags["raw"]), frames_of(bags["png"]))
    for topic in (topics.CAMERA_ODOM, topics.GT_GLOBAL_POSE):
        with Bag(bags["raw"]) as a, Bag(bags["png"]) as b:
            assert list(a.messages([topic])) == list(b.messages([topic]))
    for topic in (topics.CAMERA_ODOM, topics.GT_GLOBAL_POSE):
        assert raw.topics[topic].type_hash == png.topics[topic].type_hash and raw.topics[topic].type_hash.startswith("RIHS01_")


@pytest.mark.slow
def test_bad_input_is_one_line_and_exit_2(bags, tmp_path, capsys):
    broken = tmp_path / "broken.json"
    broken.write_text(CALIBRATION.read_text().replace('"polynomialW2C"', '"polynomialW2X"'))
    (tmp_path / "not_a_bag").mkdir()
    cases = {
        "exists already": ["bag", "make", "--mocap", CLIP, "--out", bags["png"], "--max-frames", 2],
        str(tmp_path / "none.amc"): ["bag", "make", "--mocap", tmp_path / "none.amc", "--out", tmp_path / "b1"],
        str(broken): ["bag", "make", "--mocap", CLIP, "--out", tmp_path / "b2", "--calibration", broken],
        "--seconds": ["bag", "make", "--mocap", CLIP, "--out", tmp_path / "b3", "--seconds", 0],
        str(tmp_path / "missing"): ["bag", "play", tmp_path / "missing"],
        str(tmp_path / "not_a_bag"): ["bag", "play", tmp_path / "not_a_bag"],
        str(CALIBRATION): ["bag", "play", CALIBRATION],
        "--remap": ["bag", "play", bags["png"], "--remap", "/a=/b"],
        "--rate": ["bag", "play", bags["png"], "--rate", 0],
        "no topic /nothing": ["bag", "play", bags["png"], "--topics", "/nothing"],
    }
    for what, args in cases.items():
        assert main([str(a) for a in args]) == 2, what
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("egomocap bag: error: ") and what in lines[0], (what, lines)
    assert not any((tmp_path / name).exists() for name in ("b1", "b2", "b3"))
    assert not [p for p in bags["png"].parent.iterdir() if p.name.endswith(".partial")]


def test_play_into_record_keeps_every_message_byte_for_byte(bags, processes, tmp_path):
    bag = bags["raw"]  # full-size rgb8 frames: the shared-memory transport's case
    recording = tmp_path / "recording"
    recorded_topics = [topics.CAMERA_ODOM, topics.IMAGE_RAW, topics.CAMERA_INFO, topics.GT_GLOBAL_POSE]
    record = processes.start(egomocap("bag", "record", "--out", recording, *recorded_topics), name="record")
    began = time.time_ns()
    play = processes.start(egomocap("bag", "play", bag, "--wait-for-subscribers", 30), name="play")
    assert play.wait(90) == 0, processes.output(play)
    assert processes.interrupt(record) == 0, processes.output(record)
    ended = time.time_ns()
    assert "Traceback" not in processes.output(record) + processes.output(play)
    assert "warning" not in processes.output(record), processes.output(record)  # incl. type hashes: rclpy's = the bag's
    played = processes.output(play)
    assert f"bag play: {bag}: {bag_info(bag).message_count} messages" in played, played

    recorded, made = bag_info(recording), bag_info(bag)
    assert {t.name: (t.msgtype, t.count, t.type_hash) for t in recorded.topics.values()} == \
        {t.name: (t.msgtype, t.count, t.type_hash) for t in made.topics.values()}
    for topic in recorded_topics:
        with Bag(recording) as a, Bag(bag) as b:
            assert [data for _, _, data in a.messages([topic])] == [data for _, _, data in b.messages([topic])]
    # Log times are receive times: within the run, and the images' stamps all there.
    assert began <= recorded.start_ns <= recorded.end_ns <= ended
    received = received_times(recording, topics.IMAGE_RAW)
    assert sorted(received) == [BAG_T0_NS + i * FRAME_NS for i in range(FRAMES)]
    assert 0.5 < (recorded.end_ns - recorded.start_ns) / ((FRAMES - 1) * FRAME_NS) < 3.0
    lines = processes.output(record).splitlines()
    for topic in recorded_topics:
        assert f"  {topic}: {made.topics[topic].count} ({made.topics[topic].msgtype})" in lines


@needs_full_data
def test_foreign_mcap_odometry_plays_remapped_into_the_graph(processes):
    # 97 s of odometry replayed at 10x is 270 messages a second: a queue that never fills.
    listener = TopicListener(Odometry, topics.CAMERA_ODOM)
    try:
        play = processes.start(egomocap("bag", "play", TURTLEBOT, "--topics", "/odom", "/tf", "--remap",
                                        f"/odom:={topics.CAMERA_ODOM}", "--rate", 10, "--wait-for-subscribers", 30),
                               name="play")
        assert play.wait(90) == 0, processes.output(play)
        expected = [m for _, m in read_messages(TURTLEBOT, "/odom")]
        listener.wait_for(len(expected), 10)
    finally:
        listener.close()
    output = processes.output(play)
    assert len(listener.received) == len(expected) == bag_info(TURTLEBOT).topics["/odom"].count, output
    assert [convert.odometry_to_matrix(m).tolist() for m in listener.received[:50]] == \
        [convert.odometry_to_matrix(m).tolist() for m in expected[:50]]
    assert listener.received[-1].header == expected[-1].header
    assert "skipping /tf: no Python message type for tf2_msgs/msg/TFMessage" in output, output
    assert f"/odom -> {topics.CAMERA_ODOM}: {len(expected)}" in output, output


@needs_full_data
def test_a_bag_of_types_not_installed_is_skipped_with_warnings():
    result = run("bag", "play", TF_EXAMPLE)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert {line.split(":")[1].strip() for line in lines[:-1]} == {"warning"}
    assert sum("skipping /tf" in line for line in lines) == 2  # /tf and /tf_static
    assert lines[-1] == f"egomocap bag: error: bag {TF_EXAMPLE}: nothing to play (every topic was skipped: see the warnings)"


@pytest.mark.parametrize("name, suffix", [("png", ".db3"), ("raw", ".mcap")])
@pytest.mark.ros
def test_a_bag_cut_short_plays_what_precedes_the_cut_then_exits_1(bags, tmp_path, name, suffix):
    cut = tmp_path / "cut"
    shutil.copytree(bags[name], cut)
    storage = next(cut.glob(f"*{suffix}"))
    with storage.open("r+b") as file:
        file.truncate(int(storage.stat().st_size * 0.6))
    with Bag(cut) as damaged, Bag(bags[name]) as whole:
        assert damaged.damage
        prefix, everything = [], list(whole.messages())
        with pytest.raises(BagReadError, match=str(storage)):
            for message in damaged.messages():
                prefix.append(message)
    assert 0 < len(prefix) < len(everything) and prefix == everything[:len(prefix)]

    result = run("bag", "play", cut, "--rate", 20)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    error = result.stderr.strip().splitlines()[-1]
    assert error.startswith(f"egomocap bag play: error: {storage}: cut short or damaged ("), error
    assert error.endswith(f"; {len(prefix)} messages played"), error
    assert f": {len(prefix)} messages in " in result.stdout, result.stdout


@pytest.mark.ros
def test_record_with_nothing_published_stops_after_its_duration(tmp_path):
    result = run("bag", "record", "--out", tmp_path / "empty", "--storage", "mcap", "--duration", 1, "/ego/none")
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[-1] == "  /ego/none: 0 (no publisher seen)"
    info = bag_info(tmp_path / "empty")
    assert info.message_count == 0 and info.topics == {}
    again = run("bag", "record", "--out", tmp_path / "empty", "/ego/none")
    assert again.returncode == 2 and "exists already" in again.stderr

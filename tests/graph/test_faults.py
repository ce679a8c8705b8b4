"""Faults over real DDS between processes: the node graph keeps running, every loss is counted,
and the output recovers. Each test measures how long the recovery took (docs/development.md,
"Faults and recovery").

One 12 s bag of the demo clip is made once; the faults are made from it: odometry silent for
5 s, stamps that jump back (a camera clock reset), a chunk of the file corrupted, and the bag
played at twice its rate.
"""

import os
import random
import re
import shutil
import signal
import struct
import time

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Writer

from ego_msgs_py import convert, topics
from egomocap.bags.making import make_bag
from egomocap.bags.reading import BAG_VERSION, STORAGES, Bag, _typestore, message_class, read_messages, received_times
from egomocap.runs.live import live_results, live_run

from data_files import CALIBRATIONS, DEMO_CLIP, LOSSLESS_ESTIMATOR

pytestmark = pytest.mark.ros

FRAMES = 300  # 12 s at 25 fps
FRAME_NS = 40_000_000
SECOND_NS = 10**9


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "bag"
    make_bag(DEMO_CLIP, path, CALIBRATIONS["mo2cap2"], max_frames=FRAMES, storage="mcap")
    return path


def rewrite(source, target, change):
    """A copy of the bag ``source`` whose messages pass through ``change(topic, log_time, msg)``,
    which returns (log_time, msg) or None to leave the message out."""
    with Bag(source) as reader, Writer(target, version=BAG_VERSION, storage_plugin=STORAGES["mcap"]) as writer:
        connections = {}
        for topic, info in reader.topics.items():
            connections[topic] = writer.add_connection(topic, info.msgtype, typestore=_typestore())
        classes = {topic: message_class(info.msgtype) for topic, info in reader.topics.items()}
        for topic, log_time, data in reader.messages():
            changed = change(topic, log_time, deserialize_message(data, classes[topic]))
            if changed is not None:
                writer.write(connections[topic], changed[0], serialize_message(changed[1]))
    return target


def stamp_ns(msg):
    return msg.header.stamp.sec * SECOND_NS + msg.header.stamp.nanosec


def diagnostics_totals(recording, status=topics.OPTIMIZER_STATUS):
    """A node's last /diagnostics figures in the recording, by key (the optimiser's by default)."""
    last = None
    for _, msg in read_messages(recording, topics.DIAGNOSTICS):
        last = convert.diagnostics_figures(msg).get(status, last)
    assert last is not None, f"no /diagnostics of {status!r} recorded"
    return last


def estimator_counts(recording):
    """The estimator node's last totals: (skipped, unusable)."""
    totals = diagnostics_totals(recording, topics.ESTIMATOR_STATUS)
    return int(totals["frames_skipped"]), int(totals["frames_unusable"])


def test_odometry_silent_for_5_s_then_back(bag, tmp_path):
    t0 = min(stamp_ns(m) for _, m in read_messages(bag, topics.CAMERA_ODOM))
    silent = (t0 + 3 * SECOND_NS, t0 + 8 * SECOND_NS)

    def drop_odometry(topic, log_time, msg):
        if topic == topics.CAMERA_ODOM and silent[0] <= stamp_ns(msg) < silent[1]:
            return None
        return log_time, msg

    faulty = rewrite(bag, tmp_path / "silent", drop_odometry)
    run = live_run(faulty, tmp_path, CALIBRATIONS["mo2cap2"], dict(os.environ),
                   progress=lambda line: None, estimator_parameters=LOSSLESS_ESTIMATOR)
    live = live_results(faulty, run.recording)
    assert sorted(live.stamps_out) == list(live.stamps_in)  # every frame out once, none lost
    world = live.world
    assert np.isfinite(world).all()  # the frames without odometry have a pose, held or interpolated
    totals = diagnostics_totals(run.recording)
    assert totals["frames_without_odometry"] >= 5 * 25 - 10
    images = received_times(run.recording, topics.IMAGE_COMPRESSED)
    poses = received_times(run.recording, topics.GLOBAL_POSE)
    latency = {s: (poses[s] - images[s]) / 1e9 for s in images}
    back = min(s for s in images if s >= silent[1])  # the first frame with odometry again
    # Its delay beyond that of the next second's frames: what the fault adds, not the backlog of
    # an estimator that a busy machine slows below 25 fps.
    steady = np.median([latency[s] for s in images if back < s <= back + SECOND_NS])
    extra_s = latency[back] - steady
    print(f"odometry back: its frame's pose {latency[back]:.2f} s after the frame, {extra_s:+.2f} s against "
          f"the next second's frames")
    assert extra_s < 1.0
    error = np.linalg.norm(world - live.gt, axis=-1).mean(axis=-1)  # m, no alignment
    stamps = np.array(live.stamps_in)
    spans = {"before": stamps < silent[0], "silent": (stamps >= silent[0]) & (stamps < silent[1]),
             "after": stamps >= silent[1]}
    median_mm = {name: 1000 * np.median(error[mask]) for name, mask in spans.items()}
    print("odometry silent: median joint error " + ", ".join(f"{name} {mm:.0f} mm" for name, mm in median_mm.items()))
    assert median_mm["after"] < median_mm["silent"], "the pose was not tracked again once odometry came back"


def test_stamps_that_jump_back_start_a_new_stream_and_lose_nothing(bag, tmp_path):
    jump_at, jump_ns = FRAMES // 2, 3 * SECOND_NS

    def reset_clock(topic, log_time, msg):
        t0 = 1_700_000_000 * SECOND_NS
        if stamp_ns(msg) >= t0 + jump_at * FRAME_NS:  # the camera's clock goes back 3 s mid-stream
            shifted = stamp_ns(msg) - jump_ns
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(shifted, SECOND_NS)
        return log_time, msg

    faulty = rewrite(bag, tmp_path / "jump", reset_clock)
    run = live_run(faulty, tmp_path, CALIBRATIONS["mo2cap2"], dict(os.environ),
                   progress=lambda line: None, estimator_parameters=LOSSLESS_ESTIMATOR)
    out = [stamp_ns(m) for _, m in read_messages(run.recording, topics.GLOBAL_POSE)]
    played = [stamp_ns(m) for _, m in read_messages(faulty, topics.IMAGE_COMPRESSED)]
    assert sorted(out) == sorted(played) and len(out) == FRAMES  # each frame once, both streams
    totals = diagnostics_totals(run.recording)
    assert totals["out_of_order_frames"] == 0 and totals["unmatched_halves"] == 0
    assert totals["streams_flushed"] >= 1
    optimizer_log = (tmp_path / "logs" / "ego_global_optimizer.log").read_text()
    assert re.search(r"odometry went back 2\.9\d\d s: a new odometry stream", optimizer_log), optimizer_log[-2000:]
    assert "Traceback" not in optimizer_log


def mcap_chunks(data):
    """Offsets of the chunk records of an MCAP file (after the magic: opcode, uint64 length, content)."""
    offset, chunks = 8, []
    while offset + 9 <= len(data):
        opcode, length = data[offset], struct.unpack_from("<Q", data, offset + 1)[0]
        if opcode == 0x06:
            chunks.append(offset)
        if opcode == 0x0F:  # the footer
            break
        offset += 9 + length
    return chunks


def test_a_bag_with_a_corrupt_chunk_is_played_around_and_the_graph_goes_on(bag, tmp_path):
    """64 kB garbled in the middle of a chunk (our bags' chunks carry no CRC, so the reader cannot
    tell): the player goes on, the frames whose bytes were hit are counted as unusable by the
    estimator, and the next bag comes through whole."""
    corrupt = tmp_path / "corrupt"
    shutil.copytree(bag, corrupt)
    storage = next(corrupt.glob("*.mcap"))
    data = bytearray(storage.read_bytes())
    chunks = mcap_chunks(data)
    middle = chunks[len(chunks) // 2]
    data[middle + 4096:middle + 4096 + 65536] = random.Random(0).randbytes(65536)  # the same damage each run
    storage.write_bytes(bytes(data))
    run = live_run([corrupt, bag], tmp_path, CALIBRATIONS["mo2cap2"], dict(os.environ),
                   progress=lambda line: None, estimator_parameters=LOSSLESS_ESTIMATOR)
    (corrupt_status, corrupt_output), (good_status, _) = run.plays
    assert corrupt_status in (0, 1) and "Traceback" not in corrupt_output, corrupt_output
    assert good_status == 0
    skipped, unusable = estimator_counts(run.recording)
    out = [stamp_ns(m) for _, m in read_messages(run.recording, topics.GLOBAL_POSE)]
    good = [stamp_ns(m) for _, m in read_messages(bag, topics.IMAGE_COMPRESSED)]
    assert out[-FRAMES:] == good, "the good bag after the corrupt one lost frames"
    first = len(out) - FRAMES  # frames of the corrupt bag given out
    received = diagnostics_totals(run.recording, topics.ESTIMATOR_STATUS)["frames_received"]
    assert first + skipped + unusable == FRAMES, (  # every frame out or counted
        f"{first} out, {skipped} skipped, {unusable} unusable of {FRAMES}; the estimator received {received:.0f} "
        f"of {2 * FRAMES}")
    print(f"corrupt chunk: play status {corrupt_status}, {first} of {FRAMES} frames out, {unusable} unusable, "
          f"{skipped} skipped")
    for log in ("ego_pose_estimator", "ego_global_optimizer"):
        assert "Traceback" not in (tmp_path / "logs" / f"{log}.log").read_text()


def test_images_at_twice_the_rate_for_10_s_are_bounded_and_counted(bag, tmp_path):
    run = live_run(bag, tmp_path, CALIBRATIONS["mo2cap2"], dict(os.environ), rate=2.0,
                   progress=lambda line: None)
    played = len(list(read_messages(bag, topics.IMAGE_COMPRESSED)))
    out = len(list(read_messages(run.recording, topics.GLOBAL_POSE)))
    skipped, _ = estimator_counts(run.recording)
    totals = diagnostics_totals(run.recording)
    lost = totals["unmatched_halves"] + totals["out_of_order_frames"]
    received = diagnostics_totals(run.recording, topics.ESTIMATOR_STATUS)["frames_received"]
    assert out + skipped + lost == played, (  # every frame accounted for
        f"{out} out, {skipped} skipped, {lost} lost and counted, of {played} played; the estimator received "
        f"{received:.0f}")
    print(f"at 2x: {out} of {played} out, {skipped} skipped by the estimator (counted)")


def test_the_optimiser_killed_and_restarted_resumes_its_output(bag, tmp_path):
    killed = {}

    def kill_and_restart_optimizer(graph, player, played, probe):
        if killed:
            return  # the second play: the restarted node must take it whole
        assert probe.wait_until(lambda: probe.count(topics.GLOBAL_POSE) >= 50, 60), "no output before the kill"
        node = graph.nodes["ego_global_optimizer"]
        killed["at"] = time.monotonic_ns()
        os.killpg(node.proc.pid, signal.SIGKILL)
        node.proc.wait()
        graph.restart("ego_global_optimizer")
        killed["back"] = time.monotonic_ns()

    run = live_run([bag, bag], tmp_path, CALIBRATIONS["mo2cap2"], dict(os.environ),
                   progress=lambda line: None, during_play=kill_and_restart_optimizer,
                   estimator_parameters=LOSSLESS_ESTIMATOR)
    assert run.restarts == 1 and [status for status, _ in run.plays] == [0, 0]
    stamps = [stamp_ns(m) for _, m in read_messages(run.recording, topics.GLOBAL_POSE)]
    played = [stamp_ns(m) for _, m in read_messages(bag, topics.IMAGE_COMPRESSED)]
    assert stamps[-FRAMES:] == played, "the play after the restart did not come through whole"
    first = np.array(stamps[:-FRAMES])  # the play during which the optimiser was killed
    assert len(set(first.tolist())) == len(first) and (np.diff(first) > 0).all()  # nothing twice, in order
    gap = np.diff(first)
    assert gap.max() > SECOND_NS, "no gap: was the optimiser killed?"
    resumed = first[np.argmax(gap) + 1]
    images = received_times(run.recording, topics.IMAGE_COMPRESSED)
    poses = received_times(run.recording, topics.GLOBAL_POSE)
    print(f"optimiser down {(killed['back'] - killed['at']) / 1e9:.1f} s; first pose after it "
          f"{(poses[resumed] - images[resumed]) / 1e9:.2f} s after its frame; {FRAMES - len(first)} frames lost")

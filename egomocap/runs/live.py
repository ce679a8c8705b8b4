"""A live run of the node graph around bags: start the graph, record its outputs, play each bag,
wait for the last frames; then the outputs against the ground truth and the latency of each
frame (the demo, the bench, the soak and the integration tests use it)."""

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ego_msgs_py import topics
from ego_msgs_py.lifetime import child_environment
from egomocap.bags.reading import read_messages, received_times
from egomocap.eval.metrics import pose_metrics
from egomocap.runs.graph import NodeGraph, input_parameters
from egomocap.runs.graph_probe import GraphProbe
from egomocap.synth.dataset import FPS

RECORDED_TOPICS = (topics.GLOBAL_POSE, topics.GLOBAL_POSE_REFINED, topics.LOCAL_POSE_OPTIMIZED, topics.GLOBAL_JOINTS,
                   topics.GLOBAL_SKELETON, topics.HEATMAPS, topics.LOCAL_POSE, topics.DIAGNOSTICS,
                   topics.IMAGE_COMPRESSED, topics.CAMERA_ODOM)
PLAYED_TOPICS = (topics.IMAGE_COMPRESSED, topics.CAMERA_ODOM)


def egomocap_command(*args):
    return [sys.executable, "-m", "egomocap.cli", *map(str, args)]


@dataclass
class LiveRun:
    recording: Path
    plays: list           # (exit status, output) of each bag play
    record_output: str
    restarts: int = 0
    cpu_s: dict = None    # package -> CPU seconds (user + system) its node used over the plays; None if restarted


def process_cpu_s(pid):
    """CPU seconds (user + system) a process has used so far (Linux /proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()  # after the command's name
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


SETTLE_TIMEOUT_S = 120.0  # after a play, the most the graph may take to give out its last frames


def live_run(bags, out_dir, calibration, env, rate=1.0, optimizer_parameters=None, during_play=None,
             progress=print, estimator_parameters=None, settle_timeout_s=SETTLE_TIMEOUT_S):
    """The node graph on ``bags`` (one bag or a list, played one after the other): nodes,
    recorder and player as separate processes on ``env`` (which must keep DDS on loopback, see
    :func:`egomocap.runs.ros_env.localhost_environment`). After each play it waits until both nodes
    report that they have finished (:meth:`GraphProbe.wait_until_settled`), so a slow machine
    only takes longer. ``during_play(graph, player, bag, probe)`` may act on the graph while a
    bag plays (the tests restart a node; ``probe`` counts /ego/global_pose);
    ``estimator_parameters`` and ``optimizer_parameters`` override the nodes' parameter files.
    ``calibration`` None: the estimator takes the camera from the bag's CameraInfo, played too.
    Returns a :class:`LiveRun`; the recording is ``out_dir/recording``."""
    from geometry_msgs.msg import PoseArray

    from ego_global_optimizer.node import DEFAULT_PARAMETERS
    out_dir = Path(out_dir)
    recording = out_dir / "recording"
    sliding = (optimizer_parameters or {}).get("latency_mode", DEFAULT_PARAMETERS["latency_mode"]) == "sliding"
    recorded = [t for t in RECORDED_TOPICS if sliding or t != topics.GLOBAL_POSE_REFINED]  # only the sliding mode has it
    played = PLAYED_TOPICS + ((topics.CAMERA_INFO,) if calibration is None else ())
    recorded += [topics.CAMERA_INFO] if calibration is None else []  # its second reader, as each played topic has
    parameters = {"ego_pose_estimator": {**input_parameters("compressed"), **(estimator_parameters or {})},
                  "ego_global_optimizer": dict(optimizer_parameters or {})}
    with NodeGraph(calibration, out_dir / "logs", parameters=parameters, env=env) as graph, \
            GraphProbe(env, "egomocap_live_run") as probe:
        probe.watch(PoseArray, topics.GLOBAL_POSE, topics.POSE_DEPTH * 4)
        began = time.monotonic()
        graph.start()
        progress(f"demo: node graph up in {time.monotonic() - began:.1f} s (logs in {out_dir / 'logs'})")
        record_log = open(out_dir / "logs" / "record.log", "w+")
        recorder = subprocess.Popen(egomocap_command("bag", "record", "--out", recording, "--storage", "mcap",
                                                     *recorded),
                                    stdout=record_log, stderr=subprocess.STDOUT, env=child_environment(env),
                                    process_group=0)  # out of Ctrl-C's reach: it stops after the play
        try:
            # The recorder on every topic; the nodes too on the inputs and the estimator's outputs.
            expected = {t: 1 for t in recorded} | {t: 2 for t in played} | {topics.HEATMAPS: 2, topics.LOCAL_POSE: 2}
            if not probe.wait_for_subscriptions(expected, 30.0):
                raise RuntimeError("the recorder did not subscribe within 30 s:\n" + _tail(record_log))
            plays = []
            nodes = {package: (node.proc.pid, process_cpu_s(node.proc.pid)) for package, node in graph.nodes.items()}
            for bag in [bags] if isinstance(bags, (str, Path)) else bags:
                # Each played topic has two subscribers (a node and the recorder): wait until the
                # player's publishers have matched both, or the first frames would be lost.
                play = egomocap_command("bag", "play", bag, "--rate", rate, "--topics", *played,
                                        "--wait-for-subscribers", 30, "--min-subscribers", 2)
                player = subprocess.Popen(play, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          env=child_environment(env), text=True)
                if during_play is not None:
                    during_play(graph, player, bag, probe)
                output = player.communicate()[0]
                plays.append((player.returncode, output))
                if player.returncode != 0:
                    progress(f"demo: bag play exited with status {player.returncode}:\n{plays[-1][1]}")
                ended = time.monotonic()
                if not probe.wait_until_settled(ended, settle_timeout_s):
                    progress(f"demo: warning: the nodes had not finished {settle_timeout_s:g} s after the play "
                             f"(estimator {probe.latest(topics.ESTIMATOR_STATUS)}, optimiser "
                             f"{probe.latest(topics.OPTIMIZER_STATUS)})")
            cpu_s = {package: round(process_cpu_s(pid) - before, 2)
                     if graph.nodes[package].proc.pid == pid and graph.nodes[package].running() else None
                     for package, (pid, before) in nodes.items()}  # a restarted node's first life is gone
        finally:
            recorder.send_signal(2)
            try:
                recorder.wait(60)
            except subprocess.TimeoutExpired:
                recorder.kill()
                recorder.wait()
        record_output = _tail(record_log, 10_000)
        if recorder.returncode != 0:
            raise RuntimeError(f"bag record exited with status {recorder.returncode}:\n{record_output}")
        exited = graph.exited()
        if exited:
            raise RuntimeError(f"node exited during the run: {exited}; logs in {out_dir / 'logs'}")
        restarts = sum(node.starts - 1 for node in graph.nodes.values())
    return LiveRun(recording, plays, record_output, restarts, cpu_s)


def _tail(log, size=3000):
    log.flush()
    log.seek(0)
    return log.read()[-size:]


@dataclass
class LiveResults:
    stamps_in: np.ndarray           # (N,) ns: the frames played
    stamps_out: list                # ns of each /ego/global_pose, in arrival order
    world: np.ndarray               # (N, 15, 3) live global pose per frame played; NaN where none came
    gt: np.ndarray                  # (N, 15, 3)
    latency_ms: np.ndarray          # per frame with both an image and a pose received
    metrics: dict                   # REPORT keys over the frames with a pose


def live_results(bag, recording):
    """What the recording says about the run on ``bag``: per-frame poses, metrics, latency."""
    from ego_msgs_py import convert
    def stamp_ns(msg):
        return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec

    gt = {stamp_ns(m): convert.pose_array_to_joints(m) for _, m in read_messages(bag, topics.GT_GLOBAL_POSE)}
    stamps_in = np.array(sorted(stamp_ns(m) for _, m in read_messages(bag, topics.IMAGE_COMPRESSED)))
    world = np.full((len(stamps_in), 15, 3), np.nan)
    index = {int(s): i for i, s in enumerate(stamps_in)}
    stamps_out = []
    for _, msg in read_messages(recording, topics.GLOBAL_POSE):
        stamp = stamp_ns(msg)
        stamps_out.append(stamp)
        if stamp in index and len(msg.poses):
            world[index[stamp]] = convert.pose_array_to_joints(msg)
    latency = topic_latency_ms(recording, topics.GLOBAL_POSE)
    truth = np.stack([gt[int(s)] for s in stamps_in])
    finite = np.isfinite(world).all(axis=(1, 2))
    metrics = pose_metrics(world[finite], truth[finite], FPS) if finite.sum() >= 3 else {}
    return LiveResults(stamps_in, stamps_out, world, truth, latency, metrics)


def topic_latency_ms(recording, topic):
    """Per frame with both received: its message on ``topic`` received minus its image received (ms)."""
    images, outputs = received_times(recording, topics.IMAGE_COMPRESSED), received_times(recording, topic)
    return np.array([(outputs[s] - images[s]) / 1e6 for s in images if s in outputs])


def latency_figures(latency_ms):
    if not len(latency_ms):
        return {"latency_ms_p50": None, "latency_ms_p95": None, "latency_ms_max": None}
    return {"latency_ms_p50": round(float(np.percentile(latency_ms, 50)), 1),
            "latency_ms_p95": round(float(np.percentile(latency_ms, 95)), 1),
            "latency_ms_max": round(float(np.max(latency_ms)), 1)}

"""`egomocap demo`: the whole system on a held-out clip, as a user runs it.

1. ``bag make``: the demo clip (CMU subject 02, the test split: never seen in training or
   tuning) -> a rosbag2 of PNG fisheye frames, simulated SLAM odometry and ground truth;
2. the node graph (:class:`~egomocap.graph.NodeGraph`: estimator and optimiser, separate
   processes over DDS on loopback, a ROS domain of this run's own);
3. ``bag record`` of every output topic (and of the images, whose receive times date the frames),
   a separate process;
4. ``bag play`` of the bag at its recorded timing, a separate process;
5. the live /ego/global_pose against the ground truth with the benchmark's metrics, the
   latency of each frame (image received -> its /ego/global_pose received, both at the
   recorder; and of its /ego/global_pose/refined) and a PNG of the trajectory;
6. the capture as ``capture.bvh`` for avatar tools (`egomocap export`), and how rigid and well
   oriented the published skeleton was after its first 5 s;
7. steps 2-5 again with the optimiser's other latency mode (``segment``), so that the summary
   gives both modes' latency and accuracy side by side (``modes``).

:func:`live_run` (steps 2-4) and :func:`live_results` (step 5) also serve ``egomocap bench``'s
latency figures and the integration test.
"""

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ego_msgs_py import topics
from ego_msgs_py.lifetime import child_environment
from egomocap.dataset import FPS

DEMO_CLIP = Path("mocap") / "cmu_asfamc" / "subjects" / "02" / "02_10.amc"  # in the repository data
DEMO_SECONDS = 20.0
RECORDED_TOPICS = (topics.GLOBAL_POSE, topics.GLOBAL_POSE_REFINED, topics.LOCAL_POSE_OPTIMIZED, topics.GLOBAL_JOINTS,
                   topics.GLOBAL_SKELETON, topics.HEATMAPS, topics.LOCAL_POSE, topics.DIAGNOSTICS,
                   topics.IMAGE_COMPRESSED, topics.CAMERA_ODOM)
PLAYED_TOPICS = (topics.IMAGE_COMPRESSED, topics.CAMERA_ODOM)
METRIC_KEYS = ("global_mpjpe_mm", "pa_mpjpe_mm", "ba_mpjpe_mm", "accel_error_mm_s2", "foot_skate_mm")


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
    :func:`egomocap.ros_env.localhost_environment`). After each play it waits until both nodes
    report that they have finished (:meth:`GraphProbe.wait_until_settled`), so a slow machine
    only takes longer. ``during_play(graph, player, bag, probe)`` may act on the graph while a
    bag plays (the tests restart a node; ``probe`` counts /ego/global_pose);
    ``estimator_parameters`` and ``optimizer_parameters`` override the nodes' parameter files.
    ``calibration`` None: the estimator takes the camera from the bag's CameraInfo, played too.
    Returns a :class:`LiveRun`; the recording is ``out_dir/recording``."""
    from geometry_msgs.msg import PoseArray

    from egomocap.graph import NodeGraph, input_parameters
    from egomocap.graph_probe import GraphProbe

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
    from egomocap.bags import read_messages
    from egomocap.metrics import pose_metrics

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
    from egomocap.bags import received_times

    images, outputs = received_times(recording, topics.IMAGE_COMPRESSED), received_times(recording, topic)
    return np.array([(outputs[s] - images[s]) / 1e6 for s in images if s in outputs])


def latency_figures(latency_ms):
    if not len(latency_ms):
        return {"latency_ms_p50": None, "latency_ms_p95": None, "latency_ms_max": None}
    return {"latency_ms_p50": round(float(np.percentile(latency_ms, 50)), 1),
            "latency_ms_p95": round(float(np.percentile(latency_ms, 95)), 1),
            "latency_ms_max": round(float(np.max(latency_ms)), 1)}


def summary_table(summary):
    rows = [("frames in (images played)", summary["frames_in"]),
            ("/ego/global_pose messages", summary["global_pose_msgs"]),
            ("frames without a pose", summary["frames_without_pose"])]
    rows += [(key, f"{summary[key]:.1f}") for key in METRIC_KEYS if summary.get(key) is not None]
    # With both modes run, each mode's row gives its latency (the default mode's is the top level's).
    shown = ("latency_ms_max",) if summary.get("modes") else ("latency_ms_p50", "latency_ms_p95", "latency_ms_max")
    rows += [(key.replace("_", " "), f"{summary[key]:.1f}" if summary[key] is not None else "n/a") for key in shown]

    def pair(first, second):
        return " / ".join("n/a" if value is None else f"{value:.1f}" for value in (first, second))

    for mode, figures in summary.get("modes", {}).items():
        rows += [(f"{mode} mode: latency p50 / p95 (ms)", pair(figures["latency_ms_p50"], figures["latency_ms_p95"])),
                 (f"{mode} mode: global / PA-MPJPE (mm)", pair(figures["global_mpjpe_mm"], figures["pa_mpjpe_mm"]))]
        if "refined_latency_ms_p50" in figures:
            rows.append((f"{mode} mode: /refined latency p50 / p95 (ms)",
                         pair(figures["refined_latency_ms_p50"], figures["refined_latency_ms_p95"])))
    skeleton = summary.get("skeleton_after_5_s")
    if skeleton:
        rows += [("bone length std after 5 s (mm, largest)", f"{skeleton['bone_length_std_mm_max']:.3f}"),
                 ("bone axis error after 5 s (deg, p99)", f"{skeleton['orientation_error_deg_p99']:.3f}")]
    width = max(len(name) for name, _ in rows)
    lines = [f"| {'live run: ' + summary['clip']:<{width}} | value |", f"|{'-' * (width + 2)}|-------|"]
    lines += [f"| {name:<{width}} | {value} |" for name, value in rows]
    return "\n".join(lines)


def run_demo(out, mocap=None, calibration=None, seconds=DEMO_SECONDS, progress=print):
    from egomocap.bags import make_bag
    from egomocap.export import recording_poses, rigidity_figures, write_bvh
    from egomocap.paths import REPOSITORY_DATA, default_calibration
    from egomocap.plots import trajectory_with_skeletons
    from egomocap.ros_env import claim_domain_id, localhost_environment

    out = Path(out)
    mocap = Path(mocap) if mocap else REPOSITORY_DATA / DEMO_CLIP
    calibration = Path(calibration) if calibration else default_calibration()
    if not mocap.is_file():
        raise ValueError(f"--mocap {mocap}: no such file")
    if not seconds > 0:
        raise ValueError(f"--seconds must be positive (got {seconds})")
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"--out {out}: exists and is not empty (the demo does not overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    began = time.monotonic()
    bag = out / "bag"
    made = make_bag(mocap, bag, calibration, max_frames=int(round(seconds * FPS)), storage="mcap")
    progress(made.line())
    from ego_global_optimizer.node import DEFAULT_PARAMETERS

    default_mode = DEFAULT_PARAMETERS["latency_mode"]
    other_mode = "segment" if default_mode == "sliding" else "sliding"
    lease = claim_domain_id()
    try:
        env = localhost_environment(lease.domain_id)
        run = live_run(bag, out, calibration, env, progress=progress)
        progress(f"demo: again with latency_mode {other_mode}, for the summary's side-by-side figures")
        other = live_run(bag, out / other_mode, calibration, env, optimizer_parameters={"latency_mode": other_mode},
                         progress=progress)
    finally:
        lease.release()
    results = live_results(bag, run.recording)
    finite = np.isfinite(results.world).all(axis=(1, 2))
    summary = {"clip": mocap.stem, "mocap": str(mocap), "calibration": str(calibration),
               "frames_in": int(len(results.stamps_in)), "global_pose_msgs": len(results.stamps_out),
               "frames_without_pose": int((~finite).sum()),
               **{key: results.metrics.get(key) for key in METRIC_KEYS},
               **latency_figures(results.latency_ms), "latency_mode": default_mode}
    modes = {}
    for mode, live in ((default_mode, run), (other_mode, other)):
        mode_results = results if live is run else live_results(bag, live.recording)
        modes[mode] = {**latency_figures(mode_results.latency_ms),
                       **{key: mode_results.metrics.get(key) for key in METRIC_KEYS[:4]},
                       "cpu_ms_per_frame": {package: None if seconds is None else round(1000 * seconds / len(results.stamps_in), 1)
                                            for package, seconds in live.cpu_s.items()}}
        if mode == "sliding":
            refined = latency_figures(topic_latency_ms(live.recording, topics.GLOBAL_POSE_REFINED))
            modes[mode].update({key.replace("latency", "refined_latency"): value for key, value in refined.items()})
    summary["modes"] = modes
    stamps, joints, orientations = recording_poses(run.recording)
    write_bvh(out / "capture.bvh", stamps, joints)
    summary["skeleton_after_5_s"] = rigidity_figures(stamps, joints, orientations)
    summary["seconds"] = round(time.monotonic() - began, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    trajectory_with_skeletons(results.gt, {"live /ego/global_pose": results.world}, out / "trajectory.png", every=50,
                              title=f"egomocap demo: {mocap.stem}, live output against ground truth")
    progress(summary_table(summary))
    progress(f"demo: {summary['seconds']:.0f} s in all; {out / 'summary.json'}, {out / 'trajectory.png'}, "
             f"{out / 'capture.bvh'}, {run.recording}")
    return summary


def add_demo_command(commands):
    parser = commands.add_parser("demo", help="bag make -> node graph -> play -> record -> metrics, on the demo clip")
    parser.add_argument("--out", default="demo_out", help="output folder (default demo_out/; must be new or empty)")
    parser.add_argument("--mocap", help=f"mocap clip (default: data/{DEMO_CLIP}, a held-out test clip)")
    parser.add_argument("--calibration", help="the camera's calibration, any form of docs/cameras.md (default: the Mo2Cap2 rig)")
    parser.add_argument("--seconds", type=float, default=DEMO_SECONDS, help="how much of the clip (default 20)")
    parser.set_defaults(run=lambda args: run_demo(args.out, args.mocap, args.calibration, args.seconds) and None)

"""`egomocap soak --minutes N`: the demo bag replayed back to back through launched nodes.

The node graph (:class:`~egomocap.runs.graph.NodeGraph`) runs for the whole soak; the bag of the demo
clip is played into it again and again (``bag play``, a separate process each time) until N
minutes have passed. A probe in this process (:class:`~egomocap.runs.graph_probe.GraphProbe`) takes
the stamps of every image played and of every /ego/global_pose, with their receive times, so
nothing is recorded and a long soak needs no disk; after each play it waits until both nodes
report that they have finished. It reports, per replay, frames in and out, the frames the
estimator counted as skipped (its /diagnostics), the latency (image received -> its /ego/global_pose received) and
each node's resident memory; and, over the soak, the memory growth after warm-up (the first
replay) and the frames lost without being counted.
"""

import json
import subprocess
import threading
import time
from pathlib import Path

import numpy as np

from ego_msgs_py import topics
from ego_msgs_py.lifetime import child_environment
from egomocap.bags.making import make_bag
from egomocap.data.paths import REPOSITORY_DATA, default_calibration
from egomocap.runs.demo import DEMO_CLIP, DEMO_SECONDS
from egomocap.runs.graph import NodeGraph, input_parameters
from egomocap.runs.graph_probe import GraphProbe
from egomocap.runs.live import SETTLE_TIMEOUT_S, egomocap_command
from egomocap.runs.ros_env import claim_domain_id, localhost_environment
from egomocap.synth.dataset import FPS

RSS_PERIOD_S = 5.0


def rss_mb(pid):
    """Resident memory of ``pid`` in MB (VmRSS), None once it has gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def soak_probe(env):
    """A probe that watches the images played, the estimator's local poses and the global poses,
    and subscribes to the odometry only so that the player can wait for two subscribers on each
    of its topics."""
    from geometry_msgs.msg import PoseArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CompressedImage

    probe = GraphProbe(env, "egomocap_soak")
    probe.watch(CompressedImage, topics.IMAGE_COMPRESSED, topics.IMAGE_DEPTH * 20)
    probe.subscribe_only(Odometry, topics.CAMERA_ODOM, topics.ODOMETRY_DEPTH)
    probe.watch(PoseArray, topics.LOCAL_POSE, topics.POSE_DEPTH * 4)
    probe.watch(PoseArray, topics.GLOBAL_POSE, topics.POSE_DEPTH * 4)
    return probe


class MemorySampler:
    """Every RSS_PERIOD_S, the resident memory of each node: [(seconds, {package: MB})]."""

    def __init__(self, pids):
        self.pids = pids
        self.samples = []
        self._began = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-rss", daemon=True)
        self._thread.start()

    def sample(self):
        self.samples.append((round(time.monotonic() - self._began, 1),
                             {package: rss_mb(pid) for package, pid in self.pids.items()}))
        return self.samples[-1][1]

    def _run(self):
        while not self._stop.wait(RSS_PERIOD_S):
            self.sample()

    def close(self):
        self._stop.set()
        self._thread.join(5)


def estimator_skipped(probe):
    """The estimator node's running count of skipped frames, from its /diagnostics."""
    figures = probe.latest(topics.ESTIMATOR_STATUS)
    return int(figures["frames_skipped"]) if figures else 0


def run_soak(minutes, out, calibration=None, mocap=None, seconds=DEMO_SECONDS, max_replays=None, progress=print):
    if not minutes > 0:
        raise ValueError(f"--minutes must be positive (got {minutes})")
    if max_replays is not None and max_replays < 1:
        raise ValueError(f"--replays must be at least 1 (got {max_replays})")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"--out {out}: exists and is not empty")
    mocap = Path(mocap) if mocap else REPOSITORY_DATA / DEMO_CLIP
    calibration = Path(calibration) if calibration else default_calibration()
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "bag"
    progress(make_bag(mocap, bag, calibration, max_frames=int(round(seconds * FPS)), storage="mcap").line())
    lease = claim_domain_id()
    try:
        env = localhost_environment(lease.domain_id)
        replays, skipped, rss = _soak(bag, out, calibration, env, minutes, max_replays, progress)
    finally:
        lease.release()
    summary = soak_summary(replays, skipped)
    summary.update({"minutes": minutes, "bag": str(bag), "replays": replays, "rss_mb": rss})
    (out / "soak.json").write_text(json.dumps(summary, indent=2))
    progress(soak_table(summary))
    return summary


def _soak(bag, out, calibration, env, minutes, max_replays, progress):
    """The replays, the estimator's final count of skipped frames, and the memory samples."""
    replays = []
    with soak_probe(env) as probe:
        with NodeGraph(calibration, out / "logs", parameters={"ego_pose_estimator": input_parameters("compressed")},
                       env=env) as graph:
            graph.start()
            sampler = MemorySampler({package: node.proc.pid for package, node in graph.nodes.items()})
            try:
                expected = {topics.IMAGE_COMPRESSED: 2, topics.CAMERA_ODOM: 2, topics.GLOBAL_POSE: 1}
                if not probe.wait_for_subscriptions(expected, 30.0):
                    raise RuntimeError("the nodes and the probe did not all subscribe within 30 s")
                end = time.monotonic() + 60.0 * minutes
                while time.monotonic() < end and (max_replays is None or len(replays) < max_replays):
                    replays.append(_replay(len(replays), bag, env, probe, sampler, progress))
                    if graph.exited():
                        raise RuntimeError(f"node exited during the soak: {graph.exited()}; logs in {out / 'logs'}")
                skipped = estimator_skipped(probe)
            finally:
                sampler.close()
    return replays, skipped, sampler.samples


def _replay(index, bag, env, probe, sampler, progress):
    skipped_before = estimator_skipped(probe)
    began = time.monotonic()
    # Each played topic has two subscribers (a node and the probe): wait for both, or the
    # first frames would go out before the new player's publishers have matched them.
    play = subprocess.run(egomocap_command("bag", "play", bag, "--topics", topics.IMAGE_COMPRESSED,
                                           topics.CAMERA_ODOM, "--wait-for-subscribers", 30,
                                           "--min-subscribers", 2),
                          capture_output=True, text=True, env=child_environment(env))
    if play.returncode != 0:
        raise RuntimeError(f"bag play exited with status {play.returncode}:\n{play.stdout[-2000:]}{play.stderr[-2000:]}")
    if not probe.wait_until_settled(time.monotonic(), SETTLE_TIMEOUT_S):
        progress(f"soak: warning: the nodes had not finished {SETTLE_TIMEOUT_S:g} s after replay {index + 1}")
    images, estimates, poses = (probe.take(t) for t in (topics.IMAGE_COMPRESSED, topics.LOCAL_POSE,
                                                         topics.GLOBAL_POSE))
    latency = np.array([(poses[s] - t) / 1e6 for s, t in images.items() if s in poses])
    memory = sampler.sample()
    record = {"replay": index, "seconds": round(time.monotonic() - began, 1), "frames_in": len(images),
              "estimated": sum(1 for s in images if s in estimates),
              "frames_out": sum(1 for s in images if s in poses),
              "skipped_by_estimator": estimator_skipped(probe) - skipped_before,
              "latency_ms_p50": round(float(np.percentile(latency, 50)), 1) if len(latency) else None,
              "latency_ms_p95": round(float(np.percentile(latency, 95)), 1) if len(latency) else None,
              "rss_mb": {package: round(mb, 1) if mb else None for package, mb in memory.items()}}
    progress(f"soak: replay {index + 1}: {record['frames_in']} frames in, {record['estimated']} estimated, "
             f"{record['frames_out']} out, "
             f"{record['skipped_by_estimator']} skipped, latency p50 {record['latency_ms_p50']} / p95 "
             f"{record['latency_ms_p95']} ms, RSS " + ", ".join(f"{p} {mb} MB" for p, mb in record["rss_mb"].items()))
    return record


def soak_summary(replays, skipped):
    """Totals; each node's memory growth after warm-up (the end of the first replay): the most
    and at the end; the frames lost beyond those the estimator counted as skipped."""
    frames_in = sum(r["frames_in"] for r in replays)
    frames_out = sum(r["frames_out"] for r in replays)
    growth = {}
    for package, warm in (replays[0]["rss_mb"].items() if replays else ()):
        later = [r["rss_mb"][package] for r in replays[1:] if r["rss_mb"][package] is not None]
        growth[package] = {"max": round(max(later) - warm, 1), "end": round(later[-1] - warm, 1)} if later else None
    p50 = [r["latency_ms_p50"] for r in replays if r["latency_ms_p50"] is not None]
    p95 = [r["latency_ms_p95"] for r in replays if r["latency_ms_p95"] is not None]
    return {"replays_done": len(replays), "frames_in": frames_in, "frames_out": frames_out,
            "skipped_by_estimator": skipped, "lost_uncounted": frames_in - frames_out - skipped,
            "rss_growth_after_warmup_mb": growth,
            "latency_ms_p50_median": round(float(np.median(p50)), 1) if p50 else None,
            "latency_ms_p95_max": round(float(np.max(p95)), 1) if p95 else None}


def soak_table(summary):
    rows = [("replays", summary["replays_done"]), ("frames in", summary["frames_in"]),
            ("frames out (/ego/global_pose)", summary["frames_out"]),
            ("skipped, counted by the estimator", summary["skipped_by_estimator"]),
            ("lost without being counted", summary["lost_uncounted"]),
            ("latency p50 (median over replays)", f"{summary['latency_ms_p50_median']} ms"),
            ("latency p95 (worst replay)", f"{summary['latency_ms_p95_max']} ms")]
    rows += [(f"RSS growth after warm-up, {package}", f"max {mb['max']} MB, at the end {mb['end']} MB" if mb else "n/a")
             for package, mb in summary["rss_growth_after_warmup_mb"].items()]
    width = max(len(name) for name, _ in rows)
    lines = [f"| {'soak, ' + str(summary['minutes']) + ' min':<{width}} | value |", f"|{'-' * (width + 2)}|-------|"]
    return "\n".join(lines + [f"| {name:<{width}} | {value} |" for name, value in rows])

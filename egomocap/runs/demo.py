"""`egomocap demo`: the whole system on a held-out clip, as a user runs it.

1. ``bag make``: the demo clip (CMU subject 02, the test split: never seen in training or
   tuning) -> a rosbag2 of PNG fisheye frames, simulated SLAM odometry and ground truth;
2. the node graph (:class:`~egomocap.runs.graph.NodeGraph`: estimator and optimiser, separate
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

Steps 2-5 are :func:`egomocap.runs.live.live_run` and :func:`~egomocap.runs.live.live_results`,
which ``egomocap bench``'s latency figures and the integration tests use too.
"""

import json
import time
from pathlib import Path

import numpy as np

from ego_msgs_py import topics
from egomocap.bags.export import recording_poses, rigidity_figures, write_bvh
from egomocap.bags.making import make_bag
from egomocap.data.paths import REPOSITORY_DATA, default_calibration
from egomocap.eval.plots import trajectory_with_skeletons
from egomocap.runs.live import latency_figures, live_results, live_run, topic_latency_ms
from egomocap.runs.ros_env import claim_domain_id, localhost_environment
from egomocap.synth.dataset import FPS

DEMO_CLIP = Path("mocap") / "cmu_asfamc" / "subjects" / "02" / "02_10.amc"  # in the repository data
DEMO_SECONDS = 20.0


METRIC_KEYS = ("global_mpjpe_mm", "pa_mpjpe_mm", "ba_mpjpe_mm", "accel_error_mm_s2", "foot_skate_mm")
LATENCY_KEYS = ("latency_ms_p50", "latency_ms_p95", "latency_ms_max")
ROW_NAMES = {"global_mpjpe_mm": "Global MPJPE (mm)", "pa_mpjpe_mm": "PA-MPJPE (mm)", "ba_mpjpe_mm": "BA-MPJPE (mm)",
             "accel_error_mm_s2": "acceleration error (mm/s²)", "foot_skate_mm": "foot skate (mm)",
             "latency_ms_p50": "latency p50 (ms)", "latency_ms_p95": "latency p95 (ms)",
             "latency_ms_max": "latency max (ms)"}


def summary_table(summary):
    rows = [("frames in (images played)", summary["frames_in"]),
            ("/ego/global_pose messages", summary["global_pose_msgs"]),
            ("frames without a pose", summary["frames_without_pose"])]
    modes = summary.get("modes") or {}
    # With both modes run, each mode's rows give its latency and MPJPEs; the rest is the default mode's.
    metrics, latency = (METRIC_KEYS[3:], ("latency_ms_max",)) if modes else (METRIC_KEYS, LATENCY_KEYS)
    of_mode = f"{summary['latency_mode']} mode: " if modes else ""
    rows += [(of_mode + ROW_NAMES[key], "n/a" if summary.get(key) is None else f"{summary[key]:.1f}")
             for key in metrics + latency]

    def joined(*values):
        return " / ".join("n/a" if value is None else f"{value:.1f}" for value in values)

    for mode, figures in modes.items():
        rows += [(f"{mode} mode: latency p50 / p95 (ms)", joined(figures["latency_ms_p50"], figures["latency_ms_p95"])),
                 (f"{mode} mode: global / PA / BA-MPJPE (mm)",
                  joined(figures["global_mpjpe_mm"], figures["pa_mpjpe_mm"], figures["ba_mpjpe_mm"]))]
        if "refined_latency_ms_p50" in figures:
            rows.append((f"{mode} mode: /refined latency p50 / p95 (ms)",
                         joined(figures["refined_latency_ms_p50"], figures["refined_latency_ms_p95"])))
    skeleton = summary.get("skeleton_after_5_s")
    if skeleton:
        rows += [("bone length std after 5 s (mm, largest)", f"{skeleton['bone_length_std_mm_max']:.3f}"),
                 ("bone axis error after 5 s (deg, p99)", f"{skeleton['orientation_error_deg_p99']:.3f}")]
    width = max(len(name) for name, _ in rows)
    lines = [f"| {'live run: ' + summary['clip']:<{width}} | value |", f"|{'-' * (width + 2)}|-------|"]
    lines += [f"| {name:<{width}} | {value} |" for name, value in rows]
    return "\n".join(lines)


def run_demo(out, mocap=None, calibration=None, seconds=DEMO_SECONDS, progress=print):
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

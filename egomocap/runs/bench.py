"""`egomocap bench --out BENCH.json`: the performance figures, each a median over repeated runs.

Measured so far: ``estimator_fps`` (:func:`estimator_figures`), ``renderer_fps`` (the anny-mesh
renderer, 256x256 crop, one core, :func:`mesh_renderer_figures`; ``capsule_renderer_fps`` the
capsule renderer the shipped estimator was trained on), ``prior_window_ms`` (encode + decode of one
10-frame window by the shipped local prior, batch 1), ``optimizer_ms_per_segment`` (local + global
stage, default configuration, shipped priors) and ``paper_config_ms_per_segment`` (the paper's
configuration in the same process: conv priors of the paper's size, latent 2048, LBFGS with 25
iterations; its weights are seeded random ones, as the 130 MB trained ones are not shipped, which
changes nothing of the arithmetic), both on the oracle estimates of a real walk,
``rigid_output_ms_per_frame`` (the node's rigid skeleton and orientations per frame, on the same
walk's optimised poses, :func:`rigid_output_ms_per_frame`), the live
latency (:func:`live_latency`: image -> its /ego/global_pose through the node graph over real DDS,
at 25 fps) of each of the optimiser's modes, ``latency_sliding_ms_p50`` / ``_p95`` and
``latency_segment_ms_p50`` / ``_p95``, with the default mode's as ``latency_ms_p50`` /
``latency_ms_p95``, with ``--load N`` the same live runs beside N busy loops
(``latency_under_load``, :func:`latency_under_load`), ``input_remap_ms``
(:func:`input_remap_figures`: a frame of another camera mapped into the model's, the step that
replaces the crop and resize), and ``machine``.
"""

import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

import ego_global_optimizer
from ego_global_optimizer.priors import load_prior
from ego_msgs_py import topics
from egomocap.bags.making import make_bag
from egomocap.bags.reading import read_messages
from egomocap.data.paths import EGOWHOLEMOCAP_CALIBRATION, REPOSITORY_DATA
from egomocap.eval.inputs import prepare_clip
from egomocap.eval.methods import Priors
from egomocap.render import benchmark_renderer
from egomocap.runs.demo import DEMO_CLIP
from egomocap.runs.live import latency_figures, live_results, live_run, topic_latency_ms
from egomocap.runs.load import BusyLoops
from egomocap.runs.ros_env import claim_domain_id, localhost_environment
from egomocap.synth.dataset import build_dataset

SHIPPED_LOCAL_PRIOR = Path(ego_global_optimizer.__file__).parent / "models" / "local_prior.pt"


def machine():
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cores": os.cpu_count(), "cpu": model, "python": platform.python_version(), "torch": str(torch.__version__)}


def median_ms(function, repeats, warmup=5):
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(1000.0 * (time.perf_counter() - start))
    return float(np.median(times))


def prior_window_ms(prior_path=SHIPPED_LOCAL_PRIOR, repeats=200, threads=2):
    torch.set_num_threads(threads)
    prior = load_prior(prior_path)
    window = torch.zeros(1, 10, 15, 3)

    def encode_decode():
        with torch.inference_mode():
            prior.decode(prior.encode(window))
    return median_ms(encode_decode, repeats)


BENCH_CLIP = Path("mocap/cmu_asfamc/subjects/02/02_01.amc")  # in the repository data: a test-split walk (72 frames)


def optimizer_segment_ms(calibration, mocap=None, passes=3, threads=2):
    """Median ms per segment (local + global) of the default and of the paper's configuration,
    side by side in this process, on the oracle estimates and simulated SLAM of a real walk."""
    from dataclasses import replace

    from ego_global_optimizer.optimizer import OptimizerConfig, optimize_sequence
    from ego_global_optimizer.priors import PAPER_CONV, MotionPrior
    torch.set_num_threads(threads)
    from ego_msgs_py.fisheye import load_camera

    camera = load_camera(calibration)
    inputs = prepare_clip(mocap or REPOSITORY_DATA / BENCH_CLIP, calibration)
    priors = Priors()
    torch.manual_seed(0)
    paper = {kind: MotionPrior(kind, PAPER_CONV).eval() for kind in ("local", "global_gravity")}
    runs = {"optimizer_ms_per_segment": (OptimizerConfig(), priors.get("local_prior"), priors.get("global_prior")),
            "paper_config_ms_per_segment": (replace(OptimizerConfig(), iterations=25, line_search="strong_wolfe"),
                                            paper["local"], paper["global_gravity"])}
    figures, results = {}, {}
    for name, (config, local_prior, global_prior) in runs.items():
        segment_ms = []
        for _ in range(passes if name == "optimizer_ms_per_segment" else 1):
            results[name] = optimize_sequence(camera, local_prior, global_prior, inputs.heatmaps,
                                              inputs.local_init, inputs.slam, config)
            segment_ms += results[name].timing.total_ms
        figures[name] = round(float(np.median(segment_ms)), 2)
    figures["paper_to_default_ratio"] = round(figures["paper_config_ms_per_segment"]
                                              / figures["optimizer_ms_per_segment"], 1)
    default = results["optimizer_ms_per_segment"]
    figures["rigid_output_ms_per_frame"] = rigid_output_ms_per_frame(default.world, default.local,
                                                                     OptimizerConfig().stride)
    return figures


def rigid_output_ms_per_frame(world, local, batch, fps=25.0):
    """Median ms per frame of the optimiser node's avatar output (AvatarStream: the rigid fit and
    the orientations of world and local pose), fed as the node feeds it, a segment's new frames at
    a time, over the batches after the skeleton froze (here after 25 frames, every joint taken as
    confident, rather than 5 s: the bench walk is 2.9 s long; the cost does not depend on when)."""
    from ego_global_optimizer.rigid import AvatarStream, SkeletonSettings

    stream, times = AvatarStream(SkeletonSettings(freeze_after_s=0.0)), []
    for start in range(0, len(world) - batch + 1, batch):
        frames = slice(start, start + batch)
        began = time.perf_counter()
        poses = stream.poses(np.arange(start, start + batch) / fps, world[frames], local[frames])
        if poses[0].rigid:
            times.append(1000.0 * (time.perf_counter() - began) / batch)
    if not times:
        raise ValueError(f"the bench clip ({len(world)} frames) is too short for the skeleton to freeze")
    return round(float(np.median(times)), 3)


def input_remap_figures(repeats=200, threads=2):
    """``input_remap_ms``: median ms of mapping one RGB frame of the EgoWholeMocap rig (the same
    lens size, its centre 45 px left) into the shipped network's input, on ``threads`` OpenCV
    threads (:class:`~ego_pose_estimator.camera_remap.InputRemap`); beside it ``input_crop_ms``,
    the crop and area resize a frame of the training camera takes instead, and
    ``input_remap_table_ms``, the table's one-off build per calibration."""
    import cv2

    from ego_msgs_py.crop import MO2CAP2_CROP, heatmap_camera
    from ego_msgs_py.fisheye import load_camera
    from ego_pose_estimator.camera_remap import InputRemap

    camera = load_camera(EGOWHOLEMOCAP_CALIBRATION)
    began = time.perf_counter()
    remap = InputRemap(camera, heatmap_camera(), MO2CAP2_CROP)
    table_ms = 1000.0 * (time.perf_counter() - began)
    frame = np.random.default_rng(0).integers(0, 256, (camera.height, camera.width, 3), dtype=np.uint8)
    x0, y0 = MO2CAP2_CROP.origin.astype(int)
    side, size = MO2CAP2_CROP.crop_size, (MO2CAP2_CROP.input_size,) * 2
    previous = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        figures = {"input_remap_ms": median_ms(lambda: remap(frame), repeats),
                   "input_crop_ms": median_ms(lambda: cv2.resize(frame[y0:y0 + side, x0:x0 + side], size,
                                                                 interpolation=cv2.INTER_AREA), repeats)}
    finally:
        cv2.setNumThreads(previous)
    return {key: round(value, 3) for key, value in figures.items()} | {"input_remap_table_ms": round(table_ms, 1)}


def estimator_figures(calibration, repeats=9, frames=40, threads=2, compare_model=None):
    """``estimator_fps``: the shipped estimator as the node runs it (torch, BatchNorm folded,
    channels-last), batch 1, ``threads`` threads, a full 1280x1024 frame's crop, resize and
    normalisation and the peak decoding included; median over ``repeats`` runs of the median
    frame rate of ``frames`` frames. Beside it the same network exported to ONNX and run by ONNX
    Runtime, the plain eval-mode network without the inference preparation, and the shipped one
    with the flip test (``estimator_fps_flip_test``), interleaved with it run by run so that a
    busy machine slows all alike. ``compare_model``: another network file (e.g. the one the shipped
    network replaced), measured in the same runs under torch and ONNX Runtime
    (``compared_model``)."""
    import tempfile

    from ego_msgs_py.fisheye import load_camera
    from ego_pose_estimator.estimator import SHIPPED_MODEL, PoseEstimator, estimator_fps, export_model, load_estimator
    from ego_pose_estimator.network import load_model, parameter_count

    camera = load_camera(calibration)
    network = load_model(SHIPPED_MODEL)
    shipped = PoseEstimator.from_network(network, camera, "shipped")  # what load_estimator("shipped") builds
    plain = PoseEstimator.from_network(network, camera, "plain eval", prepare=False)
    flipped = PoseEstimator.from_network(network, camera, "flip test", flip_test=True)
    with tempfile.TemporaryDirectory() as folder:
        onnx = load_estimator(export_model(network, folder, "onnx"), camera, threads=threads)
        estimators = [("shipped", shipped), ("onnxruntime", onnx), ("plain_eval", plain), ("flip_test", flipped)]
        if compare_model:
            other = load_model(compare_model)
            estimators += [("compared", PoseEstimator.from_network(other, camera, "compared")),
                           ("compared_onnxruntime", load_estimator(export_model(other, folder, "onnx", "compared"),
                                                                   camera, threads=threads))]
        rates = {name: [] for name, _ in estimators}
        for _ in range(repeats):
            for name, estimator in estimators:
                rates[name].append(estimator_fps(estimator, repeats=frames, threads=threads))
    medians = {name: round(float(np.median(values)), 1) for name, values in rates.items()}
    figures = {"estimator_fps": medians["shipped"], "estimator_fps_flip_test": medians["flip_test"],
               "estimator_fps_by_backend": {"torch_fused_channels_last": medians["shipped"],
                                            "onnxruntime": medians["onnxruntime"],
                                            "torch_plain_eval": medians["plain_eval"]}}
    if compare_model:
        figures["compared_model"] = {"file": str(compare_model), "parameters": parameter_count(other),
                                     "estimator_fps": medians["compared"],
                                     "estimator_fps_onnxruntime": medians["compared_onnxruntime"]}
    return figures


# 10 + 8k frames: every frame but the last two leaves in a full segment; those two wait for the
# end-of-stream flush (idle_flush_s), which a live camera never reaches.
LATENCY_FRAMES = 202


# The optimiser node's modes whose live latency is measured, and the parameters that choose them.
LATENCY_MODES = {"sliding": {"latency_mode": "sliding"}, "segment": {"latency_mode": "segment"}}


def _latency_runs(calibration, runs, frames, progress):
    """Per mode of LATENCY_MODES, per run: the graph on a bag of the demo clip (see
    :func:`live_latency`). Each run: latency figures of /ego/global_pose (and of /refined in the
    sliding mode), the frames played, published and counted by the nodes as not published, and
    each node's CPU ms per frame."""
    import tempfile

    results = {mode: [] for mode in LATENCY_MODES}
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        bag = folder / "bag"
        make_bag(REPOSITORY_DATA / DEMO_CLIP, bag, calibration, max_frames=frames, storage="mcap")
        lease = claim_domain_id()
        try:
            env = localhost_environment(lease.domain_id)
            for run in range(runs):
                for mode, parameters in LATENCY_MODES.items():
                    out = folder / f"{mode}{run}"
                    out.mkdir()
                    result = live_run(bag, out, calibration, env, optimizer_parameters=parameters,
                                      progress=lambda line: None)
                    live = live_results(bag, result.recording)
                    published = len(set(live.stamps_in.tolist()) & set(live.stamps_out))
                    record = {**latency_figures(live.latency_ms), "frames_in": len(live.stamps_in),
                              "frames_published": published, "frames_counted": counted_frames(result.recording),
                              "cpu_ms_per_frame": {package: 1000.0 * seconds / frames
                                                   for package, seconds in result.cpu_s.items()}}
                    if mode == "sliding":
                        refined = latency_figures(topic_latency_ms(result.recording, topics.GLOBAL_POSE_REFINED))
                        record.update({f"refined_{key}": value for key, value in refined.items()})
                    results[mode].append(record)
                    progress(f"bench: live run {run + 1}/{runs}, {mode} mode: p50 {record['latency_ms_p50']} / "
                             f"p95 {record['latency_ms_p95']} / max {record['latency_ms_max']} ms")
        finally:
            lease.release()
    return results


def counted_frames(recording):
    """The frames the nodes counted as not published, from their last /diagnostics in ``recording``:
    the estimator's skipped and unusable ones, the optimiser's unmatched, out-of-order and refused."""
    from ego_msgs_py.convert import diagnostics_figures  # the ROS message types, as live.live_results loads them

    last = {}
    for _, msg in read_messages(recording, topics.DIAGNOSTICS):
        last.update(diagnostics_figures(msg))
    estimator, optimizer = last.get(topics.ESTIMATOR_STATUS, {}), last.get(topics.OPTIMIZER_STATUS, {})
    return int(sum(float(estimator.get(key, 0)) for key in ("frames_skipped", "frames_unusable"))
               + sum(float(optimizer.get(key, 0)) for key in ("unmatched_halves", "out_of_order_frames",
                                                                "refused_inputs")))


def _median_cpu(records):
    return {package: round(float(np.median([r["cpu_ms_per_frame"][package] for r in records])), 1)
            for package in records[0]["cpu_ms_per_frame"]}


def live_latency(calibration, runs=3, frames=LATENCY_FRAMES, progress=print):
    """Latency of the node graph: a bag of the demo clip played at its recorded 25 fps into both
    nodes (separate processes, DDS on loopback, a domain of this run's own); per frame, the
    recorder's receive time of its /ego/global_pose minus that of its image. For each of the
    optimiser's LATENCY_MODES, run by run in turn (a busy machine slows both alike): medians over
    ``runs`` runs of each run's p50 and p95, the frames that got no output in any run, and each
    node's CPU time per frame played (user + system, median over the runs)."""
    from ego_global_optimizer.node import DEFAULT_PARAMETERS

    results = _latency_runs(calibration, runs, frames, progress)
    figures = {}
    for mode, records in results.items():
        for q in ("p50", "p95"):
            figures[f"latency_{mode}_ms_{q}"] = round(float(np.median([r[f"latency_ms_{q}"] for r in records])), 1)
        figures[f"latency_{mode}"] = {
            "runs": runs, "frames_per_run": frames, "input_fps": 25.0,
            "frames_dropped": sum(r["frames_in"] - r["frames_published"] for r in records),
            "cpu_ms_per_frame": _median_cpu(records),
            "per_run": [{key: r[key] for key in ("latency_ms_p50", "latency_ms_p95", "latency_ms_max")}
                        for r in records]}
    default = DEFAULT_PARAMETERS["latency_mode"]
    figures["latency_default_mode"] = default
    figures["latency_ms_p50"], figures["latency_ms_p95"] = (figures[f"latency_{default}_ms_p50"],
                                                            figures[f"latency_{default}_ms_p95"])
    return figures


def latency_under_load(calibration, load, runs=3, frames=LATENCY_FRAMES, progress=print):
    """``latency_under_load``: :func:`live_latency`'s runs beside ``load`` busy loops
    (:class:`~egomocap.runs.load.BusyLoops`, started and ended here). Per mode, medians over the
    runs of the latency p50, p95 and max (the sliding mode's /refined too) and of the CPU per
    frame, and the sums over the runs of the frames played, published, counted by the nodes as
    not published, and lost without being counted."""
    with BusyLoops(load):
        results = _latency_runs(calibration, runs, frames, progress)
    block = {"busy_loops": load, "runs": runs, "frames_per_run": frames, "input_fps": 25.0}
    for mode, records in results.items():
        medians = {key: round(float(np.median([r[key] for r in records if r[key] is not None])), 1)
                   for key in records[0] if key.startswith(("latency_ms", "refined_latency_ms"))
                   and any(r[key] is not None for r in records)}
        totals = {key: sum(r[key] for r in records) for key in ("frames_in", "frames_published", "frames_counted")}
        totals["frames_lost_uncounted"] = totals["frames_in"] - totals["frames_published"] - totals["frames_counted"]
        block[mode] = {**medians, **totals, "cpu_ms_per_frame": _median_cpu(records)}
    return {"latency_under_load": block}


def mesh_renderer_figures(calibration, repeats=3):
    """``renderer_fps``: the anny-mesh renderer on one core (render/mesh_renderer.py), chunks of
    25 frames of the repository's walk 007_01 as training renders them, everything included."""
    import tempfile

    # numba, of the render extra: loaded only when meshes are drawn
    from egomocap.render.mesh_renderer import benchmark_mesh_renderer

    with tempfile.TemporaryDirectory() as folder:
        walk = REPOSITORY_DATA / "mocap" / "cmu_bvh_iclone" / "subjects" / "007" / "007_01.bvh"
        manifest = build_dataset([walk], folder, progress=lambda line: None)
        result = benchmark_mesh_renderer(calibration, Path(folder) / manifest["clips"][0]["file"], repeats=repeats)
    return {"renderer_fps": result["frames_per_second"], "renderer": {"mesh": "anny, 13,718 vertices", **result}}


def run_bench(calibration, repeats=9, latency_runs=3, compare_model=None, load=0):
    """Every figure of the module docstring; with ``load`` busy loops also ``latency_under_load``."""
    capsules = benchmark_renderer(calibration, sizes=(256,), repeats=repeats)
    return {
        **estimator_figures(calibration, repeats, compare_model=compare_model),
        **input_remap_figures(),
        **mesh_renderer_figures(calibration),
        "capsule_renderer_fps": capsules["sizes"]["256"]["frames_per_second"],
        "prior_window_ms": round(prior_window_ms(), 3),
        **optimizer_segment_ms(calibration),
        **live_latency(calibration, latency_runs),
        **(latency_under_load(calibration, load, latency_runs) if load else {}),
        "machine": machine(),
    }

"""`egomocap eval` and `egomocap tune`: the offline benchmark (the project's Tables 1 and 2).

Per clip of real mocap: the egocentric views of the virtual head-mounted camera, the estimator's
heatmaps and local poses (``shipped``, the default, or any model file: the network run on the
frames rendered at its input crop, one body and scene per clip, :func:`rendered_estimates`;
``oracle``: ground truth with the documented noise of :mod:`egomocap.eval.oracle`, joint visibility
from the renderer's scene), simulated SLAM (the same seeded odometry as ``egomocap dataset``),
then every method on the same inputs:

- ``slam``: the per-frame local estimate moved to the world by the SLAM pose ("+SLAM");
- ``slam_smooth``: the same, Gaussian-filtered over time, sigma tuned on val ("+SLAM+Smooth");
- ``ours``: local + global optimisation with the shipped conv priors;
- ablations: ``no_local_opt``, ``no_global_opt``, ``no_prior`` (joints optimised directly),
  ``gmm_prior`` (joints with the GMM's likelihood), ``single_frame_vae``, ``gru_vae``,
  ``mlp_vae`` (the shipped ablation priors), ``conventional_reproj`` (squared 2D distance to the
  heatmap peaks instead of heatmap values).

Metrics (:func:`egomocap.eval.metrics.pose_metrics`) per clip, then averaged over clips weighted by
their frames. ``egomocap tune`` chooses the weights on the val split only; the report records
the weights it used.
"""

import functools
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ego_global_optimizer.priors import WINDOW
from ego_pose_estimator.estimator import DECODING, FLIP_TEST
from egomocap.eval.inputs import ClipJob, _check_renderer, estimator_error
from egomocap.eval.methods import Priors, clip_metrics, run_method
from egomocap.eval.metrics import GLOBAL_WINDOW, globally_aligned
from egomocap.eval.plots import error_over_time, trajectory_with_skeletons
from egomocap.render.environment import environment_set
from egomocap.render.sequences import DEFAULT_RENDERER
from egomocap.synth.dataset import FPS

METRIC_KEYS = ("global_mpjpe_mm", "pa_mpjpe_mm", "ba_mpjpe_mm", "accel_error_mm_s2", "foot_skate_mm")
PAPER_ROWS = {  # the paper's Table 1: Global / PA / BA on its dataset, for the Markdown table
    "slam": (141.8, 102.3, 74.46), "slam_smooth": (135.5, 96.37, 70.84), "ours": (119.5, 82.06, 62.07),
    "no_local_opt": (134.7, 96.33, 70.77), "no_global_opt": (123.1, 84.99, 64.10),
    "no_prior": (128.1, 92.31, 68.10), "gmm_prior": (125.0, 90.12, 67.50),
    "single_frame_vae": (122.2, 87.04, 65.58), "gru_vae": (126.7, 86.48, 66.46), "mlp_vae": (122.2, 85.07, 65.05),
    "conventional_reproj": (128.2, 89.97, 67.99),
}
LABELS = {
    "slam": "+SLAM", "slam_smooth": "+SLAM+Smooth", "slam_one_euro": "+SLAM+one-euro filter (causal)",
    "ours": "Ours", "ours_sliding": "Ours, sliding window (causal)", "ours_rigid": "Ours, rigid skeleton (published)",
    "no_local_opt": "w/o local optim.",
    "no_global_opt": "w/o global optim.", "no_prior": "w/o motion prior", "gmm_prior": "GMM prior",
    "single_frame_vae": "single-frame VAE", "gru_vae": "GRU (VIBE/MEVA-style) VAE", "mlp_vae": "MLP VAE",
    "conventional_reproj": "conventional reprojection",
}


def _evaluate_clips(job, paths, methods, candidates, threads, keep):
    """Clips x candidate settings, every method: the worker of :class:`ClipEvaluator` (top level,
    for processes). Returns, per candidate, the list of per-clip results."""
    import torch

    from ego_msgs_py.crop import heatmap_camera

    torch.set_num_threads(threads)
    camera = heatmap_camera()  # the optimiser projects into the heatmaps' grid, as the node does
    priors = Priors()
    per_candidate = [[] for _ in candidates]
    for path in paths:
        inputs = job.inputs(path)
        if inputs is None:
            continue
        error = estimator_error(inputs)
        for results, settings in zip(per_candidate, candidates):
            predictions, metrics, timings, scored, scales, done = {}, {}, {}, {}, {}, {}
            for method in methods:
                world, timing, scale = done[method] = run_method(method, inputs, camera, settings, priors, done)
                metrics[method], scored[method] = clip_metrics(world, inputs)
                timings[method] = timing
                if scale is not None:
                    scales[method] = float(scale[-1])
                if keep:
                    predictions[method] = world.astype(np.float32)
            result = {"name": inputs.name, "path": path, "split": inputs.split, "frames": len(inputs.gt_global),
                      "metrics": metrics, "frames_scored": scored, "timings": timings, "final_scale": scales,
                      "estimator_ms_per_frame": inputs.estimator_ms_per_frame,
                      "estimator_error": error,
                      "slam_tracked_fraction": float(np.isfinite(inputs.slam).all(axis=(1, 2)).mean())}
            if keep:
                result["predictions"], result["gt_global"] = predictions, inputs.gt_global.astype(np.float32)
            results.append(result)
    return per_candidate


class ClipEvaluator:
    """Runs methods on the clips of a split with ``jobs`` worker processes (each clip within one
    worker, so results do not depend on ``jobs``)."""

    def __init__(self, files, calibration, split="all", estimator="oracle", seed=0, jobs=1, max_frames=None,
                 slam_scale=1.0, renderer=DEFAULT_RENDERER, flip_test=FLIP_TEST, decoding=DECODING, environments=None):
        _check_renderer(renderer)
        self.job = ClipJob(str(calibration), split, estimator, seed, max_frames, slam_scale, renderer, flip_test,
                           decoding, str(environments) if environments else None)
        self.files, self.split, self.jobs = [str(f) for f in files], split, max(1, jobs)
        self.threads = 1  # per worker: results do not depend on jobs (thread count changes float sums)
        self.pool = ProcessPoolExecutor(max_workers=self.jobs) if self.jobs > 1 else None
        self.groups = [self.files[i::self.jobs] for i in range(self.jobs)]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.pool is not None:
            self.pool.shutdown()

    def run(self, methods, candidates, keep_predictions=False):
        """Per candidate settings: the per-clip results, in file order."""
        groups = [group for group in self.groups if group]
        work = functools.partial(_evaluate_clips, self.job, methods=tuple(methods), candidates=list(candidates),
                                 threads=self.threads, keep=keep_predictions)
        outputs = list(self.pool.map(work, groups) if self.pool else map(work, groups))
        order = {path: i for i, path in enumerate(self.files)}
        merged = []
        for c in range(len(candidates)):
            results = sorted((r for output in outputs for r in output[c]), key=lambda r: order[r["path"]])
            if not results:
                raise ValueError(f"none of the {len(self.files)} mocap files belongs to the {self.split} split")
            merged.append(results)
        return merged


def aggregate(results, methods):
    """Frame-weighted mean of each metric over clips."""
    table = {}
    for method in methods:
        weights = np.array([r["frames_scored"][method] for r in results], dtype=np.float64)
        table[method] = {key: float(np.average([r["metrics"][method][key] for r in results], weights=weights))
                         for key in METRIC_KEYS}
    return table


def build_report(results, methods, calibration, estimator, settings, seed, slam_scale=1.0, renderer=DEFAULT_RENDERER,
                 flip_test=FLIP_TEST, decoding=DECODING, environments=None):
    table = aggregate(results, methods)
    segment_ms = [ms for r in results for ms in r["timings"].get("ours", [])]
    report = {
        "frames": int(sum(r["frames"] for r in results)),
        "clips": [r["name"] for r in results],
        "calibration": str(calibration),
        "methods": table,
        "estimator": estimator,
        "flip_test": flip_test,
        "decoding": decoding,
        "renderer": renderer,
        "environments": environment_set(str(environments)).record() if environments else None,
        "timing": {
            "optimizer_ms_per_segment": float(np.median(segment_ms)) if segment_ms else None,
            "estimator_ms_per_frame": float(np.average([r["estimator_ms_per_frame"] for r in results],
                                                       weights=[r["frames"] for r in results])),
        },
        # What limits the optimiser's gain: an error that persists over a segment looks like a pose.
        "estimator_local_error": {
            "mpjpe_mm": float(np.average([r["estimator_error"]["mpjpe_mm"] for r in results],
                                         weights=[r["frames"] for r in results])),
            "persistent_share": sum(r["estimator_error"]["persistent_squared_error_m2"] for r in results)
            / sum(r["estimator_error"]["squared_error_m2"] for r in results),
            "segment_frames": WINDOW},
        "settings": asdict(settings),
        "seed": seed,
        "slam_scale": slam_scale,
        "per_clip": {r["name"]: {"split": r["split"], "frames": r["frames"], "metrics": r["metrics"],
                                 "slam_tracked_fraction": r["slam_tracked_fraction"],
                                 **({"final_scale": r["final_scale"]} if r["final_scale"] else {})}
                     for r in results},
    }
    if settings.optimizer.scale_mode == "body" and "ours" in table:
        # The body's estimate of metres per odometry unit at each clip's end, against the truth.
        errors = [100.0 * abs(r["final_scale"]["ours"] * slam_scale - 1.0) for r in results]
        estimated = [e for e, r in zip(errors, results) if r["final_scale"]["ours"] != 1.0 or slam_scale == 1.0]
        report["scale_from_body"] = {
            "true_scale": 1.0 / slam_scale,
            "clips_with_an_estimate": len(estimated), "clips": len(results),
            "median_error_percent": float(np.median(estimated)) if estimated else None,
            "max_error_percent": float(np.max(estimated)) if estimated else None}
    if "slam" in table and "ours" in table:
        report["ours_vs_slam_percent"] = {
            key: 100.0 * (table["ours"][key] / table["slam"][key] - 1.0) for key in METRIC_KEYS}
    return report


def markdown_table(report):
    """The report as Markdown: methods x metrics, with the paper's figures beside ours."""
    lines = [f"Benchmark: {len(report['clips'])} clips, {report['frames']} frames, estimator: "
             f"{report['estimator']}{' with the flip test' if report.get('flip_test') else ''}"
             f"{' decoding mean rays' if report.get('decoding') == 'mean' else ''}, "
             f"calibration: {Path(report['calibration']).name}, "
             f"renderer: {report['renderer']}", "",
             "| method | Global MPJPE (mm) | PA-MPJPE (mm) | BA-MPJPE (mm) | accel. error (m/s²) | foot skate (mm/frame) "
             "| paper Global / PA / BA |",
             "|---|---|---|---|---|---|---|"]
    for method, row in report["methods"].items():
        paper = PAPER_ROWS.get(method)
        lines.append(f"| {LABELS.get(method, method)} | {row['global_mpjpe_mm']:.1f} | {row['pa_mpjpe_mm']:.1f} | "
                     f"{row['ba_mpjpe_mm']:.1f} | {row['accel_error_mm_s2'] / 1000.0:.2f} | {row['foot_skate_mm']:.1f} | "
                     + (" / ".join(f"{v:g}" for v in paper) if paper else "–") + " |")
    if "ours_vs_slam_percent" in report:
        change = report["ours_vs_slam_percent"]
        lines += ["", "Ours against +SLAM: " + ", ".join(
            f"{key.replace('_mm_s2', '').replace('_mm', '')} {value:+.1f} %" for key, value in change.items())
            + " (paper: Global −15.7 %, PA −19.8 %, BA −16.6 %)."]
    if "estimator_local_error" in report:
        error = report["estimator_local_error"]
        lines += ["", f"Estimator, local pose: MPJPE {error['mpjpe_mm']:.1f} mm; "
                      f"{100.0 * error['persistent_share']:.1f} % of its squared error is the mean error of each "
                      f"{error['segment_frames']}-frame segment, which persists across it."]
    timing = report["timing"]
    if timing.get("optimizer_ms_per_segment") is not None:
        lines += ["", f"Optimiser: {timing['optimizer_ms_per_segment']:.1f} ms per segment (median, local + global; "
                      "`egomocap bench` gives the figure on an idle machine)."]
    return "\n".join(lines) + "\n"


def per_frame_errors(prediction, gt):
    """Per-frame mean joint error (mm) after the Global-MPJPE alignment."""
    finite = np.isfinite(prediction).all(axis=(1, 2))
    errors = np.full(len(gt), np.nan)
    aligned = globally_aligned(prediction[finite], gt[finite], GLOBAL_WINDOW)
    errors[finite] = 1000.0 * np.linalg.norm(aligned - gt[finite], axis=-1).mean(-1)
    return errors


def write_outputs(report, results, out, save_predictions=None):
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    markdown = out.with_suffix(".md")
    markdown.write_text(markdown_table(report))
    # The pictures show the clip whose wearer travels farthest: the global trajectory says most there.
    shown_clip = max(results, key=lambda r: float(np.linalg.norm(np.diff(r["gt_global"][:, 0, :2], axis=0), axis=-1).sum()))
    shown = [m for m in ("slam", "slam_smooth", "ours") if m in shown_clip["predictions"]] \
        or list(shown_clip["predictions"])[:3]  # a run of other methods shows its own
    error_over_time({LABELS[m]: per_frame_errors(shown_clip["predictions"][m], shown_clip["gt_global"]) for m in shown},
                    FPS, out.with_name(out.stem + "_error_over_time.png"),
                    title=f"{shown_clip['name']}: per-frame joint error after the Global-MPJPE alignment")
    gt = shown_clip["gt_global"]
    # Skeletons of one Global-MPJPE window (4 s), the one the wearer travels farthest in: readable.
    step = np.linalg.norm(np.diff(gt[:, 0, :2], axis=0), axis=-1)
    start = max(range(0, max(1, len(gt) - GLOBAL_WINDOW + 1), 25), key=lambda s: step[s:s + GLOBAL_WINDOW].sum())
    window = slice(start, start + GLOBAL_WINDOW)
    aligned = {LABELS[m]: _aligned_or_nan(shown_clip["predictions"][m][window], gt[window]) for m in shown}
    trajectory_with_skeletons(gt[window], aligned, out.with_name(out.stem + "_trajectory.png"), every=10,
                              title=f"{shown_clip['name']}, {start / FPS:.0f}-{(start + len(gt[window])) / FPS:.0f} s: "
                                    "global skeletons every 0.4 s (aligned)")
    if save_predictions:
        folder = Path(save_predictions)
        folder.mkdir(parents=True, exist_ok=True)
        for r in results:
            np.savez_compressed(folder / f"{r['name']}.npz", gt_global=r["gt_global"], **r["predictions"])
    return markdown


def _aligned_or_nan(prediction, gt):
    finite = np.isfinite(prediction).all(axis=(1, 2))
    out = np.full_like(gt, np.nan, dtype=np.float64)
    out[finite] = globally_aligned(prediction[finite], gt[finite], GLOBAL_WINDOW)
    return out

"""`egomocap tune`: the optimiser's weights and the baselines' filter settings chosen on the val
split only, by coordinate search over factors of the current values."""

from dataclasses import replace

import numpy as np

from egomocap.eval.benchmark import aggregate
from egomocap.eval.methods import default_settings


def tuning_objective(table, method="ours"):
    """What tuning minimises: the mean of the three MPJPEs (mm)."""
    row = table[method]
    return (row["global_mpjpe_mm"] + row["pa_mpjpe_mm"] + row["ba_mpjpe_mm"]) / 3.0


TUNED_WEIGHTS = {"local_weights": ("reprojection", "smooth", "bone", "continuity"),
                 "global_weights": ("smooth", "bone", "continuity")}
WEIGHT_FACTORS = (0.25, 0.5, 2.0, 4.0)
ITERATIONS = (1, 2, 3, 4, 6)
OUTPUT_SIGMAS = (0.0, 0.75, 1.0, 1.5)  # frames; the filter reaches the overlap's 2 frames either way
SMOOTH_SIGMAS = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)
# Around the one-euro filter's usual 1 Hz and beta 0.5, wide enough that val's best (5 Hz and beta
# 0, docs/benchmark.md) lies inside the grid.
ONE_EURO_MIN_CUTOFFS_HZ = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
ONE_EURO_BETAS = (0.0, 0.1, 0.3, 0.5, 1.0, 2.0, 5.0)
SINGLE_WEIGHT_FACTORS = (0.01, 0.1, 0.3, 3.0, 10.0, 100.0)


def _with_weight(settings, stage, name, value):
    weights = replace(getattr(settings.optimizer, stage), **{name: value})
    return replace(settings, optimizer=replace(settings.optimizer, **{stage: weights}))


def tune(evaluator, start=None, sweeps=2, progress=print):
    """Coordinate search of the settings on the evaluator's clips (the val split): the weights of
    "ours", its descent iterations and its output filter's sigma by the mean of the three MPJPEs,
    then the smoothing sigma of "+SLAM+Smooth", the one-euro filter's two parameters, the
    conventional reprojection weight and the GMM weight, each for its own method ("ours_sliding"
    shares the weights of "ours"). Returns (settings, record of every candidate tried)."""
    settings = start or default_settings()
    record = []

    def best_of(method, candidates, labels, current, current_score):
        scores = [tuning_objective(aggregate(r, [method]), method) for r in evaluator.run([method], candidates)]
        for label, score in zip(labels, scores):
            record.append({"method": method, "candidate": label, "objective_mm": round(score, 3)})
        best = int(np.argmin(scores))
        if scores[best] < current_score:
            progress(f"tune {method}: {labels[best]} -> {scores[best]:.2f} mm (was {current_score:.2f})")
            return candidates[best], scores[best]
        return current, current_score

    results = evaluator.run(["ours"], [settings])[0]
    score = tuning_objective(aggregate(results, ["ours"]))
    record.append({"method": "ours", "candidate": "start", "objective_mm": round(score, 3)})
    progress(f"tune ours: start {score:.2f} mm")
    for _ in range(sweeps):
        for stage, names in TUNED_WEIGHTS.items():
            for name in names:
                value = getattr(getattr(settings.optimizer, stage), name)
                values = [value * f for f in WEIGHT_FACTORS]
                settings, score = best_of("ours", [_with_weight(settings, stage, name, v) for v in values],
                                          [f"{stage}.{name}={v:g}" for v in values], settings, score)
        values = [i for i in ITERATIONS if i != settings.optimizer.iterations]
        settings, score = best_of("ours", [replace(settings, optimizer=replace(settings.optimizer, iterations=i))
                                           for i in values], [f"iterations={i}" for i in values], settings, score)
        values = [v for v in OUTPUT_SIGMAS if v != settings.optimizer.output_sigma_frames]
        settings, score = best_of("ours", [replace(settings, optimizer=replace(settings.optimizer, output_sigma_frames=v))
                                           for v in values], [f"output_sigma_frames={v:g}" for v in values],
                                  settings, score)
    single = (("slam_smooth", "smooth_sigma_frames", lambda v: SMOOTH_SIGMAS),
              ("slam_one_euro", "one_euro_min_cutoff_hz", lambda v: ONE_EURO_MIN_CUTOFFS_HZ),
              ("slam_one_euro", "one_euro_beta", lambda v: ONE_EURO_BETAS),
              ("conventional_reproj", "conventional_reprojection_weight",
               lambda v: [v * f for f in SINGLE_WEIGHT_FACTORS]),
              ("gmm_prior", "gmm_prior_weight", lambda v: [v * f for f in SINGLE_WEIGHT_FACTORS]))
    for method, field_name, grid in single:
        current = getattr(settings, field_name)
        current_score = tuning_objective(aggregate(evaluator.run([method], [settings])[0], [method]), method)
        values = [v for v in grid(current) if v != current]
        settings, _ = best_of(method, [replace(settings, **{field_name: v}) for v in values],
                              [f"{field_name}={v:g}" for v in values], settings, current_score)
    return settings, record

"""`egomocap estimator-report`: an estimator's validation figures and pictures on held-out renders.

For each calibration, every frame of the val split (CMU subjects the training never saw) is
rendered as the network crop (:mod:`egomocap.train.renders`, one look, cached per calibration)
and run through the estimator API (:meth:`PoseEstimator.estimate_crops`, so a TorchScript or
ONNX model's YAML works as well as ours). Figures (:func:`egomocap.train.validation.validation_figures`):
2D error in fisheye pixels (= pixels of the 1024 crop), PCK at 5 % of the crop (51.2 px), 3D
local MPJPE and PA-MPJPE (mm). A calibration other than the training one shows how the
estimator carries to another lens: the bodies, motions and scenes are the same, only the camera differs.

Writes ``OUT/ESTIMATOR.json`` (figures per calibration, and per environment set), ``OUT/ESTIMATOR.md``
(the tables), ``OUT/ESTIMATOR_val.png``: the same val frames in each calibration (a row each),
ground-truth skeleton in green and the prediction in magenta, and ``OUT/ESTIMATOR_sheet.png``: a
contact sheet of 24 val renders with their predictions per environment set.

Environment sets: the procedural rooms ("rooms", the ``calibrations`` figures), and with
``--environments DIR`` (default: the shared panoramas where found) the same val frames each set in
one of DIR's panoramas. A folder of places the network never saw tells how its figures carry to
real surroundings it was not trained in.

``--train-cache`` (the ``--cache`` of a ``train-estimator`` run) adds the same figures on a seeded
sample of that run's own train renders: against val's, the gap between the poses, bodies and
rooms a network has seen and those it has not (generalisation), and how far it fits the seen
ones (capacity).
"""

import json
from pathlib import Path

import cv2
import numpy as np

from ego_msgs_py.skeleton import DRAW_EDGES
from ego_pose_estimator.estimator import DECODING, FLIP_TEST, PoseEstimator, load_estimator
from egomocap.render.environment import environment_set
from egomocap.render.sequences import DEFAULT_RENDERER
from egomocap.train.renders import RenderCache, build_cache
from egomocap.train.validation import predict, validation_figures

TILE = 384
TABLE_KEYS = (("error_2d_px", "2D error (px)", "{:.1f}"), ("pck_5_percent", "PCK@5%", "{:.1%}"),
              ("mpjpe_mm", "MPJPE (mm)", "{:.1f}"), ("pa_mpjpe_mm", "PA-MPJPE (mm)", "{:.1f}"),
              ("error_2d_px_visible", "2D visible (px)", "{:.1f}"), ("error_2d_px_hidden", "2D hidden (px)", "{:.1f}"))


def _skeleton(canvas, pixels, colour, thickness):
    shift = 4
    points = np.round(pixels * (1 << shift)).astype(np.int64)
    for child, parent in DRAW_EDGES:
        cv2.line(canvas, tuple(points[child]), tuple(points[parent]), colour, thickness, cv2.LINE_AA, shift)
    for point in points:
        cv2.circle(canvas, tuple(point), (thickness + 1) << shift, colour, -1, cv2.LINE_AA, shift)


def _tile(cache, crop, uv_pred, index, size, thickness):
    """Render ``index`` of ``cache`` at ``size`` square with its true skeleton (green) and the
    predicted one (magenta, one pixel thinner)."""
    tile = cv2.resize(np.ascontiguousarray(cache.images[index]), (size, size), interpolation=cv2.INTER_LINEAR)
    scale = size / crop.input_size
    to_tile = lambda uv: (crop.fisheye_to_grid(uv, crop.input_size) + 0.5) * scale - 0.5  # noqa: E731
    _skeleton(tile, to_tile(cache.labels["joints_2d"][index]), (40, 220, 40), thickness)
    _skeleton(tile, to_tile(uv_pred[index]), (240, 40, 220), thickness - 1)
    return tile


def picture_row(cache, crop, uv_pred, indices, caption):
    row = np.concatenate([_tile(cache, crop, uv_pred, index, TILE, 3) for index in indices], axis=1)
    band = np.zeros((36, row.shape[1], 3), np.uint8)
    cv2.putText(band, caption, (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.75, (255, 255, 255), 2, cv2.LINE_AA)
    return np.concatenate([band, row], axis=0)


def train_cache_calibration(train_cache, calibrations):
    """The one of ``calibrations`` that the train renders in ``train_cache`` were drawn with;
    ValueError naming the folder otherwise."""
    record = Path(train_cache) / "train_cache.json"
    if not record.is_file():
        raise ValueError(f"--train-cache {train_cache}: no train renders (train_cache.json) of train-estimator")
    rendered_with = json.loads(record.read_text())["calibration"]
    matching = [c for c in calibrations if Path(c).name == rendered_with]
    if not matching:
        raise ValueError(f"--train-cache {train_cache}: rendered with {rendered_with}, which is not among the "
                         f"calibrations ({', '.join(Path(c).name for c in calibrations)})")
    return matching[0]


def estimator_fed_as_is(model, calibration, flip_test=FLIP_TEST, decoding=DECODING):
    """``model`` fed the crops of ``calibration``'s own image as they are, decoded with that camera:
    how the network meets a rig it never saw. (The live estimator maps a frame of another camera
    into the model's; the report's renders are crops of each calibration's image, tested as such.)"""
    from dataclasses import replace

    from ego_msgs_py.fisheye import load_camera

    camera = load_camera(calibration)
    estimator = load_estimator(model, camera, flip_test=flip_test, decoding=decoding)
    return PoseEstimator(replace(estimator.description, camera=camera), estimator.runner, camera, str(model),
                         flip_test, decoding)


def train_render_figures(model, train_cache, calibration, frames, flip_test=FLIP_TEST, seed=1, decoding=DECODING):
    """The validation figures of ``model`` on ``frames`` train renders of a train-estimator cache
    (drawn with ``calibration``), sampled with ``seed``."""
    cache = RenderCache.load(train_cache, "train")
    indices = np.sort(np.random.default_rng(seed).choice(len(cache), min(frames, len(cache)), replace=False))
    estimator = estimator_fed_as_is(model, calibration, flip_test, decoding)
    local, uv, confidence = predict(estimator, cache, indices)
    figures = validation_figures(local, uv, cache.labels, indices, estimator.crop, confidence)
    return {"cache": str(train_cache), "calibration": Path(calibration).name, **figures}


def environment_figures(model, dataset, calibrations, environments, cache_dir, jobs=2, progress=print,
                        flip_test=FLIP_TEST, decoding=DECODING):
    """The figures of ``model`` on the val split with every frame set in a panorama of the folder
    ``environments``, per calibration: {"name", "record", "figures": {calibration: figures},
    "first": (the first calibration's cache, its predicted pixels)}."""
    environments = Path(environments)
    name, figures, first = environments.name, {}, None
    for calibration in calibrations:
        stem = Path(calibration).stem
        estimator = estimator_fed_as_is(model, calibration, flip_test, decoding)
        cache = build_cache(dataset, calibration, Path(cache_dir) / f"{stem}_{name}", "val", looks=1, jobs=jobs,
                            progress=progress, environments=environments, panorama_share=1.0)
        everything = np.arange(len(cache))
        local, uv, confidence = predict(estimator, cache, everything)
        figures[stem] = validation_figures(local, uv, cache.labels, everything, estimator.crop, confidence)
        progress(f"{stem} in {name}: " + ", ".join(f"{label} {fmt.format(figures[stem][key])}"
                                                   for key, label, fmt in TABLE_KEYS[:4]))
        first = first or (cache, uv)
    return {"name": name, "record": environment_set(str(environments)).record(), "figures": figures, "first": first}


SHEET_COLUMNS, SHEET_ROWS, SHEET_TILE = 8, 3, 192


def contact_sheet(rendered, crop):
    """Val renders with their predictions, ``SHEET_ROWS`` rows of ``SHEET_COLUMNS`` frames per
    environment set (``rendered``: {set name: (cache, predicted pixels)}), spread evenly over the
    split; ground truth green, the estimate magenta."""
    blocks = []
    for set_name, (cache, uv) in rendered.items():
        count = SHEET_COLUMNS * SHEET_ROWS
        indices = np.linspace(0, len(cache) - 1, count).astype(int)
        tiles = [_tile(cache, crop, uv, index, SHEET_TILE, 2) for index in indices]
        grid = np.concatenate([np.concatenate(tiles[r * SHEET_COLUMNS:(r + 1) * SHEET_COLUMNS], axis=1)
                               for r in range(SHEET_ROWS)], axis=0)
        band = np.zeros((30, grid.shape[1], 3), np.uint8)
        cv2.putText(band, f"{set_name} (green: truth, magenta: estimate)", (8, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (255, 255, 255), 1, cv2.LINE_AA)
        blocks += [band, grid]
    return np.concatenate(blocks, axis=0)


def estimator_report(model, dataset, calibrations, out, cache_dir, jobs=2, pictures=6, progress=print,
                     renderer=DEFAULT_RENDERER, flip_test=FLIP_TEST, train_cache=None, train_frames=1440,
                     decoding=DECODING, environments=None):
    """Figures and pictures of ``model`` on the val split rendered with each of ``calibrations``
    in the procedural rooms, and with ``environments`` (a folder of panoramas) every frame set in
    one of them (:func:`environment_figures`); with ``train_cache``, on ``train_frames`` of those
    train renders (:func:`train_render_figures`)."""

    train_calibration = train_cache_calibration(train_cache, calibrations) if train_cache is not None else None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report, rows = {"model": str(model), "split": "val", "renderer": renderer, "flip_test": flip_test,
                    "decoding": decoding,
                    "calibrations": {}, "environment_sets": {"rooms": {}}}, []
    rendered = {}
    indices = None
    for calibration in calibrations:
        name = Path(calibration).stem
        estimator = estimator_fed_as_is(model, calibration, flip_test, decoding)
        if estimator.crop.input_size != 256:
            raise ValueError(f"{model}: the report renders 256x256 crops; this model takes {estimator.crop.input_size}")
        cache = build_cache(dataset, calibration, Path(cache_dir) / name, "val", looks=1, jobs=jobs, progress=progress,
                            renderer=renderer)
        everything = np.arange(len(cache))
        local, uv, confidence = predict(estimator, cache, everything)
        figures = validation_figures(local, uv, cache.labels, everything, estimator.crop, confidence)
        report["calibrations"][name] = report["environment_sets"]["rooms"][name] = figures
        rendered["rooms"] = (cache, uv)
        progress(f"{name}: " + ", ".join(f"{label} {fmt.format(figures[key])}" for key, label, fmt in TABLE_KEYS[:4]))
        if indices is None:  # the same frames in every row: spread over the clips, bodies in view
            spread = np.linspace(0, len(cache) - 1, pictures * 4).astype(int)
            inside = cache.labels["in_circle"][spread].sum(1)
            indices = np.sort(spread[np.argsort(-inside, kind="stable")[:pictures]])
        rows.append(picture_row(cache, estimator.crop, uv, indices,
                                f"{name}: 2D {figures['error_2d_px']:.0f} px, PCK@5% {figures['pck_5_percent']:.0%}, "
                                f"MPJPE {figures['mpjpe_mm']:.0f} mm, PA-MPJPE {figures['pa_mpjpe_mm']:.0f} mm "
                                "(green: truth, magenta: estimate)"))
    if environments:
        sets = environment_figures(model, dataset, calibrations, environments, cache_dir, jobs, progress, flip_test,
                                   decoding)
        report["environments"] = sets["record"]
        report["environment_sets"][sets["name"]] = sets["figures"]
        rendered[sets["name"]] = sets["first"]
    cv2.imwrite(str(out / "ESTIMATOR_sheet.png"), cv2.cvtColor(contact_sheet(rendered, estimator.crop), cv2.COLOR_RGB2BGR))
    if train_cache is not None:
        report["train_renders"] = train_render_figures(model, train_cache, train_calibration, train_frames, flip_test,
                                                       decoding=decoding)
    cv2.imwrite(str(out / "ESTIMATOR_val.png"), cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))
    (out / "ESTIMATOR.json").write_text(json.dumps(report, indent=2))
    lines = [f"Estimator `{Path(str(model)).name}`{' with the flip test' if flip_test else ''}"
             f"{' decoding mean rays' if decoding == 'mean' else ''} on the val split "
             f"({len(cache)} rendered frames per camera)", "",
             "| calibration | " + " | ".join(label for _, label, _ in TABLE_KEYS) + " |",
             "|---" * (len(TABLE_KEYS) + 1) + "|"]
    for name, figures in report["calibrations"].items():
        lines.append(f"| {name} | " + " | ".join("–" if figures[key] is None else fmt.format(figures[key])
                                               for key, _, fmt in TABLE_KEYS) + " |")
    groups = list(next(iter(report["calibrations"].values()))["confidence_rank_correlation"])
    lines += ["", "Rank correlation (Spearman) of each joint's heatmap confidence with its 2D error, and with "
              "its 3D error: negative when a confident joint is a good one", "",
              "| calibration | " + " | ".join(groups) + " |", "|---" * (len(groups) + 1) + "|"]
    for name, figures in report["calibrations"].items():
        cells = [figures["confidence_rank_correlation"][g] for g in groups]
        lines.append(f"| {name} | " + " | ".join(
            " / ".join("–" if v is None else f"{v:+.2f}" for v in (c["error_2d"], c["error_3d"])) for c in cells) + " |")
    if len(report["environment_sets"]) > 1:
        lines += ["", "Per environment set: the procedural rooms, and every frame in a panorama of the set "
                  "(the same bodies, motions and cameras)", "",
                  "| environments | calibration | " + " | ".join(label for _, label, _ in TABLE_KEYS[:4]) + " |",
                  "|---" * 6 + "|"]
        for set_name, per_calibration in report["environment_sets"].items():
            for name, figures in per_calibration.items():
                lines.append(f"| {set_name} | {name} | " + " | ".join(fmt.format(figures[key])
                                                                      for key, _, fmt in TABLE_KEYS[:4]) + " |")
    if train_cache is not None:
        seen = report["train_renders"]
        lines += ["", f"On {seen['frames']} of its own train renders ({seen['cache']}, {seen['calibration']}): "
                  + ", ".join(f"{label} {fmt.format(seen[key])}" for key, label, fmt in TABLE_KEYS[:4])]
    (out / "ESTIMATOR.md").write_text("\n".join(lines) + "\n")
    return report

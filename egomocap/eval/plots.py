"""The pictures of the offline benchmark (`egomocap eval`), drawn with OpenCV alone.

- ``error_over_time``: per-frame error of each method against time, one line per method.
- ``trajectory_with_skeletons``: top and side views of the Neck trajectories, with skeletons drawn
  every few frames, ground truth and methods in one world frame.

Images are BGR uint8 (OpenCV's order, as written by ``cv2.imwrite``). Methods get colours from
``METHOD_COLOURS`` in the order of their dict; ground truth is ``GROUND_TRUTH_COLOUR``.
"""

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ego_msgs_py.skeleton import DRAW_EDGES, JOINT_INDEX, NUM_JOINTS

ERROR_PLOT_SIZE = (500, 1200)        # (height, width) in pixels
TRAJECTORY_PLOT_SIZE = (700, 1400)


def _bgr(hex_rgb):
    return tuple(int(hex_rgb[i:i + 2], 16) for i in (5, 3, 1))


# Tableau 10 without its grey (kept for ground truth), plus three darker hues: 12 distinct colours.
METHOD_COLOURS = tuple(_bgr(c) for c in (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
    "#e377c2", "#bcbd22", "#17becf", "#393b79", "#e7ba52", "#637939"))
GROUND_TRUTH_COLOUR = (90, 90, 90)
BACKGROUND = (255, 255, 255)
INK = (30, 30, 30)
GRID = (228, 228, 228)
FLOOR = (170, 170, 170)

FONT = cv2.FONT_HERSHEY_SIMPLEX
TEXT_SCALE = 0.45
TITLE_SCALE = 0.65
MIN_TICK_SPACING_PX = 70
LEGEND_ROW_PX = 22
LEGEND_SWATCH_PX = 28
SUBPIXEL_BITS = 4  # cv2 drawing with fractional coordinates: points in 1/16 pixel
SUBPIXEL = 1 << SUBPIXEL_BITS




def error_over_time(errors_mm, fps, path, title=""):
    """Line chart of per-frame errors (mm) against time (s), one colour per method, NaN as gaps.

    ``errors_mm``: dict method name -> (T,) errors, the same T for all. Writes a PNG of
    ``ERROR_PLOT_SIZE`` to ``path`` and returns the image, (H, W, 3) uint8 **BGR**.
    """
    if not errors_mm:
        raise ValueError("errors_mm has no methods")
    _check_method_count(len(errors_mm))
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a positive number, got {fps}")
    series = {name: np.asarray(values, dtype=np.float64) for name, values in errors_mm.items()}
    first = next(iter(series))
    for name, values in series.items():
        if values.ndim != 1 or len(values) == 0:
            raise ValueError(f"errors_mm[{name!r}] must be a non-empty 1-D array, got shape {values.shape}")
        if len(values) != len(series[first]):
            raise ValueError(
                f"errors_mm[{name!r}] has {len(values)} frames, errors_mm[{first!r}] {len(series[first])}")
    frames = len(series[first])

    height, width = ERROR_PLOT_SIZE
    image = np.full((height, width, 3), BACKGROUND, np.uint8)
    top, bottom = 56, height - 52
    finite = np.concatenate([v[np.isfinite(v)] for v in series.values()])
    y_low = min(0.0, finite.min()) if finite.size else 0.0
    y_high = finite.max() if finite.size else 1.0
    y_step = _nice_step((y_high - y_low) * MIN_TICK_SPACING_PX / (bottom - top))
    # Both ends on ticks, so the top grid line frames the largest error.
    y_low = y_step * np.floor(y_low / y_step + 1e-9)
    y_high = y_step * np.ceil(y_high / y_step + 1e-9) if y_high > y_low else y_low + y_step
    y_ticks = _ticks(y_low, y_high, y_step)
    y_labels = _tick_labels(y_ticks, y_step)

    left = 20 + max(_text_width(label) for label in y_labels)
    legend_left = width - _legend_width(series)
    duration = max(frames - 1, 1) / fps  # one frame still spans a visible range
    axes = _Axes(left, top, legend_left - 20 - left, bottom - top, 0.0, duration, y_low, y_high)
    x_step = _nice_step(duration * MIN_TICK_SPACING_PX / axes.width)
    x_ticks = _ticks(0.0, duration, x_step)
    _draw_axes(image, axes, x_ticks, _tick_labels(x_ticks, x_step), y_ticks, y_labels, "time (s)", "error (mm)")

    times = np.arange(frames) / fps
    for colour, values in zip(METHOD_COLOURS, series.values()):
        _polyline_with_gaps(image, axes.pixels(times, values), colour, 2)
    _draw_legend(image, legend_left, top, [(name, colour) for name, colour in zip(series, METHOD_COLOURS)])
    _draw_title(image, title)
    _write(path, image)
    return image


def trajectory_with_skeletons(gt_global, predictions, path, every=25, title=""):
    """Top view (x, y) and side view (distance along the travel direction, height z) of the Neck
    trajectories, with the skeleton of every ``every``-th frame; ground truth in grey.

    ``gt_global`` (T, 15, 3) world metres, z up; ``predictions`` dict method name -> (T, 15, 3) in
    the same world frame. The travel direction is the main axis (PCA) of the ground-truth Neck xy,
    pointing from its first to its last position; distance counts from the first position. Both
    panels have equal scale on their two axes, with ticks in metres. Non-finite joints are skipped.
    Writes a PNG of ``TRAJECTORY_PLOT_SIZE`` to ``path``; returns the image, (H, W, 3) uint8 **BGR**.
    """
    gt = np.asarray(gt_global, dtype=np.float64)
    if gt.ndim != 3 or gt.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"gt_global must be (T, {NUM_JOINTS}, 3), got {gt.shape}")
    if not predictions:
        raise ValueError("predictions has no methods")
    _check_method_count(len(predictions))
    if int(every) != every or every < 1:
        raise ValueError(f"every must be a positive whole number of frames, got {every}")
    methods = {name: np.asarray(pose, dtype=np.float64) for name, pose in predictions.items()}
    for name, pose in methods.items():
        if pose.shape != gt.shape:
            raise ValueError(f"predictions[{name!r}] has shape {pose.shape}, gt_global {gt.shape}")

    # Ground truth drawn first, so methods lie on top of it.
    sequences = [(gt, GROUND_TRUTH_COLOUR)] + list(zip(methods.values(), METHOD_COLOURS))
    origin, direction = _travel_axis(gt[:, JOINT_INDEX["Neck"], :2])
    top_view = lambda p: p[..., :2]  # noqa: E731
    side_view = lambda p: np.stack([(p[..., :2] - origin) @ direction, p[..., 2]], axis=-1)  # noqa: E731
    shown = slice(0, None, int(every))

    height, width = TRAJECTORY_PLOT_SIZE
    image = np.full((height, width, 3), BACKGROUND, np.uint8)
    legend = [("ground truth", GROUND_TRUTH_COLOUR)] + [(n, c) for n, c in zip(methods, METHOD_COLOURS)]
    legend_left = width - _legend_width(name for name, _ in legend)
    panel_width = (legend_left - 10) // 2
    panels = (
        (top_view, "top view", "x (m)", "y (m)", False),
        (side_view, "side view, along the direction of travel", "distance (m)", "z (m)", True),
    )
    for i, (project, caption, x_label, y_label, with_floor) in enumerate(panels):
        points = [project(pose) for pose, _ in sequences]
        extent = [p[:, JOINT_INDEX["Neck"]] for p in points] + [p[shown].reshape(-1, 2) for p in points]
        if with_floor:
            extent.append(np.zeros((1, 2)))
        box = (i * panel_width + 70, 78, panel_width - 90, height - 78 - 52)
        axes, step = _equal_scale_axes(box, np.concatenate(extent))
        x_ticks, y_ticks = _ticks(axes.x_low, axes.x_high, step), _ticks(axes.y_low, axes.y_high, step)
        _draw_axes(image, axes, x_ticks, _tick_labels(x_ticks, step), y_ticks, _tick_labels(y_ticks, step),
                   x_label, y_label)
        _put_text(image, caption, (box[0], 52), TITLE_SCALE * 0.85, INK)
        if with_floor:
            floor = axes.pixels(np.array([axes.x_low, axes.x_high]), np.zeros(2))
            _polyline_with_gaps(image, floor, FLOOR, 2)
        for projected, (_, colour) in zip(points, sequences):
            neck = projected[:, JOINT_INDEX["Neck"]]
            _polyline_with_gaps(image, axes.pixels(neck[:, 0], neck[:, 1]), colour, 1)
            for skeleton in projected[shown]:
                _draw_skeleton(image, axes.pixels(skeleton[:, 0], skeleton[:, 1]), colour)
            start = np.flatnonzero(np.isfinite(neck).all(axis=1))
            if start.size:  # marks where each trajectory begins
                _circle(image, axes.pixels(*neck[start[0]]), 5, colour)
    _draw_legend(image, legend_left, 78, legend)
    _draw_title(image, title)
    _write(path, image)
    return image




def _travel_axis(neck_xy):
    """(first position, unit main direction) of the finite ground-truth Neck xy, the direction
    pointing from the first to the last position; the x axis if the Neck barely moves."""
    finite = neck_xy[np.isfinite(neck_xy).all(axis=1)]
    if not len(finite):
        raise ValueError("gt_global has no frame with a finite Neck position")
    centred = finite - finite.mean(axis=0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    direction = vt[0] if singular[0] > 1e-6 else np.array([1.0, 0.0])
    if (finite[-1] - finite[0]) @ direction < 0:
        direction = -direction
    return finite[0], direction


@dataclass
class _Axes:
    """A plot box in pixels and the data ranges it shows; y grows upwards."""
    left: float
    top: float
    width: float
    height: float
    x_low: float
    x_high: float
    y_low: float
    y_high: float

    def pixels(self, x, y):
        """Data (N,) x and y -> (N, 2) pixel coordinates (NaN stays NaN)."""
        u = self.left + (np.asarray(x, dtype=np.float64) - self.x_low) / (self.x_high - self.x_low) * self.width
        v = self.top + (self.y_high - np.asarray(y, dtype=np.float64)) / (self.y_high - self.y_low) * self.height
        return np.stack([np.atleast_1d(u), np.atleast_1d(v)], axis=-1)


def _equal_scale_axes(box, points, margin=0.06, min_extent_m=0.5):
    """Axes over ``box`` (left, top, width, height) showing the finite ``points`` (N, 2) with one
    scale for both axes; returns them and the tick step in metres shared by both."""
    finite = points[np.isfinite(points).all(axis=1)]
    low, high = finite.min(axis=0), finite.max(axis=0)
    centre = (low + high) / 2
    extent = np.maximum(high - low, min_extent_m) * (1 + 2 * margin)
    left, top, width, height = box
    metres_per_pixel = max(extent[0] / width, extent[1] / height)
    half = np.array([width, height]) * metres_per_pixel / 2
    axes = _Axes(left, top, width, height, centre[0] - half[0], centre[0] + half[0],
                 centre[1] - half[1], centre[1] + half[1])
    return axes, _nice_step(MIN_TICK_SPACING_PX * metres_per_pixel)


def _nice_step(raw):
    """The smallest step of 1, 2, 2.5 or 5 times a power of ten that is at least ``raw``."""
    if not np.isfinite(raw) or raw <= 0:
        return 1.0
    power = 10.0 ** np.floor(np.log10(raw))
    return next(m * power for m in (1, 2, 2.5, 5, 10) if m * power >= raw * (1 - 1e-9))


def _ticks(low, high, step):
    first, last = np.ceil(low / step - 1e-9), np.floor(high / step + 1e-9)
    return np.arange(first, last + 1) * step


def _tick_labels(ticks, step):
    decimals = next((d for d in range(10) if abs(round(step, d) - step) < 1e-9 * step), 10)
    return [f"{t:.{decimals}f}" for t in ticks + 0.0]  # + 0.0 turns -0.0 into 0.0




def _check_method_count(count):
    if count > len(METHOD_COLOURS):
        raise ValueError(f"{count} methods, but only {len(METHOD_COLOURS)} distinct colours")


def _subpixel(points):
    return np.round(np.asarray(points) * SUBPIXEL).astype(np.int32)


def _polyline_with_gaps(image, points, colour, thickness):
    """One polyline per run of finite points; a lone finite point becomes a dot."""
    finite = np.isfinite(points).all(axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], finite.astype(np.int8), [0]])))
    for start, stop in zip(edges[::2], edges[1::2]):
        if stop - start == 1:
            _circle(image, points[start], thickness, colour)
        else:
            cv2.polylines(image, [_subpixel(points[start:stop])], False, colour, thickness, cv2.LINE_AA,
                          SUBPIXEL_BITS)


def _circle(image, centre, radius, colour):
    cv2.circle(image, tuple(_subpixel(np.ravel(centre))), radius * SUBPIXEL, colour, -1, cv2.LINE_AA, SUBPIXEL_BITS)


def _draw_skeleton(image, joints_px, colour):
    """Bones of one skeleton (15, 2) pixels; bones with a non-finite end are left out."""
    for a, b in DRAW_EDGES:
        if np.isfinite(joints_px[[a, b]]).all():
            cv2.line(image, *map(tuple, _subpixel(joints_px[[a, b]])), colour, 2, cv2.LINE_AA, SUBPIXEL_BITS)


def _draw_axes(image, axes, x_ticks, x_labels, y_ticks, y_labels, x_label, y_label):
    left, top = int(round(axes.left)), int(round(axes.top))
    right, bottom = int(round(axes.left + axes.width)), int(round(axes.top + axes.height))
    for (u, _), label in zip(axes.pixels(x_ticks, np.full(len(x_ticks), axes.y_low)), x_labels):
        u = int(round(u))
        cv2.line(image, (u, top), (u, bottom), GRID, 1)
        cv2.line(image, (u, bottom), (u, bottom + 5), INK, 1)
        _put_text(image, label, (u - _text_width(label) // 2, bottom + 20), TEXT_SCALE, INK)
    for (_, v), label in zip(axes.pixels(np.full(len(y_ticks), axes.x_low), y_ticks), y_labels):
        v = int(round(v))
        cv2.line(image, (left, v), (right, v), GRID, 1)
        cv2.line(image, (left - 5, v), (left, v), INK, 1)
        _put_text(image, label, (left - 9 - _text_width(label), v + 5), TEXT_SCALE, INK)
    cv2.rectangle(image, (left, top), (right, bottom), INK, 1)
    _put_text(image, x_label, ((left + right - _text_width(x_label)) // 2, bottom + 42), TEXT_SCALE, INK)
    _put_text(image, y_label, (max(left - _text_width(y_label) // 2, 6), top - 10), TEXT_SCALE, INK)


def _legend_width(names):
    return 40 + LEGEND_SWATCH_PX + max(_text_width(str(name)) for name in names)


def _draw_legend(image, left, top, entries):
    """Swatch and name for each (name, colour), one row each, from (left, top)."""
    for row, (name, colour) in enumerate(entries):
        v = top + row * LEGEND_ROW_PX + LEGEND_ROW_PX // 2
        cv2.rectangle(image, (left + 10, v - 3), (left + 10 + LEGEND_SWATCH_PX, v + 3), colour, -1)
        _put_text(image, str(name), (left + 18 + LEGEND_SWATCH_PX, v + 5), TEXT_SCALE, INK)


def _draw_title(image, title):
    if title:
        _put_text(image, title, ((image.shape[1] - _text_width(title, TITLE_SCALE)) // 2, 28), TITLE_SCALE, INK)


def _text_width(text, scale=TEXT_SCALE):
    return cv2.getTextSize(text, FONT, scale, 1)[0][0]


def _put_text(image, text, origin, scale, colour):
    cv2.putText(image, text, (int(origin[0]), int(origin[1])), FONT, scale, colour, 1, cv2.LINE_AA)


def _write(path, image):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write the picture {path}")

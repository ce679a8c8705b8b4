"""`egomocap calibration`: a calibration's figures, and the calibration drawn over a real frame.

:func:`calibration_figures` is what the command prints: the model's own figures
(``describe()``), the radii at 0/30/60/90 deg off axis and the pixel -> ray -> pixel round trip
over the valid region. :func:`draw_calibration_check` draws over a frame of the camera the valid
region's boundary (the directions at ``max_angle``: the image circle of an OCamCalib file), the
principal point, and rings of constant off-axis angle every :data:`RING_STEP_DEG` deg, labelled.
Where the calibration fits the lens, the rim of the lens' own image circle in the frame sits on
the ring of its half field of view, and the rings stay centred on the picture's circle.
"""

import math
from pathlib import Path

import cv2
import numpy as np

RING_STEP_DEG = 10
RING_SAMPLES = 720
# BGR, as cv2 draws
RING_COLOUR = (0, 215, 255)       # amber
BOUNDARY_COLOUR = (60, 60, 255)   # red
CENTRE_COLOUR = (255, 255, 0)     # cyan
LEGEND_COLOUR = (255, 255, 255)
OUTLINE_COLOUR = (0, 0, 0)        # under text, legible on any frame
SUBPIXEL_BITS = 4
FONT = cv2.FONT_HERSHEY_SIMPLEX
# Where a ring's label goes, by azimuth in the image (0 = right, -45 = up-right, v pointing down):
# the first that lands on the sensor.
LABEL_AZIMUTHS_DEG = (-45, -135, 45, 135, 0, 180)


def calibration_figures(camera, path):
    """{figure: value} of a camera of any model, in the order printed. The keys of an OCamCalib
    file's summary before other models came (``center``, ``radius_px_at_0_30_60_90_deg``, ...) are
    kept; a radius beyond ``max_angle`` is None."""
    figures = {"file": str(path)}
    for key, value in camera.describe().items():
        figures["center" if key == "centre" else key] = value  # the key's spelling that users read
    angles = np.radians([0.0, 30.0, 60.0, 90.0])
    uv, valid = camera.project(np.stack([np.sin(angles), np.zeros(4), np.cos(angles)], -1), return_mask=True)
    figures["radius_px_at_0_30_60_90_deg"] = [round(float(u - camera.cx), 3) if ok else None
                                              for u, ok in zip(uv[:, 0], valid)]
    # Round trip over a grid covering the valid region, as the camera tests do.
    u, v = np.meshgrid(np.arange(0.0, camera.width, 4.0), np.arange(0.0, camera.height, 4.0))
    pixels = np.stack([u.ravel(), v.ravel()], -1)
    pixels = pixels[camera.inside_circle(pixels)]
    back = camera.project(camera.unproject(pixels, np.ones(len(pixels))))
    figures["round_trip_max_px"] = float(np.linalg.norm(back - pixels, axis=-1).max())
    return figures


def write_calibration_check(camera, frame_path, out_path, title=""):
    """Read ``frame_path``, draw the check over it and write ``out_path`` (PNG); ValueError, one
    line, for an unreadable frame or one whose size is not the calibration's."""
    frame = cv2.imread(str(frame_path), cv2.IMREAD_COLOR)
    if frame is None:
        raise ValueError(f"frame {frame_path}: cannot read it as an image")
    height, width = frame.shape[:2]
    if (width, height) != (camera.width, camera.height):
        raise ValueError(f"frame {frame_path} is {width}x{height} px but the calibration is for "
                         f"{camera.width}x{camera.height} px")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_path), draw_calibration_check(camera, frame, title)):
        raise OSError(f"could not write the picture {out_path}")
    return out_path


def draw_calibration_check(camera, frame, title=""):
    """A copy of ``frame`` (H, W, 3) BGR with the boundary, principal point and labelled rings."""
    image = frame.copy()
    thickness = max(1, round(min(camera.width, camera.height) / 500))
    scale = 0.5 * thickness
    max_deg = math.degrees(camera.max_angle)
    for angle in range(RING_STEP_DEG, math.ceil(min(max_deg, 180.0)), RING_STEP_DEG):  # 180 deg is no ring
        _polyline(image, _ring(camera, math.radians(angle)), RING_COLOUR, thickness)
        _label(image, camera, math.radians(angle), f"{angle}", scale, thickness)
    _polyline(image, _ring(camera, camera.max_angle), BOUNDARY_COLOUR, thickness + 1)
    centre = np.array([camera.cx, camera.cy])
    arm = 8 * thickness
    for step in (np.array([arm, 0.0]), np.array([0.0, arm])):
        cv2.line(image, *(_subpixel(centre + sign * step) for sign in (-1, 1)), CENTRE_COLOUR, thickness,
                 cv2.LINE_AA, SUBPIXEL_BITS)
    legend = [(title or camera.name or "calibration", LEGEND_COLOUR),
              (f"valid region: {max_deg:.1f} deg off axis ({2 * max_deg:.1f} deg across)", BOUNDARY_COLOUR),
              (f"rings every {RING_STEP_DEG} deg off axis", RING_COLOUR),
              (f"principal point ({camera.cx:.1f}, {camera.cy:.1f})", CENTRE_COLOUR)]
    line_height = int(28 * scale) + 6
    for row, (text, colour) in enumerate(legend):
        _text(image, text, (10, 10 + line_height * (row + 1)), scale, colour, thickness)
    return image


def _directions(angle, azimuth):
    """Unit directions (..., 3) at an off-axis angle and azimuths (radians), the angle kept a hair
    short of 180 deg: the one direction there has no azimuth, and would project to the centre."""
    angle = min(angle, math.pi - 1e-6)
    return np.stack([math.sin(angle) * np.cos(azimuth), math.sin(angle) * np.sin(azimuth),
                     np.full(np.shape(azimuth), math.cos(angle))], -1)


def _ring(camera, angle):
    return camera.project(_directions(angle, np.linspace(0.0, 2 * math.pi, RING_SAMPLES, endpoint=False)))


def _label(image, camera, angle, text, scale, thickness):
    """``text`` and a degree sign (Hershey fonts have none) centred on the ring at ``angle``, at the
    first azimuth of LABEL_AZIMUTHS_DEG where it fits on the sensor; none if it fits nowhere."""
    (width, height), _ = cv2.getTextSize(text, FONT, scale, thickness)
    sign_radius = 2 * thickness
    half = np.array([width + 3 * sign_radius, height]) / 2
    for azimuth in np.radians(LABEL_AZIMUTHS_DEG):
        point = camera.project(_directions(angle, azimuth))
        if camera.inside_image(point - half) and camera.inside_image(point + half):
            break
    else:
        return
    left, top = point - half
    _text(image, text, (left, top + height), scale, RING_COLOUR, thickness)
    sign_centre = (left + width + 1.5 * sign_radius, top + sign_radius)
    for colour, width_px in ((OUTLINE_COLOUR, thickness + 2), (RING_COLOUR, thickness)):
        cv2.circle(image, _subpixel(sign_centre), sign_radius << SUBPIXEL_BITS, colour, width_px, cv2.LINE_AA,
                   SUBPIXEL_BITS)


def _text(image, text, origin, scale, colour, thickness):
    at = (int(round(origin[0])), int(round(origin[1])))
    cv2.putText(image, text, at, FONT, scale, OUTLINE_COLOUR, thickness + 2, cv2.LINE_AA)
    cv2.putText(image, text, at, FONT, scale, colour, thickness, cv2.LINE_AA)


def _polyline(image, points, colour, thickness):
    cv2.polylines(image, [np.array([_subpixel(p) for p in points], np.int32)], True, colour, thickness,
                  cv2.LINE_AA, SUBPIXEL_BITS)


def _subpixel(point):
    return tuple(int(round(c * (1 << SUBPIXEL_BITS))) for c in point)

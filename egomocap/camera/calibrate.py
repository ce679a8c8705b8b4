"""`egomocap calibrate`: a fisheye lens's Kannala-Brandt calibration from views of a chessboard.

The board is found in each view with ``cv2.findChessboardCornersSB`` and the lens is fitted with
``cv2.fisheye.calibrate`` (OpenCV's fisheye model: focal, centre, k1..k4, no skew). The fit
starts from an equidistant lens of about 190 deg whose image circle fills the shorter side of the
image: f = (min(w, h) / 2) / 95 deg.

OpenCV's fisheye model projects through X / Z, so it mirrors directions beyond 90 deg off the
axis back in front of the camera, and it poses each view from a homography, which needs the
corners in front of the camera too. A board near the rim of a ~190 deg lens has corners beyond
90 deg, so only the corners within :data:`FIT_ANGLE` of the axis enter a fit: first by the angles
the starting lens gives them (to :data:`FIRST_FIT_ANGLE`, a margin for its error), then by those of
the previous fit, until the chosen corners stop changing. A view that keeps fewer than
:data:`MIN_CORNER_SHARE` of its corners is left out.

A view that makes a fit fail (cv2 raises for a degenerate or ill-conditioned view, under
``CALIB_CHECK_COND``, and names it; where it names none, the view whose absence lets the fit run
best) is dropped and the fit repeated; so is a view without which a fit of RMS above
:data:`SUSPECT_RMS_PX` more than halves its RMS, and the view of the largest RMS while that is an
outlier: above :data:`OUTLIER_FACTOR` times the median view's RMS and above
:data:`OUTLIER_FLOOR_PX` (the floor keeps a clean set from losing good views).

The written camera's ``max_angle`` is the fitted lens' monotonic limit (where its radius stops
growing, or 180 deg), not the angle the views covered: neither a Kalibr camchain nor a ROS
CameraInfo has a field for a limit, so every reader of the files (ours, ROS, Kalibr) takes the
polynomial out to there, and the camera written is the camera read back. How far the corners
reached, which is as far as the fit was measured (beyond it k3 and k4, the theta^7 and theta^9
terms, bend freely), is printed beside it; it is at most :data:`FIT_ANGLE`.
"""

import math
import re
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ego_msgs_py.calibration_files import write_camera_info_yaml, write_kalibr_yaml
from ego_msgs_py.lens_models import KannalaBrandtCamera
from egomocap.bags.reading import IMAGE_TYPES, Bag, BagReadError, message_class

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
MIN_VIEWS = 8                         # views with a board that a fit needs
MAX_BAG_VIEWS = 60                    # frames tried from bags: every Nth, so that at most this many
NOMINAL_HALF_FOV = math.radians(95)   # the starting lens: ~190 deg across the shorter side
FIRST_FIT_ANGLE = math.radians(80)    # corners of the first fit, by the starting lens' angles
FIT_ANGLE = math.radians(88)          # corners of later fits; OpenCV's model stops at 90 deg
FIT_ROUNDS = 4                        # at most; the chosen corners settle after two or three
MIN_CORNER_SHARE = 0.5                # of a view's corners within FIT_ANGLE, for it to count
OUTLIER_FACTOR = 3.0
OUTLIER_FLOOR_PX = 0.5
# Sub-pixel corners fit to 0.1-0.5 px; a fit worse than this is most often one bad view's doing (a
# false detection), which drags every view's RMS up with its own, out of the outlier rule's reach.
SUSPECT_RMS_PX = 2.0
# NORMALIZE: equalise before thresholding (dark rims); EXHAUSTIVE: keep looking when the strongly
# curved board near the rim defeats the fast search; ACCURACY: sub-pixel corners on an upsampled image.
DETECT_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
FIT_FLAGS = (cv2.fisheye.CALIB_USE_INTRINSIC_GUESS | cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC
             | cv2.fisheye.CALIB_FIX_SKEW | cv2.fisheye.CALIB_CHECK_COND)
FIT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)
# Enough to rank the fits that each leave one view out (a bad view's harm shows in the first steps).
SCREEN_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 10, 1e-6)


@dataclass(frozen=True)
class Board:
    """A chessboard: ``columns`` x ``rows`` inner corners, squares of ``square`` metres."""

    columns: int
    rows: int
    square: float

    @classmethod
    def parse(cls, size, square):
        """From the command line's COLSxROWS and METRES strings; ValueError naming a malformed one."""
        parts = str(size).lower().split("x")
        if len(parts) != 2 or not all(p.isdigit() for p in parts) or min(map(int, parts)) < 2:
            raise ValueError(f"--board must be COLSxROWS inner corners, each at least 2 (e.g. 9x6), got {size!r}")
        try:
            length = float(square)
        except ValueError:
            length = math.nan
        if not (math.isfinite(length) and length > 0):
            raise ValueError(f"--square must be the square's side in metres, a positive number, got {square!r}")
        return cls(int(parts[0]), int(parts[1]), length)

    def __str__(self):
        return f"{self.columns}x{self.rows}"

    def object_points(self):
        """The inner corners (N, 1, 3) on the board plane, in the order the detector gives them."""
        grid = np.stack(np.meshgrid(np.arange(self.columns), np.arange(self.rows)), -1).reshape(-1, 2)
        points = np.zeros((len(grid), 1, 3))
        points[:, 0, :2] = grid * self.square
        return points


@dataclass(frozen=True)
class BoardView:
    name: str
    corners: np.ndarray  # (N, 1, 2) pixels, float64


@dataclass(frozen=True)
class Rejected:
    name: str
    reason: str


@dataclass
class LensFit:
    """``cv2.fisheye.calibrate``'s lens: ``camera_matrix`` (3, 3), ``distortion`` k1..k4."""

    camera_matrix: np.ndarray
    distortion: np.ndarray
    rms_px: float
    views: list            # (name, RMS px, corners used) of each view in the fit
    covered_angle: float   # radians: the largest off-axis angle of a corner in the fit
    rejected: list         # Rejected: the views left out of the fit


@dataclass
class CalibrationReport:
    fit: LensFit
    camera: object         # the KannalaBrandtCamera written
    rejected: list         # Rejected, in input order, then those of the fit
    notes: list            # how frames were taken from bags
    kalibr_path: Path
    camera_info_path: Path

    def lines(self):
        k, d = self.fit.camera_matrix, self.fit.distortion
        corners = sum(n for _, _, n in self.fit.views)
        covered = math.degrees(self.fit.covered_angle)
        lines = list(self.notes) + [
            f"rms reprojection error  {self.fit.rms_px:.3f} px over {len(self.fit.views)} views ({corners} corners)",
            f"focal                   {k[0, 0]:.2f} x {k[1, 1]:.2f} px",
            f"centre                  {k[0, 2]:.2f}, {k[1, 2]:.2f} px ({self.camera.width}x{self.camera.height} image)",
            "k1..k4                  " + " ".join(f"{c:.6g}" for c in d),
            f"field of view covered   {2 * covered:.1f} deg (corners up to {covered:.1f} deg off axis: "
            "the fit is measured that far)",
            f"valid as written        {math.degrees(self.camera.max_angle):.1f} deg off axis (where the fitted "
            "radius stops rising; the files hold no limit)",
        ]
        lines += [f"used      {name}  {rms:.3f} px, {n} corners" for name, rms, n in self.fit.views]
        lines += [f"rejected  {r.name}  {r.reason}" for r in self.rejected]
        lines += [f"wrote     {self.kalibr_path}", f"wrote     {self.camera_info_path}"]
        return lines


def calibrate(inputs, board, out, topic=None, max_bag_views=MAX_BAG_VIEWS):
    """Calibrate from image files and folders (or, with ``topic``, bags) and write ``out`` (Kalibr
    camchain YAML) and ``<stem>.camera_info.yaml`` beside it; ValueError, one line, on bad input or
    too few views. Returns a :class:`CalibrationReport`."""
    out = Path(out)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise ValueError(f"output {out}: must end in .yaml or .yml (a Kalibr camchain; the ROS CameraInfo "
                         "YAML is written beside it)")
    notes = []
    frames = bag_frames(inputs, topic, max_bag_views, notes) if topic else image_frames(inputs)
    views, rejected, size = find_boards(frames, board)
    if len(views) < MIN_VIEWS:
        shown = ", ".join(v.name for v in views) or "none"
        raise ValueError(f"only {len(views)} of {len(views) + len(rejected)} images show the {board} board "
                         f"({shown}); a calibration needs at least {MIN_VIEWS}")
    fit = fit_lens(views, board, size)
    k, d = fit.camera_matrix, fit.distortion
    camera = _lens(k, d, size, name=out.stem)
    camera_info_path = out.with_name(out.stem + ".camera_info.yaml")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_kalibr_yaml(camera, out)
    write_camera_info_yaml(camera, camera_info_path)
    return CalibrationReport(fit, camera, rejected + fit.rejected, notes, out, camera_info_path)




def image_frames(inputs):
    """(name, grey image or None, why not) of image files and of folders' images, sorted by name.
    A folder's files of other suffixes come as (name, None, reason), so that they are listed too."""
    paths = [Path(item) for item in inputs]
    for path in paths:
        if not path.exists():
            raise ValueError(f"input {path}: no such file or folder")
    return _image_frames(paths)


def _image_frames(paths):
    for item in paths:
        if not item.is_dir():
            yield _read_image(item)
            continue
        for path in sorted(p for p in item.iterdir() if p.is_file() and not p.name.startswith(".")):
            if path.suffix.lower() in IMAGE_SUFFIXES:
                yield _read_image(path)
            else:
                yield str(path), None, f"not an image file (suffix {path.suffix or 'none'})"


def _read_image(path):
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    return str(path), image, None if image is not None else "unreadable (OpenCV cannot decode it)"


def bag_frames(bags, topic, max_views, notes):
    """(name, grey image or None, why not) of every Nth image on ``topic`` of the bags (rosbag2 or
    ROS 1), N chosen so that at most ``max_views`` are tried; appends a line saying so to ``notes``."""
    with ExitStack() as stack:  # all opened, so that a missing topic is found before any detection
        opened = [stack.enter_context(Bag(path)) for path in bags]
        for bag in opened:
            if topic not in bag.topics:
                raise ValueError(f"bag {bag.path}: no topic {topic} (has {', '.join(sorted(bag.topics)) or 'none'})")
            if bag.topics[topic].msgtype not in IMAGE_TYPES:
                raise ValueError(f"bag {bag.path}: topic {topic} is {bag.topics[topic].msgtype}, not an image "
                                 f"({' or '.join(IMAGE_TYPES)})")
    total = sum(bag.topics[topic].count for bag in opened)
    step = max(1, math.ceil(total / max_views))
    notes.append(f"frames                  1 in {step} of the {total} on {topic} (at most {max_views} are tried)")
    return _bag_frames([bag.path for bag in opened], topic, step, max_views, notes)


def _bag_frames(paths, topic, step, max_views, notes):
    from rclpy.serialization import deserialize_message

    tried = 0
    for path in paths:
        with Bag(path) as bag:
            msgtype = bag.topics[topic].msgtype
            try:
                for index, (_, _, data) in enumerate(bag.messages([topic])):
                    if index % step or tried == max_views:
                        continue
                    tried += 1
                    name = f"{bag.path} frame {index}"
                    try:
                        yield name, _grey(deserialize_message(data, message_class(msgtype)), msgtype), None
                    except ValueError as err:  # convert's MessageError: an encoding or format it cannot read
                        yield name, None, f"unreadable ({err})"
            except BagReadError as err:
                notes.append(f"note                    {err}: the frames before it were tried")


def _grey(msg, msgtype):
    from ego_msgs_py import convert

    if msgtype == "sensor_msgs/msg/CompressedImage":
        return convert.compressed_to_numpy(msg, "mono8")
    image = convert.image_to_numpy(msg)
    if image.dtype != np.uint8:
        raise ValueError(f"image encoding '{msg.encoding}' is not 8-bit")
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY if msg.encoding == "rgb8" else cv2.COLOR_BGR2GRAY)




def find_boards(frames, board):
    """The :class:`BoardView` of each frame showing the board, the :class:`Rejected` others, and
    the image size (w, h): that of most views with a board (of most readable frames if none has
    one); a view of another size is rejected."""
    found_views, rejected, sizes = [], [], []
    for name, image, problem in frames:
        if image is None:
            rejected.append(Rejected(name, problem))
            continue
        sizes.append((image.shape[1], image.shape[0]))
        found, corners = cv2.findChessboardCornersSB(image, (board.columns, board.rows), flags=DETECT_FLAGS)
        if found:
            found_views.append((BoardView(name, corners.reshape(-1, 1, 2).astype(np.float64)), sizes[-1]))
        else:
            rejected.append(Rejected(name, f"no {board} board found"))
    if not sizes:
        raise ValueError("no readable images among the inputs" + (
            f" ({'; '.join(f'{r.name}: {r.reason}' for r in rejected)})" if rejected else ""))
    candidates = [s for _, s in found_views] or sizes
    size = max(candidates, key=candidates.count)
    views = [view for view, s in found_views if s == size]
    rejected += [Rejected(view.name, f"size {s[0]}x{s[1]}, not {size[0]}x{size[1]} as the other views")
                 for view, s in found_views if s != size]
    return views, rejected, size




def fit_lens(views, board, size):
    """Fit the lens to the views (see the module's docstring); a :class:`LensFit` whose
    ``rejected`` lists the views left out and why. ValueError when fewer than MIN_VIEWS remain."""
    width, height = size
    focal = min(width, height) / 2 / NOMINAL_HALF_FOV
    camera_matrix = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]])
    distortion = np.zeros(4)
    pool, dropped, chosen, limit = list(views), [], None, FIRST_FIT_ANGLE
    for _ in range(FIT_ROUNDS):
        within = {v.name: corner_angles(v.corners, camera_matrix, distortion, size) <= limit for v in pool}
        if chosen is not None and all(np.array_equal(within[name], chosen[name]) for name in within):
            break
        chosen = within
        beyond = [Rejected(v.name, f"board beyond {math.degrees(FIT_ANGLE):.0f} deg off axis (only "
                                   f"{within[v.name].mean():.0%} of its corners within; OpenCV's fisheye "
                                   "model stops at 90 deg)")
                  for v in pool if within[v.name].mean() < MIN_CORNER_SHARE]
        fitted = [(v, within[v.name]) for v in pool if within[v.name].mean() >= MIN_CORNER_SHARE]
        # From the previous round's lens: OpenCV re-poses every view at each step, and from a start
        # far off the first steps can take the lens where a good view cannot be posed.
        camera_matrix, distortion, rms, per_view, fitted = _fit_dropping_bad_views(
            fitted, board, size, (camera_matrix, distortion), dropped, beyond)
        pool = [v for v in pool if v.name not in {r.name for r in dropped}]
        limit = FIT_ANGLE
    covered = max(float(corner_angles(v.corners[m], camera_matrix, distortion, size).max()) for v, m in fitted)
    return LensFit(camera_matrix, distortion, rms,
                   [(v.name, e, int(m.sum())) for (v, m), e in zip(fitted, per_view)], covered, dropped + beyond)


def _fit_dropping_bad_views(fitted, board, size, start, dropped, beyond):
    """cv2.fisheye.calibrate over (view, corner mask) pairs from ``start`` (camera matrix,
    distortion); a view that makes it fail, wrecks it or whose RMS is an outlier is appended to
    ``dropped`` and the fit repeated without it."""
    fitted = list(fitted)
    board_points = board.object_points()
    while True:
        if len(fitted) < MIN_VIEWS:
            raise ValueError(f"only {len(fitted)} views with the board can be fitted, a calibration needs "
                             f"{MIN_VIEWS}: " + "; ".join(f"{r.name}: {r.reason}" for r in dropped + beyond))
        objects = [board_points[m] for _, m in fitted]
        images = [v.corners[m] for v, m in fitted]
        try:
            rms, matrix, coefficients, rvecs, tvecs = _opencv_fit(objects, images, size, start)
        except cv2.error as err:
            index, reason = _failed_view(err, objects, images, size, start)
            dropped.append(Rejected(fitted[index][0].name, f"ill-conditioned ({reason})"))
            del fitted[index]
            continue
        if rms > SUSPECT_RMS_PX:
            best = _best_without_one(objects, images, size, start)
            if best is not None and best[0] < rms / 2:
                dropped.append(Rejected(fitted[best[1]][0].name, f"wrecks the fit (RMS {rms:.2f} px with it, "
                                                                 f"{best[0]:.2f} px without)"))
                del fitted[best[1]]
                continue
        if not (np.isfinite(matrix).all() and np.isfinite(coefficients).all()):
            raise ValueError("the lens fit diverged (non-finite parameters); check the board size and the views")
        per_view = np.array([
            math.sqrt(np.mean(np.sum((cv2.fisheye.projectPoints(o, r, t, matrix, coefficients)[0] - i) ** 2, -1)))
            for o, i, r, t in zip(objects, images, rvecs, tvecs)])
        threshold = max(OUTLIER_FACTOR * float(np.median(per_view)), OUTLIER_FLOOR_PX)
        worst = int(np.argmax(per_view))
        if per_view[worst] <= threshold:
            return matrix, coefficients.ravel(), float(rms), per_view.tolist(), fitted
        dropped.append(Rejected(fitted[worst][0].name, f"outlier RMS {per_view[worst]:.2f} px (threshold "
                                f"{threshold:.2f} px: {OUTLIER_FACTOR:g}x the median view's, at least "
                                f"{OUTLIER_FLOOR_PX:g} px)"))
        del fitted[worst]


def _opencv_fit(objects, images, size, start, criteria=FIT_CRITERIA):
    camera_matrix, distortion = start
    return cv2.fisheye.calibrate(objects, images, size, camera_matrix.copy(), distortion.reshape(4, 1).copy(),
                                 flags=FIT_FLAGS, criteria=criteria)


def _best_without_one(objects, images, size, start):
    """(RMS, index) of the fit that leaves out one view, the best of those that run; None if none runs."""
    runs = []
    for index in range(len(objects)):
        try:
            rms = _opencv_fit(objects[:index] + objects[index + 1:], images[:index] + images[index + 1:], size,
                              start, SCREEN_CRITERIA)[0]
        except cv2.error:
            continue
        runs.append((rms, index))
    return min(runs) if runs else None


def _failed_view(error, objects, images, size, start):
    """(index, reason) of the view that made a fit fail: the one OpenCV's error names, else (some
    of its failures name none) the one whose absence lets the fit run best (a bad view can make
    the fit fail or merely wreck it, so the first whose absence lets it run may be a good one);
    ValueError if none does."""
    lines = [line.strip("> ").strip() for line in str(error).strip().splitlines()]
    found = re.search(r"error: \([^)]*\) (.*?)(?: in function .*)?$", lines[0])
    message = found.group(1) if found else " ".join(lines)
    named = re.search(r" for input array (\d+)", message)
    if named:
        return int(named.group(1)), message.replace(named.group(0), "")
    best = _best_without_one(objects, images, size, start)
    if best is None:
        raise ValueError(f"the lens fit failed: {' '.join(lines[-3:]) if len(lines) > 1 else message}")
    return best[1], "the fit fails with it and runs without it"


def corner_angles(corners, camera_matrix, distortion, size):
    """Off-axis angles (radians) of pixels (N, 1, 2) under a fit's lens; inf beyond its valid
    region (where its radius stops rising)."""
    lens = _lens(camera_matrix, distortion, size)
    pixels = corners[:, 0]
    return np.where(lens.inside_circle(pixels), lens.off_axis_angle(lens.rays(pixels)), np.inf)


def _lens(camera_matrix, distortion, size, name=""):
    return KannalaBrandtCamera(size[0], size[1], camera_matrix[0, 0], camera_matrix[1, 1], camera_matrix[0, 2],
                               camera_matrix[1, 2], k=tuple(float(c) for c in distortion), name=name)

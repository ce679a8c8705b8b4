"""The optimiser node's core, ROS-free: estimator outputs and camera poses in, as they arrive from
their topics; optimised frames out, each exactly once and in order.

:class:`LiveOptimizer` joins the pieces the node needs around
:class:`~ego_global_optimizer.optimizer.SequenceOptimizer`:

- the heatmaps and local pose of one image come as two messages: :class:`FramePairer` pairs them
  by stamp (halves that find no partner within ``idle_flush_s`` are counted as unmatched);
- each paired frame then waits, at most ``pose_wait_s`` (wall time), for the camera pose at its
  stamp from :class:`OdometryBuffer` (tracked or interpolated); a frame that gets none goes on
  without one and the optimiser fills it (held or interpolated), so no frame is dropped for want
  of odometry. Frames wait only while odometry flows: once no sample has come for
  ``pose_wait_s`` (a SLAM that lost tracking, or none at all), they go on at once, so a gap in the
  odometry delays the output by ``pose_wait_s`` at most, once, at its start;
- a stream that goes quiet for ``idle_flush_s`` (end of a bag, a stopped camera or estimator)
  is flushed: its last frames are optimised and given out, and what comes next is a new stream;
- stamps that jump back by more than ``stream_jump_s`` (a bag played again, a restarted camera)
  start a new stream, of frames and of odometry; a frame older than the previous one by less
  than that cannot be optimised in order and is counted as out of order;
- with a :class:`~ego_global_optimizer.sliding.SlidingOptimizer` (``sliding``), every frame is
  given out on the ``process()`` that takes it in, optimised in the window of the newest frames,
  and again later, ``refined``, when its segment has been optimised (the segment mode's result);
- each optimised frame is given out as :class:`~ego_global_optimizer.rigid.AvatarStream` poses it:
  fitted to the wearer's rigid skeleton once that froze (the stream's first ``freeze_after_s``),
  with joint orientations and each joint's confidence (its heatmap's peak).

The ``add_*`` methods are called from subscription callbacks and only queue; :meth:`process` does
the optimisation and is meant for one worker thread, so the subscriptions keep flowing while a
segment is optimised. Counters for the node's diagnostics are in :attr:`counts`.
"""

import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.skeleton import NUM_JOINTS

from .odometry import FramePairer, OdometryBuffer
from .rigid import AvatarStream, SkeletonSettings

HEATMAPS_SHAPE = (NUM_JOINTS, MO2CAP2_CROP.heatmap_size, MO2CAP2_CROP.heatmap_size)


@dataclass(frozen=True)
class StreamSettings:
    pose_tolerance_s: float = 0.05  # OdometryBuffer: how far from a pose sample a frame may be interpolated
    pose_match_s: float = 1e-3      # a sample this close to a stamp is the pose at that stamp
    pose_wait_s: float = 0.2        # how long a frame waits for odometry at its stamp
    idle_flush_s: float = 1.0       # no new frame for this long: the stream ended, flush it
    stream_jump_s: float = 1.0      # stamps going back further than this: a new stream
    odometry_keep_s: float = 10.0   # odometry kept behind the newest sample: the most the frames may lag it

    def __post_init__(self):
        for name in ("pose_tolerance_s", "pose_match_s", "pose_wait_s", "idle_flush_s", "stream_jump_s",
                     "odometry_keep_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive (got {getattr(self, name)})")
        if self.pose_match_s > self.pose_tolerance_s:
            raise ValueError(f"pose_match_s ({self.pose_match_s}) must not exceed pose_tolerance_s "
                             f"({self.pose_tolerance_s})")


@dataclass
class LiveResult:
    stamp: float                # seconds, as paired
    source: object              # what the caller passed with the frame (the node: the image header)
    local: np.ndarray           # (15, 3) optimised, camera frame
    world: np.ndarray           # (15, 3) world frame; NaN when no camera pose was ever known
    pose_source: str            # tracked | interpolated | held | none
    scale: float
    paired_at: float            # clock time the frame was complete (both halves in)
    confidence: np.ndarray      # (15,) each joint's heatmap peak, 0 where the heatmap has none
    local_orientations: np.ndarray  # (15, 4) joint frames (x, y, z, w) in the camera frame
    world_orientations: np.ndarray  # (15, 4) in the world; NaN with the world pose
    rigid: bool                 # fitted to the stream's frozen skeleton
    refined: bool = False       # sliding mode: the segment's result, after the frame's sliding one


def heatmap_confidence(heatmaps):
    """Each joint's confidence (15,): its heatmap's peak value, 0 for a heatmap with no positive value."""
    return np.maximum(heatmaps.reshape(len(heatmaps), -1).max(axis=1), 0.0).astype(np.float64)


@dataclass
class _Waiting:
    stamp: float
    heatmaps: np.ndarray
    local_pose: np.ndarray
    source: object
    paired_at: float
    confidence: np.ndarray = None  # heatmap_confidence, once the frame is taken in


_NEW_STREAM = object()  # queue marker: flush the current stream before the frames after it


class LiveOptimizer:
    def __init__(self, optimizer, settings=StreamSettings(), clock=time.monotonic, skeleton=SkeletonSettings(),
                 sliding=None):
        self.optimizer = optimizer  # SequenceOptimizer; touched only by process()
        self.sliding = sliding      # SlidingOptimizer or None (segment mode); touched only by process()
        self.settings = settings
        self.skeleton = skeleton
        self._avatar = AvatarStream(skeleton)  # the first output's; touched only by process()
        self._refined_avatar = AvatarStream(skeleton)  # the refined output's (sliding mode)
        self.clock = clock
        self._lock = threading.Lock()
        self._pairer = FramePairer()
        self._odometry = self._new_odometry()
        self._queue = deque()
        self._last_paired = None       # stamp of the latest frame queued
        self._last_arrival = None      # clock time of the latest frame queued
        self._odometry_heard = None    # clock time of the latest odometry sample (or of the first frame)
        self._sources = {}             # optimiser frame index -> its _Waiting until given out
        self._pushed = 0               # frames given to the optimiser in this stream
        self._given_out = 0
        self.counts = Counter()
        self.segment_ms = deque(maxlen=100)   # compute time of the recent segments
        self.window_ms = deque(maxlen=250)    # and of the recent sliding windows
        self._unrefined = deque()             # sliding mode: (frame, pose) given out, not yet in a segment
        self.wait_ms = deque(maxlen=250)      # paired -> given out, the recent frames
        self._last_report = (None, Counter())

    def _new_odometry(self):
        s = self.settings
        return OdometryBuffer(s.pose_tolerance_s, s.pose_match_s, s.odometry_keep_s)

    def warm_up(self, local_pose):
        """Optimise one throwaway segment of a still ``local_pose`` (15, 3): torch's first-call
        set-up costs about a second, which would otherwise delay the first frames of a stream."""
        heatmaps = np.zeros(HEATMAPS_SHAPE, np.float32)
        for optimizer in filter(None, (self.optimizer, self.sliding)):
            for _ in range(optimizer.config.segment_length):
                optimizer.push(heatmaps, local_pose, np.eye(4))
            optimizer.flush()

    # ------------------------------------------------------------------ inputs (any thread)

    def add_heatmaps(self, stamp, heatmaps, source=None):
        self._add_half(stamp, "heatmaps", heatmaps, source)

    def add_local_pose(self, stamp, local_pose, source=None):
        self._add_half(stamp, "local_pose", local_pose, source)

    def _add_half(self, stamp, kind, value, source):
        value = np.asarray(value, dtype=np.float32 if kind == "heatmaps" else np.float64)
        expected = HEATMAPS_SHAPE if kind == "heatmaps" else (NUM_JOINTS, 3)
        if value.shape != expected or not np.isfinite(value).all():
            with self._lock:
                self.counts[f"{kind}_refused"] += 1
            shape = "x".join(map(str, value.shape))
            raise ValueError(f"{kind.replace('_', ' ')} at {stamp:.3f} s refused: expected finite "
                             f"{'x'.join(map(str, expected))}, got {shape}"
                             + ("" if value.shape != expected else " with non-finite values"))
        with self._lock:
            self.counts[kind] += 1
            now = self.clock()
            paired = self._pairer.add(stamp, kind, (value, source), now)
            self.counts["unmatched"] = self._pairer.unmatched
            if paired is None:
                return
            stamp, (heatmaps, _), (local_pose, source) = paired  # the local pose header is the frame's
            if self._last_paired is not None and stamp <= self._last_paired:
                if self._last_paired - stamp <= self.settings.stream_jump_s:
                    self.counts["out_of_order"] += 1
                    return
                self._queue.append(_NEW_STREAM)
            self._queue.append(_Waiting(stamp, heatmaps, local_pose, source, now))
            self._last_paired, self._last_arrival = stamp, now
            if self._odometry_heard is None:  # the odometry may start after the first frame
                self._odometry_heard = now
            self.counts["frames_in"] += 1

    def add_camera_pose(self, stamp, cam_to_world):
        """Add an odometry sample. Returns a note for the log when it started a new odometry
        stream (stamps back by more than ``stream_jump_s``); ValueError for a sample that is
        refused (not finite, not rigid, not newer than the last), which is counted."""
        with self._lock:
            self.counts["odometry"] += 1
            note = None
            stamps = self._odometry.stamps
            if stamps and stamps[-1] - stamp > self.settings.stream_jump_s:
                note = f"odometry went back {stamps[-1] - stamp:.3f} s: a new odometry stream"
                self._odometry = self._new_odometry()
                self.counts["odometry_restarts"] += 1
            try:
                self._odometry.add(stamp, cam_to_world)
            except ValueError:
                self.counts["odometry_refused"] += 1
                raise
            self._odometry_heard = self.clock()
            return note

    def refuse_camera_pose(self):
        """Count an odometry message that could not even be read as a pose."""
        with self._lock:
            self.counts["odometry"] += 1
            self.counts["odometry_refused"] += 1

    # ------------------------------------------------------------------ optimisation (one worker)

    def pending(self):
        """Frames queued or inside the optimiser, not yet given out."""
        with self._lock:
            return self._pending_locked()

    def _pending_locked(self):
        return sum(isinstance(item, _Waiting) for item in self._queue) + self._pushed - self._given_out

    def process(self):
        """Optimise what is ready; returns the frames given out (LiveResult; in order, the
        refined ones among them too)."""
        results = []
        for item in self._take_ready():
            if item is _NEW_STREAM:
                results += self._flush()
                self.counts["streams"] += 1
                continue
            frame, pose = item
            frame.confidence = heatmap_confidence(frame.heatmaps)  # for its output, and its refined one
            self._sources[self._pushed] = frame
            self._pushed += 1
            if self.sliding is None:
                results += self._segment_push(frame, pose)
                continue
            began = time.perf_counter()
            window = self.sliding.push(frame.heatmaps, frame.local_pose, pose, stamp=frame.stamp)
            self.window_ms.append(1000.0 * (time.perf_counter() - began))
            results += self._results([window], self._avatar, refined=False)
            self._unrefined.append((frame, pose))
        # Sliding mode: the refinement waits while new frames' windows are given out, so that a
        # segment never delays them; it takes its turn between frames, or, should frames come
        # faster than that, one frame each call once two segments' worth wait (a bounded backlog).
        if self._unrefined and not results:
            while self._unrefined:
                results += self._segment_push(*self._unrefined.popleft())
        elif len(self._unrefined) > 2 * self.optimizer.config.segment_length:
            results += self._segment_push(*self._unrefined.popleft())
        with self._lock:  # a half still alone after idle_flush_s has lost its partner
            self._pairer.expire(self.clock(), self.settings.idle_flush_s)
            self.counts["unmatched"] = self._pairer.unmatched
        if self._pushed > self._given_out and self._idle():
            results += self._flush()
        return results

    def _segment_push(self, frame, pose):
        began = time.perf_counter()
        done = self.optimizer.push(frame.heatmaps, frame.local_pose, pose, stamp=frame.stamp)
        if done:
            self.segment_ms.append(1000.0 * (time.perf_counter() - began))
            self.counts["segments"] += 1
        return self._given(done)

    def _idle(self):
        with self._lock:
            return not self._queue and self.clock() - self._last_arrival > self.settings.idle_flush_s

    def _take_ready(self):
        """Queue items whose camera pose is settled: (frame, pose or None), and stream markers."""
        ready = []
        with self._lock:
            now = self.clock()
            wait = self.settings.pose_wait_s
            flowing = self._odometry_heard is not None and now - self._odometry_heard <= wait
            while self._queue:
                item = self._queue[0]
                if item is _NEW_STREAM:
                    ready.append(self._queue.popleft())
                    continue
                answer = self._odometry.pose_at(item.stamp)
                if answer.status == "pending" and flowing and now - item.paired_at <= wait:
                    break
                self._queue.popleft()
                self.counts[f"odometry_{answer.status}"] += 1
                ready.append((item, answer.pose))
        return ready

    def _flush(self):
        """The stream's last frames; the optimiser then starts a new stream (bone lengths, scale
        and continuity start afresh)."""
        results = []
        while self._unrefined:
            results += self._segment_push(*self._unrefined.popleft())
        began = time.perf_counter()
        done = self.optimizer.flush()
        if done:
            self.segment_ms.append(1000.0 * (time.perf_counter() - began))
            self.counts["segments"] += 1
            self.counts["flushes"] += 1
        results += self._given(done)
        if self.sliding is not None:
            self.sliding.flush()
        self._pushed = self._given_out = 0
        self._avatar, self._refined_avatar = AvatarStream(self.skeleton), AvatarStream(self.skeleton)
        return results

    def _given(self, frames):
        """The segment optimiser's frames: the output (segment mode) or the refined one (sliding)."""
        out = self._results(frames, self._avatar if self.sliding is None else self._refined_avatar,
                            refined=self.sliding is not None)
        for frame in frames:
            del self._sources[frame.index]
        self._given_out += len(frames)
        return out

    def _results(self, frames, avatar, refined):
        if not frames:
            return []
        now = self.clock()
        sources = [self._sources[frame.index] for frame in frames]
        confidences = [w.confidence for w in sources]
        avatars = avatar.poses([f.stamp for f in frames], [f.world for f in frames], [f.local for f in frames],
                               confidences)
        out = []
        for frame, waiting, confidence, pose in zip(frames, sources, confidences, avatars):
            out.append(LiveResult(frame.stamp, waiting.source, pose.local, pose.world, frame.pose_source,
                                  frame.scale, waiting.paired_at, confidence, pose.local_orientations,
                                  pose.world_orientations, pose.rigid, refined))
            if not refined:
                self.counts["frames_rigid"] += pose.rigid
                self.wait_ms.append(1000.0 * (now - waiting.paired_at))
                self.counts[f"pose_{frame.pose_source}"] += 1
        self.counts["frames_refined" if refined else "frames_out"] += len(frames)
        return out

    # ------------------------------------------------------------------ diagnostics

    def report(self):
        """What happened since the last report: (warn, message, figures) where ``warn`` says
        frames were lost, went without a camera pose or stopped coming, and ``figures`` maps
        names to numbers (input rates in Hz, recent segment and wait times in ms, totals)."""
        now = self.clock()
        with self._lock:
            counts = Counter(self.counts)
            pending = self._pending_locked()
            halves = len(self._pairer)
        last_time, last = self._last_report
        self._last_report = (now, counts)
        elapsed = now - last_time if last_time is not None else None
        new = counts - last

        def rate(name):
            return round(new[name] / elapsed, 2) if elapsed else 0.0

        def percentile(values, q):
            return round(float(np.percentile(values, q)), 2) if values else 0.0

        no_pose = new["odometry_missing"] + new["odometry_pending"]
        lost = new["unmatched"] + new["out_of_order"] + new["heatmaps_refused"] + new["local_pose_refused"]
        figures = {
            "heatmaps_hz": rate("heatmaps"), "local_pose_hz": rate("local_pose"), "odometry_hz": rate("odometry"),
            "frames_out_hz": rate("frames_out"),
            "segment_ms_p50": percentile(self.segment_ms, 50), "segment_ms_max": percentile(self.segment_ms, 100),
            "frame_wait_ms_p50": percentile(self.wait_ms, 50), "frame_wait_ms_p95": percentile(self.wait_ms, 95),
            "frames_pending": pending, "halves_waiting": halves, "frames_in": counts["frames_in"],
            "frames_out": counts["frames_out"],
            "unmatched_halves": counts["unmatched"], "out_of_order_frames": counts["out_of_order"],
            "refused_inputs": counts["heatmaps_refused"] + counts["local_pose_refused"],
            "odometry_samples": counts["odometry"], "odometry_refused": counts["odometry_refused"],
            "frames_without_odometry": counts["odometry_missing"] + counts["odometry_pending"],
            "frames_pose_interpolated": counts["pose_interpolated"], "frames_pose_held": counts["pose_held"],
            "frames_without_world_pose": counts["pose_none"], "streams_flushed": counts["flushes"],
            "frames_rigid": counts["frames_rigid"], "skeleton_frozen": int(self._avatar.skeleton.frozen),
            "frames_refined": counts["frames_refined"], "window_ms_p50": percentile(self.window_ms, 50),
        }
        problems = []
        if lost:
            problems.append(f"{lost} frames lost (unmatched, out of order or refused)")
        if no_pose:
            problems.append(f"{no_pose} frames without odometry at their stamp")
        if new["odometry_refused"]:
            problems.append(f"{new['odometry_refused']} odometry samples refused")
        flowing = new["frames_in"] or pending
        message = "; ".join(problems) or (f"{figures['frames_out_hz']:g} frames/s" if flowing else "waiting for frames")
        return bool(problems), message, figures

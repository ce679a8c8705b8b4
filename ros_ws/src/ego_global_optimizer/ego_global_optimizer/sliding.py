"""Sliding-window optimisation: each frame's optimised pose as soon as the frame is in.

:class:`SlidingOptimizer` keeps the newest ``segment_length`` frames (10) and, on every new frame,
optimises that window with both stages of :class:`~ego_global_optimizer.optimizer.SegmentOptimizer`
(the same energies, priors and weights as the segment mode), then gives out the newest frame's
result at once: strictly causal, no wait for a segment to fill. Each window
- starts warm: each stage's search starts from the previous window's result shifted by one frame,
  with the new frame at its data term (the estimator's pose; in the world, that pose moved by its
  camera pose), so its ``config.sliding_iterations`` LBFGS iterations (1) refine a window whose
  first nine frames were optimised already;
- holds on to what was given out: the continuity term ties its first nine frames to the previous
  window's (the segment mode ties the two overlap frames), so consecutive outputs agree;
- fills camera poses as the segment mode does (interpolated between tracked frames of the window,
  held after the last tracked one, "none" while no pose was ever known), and, with
  ``scale_mode="body"``, scales the odometry by the body's running estimate, re-solved every
  ``config.stride`` frames (the segment mode's cadence).

The frame given out is not the window's last: the window ends with ``config.sliding_pad_frames``
(1) copies of the newest frame. A VAE prior reconstructs a window's edge frames worst, and the
newest frame at the edge has no later frame to be smooth with; held once, it sits one frame in,
with the copy as its (still) future. And its pose is fused with the newest estimates as a
complementary filter fuses a model's prediction with a measurement: out = optimised +
``sliding_measurement_gain`` (0.35) x (measured - optimised), the measurement being the
estimator's poses (local, and moved to the world by the frame's camera pose) low-passed over a
time constant of ``sliding_measurement_lowpass_frames``. With both at 0 this is the plain window's
newest frame. Measured on val and test (docs/optimiser.md, "The sliding window's newest frame"):
the plain window's newest frame lost to the causal one-euro filter on all three MPJPEs, mostly at
the wrists and elbows, where it was worse than the estimator's own poses, not lagging them.

A stream shorter than a window is padded at its start with its first frame. ``flush()`` ends the
stream (nothing is left to give out: every frame was given out when pushed).
"""

from collections import deque
from dataclasses import replace

import numpy as np
import torch

from ego_msgs_py.skeleton import NUM_JOINTS, PARENTS

from .optimizer import (FrameResult, OptimizerConfig, SegmentOptimizer, SegmentTiming, checked_frame,
                        metric_camera_poses, segment_inputs)


class RollingHeatmaps:
    """The sliding window's heatmaps (L, 15, S, S) as one contiguous view of a longer buffer, so
    that a push writes its frame (and the copies held after it) once rather than re-stacking the
    whole window: the window's last ``held`` frames repeat its newest real one, and a stream's
    first windows are padded at their start with its first frame (:class:`SlidingOptimizer`).
    Once every few windows the frames still needed move to the buffer's start."""

    def __init__(self, length, held, windows=4):
        self.real, self.held = length - held, held
        self.capacity = windows * length
        self._buffer = None
        self._newest = None  # the buffer index of the newest real frame

    def push(self, heatmaps):
        """Add one frame's heatmaps (15, S, S) float32; returns the window as a tensor that shares
        the buffer's memory, valid until the next push."""
        if self._buffer is None:
            self._buffer = np.empty((self.capacity, *heatmaps.shape), np.float32)
            self._newest = self.real - 1
            self._buffer[:self._newest + self.held + 1] = heatmaps
        else:
            self._newest += 1
            if self._newest + self.held >= self.capacity:
                self._buffer[:self.real - 1] = self._buffer[self._newest - self.real + 1:self._newest]
                self._newest = self.real - 1
            self._buffer[self._newest:self._newest + self.held + 1] = heatmaps
        return torch.from_numpy(self._buffer[self._newest - self.real + 1:self._newest + self.held + 1])


class SlidingOptimizer:
    """Frames in, each frame's result out on its push (module docstring)."""

    def __init__(self, camera, local_prior, global_prior, config=OptimizerConfig()):
        self.config = config
        # One LBFGS step per stage and window: the segment mode's secant step takes a second
        # gradient per window for next to nothing on val (docs/benchmark.md, "Weights").
        self.segment = SegmentOptimizer(camera, local_prior, global_prior,
                                        replace(config, iterations=config.sliding_iterations,
                                                line_search="strong_wolfe"))
        self.timing = SegmentTiming()  # per window
        self._start_stream()

    def _start_stream(self):
        self._window = deque(maxlen=self.config.segment_length)
        self._heatmaps = RollingHeatmaps(self.config.segment_length, self.config.sliding_pad_frames)
        self._pushed = 0
        self._previous = None        # (local, world) (L, 15, 3) numpy of the last window
        self._bone_sum = np.zeros(NUM_JOINTS)
        self._last_pose = None       # latest tracked pose (odometry units) that left the window
        self._scale = 1.0
        self._measured = None  # the newest estimates low-passed (camera frame)
        self.scale_estimator = None
        if self.config.scale_mode == "body":
            from .scale import BodyScaleEstimator

            self.scale_estimator = BodyScaleEstimator(noise_m=self.config.scale_noise_m)

    def push(self, heatmaps, local_pose, cam_to_world=None, stamp=None):
        """Add one frame (as :meth:`SequenceOptimizer.push`); returns its FrameResult."""
        frame = checked_frame(heatmaps, local_pose, cam_to_world, stamp)
        if len(self._window) == self._window.maxlen:
            leaving = self._window[0]
            if np.isfinite(leaving.cam_to_world).all():
                self._last_pose = leaving.cam_to_world
        self._window.append(frame)
        heatmaps = self._heatmaps.push(frame.heatmaps)
        self._pushed += 1
        self._bone_sum += np.linalg.norm(frame.local - frame.local[list(PARENTS)], axis=-1)
        if self.scale_estimator is not None:
            self.scale_estimator.add(frame.local[None], frame.cam_to_world[None])
            if self._pushed % self.config.stride == 0:
                estimate = self.scale_estimator.scale  # a solve over every pair so far: once
                if estimate is not None:
                    self._scale = float(estimate)
        return self._optimise_window(heatmaps)

    def flush(self):
        """End of stream: the next push starts a new one (bone lengths, scale, warm start afresh)."""
        self._start_stream()
        return []

    def _optimise_window(self, heatmaps):
        length, held = self.config.segment_length, self.config.sliding_pad_frames
        frames = list(self._window)[-(length - held):]
        frames = frames + [frames[-1]] * held
        frames = [frames[0]] * (length - len(frames)) + frames
        raw = np.stack([f.cam_to_world for f in frames])
        poses, source = metric_camera_poses(raw, self._last_pose, self._scale)
        inputs = segment_inputs(frames, poses, self._bone_sum / self._pushed, self.config, heatmaps)
        has_pose = source != "none"
        inputs.warm_start = True
        if self._previous is not None:
            # The previous window's real frames but its first are this window's first ones.
            previous_local, previous_world = self._previous
            inputs.previous_local = torch.from_numpy(previous_local[1:length - held]).float()
            if np.isfinite(previous_world).all():
                inputs.previous_world = torch.from_numpy(previous_world[1:length - held]).float()
        local, world, local_ms, global_ms = self.segment.optimise(inputs, global_stage=bool(has_pose.all()))
        self.timing.local_ms.append(local_ms)
        self.timing.global_ms.append(global_ms)
        local, world = local.double().numpy(), world.double().numpy()
        world[~has_pose] = np.nan
        self._previous = (local, world)
        newest = length - 1 - held
        out_local, out_world = local[newest], world[newest]
        gain = self.config.sliding_measurement_gain
        if gain:
            # Low-passed in the camera frame, then moved by the frame's camera pose: a filter in
            # the world would lag every head movement.
            alpha = 1.0 / (1.0 + self.config.sliding_measurement_lowpass_frames)
            estimate = frames[newest].local
            measured = estimate if self._measured is None else self._measured + alpha * (estimate - self._measured)
            self._measured = measured
            out_local = out_local + gain * (measured - out_local)
            if has_pose[newest]:
                measured_world = measured @ poses[newest, :3, :3].T + poses[newest, :3, 3]
                out_world = out_world + gain * (measured_world - out_world)
        return FrameResult(self._pushed - 1, frames[newest].stamp, out_local, out_world, source[newest], self._scale)


def optimize_sliding(camera, local_prior, global_prior, heatmaps, local_init, cam_to_world,
                     config=OptimizerConfig(), stamps=None):
    """Offline use of :class:`SlidingOptimizer`: each frame's pose as the live sliding mode gives
    it out. Returns a :class:`~ego_global_optimizer.optimizer.SequenceResult`."""
    from .optimizer import SequenceResult

    optimiser = SlidingOptimizer(camera, local_prior, global_prior, config)
    results = [optimiser.push(heatmaps[t], local_init[t], None if cam_to_world is None else cam_to_world[t],
                              None if stamps is None else stamps[t]) for t in range(len(local_init))]
    return SequenceResult(np.stack([r.local for r in results]), np.stack([r.world for r in results]),
                          np.array([r.pose_source for r in results]), np.array([r.scale for r in results]),
                          optimiser.timing)

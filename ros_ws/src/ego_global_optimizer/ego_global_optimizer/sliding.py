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


class SlidingOptimizer:
    """Frames in, each frame's result out on its push (module docstring)."""

    def __init__(self, camera, local_prior, global_prior, config=OptimizerConfig()):
        self.config = config
        # One LBFGS step per stage and window: the segment mode's secant step would take 44 % more
        # time per window for 0.14 mm on val (docs/benchmark.md, "Weights").
        self.segment = SegmentOptimizer(camera, local_prior, global_prior,
                                        replace(config, iterations=config.sliding_iterations,
                                                line_search="strong_wolfe"))
        self.timing = SegmentTiming()  # per window
        self._start_stream()

    def _start_stream(self):
        self._window = deque(maxlen=self.config.segment_length)
        self._pushed = 0
        self._previous = None        # (local, world) (L, 15, 3) numpy of the last window
        self._bone_sum = np.zeros(NUM_JOINTS)
        self._last_pose = None       # latest tracked pose (odometry units) that left the window
        self._scale = 1.0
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
        self._pushed += 1
        self._bone_sum += np.linalg.norm(frame.local - frame.local[list(PARENTS)], axis=-1)
        if self.scale_estimator is not None:
            self.scale_estimator.add(frame.local[None], frame.cam_to_world[None])
            if self._pushed % self.config.stride == 0:
                estimate = self.scale_estimator.scale  # a solve over every pair so far: once
                if estimate is not None:
                    self._scale = float(estimate)
        return self._optimise_window()

    def flush(self):
        """End of stream: the next push starts a new one (bone lengths, scale, warm start afresh)."""
        self._start_stream()
        return []

    def _optimise_window(self):
        length = self.config.segment_length
        frames = list(self._window)
        pad = length - len(frames)
        frames = [frames[0]] * pad + frames
        raw = np.stack([f.cam_to_world for f in frames])
        poses, source = metric_camera_poses(raw, self._last_pose, self._scale)
        inputs = segment_inputs(frames, poses, self._bone_sum / self._pushed, self.config)
        has_pose = source != "none"
        inputs.warm_start = True
        if self._previous is not None:
            previous_local, previous_world = self._previous
            inputs.previous_local = torch.from_numpy(previous_local[1:]).float()
            if np.isfinite(previous_world).all():
                inputs.previous_world = torch.from_numpy(previous_world[1:]).float()
        local, world, local_ms, global_ms = self.segment.optimise(inputs, global_stage=bool(has_pose.all()))
        self.timing.local_ms.append(local_ms)
        self.timing.global_ms.append(global_ms)
        local, world = local.double().numpy(), world.double().numpy()
        world[~has_pose] = np.nan
        self._previous = (local, world)
        return FrameResult(self._pushed - 1, frames[-1].stamp, local[-1], world[-1], source[-1], self._scale)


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

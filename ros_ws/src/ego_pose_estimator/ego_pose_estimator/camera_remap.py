"""The wearer's camera into the model's: one precomputed ``cv2.remap`` table per pair of cameras.

A network sees the camera it was trained on: its principal point, lens curve and image circle.
A frame of any other calibrated camera is mapped into that camera's image before the network:
for each pixel of the model's input crop, its ray under the model's camera, projected by the
wearer's camera, is where the pixel is read from (bilinear). Both cameras look along the same
rays, so the rays decoded from the heatmaps, and the local pose, are in the wearer's camera frame
as they are. Pixels the wearer's lens does not see (beyond its field of view, its image circle or
its sensor) are black, as outside the model camera's image circle.

The table samples the crop at :data:`SUPERSAMPLING` times the network's input resolution along
each axis and the result is area-averaged down, as the plain path crops the full-resolution
frame and area-averages it: a wearer's camera with more pixels per degree than the input keeps
its detail antialiased, rather than point-sampled.
"""

import cv2
import numpy as np

SUPERSAMPLING = 2
_OUTSIDE = -16.0  # a source pixel far enough off the image that the bilinear tap reads only the black border


class InputRemap:
    """Frames of ``source`` (the wearer's camera) -> the network input of ``target`` (the model's
    camera) over ``crop`` (the model's crop of the target's image), ``crop.input_size`` square."""

    def __init__(self, source, target, crop):
        size = crop.input_size * SUPERSAMPLING
        if crop.crop_size % size:
            size = crop.input_size
        self.source, self.target, self.crop = source, target, crop
        self.size = (source.width, source.height)
        uv = crop.grid_centres(size)
        wanted = target.inside_circle(uv)
        read, projects = source.project(target.rays(uv), return_mask=True)
        seen = wanted & projects & source.inside_circle(read) & source.inside_image(read)
        read[~seen] = _OUTSIDE
        self.maps = cv2.convertMaps(read[..., 0].astype(np.float32), read[..., 1].astype(np.float32),
                                    cv2.CV_16SC2)
        # The share of the model camera's image circle that the wearer's lens sees.
        self.coverage = float(seen.sum() / max(wanted.sum(), 1))
        self._resized = size != crop.input_size

    def __call__(self, image):
        """One frame (H, W, 3) or (H, W) uint8 of the source camera -> the network input crop."""
        mapped = cv2.remap(image, *self.maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if not self._resized:
            return mapped
        side = self.crop.input_size
        return cv2.resize(mapped, (side, side), interpolation=cv2.INTER_AREA)


def heatmap_resampling(model_camera, model_crop, output_camera, output_crop):
    """Where each cell centre of ``output_crop``'s heatmap grid over ``output_camera`` falls on the
    model's heatmap grid (``model_crop`` over ``model_camera``): (x, y) float32 maps for
    ``cv2.remap``, -1 where the model's camera does not see the cell's ray (its heatmap reads 0).
    None when the two grids are the same."""
    if model_camera == output_camera and model_crop == output_crop:
        return None
    centres = output_crop.grid_centres(output_crop.heatmap_size)
    if model_camera == output_camera:
        uv, seen = centres, np.ones(centres.shape[:-1], bool)
    else:
        uv, seen = model_camera.project(output_camera.rays(centres), return_mask=True)
        seen &= model_camera.inside_circle(uv)
    xy = model_crop.fisheye_to_grid(uv, model_crop.heatmap_size)
    xy[~seen] = -1.0
    return xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32)

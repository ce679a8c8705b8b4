"""The Mo2Cap2 network crop and heatmap grid, in fisheye pixel coordinates.

The 1280x1024 fisheye image is cropped to its central 1024x1024 columns (128 px off each side),
resized to 256x256 for the network, and the network's heatmaps are 64x64 over that crop.

Pixel convention (as in :mod:`ego_msgs_py.fisheye`): continuous coordinates, integer values at
pixel centres. A crop pixel (row r, column c) of a crop with ``scale`` fisheye pixels per crop
pixel covers fisheye u in [x0 + scale*c - 0.5, x0 + scale*(c+1) - 0.5), so its centre is at
u = x0 + scale*c + (scale - 1)/2, and likewise for v. For the 64x64 heatmaps (scale 16) a cell
(i, j) is centred on fisheye pixel (128 + 16 j + 7.5, 16 i + 7.5).

The heatmaps on ``/ego/heatmaps`` are that grid over the image of one camera, the Mo2Cap2 rig
(:func:`heatmap_camera`), whatever the wearer's camera is: the estimator maps each frame into that
camera (or a model's output onto it), and the optimiser projects into that grid with that camera.
A camera's rays are the same directions in both cameras, so no pose changes frame.
"""

import functools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CropGeometry:
    """A square crop of ``crop_size`` fisheye pixels centred horizontally in the image."""

    image_width: int = 1280
    image_height: int = 1024
    crop_size: int = 1024
    input_size: int = 256
    heatmap_size: int = 64

    def __post_init__(self):
        if self.crop_size > min(self.image_width, self.image_height):
            raise ValueError(f"crop of {self.crop_size} px does not fit a {self.image_width}x{self.image_height} image")
        for size in (self.input_size, self.heatmap_size):
            if self.crop_size % size:
                raise ValueError(f"crop of {self.crop_size} px is not a multiple of {size}")

    @property
    def origin(self):
        """Fisheye (u, v) of the crop's top-left corner pixel centre."""
        return np.array([(self.image_width - self.crop_size) // 2, (self.image_height - self.crop_size) // 2],
                        dtype=np.float64)

    def _scale(self, size):
        return self.crop_size / size

    def fisheye_to_grid(self, uv, size):
        """Fisheye pixels (..., 2) -> continuous (x, y) on a ``size`` grid over the crop (centres integer)."""
        scale = self._scale(size)
        return (np.asarray(uv, dtype=np.float64) - self.origin - (scale - 1) / 2) / scale

    def grid_to_fisheye(self, xy, size):
        """Continuous (x, y) on a ``size`` grid (..., 2) -> fisheye pixels."""
        scale = self._scale(size)
        return np.asarray(xy, dtype=np.float64) * scale + self.origin + (scale - 1) / 2

    def grid_centres(self, size):
        """Fisheye (u, v) of every cell centre of a ``size`` grid: (size, size, 2), row-major."""
        idx = np.arange(size, dtype=np.float64)
        x, y = np.meshgrid(idx, idx)
        return self.grid_to_fisheye(np.stack([x, y], -1), size)

    def crop_image(self, image):
        """The crop of a full fisheye image (H, W, ...) at full resolution (crop_size square)."""
        x0, y0 = self.origin.astype(int)
        if image.shape[0] != self.image_height or image.shape[1] != self.image_width:
            raise ValueError(
                f"image of {image.shape[1]}x{image.shape[0]} px does not match the crop geometry's "
                f"{self.image_width}x{self.image_height}")
        return image[y0:y0 + self.crop_size, x0:x0 + self.crop_size]

    def gaussian_heatmaps(self, uv, sigma_cells=1.0, valid=None):
        """Ground-truth heatmaps (..., J, S, S), S = heatmap_size, of fisheye pixels (..., J, 2): a
        Gaussian of ``sigma_cells`` around each joint's pixel, peak 1 at the exact sub-cell
        position; all zeros for a joint marked not ``valid`` (..., J) (e.g. outside the image circle)."""
        xy = self.fisheye_to_grid(uv, self.heatmap_size)
        idx = np.arange(self.heatmap_size, dtype=np.float64)
        # Separable: one exp per row and per column instead of per cell: twice as fast, the same float32 values.
        gx = np.exp(-(idx - xy[..., 0, None]) ** 2 / (2.0 * sigma_cells ** 2))
        gy = np.exp(-(idx - xy[..., 1, None]) ** 2 / (2.0 * sigma_cells ** 2))
        maps = gy[..., :, None] * gx[..., None, :]
        if valid is not None:
            maps[~np.asarray(valid, dtype=bool)] = 0.0
        return maps.astype(np.float32)

    def heatmap_peaks(self, maps):
        """Heatmaps (..., J, S, S), S = heatmap_size -> each map's peak: fisheye pixels (..., J, 2)
        and peak value (..., J).

        The argmax cell is refined to sub-cell precision along each axis by the parabola through the
        log values of three cells in its row (column): the argmax and its neighbours, the window
        shifted inward at the grid's border. The log of a Gaussian is quadratic in x and in y, so
        this recovers a Gaussian's centre and amplitude exactly, whatever its width. The refined
        peak stays within the grid (cell edges -0.5 and S - 0.5). A map whose maximum is not
        positive (all zeros: a joint with no detection) gives NaN pixels and value 0.
        """
        m = np.asarray(maps)
        size = self.heatmap_size
        if m.ndim < 3 or m.shape[-2:] != (size, size):
            raise ValueError(f"maps must have shape (..., J, {size}, {size}), got {m.shape}")
        flat = m.reshape(-1, size * size)
        maps_index = np.arange(len(flat))
        best = flat.argmax(axis=1)
        peak = flat[maps_index, best].astype(np.float64)
        found = peak > 0
        row, col = np.divmod(best, size)
        value = np.log(np.where(found, peak, 1.0))
        xy = np.stack([col, row], axis=-1).astype(np.float64)
        steps = np.array([-1, 0, 1])
        for axis, (at, stride) in enumerate(((col, 1), (row, size))):
            centre = np.clip(at, 1, size - 2)
            cells = best[:, None] + (centre - at)[:, None] * stride + steps * stride
            # Floor the samples so that a map with zeros around its peak keeps the argmax.
            samples = np.maximum(flat[maps_index[:, None], cells].astype(np.float64), 1e-9 * peak[:, None])
            low, mid, high = np.log(np.where(found[:, None], samples, 1.0)).T
            curvature, slope = (low + high - 2.0 * mid) / 2.0, (high - low) / 2.0
            concave = curvature < 0
            start = at - centre  # the argmax, relative to the window's centre
            offset = np.where(concave, -slope / np.where(concave, 2.0 * curvature, 1.0), start)
            offset = np.clip(offset + centre, -0.5, size - 0.5) - centre
            value += slope * (offset - start) + curvature * (offset ** 2 - start ** 2)
            xy[:, axis] = centre + offset
        uv = self.grid_to_fisheye(xy, size)
        uv[~found] = np.nan
        return uv.reshape(m.shape[:-2] + (2,)), np.where(found, np.exp(value), 0.0).reshape(m.shape[:-2])


MO2CAP2_CROP = CropGeometry()

# The Mo2Cap2 rig's OCamCalib calibration (data/calibration/mo2cap2_rig_fisheye.json, from
# github.com/jianwang-mpi/egowholemocap, Apache-2.0), the camera the shipped network is trained on.
# Held here, not read from data/, since the nodes' installs carry no data folder.
_HEATMAP_CALIBRATION = {
    "name": "egosyn",
    "size": [1280, 1024],
    "intrinsic": [[500, 0, 659.7087109684564, 0], [0, 500, 530.0556618148025, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    "imageCircleRadius": 512.0,
    "polynomialC2W": [-292.4126419694919, 0.0, 1.075613595858202e-03, 2.072664555244253e-07,
                      4.493499097653669e-10, -1.192028310212584e-15, -1.822337421183959e-17],
    "polynomialW2C": [478.5893205484341, 350.3715828980770, 79.00065565120241, 62.28794005673283,
                      32.64466851189552, 15.68380500967838, 7.766879336977007, 2.190791369989537,
                      -0.1084229689289942, -0.1903842667463734, -0.02776267870029922],
}


@functools.lru_cache(maxsize=1)
def heatmap_camera():
    """The camera whose :data:`MO2CAP2_CROP` grid ``/ego/heatmaps`` is on (the Mo2Cap2 rig)."""
    from .fisheye import FisheyeCamera

    return FisheyeCamera.from_dict(_HEATMAP_CALIBRATION, source="ego_msgs_py.crop (the Mo2Cap2 rig)")

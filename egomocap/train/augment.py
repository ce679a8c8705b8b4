"""The training images' augmentation, on each batch in torch: the geometric moves of a fisheye
about its principal point, the photometric and sensor effects, occluders and partial crops
(the list is in :mod:`egomocap.train.estimator`)."""

import math

import cv2
import numpy as np
import torch

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.skeleton import MIRROR
from ego_pose_estimator.network import NORM_MEAN, NORM_STD
from egomocap.render.renderer import HEATMAP_SIGMA_CELLS

CHROMATIC_ABERRATION = 0.2  # share of the images with colour fringes




class Augmenter:
    """Random batch augmentation for one calibration's renders (see the module docstring)."""

    def __init__(self, camera, max_roll_deg=12.0, max_zoom=0.08, crop=MO2CAP2_CROP, noise_seed=0,
                 partial_crops=0.1, max_shift_px=0.0, occluders=0.0):
        self.camera, self.crop = camera, crop
        self.partial_crops, self.max_shift, self.occluders = partial_crops, max_shift_px, occluders
        self.max_roll, self.max_zoom = math.radians(max_roll_deg), max_zoom
        self.centre = np.array([camera.cx, camera.cy])
        self.size = crop.input_size
        self.centre_grid = crop.fisheye_to_grid(self.centre, crop.input_size)
        # A bank of sensor-noise images, drawn once: a fresh normal per pixel cost more than the network's backward.
        self.noise = np.random.default_rng(noise_seed).standard_normal((16, self.size, self.size, 3), np.float32)

    def geometry(self, rng, count):
        """Per-sample 2x2 maps A (fisheye pixels about the principal point: p' = c + A (p - c) + t)
        and mirror flags; the shifts t are :meth:`shifts`."""
        roll = rng.uniform(-self.max_roll, self.max_roll, count)
        zoom = np.exp(rng.uniform(-math.log1p(self.max_zoom), math.log1p(self.max_zoom), count))
        mirror = rng.random(count) < 0.5
        cos, sin = np.cos(roll), np.sin(roll)
        rotation = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)
        flip = np.where(mirror, -1.0, 1.0)
        maps = zoom[:, None, None] * rotation * np.stack([flip, np.ones(count)], -1)[:, None, :]
        return maps, mirror

    def shifts(self, rng, count):
        """Per-sample moves t (B, 2) of the principal point, fisheye pixels, uniform in a disc of
        ``max_shift_px``: a rig like the training camera but not centred alike, used uncalibrated."""
        if not self.max_shift:
            return np.zeros((count, 2))
        angle, radius = rng.uniform(0.0, 2.0 * np.pi, count), self.max_shift * np.sqrt(rng.random(count))
        return np.stack([np.cos(angle), np.sin(angle)], -1) * radius[:, None]

    def __call__(self, images, joints_2d, distances, in_circle, rng):
        """uint8 (B, 256, 256, 3) + labels -> normalised inputs (B, 3, 256, 256, channels-last),
        target heatmaps (B, 15, 64, 64), distances (B, 15) and rays (B, 15, 3), all float32 torch
        tensors. A joint's target ray is the calibration's ray through its pixel in the augmented
        image (what the estimator decodes there: after a zoom, not the joint's true direction), or
        zero where it gets no heatmap."""
        count = len(images)
        maps, mirror = self.geometry(rng, count)
        shift = self.shifts(rng, count)
        scale = self.crop.crop_size / self.size  # fisheye pixels per input pixel
        # Per image in uint8 with OpenCV: ~10x cheaper than float grid_sample and pow on the batch.
        exposure = np.exp(rng.uniform(math.log(0.6), math.log(1.5), count))
        balance = rng.uniform(0.85, 1.15, (count, 3))
        gamma = rng.uniform(0.75, 1.35, count)
        grey = rng.random(count) < 0.15
        blur = rng.random(count) < 0.2
        aberration = np.where(rng.random(count) < CHROMATIC_ABERRATION, rng.uniform(0.002, 0.008, count), 0.0)
        levels = np.arange(256.0) / 255.0
        out = np.empty((count, self.size, self.size, 3), np.uint8)
        for i in range(count):
            move = self.centre_grid + shift[i] / scale - maps[i] @ self.centre_grid
            warp = np.concatenate([maps[i], move[:, None]], 1)
            image = cv2.warpAffine(images[i], warp, (self.size, self.size), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            table = np.clip(levels[:, None] * exposure[i] * balance[i], 0.0, 1.0) ** gamma[i]
            image = cv2.LUT(image, (255.0 * table + 0.5).astype(np.uint8)[:, None, :])
            if grey[i]:
                image = cv2.cvtColor(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
            if blur[i]:
                image = cv2.blur(image, (3, 3))
            if aberration[i]:
                image = chromatic_aberration(image, self.centre_grid + shift[i] / scale, aberration[i])
            out[i] = image
        uv = self.centre + shift[:, None, :] + np.einsum("bij,bkj->bki", maps, joints_2d - self.centre)
        self.occlude(out, rng)
        cut_away = self.partial_crop(out, uv, rng)
        # Noise and normalisation per image in numpy: one cache-friendly thread beats torch's
        # threaded passes over the whole batch here.
        pixels = np.empty(out.shape, np.float32)
        for i, (bank, sigma) in enumerate(zip(rng.integers(0, len(self.noise), count), rng.uniform(0.0, 0.03, count))):
            image = out[i].astype(np.float32)
            image += self.noise[bank] * np.float32(255.0 * sigma)
            np.clip(image, 0.0, 255.0, out=image)
            image *= np.float32(1.0 / (255.0 * NORM_STD))
            image -= np.float32(NORM_MEAN / NORM_STD)
            pixels[i] = image
        x = torch.from_numpy(pixels).permute(0, 3, 1, 2)  # NHWC memory: a channels-last (B, 3, S, S) view

        zoom = np.sqrt(np.abs(np.linalg.det(maps)))
        valid = in_circle & (np.linalg.norm(uv - self.centre - shift[:, None, :], axis=-1)
                             <= self.camera.image_circle_radius * zoom[:, None])
        valid &= ~cut_away
        distances = np.array(distances, dtype=np.float32)
        swap = list(MIRROR)
        uv[mirror], valid[mirror], distances[mirror] = uv[mirror][:, swap], valid[mirror][:, swap], \
            distances[mirror][:, swap]
        rays = np.zeros(uv.shape[:2] + (3,), np.float32)
        rays[valid] = self.camera.rays(uv[valid])
        return x, torch.from_numpy(self.crop.gaussian_heatmaps(uv, HEATMAP_SIGMA_CELLS, valid)), \
            torch.from_numpy(distances), torch.from_numpy(rays)

    def occlude(self, images, rng):
        """Cover, in an ``occluders`` share of the images (in place), an ellipse 10-40 % of the
        crop across with a piece of another image of the batch: something between the lens and
        the body (a hand-held thing, a table's edge, a passer-by). The labels stay: the joints
        behind it are where they were, to be inferred."""
        size = self.size
        for i in np.flatnonzero(rng.random(len(images)) < self.occluders):
            mask = np.zeros((size, size), np.uint8)
            centre = tuple(int(v) for v in rng.uniform(0.15 * size, 0.85 * size, 2))
            axes = tuple(int(v) for v in rng.uniform(0.05 * size, 0.2 * size, 2))
            cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
            donor = images[int(rng.integers(len(images)))]
            piece = np.roll(donor, tuple(int(v) for v in rng.integers(0, size, 2)), axis=(0, 1))
            images[i][mask > 0] = piece[mask > 0]

    def partial_crop(self, images, uv, rng):
        """Blacken, in a ``partial_crops`` share of the images (in place), everything beyond a
        straight cut through the image circle from one side, 5-30 % of the crop deep: a sensor
        smaller than the circle, or a frame cropped on its way, as real rigs deliver. The
        joints beyond the cut get no heatmap (as those outside the circle); their distances stay
        targets. Returns (B, 15) bool: the joints cut away."""
        cut_away = np.zeros(uv.shape[:2], bool)
        grid = self.crop.fisheye_to_grid(uv, self.size)  # (B, 15, 2) crop pixels (x, y)
        for i in np.flatnonzero(rng.random(len(images)) < self.partial_crops):
            side, depth = rng.integers(4), int(rng.uniform(0.05, 0.30) * self.size)
            axis = side % 2  # 0: a cut from the left or right (x), 1: from the top or bottom (y)
            if side < 2:
                edge = depth
                cut_away[i] = grid[i, :, axis] < edge - 0.5
                (images[i, :, :edge] if axis == 0 else images[i, :edge]).fill(0)
            else:
                edge = self.size - depth
                cut_away[i] = grid[i, :, axis] >= edge - 0.5
                (images[i, :, edge:] if axis == 0 else images[i, edge:]).fill(0)
        return cut_away


def chromatic_aberration(image, centre, strength):
    """``image`` (S, S, 3) RGB uint8 with its red channel magnified by 1 + ``strength`` about
    ``centre`` (x, y) and its blue one shrunk by as much: the colour fringes of a simple lens,
    growing toward the rim."""
    out = image.copy()
    size = image.shape[1], image.shape[0]
    for channel, scale in ((0, 1.0 + strength), (2, 1.0 - strength)):
        warp = np.array([[scale, 0.0, (1.0 - scale) * centre[0]], [0.0, scale, (1.0 - scale) * centre[1]]])
        out[..., channel] = cv2.warpAffine(np.ascontiguousarray(image[..., channel]), warp, size,
                                           flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out

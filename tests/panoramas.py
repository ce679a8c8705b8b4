"""Small synthetic panoramas of known content for the tests of the photographed surroundings
(the real ones are the shared set's, egomocap/render/environment.py)."""

import math

import cv2
import numpy as np

SUN = np.array([math.cos(math.radians(60)), 0.0, math.sin(math.radians(60))])  # 60 degrees up toward +x


def write_panorama(path, rgb):
    """Write linear RGB (H, 2H, 3) float32 as Radiance .hdr."""
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]).astype(np.float32))
    return path


def directions(height, width):
    """World unit directions (H, W, 3) of an equirectangular image's pixel centres."""
    latitude = (0.5 - (np.arange(height) + 0.5) / height) * math.pi
    longitude = (0.5 - (np.arange(width) + 0.5) / width) * 2.0 * math.pi
    lon, lat = np.meshgrid(longitude, latitude)
    return np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], -1)


def synthetic_environments(folder):
    """Two panoramas in ``folder``: a sunlit field (a bright sun at ``SUN``, green ground, blue
    sky) and an evenly lit grey room; and a file that is not a panorama."""
    folder.mkdir(parents=True, exist_ok=True)
    d = directions(128, 256)
    field = np.where(d[..., 2:] < 0, [0.1, 0.3, 0.05], [0.3, 0.5, 1.0]).astype(np.float32)
    field[(d @ SUN) > math.cos(math.radians(4))] = 400.0
    write_panorama(folder / "field.hdr", field)
    write_panorama(folder / "room.hdr", np.full((128, 256, 3), 2.0, np.float32))
    (folder / "README.md").write_text("not a panorama")
    return folder

"""Photographed surroundings for the mesh renderer: 360-degree HDR panoramas (docs/data.md).

A :class:`Panorama` is an equirectangular, linear-light image of a real place (longitude across,
latitude down, the horizon on the middle row), world z up. It stands in for the procedural room
(:mod:`.scene`) in three ways:

- what the fisheye sees beyond the body: each pixel's world ray looks the panorama up
  (bilinear, longitude wrapping); a ray that goes down meets the floor z = 0, which gives the
  depth the body is z-buffered against and the floor's part label, the panorama's lower half
  being the real ground photographed from about head height;
- the body's light: the panorama's irradiance by second-order spherical harmonics (Ramamoorthi
  and Hanrahan 2001: nine coefficients per channel, projected once per panorama), evaluated at
  every vertex normal;
- the body's shadow on the floor: cast along the panorama's dominant light (the direction of its
  first-order harmonics), as dark as the light is directional; under an even sky a softer
  shadow straight down.

Each look turns the panorama about the vertical by a random yaw and scales its exposure. The
panoramas are normalised once so that the mean of the ground's luminance and of a grey body's is
:data:`GROUND_LUMINANCE`:
their absolute values range over orders of magnitude (night street, noon field); and a grey
body under its light sends back as much (a camera exposes for the whole picture).

:func:`find_environments` lists a folder's ``.hdr`` files; :class:`EnvironmentSet` loads them
lazily, once per process, and names the set by a digest of its files (for cache records).
"""

import functools
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

GROUND_LUMINANCE = 0.25   # the mean luminance of the ground and of a grey body after normalising
SKY_DEPTH_M = 50.0        # depth given to rays that never meet the floor (beyond any body)
PANORAMA_WIDTH = 1024     # panoramas are resampled to this width (fisheye detail is coarser)
EXPOSURE_RANGE = (0.6, 1.6)
_LUMA = np.array([0.2126, 0.7152, 0.0722])
_BODY_NORMALS = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])

# Lambertian convolution per band (Ramamoorthi and Hanrahan 2001, eq. 8): A_0, A_1, A_2.
_BAND_WEIGHT = np.array([math.pi] + [2.0 * math.pi / 3.0] * 3 + [math.pi / 4.0] * 5)


def sh_basis(directions):
    """The nine real spherical harmonics up to order 2 at unit ``directions`` (N, 3) -> (N, 9)."""
    x, y, z = directions[:, 0], directions[:, 1], directions[:, 2]
    return np.stack([np.full_like(x, 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x,
                     1.092548 * x * y, 1.092548 * y * z, 0.315392 * (3.0 * z * z - 1.0),
                     1.092548 * x * z, 0.546274 * (x * x - y * y)], axis=1)


def yaw_matrix(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Panorama:
    """An equirectangular panorama of linear RGB radiance (H, 2H, 3) float32, normalised, with its
    irradiance harmonics (9, 3)."""

    name: str
    radiance: np.ndarray
    harmonics: np.ndarray

    @classmethod
    def load(cls, path, width=PANORAMA_WIDTH):
        """Read a Radiance ``.hdr`` (or any image OpenCV reads; 8-bit ones are taken as sRGB);
        ValueError naming the file where it is not a 2:1 panorama."""
        path = Path(path)
        image = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"{path}: not an image OpenCV can read (expected an equirectangular .hdr panorama)")
        if abs(image.shape[1] - 2 * image.shape[0]) > 2:
            raise ValueError(f"{path}: {image.shape[1]}x{image.shape[0]} px is not an equirectangular panorama "
                             "(width twice the height)")
        rgb = image[..., ::-1].astype(np.float32)
        if image.dtype == np.uint8:
            rgb = (rgb / 255.0) ** 2.2
        if rgb.shape[1] != width:
            rgb = cv2.resize(rgb, (width, width // 2), interpolation=cv2.INTER_AREA)
        rgb = np.nan_to_num(np.maximum(rgb, 0.0), posinf=0.0)
        harmonics = _project_harmonics(rgb)
        ground = float(np.mean(rgb[rgb.shape[0] // 2:] @ _LUMA.astype(np.float32)))
        # What a grey body (albedo 0.5) sends back, facing up and sideways: a camera exposes for
        # the body as well as for the floor, and under a sun the two differ by 10x.
        body = 0.5 * float(np.mean(cls("", rgb, harmonics).irradiance(_BODY_NORMALS) @ _LUMA))
        if not ground + body > 0:
            raise ValueError(f"{path}: the panorama is black")
        scale = GROUND_LUMINANCE / (0.5 * (ground + body))
        return cls(path.stem, np.ascontiguousarray(rgb * np.float32(scale)), harmonics * scale)

    def lookup(self, directions, yaw=0.0):
        """Radiance (N, 3) float32 along world unit ``directions`` (N, 3), the panorama turned by ``yaw``."""
        d = np.asarray(directions, np.float64) @ yaw_matrix(yaw)  # into the panorama's frame
        height, width = self.radiance.shape[:2]
        longitude = np.arctan2(d[:, 1], d[:, 0])
        latitude = np.arcsin(np.clip(d[:, 2], -1.0, 1.0))
        u = ((0.5 - longitude / (2.0 * math.pi)) % 1.0) * width + 0.5  # + 1 for the wrapped column
        v = (0.5 - latitude / math.pi) * height - 0.5
        maps = np.stack([u, v], axis=1).astype(np.float32)[:, None, :]
        return cv2.remap(self._wrapped, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[:, 0, :]

    @functools.cached_property
    def _wrapped(self):
        """The radiance with the last column before the first and the first after the last:
        longitude wraps around, latitude stops at the poles."""
        return np.ascontiguousarray(np.concatenate([self.radiance[:, -1:], self.radiance, self.radiance[:, :1]], 1))

    def irradiance(self, normals, yaw=0.0):
        """Irradiance / pi (N, 3) on surfaces with world unit ``normals`` (N, 3): times an albedo,
        the diffuse radiance they send back."""
        n = np.asarray(normals, np.float64) @ yaw_matrix(yaw)
        return np.maximum(sh_basis(n) @ (self.harmonics * _BAND_WEIGHT[:, None]), 0.0) / math.pi

    def dominant_light(self, yaw=0.0):
        """(world unit direction toward the light, directionality in [0, 1]): the luminance of the
        first-order harmonics, relative to that of a single distant light (1)."""
        luminance = self.harmonics @ _LUMA
        vector = np.array([luminance[3], luminance[1], luminance[2]])  # (x, y, z) order of sh_basis
        norm = float(np.linalg.norm(vector))
        if norm <= 0 or luminance[0] <= 0:
            return np.array([0.0, 0.0, 1.0]), 0.0
        # A single distant light gives |L1| / L0 = 0.488603 / 0.282095 = sqrt(3).
        directionality = min(norm / (math.sqrt(3.0) * luminance[0]), 1.0)
        return yaw_matrix(yaw) @ (vector / norm), directionality


def _project_harmonics(radiance):
    """The nine SH coefficients (9, 3) of an equirectangular radiance map, by its solid angles."""
    height, width = radiance.shape[:2]
    latitude = (0.5 - (np.arange(height) + 0.5) / height) * math.pi
    longitude = ((0.5 - (np.arange(width) + 0.5) / width) * 2.0 * math.pi)
    lon, lat = np.meshgrid(longitude, latitude)
    directions = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], -1).reshape(-1, 3)
    solid_angle = (np.cos(lat) * (math.pi / height) * (2.0 * math.pi / width)).reshape(-1, 1)
    return sh_basis(directions).T @ (radiance.reshape(-1, 3).astype(np.float64) * solid_angle)


def find_environments(folder):
    """The panorama files (``.hdr``) of ``folder``, sorted; ValueError naming the folder where it
    is missing or holds none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"--environments {folder}: no such folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".hdr")
    if not files:
        raise ValueError(f"--environments {folder}: no .hdr panoramas in it")
    return files


class EnvironmentSet:
    """The panoramas of a folder, loaded on first use (each process its own); ``name`` and
    ``digest`` say which set a render used."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.files = find_environments(folder)
        digest = hashlib.sha256()
        for path in self.files:
            digest.update(path.name.encode())
            digest.update(hashlib.sha256(path.read_bytes()).digest())
        self.digest = digest.hexdigest()
        self._loaded = {}

    def __len__(self):
        return len(self.files)

    def record(self):
        """What REPORT.json and estimator.json say of the set."""
        return {"folder": str(self.folder), "panoramas": len(self.files), "sha256": self.digest}

    def panorama(self, index):
        if index not in self._loaded:
            self._loaded[index] = Panorama.load(self.files[index])
        return self._loaded[index]


@dataclass(frozen=True)
class PanoramaSetting:
    """One look's surroundings: a panorama, its yaw and exposure."""

    panorama: Panorama
    yaw: float
    exposure: float

    @classmethod
    def sample(cls, rng, environments):
        panorama = environments.panorama(int(rng.integers(len(environments))))
        return cls(panorama, float(rng.uniform(0.0, 2.0 * math.pi)),
                   float(np.exp(rng.uniform(*np.log(EXPOSURE_RANGE)))))

    def background(self, origin, world_rays):
        """(distance (N,), radiance (N, 3) float32, on_floor (N,) bool) of world rays from ``origin``."""
        down = world_rays[:, 2] < -1e-6
        distance = np.full(len(world_rays), SKY_DEPTH_M)
        distance[down] = np.minimum(origin[2] / -world_rays[down, 2], SKY_DEPTH_M)
        return distance, self.panorama.lookup(world_rays, self.yaw) * np.float32(self.exposure), down

    def shade(self, albedo, world_normals):
        """Diffuse radiance (N, 3) of surfaces of ``albedo`` (N, 3) with world ``world_normals``."""
        return albedo * self.panorama.irradiance(world_normals, self.yaw) * self.exposure

    @functools.cached_property
    def shadow(self):
        """(world direction toward the light the shadow is cast from, share of the floor's light it
        takes); once per look, not per frame."""
        direction, directionality = self.panorama.dominant_light(self.yaw)
        if direction[2] < 0.3:  # light from the horizon or below: a soft shadow under the body
            direction, directionality = np.array([0.0, 0.0, 1.0]), 0.0
        return direction, 0.2 + 0.7 * directionality


@functools.lru_cache(maxsize=None)
def environment_set(folder):
    """The :class:`EnvironmentSet` of ``folder``, loaded once per process."""
    return EnvironmentSet(folder)
